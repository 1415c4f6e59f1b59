"""The world and the camera attached to ``vantage sim`` (``--world NAME``).

:func:`attach_world` loads the pybullet world, then adds to the SITL loop

* a :class:`~flightsim.camera.streamer.CameraStreamer` (stamped frames on UDP, 5600 by
  default, stamped with the sim clock that MAVLink's ``time_boot_ms`` /
  ``time_usec`` also carry),
* a :class:`~flightsim.world.collision.CollisionChecker` (a crash is reported to the
  commander, which disarms and says so),
* :class:`MavlinkCameraInfo` as ``commander.camera_info``, so
  CAMERA_INFORMATION / VIDEO_STREAM_INFORMATION are answered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from flightsim.camera.streamer import CameraStreamer
from flightsim.world.collision import CollisionChecker
from flightsim.world.scene import World
from vantage_shared.camera_model import DEFAULT_VIDEO_PORT, CameraConfig, CameraInfo


class MavlinkCameraInfo:
    """A :class:`~flightsim.autopilot.commander.CameraInfoProvider` over a :class:`CameraInfo`
    (whose ``*_fields`` methods hold the MAVLink units), stamped with the sim clock."""

    def __init__(self, info: CameraInfo, clock_us=None):
        self.info = info
        self.clock_us = clock_us  # () -> sim time in µs

    def camera_information(self) -> dict:
        now_ms = 0 if self.clock_us is None else int(self.clock_us() // 1000)
        return self.info.camera_information_fields(now_ms)

    def video_stream_information(self) -> dict:
        return self.info.video_stream_information_fields()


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
                 camera_fps: float | None = None,
                 video_dests: list[tuple[str, int]] | None = None,
                 render_worker: bool = False) -> AttachedWorld:
    """Load the world and attach its camera streamer, collision checker and
    camera information to ``sitl`` (a :class:`~flightsim.sitl.Sitl`)."""
    camera = CameraConfig()
    if camera_pitch_deg is not None:
        if not (math.isfinite(camera_pitch_deg) and -90 <= camera_pitch_deg <= 30):
            raise ValueError(f"--camera-pitch must be in [-90, 30] deg, got {camera_pitch_deg}")
        camera = camera.model_copy(update={"gimbal_pitch_deg": float(camera_pitch_deg)})
    if camera_fps is not None:
        if not (math.isfinite(camera_fps) and 0 < camera_fps <= 240):
            raise ValueError(f"--camera-fps must be in (0, 240], got {camera_fps}")
        camera = camera.model_copy(update={"fps": float(camera_fps)})
    world = World.load(name_or_path, seed=seed, camera=camera)
    try:
        dests = list(video_dests or [("127.0.0.1", DEFAULT_VIDEO_PORT)])
        streamer = CameraStreamer(world, dests=dests, worker=render_worker)
        collisions = CollisionChecker(world)
    except BaseException:
        world.close()
        raise
    sitl.add_observer(streamer)
    sitl.add_observer(collisions)
    sitl.commander.camera_info = MavlinkCameraInfo(streamer.camera_info,
                                                   lambda: sitl.sim.time_us)
    return AttachedWorld(world, streamer, collisions)
