"""``vantage demo``: the main journey, end to end, as three processes would run.

1. ``vantage sim --world eval`` (the vehicle, its world and camera) on free ports;
2. ``vantage companion --mission mission/examples/demo.yaml`` (the onboard
   computer, with the shipped detector and navigation network);
3. this process waits, then prints the companion's result (initial → final
   confidence, path, time) and the paths of the plot, the video and the views.

Without ``models/ssd_vgg.pt`` nothing can be perceived: the demo says which
command makes it and exits 2. Without ``models/nav_proposed.pt`` it flies the
random-proposal baseline instead and says so (and which command makes the network).
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

from companion.model_files import DETECTOR_FILE, MAKE_DETECTOR, MAKE_NAV, NAV_FILES
from perception import POLICIES
from vantage.procs import REPO, detector_flags, json_lines, start_companion, start_sim, stop
from vantage_shared.errors import UserError


def run_demo(models: str | Path = "models", mission: str | Path | None = None,
             world: str = "eval", world_seed: int = 0, speed_factor: float = 2.0,
             out: str | Path = "out/demo", policy: str | None = None,
             timeout_s: float = 900.0, detector: str = "ssd-vgg",
             detector_file: str | Path | None = None) -> dict:
    """``detector`` / ``detector_file``: the companion's (``vantage companion
    --detector``); the shipped ``MODELS/ssd_vgg.pt`` by default."""
    models, out = Path(models), Path(out)
    mission = Path(mission) if mission else REPO / "mission" / "examples" / "demo.yaml"
    chosen = detector_flags(detector, detector_file)
    if not chosen and not (models / DETECTOR_FILE).exists():
        raise UserError(f"{models / DETECTOR_FILE} is missing, and the demo needs a trained "
                        f"detector; make it with: {MAKE_DETECTOR}")
    notes = []
    if policy is None:
        policy = "proposed"
        if not (models / NAV_FILES["proposed"]).exists():
            policy = "random"
            notes.append(f"{models / NAV_FILES['proposed']} is missing: flying the random-"
                         f"proposal baseline instead (make the network with: "
                         f"{MAKE_NAV.format(model='proposed')})")
    out.mkdir(parents=True, exist_ok=True)
    from mission.schema import load_mission, validate_mission

    m = load_mission(mission)
    if any(s.policy != policy for k, s in m.steps if k == "perceive"):
        import yaml

        data = yaml.safe_load(Path(mission).read_text())
        for step in data["steps"]:
            if "perceive" in step:
                step["perceive"]["policy"] = policy
        validate_mission(data, str(mission))
        mission = out / f"{m.name}.{policy}.yaml"
        mission.write_text(yaml.safe_dump(data, sort_keys=False))
    for n in notes:
        print(f"vantage demo: {n}", flush=True)
    comp = sim = None
    t0 = time.monotonic()
    try:
        try:
            comp, api, video = start_companion(models, mission, out / "run", chosen)
        except (RuntimeError, TimeoutError) as err:
            raise UserError(f"the companion did not start: {err}") from None
        sim = start_sim(world, world_seed, out / "sim.log", api, video, speed_factor)
        print(f"vantage demo: vantage sim (world {world}, seed {world_seed}, speed factor "
              f"{speed_factor}) pid {sim.pid}; companion flies {mission} with policy {policy}",
              flush=True)
        text = comp.startup_output
        try:
            text += comp.communicate(timeout=timeout_s)[0] or ""
        except subprocess.TimeoutExpired:
            stop(comp)
            text += comp.stdout.read() if comp.stdout else ""
            raise UserError(f"the companion did not finish within {timeout_s:.0f} s; see "
                            f"{out / 'companion.log'}") from None
        finally:
            (out / "companion.log").write_text(text)
    finally:
        if comp is not None:
            stop(comp)
        if sim is not None:
            stop(sim)
    lines = json_lines(text)
    mission_res = next((d for d in lines if "mission" in d), None)
    files = next((d["files"] for d in lines if "files" in d), {})
    if mission_res is None:
        tail = "\n".join(text.splitlines()[-5:])
        raise UserError(f"the companion exited {comp.returncode} without a result:\n{tail}")
    summary = {"mission": mission_res["mission"], "completed": mission_res["completed"],
               "error": mission_res["error"], "landed": mission_res["landed"],
               "disarmed": mission_res["disarmed"], "policy": policy,
               "wall_s": round(time.monotonic() - t0, 1)}
    for k, p in enumerate(mission_res["perceive"]):
        pre = "" if k == 0 else f"perceive{k + 1}_"
        summary.update({f"{pre}outcome": p["outcome"],
                        f"{pre}confidence": f"{p['initial_confidence']:.4f} -> "
                                            f"{p['final_confidence']:.4f}",
                        f"{pre}best_view": p["best_view"], f"{pre}proposals": p["proposals"],
                        f"{pre}path_m": p["distance_m"], f"{pre}sim_time_s": p["sim_time_s"],
                        f"{pre}energy_j": p["energy_j"]})
    summary.update(files)
    summary["logs"] = f"{out / 'sim.log'}, {out / 'companion.log'}"
    return summary


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("--models", default="models",
                        help="folder of the detector and navigation networks (default "
                             "models: the shipped ones)")
    parser.add_argument("--mission", default=None,
                        help="mission YAML the companion flies (default "
                             "mission/examples/demo.yaml)")
    parser.add_argument("--world", default="eval",
                        help="vantage sim --world: configs/worlds/NAME.yaml or a .yaml path "
                             "(default eval, where the demo's car stands)")
    parser.add_argument("--world-seed", type=int, default=0,
                        help="its layout seed (default 0)")
    parser.add_argument("--speed-factor", type=float, default=2.0,
                        help="sim time per wall second (default 2.0)")
    parser.add_argument("--policy", default=None,
                        choices=POLICIES,
                        help="default: proposed (random if models/nav_proposed.pt is missing)")
    parser.add_argument("--out", default="out/demo",
                        help="folder for the logs and the companion's run (default out/demo)")
    parser.add_argument("--timeout", type=float, default=900.0,
                        help="wall seconds the companion may take (default 900)")
    parser.add_argument("--detector", default="ssd-vgg",
                        help="the companion's detector (as vantage companion --detector): "
                             "ssd-vgg (default: MODELS/ssd_vgg.pt), onnx, hog-person")
    parser.add_argument("--detector-file", default=None,
                        help="its file: an ssd-vgg checkpoint or an onnx adapter YAML")

    def run(args) -> int:
        print("Vantage demo: vantage sim + vantage companion as processes, one active-"
              "perception mission over MAVLink ...", flush=True)
        s = run_demo(args.models, args.mission, args.world, args.world_seed, args.speed_factor,
                     args.out, args.policy, args.timeout, args.detector, args.detector_file)
        width = max(len(k) for k in s)
        for key, value in s.items():
            print(f"  {key:<{width}}  {value}")
        return 0 if s["completed"] and s["landed"] else 1

    return run
