"""The flown evaluation's bookkeeping, without flying: jobs, missions, statuses,
retries, resume and the report (the flight itself: tests/sitl/test_eval_sitl.py)."""

import json

import pytest

from mission.schema import validate_mission
from perception.evaluation.episodes import summarize
from vantage import eval_sitl as ev

SPAWNS = [{"world_seed": 200, "target": 0, "angle_rad": 0.1, "radius_m": 20.0, "initial": 0.5},
          {"world_seed": 200, "target": 1, "angle_rad": 1.0, "radius_m": 30.0, "initial": 0.6},
          {"world_seed": 201, "target": 0, "angle_rad": 2.0, "radius_m": 10.0, "initial": 0.4}]
PLANS = [{"label": "car", "target_ne_m": [1.0, 2.0], "spawn_ned_m": [21.0, 2.0, -6.0],
          "yaw_deg": 180.0, "pitch_deg": -14.0, "blocked": None},
         {"label": "car", "target_ne_m": [-5.0, 0.0], "spawn_ned_m": [-5.0, 30.0, -6.0],
          "yaw_deg": -90.0, "pitch_deg": -10.0, "blocked": "collision with tree at N -5 E 30"},
         {"label": "person", "target_ne_m": [0.0, 0.0], "spawn_ned_m": [10.0, 0.0, -6.0],
          "yaw_deg": 180.0, "pitch_deg": -25.0, "blocked": None}]


def cfg(**kw):
    return ev.SitlEvalConfig(spawns_per_job=1, **kw)


def perceive(outcome="improved", initial=0.5, final=0.8):
    return {"outcome": outcome, "initial_confidence": initial, "final_confidence": final,
            "best_view": "a2", "proposals": [[0.3, -5.0]], "distance_m": 12.0,
            "sim_time_s": 20.0, "energy_j": 3500.0, "clipped": [], "message": "",
            "target_ned_m": [1.0, 2.0, -0.75]}


def test_jobs_group_spawns_by_world_with_every_policy_of_a_spawn_together():
    c = ev.SitlEvalConfig(spawns_per_job=2)
    items = [(ep, p) for ep in range(3) for p in ("static", "proposed")]
    jobs = ev.make_jobs(c, SPAWNS, PLANS, items, "try1")
    assert [j["world_seed"] for j in jobs] == [200, 201]
    assert [(it["episode"], it["policy"]) for it in jobs[0]["items"]] == \
        [(0, "static"), (0, "proposed"), (1, "static"), (1, "proposed")]
    assert jobs[1]["items"][0]["label"] == "person"
    assert len({j["id"] for j in jobs}) == 2


def test_job_mission_is_a_valid_mission_that_skips_blocked_spawns():
    c = ev.SitlEvalConfig(policies={"static": None, "proposed_multi": None})
    items = [(ep, p) for ep in range(2) for p in ("static", "proposed_multi")]
    job = ev.make_jobs(c, SPAWNS, PLANS, items, "try1")[0]
    data = ev.job_mission(job)
    m = validate_mission(data, "generated")
    kinds = [k for k, _ in m.steps]
    assert kinds[0] == "takeoff" and kinds.count("perceive") == 2  # spawn 1 is blocked
    assert m.transit_alt_m == c.transit_alt_m
    per = [s for k, s in m.steps if k == "perceive"]
    assert [(p.policy, p.rounds, p.initial_frames) for p in per] == \
        [("static", 1, 1), ("proposed", c.multi_rounds, 1)]
    assert per[0].target_ne_m == (1.0, 2.0)
    # each episode's random draws come from its own seed (not its place in the job)
    assert [p.seed for p in per] == [0, 0] and \
        ev.job_mission(ev.make_jobs(c, SPAWNS, PLANS, [(2, "static")], "t")[0]) \
        ["steps"][-1]["perceive"]["seed"] == 2


