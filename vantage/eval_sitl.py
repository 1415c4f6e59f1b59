"""``vantage eval --mode sitl``: the paper's Table I flown, over MAVLink, with motor dynamics.

The protocol and the spawns are the teleport evaluation's
(:mod:`perception.evaluation.eval_teleport`: evaluation worlds, a random target, a spawn
where the detector is unsure), but every episode is flown: ``vantage sim``
(JSBSim F450, pybullet world and camera) and ``vantage companion`` run as
processes, and the companion flies a generated mission — for each spawn and
each policy: cross at the transit altitude, descend to the spawn facing the
target, ``perceive`` (Phases 1-3 with that policy), and on to the next.

* **Jobs**: the spawns of one world, a few at a time (``spawns_per_job``), are
  one job: one sim and one companion, all policies at each spawn. Jobs run on
  local worker threads (each starts its own two processes on free ports) or as
  Ray tasks (``--backend ray``); the job function is the same.
* **Statuses**: every (spawn, policy) ends with one — ``ok``; ``collision``
  (the vehicle hit something during its perceive run: a failed episode for that
  policy, counted in the table); ``not_triggered`` (in flight the detector was
  already sure, or did not see the target: outside the protocol, reported and
  left out of the table); ``spawn_blocked`` (an obstacle at the spawn or on the
  descent to it); ``error``/``not_run`` (a process died, a timeout, a collision
  in transit, the rest of a job after a collision). Errors and not-run items are
  retried once in a fresh job; what still fails counts as a failed episode.
* **Report**: per policy, success rate, improvement rate, share ending ≥
  ``p_thres``, path, flight time, energy, with bootstrap CIs; the teleport
  result on the same spawns and the flown-minus-teleport difference; a
  Markdown report, JSON, CSV and plots (success vs initial confidence, tracks
  of sample episodes).
"""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import Field, field_validator

from companion.model_files import DETECTOR_FILE, NAV_FILES
from perception import PAPER_POLICIES
from perception.evaluation.episodes import Episode, summarize
from perception.evaluation.eval_teleport import (
    EVAL_FLAGS,
    PAPER_TABLE_I,
    TeleportEvalConfig,
    build_policy,
    markdown_table,
    plot_success_vs_initial,
    plot_table,
    run_episodes,
    spawns,
)
from vantage.procs import detector_flags, json_lines, start_companion, start_sim, stop
from vantage_shared.artifacts import write_text_atomic
from vantage_shared.config_cli import Cli, ConfigFlags

#: the flown policies; ``proposed_multi`` is the proposed network repeated
#: (``multi_rounds`` rounds) until the threshold or the round budget
POLICIES = PAPER_POLICIES + ("proposed_multi", "approach")


class SitlEvalConfig(TeleportEvalConfig):
    policies: dict[str, str | None] = {"static": None, "random": None,
                                       "classification": "models/nav_classification.pt",
                                       "proposed": "models/nav_proposed.pt"}
    models: str = "models"
    speed_factor: float = Field(8.0, ge=0, description="sim time per wall time (0: as fast "
                                                       "as the machine allows)")
    camera_fps: float = Field(2.0, gt=0, le=60, description=(
        "camera rate in flight, frames per sim second: the companion detects at the stops "
        "only, and each frame rendered costs sim speed"))
    transit_alt_m: float = Field(10.0, gt=0, description="above the tallest obstacle")
    speed_m_s: float = Field(4.0, gt=0.1, le=12)
    settle_s: float = Field(1.0, ge=0)
    multi_rounds: int = Field(3, ge=2, le=10)
    wind_ned_m_s: Annotated[tuple[float, float, float], Cli(flag="--wind",
                                                             metavar=("N", "E", "D"))] = Field(
        (0.0, 0.0, 0.0), description="steady wind, m/s NED (where the air blows to)")
    turbulence: Literal["none", "light", "moderate", "severe"] = Field(
        "none", description="Dryden turbulence")
    spawns_per_job: int = Field(5, ge=1, description="spawns of one world flown by one sim "
                                                     "and companion")
    workers: int = Field(1, ge=1, description="jobs at once")
    backend: Literal["local", "ray"] = Field("local", description="local worker threads, or "
                                                                  "Ray tasks")
    ray_address: Annotated[str | None, Cli(flag="--address")] = Field(
        None, description="Ray cluster address (--backend ray; default: a local Ray instance)")
    threads: int = Field(1, ge=1, description="torch threads of each companion")
    job_timeout_s: float = Field(3600.0, gt=0, description="wall seconds per job")

    @field_validator("wind_ned_m_s")
    @classmethod
    def _wind(cls, v):
        from flightsim.vehicle.config import WindConfig

        return WindConfig(velocity_ned_m_s=v).velocity_ned_m_s  # finite, within ±30 m/s

    def detector_file(self) -> str | None:
        """The detector's file: ``MODELS/ssd_vgg.pt`` for ``ssd-vgg`` unless a
        checkpoint is given, else the one given (none for ``hog-person``)."""
        if self.detector == "ssd-vgg" and "checkpoint" not in self.model_fields_set:
            return str(Path(self.models) / DETECTOR_FILE)
        return self.checkpoint


