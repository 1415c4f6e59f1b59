"""The camera streamer: renders the gimbal camera at a fixed sim-time rate and
sends stamped frames (:mod:`vantage_shared.camera_stream`), as a step observer of the SITL.

::

    world = World.load("train", seed=7)
    cam = CameraStreamer(world)                  # 30 Hz of sim time, udp://127.0.0.1:5600
    loop.observers.append(cam)                   # the loop calls cam.on_step(sim, commander)
    cam.camera_info                              # for CAMERA_INFORMATION / VIDEO_STREAM_INFORMATION

The gimbal pitch is read from ``commander.gimbal_pitch_rad`` when the
commander has it (DO_GIMBAL_MANAGER_PITCHYAW sets it), else the configured
``gimbal_pitch_deg``. Yaw follows the body, roll is stabilised to 0. On the
ground the mount sits at about ground level; the camera is then rendered from
``MIN_CAMERA_HEIGHT_M`` up, and the frame carries that pose.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable

from flightsim.world.scene import Render, World
from vantage_shared.camera_model import (
    DEFAULT_VIDEO_PORT,
    CameraInfo,
    CameraPose,
    camera_pose_from_vehicle,
)
from vantage_shared.camera_stream import MAX_DATAGRAM, FrameSender, encode_frame


def _worker_main(conn, world_cfg: dict, seed: int, camera_cfg: dict, dests, encoding: str,
                 max_datagram: int) -> None:
    from flightsim.world.world_config import WorldConfig
    from vantage_shared.camera_model import CameraConfig
    from vantage_shared.camera_stream import encode_frame as encode

    cam = CameraConfig.model_validate(camera_cfg)
    with World(WorldConfig.model_validate(world_cfg), seed, cam) as world:
        sender = FrameSender([tuple(d) for d in dests], max_datagram)
        conn.send("ready")
        while (job := conn.recv()) is not None:
            frame_id, time_us, pos, q = job
            t0 = time.perf_counter()
            pose = CameraPose(tuple(pos), tuple(q))
            shot = world.render(pose, ground_truth=False)
            done_ns = time.monotonic_ns()
            sender.send(frame_id, encode(frame_id, time_us, pose, shot.intrinsics, shot.image,
                                         encoding, cam.jpeg_quality))
            conn.send((frame_id, done_ns, time.perf_counter() - t0))
        sender.close()


class RenderWorker:
    """A second process with its own copy of the world (same config, seed and
    camera, so the same images) that renders, encodes and sends frames while
    the simulation goes on stepping. One frame in flight: ``submit`` waits for
    the previous frame first, so the stream never falls more than a frame behind."""

    def __init__(self, world: World, dests, encoding: str, max_datagram: int,
                 start_timeout_s: float = 120.0):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_worker_main, name="vantage-render",
            args=(child, world.config.model_dump(), world.seed, world.camera.model_dump(),
                  [list(d) for d in dests], encoding, max_datagram), daemon=True)
        self.proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise RuntimeError(f"render worker did not start within {start_timeout_s:.0f} s")
        self._conn.recv()
        self._busy = False
        self.done: list[tuple[int, int, float]] = []  # (frame_id, render_done_ns, wall_s)

    def _wait(self, timeout_s: float = 30.0) -> None:
        if self._busy:
            if not self._conn.poll(timeout_s):
                raise RuntimeError(f"render worker gave no frame in {timeout_s:.0f} s")
            self.done.append(self._conn.recv())
            self._busy = False

    def submit(self, frame_id: int, time_us: int, pose: CameraPose) -> None:
        self._wait()
        self._conn.send((frame_id, time_us, pose.pos_ned_m, pose.q_ned_cam))
        self._busy = True

    def close(self) -> None:
        try:
            self._wait(5.0)
            self._conn.send(None)
        except (OSError, EOFError, RuntimeError):
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)


MIN_CAMERA_HEIGHT_M = 0.06


class CameraStreamer:
    """Render + send one frame every ``1 / fps`` seconds of sim time.

    ``worker=True`` renders in a second process (:class:`RenderWorker`), so the
    vehicle keeps stepping while a frame is drawn; ``capture`` then returns None
    and ``on_frame`` is not called.
    """

    def __init__(self, world: World, dests: list[tuple[str, int]] | None = None,
                 encoding: str | None = None, max_datagram: int = MAX_DATAGRAM,
                 on_frame: Callable[[int, Render], None] | None = None, worker: bool = False):
        self.world = world
        self.cfg = world.camera
        self.dests = list(dests or [("127.0.0.1", DEFAULT_VIDEO_PORT)])
        self.encoding = encoding or self.cfg.stream_encoding
        encoding = self.encoding
        self.worker = RenderWorker(world, self.dests, encoding, max_datagram) if worker else None
        self.sender = FrameSender(self.dests, max_datagram)
        self.on_frame = on_frame  # called after each send: (frame_id, render)
        self.frame_id = 0
        self._next_us = 0
        self.render_s = 0.0  # wall time spent rendering + encoding + sending
        # frame_id -> time.monotonic_ns() when its render finished (for latency benches)
        self.render_done_ns: dict[int, int] | None = None
        host, port = self.dests[0]
        self.camera_info = CameraInfo.from_config(self.cfg, host, port, encoding)

    def pitch_rad(self, commander=None) -> float:
        pitch = getattr(commander, "gimbal_pitch_rad", None) if commander is not None else None
        if pitch is None or not math.isfinite(pitch):
            return math.radians(self.cfg.gimbal_pitch_deg)
        return float(pitch)

    def on_step(self, sim, commander=None) -> None:
        """Step observer: send a frame when its sim time has come."""
        if sim.time_us < self._next_us:
            return
        s = sim.state()
        pose = camera_pose_from_vehicle(s.pos_ned_m, s.q_ned_frd, self.pitch_rad(commander),
                                        self.cfg.mount_frd_m)
        if pose.pos_ned_m[2] > -MIN_CAMERA_HEIGHT_M:
            # on the gear the mount is about at ground level: look from just above it
            n, e, _ = pose.pos_ned_m
            pose = CameraPose((n, e, -MIN_CAMERA_HEIGHT_M), pose.q_ned_cam)
        self.capture(pose, s.time_us)
        self._schedule(s.time_us)

    def _schedule(self, now_us: int) -> None:
        # frame k is due at ceil(k / fps) s; the epsilon keeps exact multiples
        # (100000 µs at 30 Hz) from rounding to the frame before and firing twice
        fps = self.cfg.fps
        k = math.floor(now_us * fps / 1e6 + 1e-6) + 1
        self._next_us = math.ceil(k * 1e6 / fps - 1e-6)

    def capture(self, pose: CameraPose, time_us: int) -> Render | None:
        """Render ``pose`` now, stamp it ``time_us``, send it; returns the render
        (None when a worker process renders it)."""
        if self.worker is not None:
            self.worker.submit(self.frame_id, time_us, pose)
            self.frame_id += 1
            return None
        t0 = time.perf_counter()
        shot = self.world.render(pose, ground_truth=False)
        if self.render_done_ns is not None:
            self.render_done_ns[self.frame_id] = time.monotonic_ns()
        data = encode_frame(self.frame_id, time_us, pose, shot.intrinsics, shot.image,
                            self.encoding, self.cfg.jpeg_quality)
        self.sender.send(self.frame_id, data)
        self.render_s += time.perf_counter() - t0
        if self.on_frame is not None:
            self.on_frame(self.frame_id, shot)
        self.frame_id += 1
        return shot

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
            for fid, done_ns, wall_s in self.worker.done:
                self.render_s += wall_s
                if self.render_done_ns is not None:
                    self.render_done_ns[fid] = done_ns
        self.sender.close()
