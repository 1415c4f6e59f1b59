"""The pybullet world: a scene of targets, distractors and occluders, rendered
from any camera pose, with ground truth.

::

    world = World.load("train", seed=7)          # configs/worlds/train.yaml
    pose = CameraPose.look_at((-20, 5, -6), world.targets[0].center_ned_m)
    shot = world.render(pose)                    # teleport: no physics
    shot.image                                   # (240, 420, 3) uint8
    shot.targets[0].bbox_xyxy, shot.targets[0].visible_fraction

One pybullet client per world for rendering and one for collision geometry
(DIRECT mode, ``physicsClientId`` on every call).
Objects are drawn by TinyRenderer (or the EGL plugin); ground and sky are drawn
per pixel by :mod:`flightsim.world.ground` where no object is (see there for why).
Each target also lives alone in a small "ghost" client, rendered over just its
bounding window to count the pixels it would cover unoccluded, so the visible
fraction is an exact ratio of two renders of the same rasteriser.
"""

from __future__ import annotations

import logging
import math
import os
import pkgutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
from PIL import Image

from flightsim.world import meshes as M
from flightsim.world.ground import GroundSkyRenderer, GroundTexture
from flightsim.world.world_config import ObjectConfig, WorldConfig, load_world_config
from vantage_shared.camera_model import CameraConfig, CameraPose, Intrinsics, intrinsics_of
from vantage_shared.frames import (
    Vec3,
    euler_to_quat,
    ned_to_enu,
    object_flu_to_ned_matrix,
    opengl_view_matrix_enu,
    quat_ned_frd_to_enu_flu,
    quat_to_matrix,
)

log = logging.getLogger(__name__)

TARGET_CLASSES = ("car", "person")
# TinyRenderer shades pixel (i, j) with what lies at its corner (i, j + 1) in camera.py's
# convention (pixel centres at +0.5): measured with markers, see tests/test_world.py
TINY_SAMPLE_OFFSET_PX = (0.5, -0.5)


@dataclass
class ObjectSpec:
    """One object of a layout, before it is built: NED ground position, heading."""

    kind: str
    style: str
    pos_ne_m: tuple[float, float]
    yaw_rad: float
    color: tuple[float, float, float] | None = None
    height_m: float | None = None
    trousers: tuple[float, float, float] | None = None


@dataclass
class WorldObject:
    spec: ObjectSpec
    model: M.Model
    body_id: int  # in World.client (visual)
    collision_ids: list[int]  # in World.collision_client, one per convex hull
    rot_ned: np.ndarray  # object FLU → NED

    @property
    def kind(self) -> str:
        return self.spec.kind

    def points_ned(self, local: np.ndarray) -> np.ndarray:
        n, e = self.spec.pos_ne_m
        return np.asarray(local) @ self.rot_ned.T + np.array([n, e, 0.0])


@dataclass(frozen=True)
class Target:
    """A car or person: its 3D box is the tight box of its mesh in its own frame,
    ``size_m`` = (length along heading, width, height), turned by ``yaw_rad``."""

    target_id: int
    cls: str
    style: str
    body_id: int
    center_ned_m: Vec3
    size_m: Vec3
    yaw_rad: float

    def corners_ned(self) -> np.ndarray:
        l, w, h = self.size_m
        local = np.array([[x, y, z] for x in (-l / 2, l / 2) for y in (-w / 2, w / 2)
                          for z in (-h / 2, h / 2)])
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # NED yaw about down
        return local @ rot.T + np.asarray(self.center_ned_m)


@dataclass(frozen=True)
class TargetTruth:
    """Ground truth for one target in one image.

    ``bbox_xyxy``: the visible box from the segmentation buffer, pixel edges
    ``[x1, y1, x2, y2]`` with ``0 <= x1 < x2 <= W`` (None when no pixel is visible).
    ``full_bbox_xyxy``/``full_pixels``: the same for the target alone, unoccluded.
    ``visible_fraction = visible_pixels / full_pixels``: the share of the target's
    in-image silhouette that nothing hides (0 when no pixel is seen).
    ``truncated``: its 3D box reaches past the image border (or behind the camera),
    so part of it is cut off by the frame rather than hidden.
    ``in_frame_fraction``: the share of the target's whole silhouette (in the
    image and beyond its border, unoccluded) that falls inside the image; 1 when
    not truncated, None when the target straddles the camera plane (no pinhole
    image of all of it exists). ``visible_fraction × in_frame_fraction`` is the
    share of the whole target that the image shows.
    """

    target_id: int
    cls: str
    box3d_center_ned_m: Vec3
    box3d_size_m: Vec3
    box3d_yaw_rad: float
    distance_m: float
    visible_pixels: int
    full_pixels: int
    visible_fraction: float
    bbox_xyxy: tuple[int, int, int, int] | None
    full_bbox_xyxy: tuple[int, int, int, int] | None
    truncated: bool = False
    in_frame_fraction: float | None = 1.0