# ------------------------------------------------------------ spawns → flight plans


def flight_plans(cfg: SitlEvalConfig, spawn_list: list[dict]) -> list[dict]:
    """Where each spawn is flown from: the camera's position and the yaw and gimbal
    pitch aiming it at the target, the target's class and ground position, and
    whether the vehicle can get there (a sphere of 0.8 m swept down from the
    transit altitude to the spawn touches no obstacle)."""
    from companion.geometry import look_angles
    from flightsim.world.collision import CollisionChecker
    from flightsim.world.scene import World

    plans: list[dict] = [{} for _ in spawn_list]
    for seed in sorted({s["world_seed"] for s in spawn_list}):
        with World.load(cfg.world, seed=seed) as world:
            checker = CollisionChecker(world, radius_m=0.8)
            for i, s in enumerate(spawn_list):
                if s["world_seed"] != seed:
                    continue
                t = world.targets[s["target"]]
                c = t.center_ned_m
                eye = (c[0] + s["radius_m"] * math.cos(s["angle_rad"]),
                       c[1] + s["radius_m"] * math.sin(s["angle_rad"]), -cfg.altitude_m)
                yaw, pitch = look_angles(eye, c)
                hit = checker.check((eye[0], eye[1], -cfg.transit_alt_m), eye)
                plans[i] = {"label": t.cls, "target_ne_m": [round(c[0], 3), round(c[1], 3)],
                            "spawn_ned_m": [round(x, 3) for x in eye],
                            "yaw_deg": round(math.degrees(yaw), 2),
                            "pitch_deg": round(math.degrees(pitch), 2), "blocked": hit}
    return plans


def make_jobs(cfg: SitlEvalConfig, spawn_list: list[dict], plans: list[dict],
              items: list[tuple[int, str]], tag: str) -> list[dict]:
    """Group ``items`` ((episode, policy) pairs) into jobs: one world each, at most
    ``spawns_per_job`` spawns each, every policy of a spawn in the same job."""
    by_world: dict[int, dict[int, list[str]]] = {}
    for ep, pol in items:
        by_world.setdefault(spawn_list[ep]["world_seed"], {}).setdefault(ep, []).append(pol)
    jobs = []
    for seed, eps in sorted(by_world.items()):
        order = sorted(eps)
        for k in range(0, len(order), cfg.spawns_per_job):
            chunk = order[k:k + cfg.spawns_per_job]
            jobs.append({
                "id": f"{tag}-w{seed}-{k // cfg.spawns_per_job:02d}", "world": cfg.world,
                "world_seed": seed,
                "items": [{"episode": ep, "policy": pol, **plans[ep]}
                          for ep in chunk for pol in eps[ep]],
                "sim_args": sim_args(cfg), "speed_factor": cfg.speed_factor,
                "models": str(Path(cfg.models).resolve()), "threads": cfg.threads,
                "timeout_s": cfg.job_timeout_s, "mission": mission_header(cfg, plans),
                "perceive": {"threshold": cfg.p_thres, "settle_s": cfg.settle_s,
                             "multi_rounds": cfg.multi_rounds, "seed": cfg.seed},
                **chosen_detector(cfg)})
    return jobs


