"""mission/examples flown through the companion against ``vantage sim --world``
(detector and policy: TEST DOUBLES from companionkit)."""

from __future__ import annotations

import json
import math
import os
import time

import pytest
from companionkit import WORLD, CompanionRig, FixedPolicy, RedCarDetector, ask_until

from companion.record import RunRecorder
from mission.runner import run_mission
from mission.schema import load_mission

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "mission", "examples")


@pytest.mark.sitl
def test_perceive_car_example_flies_lands_and_improves(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "perceive_car.yaml"))
    rig = CompanionRig(tmp_path)
    rec = RunRecorder(tmp_path / "run", "car")
    asked = []

    def policy_for(name):
        asked.append(name)
        return FixedPolicy(-0.4, -8.0)

    try:
        rig.vehicle.wait_connected(30.0)
        res = run_mission(mission, rig.vehicle, rig.video, RedCarDetector(), policy_for,
                          on_event=rec.event, on_frame=lambda p, d, c: rec.frame(p, d, c))
        print(res.summary())
        assert res.completed, res.error
        assert res.steps_done == ["takeoff", "goto", "gimbal", "hold", "perceive", "land"]
        assert asked == ["proposed"]
        (ap,) = res.perceive
        assert [v.name for v in ap.views] == ["initial", "a1", "a2", "a3", "a4", "end"]
        assert ap.final_confidence > ap.initial_confidence
        assert res.landed and res.disarmed and not rig.vehicle.tm.armed
        p = rig.vehicle.tm.pos_ned_m
        # landed inside the geofence, where the perceive step ended (land = here)
        assert math.hypot(p[0], p[1]) < mission.geofence.radius_m
        assert math.dist(p[:2], ap.views[-1].camera_pos_ned_m[:2]) < 2.0
        files = rec.finish(ap)
        for key in ("events", "trajectory", "initial", "best", "plot", "video"):
            assert os.path.getsize(files[key]) > 0, key
        kinds = [line.split('"kind": "')[1].split('"')[0]
                 for line in open(files["events"])]
        assert kinds.count("step") == 6 and "proposal" in kinds and "mission_end" in kinds
        assert rec.frames_written >= 6
    finally:
        print(rig.close())


@pytest.mark.sitl
def test_orbit_example_circles_by_do_orbit_and_takes_control_back(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "orbit_car.yaml"))
    (_, orbit), = [(k, s) for k, s in mission.steps if k == "orbit"]
    rig = CompanionRig(tmp_path)
    events, modes, track = [], [], []
    v = rig.vehicle

    def on_event(kind, data):
        events.append(kind)
        if kind in ("orbit_start", "orbit_end"):
            modes.append((kind, v.tm.mode))
        if kind == "step":
            modes.append((data["step"], v.tm.mode))

    v.on_event = on_event  # the vehicle's own events (pilot_override) too
    v.link.listeners.append(lambda m: track.append((v.tm.mode, v.tm.pos_ned_m))
                            if m.get_type() == "LOCAL_POSITION_NED" else None)
    t0 = time.monotonic()
    try:
        v.wait_connected(30.0)
        res = run_mission(mission, v, rig.video, RedCarDetector(), lambda name: None,
                          on_event=on_event)
        print(res.summary(), f"wall {time.monotonic() - t0:.1f} s")
        assert res.completed, res.error
        assert res.steps_done == ["takeoff", "goto", "orbit", "hold", "land"]
        (o,) = res.orbits
        # swept about one turn, counter-clockwise, on the asked circle
        assert abs(math.degrees(o.swept_rad) - 360.0) < 20.0, o.summary()
        assert o.radius_error_m < 1.0, o.summary()
        # the autopilot flew it: ORBIT mode while circling, OFFBOARD (ours) after
        in_orbit = [p for mode, p in track if mode == "ORBIT"]
        assert len(in_orbit) > 50
        assert ("orbit_end", "OFFBOARD") in modes and ("hold", "OFFBOARD") in modes
        assert "pilot_override" not in events and v.override is None
        # counter-clockwise seen from above: the bearing from the centre decreases
        c = orbit.centre_ne_m
        b = [math.atan2(p[1] - c[1], p[0] - c[0]) for p in in_orbit[-40:]]
        steps = [math.remainder(b2 - b1, 2 * math.pi) for b1, b2 in zip(b[:-1], b[1:], strict=True)]
        assert sum(steps) < 0
        assert res.landed and res.disarmed
    finally:
        print(rig.close())


