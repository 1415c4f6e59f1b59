"""The daemon's watch mode and the camera input's stall log, without processes:
a camera stall and its end are logged on the vehicle's clock; the watch runs
once per place, stands by after a pilot override and after a failed run, and
watches on."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from companion.active import ActiveResult
from companion.frame_input import VideoInput
from companion.link import LinkTimeout
from companion.vehicle import Telemetry
from perception.detectors.registry import Detection
from vantage_shared.camera_model import CameraPose, Intrinsics
from vantage_shared.camera_stream import FrameSender, encode_frame


def _send(sender: FrameSender, frame_id: int, time_us: int) -> None:
    image = np.zeros((4, 6, 3), np.uint8)
    pose = CameraPose((0.0, 0.0, -5.0), (1.0, 0.0, 0.0, 0.0))
    sender.send(frame_id, encode_frame(frame_id, time_us, pose,
                                       Intrinsics(6, 4, 5.0, 5.0, 3.0, 2.0), image))


def _wait(pred, what: str, wall_s: float = 5.0) -> None:
    end = time.monotonic() + wall_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"no {what} within {wall_s} s")
        time.sleep(0.01)


def test_a_camera_stall_and_its_end_are_logged_on_the_vehicles_clock(caplog):
    clock = {"us": 0}
    events = []
    video = VideoInput(port=0, host="127.0.0.1", clock_us=lambda: clock["us"])
    video.on_event = lambda kind, data: events.append((kind, data))
    video.start()
    sender = FrameSender([("127.0.0.1", video.port)])
    try:
        # 10 Hz of the vehicle's clock: a usual gap of 0.1 s, so a stall is 1 s
        # (min_stall_s) without a frame, not 3 gaps
        for k in range(10):
            clock["us"] = k * 100_000
            _send(sender, k, clock["us"])
            _wait(lambda k=k: video.frames == k + 1, f"frame {k}")
        assert video.stall_after_s() == pytest.approx(1.0)
        clock["us"] = 900_000 + 800_000  # 0.8 s without a frame: no stall yet
        time.sleep(0.3)  # the reader has looked (it does every 0.1 s wall)
        assert events == [] and video.stalls == 0
        clock["us"] = 900_000 + 1_200_000
        _wait(lambda: events, "camera_stall event")
        kind, data = events[0]
        assert kind == "camera_stall" and data["stall"] == 1
        assert data["last_frame_s"] == pytest.approx(0.9) and data["gap_s"] > 1.0
        time.sleep(0.3)
        assert len(events) == 1  # one event per stall, however long it lasts
        clock["us"] = 4_000_000
        _send(sender, 10, 4_000_000)
        _wait(lambda: len(events) == 2, "camera_resumed event")
        kind, data = events[1]
        assert kind == "camera_resumed" and data["stall"] == 1
        assert data["gap_s"] == pytest.approx(3.1)
        assert data["first_frame_s"] == pytest.approx(4.0)
        assert "camera stall on udp" in caplog.text and "camera back on udp" in caplog.text
        assert video.stall_after_s() == pytest.approx(1.0)  # one long gap: not the usual one
    finally:
        sender.close()
        video.close()


def test_a_slow_camera_is_no_stall_and_its_stall_is_three_of_its_gaps():
    clock = {"us": 0}
    events = []
    video = VideoInput(port=0, host="127.0.0.1", clock_us=lambda: clock["us"])
    video.on_event = lambda kind, data: events.append(kind)
    video.start()
    sender = FrameSender([("127.0.0.1", video.port)])
    try:
        # one frame every 2 s: each gap is twice min_stall_s, and none is a stall
        for k in range(6):
            _send(sender, k, k * 2_000_000)
            _wait(lambda k=k: video.frames == k + 1, f"frame {k}")
            clock["us"] = k * 2_000_000 + 1_900_000  # the next frame is nearly due
            time.sleep(0.15)  # the reader has looked
        assert events == [] and video.stall_after_s() == pytest.approx(6.0)
        clock["us"] = 10_000_000 + 6_500_000
        _wait(lambda: events == ["camera_stall"], "camera_stall event")
    finally:
        sender.close()
        video.close()


class FakeVehicle:
    """The parts of companion.vehicle.Vehicle that watch() reads."""

    def __init__(self):
        self.tm = Telemetry(pos_ned_m=(0.0, 0.0, -8.0), mode="HOLD", landed_state="IN_AIR")
        self.override = None
        self.override_pos_ned_m = None
        self.stopped = 0

    def distance_to(self, pos):
        return float(np.linalg.norm(np.subtract(self.tm.pos_ned_m, pos)))

    def clear_override(self):
        was, self.override = self.override, None
        return was

    def stop(self):
        self.stopped += 1
        self.tm.mode = "HOLD"


class ScriptedVideo:
    """A frame every 0.5 s of sim time; before frame ``k`` the vehicle is put in
    the state the script gives for it."""

    def __init__(self, veh: FakeVehicle, script):
        self.veh = veh
        self.script = script  # [(first frame, {tm field: value, "override": (text, pos)})]
        self.k = 0

    def wait_frame(self, after_us, timeout_s):
        for first, state in self.script:
            if first == self.k:
                state = dict(state)
                if "override" in state:
                    self.veh.override, self.veh.override_pos_ned_m = state.pop("override")
                for name, value in state.items():
                    setattr(self.veh.tm, name, value)
        self.k += 1
        self.veh.tm.time_us = self.k * 500_000
        image = np.zeros((4, 6, 3), np.uint8)
        return SimpleNamespace(time_us=self.veh.tm.time_us, frame=SimpleNamespace(image=image))


class UnsureDetector:
    def detect(self, image):
        return [Detection("car", 0.5, (0.0, 0.0, 2.0, 2.0))]


def test_watch_runs_once_per_place_stands_by_after_an_override_and_a_failure(monkeypatch):
    from companion.active import ActiveConfig
    from vantage import daemon

    veh = FakeVehicle()
    runs = []  # (frame, where) of every run started

    class FakeRun:
        def __init__(self, vehicle, *args, **kwargs):
            self.vehicle = vehicle

        def run(self):
            runs.append((video.k, self.vehicle.tm.pos_ned_m))
            if len(runs) == 2:
                raise LinkTimeout("camera frame", 5.0)
            self.vehicle.tm.mode = "OFFBOARD"  # the daemon holds it where the run ended
            return ActiveResult("car", "improved", None, None)

    monkeypatch.setattr(daemon, "ActivePerception", FakeRun)
    far, near = (0.0, 12.0, -8.0), (0.0, 3.0, -8.0)
    video = ScriptedVideo(veh, [
        # frames 0-2 unsure while holding: run 1 on the third
        (10, {"override": ("vehicle left OFFBOARD for HOLD", (0.0, 0.0, -8.0)), "mode": "HOLD"}),
        (20, {"pos_ned_m": near}),  # 3 m from where the pilot took over: standing by
        (30, {"pos_ned_m": far, "vel_ned_m_s": (2.0, 0.0, 0.0)}),  # far, but flying there
        (40, {"vel_ned_m_s": (0.0, 0.0, 0.0)}),  # holding far away: run 2, which fails
        (60, {"pos_ned_m": (12.0, 12.0, -8.0)}),  # moved on after the failure: run 3
    ])
    events = []
    recorder = SimpleNamespace(event=lambda kind, data: events.append(kind),
                               frame=lambda *a: None)
    session = SimpleNamespace(vehicle=veh, video=video)
    results = daemon.watch(session, UnsureDetector(), None, ActiveConfig(), recorder,
                           threading.Event(), trigger_frames=3, max_runs=3, rearm_m=5.0)
    assert [k for k, _ in runs] == [3, 43, 63], runs
    assert [pos for _, pos in runs] == [(0.0, 0.0, -8.0), far, (12.0, 12.0, -8.0)]
    assert len(results) == 2  # the failed run has no result
    assert veh.override is None  # acknowledged: the next run may command the vehicle
    assert veh.stopped == 1  # the failed run left the vehicle in Hold
    assert events.count("standing_by") == 1 and events.count("run_failed") == 1


def test_watch_refuses_a_negative_rearm_distance():
    from companion.active import ActiveConfig
    from vantage import daemon

    session = SimpleNamespace(vehicle=FakeVehicle(), video=None)
    with pytest.raises(ValueError, match="rearm_m"):
        daemon.watch(session, UnsureDetector(), None, ActiveConfig(), None, threading.Event(),
                     rearm_m=-1.0)
