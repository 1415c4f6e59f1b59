"""Faults between the vehicle and the companion: a lossy, delayed MAVLink link and
a camera stream that stalls. (Detector and policy: TEST DOUBLES from companionkit.)"""

from __future__ import annotations

import json
import math
import os
import threading
import time

import pytest
from companionkit import (
    FixedPolicy,
    LossyProxy,
    RedCarDetector,
    start_sim,
    stop_proc,
)

from companion.frame_input import VideoInput
from companion.link import Link
from companion.vehicle import Vehicle
from mission.runner import run_mission
from mission.schema import load_mission

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "mission", "examples")


@pytest.mark.sitl
def test_mission_completes_with_20_percent_loss_and_50_ms_delay(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "perceive_car.yaml"))
    link = Link("udpin:127.0.0.1:0").start()  # bound first: the proxy sends to it
    proxy = LossyProxy(link.udp_port, loss=0.2, delay_s=0.05, seed=1)
    video = VideoInput(port=0, host="127.0.0.1")
    proc = None
    try:
        proc, _, _ = start_sim(tmp_path, video.port, api_target=proxy.sim_side_port)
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
        if proc is not None:
            print(stop_proc(proc))


@pytest.mark.sitl
def test_camera_stall_of_2_s_the_companion_holds_and_resumes(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "perceive_car.yaml"))
    video = VideoInput(port=0, host="127.0.0.1")  # bound first: the proxy sends to it
    stall = LossyProxy(video.port)  # the camera stream goes through it
    link = Link("udpin:127.0.0.1:0").start()
    stalls = []
    proc = None
    try:
        proc, _, _ = start_sim(tmp_path, stall.sim_side_port, link.udp_port)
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
        if proc is not None:
            print(stop_proc(proc))


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(600)  # its own waits: 240 s to Phase 3, 90 s to the landing
def test_companion_killed_mid_arc_the_vehicle_holds_then_lands_per_its_parameters(tmp_path):
    """``vantage companion`` (the shipped models) flies the demo mission; it is
    killed (SIGKILL) once it is flying Phase 3's arc. The vehicle's own failsafe:
    offboard loss -> Hold at once, then COM_OBL_RC_ACT = 4 (Land) after
    COM_FAIL_ACT_T, landed and disarmed, no collision."""
    import signal
    from pathlib import Path

    from pymavlink import mavutil

    from vantage.procs import REPO, start_companion, stop
    from vantage.procs import start_sim as start_sim_proc
    from vantage_shared.mavlink_units import int32_to_param_float
    from vantage_shared.net import local_port

    if not (REPO / "models" / "nav_proposed.pt").exists():
        pytest.skip("needs the shipped models (make models nav-models)")
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                     source_component=190, dialect="common")
    comp = sim = None
    try:
        # the companion first, on ports the OS picks; the sim sends to them. The
        # failsafe parameters are set over the GCS link while the companion takes
        # off: they matter only once it is killed, mid-arc
        comp, api, video = start_companion(REPO / "models",
                                           REPO / "mission" / "examples" / "demo.yaml",
                                           tmp_path / "run")
        said: list[str] = [comp.startup_output]  # read all along: a full pipe would stall it
        threading.Thread(target=lambda: said.extend(comp.stdout), daemon=True).start()
        sim = start_sim_proc("eval", 0, tmp_path / "sim.log", api, video, 2.0,
                             gcs_target=local_port(gcs))
        assert gcs.wait_heartbeat(timeout=60) is not None, "no heartbeat from the sim"
        int32 = mavutil.mavlink.MAV_PARAM_TYPE_INT32
        real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        # PX4 carries INT32 parameters bytewise in the float field
        for name, wire, kind in (("COM_OBL_RC_ACT", int32_to_param_float(4), int32),
                                 ("COM_FAIL_ACT_T", 2.0, real32)):
            gcs.mav.param_set_send(1, 1, name.encode(), wire, kind)
            ack, until = None, time.monotonic() + 10  # the companion sets its own ones too
            while ack is None and time.monotonic() < until:
                m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
                ack = m if m is not None and m.param_id == name else None
            assert ack is not None and ack.param_value == wire, (name, ack)
        events = Path(tmp_path / "run" / "events.jsonl")
        deadline = time.monotonic() + 240
        mid_arc, mode_before, texts_before = False, None, []
        while time.monotonic() < deadline and not mid_arc and comp.poll() is None:
            time.sleep(0.2)
            # only what the vehicle says after the kill is checked below; before it, the
            # mode (and its texts, for a failure's message)
            while (m := gcs.recv_match(blocking=False)) is not None:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    mode_before = mavutil.mode_string_v10(m)
                elif m.get_type() == "STATUSTEXT":
                    texts_before.append(m.text)
            mid_arc = any(e["kind"] == "goto" and e.get("waypoint") == "a2"
                          for e in _written(events))
        if not mid_arc:
            seen = [{k: e[k] for k in ("kind", "view", "waypoint", "confidence", "outcome",
                                        "step", "error") if k in e}
                    for e in _written(events)]
            pytest.fail(f"the companion never flew Phase 3 (exit {comp.poll()}, mode "
                        f"{mode_before}); the vehicle said {texts_before}; the companion's "
                        f"events: {seen}; its output's end: {''.join(said[-15:])}")
        os.killpg(comp.pid, signal.SIGKILL)
        comp.wait(10)
        modes, texts, armed = [], [], True
        end = time.monotonic() + 90
        while time.monotonic() < end and armed:
            m = gcs.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=1)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m.get_srcComponent() == 1:
                mode = mavutil.mode_string_v10(m)
                if not modes or modes[-1] != mode:
                    modes.append(mode)
                armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        print(modes, texts)
        # the failsafe (COM_OF_LOSS_T 1 s of sim, 0.5 s wall here) may come before the
        # next heartbeat (1 Hz of sim): the first one after the kill may show Hold already
        assert mode_before == "OFFBOARD", mode_before
        after = modes[1:] if modes[0] == "OFFBOARD" else modes
        assert "LOITER" in after[0], modes  # Hold is AUTO.LOITER
        assert modes[-1] == "LAND" and not armed, (modes, armed)
        assert any("offboard control lost" in t for t in texts), texts
        assert not any("collision" in t.lower() for t in texts), texts
    finally:
        if comp is not None:
            stop(comp, signal.SIGKILL)
        if sim is not None:
            stop(sim)
        gcs.close()


def _written(events) -> list[dict]:
    """The events the companion has written so far: whole lines only (it may be
    writing the next one)."""
    if not events.exists():
        return []
    text = events.read_text()
    return [json.loads(x) for x in text[:text.rfind("\n") + 1].splitlines() if x.strip()]