@pytest.mark.sitl
def test_ground_station_hold_during_a_mission_orbit_stops_the_mission(tmp_path):
    import threading

    from pymavlink import mavutil

    mission = load_mission(os.path.join(EXAMPLES, "orbit_car.yaml"))
    rig = CompanionRig(tmp_path)
    v = rig.vehicle
    events = []
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.gcs_port}", source_system=255,
                                     source_component=190, dialect="common")

    def pilot_takes_over():
        # a second into the autopilot's ORBIT, the ground station asks for Hold
        # (PX4 custom mode AUTO.LOITER) until the companion has noticed
        v.sleep_sim(1.0)
        ask_until(v, lambda: gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0),
                  lambda: v.override is not None, "the companion to notice the override")

    def on_event(kind, data):
        events.append(kind)
        if kind == "orbit_start":
            threading.Thread(target=pilot_takes_over, daemon=True).start()

    v.on_event = on_event
    try:
        v.wait_connected(30.0)
        res = run_mission(mission, v, rig.video, RedCarDetector(), lambda name: None,
                          on_event=on_event)
        print(res.summary())
        assert not res.completed and res.error.startswith("PilotOverride: vehicle left ORBIT")
        assert res.steps_done == ["takeoff", "goto"]  # the orbit did not finish
        assert "pilot_override" in events and "mission_stopped" in events
        assert not v.streamer.running
        # the companion leaves the vehicle to the pilot: still in Hold, in the air
        t_end = v.tm.time_us + 2_000_000  # sim time; the override stands, so no check()
        v.wait_until(lambda: v.tm.time_us >= t_end, 3.0, "two seconds", check=False)
        assert v.tm.mode == "HOLD" and v.tm.landed_state == "IN_AIR" and v.tm.armed
    finally:
        gcs.close()
        print(rig.close())


