"""``vantage eval --mode teleport``: the paper's Table I with instant viewpoint changes.

Protocol (DESIGN.md): episodes in evaluation worlds never seen in training; a
random target, a random spawn (bearing, radius) around it at the manifold's
altitude with the camera aimed at it, kept only where the pipeline triggers —
the target detected with confidence below ``p_thres`` (and above 0). The
policy proposes a move from the image; the camera visits the trajectory's
points a1…a4 and the end (arc at the current radius, then the radial leg),
detecting at each; the final confidence is the best seen (points that did not
improve are discarded). Every policy sees the same spawns. The ``oracle``
reference renders a grid of moves from each spawn and keeps the best: the
headroom of one proposal, not a policy.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from perception import PAPER_POLICIES, POLICIES
from perception.detectors.registry import DetectorChoice, ground_truth_confidence
from perception.evaluation.episodes import Episode, summarize
from perception.navigation.viewpoints import trajectory
from perception.training.manifold import viewpoint_pose, visible_box
from vantage_shared.artifacts import write_figure_png, write_text_atomic
from vantage_shared.config_cli import Cli, ConfigFlags

log = logging.getLogger(__name__)


class TeleportEvalConfig(DetectorChoice):
    world: str = "eval"
    seeds: Annotated[tuple[int, ...], Cli(flag="--world-seed")] = Field(
        (200, 201, 202, 203, 204), description="evaluation world seeds")
    episodes: int = Field(100, ge=1, description="episodes per policy")
    p_thres: Annotated[float, Cli(flag="--threshold")] = Field(
        0.9, gt=0, le=1, description="p_thres: trigger below it, report the share ending "
                                     "at/above it")
    altitude_m: float = 6.0
    min_radius_m: float = 4.0
    max_radius_m: float = 60.0
    max_spawn_tries: int = Field(200, ge=1)
    seed: int = Field(0, ge=0, description="spawns and the random policy")
    # the moves the oracle reference renders from each spawn (7 x 7 by default)
    oracle_rotations_rad: tuple[float, ...] = Field(
        (-0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75), min_length=1)
    oracle_translations_m: tuple[float, ...] = Field(
        (-56.0, -40.0, -25.0, -12.0, 0.0, 6.0, 15.0), min_length=1)
    policies: dict[str, str | None] = {"static": None, "random": None,
                                       "classification": "models/nav_classification.pt",
                                       "proposed": "models/nav_proposed.pt"}


def confidence_at(world, target, detector, angle, radius, altitude):
    shot = world.render(viewpoint_pose(target.center_ned_m, angle, radius, altitude),
                        ground_truth=False)
    box, _ = visible_box(shot.segmentation, target.body_id)
    if box is None:
        return shot.image, 0.0
    return shot.image, ground_truth_confidence(detector.detect(shot.image), target.cls, box)


def spawns(cfg: TeleportEvalConfig, detector, progress=None) -> list[dict]:
    """Trigger-condition spawns, deterministic in ``cfg.seed``, at targets of
    the classes the detector detects (all of them for ``ssd-vgg``)."""
    from flightsim.world.scene import World

    rng = np.random.default_rng(cfg.seed)
    per_world = math.ceil(cfg.episodes / len(cfg.seeds))
    out = []
    for seed in cfg.seeds:
        with World.load(cfg.world, seed=seed) as world:
            eligible = [i for i, t in enumerate(world.targets) if t.cls in detector.classes]
            if not eligible:
                raise ValueError(f"world {cfg.world}/{seed}: no target of a class "
                                 f"{detector.name} detects ({', '.join(detector.classes)})")
            got, tries = 0, 0
            while got < per_world and len(out) < cfg.episodes:
                tries += 1
                if tries > cfg.max_spawn_tries * per_world:
                    raise ValueError(f"world {cfg.world}/{seed}: only {got} trigger spawns in "
                                     f"{tries - 1} tries; the detector is rarely unsure here")
                k = eligible[int(rng.integers(len(eligible)))]
                ang = float(rng.uniform(0, 2 * math.pi))
                rad = float(rng.uniform(cfg.min_radius_m, cfg.max_radius_m))
                _, c0 = confidence_at(world, world.targets[k], detector, ang, rad, cfg.altitude_m)
                if 0.0 < c0 < cfg.p_thres:
                    out.append({"world_seed": seed, "target": k, "angle_rad": ang,
                                "radius_m": rad, "initial": c0})
                    got += 1
                    if progress is not None:
                        progress.update(1)
    return out


def phase3(world, target, detector, spawn, rot, trans, cfg: TeleportEvalConfig,
           seen: dict | None = None) -> tuple[float, str, float]:
    """Phase 3 of one proposal from ``spawn``: (best confidence, where, path m).
    ``seen`` caches confidences by viewpoint, for moves that share points."""
    best, best_at = spawn["initial"], "start"
    pts = trajectory(spawn["angle_rad"], spawn["radius_m"], rot, trans,
                     min_radius_m=cfg.min_radius_m)
    for name, (a, r) in zip(("a1", "a2", "a3", "a4", "end"), pts, strict=True):
        key = (round(a, 6), round(r, 6))
        if seen is not None and key in seen:
            c = seen[key]
        else:
            c = confidence_at(world, target, detector, a, r, cfg.altitude_m)[1]
            if seen is not None:
                seen[key] = c
        if c > best:
            best, best_at = c, name
    return best, best_at, abs(spawn["radius_m"] * rot) + abs(pts[-1][1] - spawn["radius_m"])


class OracleReference:
    """Not a policy a vehicle can run: from each spawn it renders Phase 3 of
    every move in a grid and keeps the one that ends best (the shortest path
    among ties). Its share ending >= p_thres is the headroom of any policy that
    makes one proposal from that grid; the cost is a render per point."""

    name = "oracle"

    def __init__(self, rotations_rad, translations_m):
        self.moves = [(float(r), float(t)) for r in rotations_rad for t in translations_m]


def run_episodes(cfg: TeleportEvalConfig, detector, policy, spawn_list, details=None,
                 progress=None) -> list[Episode]:
    from flightsim.world.scene import World

    eps = []
    for seed in sorted({s["world_seed"] for s in spawn_list}):
        with World.load(cfg.world, seed=seed) as world:
            for s in (s for s in spawn_list if s["world_seed"] == seed):
                t = world.targets[s["target"]]
                image, c0 = confidence_at(world, t, detector, s["angle_rad"], s["radius_m"],
                                          cfg.altitude_m)
                spawn = {**s, "initial": c0}
                if isinstance(policy, OracleReference):
                    seen: dict = {}
                    tried = [(phase3(world, t, detector, spawn, r, tr, cfg, seen), (r, tr))
                             for r, tr in policy.moves]
                    (best, best_at, path), (rot, trans) = max(
                        tried, key=lambda x: (x[0][0], -x[0][2]))
                else:
                    rot, trans = policy.propose(image)
                    best, best_at, path = phase3(world, t, detector, spawn, rot, trans, cfg)
                eps.append(Episode(initial=c0, final=best, path_m=path))
                if details is not None:
                    details.append({"rotation_rad": float(rot), "translation_m": float(trans),
                                    "best_at": best_at})
                if progress is not None:
                    progress.update(1)
    return eps


def _default_nav_ref() -> str | None:
    """The random and approach policies use the proposed network's label range;
    without that network in the run, they read it from the shipped one if present."""
    p = Path("models/nav_proposed.pt")
    return str(p) if p.exists() else None


def build_policy(name: str, path: str | None, seed: int):
    """A policy by name; for the baselines ``path`` is the proposed network's
    checkpoint, whose label range they draw from or approach over."""
    from perception.navigation.policies import BASELINES, baseline_policy
    from perception.navigation.policy_files import load_normalizer, load_policy

    if name in BASELINES:
        return baseline_policy(name, load_normalizer(path), seed)
    if path is None or not Path(path).exists():
        raise ValueError(f"policy {name!r} needs a trained checkpoint, {path!r} not found "
                         f"(vantage train nav --model {name})")
    return load_policy(path)


def evaluate(cfg: TeleportEvalConfig, out: str | Path, progress: bool = True,
             detector=None, command: str | None = None) -> dict:
    from tqdm import tqdm

    from perception.detectors.registry import from_file
    from perception.navigation.policies import BASELINES
    from perception.navigation.policy_files import other_detector

    range_ref = cfg.policies.get("proposed") or _default_nav_ref()
    # every policy is built (its checkpoint checked) before the detector and the first render
    policies = {name: OracleReference(cfg.oracle_rotations_rad, cfg.oracle_translations_m)
                if name == "oracle" else
                build_policy(name, range_ref if name in BASELINES else path, cfg.seed)
                for name, path in cfg.policies.items()}
    # a detector passed in has no files to compare; one built here is built first
    # (a missing file is its own error, not a warning)
    warnings = []
    if detector is None:
        detector = from_file(cfg.detector, cfg.checkpoint)
        warnings = [why for p in policies.values()
                    if (why := other_detector(p, cfg.detector, cfg.checkpoint))]
    for why in warnings:
        log.warning(why)
    bar = tqdm(total=cfg.episodes, desc="spawns", disable=not progress)
    spawn_list = spawns(cfg, detector, bar)
    bar.close()
    table = {}
    episodes = {}
    for name, policy in policies.items():
        details: list[dict] = []
        bar = tqdm(total=len(spawn_list), desc=name, disable=not progress)
        eps = run_episodes(cfg, detector, policy, spawn_list, details, bar)
        bar.close()
        episodes[name] = [{**asdict(e), **d} for e, d in zip(eps, details, strict=True)]
        table[name] = summarize(eps, cfg.p_thres, cfg.seed)
    out = Path(out)
    result = {"mode": "teleport", "config": cfg.model_dump(mode="json"), "table": table,
              "paper_table": PAPER_TABLE_I, "command": command or " ".join(sys.argv),
              "warnings": warnings, "spawns": spawn_list, "episodes": episodes}
    write_text_atomic(out / "teleport.json", json.dumps(result, indent=2))
    write_text_atomic(out / "teleport.md", markdown_table(table, "teleport"))
    write_text_atomic(out / "teleport_episodes.csv", episodes_csv(spawn_list, episodes))
    plot_success_vs_initial(episodes, out / "teleport_success_vs_initial.png")
    plot_table(table, out / "teleport_table.png")
    return result


#: the paper's Table I (success rate, improvement rate), for the side-by-side
PAPER_TABLE_I = {"static": (0.0, 0.0), "random": (0.22, 0.606),
                 "classification": (0.51, 0.668), "proposed": (0.67, 0.704)}


def episodes_csv(spawn_list: list[dict], episodes: dict) -> str:
    cols = ["policy", "episode", "world_seed", "target", "angle_rad", "radius_m", "initial",
            "final", "best_at", "rotation_rad", "translation_m", "path_m"]
    lines = [",".join(cols)]
    for name, eps in episodes.items():
        for k, (sp, e) in enumerate(zip(spawn_list, eps, strict=True)):
            row = {"policy": name, "episode": k, **sp, **e}
            lines.append(",".join(f"{row[c]:.6g}" if isinstance(row[c], float) else str(row[c])
                                  for c in cols))
    return "\n".join(lines) + "\n"


def markdown_table(table: dict, mode: str, per_row: bool = False) -> str:
    """Table I as Markdown; ``per_row``: each method's episode count in a column
    (the flown evaluation leaves out different episodes per method)."""
    head = f"### Table I ({mode}" + ("" if per_row else
                                     f", {next(iter(table.values()))['episodes']} episodes "
                                     "per method") + ")"
    lines = [head, "",
             "| method | " + ("episodes | " if per_row else "") + "success rate (95 % CI) | "
             "improvement rate (95 % CI) | ending ≥ p_thres | mean path (m) | paper: success "
             "/ improvement |",
             "|---|---|---|---|---|---|" + ("---|" if per_row else "")]
    for name, r in table.items():
        lo, hi = r["success_rate_ci95"]
        ilo, ihi = r["improvement_rate_ci95"]
        paper = PAPER_TABLE_I.get(name)
        ref = f"{100 * paper[0]:.0f} % / {100 * paper[1]:.1f} %" if paper else "—"
        lines.append(f"| {name} | " + (f"{r['episodes']} | " if per_row else "") +
                     f"{100 * r['success_rate']:.0f} % ({100 * lo:.0f}–"
                     f"{100 * hi:.0f}) | {100 * r['improvement_rate']:.1f} % ({100 * ilo:.0f}–"
                     f"{100 * ihi:.0f}) | {100 * r['reached_p_thres']:.0f} % | "
                     f"{r['mean_path_m']:.1f} | {ref} |")
    return "\n".join(lines) + "\n"


def plot_table(table: dict, path: Path, label: str = "Vantage (teleport)") -> Path:
    """Success rate per policy with its 95 % CI, beside the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(table)
    x = np.arange(len(names))
    ours = np.array([table[n]["success_rate"] for n in names])
    ci = np.array([table[n]["success_rate_ci95"] for n in names]).T
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.bar(x - 0.2, 100 * ours, 0.4, label=label,
           yerr=100 * np.abs(ci - ours), capsize=4)
    paper = [100 * PAPER_TABLE_I[n][0] if n in PAPER_TABLE_I else np.nan for n in names]
    ax.bar(x + 0.2, paper, 0.4, label="paper, Table I", color="0.7")
    ax.set_xticks(x, names)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return write_figure_png(path, fig)


