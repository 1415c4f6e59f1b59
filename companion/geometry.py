"""Geometry of active perception, all in the local NED frame (m, rad).

* :func:`localise`: the target's position from its box and the camera pose — the
  ray through the box centre meets the horizontal plane at the target's
  half-height (the ground is flat, ``d = 0`` at home); the box's pixel height is
  then checked against the class's size prior at that range.
* :class:`TargetTrack`: a smoothed estimate (median of recent fixes, outliers
  rejected).
* :func:`proposal_waypoints`: a navigation proposal (rotation around the target,
  + clockwise seen from above; translation along the line of sight, − approach)
  as a1…a4 and the end, from :func:`perception.navigation.viewpoints.trajectory`, each with
  the yaw and gimbal pitch that keep the target centred.
* :func:`ground_swath_m`: how wide a strip of ground the camera sees across its
  direction of view (a search pattern's lane spacing).
* :class:`Geofence`: a cylinder around home and an altitude band; waypoints
  are clipped into it and each clip is described (the caller logs it).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass

import numpy as np

from perception.navigation.viewpoints import trajectory
from vantage_shared.camera_model import CameraPose, Intrinsics
from vantage_shared.frames import quat_rotate

#: typical object heights (m) for the size check
SIZE_PRIOR_HEIGHT_M = {"car": 1.5, "person": 1.75}


@dataclass(frozen=True)
class TargetFix:
    pos_ned_m: tuple[float, float, float]  # the target's centre
    range_m: float  # camera to target
    size_ratio: float  # box height / the height the size prior predicts at that range
    consistent: bool  # size_ratio within the tolerance


def pixel_ray_ned(pose: CameraPose, intr: Intrinsics, u: float, v: float) -> np.ndarray:
    """Unit direction (NED) of the ray through pixel ``(u, v)`` (pixel-edge coordinates)."""
    d_cam = ((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0)
    d = np.asarray(quat_rotate(pose.q_ned_cam, d_cam), dtype=float)
    return d / np.linalg.norm(d)


def localise(box_xyxy, pose: CameraPose, intr: Intrinsics, height_m: float,
             ground_d_m: float = 0.0, size_tolerance: float = 2.5) -> TargetFix | None:
    """Where the target is, from its box: None when the ray through the box centre
    does not go down towards the target's plane (a box above the horizon)."""
    if not height_m > 0:
        raise ValueError(f"height_m must be > 0, got {height_m}")
    x1, y1, x2, y2 = (float(b) for b in box_xyxy)
    if not (x2 > x1 and y2 > y1):
        raise ValueError(f"box must satisfy x1 < x2, y1 < y2, got {box_xyxy}")
    ray = pixel_ray_ned(pose, intr, (x1 + x2) / 2, (y1 + y2) / 2)
    plane_d = ground_d_m - height_m / 2
    eye = np.asarray(pose.pos_ned_m, dtype=float)
    if ray[2] <= 1e-6 or eye[2] >= plane_d:
        return None
    s = (plane_d - eye[2]) / ray[2]
    p = eye + s * ray
    depth = float(np.asarray(pose.to_camera(p[None, :]))[0, 2])
    expected_px = intr.fy * height_m / depth
    ratio = (y2 - y1) / expected_px
    ok = 1.0 / size_tolerance <= ratio <= size_tolerance
    return TargetFix((float(p[0]), float(p[1]), float(p[2])), float(s), float(ratio), ok)


class TargetTrack:
    """Median of the last ``window`` consistent fixes; a fix farther than
    ``gate_m`` from the current estimate is rejected once an estimate exists."""

    def __init__(self, window: int = 7, gate_m: float = 6.0):
        self.fixes: deque[tuple[float, float, float]] = deque(maxlen=window)
        self.gate_m = gate_m
        self.rejected = 0

    @property
    def estimate(self) -> tuple[float, float, float] | None:
        if not self.fixes:
            return None
        return tuple(statistics.median(f[i] for f in self.fixes) for i in range(3))

    def add(self, fix: TargetFix | None) -> bool:
        if fix is None or not fix.consistent:
            self.rejected += 1
            return False
        est = self.estimate
        if est is not None and len(self.fixes) >= 3 and math.dist(est, fix.pos_ned_m) > self.gate_m:
            self.rejected += 1
            return False
        self.fixes.append(fix.pos_ned_m)
        return True


@dataclass(frozen=True)
class Waypoint:
    name: str  # "a1" ... "a4", "end"
    pos_ned_m: tuple[float, float, float]
    yaw_rad: float  # facing the target
    gimbal_pitch_rad: float  # looking at the target's centre (negative down)
    angle_rad: float  # bearing target -> camera
    radius_m: float  # horizontal distance to the target