@dataclass
class Render:
    image: np.ndarray  # (H, W, 3) uint8
    pose: CameraPose
    intrinsics: Intrinsics
    segmentation: np.ndarray  # (H, W) int32 body id, -1 for ground/sky
    zbuffer: np.ndarray  # (H, W) float32, OpenGL depth in [0, 1]
    near_m: float
    far_m: float
    targets: list[TargetTruth] = field(default_factory=list)

    @property
    def depth_m(self) -> np.ndarray:
        """(H, W) float32 depth of objects along the optical axis, m; inf for ground/sky."""
        n, f = self.near_m, self.far_m
        d = (f * n / (f - (f - n) * self.zbuffer)).astype(np.float32)
        d[self.segmentation < 0] = np.inf
        return d


def _bbox(mask: np.ndarray, u0: int = 0, v0: int = 0) -> tuple[int, int, int, int] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]) + u0, int(rows[0]) + v0, int(cols[-1]) + 1 + u0, int(rows[-1]) + 1 + v0)


class Palette:
    """Maps colours to texture coordinates in one palette texture (8×8 px cells)."""

    CELL = 8
    GRID = 64  # 4096 colours

    def __init__(self):
        self._index: dict[tuple[int, int, int], int] = {}

    def uvs(self, colors: np.ndarray) -> np.ndarray:
        q = np.clip(np.round(np.asarray(colors) * 255), 0, 255).astype(int)
        out = np.empty((len(q), 2))
        for i, key in enumerate(map(tuple, q)):
            k = self._index.setdefault(key, len(self._index))
            if k >= self.GRID * self.GRID:
                raise ValueError("palette full: more than 4096 distinct colours in one world")
            cx, cy = k % self.GRID, k // self.GRID
            # TinyRenderer samples textures bottom-up: v = 0 is the last image row
            out[i] = ((cx + 0.5) / self.GRID, 1.0 - (cy + 0.5) / self.GRID)
        return out

    def image(self) -> np.ndarray:
        n = self.GRID * self.CELL
        img = np.zeros((n, n, 3), np.uint8)
        for key, k in self._index.items():
            cx, cy = k % self.GRID, k // self.GRID
            img[cy * self.CELL:(cy + 1) * self.CELL, cx * self.CELL:(cx + 1) * self.CELL] = key
        return img