def chosen_detector(cfg: SitlEvalConfig) -> dict:
    """The job's detector where it is not the models folder's ``ssd-vgg`` (a
    job of that one has no such keys, so its key is what it was before them)."""
    file = cfg.detector_file()
    if cfg.detector == "ssd-vgg" and file == str(Path(cfg.models) / DETECTOR_FILE):
        return {}
    return {"detector": cfg.detector,
            "detector_file": None if file is None else str(Path(file).resolve())}


def companion_args(job: dict) -> list[str]:
    """The job's ``vantage companion`` flags beyond the ports, models and mission."""
    flags = detector_flags(job["detector"], job["detector_file"]) if "detector" in job else []
    return ["--threads", str(job["threads"]), *flags]


def sim_args(cfg: SitlEvalConfig) -> list[str]:
    args = ["--camera-fps", str(cfg.camera_fps)]
    if any(cfg.wind_ned_m_s) or cfg.turbulence != "none":
        args += ["--wind", *map(str, cfg.wind_ned_m_s), "--turbulence", cfg.turbulence]
    return args


def mission_header(cfg: SitlEvalConfig, plans: list[dict]) -> dict:
    reach = max((math.hypot(*p["spawn_ned_m"][:2]) for p in plans if p), default=0.0)
    return {"speed_m_s": cfg.speed_m_s, "transit_alt_m": cfg.transit_alt_m,
            "geofence": {"radius_m": math.ceil(reach + 80.0),
                         "min_alt_m": max(0.5, cfg.altitude_m - 3.0),
                         "max_alt_m": max(40.0, cfg.transit_alt_m + 10.0)}}


def job_mission(job: dict) -> dict:
    """The mission the companion flies for ``job``: take off to the transit
    altitude; for each item, go to its spawn facing the target, aim the gimbal,
    hold a second, perceive with the item's policy."""
    head = job["mission"]
    p = job["perceive"]
    steps: list[dict] = [{"takeoff": {"altitude_m": head["transit_alt_m"]}}]
    for it in job["items"]:
        if it["blocked"]:
            continue
        multi = it["policy"] == "proposed_multi"
        steps += [
            {"goto": {"ned_m": it["spawn_ned_m"], "yaw_deg": it["yaw_deg"], "timeout_s": 120}},
            {"gimbal": {"pitch_deg": it["pitch_deg"]}},
            {"hold": {"seconds": 1.0}},
            {"perceive": {"label": it["label"], "target_ne_m": it["target_ne_m"],
                          "threshold": p["threshold"], "settle_s": p["settle_s"],
                          "initial_frames": 1,  # one look at the spawn, as teleported
                          "policy": "proposed" if multi else it["policy"],
                          "rounds": p["multi_rounds"] if multi else 1,
                          # the random policy draws from the episode's own seed, not
                          # from its place in the job (each companion starts afresh)
                          "seed": p["seed"] * 100_003 + it["episode"]}}]
    return {"name": job["id"], **head, "steps": steps}


# ------------------------------------------------------------ one job (local or a Ray task)


