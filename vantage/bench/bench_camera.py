"""``vantage bench camera``: how fast the world renders and streams.

* ``render_fps``: images per wall second at 420×240 (no ground truth) over a
  fixed set of typical viewpoints in the training world (seed 1): every target
  seen from 8, 15, 30 and 60 m at four bearings, 2.5–20 m up, camera pointed
  at it (the manifold builder's views). ``render_gt_fps``: the same with ground
  truth (visible boxes and fractions). Best of ``repeats``.
* ``tiny_ground_shadow_fps``: the same views drawn the plain pybullet way —
  TinyRenderer rasterising a ground mesh with its own shadow pass — measured in
  the same run, to show what the analytic ground buys. ``egl_render_fps``: our
  pipeline with the EGL renderer instead (software llvmpipe without a GPU).
* ``rtf_camera``: simulated seconds per wall second of :class:`Simulation`
  (500 Hz FDM + controller) flying a take-off and a 20 m square while a
  :class:`CameraStreamer` renders, encodes (``stream_encoding``, raw RGB8 by
  default) and sends a frame every 1/30 s of sim time to a reader in another
  process; ``_inprocess`` renders in the simulation's process, ``_worker`` in a
  second process (:class:`RenderWorker`), ``rtf_camera`` is the default mode's.
* ``frame_latency_ms``: per frame, render finished → frame received and decoded
  by that reader (``time.monotonic_ns`` is one clock for both processes), p50/p95.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import platform
import time

import numpy as np
import pybullet as pb

from flightsim.camera.streamer import CameraStreamer
from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import Simulation
from flightsim.world.scene import World
from vantage_shared.camera_model import CameraPose

# which CameraStreamer mode rtf_camera and frame_latency_ms report (the SITL's default)
DEFAULT_MODE = "inprocess"


def typical_poses(world: World) -> list[CameraPose]:
    poses = []
    rng = np.random.default_rng(0)
    for t in world.targets:
        for radius in (8.0, 15.0, 30.0, 60.0):
            for k in range(4):
                a = k * math.pi / 2 + rng.uniform(0, 0.5)
                up = rng.uniform(2.5, 20.0)
                c = t.center_ned_m
                eye = (c[0] + radius * math.cos(a), c[1] + radius * math.sin(a), -up)
                poses.append(CameraPose.look_at(eye, c))
    return poses


def _fps(fn, poses, repeats: int) -> float:
    best = 0.0
    fn(poses[0])
    for _ in range(repeats):
        t0 = time.perf_counter()
        for p in poses:
            fn(p)
        best = max(best, len(poses) / (time.perf_counter() - t0))
    return best


def _tiny_ground_shadow_fps(world: World, poses, repeats: int) -> float:
    """TinyRenderer drawing a 200 m ground grid itself, with shadows."""
    k, size = 16, world.config.extent_m
    xs = np.linspace(-size, size, k + 1)
    gx, gy = np.meshgrid(xs, xs)
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    idx = []
    for i in range(k):
        for j in range(k):
            a = i * (k + 1) + j
            idx += [a, a + 1, a + k + 2, a, a + k + 2, a + k + 1]
    c = world.client
    vis = pb.createVisualShape(pb.GEOM_MESH, vertices=verts.tolist(), indices=idx,
                               normals=[[0, 0, 1]] * len(verts), rgbaColor=(0.3, 0.5, 0.2, 1),
                               physicsClientId=c)
    body = pb.createMultiBody(0, -1, vis, (0, 0, 0), physicsClientId=c)
    intr, cam = world.intrinsics, world.camera
    from vantage_shared.frames import ned_to_enu, opengl_view_matrix_enu

    def draw(pose):
        pb.getCameraImage(intr.width, intr.height,
                          opengl_view_matrix_enu(pose.pos_ned_m, pose.q_ned_cam),
                          intr.opengl_projection(cam.near_m, cam.far_m),
                          lightDirection=ned_to_enu(world.sun_dir_ned), shadow=1,
                          renderer=pb.ER_TINY_RENDERER, physicsClientId=c)
    try:
        return _fps(draw, poses, repeats)
    finally:
        pb.removeBody(body, physicsClientId=c)


def _egl_fps(world: str, seed: int, poses) -> float | None:
    """The same pipeline with pybullet's EGL renderer instead of TinyRenderer
    (None where the plugin or libEGL is missing). On a machine without a GPU this
    is Mesa's llvmpipe."""
    from vantage_shared.camera_model import CameraConfig

    try:
        w = World.load(world, seed, CameraConfig(renderer="egl"))
    except RuntimeError:
        return None
    try:
        return round(_fps(lambda p: w.render(p, ground_truth=False), poses, 1), 1)
    finally:
        w.close()


