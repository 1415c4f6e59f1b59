"""``mission/examples/demo.yaml`` flown as ``vantage demo`` runs it: ``vantage sim
--world eval`` and ``vantage companion`` as processes, the shipped detector and
navigation network (no test doubles)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import pytest
from companionkit import REPO

CAR_NE_M = (20.0, 1.95)  # the demo's car in eval world 0 (mission/examples/demo.yaml)


@pytest.mark.sitl
@pytest.mark.slow
def test_the_demo_mission_with_the_shipped_models(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "vantage.cli", "demo", "--out", str(out),
                        "--timeout", "400"], cwd=REPO, capture_output=True, text=True,
                       timeout=480)
    print(r.stdout[-3000:], r.stderr[-2000:])
    assert r.returncode == 0
    assert re.search(r"^\s+policy\s+proposed$", r.stdout, re.M)  # the network, not the fallback
    res = json.loads((out / "run" / "result.json").read_text())
    # Phases 1-3 ran: the initial view, then a1..a4 and the end of every round
    assert res["visited"][:6] == ["initial", "a1", "a2", "a3", "a4", "end"]
    assert res["final_confidence"] >= res["initial_confidence"] > 0.0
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
