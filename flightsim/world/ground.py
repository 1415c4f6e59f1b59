"""Ground and sky, drawn analytically with numpy instead of by the rasteriser.

Why: pybullet's TinyRenderer costs about 0.22 µs per covered pixel, and from a
drone the ground covers most of the image — a ground plane alone held it to
~60 fps at 420×240 here. The ground is a plane, so each pixel's ray can be
intersected with it in closed form: we render the objects with TinyRenderer
(only their pixels cost) and fill every pixel the objects leave empty with the
ground texture (mip-mapped by ray footprint) or the sky, then add haze with
distance. Objects never hide behind the ground (it is flat and everything
stands on it), so the composite is exact.

Shadows are baked: each object's collision hulls are projected along the sun
onto the ground texture once, when the world is built, and blurred a little.
The texture covers ``[-extent, extent]²`` metres (north, east) and repeats
beyond it, far into the haze.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

MATERIALS: dict[str, dict] = {
    # base colour (RGB 0..1), noise amplitudes (coarse, fine), speckle
    "grass": dict(color=(0.30, 0.45, 0.18), coarse=0.22, fine=0.18, tint=(0.9, 1.05, 0.7)),
    "dry_grass": dict(color=(0.52, 0.5, 0.28), coarse=0.2, fine=0.18, tint=(1.05, 1.0, 0.7)),
    "asphalt": dict(color=(0.24, 0.24, 0.25), coarse=0.08, fine=0.2, tint=(1.0, 1.0, 1.0)),
    "dirt": dict(color=(0.45, 0.35, 0.24), coarse=0.25, fine=0.22, tint=(1.05, 0.95, 0.85)),
    "gravel": dict(color=(0.5, 0.48, 0.44), coarse=0.1, fine=0.35, tint=(1.0, 1.0, 1.0)),
}


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [-1, 1], ``cells`` blobs across, periodic."""
    g = rng.uniform(-1, 1, (cells, cells))
    g = np.pad(g, ((0, 1), (0, 1)), mode="wrap").astype(np.float32)
    # bilinear upsampling as two small matrix products (W g W^T)
    x = np.arange(size, dtype=np.float32) * (cells / size)
    w = np.maximum(0, 1 - np.abs(x[:, None] - np.arange(cells + 1, dtype=np.float32)[None, :]))
    return (w @ g @ w.T).astype(np.float32)


def material_texture(name: str, size: int, rng: np.random.Generator,
                     texel_m: float) -> np.ndarray:
    """(size, size, 3) float32 texture of a ground material, 0..1."""
    if name not in MATERIALS:
        raise ValueError(f"unknown ground material {name!r}; known: {sorted(MATERIALS)}")
    m = MATERIALS[name]
    span_m = size * texel_m
    coarse = _noise(rng, size, max(2, int(span_m / 12))) * 0.6 + _noise(
        rng, size, max(2, int(span_m / 3))) * 0.4
    fine = rng.random((size, size), dtype=np.float32) * 2 - 1
    k = 1 + m["coarse"] * coarse[..., None] + m["fine"] * fine[..., None]
    tint = 1 + (np.asarray(m["tint"], np.float32) - 1) * coarse[..., None].clip(0, 1)
    return (np.asarray(m["color"], np.float32) * k * tint).clip(0, 1)