def plot_success_vs_initial(episodes: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = np.linspace(0, 0.9, 7)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, eps in episodes.items():
        ini = np.array([e["initial"] for e in eps])
        ok = np.array([e["final"] > e["initial"] and e["failed"] is None for e in eps])
        idx = np.digitize(ini, bins) - 1
        xs = [(bins[i] + bins[i + 1]) / 2 for i in range(len(bins) - 1) if (idx == i).any()]
        ys = [ok[idx == i].mean() for i in range(len(bins) - 1) if (idx == i).any()]
        ax.plot(xs, ys, "o-", label=name)
    ax.set_xlabel("initial confidence")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    return write_figure_png(path, fig)


#: the config's fields ``vantage eval`` has a flag for in both modes (the flown
#: evaluation's config, :class:`vantage.eval_sitl.SitlEvalConfig`, has them too)
EVAL_FLAGS = ConfigFlags(TeleportEvalConfig, only=("episodes", "seeds", "p_thres", "seed"),
                         overrides=True)


def add_arguments(parser: argparse.ArgumentParser, modes=("teleport",),
                  policies=POLICIES + ("oracle",)) -> None:
    parser.add_argument("--mode", choices=list(modes), default="teleport",
                        help="teleport: instant viewpoint changes"
                             + ("; sitl: every episode flown by vantage sim + vantage companion"
                                " over MAVLink" if "sitl" in modes else ""))
    EVAL_FLAGS.add_to(parser)
    parser.add_argument("--policies", nargs="+", default=None, choices=list(policies),
                        help="which policies (default static random classification proposed); "
                             "also approach (fly at the target) and, in teleport, oracle (the "
                             "best of 49 moves rendered from each spawn: the headroom, 7-12 s "
                             "an episode)")
    parser.add_argument("--models", default="models",
                        help="folder with ssd_vgg.pt, nav_proposed.pt and nav_classification.pt")
    parser.add_argument("--detector", default="ssd-vgg",
                        help="the detector: ssd-vgg (default), onnx, hog-person")
    parser.add_argument("--detector-file", "--checkpoint", dest="checkpoint", default=None,
                        help="its file: an ssd-vgg checkpoint (default "
                             "MODELS/ssd_vgg.pt) or an onnx adapter YAML; hog-person takes none")
    parser.add_argument("--out", default="out/eval",
                        help="folder for the table, the episodes and the plots (default "
                             "out/eval)")
    parser.add_argument("--json", action="store_true",
                        help="print the table as one JSON object on the last line")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (for logs and CI)")


def run_cli(args) -> int:
    from vantage_shared.configfile import validate_mapping

    over = EVAL_FLAGS.values(args)
    models = Path(args.models)
    over["detector"] = args.detector
    over["checkpoint"] = args.checkpoint or (str(models / "ssd_vgg.pt")
                                             if args.detector == "ssd-vgg" else None)
    names = args.policies or list(PAPER_POLICIES)
    over["policies"] = {n: (str(models / f"nav_{n}.pt")
                            if n in ("classification", "proposed") else None)
                        for n in names}
    cfg = validate_mapping(TeleportEvalConfig, over, "command line")
    result = evaluate(cfg, args.out, progress=not args.no_progress,
                      command="vantage " + " ".join(sys.argv[1:]))
    print(markdown_table(result["table"], "teleport"))
    print(f"written: {Path(args.out) / 'teleport.json'}, teleport.md, "
          f"teleport_episodes.csv, teleport_table.png, teleport_success_vs_initial.png")
    if args.json:
        print(json.dumps({"mode": "teleport", "table": result["table"]}))
    return 0


def setup(parser: argparse.ArgumentParser):
    """The teleport evaluation alone (``vantage eval`` adds the flown mode:
    :mod:`vantage.eval_cli`)."""
    add_arguments(parser)
    return run_cli
