"""mission/examples flown through the companion against ``vantage sim --world``
(detector and policy: TEST DOUBLES from companionkit)."""

from __future__ import annotations

import math
import os

import pytest
from companionkit import CompanionRig, FixedPolicy, RedCarDetector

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
