"""``mission/examples/demo.yaml`` flown as ``vantage demo`` runs it: ``vantage sim
--world eval`` and ``vantage companion`` as processes, the shipped detector and
navigation network (no test doubles)."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys

import pytest
from companionkit import REPO

CAR_NE_M = (20.0, 1.95)  # the demo's car in eval world 0 (mission/examples/demo.yaml)


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.shipped
@pytest.mark.timeout(600)
def test_shipped_models_fly_the_demo_mission_and_improve(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "vantage.cli", "demo", "--out", str(out),
                        "--timeout", "400"], cwd=REPO, capture_output=True, text=True,
                       timeout=480)
    print(r.stdout[-3000:], r.stderr[-2000:])
    assert r.returncode == 0

    def said(key: str) -> str | None:
        m = re.search(rf"^\s+{key}\s+(.*)$", r.stdout, re.M)
        return None if m is None else m[1]

    assert said("policy") == "proposed"  # the network, not the fallback
    # the mission ended as a user expects it to: done, back on the ground, disarmed
    assert (said("completed"), said("landed"), said("disarmed")) == ("True", "True", "True")
    res = json.loads((out / "run" / "result.json").read_text())
    # Phases 1-3 ran: the initial view, then a1..a4 and the end of every round
    assert res["visited"][:6] == ["initial", "a1", "a2", "a3", "a4", "end"]
    # and they found a better view than the first: the demo's point. (The best view
    # starts as the initial one, so final >= initial holds whatever is flown; a
    # companion that flew away from the proposals ends "not_improved".)
    assert res["outcome"] == "improved" and said("outcome") == "improved", res
    assert res["final_confidence"] > res["initial_confidence"] > 0.0, res
    assert res["best_view"] != "initial"
    # this car reads better from most views near the start, so improving alone does
    # not show the network was followed: the first proposal is the network's own on
    # the first view, and the end of the first round is where that proposal leads
    assert_followed_the_network(out / "run", res)
    # the car was localised from its box and the camera pose, on the car: within half
    # a car's length (cars are 4.0-5.3 m) of its centre; the fixes come from the
    # visible box, so they lean towards the near side, by an amount that depends on
    # the views the proposals lead to
    assert math.dist(res["target_ned_m"][:2], CAR_NE_M) < 2.5
    # every viewpoint stayed inside the mission's fence (60 m, 9-30 m up)
    rows = (out / "run" / "trajectory.csv").read_text().splitlines()
    head = rows[0].split(",")
    n, e, d = (head.index(k) for k in ("north_m", "east_m", "down_m"))
    for row in rows[1:]:
        v = row.split(",")
        assert math.hypot(float(v[n]), float(v[e])) <= 60.5
    assert max(-float(row.split(",")[d]) for row in rows[1:]) <= 30.5


def assert_followed_the_network(run, res: dict) -> None:
    """The first proposal is what the models folder's proposed network says about
    the initial view (``initial.png``: the frame with the detections drawn on it,
    so within 0.1 rad and 1.5 m, not exactly; a reversed proposal is 2x its size
    away), and the first round's end view stands where that proposal leads from
    the initial view about the target estimate (positive rotation clockwise seen
    from above, as the bearing from the target grows)."""
    import cv2

    from companion.model_files import load_policy

    image = cv2.cvtColor(cv2.imread(str(run / "initial.png")), cv2.COLOR_BGR2RGB)
    net_rot, net_trans = load_policy(os.path.join(REPO, "models"), "proposed").propose(image)
    rot, trans = res["proposals"][0]
    assert abs(rot - net_rot) < 0.1 and abs(trans - net_trans) < 1.5, \
        ((rot, trans), (net_rot, net_trans))
    views = {v["name"]: v for v in res["views"]}
    start, target = views["initial"]["camera_pos_ned_m"], res["target_ned_m"]
    dn, de = start[0] - target[0], start[1] - target[1]
    radius, bearing = math.hypot(dn, de) + trans, math.atan2(de, dn) + rot
    end = (target[0] + radius * math.cos(bearing), target[1] + radius * math.sin(bearing))
    assert math.dist(views["end"]["camera_pos_ned_m"][:2], end) < 1.5, (views["end"], end)