class GroundTexture:
    """The ground's colour: materials, patches, markings and baked shadows,
    as a mip pyramid for :class:`GroundSkyRenderer`."""

    def __init__(self, extent_m: float, size: int, base: str, rng: np.random.Generator):
        if size & (size - 1):
            raise ValueError(f"ground texture size must be a power of two, got {size}")
        self.extent_m = float(extent_m)
        self.size = size
        self.texel_m = 2 * self.extent_m / size
        self._rng = rng
        self.rgb = material_texture(base, size, rng, self.texel_m)
        self._shadow = Image.new("L", (size, size), 0)
        self._shadow_draw = ImageDraw.Draw(self._shadow)

    # texel (col, row): col grows east, row grows north (row 0 at south edge)
    def to_texel(self, ne: np.ndarray) -> np.ndarray:
        ne = np.asarray(ne, dtype=float).reshape(-1, 2)
        return np.stack([(ne[:, 1] + self.extent_m) / self.texel_m,
                         (ne[:, 0] + self.extent_m) / self.texel_m], 1)

    def _window(self, corners_ne: np.ndarray, soft_m: float):
        """The texel window round a polygon (padded for the blur) and its alpha mask
        there, or None when it lies outside the texture. Only the window is touched,
        so a small patch costs little however large the ground."""
        px = self.to_texel(corners_ne)
        pad = int(math.ceil(3 * soft_m / self.texel_m)) + 2
        c0, r0 = np.floor(px.min(axis=0)).astype(int) - pad
        c1, r1 = np.ceil(px.max(axis=0)).astype(int) + pad
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, self.size), min(r1, self.size)
        if c1 <= c0 or r1 <= r0:
            return None
        img = Image.new("L", (c1 - c0, r1 - r0), 0)
        ImageDraw.Draw(img).polygon([(p[0] - c0, p[1] - r0) for p in px], fill=255)
        if soft_m > 0:
            img = img.filter(ImageFilter.GaussianBlur(soft_m / self.texel_m))
        return (slice(r0, r1), slice(c0, c1)), np.asarray(img, np.float32)[..., None] / 255.0

    def add_patch(self, material: str, center_ne: Sequence[float], size_m: Sequence[float],
                  yaw_rad: float = 0.0) -> None:
        """A rectangle of another material (a car park, a dirt track), soft-edged."""
        w = self._window(_rect(center_ne, size_m, yaw_rad),
                         soft_m=0.6 if material != "asphalt" else 0.15)
        if w is None:
            return
        (rs, cs), a = w
        tex = material_texture(material, max(a.shape[:2]), self._rng, self.texel_m)
        tex = tex[:a.shape[0], :a.shape[1]]
        self.rgb[rs, cs] = self.rgb[rs, cs] * (1 - a) + tex * a

    def add_marking(self, center_ne: Sequence[float], size_m: Sequence[float], yaw_rad: float,
                    color: Sequence[float] = (0.85, 0.85, 0.8)) -> None:
        w = self._window(_rect(center_ne, size_m, yaw_rad), 0.0)
        if w is None:
            return
        (rs, cs), a = w
        a = a * 0.85
        self.rgb[rs, cs] = self.rgb[rs, cs] * (1 - a) + np.asarray(color, np.float32) * a

    def add_shadow(self, hull_points_ned: np.ndarray, sun_dir_ned: Sequence[float]) -> None:
        """Project a convex point set along the sun onto the ground (z = 0)."""
        from scipy.spatial import ConvexHull, QhullError

        s = np.asarray(sun_dir_ned, dtype=float)  # unit vector towards the sun (up: -z)
        p = np.asarray(hull_points_ned, dtype=float)
        height = -p[:, 2]  # above ground
        t = height / max(-s[2], 1e-3)
        ne = p[:, :2] - t[:, None] * s[:2]
        try:
            hull = ConvexHull(ne)
        except (QhullError, ValueError):
            return
        self._shadow_draw.polygon([tuple(q) for q in self.to_texel(ne[hull.vertices])], fill=255)

    def finish(self, shadow_strength: float, shadow_blur_m: float = 0.12) -> None:
        """Bake shadows and build the mip pyramid (call once, after all additions)."""
        sh = self._shadow.filter(ImageFilter.GaussianBlur(max(shadow_blur_m / self.texel_m, 0.5)))
        a = np.asarray(sh, np.float32)[..., None] / 255.0
        rgb = self.rgb * (1 - shadow_strength * a)
        levels = [rgb]
        while levels[-1].shape[0] > 4:
            x = levels[-1]
            levels.append(0.25 * (x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2]))
        self.levels = levels
        # uint8 keeps the pyramid small (~17 MB at 2048²); colours are gathered, then scaled
        # RGBA8 packed into uint32: one gather per pixel, ~22 MB for a 2048² pyramid
        flat = (np.concatenate([lv.reshape(-1, 3) for lv in levels]) * 255 + 0.5).astype(np.uint8)
        rgba = np.concatenate([flat, np.full((len(flat), 1), 255, np.uint8)], 1)
        self.packed = np.ascontiguousarray(rgba).view(np.uint32).reshape(-1)
        self.offsets32 = np.cumsum([0] + [lv.shape[0] ** 2 for lv in levels[:-1]]).astype(np.int32)
        self.n_levels = len(levels)
        del self.rgb, self._shadow, self._shadow_draw

    def image(self) -> np.ndarray:
        """The finished texture as uint8 (row 0 = north edge), for inspection."""
        return (self.levels[0][::-1] * 255).astype(np.uint8)