def ground_swath_m(altitude_m: float, pitch_down_rad: float, intr: Intrinsics) -> float:
    """Width of flat ground the camera sees across its view, at the image's
    bottom row (the narrowest, for a camera pitched down by less than 90°;
    at 90°, nadir, every row is as wide): ``2 h tan(hfov/2) / (sin θ + tan(vfov/2) cos θ)``.

    ``altitude_m`` above the ground, ``pitch_down_rad`` in [0, π/2] (positive down;
    level still sees the ground at the bottom row), the camera level across."""
    if not (math.isfinite(altitude_m) and altitude_m > 0):
        raise ValueError(f"altitude_m must be > 0, got {altitude_m}")
    if not 0 <= pitch_down_rad <= math.pi / 2 + 1e-9:
        raise ValueError(f"pitch_down_rad must be in [0, pi/2], got {pitch_down_rad}")
    u_edge = intr.width / (2 * intr.fx)  # tan(hfov / 2)
    v_edge = intr.height / (2 * intr.fy)  # tan(vfov / 2)
    return 2 * altitude_m * u_edge / (math.sin(pitch_down_rad)
                                      + v_edge * math.cos(pitch_down_rad))


def bearing_and_radius(target_ned_m, pos_ned_m) -> tuple[float, float]:
    """Bearing from the target to ``pos`` (0 north, +pi/2 east) and horizontal distance."""
    dn, de = pos_ned_m[0] - target_ned_m[0], pos_ned_m[1] - target_ned_m[1]
    return math.atan2(de, dn), math.hypot(dn, de)


def look_angles(pos_ned_m, target_ned_m) -> tuple[float, float]:
    """Yaw and pitch (rad, negative down) that point the camera from ``pos`` at ``target``."""
    dn, de = target_ned_m[0] - pos_ned_m[0], target_ned_m[1] - pos_ned_m[1]
    dd = target_ned_m[2] - pos_ned_m[2]
    return math.atan2(de, dn), -math.atan2(dd, math.hypot(dn, de))


def proposal_waypoints(target_ned_m, camera_pos_ned_m, rotation_rad: float,
                       translation_m: float, altitude_d_m: float | None = None,
                       n_intermediate: int = 4, min_radius_m: float = 3.0) -> list[Waypoint]:
    """a1…a{n} and the end of the arc-then-radial path of a proposal, at the
    camera's altitude (or ``altitude_d_m``, NED down)."""
    for name, x in (("rotation_rad", rotation_rad), ("translation_m", translation_m)):
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {x}")
    angle, radius = bearing_and_radius(target_ned_m, camera_pos_ned_m)
    if radius < 0.5:
        raise ValueError("the camera is above the target: no bearing to rotate around")
    d = camera_pos_ned_m[2] if altitude_d_m is None else altitude_d_m
    pts = trajectory(angle, radius, rotation_rad, translation_m, n_intermediate,
                     min_radius_m=min_radius_m)
    out = []
    for k, (a, r) in enumerate(pts):
        pos = (target_ned_m[0] + r * math.cos(a), target_ned_m[1] + r * math.sin(a), d)
        yaw, pitch = look_angles(pos, target_ned_m)
        name = "end" if k == len(pts) - 1 else f"a{k + 1}"
        out.append(Waypoint(name, pos, yaw, pitch, a, r))
    return out


@dataclass(frozen=True)
class Geofence:
    """A cylinder of ``radius_m`` around home and ``[min_alt_m, max_alt_m]`` above it."""

    radius_m: float = 80.0
    min_alt_m: float = 3.0
    max_alt_m: float = 40.0

    def __post_init__(self):
        if not (self.radius_m > 0 and 0 <= self.min_alt_m < self.max_alt_m):
            raise ValueError("geofence needs radius_m > 0 and 0 <= min_alt_m < max_alt_m")

    def clip(self, pos_ned_m) -> tuple[tuple[float, float, float], list[str]]:
        """The nearest point inside the fence, and what was clipped (empty: nothing)."""
        n, e, d = (float(x) for x in pos_ned_m)
        why = []
        r = math.hypot(n, e)
        if r > self.radius_m:
            n, e = n * self.radius_m / r, e * self.radius_m / r
            why.append(f"horizontal distance {r:.1f} m > fence {self.radius_m:.1f} m")
        alt = -d
        if alt < self.min_alt_m:
            why.append(f"altitude {alt:.1f} m < {self.min_alt_m:.1f} m")
            d = -self.min_alt_m
        elif alt > self.max_alt_m:
            why.append(f"altitude {alt:.1f} m > {self.max_alt_m:.1f} m")
            d = -self.max_alt_m
        return (n, e, d), why
