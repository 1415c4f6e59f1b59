"""The companion against ``vantage sim --world`` (a subprocess): take off, Phase 1-3
with a deterministic policy — the vehicle visits a1..a4 and the end, the best
confidence is recorded — then a ground-station mode change makes it yield.

The detector here is a TEST DOUBLE: it finds the red car by its colour in the
streamed image and scores it by its width in pixels (closer = more confident),
so confidence is a real function of what the camera sees."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from pymavlink import mavutil

from companion.active import ActiveConfig, ActivePerception
from companion.geometry import Geofence
from companion.link import Link
from companion.vehicle import Vehicle
from companion.video import VideoInput
from perception.detection import Detection, Detector

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CAR_NE = (25.0, 0.0)
WORLD = {
    "name": "tiny", "extent_m": 80, "spawn_radius_m": 20,
    "ground": {"base": "grass", "texture_size": 512, "parking_lot": False},
    "sun": {"azimuth_deg": [200, 200], "elevation_deg": [45, 45]},
    "population": {k: 0 for k in ("cars", "persons", "trees", "hedges", "walls", "buildings",
                                  "distractors")},
    "objects": [{"kind": "car", "style": "saloon", "pos_ne_m": list(CAR_NE), "yaw_deg": 90.0,
                 "color": [0.8, 0.1, 0.1]}],
}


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


def free_udp_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.sitl
def test_phase3_visits_a1_to_a4_and_the_end_and_keeps_the_best(tmp_path):
    world = tmp_path / "tiny.yaml"
    world.write_text(yaml.safe_dump(WORLD))
    api_target, gcs_port = free_udp_port(), free_udp_port()
    video = VideoInput(port=0, host="127.0.0.1")
    cmd = [sys.executable, "-m", "vantage.cli", "sim", "--speed-factor", "2",
           "--api-port", "0", "--gcs-port", str(gcs_port), "--api-target", str(api_target),
           "--gcs-target", "0", "--world", str(world), "--video-port", str(video.port)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True, text=True)
    link = Link(f"udpin:127.0.0.1:{api_target}")
    gcs = None
    try:
        link.start()
        veh = Vehicle(link, max_speed_m_s=4.0)
        video.history = veh.history
        video.start()
        veh.wait_connected(30.0)
        veh.takeoff(8.0)
        policy = FixedPolicy(0.5, -8.0)
        cfg = ActiveConfig(label="car", settle_s=0.5, arrive_tol_m=0.8, point_gimbal=True,
                           geofence=Geofence(radius_m=60.0, min_alt_m=3.0, max_alt_m=30.0))
        events = []
        ap = ActivePerception(veh, video, RedCarDetector(), policy, cfg,
                              on_event=lambda k, d: events.append((k, d)))
        res = ap.run()
        print(res.summary())
        assert res.outcome in ("improved", "not_improved"), res.summary()
        assert policy.images == 1
        names = [v.name for v in res.views]
        assert names == ["initial", "a1", "a2", "a3", "a4", "end"]
        # the camera was at each waypoint when it detected (frames joined to the pose)
        for v, wp in zip(res.views[1:], res.waypoints, strict=True):
            assert v.name == wp.name
            assert math.dist(v.camera_pos_ned_m[:2], wp.pos_ned_m[:2]) < 1.5, (v, wp)
        # localised near the true car (centre at half its height)
        assert math.dist(res.target_ned_m[:2], CAR_NE) < 2.5, res.target_ned_m
        # the path: bearing from the car rotated +0.5 rad (clockwise), radius 25 -> 17
        end = res.waypoints[-1]
        assert end.radius_m == pytest.approx(17.0, abs=1.5)
        # the best view is the most confident of all, and approaching made it better
        assert res.best.confidence == max(v.confidence for v in res.views)
        assert res.initial_confidence < 0.9
        assert res.final_confidence > res.initial_confidence
        assert res.outcome == "improved"
        assert res.best.image is not None and res.best.image.shape == (240, 420, 3)
        assert [k for k, _ in events].count("detect") >= 6

        # a ground station switches to Hold: the companion yields
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255,
                                         source_component=190, dialect="common")
        assert veh.tm.mode == "OFFBOARD"
        for _ in range(20):
            gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)
            if veh.override is not None:
                break
            time.sleep(0.25)
        veh.wait_until(lambda: veh.override is not None, 5.0, "override", check=False)
        assert not veh.streamer.running
    finally:
        video.close()
        link.close()
        if gcs is not None:
            gcs.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        print(proc.stdout.read()[-2000:])