def _visual_shape(client: int, mesh: M.Mesh, palette: Palette,
                  obj_dir: str | None = None) -> int:
    """One visual shape for ``mesh``. TinyRenderer takes the arrays directly; the
    EGL plugin only loads meshes from files, so with ``obj_dir`` the mesh is
    written there as a Wavefront OBJ first."""
    uvs = palette.uvs(mesh.colors)
    if obj_dir is None:
        return pb.createVisualShape(
            pb.GEOM_MESH, vertices=mesh.vertices.tolist(), indices=mesh.faces.ravel().tolist(),
            uvs=uvs.tolist(), normals=mesh.normals.tolist(), physicsClientId=client)
    fd, path = tempfile.mkstemp(suffix=".obj", dir=obj_dir)
    with os.fdopen(fd, "w") as f:
        f.writelines(f"v {x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in mesh.vertices)
        f.writelines(f"vt {u:.6f} {v:.6f}\n" for u, v in uvs)
        f.writelines(f"vn {x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in mesh.normals)
        f.writelines(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}\n" for a, b, c in mesh.faces + 1)
    return pb.createVisualShape(pb.GEOM_MESH, fileName=path, physicsClientId=client)


def _load_texture(client: int, palette: Palette) -> int:
    fd, path = tempfile.mkstemp(prefix="vantage_palette_", suffix=".png")
    os.close(fd)
    try:
        Image.fromarray(palette.image()).save(path)
        return pb.loadTexture(path, physicsClientId=client)
    finally:
        os.unlink(path)


class World:
    """One scene in one pybullet DIRECT client. Close it (or use ``with``)."""

    def __init__(self, config: WorldConfig, seed: int = 0, camera: CameraConfig | None = None):
        self.seed = int(seed)
        self.config = config = config.for_seed(self.seed)
        self.camera = camera or CameraConfig()
        self.intrinsics = intrinsics_of(self.camera)
        rng = np.random.default_rng([self.seed, 0x57071D])
        az = math.radians(rng.uniform(*config.sun.azimuth_deg))
        el = math.radians(rng.uniform(*config.sun.elevation_deg))
        # unit vector towards the sun, NED
        self.sun_dir_ned: Vec3 = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                  -math.sin(el))
        self.client = pb.connect(pb.DIRECT)
        self.collision_client = pb.connect(pb.DIRECT)
        self._ghosts: dict[int, tuple[int, int]] = {}  # target id → (client, body)
        self._egl_plugin = None
        self._obj_dir = None  # EGL only: where the meshes are written as OBJ files
        try:
            if self.camera.renderer == "egl":
                self._load_egl()
            self.specs = layout(config, rng)
            self.objects: list[WorldObject] = []
            self.targets: list[Target] = []
            self._build(rng)
        except BaseException:
            self.close()
            raise

    @classmethod
    def load(cls, name_or_path: str | Path, seed: int = 0,
             camera: CameraConfig | None = None) -> World:
        return cls(load_world_config(name_or_path), seed, camera)

    # ------------------------------------------------------------ building

    def _load_egl(self) -> None:
        loader = pkgutil.get_loader("eglRenderer")
        if loader is None:
            raise RuntimeError("renderer 'egl' asked for, but pybullet's eglRenderer plugin "
                               "is not installed; use renderer: tiny")
        pid = pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin",
                            physicsClientId=self.client)
        if pid < 0:
            raise RuntimeError("could not load pybullet's EGL renderer (no libEGL?); "
                               "use renderer: tiny")
        self._egl_plugin = pid
        self._obj_tmp = tempfile.TemporaryDirectory(prefix="vantage_world_")
        self._obj_dir = self._obj_tmp.name

    def _build(self, rng: np.random.Generator) -> None:
        cfg = self.config
        c = self.client
        self.palette = Palette()
        tex = GroundTexture(cfg.extent_m, cfg.ground.texture_size, cfg.ground.base, rng)
        for patch in cfg.ground.patches:
            tex.add_patch(patch.material, patch.center_ne_m, patch.size_m,
                          math.radians(patch.yaw_deg))
        for _ in range(cfg.ground.random_patches):
            mat = cfg.ground.patch_materials[rng.integers(len(cfg.ground.patch_materials))]
            center = rng.uniform(-cfg.spawn_radius_m, cfg.spawn_radius_m, 2)
            tex.add_patch(mat, center, rng.uniform(6, 25, 2), rng.uniform(0, math.pi))
        for lot in getattr(self.specs, "lots", []) if cfg.ground.parking_lot else []:
            tex.add_patch("asphalt", lot["center"], lot["size"], lot["yaw"])
            for m in lot["markings"]:
                tex.add_marking(m["center"], m["size"], lot["yaw"])
        built = []
        for spec in self.specs:
            model = build_model(spec, cfg, rng)
            built.append((spec, model))
        for spec, model in built:
            vis = _visual_shape(c, model.mesh, self.palette, self._obj_dir)
            n, e = spec.pos_ne_m
            pos = ned_to_enu((n, e, 0.0))
            orn = quat_ned_frd_to_enu_flu(euler_to_quat(0.0, 0.0, spec.yaw_rad))
            orn_xyzw = (orn[1], orn[2], orn[3], orn[0])
            body = pb.createMultiBody(0, -1, vis, pos, orn_xyzw, physicsClientId=c)
            # collision geometry lives in its own client: TinyRenderer draws the
            # collision shapes of bodies that have no visual shape
            cc = self.collision_client
            cols = [pb.createMultiBody(0, pb.createCollisionShape(
                pb.GEOM_MESH, vertices=np.unique(np.round(h, 4), axis=0).tolist(),
                physicsClientId=cc), -1, pos, orn_xyzw, physicsClientId=cc) for h in model.hulls]
            obj = WorldObject(spec, model, body, cols,
                              object_flu_to_ned_matrix(spec.yaw_rad))
            self.objects.append(obj)
            for h in model.hulls:
                tex.add_shadow(obj.points_ned(h), self.sun_dir_ned)
        self._texture_id = _load_texture(c, self.palette)
        for obj in self.objects:
            pb.changeVisualShape(obj.body_id, -1, textureUniqueId=self._texture_id,
                                 rgbaColor=(1, 1, 1, 1), specularColor=(0.05, 0.05, 0.05),
                                 physicsClientId=c)
        tex.finish(cfg.sun.shadow_strength)
        self.ground_texture = tex
        self.ground = GroundSkyRenderer(tex, self.sun_dir_ned, cfg.sky_zenith, cfg.sky_horizon,
                                        cfg.haze_m)
        for obj in self.objects:
            if obj.kind in TARGET_CLASSES:
                lo, hi = obj.model.bounds()
                center_local = (lo + hi) / 2
                self.targets.append(Target(
                    target_id=len(self.targets), cls=obj.kind, style=obj.model.style,
                    body_id=obj.body_id,
                    center_ned_m=tuple(float(x) for x in obj.points_ned(center_local[None])[0]),
                    size_m=tuple(float(x) for x in hi - lo), yaw_rad=obj.spec.yaw_rad))
        self._target_by_body = {t.body_id: t for t in self.targets}
        # bounding spheres for frustum culling (centre NED, radius)
        spheres = []
        for obj in self.objects:
            lo, hi = obj.model.bounds()
            spheres.append((obj.points_ned(((lo + hi) / 2)[None])[0], np.linalg.norm(hi - lo) / 2))
        self._sphere_c = np.array([c for c, _ in spheres]).reshape(-1, 3)
        self._sphere_r = np.array([r for _, r in spheres])
        self._shown = np.ones(len(self.objects), bool)

    def _ghost(self, target: Target) -> tuple[int, int]:
        """A client holding only ``target`` (same mesh, pose, texture)."""
        if target.target_id not in self._ghosts:
            obj = next(o for o in self.objects if o.body_id == target.body_id)
            g = pb.connect(pb.DIRECT)
            if self._egl_plugin is not None:
                loader = pkgutil.get_loader("eglRenderer")
                pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=g)
            vis = _visual_shape(g, obj.model.mesh, self.palette, self._obj_dir)
            pos, orn = pb.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
            body = pb.createMultiBody(0, -1, vis, pos, orn, physicsClientId=g)
            self._ghosts[target.target_id] = (g, body)
        return self._ghosts[target.target_id]

    # ------------------------------------------------------------ rendering

    def _raw(self, client: int, pose: CameraPose, intr: Intrinsics):
        cam = self.camera
        sun_enu = ned_to_enu(self.sun_dir_ned)
        if self._egl_plugin is not None:
            renderer, offset = pb.ER_BULLET_HARDWARE_OPENGL, (0.0, 0.0)
        else:
            renderer, offset = pb.ER_TINY_RENDERER, TINY_SAMPLE_OFFSET_PX
        _, _, rgba, depth, seg = pb.getCameraImage(
            intr.width, intr.height, opengl_view_matrix_enu(pose.pos_ned_m, pose.q_ned_cam),
            intr.opengl_projection(cam.near_m, cam.far_m, offset), lightDirection=sun_enu,
            lightColor=(1.0, 0.98, 0.92), lightAmbientCoeff=0.45, lightDiffuseCoeff=0.6,
            lightSpecularCoeff=0.05, shadow=0, renderer=renderer, physicsClientId=client)
        shape = (intr.height, intr.width)
        return (np.asarray(rgba, np.uint8).reshape(*shape, 4), np.asarray(depth, np.float32)
                .reshape(shape), np.asarray(seg, np.int32).reshape(shape))

    def _cull(self, pose: CameraPose, intr: Intrinsics) -> None:
        """Hide (alpha 0, which TinyRenderer and EGL skip entirely) the objects whose
        bounding sphere is outside the view frustum: out-of-view triangles cost
        TinyRenderer ~0.2 µs each, a whole frame's worth for a large world."""
        if not len(self._sphere_r):
            return
        pc = pose.to_camera(self._sphere_c)
        r = self._sphere_r
        m = 2.0  # px of margin
        planes = np.array([[1.0, 0.0, (intr.cx + m) / intr.fx],
                           [-1.0, 0.0, (intr.width - intr.cx + m) / intr.fx],
                           [0.0, 1.0, (intr.cy + m) / intr.fy],
                           [0.0, -1.0, (intr.height - intr.cy + m) / intr.fy]])
        planes /= np.linalg.norm(planes, axis=1, keepdims=True)
        inside = (pc @ planes.T > -r[:, None]).all(axis=1)
        inside &= (pc[:, 2] + r > self.camera.near_m) & (pc[:, 2] - r < self.camera.far_m)
        for i in np.flatnonzero(inside != self._shown):
            pb.changeVisualShape(self.objects[i].body_id, -1,
                                 rgbaColor=(1, 1, 1, 1 if inside[i] else 0),
                                 physicsClientId=self.client)
        self._shown = inside

    def render(self, pose: CameraPose, intrinsics: Intrinsics | None = None,
               ground_truth: bool = True) -> Render:
        """Render the world from ``pose`` (teleport: nothing moves, no physics).

        ``ground_truth``: also fill ``Render.targets`` for every target whose 3D
        box is in front of the camera (costs one small extra render per target
        in view).
        """
        intr = intrinsics or self.intrinsics
        if pose.pos_ned_m[2] >= -0.05:
            raise ValueError(f"camera must be above the ground (down < -0.05 m), got "
                             f"pos_ned_m {pose.pos_ned_m}")
        self._cull(pose, intr)
        rgba, zbuf, seg = self._raw(self.client, pose, intr)
        out = self.ground.render(intr, pose.pos_ned_m, np.array(quat_to_matrix(pose.q_ned_cam)))
        obj_mask = seg >= 0
        if obj_mask.any():
            near, far = self.camera.near_m, self.camera.far_m
            z = zbuf[obj_mask]
            # depth buffer → distance along the ray (the ray has unit z in the optical frame)
            dist = (far * near / (far - (far - near) * z)) * self.ground.ray_norm(intr)[obj_mask]
            out[obj_mask] = self.ground.haze(rgba[obj_mask, :3].astype(np.float32) / 255, dist)
        # every term above is already in [0, 1]: no clip needed
        np.multiply(out, 255, out=out)
        out += 0.5
        image = out.astype(np.uint8)
        shot = Render(image, pose, intr, seg, zbuf, self.camera.near_m,
                      self.camera.far_m)
        if ground_truth:
            shot.targets = [t for t in (self._truth(tg, shot) for tg in self.targets) if t]
        return shot

    def target_mask(self, target_id: int, pose: CameraPose,
                    intrinsics: Intrinsics | None = None) -> np.ndarray:
        """(H, W) bool: the pixels target ``target_id`` covers from ``pose`` when
        nothing else is in the scene (its unoccluded silhouette)."""
        intr = intrinsics or self.intrinsics
        g, gbody = self._ghost(self.targets[target_id])
        return self._raw(g, pose, intr)[2] == gbody

    def _truth(self, target: Target, shot: Render) -> TargetTruth | None:
        from vantage_shared.camera_model import project

        intr, pose = shot.intrinsics, shot.pose
        uv, z = project(target.corners_ned(), pose, intr)
        dist = float(np.linalg.norm(np.subtract(target.center_ned_m, pose.pos_ned_m)))
        if (z <= self.camera.near_m).all():
            return None
        truncated = True
        if (z > self.camera.near_m).all():
            truncated = bool(uv[:, 0].min() < 0 or uv[:, 1].min() < 0
                             or uv[:, 0].max() > intr.width or uv[:, 1].max() > intr.height)
            u0 = int(max(0, math.floor(uv[:, 0].min()) - 2))
            v0 = int(max(0, math.floor(uv[:, 1].min()) - 2))
            u1 = int(min(intr.width, math.ceil(uv[:, 0].max()) + 2))
            v1 = int(min(intr.height, math.ceil(uv[:, 1].max()) + 2))
        else:  # the box straddles the camera plane: look at the whole image
            u0, v0, u1, v1 = 0, 0, intr.width, intr.height
        if u1 <= u0 or v1 <= v0:
            return None
        vis_mask = shot.segmentation == target.body_id
        visible = int(vis_mask.sum())
        g, gbody = self._ghost(target)
        _, _, gseg = self._raw(g, pose, intr.crop(u0, v0, u1 - u0, v1 - v0))
        full_mask = gseg == gbody
        full = int(full_mask.sum())
        if full == 0 and visible == 0:
            return None
        return TargetTruth(
            target_id=target.target_id, cls=target.cls,
            box3d_center_ned_m=target.center_ned_m, box3d_size_m=target.size_m,
            box3d_yaw_rad=target.yaw_rad, distance_m=dist, visible_pixels=visible,
            full_pixels=max(full, visible),
            visible_fraction=visible / max(full, visible),
            bbox_xyxy=_bbox(vis_mask), full_bbox_xyxy=_bbox(full_mask, u0, v0),
            truncated=truncated,
            in_frame_fraction=(self._in_frame_fraction(g, gbody, uv, pose, intr)
                               if truncated and (z > self.camera.near_m).all() else
                               None if truncated else 1.0))

    def _in_frame_fraction(self, ghost: int, gbody: int, uv: np.ndarray, pose: CameraPose,
                           intr: Intrinsics, max_side_px: int = 256) -> float:
        """The share of a truncated target's whole silhouette inside the image.

        The ghost (the target alone) is rendered into a window covering its
        projected 3D box, past the image border, scaled down so that the
        window's longer side is at most ``max_side_px``; each window pixel's
        centre, mapped back to image pixels, says whether it is in the frame."""
        u0, v0 = math.floor(uv[:, 0].min()) - 2, math.floor(uv[:, 1].min()) - 2
        u1, v1 = math.ceil(uv[:, 0].max()) + 2, math.ceil(uv[:, 1].max()) + 2
        k = min(1.0, max_side_px / max(u1 - u0, v1 - v0))
        w, h = max(1, math.ceil((u1 - u0) * k)), max(1, math.ceil((v1 - v0) * k))
        window = Intrinsics(w, h, intr.fx * k, intr.fy * k, (intr.cx - u0) * k,
                            (intr.cy - v0) * k)
        rows, cols = np.nonzero(self._raw(ghost, pose, window)[2] == gbody)
        if len(rows) == 0:
            return 1.0
        u = u0 + (cols + 0.5) / k
        v = v0 + (rows + 0.5) / k
        inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        return float(inside.mean())

    # ------------------------------------------------------------ lifetime

    def close(self) -> None:
        for g, _ in self._ghosts.values():
            if pb.isConnected(physicsClientId=g):
                pb.disconnect(physicsClientId=g)
        self._ghosts.clear()
        if getattr(self, "_obj_tmp", None) is not None:
            self._obj_tmp.cleanup()
            self._obj_tmp = None
        for attr in ("client", "collision_client"):
            cid = getattr(self, attr, None)
            if cid is not None and pb.isConnected(physicsClientId=cid):
                pb.disconnect(physicsClientId=cid)
            setattr(self, attr, None)

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def summary(self) -> dict:
        kinds: dict[str, int] = {}
        for o in self.objects:
            kinds[o.kind] = kinds.get(o.kind, 0) + 1
        return {"name": self.config.name, "seed": self.seed, "objects": kinds,
                "triangles": int(sum(o.model.mesh.n_triangles for o in self.objects)),
                "sun_dir_ned": [round(x, 3) for x in self.sun_dir_ned]}