def test_fly_all_retries_errors_once_and_counts_what_fails_twice():
    calls = []

    def runner(jobs, c, out, progress=None):
        calls.append([(it["episode"], it["policy"]) for j in jobs for it in j["items"]])
        out_ = []
        for j in jobs:
            recs = []
            for it in j["items"]:
                key = (it["episode"], it["policy"])
                if it["blocked"]:
                    recs.append({**ev._item_keys(it), "status": "spawn_blocked"})
                elif key == (0, "proposed"):  # errors every time
                    recs.append({**ev._item_keys(it), "status": "error", "message": "timeout"})
                elif key == (2, "static") and len(calls) == 1:  # errors once
                    recs.append({**ev._item_keys(it), "status": "not_run", "message": ""})
                else:
                    recs.append({**ev._item_keys(it), **ev._from_perceive(perceive())})
            out_.append({"id": j["id"], "records": recs, "wall_s": 1.0, "error": ""})
            if progress is not None:
                progress(out_[-1])
        return out_

    settled = []
    recs = ev.fly_all(cfg(), SPAWNS, PLANS, ["static", "proposed"], None,
                      lambda res, n: settled.append(n), runner=runner)
    assert sum(settled) == 6  # the bar counts each item once, when its status is final
    assert len(calls) == 2 and sorted(calls[1]) == [(0, "proposed"), (2, "static")]
    assert recs[(0, "proposed")]["status"] == "failed"
    assert "twice" in recs[(0, "proposed")]["message"]
    assert recs[(2, "static")]["status"] == "ok" and recs[(2, "static")]["attempt"] == 2
    assert recs[(1, "static")]["status"] == "spawn_blocked"
    assert all(r["teleport_initial"] == SPAWNS[ep]["initial"] for (ep, _), r in recs.items())
    # failed twice counts as a failure in the table; blocked spawns are left out
    eps = [e for e in (ev._episode(recs[(ep, "proposed")]) for ep in range(3)) if e]
    t = summarize(eps)
    assert t["episodes"] == 2 and t["failed"] == 1 and t["success_rate"] == 0.5


def test_items_left_unflown_by_collisions_are_flown_in_later_rounds_not_failed():
    # each round, the first item of every job collides and ends its job
    def runner(jobs, c, out, progress=None):
        res = []
        for j in jobs:
            recs = [{**ev._item_keys(it), **ev._from_perceive(perceive("crash"))}
                    if k == 0 else {**ev._item_keys(it), "status": "not_run", "message": ""}
                    for k, it in enumerate(j["items"])]
            res.append({"id": j["id"], "records": recs, "wall_s": 1.0, "error": ""})
        return res

    names = ["static", "random", "classification", "proposed"]
    recs = ev.fly_all(ev.SitlEvalConfig(spawns_per_job=3), SPAWNS[:1], PLANS[:1], names, None,
                      runner=runner)
    assert [recs[(0, n)]["status"] for n in names] == ["collision"] * 4
    assert [recs[(0, n)]["attempt"] for n in names] == [1, 2, 3, 4]


def test_fly_all_refuses_a_runner_that_loses_items():
    def lossy(jobs, c, out, progress=None):
        return [{"id": j["id"], "records": [], "wall_s": 0.0, "error": ""} for j in jobs]

    with pytest.raises(RuntimeError, match="no record"):
        ev.fly_all(cfg(), SPAWNS, PLANS, ["static"], None, runner=lossy)


@pytest.mark.parametrize("outcome, status", [
    ("improved", "ok"), ("not_improved", "ok"), ("already_confident", "not_triggered"),
    ("target_not_seen", "not_triggered"), ("crash", "collision"), ("override", "error")])
def test_perceive_outcomes_map_to_statuses(outcome, status):
    rec = ev._from_perceive(perceive(outcome))
    assert rec["status"] == status
    assert (rec["rotation_rad"], rec["translation_m"], rec["energy_j"]) == (0.3, -5.0, 3500.0)