def run_job(job: dict, out: str) -> dict:
    """Fly one job: start ``vantage sim`` and ``vantage companion --mission``,
    wait, and give every item a status. Plain data in and out (a Ray task)."""
    folder = Path(out) / "jobs" / job["id"]
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    flyable = [it for it in job["items"] if not it["blocked"]]
    records = [{**_item_keys(it), "status": "spawn_blocked", "message": it["blocked"]}
               for it in job["items"] if it["blocked"]]
    if not flyable:
        return {"id": job["id"], "records": records, "wall_s": 0.0, "error": ""}
    mission_path = folder / "mission.yaml"
    mission_path.write_text(yaml.safe_dump(job_mission(job), sort_keys=False))
    sim = None
    text, error = "", ""
    try:
        comp, api, video = start_companion(job["models"], mission_path, folder / "run",
                                           companion_args(job))
    except (RuntimeError, TimeoutError) as err:
        comp, error = None, f"the companion did not start: {err}"
    try:
        if comp is not None:
            text = comp.startup_output
            sim = start_sim(job["world"], job["world_seed"], folder / "sim.log", api, video,
                            job["speed_factor"], job["sim_args"])
            try:
                text += comp.communicate(timeout=job["timeout_s"])[0] or ""
            except subprocess.TimeoutExpired:
                stop(comp)
                text += comp.stdout.read() if comp.stdout else ""
                error = f"timeout: the job did not finish in {job['timeout_s']:.0f} s"
    finally:
        if comp is not None:
            stop(comp)
        if sim is not None:
            stop(sim)
        (folder / "companion.log").write_text(text)
    mission = next((d for d in json_lines(text) if "mission" in d and "perceive" in d), None)
    if mission is None and not error:
        tail = " | ".join(text.strip().splitlines()[-3:])
        error = f"the companion exited {comp.returncode if comp else '?'} without a result: " \
                f"{tail}"
    perceived = mission["perceive"] if mission else []
    tracks = _tracks(folder / "run", len(perceived))
    for k, it in enumerate(flyable):
        rec = _item_keys(it)
        if k < len(perceived):
            rec.update(_from_perceive(perceived[k]))
            rec["track"] = tracks[k] if k < len(tracks) else []
        elif k == len(perceived) and not (perceived and perceived[-1]["outcome"] == "crash"):
            why = error or (mission["error"] if mission else "") or "no result"
            if "VehicleCrashed" in why:
                why = f"collision in transit to the spawn: {why}"
            rec.update(status="error", message=why)
        else:
            rec.update(status="not_run", message="an earlier item of the job ended it")
        records.append(rec)
    return {"id": job["id"], "records": records, "wall_s": round(time.monotonic() - t0, 1),
            "error": error or (mission["error"] if mission else "")}


def _item_keys(it: dict) -> dict:
    return {"episode": it["episode"], "policy": it["policy"]}


def _from_perceive(p: dict) -> dict:
    outcome = p["outcome"]
    status = {"improved": "ok", "not_improved": "ok", "already_confident": "not_triggered",
              "target_not_seen": "not_triggered", "crash": "collision"}.get(outcome, "error")
    prop = p["proposals"][0] if p["proposals"] else [None, None]
    return {"status": status, "outcome": outcome, "initial": p["initial_confidence"],
            "final": p["final_confidence"], "best_at": p["best_view"],
            "rotation_rad": prop[0], "translation_m": prop[1], "rounds": len(p["proposals"]),
            "path_m": p["distance_m"], "time_s": p["sim_time_s"], "energy_j": p["energy_j"],
            "clipped": len(p["clipped"]), "message": p["message"],
            "target_est_ned_m": p["target_ned_m"]}


def _tracks(run: Path, n: int) -> list[list]:
    """Per perceive step, the vehicle's (t, n, e) at ~2 Hz from the run folder: a
    step's detections carry sim time; the trajectory is sliced between its first
    and last."""
    spans: list[list[float]] = []
    try:
        for line in (run / "events.jsonl").read_text().splitlines():
            ev = json.loads(line)
            if ev.get("kind") == "step" and ev.get("step") == "perceive":
                spans.append([math.inf, -math.inf])
            elif ev.get("kind") == "detect" and spans:
                spans[-1] = [min(spans[-1][0], ev["time_s"]), max(spans[-1][1], ev["time_s"])]
        rows = list(csv.DictReader(io.StringIO((run / "trajectory.csv").read_text())))
    except (OSError, ValueError, KeyError):
        return []
    out = []
    for lo, hi in spans[:n]:
        pts, last = [], -1.0
        for r in rows:
            t = float(r["time_s"])
            if lo <= t <= hi and t - last >= 0.5:
                pts.append([round(t, 2), round(float(r["north_m"]), 2),
                            round(float(r["east_m"]), 2)])
                last = t
        out.append(pts)
    return out


# ------------------------------------------------------------ backends


