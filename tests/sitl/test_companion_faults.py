"""Faults between the vehicle and the companion: a lossy, delayed MAVLink link and
a camera stream that stalls. (Detector and policy: TEST DOUBLES from companionkit.)"""

from __future__ import annotations

import math
import os
import threading
import time

import pytest
from companionkit import (
    FixedPolicy,
    LossyProxy,
    RedCarDetector,
    free_udp_port,
    start_sim,
    stop_proc,
)

from companion.link import Link
from companion.vehicle import Vehicle
from companion.video import VideoInput
from mission.runner import run_mission
from mission.schema import load_mission

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "mission", "examples")


@pytest.mark.sitl
def test_mission_completes_with_20_percent_loss_and_50_ms_delay(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "perceive_car.yaml"))
    client_port = free_udp_port()
    proxy = LossyProxy(client_port, loss=0.2, delay_s=0.05, seed=1)
    video = VideoInput(port=0, host="127.0.0.1")
    proc, _, _ = start_sim(tmp_path, video.port, api_target=proxy.sim_side_port)
    link = Link(f"udpin:127.0.0.1:{client_port}").start()
    try:
        veh = Vehicle(link)
        video.history = veh.history
        video.start()
        veh.wait_connected(30.0)
        res = run_mission(mission, veh, video, RedCarDetector(), lambda n: FixedPolicy(0.4, -6))
        print(res.summary(), proxy.passed, proxy.dropped)
        assert res.completed, res.error
        assert res.landed and res.disarmed
        (ap,) = res.perceive
        assert [v.name for v in ap.views][1:] == ["a1", "a2", "a3", "a4", "end"]
        assert ap.final_confidence > ap.initial_confidence
        assert 0.15 < proxy.dropped / (proxy.dropped + proxy.passed) < 0.25
    finally:
        video.close()
        link.close()
        proxy.close()
        print(stop_proc(proc))


@pytest.mark.sitl
def test_camera_stall_of_2_s_the_companion_holds_and_resumes(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "perceive_car.yaml"))
    video_client = free_udp_port()
    stall = LossyProxy(video_client)  # the camera stream goes through it
    video = VideoInput(port=video_client, host="127.0.0.1")
    proc, api, _ = start_sim(tmp_path, stall.sim_side_port)
    link = Link(f"udpin:127.0.0.1:{api}").start()
    stalls = []
    try:
        veh = Vehicle(link)
        video.history = veh.history
        video.start()
        veh.wait_connected(30.0)

        class StallingDetector(RedCarDetector):
            """Stalls the stream for 2 s (wall) right after the first detection at a1."""

            calls = 0

            def detect_batch(self, images):
                StallingDetector.calls += 1
                if StallingDetector.calls == 4:  # 3 initial frames, then a1
                    pos = veh.tm.pos_ned_m
                    stall.paused = True
                    t0 = time.monotonic()
                    threading.Timer(2.0, lambda: setattr(stall, "paused", False)).start()
                    stalls.append((t0, pos))
                return super().detect_batch(images)

        res = run_mission(mission, veh, video, StallingDetector(), lambda n: FixedPolicy(0.4, -6))
        print(res.summary(), stall.dropped, video.reader.reassembler.dropped)
        assert stalls and stall.dropped > 20  # ~2 s of 30 Hz frames did not arrive
        assert res.completed, res.error
        (ap,) = res.perceive
        assert [v.name for v in ap.views][1:] == ["a1", "a2", "a3", "a4", "end"]
        # the next view (a2) was taken on a frame from after the stall
        a2 = ap.views[2]
        assert a2.time_us > ap.views[1].time_us
        assert math.dist(a2.camera_pos_ned_m[:2], ap.waypoints[1].pos_ned_m[:2]) < 1.5
    finally:
        video.close()
        link.close()
        stall.close()
        print(stop_proc(proc))
