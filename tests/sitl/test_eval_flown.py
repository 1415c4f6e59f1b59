"""``vantage eval --mode sitl`` flown for real: ``vantage sim`` and ``vantage
companion`` processes, the shipped models, two spawns; and one job as a Ray task
on a local Ray instance."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from vantage import eval_sitl as ev

REPO = Path(__file__).resolve().parents[2]
STATUSES = {"ok", "collision", "failed", "not_triggered", "spawn_blocked"}

pytestmark = pytest.mark.skipif(not (REPO / "models" / "ssd_vgg.pt").exists(),
                                reason="needs the shipped detector (make models)")


@pytest.mark.slow
def test_flown_evaluation_of_two_spawns_reports_every_episode(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "vantage.cli", "eval", "--mode", "sitl", "--episodes", "2",
         "--world-seed", "200", "--policies", "static", "proposed", "--spawns-per-job", "2",
         "--workers", "1", "--out", str(out), "--json", "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=900,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["mode"] == "sitl" and set(summary["table"]) == {"static", "proposed"}
    for name, counts in summary["counts"].items():
        assert sum(counts[s] for s in STATUSES) == 2, (name, counts)
    result = json.loads((out / "sitl.json").read_text())
    for name, recs in result["episodes"].items():
        assert [r["episode"] for r in recs] == [0, 1]
        for r in recs:
            assert r["status"] in STATUSES, r
            if r["status"] == "ok":
                assert 0 < r["initial"] <= r["final"] <= 1  # the best view is kept
                assert r["time_s"] > 0 and r["energy_j"] >= 0
                # BATTERY_STATUS comes at 0.5 Hz in 100 J steps (a flown run draws ~180 W),
                # so a run shorter than a few seconds can read 0 J (a static run ends
                # in under a second)
                if r["time_s"] >= 6:
                    assert r["energy_j"] > 0, r
                assert r["track"] or r["path_m"] < 1.0  # a run that moved has its track
        # the static policy does not move the vehicle, so its initial view stands
        if name == "static":
            assert all(r["path_m"] < 1.0 and r["final"] == r["initial"]
                       for r in recs if r["status"] == "ok"), recs
    assert set(result["flown_minus_teleport"]) == {"static", "proposed"}
    for f in ("sitl.md", "sitl_episodes.csv", "sitl_table.png", "sitl_success_vs_initial.png"):
        assert (out / f).stat().st_size > 0, f
    jobs = list((out / "jobs").iterdir())
    assert jobs and all((j / "result.json").exists() for j in jobs)
    # a rerun with the same flags reads the flown jobs back instead of flying again
    again = subprocess.run(proc.args, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    result2 = json.loads((out / "sitl.json").read_text())
    assert all(j["cached"] for j in result2["jobs"])
    assert result2["table"] == result["table"]


@pytest.mark.slow
def test_ray_backend_flies_a_job_of_two_episodes_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    cfg = ev.SitlEvalConfig(backend="ray", workers=1, spawns_per_job=1,
                            models=str(REPO / "models"))
    # eval world 200, target 11, from east by north (81 deg), 24 m: clear of trees
    # (see flight_plans), and below 0.9 for the shipped detector (teleport, 6 m up:
    # 0.53, its neighbours 0.05 rad and 1 m away 0.71-0.85), so that the companion
    # triggers. A view the detector is sure of (target 0 at 6.13 rad, 23 m) would
    # end both jobs not_triggered.
    spawn_list = [{"world_seed": 200, "target": 11, "angle_rad": 1.4158, "radius_m": 24.29,
                   "initial": 0.53}]
    plans = ev.flight_plans(cfg, spawn_list)
    assert plans[0]["blocked"] is None, plans[0]
    seen = []
    recs = ev.fly_all(cfg, spawn_list, plans, ["static", "random"], tmp_path,
                      lambda res, settled: seen.append((res, settled)))
    assert len(seen) >= 1 and all(not r.get("cached") for r, _ in seen)
    assert sum(n for _, n in seen) == 2  # both items settled
    assert set(recs) == {(0, "static"), (0, "random")}
    for rec in recs.values():
        assert rec["status"] in STATUSES, rec
    assert any(r["status"] == "ok" for r in recs.values()), recs