def run_jobs(jobs: list[dict], cfg: SitlEvalConfig, out: Path, progress=None) -> list[dict]:
    """Every job's result, in the order given (local threads or Ray tasks);
    ``progress(result)`` as each job ends."""
    if not jobs:
        return []
    if cfg.backend == "ray":
        return _run_ray(jobs, cfg, out, progress)
    results: dict[str, dict] = {}
    with ThreadPoolExecutor(max_workers=cfg.workers) as pool:
        futs = {pool.submit(_guarded, job, str(out)): job["id"] for job in jobs}
        for f in as_completed(futs):
            res = f.result()
            results[futs[f]] = res
            if progress is not None:
                progress(res)
    return [results[j["id"]] for j in jobs]


def _failed(job: dict, why: str) -> dict:
    return {"id": job["id"], "wall_s": 0.0, "error": why,
            "records": [{**_item_keys(it), "status": "error", "message": why}
                        for it in job["items"]]}


def job_key(job: dict) -> str:
    """A hash of everything that decides a job's outcome (its spec and the models)."""
    import hashlib

    from perception.detectors.registry import source_files

    h = hashlib.sha256(json.dumps(job, sort_keys=True).encode())
    # the models by name (so a job's key is the same wherever the folder is), a
    # chosen detector's files by path
    files = [(name, Path(job["models"]) / name)
             for name in (DETECTOR_FILE, *NAV_FILES.values())]
    if "detector" in job:
        files += [(str(p), p) for p in source_files(job["detector"], job["detector_file"])]
    for label, p in files:
        if p.exists():
            st = p.stat()
            h.update(f"{label}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def _guarded(job: dict, out: str) -> dict:
    """``run_job`` that turns an exception into a failed job (never a lost one), and
    resumes: a job already flown with the same spec and models is read back from
    its ``result.json``, not flown again."""
    key = job_key(job)
    done = Path(out) / "jobs" / job["id"] / "result.json"
    try:
        cached = json.loads(done.read_text())
        if cached.get("key") == key:
            return {**cached["result"], "cached": True}
    except (OSError, ValueError, KeyError):
        pass
    try:
        res = run_job(job, out)
    except Exception as err:  # noqa: BLE001 - reported per item, retried once
        return _failed(job, f"{type(err).__name__}: {err}")
    write_text_atomic(done, json.dumps({"key": key, "result": res}))
    return res


def _run_ray(jobs: list[dict], cfg: SitlEvalConfig, out: Path, progress=None) -> list[dict]:
    from vantage_shared.cluster import completed, ray_session

    with ray_session(cfg.ray_address, cfg.workers) as ray:
        task = ray.remote(num_cpus=1, max_retries=0)(_guarded)
        # a cluster's workers write into their own checkout; the records come back
        where = "out/eval_sitl" if cfg.ray_address else str(out)
        by_id = {job["id"]: job for job in jobs}
        refs = {task.remote(job, where): job["id"] for job in jobs}
        results: dict[str, dict] = {}
        for ref, res, err in completed(ray, list(refs)):
            if err is not None:  # a worker died: the job failed
                res = _failed(by_id[refs[ref]], f"Ray task failed: {err}")
            results[refs[ref]] = res
            if progress is not None:
                progress(res)
        return [results[j["id"]] for j in jobs]


# ------------------------------------------------------------ the evaluation


def fly_all(cfg: SitlEvalConfig, spawn_list: list[dict], plans: list[dict], names: list[str],
            out: Path, progress=None, runner=None) -> dict[tuple[int, str], dict]:
    """Every (episode, policy) flown, with a status. An item a collision or an error
    earlier in its job left unflown (``not_run``) goes into the next round's jobs
    until it is flown; an item that ended in an ``error`` is tried once more, and
    what errs twice is ``failed``. Each round flies or errs at least the first item
    of every job, so the rounds end."""
    runner = runner or run_jobs
    pending = [(ep, pol) for ep in range(len(spawn_list)) for pol in names]
    records: dict[tuple[int, str], dict] = {}
    errors: dict[tuple[int, str], int] = {}
    rnd = 1

    def settled(res: dict) -> None:
        """``progress(res, n)``: the job's items that got their final status."""
        n = sum(r["status"] not in ("not_run", "error") or
                (r["status"] == "error" and errors.get((r["episode"], r["policy"]), 0) >= 1)
                for r in res["records"])
        progress(res, n)

    while pending:
        jobs = make_jobs(cfg, spawn_list, plans, pending, "try1" if rnd == 1 else f"r{rnd}")
        for res in runner(jobs, cfg, out, settled if progress is not None else None):
            for rec in res["records"]:
                key = (rec["episode"], rec["policy"])
                rec["attempt"] = rnd
                if rec["status"] == "error":
                    errors[key] = errors.get(key, 0) + 1
                    rec["errors"] = errors[key]
                records[key] = rec
        asked = [(it["episode"], it["policy"]) for j in jobs for it in j["items"]]
        pending = [k for k in asked if k in records and
                   (records[k]["status"] == "not_run" or
                    (records[k]["status"] == "error" and errors[k] < 2))]
        rnd += 1
    for (ep, _), rec in records.items():
        rec["teleport_initial"] = spawn_list[ep]["initial"]
        if rec["status"] == "error":
            rec["message"] = f"error twice: {rec.get('message', '')}"
            rec["status"] = "failed"  # counted as a failed episode
    missing = [k for k in ((ep, n) for ep in range(len(spawn_list)) for n in names)
               if k not in records]
    if missing:  # a runner that lost items is a bug, never a smaller table
        raise RuntimeError(f"no record for {len(missing)} flown items, e.g. {missing[0]}")
    return records


def _episode(rec: dict) -> Episode | None:
    """The table's episode for a record; None where it is outside the protocol."""
    if rec["status"] in ("not_triggered", "spawn_blocked"):
        return None
    if rec["status"] == "ok":
        return Episode(rec["initial"], rec["final"], rec["path_m"], rec["time_s"],
                       rec["energy_j"] or 0.0)
    ini = rec.get("initial") or rec["teleport_initial"]
    return Episode(ini, ini, rec.get("path_m") or 0.0, rec.get("time_s") or 0.0,
                   rec.get("energy_j") or 0.0, failed=rec["status"])


def evaluate(cfg: SitlEvalConfig, out: str | Path, progress: bool = True,
             command: str | None = None, detector=None) -> dict:
    from tqdm import tqdm

    from perception.detectors.registry import from_file

    out = Path(out)
    names = list(cfg.policies)
    unknown = [n for n in names if n not in POLICIES]
    if unknown:
        raise ValueError(f"unknown policies {unknown}; known: {', '.join(POLICIES)}")
    models = Path(cfg.models)
    # the networks are checked before anything is rendered or flown; the random
    # policy draws over the proposed network's label range
    teleport_policies = {
        n: build_policy("proposed" if n == "proposed_multi" else n,
                        str(models / ("nav_classification.pt" if n == "classification"
                                      else "nav_proposed.pt")), cfg.seed)
        for n in names}
    t_start = time.monotonic()
    detector = detector or from_file(cfg.detector, cfg.detector_file())
    bar = tqdm(total=cfg.episodes, desc="spawns", disable=not progress)
    spawn_list = spawns(cfg, detector, bar)
    bar.close()
    plans = flight_plans(cfg, spawn_list)
    # the teleport result on the same spawns, for the flown-minus-teleport column
    teleport_eps = {}
    for n in names:
        if n != "proposed_multi":
            bar = tqdm(total=len(spawn_list), desc=f"teleport {n}", disable=not progress)
            teleport_eps[n] = run_episodes(cfg, detector, teleport_policies[n], spawn_list,
                                           progress=bar)
            bar.close()
    del detector
    bar = tqdm(total=len(spawn_list) * len(names), desc="flown", unit="ep",
               disable=not progress)
    job_log: list[dict] = []

    def done(res: dict, settled: int) -> None:
        bar.update(settled)  # items with their final status (re-queued ones come later)
        job_log.append({"id": res["id"], "wall_s": res["wall_s"], "error": res["error"],
                        "cached": res.get("cached", False)})

    records = fly_all(cfg, spawn_list, plans, names, out, done)
    bar.close()
    table, counts, episodes = {}, {}, {}
    for n in names:
        recs = [records[(ep, n)] for ep in range(len(spawn_list))]
        episodes[n] = recs
        eps = [e for e in map(_episode, recs) if e is not None]
        table[n] = summarize(eps, cfg.p_thres, cfg.seed)
        counts[n] = {s: sum(r["status"] == s for r in recs)
                     for s in ("ok", "collision", "failed", "not_triggered", "spawn_blocked")}
        counts[n]["retried"] = sum(r["attempt"] > 1 for r in recs)
    teleport = {n: summarize(e, cfg.p_thres, cfg.seed) for n, e in teleport_eps.items()}
    wall = time.monotonic() - t_start
    result = {"mode": "sitl", "config": cfg.model_dump(mode="json"), "table": table,
              "counts": counts, "teleport_same_spawns": teleport,
              "flown_minus_teleport": {n: {k: table[n][k] - teleport[n][k] for k in
                                           ("success_rate", "improvement_rate",
                                            "reached_p_thres")} for n in teleport},
              "paper_table": PAPER_TABLE_I, "wall_s": round(wall, 1), "jobs": job_log,
              "command": command or " ".join(sys.argv), "spawns": spawn_list,
              "plans": plans, "episodes": episodes}
    write_text_atomic(out / "sitl.json", json.dumps(result, indent=2))
    write_text_atomic(out / "sitl.md", report_markdown(result))
    write_text_atomic(out / "sitl_episodes.csv", episodes_csv(episodes))
    plot_success_vs_initial(
        {n: [{"initial": r.get("initial") or r["teleport_initial"], "final": r.get("final", 0),
              "failed": None if r["status"] == "ok" else r["status"]}
             for r in recs if r["status"] not in ("not_triggered", "spawn_blocked")]
         for n, recs in episodes.items()}, out / "sitl_success_vs_initial.png")
    plot_table(table, out / "sitl_table.png", label="Vantage (flown, SITL)")
    plot_tracks(result, out / "sitl_tracks.png")
    return result


def report_markdown(result: dict) -> str:
    cfg = result["config"]
    table = result["table"]
    wind = cfg["wind_ned_m_s"]
    lines = [markdown_table(table, "flown in SITL", per_row=True).rstrip(), "",
             f"World `{cfg['world']}` seeds {cfg['seeds']}, {cfg['episodes']} spawns, "
             f"altitude {cfg['altitude_m']} m, speed factor {cfg['speed_factor']}, camera "
             f"{cfg['camera_fps']} fps, wind {wind} m/s NED ({cfg['turbulence']} turbulence); "
             f"{len(result['jobs'])} jobs on the {cfg['backend']} backend, {cfg['workers']} "
             f"workers, {result['wall_s'] / 60:.1f} min wall.", "",
             "| method | flown time (s) | energy (J) | ok | collision | failed | not triggered "
             "| spawn blocked | retried |", "|---|---|---|---|---|---|---|---|---|"]
    for n, r in table.items():
        c = result["counts"][n]
        lines.append(f"| {n} | {r['mean_time_s']:.1f} | {r['mean_energy_j']:.0f} | {c['ok']} | "
                     f"{c['collision']} | {c['failed']} | {c['not_triggered']} | "
                     f"{c['spawn_blocked']} | {c['retried']} |")
    lines += ["", "Flown minus teleport on the same spawns (percentage points):", "",
              "| method | teleport success | flown success | Δ success | Δ improvement | "
              "Δ ending ≥ p_thres |", "|---|---|---|---|---|---|"]
    for n, d in result["flown_minus_teleport"].items():
        tp = result["teleport_same_spawns"][n]
        lines.append(f"| {n} | {100 * tp['success_rate']:.0f} % | "
                     f"{100 * table[n]['success_rate']:.0f} % | {100 * d['success_rate']:+.0f} | "
                     f"{100 * d['improvement_rate']:+.1f} | {100 * d['reached_p_thres']:+.0f} |")
    lines += ["", "Episodes outside the protocol (not triggered in flight: the detector was "
              "already sure or did not see the target; spawn blocked: an obstacle on the "
              "descent) are counted above and left out of the rates; collisions and "
              "episodes that failed twice count as failures.", ""]
    return "\n".join(lines)


def episodes_csv(episodes: dict) -> str:
    cols = ["policy", "episode", "attempt", "status", "outcome", "teleport_initial", "initial",
            "final", "best_at", "rotation_rad", "translation_m", "rounds", "path_m", "time_s",
            "energy_j", "clipped", "message"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for recs in episodes.values():
        w.writerows(recs)
    return buf.getvalue()


def plot_tracks(result: dict, path: Path, n_spawns: int = 3) -> Path | None:
    """Top view of the first spawns' episodes: each policy's flown track, the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vantage_shared.artifacts import write_figure_png

    eps = result["episodes"]
    names = list(eps)
    shown = [k for k in range(len(result["spawns"]))
             if any(eps[n][k].get("track") for n in names)][:n_spawns]
    if not shown:
        return None
    fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 4.8), squeeze=False)
    for ax, k in zip(axes[0], shown, strict=True):
        plan = result["plans"][k]
        tn, te = plan["target_ne_m"]
        ax.plot(te, tn, "r*", ms=14, label=f"{plan['label']} (truth)")
        sn, se = plan["spawn_ned_m"][:2]
        ax.plot(se, sn, "ks", ms=7, label="spawn")
        for n in names:
            r = eps[n][k]
            tr = np.array(r.get("track") or [])
            if len(tr):
                txt = f"{n}: {r['initial']:.2f}→{r['final']:.2f}" if r["status"] == "ok" \
                    else f"{n}: {r['status']}"
                ax.plot(tr[:, 2], tr[:, 1], "-", lw=1.5, label=txt)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title(f"episode {k} (world {result['spawns'][k]['world_seed']})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Flown episodes, top view: track of each perceive run", fontsize=10)
    fig.tight_layout()
    return write_figure_png(path, fig)


#: the flown evaluation's own flags (``vantage eval``'s "flown" group); the
#: shared ones are :data:`perception.evaluation.eval_teleport.EVAL_FLAGS`
SITL_FLAGS = ConfigFlags(SitlEvalConfig, overrides=True, only=(
    "backend", "ray_address", "speed_factor", "camera_fps", "spawns_per_job", "wind_ned_m_s",
    "turbulence"))


def config_from_args(args) -> SitlEvalConfig:
    """The config of ``vantage eval --mode sitl``'s arguments."""
    over: dict = {**EVAL_FLAGS.values(args), "models": args.models, "workers": args.workers,
                  "detector": args.detector}
    if args.checkpoint is not None:
        over["checkpoint"] = args.checkpoint
    names = args.policies or list(PAPER_POLICIES)
    over["policies"] = {n: None for n in names}
    return SITL_FLAGS.build(args, **over)


def run_cli(args) -> int:
    import signal

    from vantage.procs import stop_all

    cfg = config_from_args(args)

    def _term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _term)
    try:
        result = evaluate(cfg, args.out, progress=not args.no_progress,
                          command="vantage " + " ".join(sys.argv[1:]))
    except KeyboardInterrupt:
        stop_all()  # no sim or companion left behind; finished jobs resume on a rerun
        print(f"vantage eval: interrupted; rerun the same command to resume (finished jobs "
              f"are in {Path(args.out) / 'jobs'})", file=sys.stderr)
        raise
    finally:
        signal.signal(signal.SIGTERM, old)
    print(report_markdown(result))
    print(f"written: {Path(args.out) / 'sitl.json'}, sitl.md, sitl_episodes.csv, "
          f"sitl_table.png, sitl_success_vs_initial.png, sitl_tracks.png; per job: "
          f"{Path(args.out) / 'jobs'}/<job>/ (mission.yaml, sim.log, companion.log, run/)")
    if args.json:
        print(json.dumps({"mode": "sitl", "table": result["table"], "counts": result["counts"],
                          "flown_minus_teleport": result["flown_minus_teleport"],
                          "wall_s": result["wall_s"]}))
    return 0

