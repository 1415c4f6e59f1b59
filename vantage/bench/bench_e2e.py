"""``vantage bench e2e``: the companion's loop against ``vantage sim --world`` at
real time (speed factor 1), the vehicle holding in OFFBOARD at 8 m.

The loop is the daemon's: detect on the newest frame, localise the best box of
``label`` and steer towards it (the setpoint streamer's goal and look-at point,
a new *generation* of the goal), then take the next frame at once. The
streamer sends at its own 25 Hz and logs which generation each setpoint carried.

* *frame-to-setpoint latency*, per frame detected: wall time from the frame's
  arrival at the companion to the first setpoint sent carrying the decision
  made on it;
* ``detector_hz``: frames detected per wall second, beside ``camera_hz``, the
  frames the companion received per second (the detector cannot run faster
  than the camera: the ones it skipped are ``frames_skipped``);
* ``peak_rss_mb``: the peak resident memory (``VmHWM``, from /proc) of the
  process that flies, ``vantage companion`` itself, with its detector and
  navigation network loaded (``companion_policy``: proposed, or random where
  the models folder has no network), detecting on every frame in watch mode
  against a second ``vantage sim --world`` (the vehicle on the ground) for as
  long; ``companion_rss_mb`` is its ``VmRSS`` at the end. The loop above runs in
  the bench's own process, whose memory is the detector's alone, so it is not
  the figure.

The detector runs on ``vantage companion``'s default threads (all cores but
one): on a 2-core machine that shares its cores with the sim, 2 threads make
every detection ~10× slower (1.7 Hz, p95 660 ms) than 1 thread (13.4 Hz, p95
113 ms). The bench takes the next frame without waiting for the setpoint, as
the daemon does, so its detector rate is the daemon's.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vantage.procs import stop
from vantage_shared.net import local_port, wait_for_line

REPO = Path(__file__).resolve().parents[2]


def _latencies(decided: list[tuple[float, int]], sends: list[tuple[int, float]]) -> list[float]:
    """Seconds from each frame's arrival to the first setpoint sent with its
    decision's generation (or a later one); frames whose setpoint never went out
    (the run ended first) are left out."""
    out = []
    i = 0
    for arrived, gen in decided:  # both lists are in time order
        while i < len(sends) and sends[i][0] < gen:
            i += 1
        if i == len(sends):
            break
        out.append(sends[i][1] - arrived)
    return out


def _sim(world: str, api_target: int, video_port: int, gcs_target: int = 0) -> subprocess.Popen:
    """``vantage sim --world`` at real time sending to ports already bound."""
    return subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", "sim", "--world", world, "--speed-factor", "1",
         "--api-port", "0", "--gcs-port", "0", "--api-target", str(api_target),
         "--gcs-target", str(gcs_target), "--video-port", str(video_port)], cwd=REPO,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def proc_memory_mb(pid: int) -> dict:
    """``VmHWM`` (peak resident) and ``VmRSS`` of process ``pid``, in MB, from
    ``/proc/PID/status`` (Linux)."""
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmHWM", "VmRSS"):
                out[key] = round(int(value.split()[0]) / 1024, 1)  # kB
    return out


def companion_memory(seconds: float, checkpoint: Path, world: str, threads: int,
                     models: Path) -> dict:
    """``vantage companion`` in watch mode (detector on every frame, the proposed
    network loaded: the random baseline where ``models`` has none) against
    ``vantage sim --world`` for ``seconds`` of detection; its memory then."""
    from pymavlink import mavutil

    from companion.model_files import NAV_FILES
    from vantage.procs import COMPANION_PORTS

    policy = "proposed" if (models / NAV_FILES["proposed"]).exists() else "random"
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                     source_component=190, dialect="common")
    with tempfile.TemporaryDirectory(prefix="bench-e2e-") as out:
        comp = subprocess.Popen(
            [sys.executable, "-m", "vantage.cli", "companion", "--connect", "udpin:127.0.0.1:0",
             "--video", "0", "--models", str(models), "--detector", "ssd-vgg",
             "--detector-file", str(checkpoint), "--policy", policy, "--threads", str(threads),
             "--out", out], cwd=REPO, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)
        sim = None
        try:
            ports, said = wait_for_line(comp, COMPANION_PORTS, 120.0,
                                        "vantage companion's ports")
            sim = _sim(world, int(ports[1]), int(ports[2]), local_port(gcs))
            # its models are loaded once it names its detector, and frames flow once
            # the vehicle is up; from then on it detects on every frame
            loaded = r"^vantage companion: detector "
            if not any(re.match(loaded, line) for line in said.splitlines()):
                wait_for_line(comp, loaded, 120.0, "vantage companion's detector")
            if gcs.wait_heartbeat(timeout=120) is None:
                raise RuntimeError("vantage sim sent no heartbeat in 120 s")
            time.sleep(seconds)
            if comp.poll() is not None:
                raise RuntimeError(f"vantage companion exited ({comp.returncode}) while "
                                   f"watching: {comp.stdout.read()[-500:]}")
            mem = proc_memory_mb(comp.pid)
        finally:
            stop(comp)
            if sim is not None:
                stop(sim)
            gcs.close()
    return {"peak_rss_mb": mem["VmHWM"], "companion_rss_mb": mem["VmRSS"],
            "companion_policy": policy}


def bench_e2e(seconds: float = 20.0, checkpoint: str | None = None, world: str = "train",
              label: str = "car", threads: int | None = None,
              models: str | None = None) -> dict:
    from companion.geometry import SIZE_PRIOR_HEIGHT_M, localise
    from companion.model_files import DETECTOR_FILE, MAKE_DETECTOR
    from perception.detectors.registry import create
    from vantage.daemon import Session

    ckpt = Path(checkpoint) if checkpoint else REPO / "models" / DETECTOR_FILE
    if not ckpt.exists():
        raise ValueError(f"{ckpt} is missing; make it with: {MAKE_DETECTOR} "
                         f"(or pass --checkpoint)")
    from vantage.daemon import default_threads

    threads = threads or default_threads()  # as vantage companion runs it
    detector = create("ssd-vgg", checkpoint=str(ckpt), threads=threads)
    # the companion's sockets first, on ports the OS picks; the sim sends to them
    session = Session("udpin:127.0.0.1:0", 0)
    sim = None
    try:
        sim = _sim(world, session.link.udp_port, session.video.port)
        veh = session.vehicle
        veh.wait_connected(120.0)
        veh.takeoff(8.0)
        veh.start_offboard()
        hold = veh.streamer.goal_ned_m  # where start_offboard holds
        height = SIZE_PRIOR_HEIGHT_M.get(label, 1.5)
        # a send log that holds the whole run (the streamer keeps only the recent ones)
        veh.streamer.keep_sends((seconds + 5) * veh.streamer.rate_hz * 2)
        frames_at_start = session.video.frames
        decided = []  # (frame arrival wall, generation of the decision on it)
        detect_s = []
        after = -1
        t_end = time.monotonic() + seconds
        t0 = time.monotonic()
        while time.monotonic() < t_end:
            pf = session.video.wait_frame(after, 5.0)
            after = pf.time_us
            d0 = time.perf_counter()
            dets = detector.detect(pf.frame.image)
            detect_s.append(time.perf_counter() - d0)
            boxes = [d for d in dets if d.label == label]
            fix = None
            if boxes:
                best = max(boxes, key=lambda d: d.score)
                fix = localise(best.box_xyxy, pf.frame.pose, pf.frame.intrinsics, height)
            veh.streamer.set(hold, look_at_ned_m=None if fix is None else fix.pos_ned_m)
            decided.append((pf.received_wall, veh.streamer.generation))
        wall = time.monotonic() - t0
        received = session.video.frames - frames_at_start
        time.sleep(3.0 / veh.streamer.rate_hz)  # the last decision's setpoint goes out
        latencies = _latencies(decided, list(veh.streamer.sends))
    finally:
        session.close()
        if sim is not None:
            stop(sim)
    memory = companion_memory(seconds, ckpt.resolve(), world, threads,
                              Path(models).resolve() if models else REPO / "models")
    lat = np.array(latencies) * 1000.0
    n = len(detect_s)
    return {"bench": "e2e", "world": world, "checkpoint": str(ckpt), "threads": threads,
            "frames": n, "frames_skipped": max(0, received - n),
            "wall_s": round(wall, 1), "detector_hz": round(n / wall, 2),
            "camera_hz": round(received / wall, 2),
            "detect_ms_p50": round(float(np.median(detect_s)) * 1000, 1),
            "frame_to_setpoint_ms_p50": round(float(np.percentile(lat, 50)), 1),
            "frame_to_setpoint_ms_p95": round(float(np.percentile(lat, 95)), 1),
            **memory}
