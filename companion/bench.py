"""``vantage bench e2e``: the companion's loop against ``vantage sim --world`` at
real time (speed factor 1), the vehicle holding in OFFBOARD at 8 m.

For each frame detected: *frame-to-setpoint latency* = wall time from the frame's
arrival at the companion to the first offboard setpoint sent after its
detection finished (the moment a decision on that frame can reach the vehicle).
Also the sustained detector rate (frames detected per wall second) and the
companion process's peak RSS. The detector runs on ``vantage companion``'s
default threads (all cores but one): on the 2-core machine that shares its
cores with the sim, 2 threads made every detection ~10× slower (1.7 Hz, p95
660 ms) than 1 thread (13.4 Hz, p95 113 ms), measured on 16 Dec.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from vantage.net import free_udp_port as _free_udp_port

REPO = Path(__file__).resolve().parent.parent


def bench_e2e(seconds: float = 20.0, checkpoint: str | None = None, world: str = "train",
              label: str = "car", threads: int | None = None) -> dict:
    from perception.detection import create

    from .daemon import Session
    from .models import DETECTOR_FILE, MAKE_DETECTOR

    ckpt = Path(checkpoint) if checkpoint else REPO / "models" / DETECTOR_FILE
    if not ckpt.exists():
        raise ValueError(f"{ckpt} is missing; make it with: {MAKE_DETECTOR} "
                         f"(or pass --checkpoint)")
    from .daemon import default_threads

    threads = threads or default_threads()  # as vantage companion runs it
    detector = create("ssd-vgg", checkpoint=str(ckpt), threads=threads)
    api, video = _free_udp_port(), _free_udp_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", "sim", "--world", world, "--speed-factor", "1",
         "--api-port", "0", "--gcs-port", "0", "--api-target", str(api), "--gcs-target", "0",
         "--video-port", str(video)], cwd=REPO, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True)
    session = None
    try:
        session = Session(f"udpin:127.0.0.1:{api}", video)
        veh = session.vehicle
        veh.wait_connected(120.0)
        veh.takeoff(8.0)
        veh.start_offboard()
        latencies, detect_s = [], []
        after = -1
        n = 0
        t_end = time.monotonic() + seconds
        t0 = time.monotonic()
        while time.monotonic() < t_end:
            pf = session.video.wait_frame(after, 5.0)
            after = pf.time_us
            d0 = time.perf_counter()
            detector.detect(pf.frame.image)
            done = time.monotonic()
            detect_s.append(time.perf_counter() - d0)
            n += 1
            # the streamer sends on its own clock: wait for its next setpoint
            while (veh.streamer.last_sent_wall or 0.0) < done:
                time.sleep(0.001)
            latencies.append(veh.streamer.last_sent_wall - pf.received_wall)
        wall = time.monotonic() - t0
    finally:
        if session is not None:
            session.close()
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGTERM)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(sim.pid, signal.SIGKILL)
                sim.wait(5)
    lat = np.array(latencies) * 1000.0
    return {"bench": "e2e", "world": world, "checkpoint": str(ckpt), "threads": threads,
            "frames": n,
            "wall_s": round(wall, 1), "detector_hz": round(n / wall, 2),
            "detect_ms_p50": round(float(np.median(detect_s)) * 1000, 1),
            "frame_to_setpoint_ms_p50": round(float(np.percentile(lat, 50)), 1),
            "frame_to_setpoint_ms_p95": round(float(np.percentile(lat, 95)), 1),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
