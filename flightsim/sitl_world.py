"""The world and the camera attached to ``vantage sim`` (``--world NAME``).

:func:`attach_world` loads the pybullet world, then adds to the SITL loop

* a :class:`~flightsim.video.CameraStreamer` (stamped frames on UDP, 5600 by
  default, stamped with the sim clock that MAVLink's ``time_boot_ms`` /
  ``time_usec`` also carry),
* a :class:`~flightsim.collision.CollisionChecker` (a crash is reported to the
  commander, which disarms and says so),
* :class:`MavlinkCameraInfo` as ``commander.camera_info``, so
  CAMERA_INFORMATION / VIDEO_STREAM_INFORMATION are answered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .camera import DEFAULT_VIDEO_PORT, CameraConfig, CameraInfo
from .collision import CollisionChecker
from .video import CameraStreamer
from .world import World


def _chars(text: str, n: int) -> list[int]:
    data = text.encode()[:n]
    return list(data) + [0] * (n - len(data))


class MavlinkCameraInfo:
    """A :class:`~flightsim.commander.CameraInfoProvider` over a :class:`CameraInfo`:
    the keyword arguments of pymavlink's ``camera_information_encode`` and
    ``video_stream_information_encode`` (mm, deg, Hz as MAVLink has them)."""

    CAP_HAS_VIDEO_STREAM = 256  # CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM

    def __init__(self, info: CameraInfo):
        self.info = info

    def camera_information(self) -> dict:
        i = self.info
        return dict(time_boot_ms=0, vendor_name=_chars(i.vendor_name, 32),
                    model_name=_chars(i.model_name, 32), firmware_version=1,
                    focal_length=float(i.focal_length_mm),
                    sensor_size_h=float(i.sensor_size_h_mm),
                    sensor_size_v=float(i.sensor_size_v_mm),
                    resolution_h=int(i.resolution_h), resolution_v=int(i.resolution_v),
                    lens_id=0, flags=self.CAP_HAS_VIDEO_STREAM, cam_definition_version=0,
                    cam_definition_uri=b"")

    def video_stream_information(self) -> dict:
        i = self.info
        # VIDEO_STREAM_TYPE_RTPUDP (1) is the nearest MAVLink type for a UDP stream;
        # the encoding is named in the stream name.
        return dict(stream_id=1, count=1, type=1, flags=1, framerate=float(i.framerate_hz),
                    resolution_h=int(i.resolution_h), resolution_v=int(i.resolution_v),
                    bitrate=0, rotation=0, hfov=int(round(i.hfov_deg)),
                    name=f"vantage-{i.encoding}".encode()[:32], uri=i.stream_uri.encode()[:160])


@dataclass
class AttachedWorld:
    world: World
    streamer: CameraStreamer
    collisions: CollisionChecker

    def close(self) -> None:
        self.streamer.close()
        self.world.close()


def attach_world(sitl, name_or_path: str | Path, seed: int = 0,
                 camera_pitch_deg: float | None = None,
                 video_dests: list[tuple[str, int]] | None = None) -> AttachedWorld:
    """Load the world and attach its camera streamer, collision checker and
    camera information to ``sitl`` (a :class:`~flightsim.sitl.Sitl`)."""
    camera = CameraConfig()
    if camera_pitch_deg is not None:
        if not (math.isfinite(camera_pitch_deg) and -90 <= camera_pitch_deg <= 30):
            raise ValueError(f"--camera-pitch must be in [-90, 30] deg, got {camera_pitch_deg}")
        camera = camera.model_copy(update={"gimbal_pitch_deg": float(camera_pitch_deg)})
    world = World.load(name_or_path, seed=seed, camera=camera)
    try:
        dests = list(video_dests or [("127.0.0.1", DEFAULT_VIDEO_PORT)])
        streamer = CameraStreamer(world, dests=dests)
        collisions = CollisionChecker(world)
    except BaseException:
        world.close()
        raise
    sitl.add_observer(streamer)
    sitl.add_observer(collisions)
    sitl.commander.camera_info = MavlinkCameraInfo(streamer.camera_info)
    return AttachedWorld(world, streamer, collisions)