@pytest.mark.sitl
def test_the_missions_fence_is_the_autopilots_too_and_a_breach_stops_the_companion(tmp_path):
    from companion.link import LinkTimeout, ParamRejected
    from companion.vehicle import PilotOverride
    from mission.schema import validate_mission

    names = ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_ACTION")
    mission = validate_mission({"geofence": {"radius_m": 30, "max_alt_m": 12},
                                "steps": [{"takeoff": {"altitude_m": 6}},
                                          {"goto": {"ned_m": [5, 0, -6]}}, {"land": {}}]})
    rig = CompanionRig(tmp_path)
    v = rig.vehicle
    events, in_flight = [], {}

    def on_event(kind, data):
        events.append(kind)
        if kind == "step" and data["step"] == "goto":  # what the autopilot keeps, mid-mission
            in_flight.update({n: v.link.param(n) for n in names})

    try:
        v.wait_connected(30.0)
        before = {n: v.link.param(n) for n in names}
        assert before == {"GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0, "GF_ACTION": 1.0}
        with pytest.raises(ParamRejected, match="set to 20000, the vehicle keeps 0"):
            v.link.param("GF_MAX_HOR_DIST", 20000.0)  # past its 10,000 m maximum
        with pytest.raises(LinkTimeout, match="PARAM_VALUE GF_NO_SUCH"):
            v.link.param("GF_NO_SUCH", 1.0, timeout_s=0.3, retries=2)  # never answered
        # a fence the autopilot will not take fails the mission before take-off
        wide = mission.model_copy(update={"geofence": mission.geofence.model_copy(
            update={"radius_m": 10000.0})})
        res = run_mission(wide, v, rig.video, RedCarDetector(), lambda name: None)
        assert not res.completed and res.steps_done == [] and not v.tm.armed
        assert res.error == ("ParamRejected: parameter GF_MAX_HOR_DIST: set to 10005, "
                             "the vehicle keeps 0")
        res = run_mission(mission, v, rig.video, RedCarDetector(), lambda name: None,
                          on_event=on_event)
        assert res.completed and res.disarmed, res.error
        assert in_flight == {"GF_MAX_HOR_DIST": 35.0, "GF_MAX_VER_DIST": 17.0, "GF_ACTION": 2.0}
        assert {n: v.link.param(n) for n in names} == before  # put back on the ground
        assert events.index("autopilot_fence") < events.index("step")
        assert "autopilot_fence_restored" in events

        # the backstop: a companion that flies past the autopilot's fence is stopped
        # there (Hold, PX4's GF_ACTION 2) and yields, as to any mode it did not ask for
        v.link.param("GF_MAX_HOR_DIST", 8.0)
        v.link.param("GF_ACTION", 2)
        v.takeoff(5.0)
        with pytest.raises(PilotOverride, match="left OFFBOARD for HOLD"):
            v.fly_to((20.0, 0.0, -5.0), timeout_s=30.0)
        assert not v.streamer.running
        assert any("Geofence violated: max distance from home" in t for t in v.tm.texts)
        t_end = v.tm.time_us + 2_000_000  # held where it crossed, not flown on
        v.wait_until(lambda: v.tm.time_us >= t_end, 3.0, "two seconds", check=False)
        assert v.tm.mode == "HOLD" and 8.0 < v.tm.pos_ned_m[0] < 14.0
    finally:
        print(rig.close())


SEARCH_CAR_NE = (28.0, 20.0)
SEARCH_WORLD = {**WORLD, "objects": [{**WORLD["objects"][0], "pos_ne_m": list(SEARCH_CAR_NE)}]}


@pytest.mark.sitl
def test_search_and_perceive_example_finds_the_car_and_perceives_it(tmp_path):
    mission = load_mission(os.path.join(EXAMPLES, "search_and_perceive.yaml"))
    rig = CompanionRig(tmp_path, world=SEARCH_WORLD)
    rec = RunRecorder(tmp_path / "run", "car")
    v = rig.vehicle
    texts = []
    orig_say = v.say
    v.say = lambda text, *more: (texts.append(text), orig_say(text, *more))
    t0 = time.monotonic()
    try:
        v.wait_connected(30.0)
        res = run_mission(mission, v, rig.video, RedCarDetector(),
                          lambda name: FixedPolicy(-0.4, -8.0), on_event=rec.event,
                          on_frame=lambda p, d, c: rec.frame(p, d, c))
        print(res.summary(), f"wall {time.monotonic() - t0:.1f} s")
        assert res.completed, res.error
        assert res.steps_done == ["takeoff", "search", "perceive", "land"]
        (s,) = res.searches
        assert s.found and s.frames_detected >= 2 and s.score >= 0.5
        # not in view from the first lane: the pattern was flown to find it
        assert s.waypoints_done >= 2, s.summary()
        # localised: the car's centre, from the search's own detections
        assert math.dist(s.target_ned_m[:2], SEARCH_CAR_NE) < 2.5, s.summary()
        (ap,) = res.perceive
        # perceive took the search's car as its target (no target_ne_m in the file)
        assert ap.outcome in ("improved", "already_confident", "not_improved"), ap.summary()
        assert ap.initial_confidence > 0.3
        assert math.dist(ap.target_ned_m[:2], SEARCH_CAR_NE) < 2.5, ap.summary()
        assert any(t.startswith("SEARCH: car found") for t in texts), texts
        assert res.landed and res.disarmed
        rec.finish(ap)
        kinds = [line.split('"kind": "')[1].split('"')[0]
                 for line in open(tmp_path / "run" / "events.jsonl")]
        assert "search_found" in kinds and kinds.count("search_detect") >= 2
        # no spacing_m in the file: lanes from the camera's swath (10 m up, 60° down)
        (sp,) = [json.loads(line) for line in open(tmp_path / "run" / "events.jsonl")
                 if '"search_spacing"' in line]
        assert 11.0 < sp["spacing_m"] < 12.5 and sp["overlap"] == 0.2, sp
    finally:
        print(rig.close())
