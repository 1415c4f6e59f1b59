"""The vehicle's camera: pinhole intrinsics, gimbal pose, what MAVLink says about it.

Conventions:

* Pixels: ``u`` right, ``v`` down, origin at the top-left *corner* of the
  image; pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``, so its centre is at
  ``(i + 0.5, j + 0.5)``. ``u = fx * x / z + cx``, ``v = fy * y / z + cy`` for a
  point ``(x, y, z)`` in the camera's optical frame (x right, y down, z forward).
* Camera pose: ``pos_ned_m`` (local NED from home) and ``q_ned_cam``, the
  attitude of the optical frame (``(w, x, y, z)``, optical → NED).
* Gimbal: under the body at ``mount_frd_m``; roll stabilised to 0, yaw locked
  to the body's yaw, pitch commanded (rad, negative = looking down, as MAVLink's
  gimbal manager).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from vantage_shared.configfile import StrictModel
from vantage_shared.frames import (
    Quat,
    Vec3,
    euler_to_quat,
    look_at_ned_optical,
    quat_ned_frd_to_ned_optical,
    quat_rotate,
    quat_rotate_inv,
    quat_to_euler,
)

DEFAULT_VIDEO_PORT = 5600


class CameraConfig(StrictModel):
    """The camera and its gimbal (defaults: a small 1/2.3" action-camera sensor)."""

    width_px: int = Field(420, ge=16, le=4096)
    height_px: int = Field(240, ge=16, le=4096)
    hfov_deg: float = Field(78.0, gt=5, lt=170, description="horizontal field of view")
    fps: float = Field(30.0, gt=0, le=240, description="frames per second of sim time")
    sensor_width_mm: float = Field(6.17, gt=0)
    gimbal_pitch_deg: float = Field(-20.0, ge=-90, le=30, description="when none is commanded")
    mount_frd_m: tuple[float, float, float] = (0.05, 0.0, 0.08)
    near_m: float = Field(0.1, gt=0)
    far_m: float = Field(400.0, gt=1)
    renderer: Literal["tiny", "egl"] = Field(
        "tiny", description="tiny: pybullet TinyRenderer (CPU); egl: OpenGL via the EGL plugin")
    stream_encoding: Literal["raw", "jpeg"] = Field(
        "raw", description="raw RGB8 (loopback: 0.3 ms to pack) or JPEG (remote links: "
                           "10x smaller, ~2 ms to encode and ~3 ms to decode at 420x240)")
    jpeg_quality: int = Field(90, ge=10, le=100)


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (see the module docstring for the convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_rad: float) -> Intrinsics:
        if not 0 < hfov_rad < math.pi:
            raise ValueError(f"hfov_rad must be in (0, pi), got {hfov_rad}")
        f = (width / 2) / math.tan(hfov_rad / 2)
        return cls(width, height, f, f, width / 2, height / 2)

    @property
    def hfov_rad(self) -> float:
        return 2 * math.atan(self.width / (2 * self.fx))

    @property
    def vfov_rad(self) -> float:
        return 2 * math.atan(self.height / (2 * self.fy))

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def crop(self, u0: int, v0: int, width: int, height: int) -> Intrinsics:
        """The intrinsics of the pixel window ``[u0, u0+width) x [v0, v0+height)``."""
        return Intrinsics(width, height, self.fx, self.fy, self.cx - u0, self.cy - v0)

    def opengl_projection(self, near_m: float, far_m: float,
                          sample_offset_px: tuple[float, float] = (0.0, 0.0)) -> list[float]:
        """OpenGL projection (16 floats, column-major) that reproduces this pinhole,
        image row 0 at the top, for pybullet's ``getCameraImage``.

        ``sample_offset_px``: where the rasteriser samples a pixel relative to its
        centre, in this module's pixel convention. OpenGL samples centres (0, 0);
        TinyRenderer samples at ``(+0.5, -0.5)`` (measured: see tests/test_world.py),
        and the principal point is shifted to compensate.
        """
        w, h = self.width, self.height
        cx, cy = self.cx - sample_offset_px[0], self.cy - sample_offset_px[1]
        a = -(far_m + near_m) / (far_m - near_m)
        b = -2 * far_m * near_m / (far_m - near_m)
        return [
            2 * self.fx / w, 0.0, 0.0, 0.0,
            0.0, 2 * self.fy / h, 0.0, 0.0,
            1 - 2 * cx / w, 2 * cy / h - 1, a, -1.0,
            0.0, 0.0, b, 0.0,
        ]  # fmt: skip


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where the camera is: ``pos_ned_m`` and optical attitude ``q_ned_cam``."""

    pos_ned_m: Vec3
    q_ned_cam: Quat

    @classmethod
    def look_at(cls, eye_ned_m: Sequence[float], target_ned_m: Sequence[float]) -> CameraPose:
        """Camera at ``eye_ned_m`` pointed at ``target_ned_m``, image x horizontal."""
        eye = tuple(float(x) for x in eye_ned_m)
        return cls(eye, look_at_ned_optical(eye, target_ned_m))  # type: ignore[arg-type]

    @classmethod
    def from_gimbal(cls, pos_ned_m: Sequence[float], yaw_rad: float,
                    pitch_rad: float) -> CameraPose:
        """A stabilised gimbal at ``pos_ned_m``: roll 0, ``yaw_rad`` from north,
        ``pitch_rad`` (negative down)."""
        q = quat_ned_frd_to_ned_optical(euler_to_quat(0.0, pitch_rad, yaw_rad))
        return cls(tuple(float(x) for x in pos_ned_m), q)  # type: ignore[arg-type]

    def to_camera(self, points_ned: np.ndarray) -> np.ndarray:
        """(N,3) NED points → (N,3) optical-frame points."""
        pts = np.asarray(points_ned, dtype=float).reshape(-1, 3) - np.asarray(self.pos_ned_m)
        r = np.array([quat_rotate_inv(self.q_ned_cam, e) for e in np.eye(3)]).T  # NED→cam
        return pts @ r.T


def camera_pose_from_vehicle(pos_ned_m: Sequence[float], q_ned_frd: Quat, pitch_rad: float,
                             mount_frd_m: Sequence[float] = (0.0, 0.0, 0.0)) -> CameraPose:
    """The gimbal camera's pose for a vehicle at ``pos_ned_m`` with attitude
    ``q_ned_frd``: mounted at ``mount_frd_m`` (body FRD), yaw locked to the body,
    roll stabilised, pitch ``pitch_rad``."""
    off = quat_rotate(q_ned_frd, mount_frd_m)
    pos = tuple(float(p) + o for p, o in zip(pos_ned_m, off, strict=True))
    yaw = quat_to_euler(q_ned_frd)[2]
    return CameraPose.from_gimbal(pos, yaw, pitch_rad)


def project(points_ned: np.ndarray, pose: CameraPose, intr: Intrinsics) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """Project (N,3) NED points: returns ``uv`` (N,2) pixels and ``depth`` (N,) m
    along the optical axis (points behind the camera have depth <= 0)."""
    pc = pose.to_camera(points_ned)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intr.fx * pc[:, 0] / z + intr.cx, intr.fy * pc[:, 1] / z + intr.cy], 1)
    return uv, z


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """What MAVLink's CAMERA_INFORMATION and VIDEO_STREAM_INFORMATION carry."""

    vendor_name: str
    model_name: str
    resolution_h: int
    resolution_v: int
    framerate_hz: float
    focal_length_mm: float
    sensor_size_h_mm: float
    sensor_size_v_mm: float
    hfov_deg: float
    vfov_deg: float
    stream_uri: str
    encoding: str  # "jpeg" or "raw" (see README, "Camera stream format")

    @classmethod
    def from_config(cls, cfg: CameraConfig, host: str = "127.0.0.1",
                    port: int = DEFAULT_VIDEO_PORT, encoding: str | None = None) -> CameraInfo:
        intr = intrinsics_of(cfg)
        mm_per_px = cfg.sensor_width_mm / cfg.width_px
        return cls(
            vendor_name="Vantage",
            model_name="SimCam420",
            resolution_h=cfg.width_px,
            resolution_v=cfg.height_px,
            framerate_hz=cfg.fps,
            focal_length_mm=intr.fx * mm_per_px,
            sensor_size_h_mm=cfg.sensor_width_mm,
            sensor_size_v_mm=cfg.height_px * mm_per_px,
            hfov_deg=math.degrees(intr.hfov_rad),
            vfov_deg=math.degrees(intr.vfov_rad),
            stream_uri=f"udp://{host}:{port}",
            encoding=encoding or cfg.stream_encoding,
        )


    # ------------------------------------------------------------ MAVLink fields

    def camera_information_fields(self, time_boot_ms: int) -> dict:
        """Keyword arguments for pymavlink's ``camera_information_send`` (or
        ``MAVLink_camera_information_message``): units as MAVLink wants them (mm)."""
        from pymavlink.dialects.v20 import common as mav

        def name(text: str) -> list[int]:
            return list(text.encode()[:32].ljust(32, b"\0"))

        return dict(
            time_boot_ms=int(time_boot_ms), vendor_name=name(self.vendor_name),
            model_name=name(self.model_name), firmware_version=0,
            focal_length=float(self.focal_length_mm), sensor_size_h=float(self.sensor_size_h_mm),
            sensor_size_v=float(self.sensor_size_v_mm), resolution_h=self.resolution_h,
            resolution_v=self.resolution_v, lens_id=0,
            flags=mav.CAMERA_CAP_FLAGS_CAPTURE_VIDEO | mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM,
            cam_definition_version=0, cam_definition_uri=b"")

    def video_stream_information_fields(self, stream_id: int = 1) -> dict:
        """Keyword arguments for ``video_stream_information_send``. MAVLink has no
        stream type for our own framing (README, "Camera stream format"): the type
        says UDP (``VIDEO_STREAM_TYPE_RTPUDP``, the nearest), the encoding says
        unknown, and the name and URI say what it is."""
        from pymavlink.dialects.v20 import common as mav

        bits_per_frame = self.resolution_h * self.resolution_v * 24 if self.encoding == "raw" \
            else self.resolution_h * self.resolution_v * 2.4  # JPEG q90: 30.7 KB measured
        return dict(
            stream_id=stream_id, count=1, type=mav.VIDEO_STREAM_TYPE_RTPUDP,
            flags=mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING, framerate=float(self.framerate_hz),
            resolution_h=self.resolution_h, resolution_v=self.resolution_v,
            bitrate=int(bits_per_frame * self.framerate_hz), rotation=0,
            hfov=int(round(self.hfov_deg)), name=f"vantage-{self.encoding}".encode()[:32],
            uri=self.stream_uri.encode()[:160], encoding=mav.VIDEO_STREAM_ENCODING_UNKNOWN)


def intrinsics_of(cfg: CameraConfig) -> Intrinsics:
    return Intrinsics.from_hfov(cfg.width_px, cfg.height_px, math.radians(cfg.hfov_deg))