def _rect(center_ne: Sequence[float], size_m: Sequence[float], yaw_rad: float) -> np.ndarray:
    """Corners (4,2) NE of a rectangle ``size_m = (along, across)`` turned by ``yaw_rad``."""
    hl, hw = size_m[0] / 2, size_m[1] / 2
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    rot = np.array([[c, -s], [s, c]])  # along = heading (north → east)
    return local @ rot.T + np.asarray(center_ne, dtype=float)


class GroundSkyRenderer:
    """Draws ground and sky for a pinhole camera, per pixel, in numpy."""

    def __init__(self, texture: GroundTexture, sun_dir_ned: Sequence[float],
                 sky_zenith: Sequence[float] = (0.32, 0.5, 0.78),
                 sky_horizon: Sequence[float] = (0.75, 0.8, 0.86),
                 haze_m: float = 450.0):
        self.tex = texture
        self.sun = np.asarray(sun_dir_ned, np.float32)
        self.zenith = np.asarray(sky_zenith, np.float32)
        self.horizon = np.asarray(sky_horizon, np.float32)
        self.haze_m = float(haze_m)
        self._rays_key = None

    def rays(self, intr) -> np.ndarray:
        """(H*W, 3) optical-frame rays through pixel centres, z = 1."""
        self._cache(intr)
        return self._ray_cache

    def ray_norm(self, intr) -> np.ndarray:
        """(H, W) length of each pixel's ray with unit z: distance = depth × norm."""
        self._cache(intr)
        return self._norm

    def _cache(self, intr) -> None:
        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        if key != self._rays_key:
            self._xu = ((np.arange(intr.width) + 0.5 - intr.cx) / intr.fx).astype(np.float32)
            self._yv = ((np.arange(intr.height) + 0.5 - intr.cy) / intr.fy).astype(np.float32)
            uu, vv = np.meshgrid(self._xu, self._yv)
            self._ray_cache = np.stack([uu, vv, np.ones_like(uu)], -1).reshape(-1, 3)
            self._norm = np.sqrt(uu * uu + vv * vv + 1).astype(np.float32)  # (H, W)
            # a fixed per-pixel sub-texel jitter (texels, ±0.75): where the ground is
            # magnified (one texel over several pixels) it turns nearest-texel blocks
            # into grain at the cost of two additions, where bilinear filtering
            # measured 2x the ground's cost
            jit = np.random.default_rng(0x6A17).uniform(-0.75, 0.75, (2, *uu.shape))
            self._jitter = (jit * self.tex.texel_m).astype(np.float32)
            self._rays_key = key

    def haze(self, rgb: np.ndarray, dist_m: np.ndarray) -> np.ndarray:
        """Blend ``rgb`` (..., 3) towards the horizon colour with distance (...)."""
        f = 1 - np.exp(dist_m * np.float32(-1 / self.haze_m))
        return rgb + (self.horizon - rgb) * f[..., None]

    def render(self, intr, pos_ned_m: Sequence[float], r_ned_cam: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 ground-and-sky image, 0..1. ``r_ned_cam``: 3×3, optical → NED.

        A camera without roll (image x horizontal: every gimbal and look-at pose)
        takes a separable fast path: each image row is one line on the ground,
        so ray/plane intersection, distance and mip level are per-row vectors and
        only the texture gather is per pixel. Any other attitude takes the
        general per-pixel path; both give the same image (tested).
        """
        self._cache(intr)
        r = np.asarray(r_ned_cam, dtype=np.float64)
        if abs(r[2, 0]) < 1e-9:
            return self._render_rows(intr, pos_ned_m, r)
        return self._render_general(intr, pos_ned_m, r)

    def _sky(self, cos_sun: np.ndarray, elev_sin: np.ndarray) -> np.ndarray:
        e = np.sqrt(np.clip(elev_sin, 0, 1))
        col = self.horizon + (self.zenith - self.horizon) * e[..., None]
        glow = np.clip(cos_sun, 0, 1) ** 64 * np.float32(0.6) + (cos_sun > 0.9995)
        return np.clip(col + glow[..., None], 0, 1)

    def _ground(self, n, e, dist, lvl):
        """Texture gather (mip level ``lvl`` per pixel or per row, broadcast) + haze."""
        tex = self.tex
        inv = np.float32(1 / tex.texel_m)
        ext = np.float32(tex.extent_m)
        col = ((e + ext) * inv).astype(np.int32)
        row = ((n + ext) * inv).astype(np.int32)
        mask = (tex.size >> lvl) - 1
        idx = tex.offsets32[lvl] + ((row >> lvl) & mask) * (mask + 1) + ((col >> lvl) & mask)
        rgb = np.take(tex.packed, idx).view(np.uint8).reshape(*idx.shape, 4)[..., :3]
        # haze with the 1/255 folded in: rgb/255 * (1 - f) + horizon * f, two passes
        f = (1 - np.exp(dist * np.float32(-1 / self.haze_m)))[..., None]
        return rgb * ((1 - f) * np.float32(1 / 255)) + self.horizon * f

    def _level(self, dist, down_sin):
        fp = dist / np.float32(self._fx) / np.sqrt(np.maximum(down_sin, 0.02))
        return np.clip(np.floor(np.log2(np.maximum(fp * np.float32(1 / self.tex.texel_m), 1))),
                       0, self.tex.n_levels - 1).astype(np.int32)

    def _render_rows(self, intr, pos, r) -> np.ndarray:
        self._fx = intr.fx
        xu, yv, norm = self._xu, self._yv, self._norm
        h, w = len(yv), len(xu)
        out = np.empty((h, w, 3), np.float32)
        rx, ry, rz = r[:, 0], r[:, 1], r[:, 2]  # optical axes in NED
        dz = (yv * ry[2] + rz[2]).astype(np.float32)  # per row: down component of the ray
        height = -float(pos[2])
        ground = dz > 1e-4 if height > 0 else np.zeros(h, bool)
        sky = ~ground
        if sky.any():
            s = self.sun.astype(np.float64)
            dots = (xu[None, :] * np.float32(rx @ s) + (yv[sky] * np.float32(ry @ s)
                    + np.float32(rz @ s))[:, None])
            out[sky] = self._sky(dots / norm[sky], -dz[sky, None] / norm[sky])
        if ground.any():
            t = (height / dz[ground]).astype(np.float32)  # metres per unit ray, per row
            y = yv[ground]
            an = pos[0] + t * (y * ry[0] + rz[0])
            ae = pos[1] + t * (y * ry[1] + rz[1])
            jn, je = self._jitter[0][ground], self._jitter[1][ground]
            n = an[:, None] + (t * np.float32(rx[0]))[:, None] * xu[None, :] + jn
            e = ae[:, None] + (t * np.float32(rx[1]))[:, None] * xu[None, :] + je
            c = np.sqrt(y * y + 1)  # ray norm at the image centre column
            # mip level and haze per row, from the distance at the centre column
            # (it grows by at most 1/cos(hfov/2) towards the image edges)
            dist = (t * c)[:, None]
            lvl = self._level(t * c, dz[ground] / c)[:, None]
            out[ground] = self._ground(n.astype(np.float32), e.astype(np.float32), dist, lvl)
        return out

    def _render_general(self, intr, pos, r) -> np.ndarray:
        self._fx = intr.fx
        h, w = intr.height, intr.width
        d = self._ray_cache @ r.T.astype(np.float32)  # NED, |d| = norm
        dn = self._norm.reshape(-1)
        down = d[:, 2] / dn
        out = np.empty((h * w, 3), np.float32)
        height = -float(pos[2])
        ground = down > 1e-4 if height > 0 else np.zeros(h * w, bool)
        sky = ~ground
        if sky.any():
            out[sky] = self._sky((d[sky] @ self.sun) / dn[sky], -down[sky])
        if ground.any():
            dg = d[ground]
            t = height / dg[:, 2]
            dist = t * dn[ground]
            c = np.sqrt(self._yv[np.nonzero(ground)[0] // w] ** 2 + 1)  # centre-column norm
            lvl = self._level(dist / dn[ground] * c, down[ground])
            jn, je = self._jitter[0].reshape(-1)[ground], self._jitter[1].reshape(-1)[ground]
            out[ground] = self._ground((pos[0] + t * dg[:, 0] + jn).astype(np.float32),
                                       (pos[1] + t * dg[:, 1] + je).astype(np.float32), dist, lvl)
        return out.reshape(h, w, 3)
