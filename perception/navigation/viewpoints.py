"""Viewpoints around a target, navigation labels, and proposal trajectories.

A viewpoint is ``(angle_rad, radius_m)`` around the target on a circle at a
fixed altitude, the camera aimed at the target. ``angle_rad`` is the bearing
from the target to the camera in the local NED frame (0 = camera north of
the target, +pi/2 = east), so a *positive rotation moves the camera clockwise
seen from above* — "to the right", the paper's sign. A translation is a change
of radius along the line of sight: negative approaches.

The confidence manifold is a grid ``confidence[a, r]`` over ``angles_rad[a]``
× ``radii_m[r]`` (the paper: 76 × 65, radii up to 60 m). :func:`labels`
maps every viewpoint to the *nearest* viewpoint whose confidence reaches the
threshold, nearest by flight distance: an arc at the current radius plus the
radial leg, in metres. A viewpoint already above threshold gets "stay"; where
nothing reaches the threshold the label points to the best viewpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ViewpointGrid:
    """``n_angles`` angles over the full circle × ``n_radii`` radii in
    ``[min_radius_m, max_radius_m]``."""

    n_angles: int = 76
    n_radii: int = 65
    min_radius_m: float = 4.0
    max_radius_m: float = 60.0

    def __post_init__(self):
        if self.n_angles < 2 or self.n_radii < 1:
            raise ValueError("a grid needs >= 2 angles and >= 1 radius")
        if not (0 < self.min_radius_m <= self.max_radius_m):
            raise ValueError("radii must satisfy 0 < min_radius_m <= max_radius_m")

    @property
    def angles_rad(self) -> np.ndarray:
        return np.arange(self.n_angles) * (2.0 * math.pi / self.n_angles)

    @property
    def radii_m(self) -> np.ndarray:
        return np.linspace(self.min_radius_m, self.max_radius_m, self.n_radii)

    def to_dict(self) -> dict:
        return {"n_angles": self.n_angles, "n_radii": self.n_radii,
                "min_radius_m": self.min_radius_m, "max_radius_m": self.max_radius_m}


def wrap_angle(a):
    """Wrap to (-pi, pi]."""
    return -((-np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi)


def flight_distance_m(radius_m, d_angle_rad, d_radius_m):
    """Arc at the current radius plus the radial leg (m)."""
    return np.abs(radius_m) * np.abs(d_angle_rad) + np.abs(d_radius_m)


@dataclass(frozen=True)
class Labels:
    """Per viewpoint ``[a, r]``: rotation (rad, + clockwise) and translation (m,
    − approach) to the nearest good viewpoint; ``stay`` where already good;
    ``reachable`` False where no viewpoint reached the threshold (label points
    at the best one instead)."""

    rotation_rad: np.ndarray
    translation_m: np.ndarray
    stay: np.ndarray
    reachable: np.ndarray
    threshold: float


def labels(confidence: np.ndarray, grid: ViewpointGrid, threshold: float = 0.9) -> Labels:
    """Navigation labels from a confidence manifold ``confidence[n_angles, n_radii]``."""
    conf = np.asarray(confidence, dtype=np.float64)
    if conf.shape != (grid.n_angles, grid.n_radii):
        raise ValueError(f"confidence must be {grid.n_angles}×{grid.n_radii}, got {conf.shape}")
    if not np.all(np.isfinite(conf)) or conf.min() < 0 or conf.max() > 1:
        raise ValueError("confidence must be finite and in [0, 1]")
    if not (0 < threshold <= 1):
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    ang, rad = grid.angles_rad, grid.radii_m
    A, R = np.meshgrid(ang, rad, indexing="ij")
    good = conf >= threshold
    reachable = bool(good.any())
    if reachable:
        ga, gr = A[good], R[good]
    else:  # nothing good: go to the best viewpoint(s)
        best = conf == conf.max()
        ga, gr = A[best], R[best]
    # [viewpoint, candidate] distances, chunked to bound memory
    src_a, src_r = A.reshape(-1), R.reshape(-1)
    rot = np.empty(src_a.shape)
    trans = np.empty(src_a.shape)
    chunk = max(1, 4_000_000 // max(len(ga), 1))
    for s in range(0, len(src_a), chunk):
        da = wrap_angle(ga[None, :] - src_a[s:s + chunk, None])
        dr = gr[None, :] - src_r[s:s + chunk, None]
        dist = flight_distance_m(src_r[s:s + chunk, None], da, dr)
        # ties: smallest distance, then smallest |rotation|, then approach first
        key = dist + 1e-9 * np.abs(da) + 1e-12 * dr
        j = np.argmin(key, axis=1)
        rows = np.arange(len(j))
        rot[s:s + chunk] = da[rows, j]
        trans[s:s + chunk] = dr[rows, j]
    rot = rot.reshape(conf.shape)
    trans = trans.reshape(conf.shape)
    stay = good.copy()
    rot[stay] = 0.0
    trans[stay] = 0.0
    return Labels(rot, trans, stay, np.full(conf.shape, reachable), threshold)


@dataclass(frozen=True)
class LabelNormalizer:
    """Maps (rotation rad, translation m) to (0, 1)² for a sigmoid output and back.

    ``rotation ∈ [-max_rotation_rad, +max_rotation_rad]``,
    ``translation ∈ [-max_translation_m, +max_translation_m]``, both affine.
    Saved in every navigation model's metadata.
    """

    max_rotation_rad: float = math.pi
    max_translation_m: float = 56.0

    def encode(self, rotation_rad, translation_m) -> np.ndarray:
        r = (np.asarray(rotation_rad) / self.max_rotation_rad + 1.0) / 2.0
        t = (np.asarray(translation_m) / self.max_translation_m + 1.0) / 2.0
        return np.clip(np.stack([r, t], axis=-1), 0.0, 1.0)

    def decode(self, y) -> tuple[np.ndarray, np.ndarray]:
        y = np.asarray(y, dtype=np.float64)
        return ((y[..., 0] * 2.0 - 1.0) * self.max_rotation_rad,
                (y[..., 1] * 2.0 - 1.0) * self.max_translation_m)

    def to_dict(self) -> dict:
        return {"max_rotation_rad": self.max_rotation_rad,
                "max_translation_m": self.max_translation_m}


def trajectory(angle_rad: float, radius_m: float, rotation_rad: float, translation_m: float,
               n_intermediate: int = 4, min_radius_m: float = 2.0) -> list[tuple[float, float]]:
    """Phase 3's path: the arc at the current radius, then the radial leg.

    Returns the viewpoints ``a1 … a{n}`` spaced evenly by flight distance along
    the path, then the end point: ``n_intermediate + 1`` ``(angle, radius)``.
    The end radius is clipped to ``min_radius_m``.
    """
    end_r = max(radius_m + translation_m, min_radius_m)
    arc = abs(radius_m * rotation_rad)
    radial = abs(end_r - radius_m)
    total = arc + radial
    points = []
    for k in range(1, n_intermediate + 2):
        s = total * k / (n_intermediate + 1)
        if total == 0.0:
            points.append((angle_rad, radius_m))
        elif s <= arc or radial == 0.0:  # (s may pass arc by a rounding error)
            s = min(s, arc)
            points.append((angle_rad + math.copysign(s / radius_m, rotation_rad), radius_m))
        else:
            frac = (s - arc) / radial
            points.append((angle_rad + rotation_rad, radius_m + frac * (end_r - radius_m)))
    return [(float(wrap_angle(a)), float(r)) for a, r in points]


def nearest_index(grid: ViewpointGrid, angle_rad: float, radius_m: float) -> tuple[int, int]:
    """Grid cell nearest to a viewpoint (angle wraps)."""
    step = 2.0 * math.pi / grid.n_angles
    a = int(round((angle_rad % (2.0 * math.pi)) / step)) % grid.n_angles
    r = int(np.argmin(np.abs(grid.radii_m - radius_m)))
    return a, r
