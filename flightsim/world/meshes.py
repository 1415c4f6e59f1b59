"""Procedural low-poly meshes: cars, persons, trees, occluders, distractors.

Every model is built in its own *object frame*, FLU (x forward, y left, z up),
origin on the ground under the object's centre, metres. Meshes are flat-shaded
(each triangle owns its three vertices, so the normals are the face normal) and
carry one colour per vertex (RGB in 0..1): the world turns colours into
texture coordinates into one palette texture, so a whole object is one
pybullet visual shape.

Nothing is loaded from disk or the network; the shapes come from a few
primitives (boxes, extruded side profiles, cylinders, cones, ellipsoids) and a
``numpy.random.Generator`` for the variation, so one seed gives one model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

Color = tuple[float, float, float]


@dataclass
class Mesh:
    """Triangles: ``vertices`` (N,3) float64 m, ``faces`` (M,3) int (counter-clockwise
    seen from outside), ``colors`` (N,3) float 0..1, ``normals`` (N,3) unit."""

    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_triangles(self) -> int:
        return len(self.faces)


def _from_triangles(tris: np.ndarray, color: Color) -> Mesh:
    """Flat-shaded mesh from (M,3,3) triangle corners."""
    tris = np.asarray(tris, dtype=float).reshape(-1, 3, 3)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    ln = np.linalg.norm(n, axis=1)
    keep = ln > 1e-12
    tris, n, ln = tris[keep], n[keep], ln[keep]
    n = n / ln[:, None]
    m = len(tris)
    return Mesh(
        vertices=tris.reshape(-1, 3),
        faces=np.arange(3 * m).reshape(m, 3),
        colors=np.tile(np.asarray(color, dtype=float), (3 * m, 1)),
        normals=np.repeat(n, 3, axis=0),
    )


def merge(meshes: Sequence[Mesh]) -> Mesh:
    meshes = [m for m in meshes if m.n_triangles]
    if not meshes:
        return Mesh()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        vertices=np.concatenate([m.vertices for m in meshes]),
        faces=np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
        colors=np.concatenate([m.colors for m in meshes]),
        normals=np.concatenate([m.normals for m in meshes]),
    )


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def transform(mesh: Mesh, rot: np.ndarray | None = None,
              offset: Sequence[float] = (0, 0, 0)) -> Mesh:
    r = np.eye(3) if rot is None else np.asarray(rot)
    return Mesh(mesh.vertices @ r.T + np.asarray(offset, dtype=float), mesh.faces.copy(),
                mesh.colors.copy(), mesh.normals @ r.T)


# ---------------------------------------------------------------- primitives


def box(size: Sequence[float], center: Sequence[float], color: Color) -> Mesh:
    hx, hy, hz = (0.5 * float(s) for s in size)
    c = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
    # corner index = 4*ix + 2*iy + iz
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [[c[a], c[b], c[d]] for a, b, _, d in quads]
    tris += [[c[b], c[cc], c[d]] for _, b, cc, d in quads]
    return transform(_from_triangles(np.array(tris), color), None, center)


def prism(profile_xz: Sequence[Sequence[float]], width: float, color: Color,
          y_center: float = 0.0) -> Mesh:
    """A side profile (polygon in x-z, counter-clockwise seen from +y, star-shaped
    about its centroid) extruded across ``width`` along y."""
    pts = np.asarray(profile_xz, dtype=float)
    k = len(pts)
    cen = pts.mean(axis=0)
    y0, y1 = y_center - width / 2, y_center + width / 2
    tris = []
    for i in range(k):
        a, b = pts[i], pts[(i + 1) % k]
        # caps: fan from the centroid; left cap (+y) faces +y, right cap faces -y
        tris.append([[cen[0], y1, cen[1]], [b[0], y1, b[1]], [a[0], y1, a[1]]])
        tris.append([[cen[0], y0, cen[1]], [a[0], y0, a[1]], [b[0], y0, b[1]]])
        # side band between a and b
        tris.append([[a[0], y0, a[1]], [a[0], y1, a[1]], [b[0], y1, b[1]]])
        tris.append([[a[0], y0, a[1]], [b[0], y1, b[1]], [b[0], y0, b[1]]])
    m = _from_triangles(np.array(tris), color)
    # make every normal point away from the centroid line (profiles given either way)
    centre = np.array([cen[0], y_center, cen[1]])
    tri_c = m.vertices.reshape(-1, 3, 3).mean(axis=1)
    flip = np.einsum("ij,ij->i", m.normals[::3], tri_c - centre) < 0
    if flip.any():
        f = m.faces.reshape(-1, 3)
        f[flip] = f[flip][:, ::-1]
        m.normals.reshape(-1, 3, 3)[flip] *= -1
    return m


def cylinder(radius: float, length: float, center: Sequence[float], color: Color,
             axis: str = "z", segments: int = 10, radius_top: float | None = None) -> Mesh:
    """Cylinder (or truncated cone with ``radius_top``) along ``axis``, centred."""
    rt = radius if radius_top is None else radius_top
    a = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    ca, sa = np.cos(a), np.sin(a)
    h = length / 2
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        b0, b1 = (radius * ca[i], radius * sa[i], -h), (radius * ca[j], radius * sa[j], -h)
        t0, t1 = (rt * ca[i], rt * sa[i], h), (rt * ca[j], rt * sa[j], h)
        tris += [[b0, b1, t1], [b0, t1, t0], [(0, 0, -h), b1, b0]]
        if rt > 0:
            tris.append([(0, 0, h), t0, t1])
    m = _from_triangles(np.array(tris), color)
    rot = {"z": None, "x": rot_y(math.pi / 2), "y": rot_x(-math.pi / 2)}[axis]
    return transform(m, rot, center)


def cone(radius: float, height: float, base_center: Sequence[float], color: Color,
         segments: int = 10) -> Mesh:
    c = np.asarray(base_center, dtype=float) + (0, 0, height / 2)
    return cylinder(radius, height, c, color, segments=segments, radius_top=0.0)


_ICO_CACHE: dict[int, np.ndarray] = {}


def _icosphere(subdiv: int) -> np.ndarray:
    if subdiv in _ICO_CACHE:
        return _ICO_CACHE[subdiv]
    t = (1 + math.sqrt(5)) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
         (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    tris = np.array([[v[a], v[b], v[c]] for a, b, c in f], dtype=float)
    tris /= np.linalg.norm(tris, axis=2, keepdims=True)
    for _ in range(subdiv):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tris = np.concatenate([np.stack(x, 1) for x in
                               ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        tris /= np.linalg.norm(tris, axis=2, keepdims=True)
    _ICO_CACHE[subdiv] = tris
    return tris


def ellipsoid(radii: Sequence[float], center: Sequence[float], color: Color, subdiv: int = 1,
              rng: np.random.Generator | None = None, jitter: float = 0.0) -> Mesh:
    tris = _icosphere(subdiv).copy()
    if rng is not None and jitter > 0:
        # displace shared corners consistently so the surface stays closed
        key = np.round(tris.reshape(-1, 3), 6)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        scale = 1 + rng.uniform(-jitter, jitter, len(uniq))
        tris = (tris.reshape(-1, 3) * scale[inv.ravel()][:, None]).reshape(-1, 3, 3)
    tris = tris * np.asarray(radii, dtype=float)
    return transform(_from_triangles(tris, color), None, center)


# ---------------------------------------------------------------- models


@dataclass
class Model:
    """A built object: its mesh, its collision parts (each a point set whose convex
    hull is one collision shape), all in the object frame (FLU, z up from ground)."""

    kind: str
    style: str
    mesh: Mesh
    hulls: list[np.ndarray]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mesh.vertices.min(axis=0), self.mesh.vertices.max(axis=0)


def _shade(c: Color, k: float) -> Color:
    return tuple(float(min(1.0, max(0.0, x * k))) for x in c)  # type: ignore[return-value]


GLASS: Color = (0.12, 0.16, 0.2)
TYRE: Color = (0.05, 0.05, 0.05)
HUB: Color = (0.6, 0.6, 0.62)
TRIM: Color = (0.1, 0.1, 0.1)

# side profiles (x from rear to front, z up), fractions of length/height; body then cabin
CAR_STYLES: dict[str, dict] = {
    "saloon": dict(L=4.7, W=1.8, H=1.45, belt=0.62, body=[(-0.5, 0.25), (-0.5, 0.62), (-0.2, 0.66),
                   (0.22, 0.64), (0.5, 0.55), (0.5, 0.25)], cabin=[(-0.3, 0.0), (-0.2, 1.0),
                   (0.08, 1.0), (0.24, 0.0)]),
    "hatchback": dict(L=4.0, W=1.75, H=1.5, belt=0.6, body=[(-0.5, 0.25), (-0.5, 0.62),
                      (0.22, 0.64), (0.5, 0.52), (0.5, 0.25)], cabin=[(-0.48, 0.0),
                      (-0.42, 1.0), (0.05, 1.0), (0.24, 0.0)]),
    "suv": dict(L=4.7, W=1.9, H=1.75, belt=0.6, body=[(-0.5, 0.22), (-0.5, 0.62), (0.3, 0.64),
                (0.5, 0.56), (0.5, 0.22)], cabin=[(-0.49, 0.0), (-0.47, 1.0), (0.12, 1.0),
                (0.3, 0.0)]),
    "van": dict(L=5.0, W=2.0, H=2.1, belt=0.5, body=[(-0.5, 0.18), (-0.5, 0.52), (0.38, 0.54),
                (0.5, 0.45), (0.5, 0.18)], cabin=[(-0.49, 0.0), (-0.49, 1.0), (0.25, 1.0),
                (0.4, 0.0)]),
    "pickup": dict(L=5.3, W=1.9, H=1.8, belt=0.58, body=[(-0.5, 0.22), (-0.5, 0.6), (0.24, 0.62),
                   (0.5, 0.55), (0.5, 0.22)], cabin=[(-0.08, 0.0), (-0.06, 1.0), (0.1, 1.0),
                   (0.24, 0.0)]),
}


def car(style: str, color: Color, rng: np.random.Generator) -> Model:
    """A car facing +x: extruded body and cabin profiles, glass, four wheels with
    hubs, head/tail lights and bumpers. Size varies ±5 % per car."""
    if style not in CAR_STYLES:
        raise ValueError(f"unknown car style {style!r}; known: {sorted(CAR_STYLES)}")
    s = CAR_STYLES[style]
    k = rng.uniform(0.95, 1.05)
    L, W, H = s["L"] * k, s["W"] * k, s["H"] * rng.uniform(0.97, 1.03)
    belt = s["belt"] * H
    parts = [prism([(x * L, z * H) for x, z in s["body"]], W, color)]
    cab_h = H - belt
    cab = [(x * L, belt + z * cab_h * 0.86) for x, z in s["cabin"]]
    parts.append(prism(cab, W * 0.86, GLASS))
    # roof slab in body colour over the glass house, and pillars between windows
    top = [p for p in cab if p[1] > belt + 0.5 * cab_h]
    x0, x1 = min(p[0] for p in top), max(p[0] for p in top)
    parts.append(box((x1 - x0 + 0.06, W * 0.88, cab_h * 0.14), ((x0 + x1) / 2, 0, H - cab_h * 0.07),
                     color))
    bx = (min(p[0] for p in cab) + max(p[0] for p in cab)) / 2
    parts.append(box((0.12, W * 0.87, cab_h * 0.86), (bx, 0, belt + cab_h * 0.43), color))
    if style == "pickup":  # open bed walls behind the cabin
        bed_x0, bed_x1 = -0.5 * L, -0.1 * L
        for y in (-W / 2 + 0.05, W / 2 - 0.05):
            parts.append(box((bed_x1 - bed_x0, 0.1, 0.35), ((bed_x0 + bed_x1) / 2, y, belt + 0.1),
                             color))
    r = 0.3 * max(1.0, H / 1.5) ** 0.5
    wheel_x = (-0.33 * L, 0.32 * L)
    for x in wheel_x:
        for y in (-W / 2 + 0.12, W / 2 - 0.12):
            parts.append(cylinder(r, 0.24, (x, y, r), TYRE, axis="y", segments=10))
            side = 1 if y > 0 else -1
            parts.append(cylinder(r * 0.55, 0.02, (x, y + side * 0.125, r), HUB, axis="y",
                                  segments=6))
    front = max(px for px, _ in s["body"]) * L
    rear = min(px for px, _ in s["body"]) * L
    lz = 0.5 * H * max(s["body"][-2][1], 0.5)
    head = (1.0, 0.97, 0.85) if rng.random() < 0.7 else (1.0, 0.85, 0.5)
    for y in (-W / 2 + 0.25, W / 2 - 0.25):
        parts.append(box((0.05, 0.32, 0.1), (front + 0.015, y, lz + 0.1), head))
        parts.append(box((0.05, 0.3, 0.1), (rear - 0.015, y, belt - 0.15), (0.8, 0.05, 0.05)))
    parts.append(box((0.12, W * 1.0, 0.16), (front, 0, 0.35), TRIM))
    parts.append(box((0.12, W * 1.0, 0.16), (rear, 0, 0.35), TRIM))
    parts.append(box((0.1, 0.5, 0.08), (front + 0.05, 0, 0.5), _shade(TRIM, 2.0)))  # plate/grille
    mesh = merge(parts)
    return Model("car", style, mesh, [mesh.vertices])


SKIN = [(0.96, 0.8, 0.69), (0.88, 0.67, 0.5), (0.72, 0.5, 0.35), (0.5, 0.33, 0.22),
        (0.33, 0.22, 0.15)]
HAIR = [(0.08, 0.06, 0.05), (0.3, 0.2, 0.1), (0.55, 0.4, 0.2), (0.7, 0.6, 0.4), (0.5, 0.5, 0.5)]


def person(height_m: float, pose: str, shirt: Color, trousers: Color,
           rng: np.random.Generator) -> Model:
    """A person facing +x, ``height_m`` tall (children have a larger head and
    shorter legs in proportion), ``pose`` "standing" or "walking"."""
    if pose not in ("standing", "walking"):
        raise ValueError(f"pose must be 'standing' or 'walking', got {pose!r}")
    h = float(height_m)
    child = h < 1.4
    head_h = h * (0.16 if child else 0.13)
    leg = h * (0.44 if child else 0.47)
    torso = h - leg - head_h - 0.02 * h
    sw = h * (0.24 if child else 0.245) * rng.uniform(0.9, 1.1)  # shoulder width
    depth = sw * 0.55
    skin = SKIN[rng.integers(len(SKIN))]
    hair = HAIR[rng.integers(len(HAIR))]
    shoe = (0.1, 0.08, 0.07) if rng.random() < 0.6 else (0.9, 0.9, 0.9)
    swing = math.radians(rng.uniform(18, 28)) if pose == "walking" else 0.0
    parts = []
    hip_z = leg
    lw = sw * 0.4
    for side, a in ((1, swing), (-1, -swing)):
        y = side * sw * 0.24
        limb = merge([box((lw, lw, leg - 0.06), (0, 0, -(leg - 0.06) / 2), trousers),
                      box((lw * 1.7, lw * 1.05, 0.06), (lw * 0.3, 0, -leg + 0.03), shoe)])
        parts.append(transform(limb, rot_y(a), (0, y, hip_z)))
    parts.append(box((depth, sw, torso), (0, 0, hip_z + torso / 2), shirt))
    parts.append(box((depth * 0.5, sw * 0.3, 0.03 * h), (0, 0, hip_z + torso + 0.01 * h), skin))
    arm = torso * 0.95
    aw = sw * 0.22
    for side, a in ((1, -swing), (-1, swing)):
        y = side * (sw / 2 + aw / 2)
        limb = merge([box((aw, aw, arm * 0.55), (0, 0, -arm * 0.275), shirt),
                      box((aw * 0.9, aw * 0.9, arm * 0.45), (0, 0, -arm * 0.775), skin)])
        parts.append(transform(limb, rot_y(a * 0.8), (0, y, hip_z + torso - aw / 2)))
    hz = hip_z + torso + 0.02 * h + head_h / 2
    parts.append(ellipsoid((head_h * 0.4, head_h * 0.36, head_h * 0.5), (0, 0, hz), skin))
    parts.append(ellipsoid((head_h * 0.42, head_h * 0.38, head_h * 0.3),
                           (-head_h * 0.05, 0, hz + head_h * 0.22), hair, subdiv=0))
    mesh = merge(parts)
    return Model("person", pose, mesh, [mesh.vertices])


def tree(style: str, rng: np.random.Generator, greens: Sequence[Color]) -> Model:
    """``deciduous`` (trunk and a lumpy crown) or ``conifer`` (stacked cones)."""
    trunk_c = (0.35, 0.24, 0.15)
    g = greens[rng.integers(len(greens))]
    if style == "deciduous":
        th = rng.uniform(1.8, 3.0)
        tr = rng.uniform(0.12, 0.25)
        cr = rng.uniform(1.6, 3.0)
        trunk = cylinder(tr, th + cr * 0.5, (0, 0, (th + cr * 0.5) / 2), trunk_c, segments=7)
        crowns = [ellipsoid((cr, cr, cr * 0.85), (0, 0, th + cr * 0.7), g, 1, rng, 0.12)]
        for _ in range(int(rng.integers(1, 3))):
            o = rng.uniform(-0.5, 0.5, 2) * cr
            crowns.append(ellipsoid((cr * 0.7,) * 3, (o[0], o[1], th + cr * 0.9),
                                    _shade(g, rng.uniform(0.85, 1.15)), 0, rng, 0.1))
        crown = merge(crowns)
        return Model("tree", style, merge([trunk, crown]), [trunk.vertices, crown.vertices])
    if style == "conifer":
        th = rng.uniform(0.8, 1.5)
        cr = rng.uniform(1.2, 2.2)
        ch = rng.uniform(4.0, 8.0)
        trunk = cylinder(0.15, th + 0.5, (0, 0, (th + 0.5) / 2), trunk_c, segments=6)
        cones = [cone(cr * (1 - 0.25 * i), ch * 0.5, (0, 0, th + i * ch * 0.25), _shade(g, 0.8), 9)
                 for i in range(3)]
        crown = merge(cones)
        return Model("tree", style, merge([trunk, crown]), [trunk.vertices, crown.vertices])
    raise ValueError(f"unknown tree style {style!r}")


def hedge(rng: np.random.Generator, greens: Sequence[Color]) -> Model:
    L, W, H = rng.uniform(3, 7), rng.uniform(0.8, 1.2), rng.uniform(1.3, 2.0)
    g = _shade(greens[rng.integers(len(greens))], 0.75)
    n = max(2, int(L / 1.5))
    parts = [box((L, W, H * 0.8), (0, 0, H * 0.4), g)]
    for i in range(n):
        x = -L / 2 + (i + 0.5) * L / n
        parts.append(ellipsoid((L / n * 0.6, W * 0.55, H * 0.25), (x, 0, H * 0.8),
                               _shade(g, rng.uniform(0.9, 1.1)), 0, rng, 0.1))
    mesh = merge(parts)
    return Model("hedge", "hedge", mesh, [mesh.vertices])


def wall(rng: np.random.Generator, colors: Sequence[Color],
         height_m: float | None = None) -> Model:
    L, H = rng.uniform(4, 9), rng.uniform(1.5, 2.5)
    H = H if height_m is None else float(height_m)
    c = colors[rng.integers(len(colors))]
    mesh = merge([box((L, 0.25, H), (0, 0, H / 2), c),
                  box((L + 0.1, 0.35, 0.1), (0, 0, H + 0.05), _shade(c, 0.8))])
    return Model("wall", "wall", mesh, [mesh.vertices])


def building(rng: np.random.Generator, colors: Sequence[Color]) -> Model:
    L, W, H = rng.uniform(5, 9), rng.uniform(4, 7), rng.uniform(2.8, 4.5)
    c = colors[rng.integers(len(colors))]
    roof_c = [(0.45, 0.2, 0.15), (0.3, 0.3, 0.32), (0.5, 0.35, 0.25)][rng.integers(3)]
    rh = rng.uniform(1.2, 2.2)
    parts = [box((L, W, H), (0, 0, H / 2), c),
             prism([(-W / 2 - 0.3, 0), (W / 2 + 0.3, 0), (0, rh)], L + 0.4, roof_c)]
    parts[1] = transform(parts[1], rot_z(math.pi / 2), (0, 0, H))  # ridge along x
    parts.append(box((0.06, 1.0, 2.0), (L / 2 + 0.02, 0, 1.0), (0.3, 0.2, 0.12)))  # door
    for x in np.linspace(-L / 2 + 1.2, L / 2 - 1.2, max(1, int(L / 2.5))):
        for y in (-W / 2 - 0.02, W / 2 + 0.02):
            parts.append(box((0.9, 0.06, 0.9), (x, y, H * 0.6), GLASS))
    mesh = merge(parts)
    return Model("building", "building", mesh, [parts[0].vertices, parts[1].vertices])


def distractor(style: str, rng: np.random.Generator) -> Model:
    """Things that resemble targets a little: crates, bins, benches, poles, signs."""
    if style == "crate":
        s = rng.uniform(0.5, 1.2, 3)
        c = [(0.55, 0.4, 0.22), (0.3, 0.35, 0.5), (0.6, 0.6, 0.55)][rng.integers(3)]
        mesh = box(s, (0, 0, s[2] / 2), c)
    elif style == "bin":
        c = [(0.1, 0.35, 0.15), (0.2, 0.2, 0.22), (0.15, 0.25, 0.5)][rng.integers(3)]
        mesh = merge([cylinder(0.3, 1.0, (0, 0, 0.5), c, segments=10),
                      cylinder(0.33, 0.06, (0, 0, 1.03), _shade(c, 0.7), segments=10)])
    elif style == "bench":
        wood = (0.5, 0.33, 0.18)
        metal = (0.2, 0.2, 0.2)
        mesh = merge([box((1.8, 0.45, 0.06), (0, 0, 0.45), wood),
                      box((1.8, 0.06, 0.4), (0, -0.22, 0.75), wood),
                      box((0.06, 0.45, 0.45), (-0.8, 0, 0.22), metal),
                      box((0.06, 0.45, 0.45), (0.8, 0, 0.22), metal)])
    elif style == "pole":
        h = rng.uniform(3.0, 6.0)
        mesh = merge([cylinder(rng.uniform(0.05, 0.08), h, (0, 0, h / 2), (0.45, 0.45, 0.47),
                               segments=8),
                      box((0.5, 0.15, 0.12), (0.2, 0, h), (0.3, 0.3, 0.3))])
    elif style == "sign":
        h = rng.uniform(2.0, 2.6)
        plate = [(0.8, 0.1, 0.1), (0.1, 0.3, 0.7), (0.9, 0.75, 0.1)][rng.integers(3)]
        mesh = merge([cylinder(0.04, h, (0, 0, h / 2), (0.6, 0.6, 0.6), segments=6),
                      box((0.04, 0.6, 0.6), (0.03, 0, h - 0.2), plate)])
    else:
        raise ValueError(f"unknown distractor style {style!r}")
    return Model("distractor", style, mesh, [mesh.vertices])


DISTRACTOR_STYLES = ("crate", "bin", "bench", "pole", "sign")
TREE_STYLES = ("deciduous", "conifer")
