"""``vantage eval --mode sitl`` flown for real: ``vantage sim`` and ``vantage
companion`` processes, the shipped models, two spawns; and one job as a Ray task
on a local Ray instance."""

import json
import math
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


def proposal_end(spawn_ned_m, target_ned_m, rotation_rad: float, translation_m: float,
                 min_radius_m: float = 6.0):
    """Where a proposal from ``spawn`` ends (north, east): the bearing from the target
    turned by ``rotation_rad`` (positive: clockwise seen from above, as the bearing
    grows), the distance grown by ``translation_m``; None where that comes within
    ``min_radius_m`` of the target (the companion stops short there)."""
    dn, de = spawn_ned_m[0] - target_ned_m[0], spawn_ned_m[1] - target_ned_m[1]
    radius = math.hypot(dn, de) + translation_m
    if radius < min_radius_m:
        return None
    bearing = math.atan2(de, dn) + rotation_rad
    return (target_ned_m[0] + radius * math.cos(bearing),
            target_ned_m[1] + radius * math.sin(bearing))


@pytest.mark.slow
@pytest.mark.timeout(1200)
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
        assert all(r["status"] in STATUSES for r in recs), recs
        # the spawns are where the detector is unsure, teleported; flown, the view
        # differs a little and may read sure (not_triggered), but not at both
        ok = [r for r in recs if r["status"] == "ok"]
        assert ok, f"{name}: no episode flown to its end: {recs}"
        for r in ok:
            assert 0 < r["initial"] < 0.9 and r["initial"] <= r["final"] <= 1, r
            assert r["outcome"] == ("improved" if r["final"] > r["initial"] else
                                    "not_improved"), r
            assert r["time_s"] > 0 and r["energy_j"] >= 0
            # BATTERY_STATUS comes at 0.5 Hz in 100 J steps (a flown run draws ~180 W),
            # so a run shorter than a few seconds can read 0 J (a static run ends
            # in under a second)
            if r["time_s"] >= 6:
                assert r["energy_j"] > 0, r
            assert r["track"] or r["path_m"] < 1.0  # a run that moved has its track
    # the static policy does not move the vehicle, so its initial view stands
    static = [r for r in result["episodes"]["static"] if r["status"] == "ok"]
    assert all(r["path_m"] < 1.0 and r["final"] == r["initial"]
               and r["outcome"] == "not_improved" for r in static), static
    # the proposed network: each run flew its own proposal (the track ends where the
    # proposal leads from the spawn, about the companion's estimate of the target),
    # and it found a better view in at least one of the two (a companion that flies
    # the proposals backwards, or not at all, finds none)
    proposed = [r for r in result["episodes"]["proposed"] if r["status"] == "ok"]
    for r in proposed:
        plan = result["plans"][r["episode"]]
        end = proposal_end(plan["spawn_ned_m"], r["target_est_ned_m"], r["rotation_rad"],
                           r["translation_m"])
        if r["clipped"] == 0 and end is not None:
            assert math.dist(r["track"][-1][1:], end) < 2.0, (r["track"][-1], end, r)
    assert any(r["outcome"] == "improved" for r in proposed), proposed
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
@pytest.mark.timeout(900)
def test_ray_backend_flies_a_job_of_two_episodes_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    from perception.detectors.registry import from_file

    cfg = ev.SitlEvalConfig(backend="ray", workers=1, spawns_per_job=1,
                            models=str(REPO / "models"))
    # a spawn chosen now, for the detector in use: of six where it is unsure
    # (teleported, within 30 m of eval world 200's targets), the least sure one
    # clear of obstacles, so that flown there too the companion triggers
    pick = cfg.model_copy(update={"seeds": (200,), "episodes": 6, "max_radius_m": 30.0})
    candidates = ev.spawns(pick, from_file(pick.detector, pick.detector_file()))
    candidate_plans = ev.flight_plans(cfg, candidates)
    clear = [k for k, p in enumerate(candidate_plans) if p["blocked"] is None]
    assert clear, candidate_plans
    k = min(clear, key=lambda i: candidates[i]["initial"])
    spawn_list, plans = [candidates[k]], [candidate_plans[k]]
    seen = []
    recs = ev.fly_all(cfg, spawn_list, plans, ["static", "random"], tmp_path,
                      lambda res, settled: seen.append((res, settled)))
    assert len(seen) >= 1 and all(not r.get("cached") for r, _ in seen)
    assert sum(n for _, n in seen) == 2  # both items settled
    assert set(recs) == {(0, "static"), (0, "random")}
    for rec in recs.values():
        assert rec["status"] in STATUSES, rec
    assert any(r["status"] == "ok" for r in recs.values()), recs