# ---------------------------------------------------------------- layouts


class Layout(list):
    """A list of :class:`ObjectSpec` plus the parking lots drawn on the ground."""

    lots: list[dict]


FOOTPRINT_M = {"car": 2.6, "person": 0.5, "tree": 1.2, "hedge": 1.0, "wall": 0.6,
               "building": 5.0, "distractor": 0.7}


def _jitter(rng: np.random.Generator, c, k: float):
    return tuple(float(x) for x in np.clip(np.asarray(c) + rng.uniform(-k, k, 3), 0, 1))


def layout(cfg: WorldConfig, rng: np.random.Generator) -> Layout:
    """Draw a layout: targets, occluders next to some of them, then clutter.
    ``cfg`` is one world's config (:meth:`WorldConfig.for_seed`)."""
    if isinstance(cfg.car_layout, list) or isinstance(cfg.ground.base, list):
        raise ValueError("layout() takes one world's config: call cfg.for_seed(seed) first")
    out = Layout()
    out.lots = []
    placed: list[tuple[float, float, float]] = []  # n, e, radius

    def free(n: float, e: float, r: float) -> bool:
        if math.hypot(n, e) < cfg.clear_radius_m + r:
            return False
        if math.hypot(n, e) > cfg.extent_m - r - 1:
            return False
        return all(math.hypot(n - pn, e - pe) >= r + pr for pn, pe, pr in placed)

    def random_spot(r: float, tries: int = 200) -> tuple[float, float] | None:
        for _ in range(tries):
            rad = cfg.spawn_radius_m * math.sqrt(rng.random())
            a = rng.uniform(0, 2 * math.pi)
            n, e = rad * math.cos(a), rad * math.sin(a)
            if free(n, e, r):
                return n, e
        return None

    def add(kind: str, style: str, n: float, e: float, yaw: float, **kw) -> ObjectSpec:
        spec = ObjectSpec(kind, style, (float(n), float(e)), float(yaw), **kw)
        out.append(spec)
        placed.append((n, e, FOOTPRINT_M[kind]))
        return spec

    st = cfg.styles
    pinned = [o for o in cfg.objects]
    for o in pinned:
        placed.append((o.pos_ne_m[0], o.pos_ne_m[1], FOOTPRINT_M[o.kind]))

    # cars
    n_cars = cfg.population.cars
    car_spots: list[tuple[float, float, float]] = []
    if cfg.car_layout == "rows" and n_cars:
        bays_per_row = max(3, math.ceil(n_cars * 1.4 / 2))
        lot_len, bay_w, bay_l = bays_per_row * 2.8, 2.8, 5.4
        for _ in range(200):
            center = np.array(rng.uniform(-0.6, 0.6, 2)) * cfg.spawn_radius_m
            lot_r = math.hypot(lot_len, 2 * bay_l + 6) / 2
            if free(center[0], center[1], lot_r):
                break
        yaw = rng.uniform(0, math.pi)
        c, s = math.cos(yaw), math.sin(yaw)
        along, across = np.array([c, s]), np.array([-s, c])
        markings = []
        bays = []
        for side in (-1, 1):
            for i in range(bays_per_row):
                x = (i - (bays_per_row - 1) / 2) * bay_w
                p = center + along * x + across * side * (bay_l / 2 + 3.0)
                bays.append((p[0], p[1], yaw + math.pi / 2 * side))
            for i in range(bays_per_row + 1):
                x = (i - bays_per_row / 2) * bay_w
                p = center + along * x + across * side * (bay_l / 2 + 3.0)
                markings.append({"center": tuple(p), "size": (0.12, bay_l)})
        out.lots.append({"center": tuple(center), "size": (lot_len + 2, 2 * bay_l + 8),
                         "yaw": yaw, "markings": markings})
        lot_r = math.hypot(lot_len, 2 * bay_l + 6) / 2
        placed.append((center[0], center[1], lot_r))
        order = rng.permutation(len(bays))[:n_cars]
        for k in order:
            bn, be, byaw = bays[k]
            flip = math.pi if rng.random() < 0.5 else 0.0
            car_spots.append((bn, be, byaw + flip + rng.normal(0, 0.05)))
    else:
        for _ in range(n_cars):
            spot = random_spot(FOOTPRINT_M["car"])
            if spot:
                car_spots.append((spot[0], spot[1], rng.uniform(-math.pi, math.pi)))
                placed.append((spot[0], spot[1], FOOTPRINT_M["car"]))
    targets = []
    for n, e, yaw in car_spots:
        style = st.car_styles[rng.integers(len(st.car_styles))]
        color = _jitter(rng, st.car_colors[rng.integers(len(st.car_colors))],
                        st.car_color_jitter)
        spec = ObjectSpec("car", style, (float(n), float(e)), float(yaw), color=color)
        out.append(spec)
        targets.append(spec)
    cars = list(targets)
    beside = cfg.population.persons_beside_cars
    for _ in range(cfg.population.persons):
        # (no draw at share 0, so the worlds of configs without it are unchanged)
        spot = None
        if beside > 0 and cars and rng.random() < beside:
            spot = _beside_car(cars[rng.integers(len(cars))], cars, out, cfg, rng)
        if spot is None:
            spot = random_spot(FOOTPRINT_M["person"] + 0.5)
        if spot is None:
            continue
        child = rng.random() < st.child_fraction
        h = rng.uniform(*(st.child_height_m if child else st.person_height_m))
        pose = "walking" if rng.random() < st.walking_fraction else "standing"
        spec = add("person", pose, spot[0], spot[1], rng.uniform(-math.pi, math.pi),
                   color=_jitter(rng, st.shirt_colors[rng.integers(len(st.shirt_colors))], 0.06),
                   trousers=_jitter(rng, st.trouser_colors[rng.integers(len(st.trouser_colors))],
                                    0.04), height_m=h)
        targets.append(spec)
    # occluders beside targets, across the line from one bearing
    occ = cfg.occlusion
    for spec in targets:
        if rng.random() >= occ.fraction or not occ.kinds:
            continue
        kind = occ.kinds[rng.integers(len(occ.kinds))]
        tn, te = spec.pos_ne_m
        half = 2.4 if spec.kind == "car" else 0.3
        for _ in range(20):
            bearing = rng.uniform(-math.pi, math.pi)
            d = half + rng.uniform(*occ.distance_m)
            n, e = tn + d * math.cos(bearing), te + d * math.sin(bearing)
            if free(n, e, 0.6):
                style = st.tree_styles[rng.integers(len(st.tree_styles))] if kind == "tree" \
                    else kind
                # hedges and walls run across the bearing, so they hide the target from it
                add(kind, style, n, e, bearing + math.pi / 2)
                break
    # clutter
    counts = [("tree", cfg.population.trees), ("hedge", cfg.population.hedges),
              ("wall", cfg.population.walls), ("building", cfg.population.buildings),
              ("distractor", cfg.population.distractors)]
    for kind, count in counts:
        for _ in range(count):
            spot = random_spot(FOOTPRINT_M[kind])
            if spot is None:
                continue
            if kind == "tree":
                style = st.tree_styles[rng.integers(len(st.tree_styles))]
            elif kind == "distractor":
                style = st.distractor_styles[rng.integers(len(st.distractor_styles))]
            else:
                style = kind
            add(kind, style, spot[0], spot[1], rng.uniform(-math.pi, math.pi))
    for o in pinned:
        out.append(_pinned_spec(o, cfg, rng))
    wanted = {"car": cfg.population.cars, "person": cfg.population.persons,
              "tree": cfg.population.trees, "distractor": cfg.population.distractors,
              "building": cfg.population.buildings}
    for kind, n in wanted.items():
        got = sum(1 for sp in out if sp.kind == kind) - sum(1 for o in pinned if o.kind == kind)
        if got < n:
            log.warning("world %s: placed %d of %d %ss (no free room within spawn_radius_m)",
                        cfg.name, got, n, kind)
    return out