def _reader_proc(conn) -> None:
    from vantage_shared.camera_stream import FrameReader

    with FrameReader(port=0, host="127.0.0.1") as reader:
        conn.send(reader.port)
        got: dict[int, int] = {}
        while not conn.poll():
            f = reader.read(timeout_s=0.05)
            if f is not None:
                got[f.frame_id] = time.monotonic_ns()
        conn.recv()
        conn.send((got, reader.stats))


def _fly(sim: Simulation, observers, seconds: float, observer_hz: int = 250) -> None:
    corners = [(0, 0), (20, 0), (20, 20), (0, 20)]
    sim.arm()
    steps = sim.config.physics_hz // observer_hz
    leg = 0
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -10.0))
    next_leg_s = 6.0
    while sim.time_s < seconds:
        sim.step(steps)
        for ob in observers:
            ob.on_step(sim, None)
        if sim.time_s >= next_leg_s:
            leg += 1
            n, e = corners[leg % 4]
            sim.set_setpoint(Setpoint.position(n, e, -10.0))
            next_leg_s += 6.0


def bench_camera(seconds: float = 20.0, repeats: int = 3, world: str = "train",
                 seed: int = 1) -> dict:
    w = World.load(world, seed=seed)
    try:
        poses = typical_poses(w)
        render_fps = _fps(lambda p: w.render(p, ground_truth=False), poses, repeats)
        gt_fps = _fps(lambda p: w.render(p), poses[::4], repeats)
        tiny_fps = _tiny_ground_shadow_fps(w, poses[::4], 1)
        egl_fps = _egl_fps(world, seed, poses[::8])
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_reader_proc, args=(child,), daemon=True)
        proc.start()
        try:
            if not parent.poll(30):
                raise RuntimeError("frame reader process did not start")
            port = parent.recv()
            best = {}
            run_index = 0
            for mode in ("inprocess", "worker"):
                for _ in range(repeats):
                    streamer = CameraStreamer(w, [("127.0.0.1", port)], worker=mode == "worker")
                    streamer.frame_id = run_index * 1_000_000  # frame ids unique across runs
                    run_index += 1
                    streamer.render_done_ns = {}
                    sim = Simulation(VehicleConfig())
                    t0 = time.perf_counter()
                    _fly(sim, [streamer], seconds)
                    wall = time.perf_counter() - t0
                    streamer.close()
                    run = {"rtf": sim.time_s / wall, "frames": len(streamer.render_done_ns),
                           "render_s": streamer.render_s, "wall": wall,
                           "done": streamer.render_done_ns}
                    if mode not in best or run["rtf"] > best[mode]["rtf"]:
                        best[mode] = run
                    time.sleep(0.2)
            parent.send("stop")
            got, stats = parent.recv()
        finally:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
        def latency(run):
            ms = [(got[f] - t) / 1e6 for f, t in run["done"].items() if f in got]
            ms = np.array(ms) if ms else np.array([np.nan])
            return {"p50": round(float(np.percentile(ms, 50)), 2),
                    "p95": round(float(np.percentile(ms, 95)), 2), "n": int(np.isfinite(ms).sum())}

        summary = w.summary()
    finally:
        w.close()
    return {
        "bench": "camera",
        "world": f"{world} seed {seed}",
        "objects": sum(summary["objects"].values()),
        "triangles": summary["triangles"],
        "resolution": f"{w.intrinsics.width}x{w.intrinsics.height}",
        "renderer": w.camera.renderer,
        "encoding": w.camera.stream_encoding,
        "views": len(poses),
        "render_fps": round(render_fps, 1),
        "render_gt_fps": round(gt_fps, 1),
        "tiny_ground_shadow_fps": round(tiny_fps, 1),
        "egl_render_fps": egl_fps,
        "rtf_camera": round(best[DEFAULT_MODE]["rtf"], 2),
        "camera_mode": DEFAULT_MODE,
        "rtf_camera_inprocess": round(best["inprocess"]["rtf"], 2),
        "rtf_camera_worker": round(best["worker"]["rtf"], 2),
        "sim_s": seconds,
        "frames_sent": best[DEFAULT_MODE]["frames"],
        "frame_latency_ms": latency(best[DEFAULT_MODE]),
        "frame_latency_ms_inprocess": latency(best["inprocess"]),
        "frame_latency_ms_worker": latency(best["worker"]),
        "reader": stats,
        "repeats": repeats,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": mp.cpu_count(),
    }
