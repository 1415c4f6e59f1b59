"""Helpers for companion SITL tests: ``vantage sim --world`` on ports the OS picks
with the companion's link, vehicle and video in-process, and TEST DOUBLES for the
detector and the policy (never shipped as product).

Ports: whoever listens binds port 0 first (the link, the video input, a proxy)
and the sim is told to send there; the sim binds port 0 and says which it got."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import yaml

from companion.frame_input import VideoInput
from companion.link import Link
from companion.vehicle import Vehicle
from perception.detectors.registry import Detection, Detector
from vantage.bench.bench_soak import CAR_NE  # noqa: F401 (the tests read it here)
from vantage.bench.bench_soak import WORLD as SOAK_WORLD
from vantage.bench.lossy_proxy import LossyProxy  # noqa: F401 (re-exported for the tests)
from vantage.procs import SIM_PORTS
from vantage_shared.net import wait_for_line

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# one red car on grass at CAR_NE and nothing else: the soak bench's world
WORLD = {**SOAK_WORLD, "name": "tiny"}


class RedCarDetector(Detector):
    """TEST DOUBLE, not a product detector: box of the red pixels, score = width / 120 px."""

    classes = ("car",)

    def detect_batch(self, images):
        out = []
        for im in images:
            rgb = im.astype(np.int32)
            mask = (rgb[..., 0] > 90) & (rgb[..., 0] > 2 * rgb[..., 1]) \
                & (rgb[..., 0] > 2 * rgb[..., 2])
            if mask.sum() < 8:
                out.append([])
                continue
            ys, xs = np.nonzero(mask)
            box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
            out.append([Detection("car", min(0.99, (box[2] - box[0]) / 120.0), box)])
        return out


class FixedPolicy:
    """TEST DOUBLE: always the same proposal."""

    def __init__(self, rotation_rad: float, translation_m: float):
        self.p = (rotation_rad, translation_m)
        self.images = 0

    def propose(self, image):
        self.images += 1
        return self.p


def start_sim(tmp_path, video_port: int, api_target: int, speed_factor: float = 2.0,
              world: dict | None = None):
    """``vantage sim --world`` (a tiny world file) sending the API link to
    ``api_target`` and frames to ``video_port`` (both already bound), its own
    ports the OS's, own process group: returns ``(proc, api_target, gcs_port)``
    once it has said its ports; stop it with :func:`stop_proc`."""
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(world or WORLD))
    cmd = [sys.executable, "-m", "vantage.cli", "sim", "--speed-factor", str(speed_factor),
           "--api-port", "0", "--gcs-port", "0", "--api-target", str(api_target),
           "--gcs-target", "0", "--world", str(path), "--video-port", str(video_port)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True, text=True)
    proc.startup_output = ""
    try:
        ports, proc.startup_output = wait_for_line(proc, SIM_PORTS, 120.0,
                                                   "vantage sim's ports")
    except BaseException:
        stop_proc(proc)
        raise
    return proc, api_target, int(ports[2])


def stop_proc(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    said = getattr(proc, "startup_output", "") + (proc.stdout.read() if proc.stdout else "")
    return said[-2000:]


def ask_until(vehicle: Vehicle, send, done, what: str, tries: int = 40,
              sim_s: float = 0.25) -> bool:
    """``send()`` until ``done()``, waiting ``sim_s`` of the vehicle's clock after
    each try (a command over a link that may lose it); False after ``tries``."""
    from companion.link import LinkTimeout

    for _ in range(tries):
        send()
        try:
            vehicle.wait_until(done, sim_s, what, check=False)
            return True
        except LinkTimeout:
            continue
    return False


class CompanionRig:
    """``vantage sim --world`` (subprocess) + Link/Vehicle/VideoInput in-process."""

    def __init__(self, tmp_path, speed_factor: float = 2.0, world: dict | None = None,
                 max_speed_m_s: float = 4.0):
        self.video = VideoInput(port=0, host="127.0.0.1")
        self.link = Link("udpin:127.0.0.1:0").start()
        try:
            self.proc, self.api_target, self.gcs_port = start_sim(
                tmp_path, self.video.port, self.link.udp_port, speed_factor, world)
        except BaseException:
            self.link.close()
            self.video.close()
            raise
        self.vehicle = Vehicle(self.link, max_speed_m_s=max_speed_m_s)
        self.video.history = self.vehicle.history
        self.video.start()

    def close(self) -> str:
        self.video.close()
        self.link.close()
        return stop_proc(self.proc)