def _car_frame_xy(car: ObjectSpec, n: float, e: float) -> tuple[float, float]:
    """(n, e) in ``car``'s frame: x along its heading, y to its side."""
    dn, de = n - car.pos_ne_m[0], e - car.pos_ne_m[1]
    c, s = math.cos(car.yaw_rad), math.sin(car.yaw_rad)
    return dn * c + de * s, -dn * s + de * c


def _beside_car(car: ObjectSpec, cars: list[ObjectSpec], out: list[ObjectSpec],
                cfg: WorldConfig, rng: np.random.Generator) -> tuple[float, float] | None:
    """A spot 0.4-1.5 m from one of ``car``'s four sides, clear of the other
    cars' bodies by 0.6 m and of the persons already placed by 0.8 m; None after
    20 tries (the caller then places the person anywhere). In car-park rows the
    cars stand 1 m apart, so there the spot lands at a car's front or back, not
    in the gap between two (where a person would be hidden from most views)."""
    def half_lw(spec: ObjectSpec) -> tuple[float, float]:
        d = M.CAR_STYLES[spec.style]
        return d["L"] * 1.05 / 2, d["W"] * 1.05 / 2  # the meshes vary size by 5 %

    length, width = half_lw(car)
    c, s = math.cos(car.yaw_rad), math.sin(car.yaw_rad)
    persons = [o.pos_ne_m for o in out if o.kind == "person"]
    for _ in range(20):
        side = 1 if rng.random() < 0.5 else -1
        gap = rng.uniform(0.4, 1.5)
        if rng.random() < 0.5:  # beside it, anywhere along its length
            x, y = rng.uniform(-0.9, 0.9) * length, side * (width + gap)
        else:  # before or behind it
            x, y = side * (length + gap), rng.uniform(-0.9, 0.9) * width
        n = car.pos_ne_m[0] + x * c - y * s
        e = car.pos_ne_m[1] + x * s + y * c
        if not cfg.clear_radius_m + 0.5 <= math.hypot(n, e) <= cfg.extent_m - 1.5:
            continue
        if any(math.hypot(n - pn, e - pe) < 0.8 for pn, pe in persons):
            continue
        clear = True
        for other in cars:
            (hl, hw), (ox, oy) = half_lw(other), _car_frame_xy(other, n, e)
            if other is not car and abs(ox) < hl + 0.6 and abs(oy) < hw + 0.6:
                clear = False
                break
        if clear:
            return n, e
    return None