def test_a_collision_is_a_failed_episode_not_a_dropped_one():
    rec = {**ev._from_perceive(perceive("crash", 0.4, 0.4)), "teleport_initial": 0.45}
    e = ev._episode(rec)
    assert e.failed == "collision" and e.final == e.initial == 0.4
    assert summarize([e])["success_rate"] == 0.0
    assert ev._episode({"status": "not_triggered"}) is None


def test_tracks_slice_the_trajectory_per_perceive_step(tmp_path):
    events = [{"kind": "step", "step": "takeoff"}, {"kind": "step", "step": "perceive"},
              {"kind": "detect", "time_s": 10.0}, {"kind": "detect", "time_s": 14.0},
              {"kind": "step", "step": "goto"}, {"kind": "step", "step": "perceive"},
              {"kind": "detect", "time_s": 20.0}, {"kind": "detect", "time_s": 21.0}]
    (tmp_path / "events.jsonl").write_text("\n".join(json.dumps(e) for e in events))
    rows = ["time_s,north_m,east_m,down_m,yaw_rad,mode,confidence"]
    rows += [f"{t / 10:.1f},{t / 10:.1f},0,-6,0,OFFBOARD,0.5" for t in range(0, 250)]
    (tmp_path / "trajectory.csv").write_text("\n".join(rows) + "\n")
    tracks = ev._tracks(tmp_path, 2)
    assert len(tracks) == 2
    assert tracks[0][0][0] == 10.0 and tracks[0][-1][0] == 14.0
    assert all(b[0] - a[0] >= 0.5 for a, b in zip(tracks[0], tracks[0][1:], strict=False))
    assert tracks[1][0][0] == 20.0
    assert ev._tracks(tmp_path / "missing", 2) == []


def test_a_flown_job_is_read_back_on_a_rerun_and_flown_again_when_it_changes(tmp_path,
                                                                              monkeypatch):
    flown = []

    def fake_run_job(job, out):
        flown.append(job["id"])
        return {"id": job["id"], "wall_s": 1.0, "error": "",
                "records": [{**ev._item_keys(it), "status": "ok"} for it in job["items"]]}

    monkeypatch.setattr(ev, "run_job", fake_run_job)
    job = ev.make_jobs(ev.SitlEvalConfig(models=str(tmp_path)), SPAWNS, PLANS,
                       [(0, "static")], "try1")[0]
    first = ev._guarded(job, str(tmp_path))
    again = ev._guarded(job, str(tmp_path))
    assert flown == [job["id"]] and again["cached"] and again["records"] == first["records"]
    changed = {**job, "speed_factor": 2.0}
    ev._guarded(changed, str(tmp_path))
    assert flown == [job["id"], job["id"]]


def test_a_job_that_raises_is_a_failed_job_with_every_item_reported(monkeypatch, tmp_path):
    def boom(job, out):
        raise OSError("no free port")

    monkeypatch.setattr(ev, "run_job", boom)
    job = ev.make_jobs(ev.SitlEvalConfig(models=str(tmp_path)), SPAWNS, PLANS,
                       [(0, "static"), (0, "random")], "try1")[0]
    res = ev._guarded(job, str(tmp_path))
    assert [r["status"] for r in res["records"]] == ["error", "error"]
    assert "no free port" in res["error"]


def test_report_has_the_table_the_counts_and_the_teleport_difference():
    recs = {n: [{**ev._from_perceive(perceive()), "episode": 0, "policy": n, "attempt": 1,
                 "teleport_initial": 0.5}] for n in ("static", "proposed")}
    table = {n: summarize([ev._episode(r[0])]) for n, r in recs.items()}
    c = ev.SitlEvalConfig()
    result = {"config": c.model_dump(mode="json"), "table": table, "wall_s": 60.0,
              "jobs": [{"id": "j"}], "counts": {n: {"ok": 1, "collision": 0, "failed": 0,
                                                   "not_triggered": 0, "spawn_blocked": 0,
                                                   "retried": 0} for n in recs},
              "teleport_same_spawns": table,
              "flown_minus_teleport": {n: {"success_rate": 0.0, "improvement_rate": 0.0,
                                           "reached_p_thres": 0.0} for n in recs}}
    md = ev.report_markdown(result)
    assert "Table I (flown in SITL)" in md and "| proposed | 1 | 100 %" in md
    assert "Flown minus teleport" in md and "collision" in md
    csv_text = ev.episodes_csv(recs)
    assert csv_text.splitlines()[0].startswith("policy,episode,attempt,status")