def _pinned_spec(o: ObjectConfig, cfg: WorldConfig, rng: np.random.Generator) -> ObjectSpec:
    st = cfg.styles
    style = o.style
    if style is None:
        style = {"car": st.car_styles[0], "person": "standing", "tree": st.tree_styles[0],
                 "distractor": st.distractor_styles[0]}.get(o.kind, o.kind)
    color = o.color
    if color is None and o.kind == "car":
        color = st.car_colors[0]
    if color is None and o.kind == "person":
        color = st.shirt_colors[0]
    height = o.height_m if o.height_m is not None else (1.75 if o.kind == "person" else None)
    return ObjectSpec(o.kind, style, o.pos_ne_m, math.radians(o.yaw_deg), color=color,
                      height_m=height, trousers=st.trouser_colors[0])


def build_model(spec: ObjectSpec, cfg: WorldConfig, rng: np.random.Generator) -> M.Model:
    st = cfg.styles
    builders = {
        "car": lambda: M.car(spec.style, spec.color or st.car_colors[0], rng),
        "person": lambda: M.person(spec.height_m or 1.75, spec.style,
                                   spec.color or st.shirt_colors[0],
                                   spec.trousers or st.trouser_colors[0], rng),
        "tree": lambda: M.tree(spec.style, rng, st.greens),
        "hedge": lambda: M.hedge(rng, st.greens),
        "wall": lambda: M.wall(rng, st.wall_colors, spec.height_m),
        "building": lambda: M.building(rng, st.building_colors),
        "distractor": lambda: M.distractor(spec.style, rng),
    }
    return builders[spec.kind]()


__all__ = ["ObjectSpec", "Render", "Target", "TargetTruth", "World", "layout"]