def sitl_args(*flags):
    """``vantage eval --mode sitl FLAGS`` as its parser reads them."""
    import argparse

    from vantage import eval_cli

    parser = argparse.ArgumentParser()
    eval_cli.setup(parser)
    return parser.parse_args(["--mode", "sitl", *flags])


def test_bad_flags_are_one_clear_error():
    from vantage_shared.configfile import ConfigError

    with pytest.raises(ConfigError, match="workers"):
        ev.config_from_args(sitl_args("--workers", "0"))
    with pytest.raises(ConfigError, match="wind_ned_m_s"):
        ev.config_from_args(sitl_args("--wind", "0", "99", "0"))
    # a seed numpy cannot take, named before anything runs
    with pytest.raises(ConfigError, match="seed: Input should be greater than or equal to 0"):
        ev.config_from_args(sitl_args("--seed", "-1"))
    # the models folder's file is ssd-vgg's only
    assert ev.config_from_args(sitl_args("--detector", "hog-person")).detector_file() is None


def test_flags_reach_the_config():
    cfg = ev.config_from_args(sitl_args(
        "--world-seed", "7", "8", "--threshold", "0.8", "--wind", "1", "2", "0",
        "--turbulence", "light", "--address", "ray://head:10001", "--workers", "3",
        "--models", "elsewhere"))
    assert cfg.seeds == (7, 8) and cfg.p_thres == 0.8 and cfg.wind_ned_m_s == (1.0, 2.0, 0.0)
    assert (cfg.turbulence, cfg.ray_address, cfg.workers) == ("light", "ray://head:10001", 3)
    assert cfg.detector_file() == "elsewhere/ssd_vgg.pt"
    plain = ev.config_from_args(sitl_args())  # flags not given: the config's defaults
    assert (plain.seeds, plain.p_thres, plain.turbulence) == ((200, 201, 202, 203, 204), 0.9,
                                                              "none")
    assert plain.detector_file() == "models/ssd_vgg.pt"


def test_a_chosen_detector_rides_in_the_job_and_its_files_in_the_key(tmp_path):
    """--detector / --detector-file in flown evaluation: the job carries them to
    the companion, and a change of the adapter's model flies the job again; a
    job of the shipped ssd-vgg has no such keys (its key is what it was)."""
    default = ev.make_jobs(ev.SitlEvalConfig(models=str(tmp_path)), SPAWNS, PLANS,
                           [(0, "static")], "t")[0]
    assert "detector" not in default and ev.companion_args(default) == ["--threads", "1"]
    (tmp_path / "m.onnx").write_bytes(b"one")
    (tmp_path / "m.yaml").write_text("model: m.onnx\nclasses: [car, person]\n")
    cfg = ev.SitlEvalConfig(models=str(tmp_path), detector="onnx",
                            checkpoint=str(tmp_path / "m.yaml"))
    job = ev.make_jobs(cfg, SPAWNS, PLANS, [(0, "static")], "t")[0]
    assert ev.companion_args(job) == ["--threads", "1", "--detector", "onnx",
                                      "--detector-file", str((tmp_path / "m.yaml").resolve())]
    key = ev.job_key(job)
    import os

    os.utime(tmp_path / "m.onnx", ns=(1, 1))  # the model the adapter names, changed
    assert ev.job_key(job) != key
    assert ev.SitlEvalConfig(models=str(tmp_path)).detector_file() == str(tmp_path / "ssd_vgg.pt")
    assert ev.SitlEvalConfig(detector="hog-person").detector_file() is None
