"""``vantage manifold build``: the detector's confidence over viewpoints.

For each target in each (training) world, the camera visits every viewpoint of
a :class:`~perception.navigation.viewpoints.ViewpointGrid` around it — 76 angles × 65
radii in the paper, radii up to 60 m — at a fixed altitude, aimed at the
target's centre, and the detector runs on the rendered image. Confidence is
DESIGN.md's ground-truth rule: the highest score among detections of the
target's class whose box has IoU >= 0.5 with the target's visible box (from
the segmentation buffer), else 0.

Output, per target, ``targets/w{seed}_t{id}.npz``: ``confidence[n_angles,
n_radii]``, ``visible_fraction``, the grid, altitude and target; each written
atomically and skipped when present (resumable), so a killed build continues.
Images are not stored: :func:`viewpoint_pose` re-renders any viewpoint
deterministically (the navigation network's training set does so). Plots:
polar heat maps per target (the paper's Figs. 5 and 6) and the label-mapping
picture (Fig. 4).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
from pydantic import Field

from perception.detectors.registry import Detection, DetectorChoice, ground_truth_confidence
from perception.navigation.viewpoints import ViewpointGrid, labels
from vantage_shared.artifacts import write_bytes_atomic, write_figure_png, write_text_atomic
from vantage_shared.config_cli import ConfigFlags


class ManifoldConfig(DetectorChoice):
    world: str = "train"
    seeds: tuple[int, ...] = (0, 1, 2, 3)
    max_targets_per_world: int | None = Field(None, ge=1)
    n_angles: int = Field(76, ge=2)
    n_radii: int = Field(65, ge=1)
    min_radius_m: float = Field(4.0, gt=0)
    max_radius_m: float = Field(60.0, gt=0)
    altitude_m: float = Field(6.0, gt=0.5, le=120)

    @property
    def grid(self) -> ViewpointGrid:
        return ViewpointGrid(self.n_angles, self.n_radii, self.min_radius_m, self.max_radius_m)


def viewpoint_pose(target_center_ned_m, angle_rad: float, radius_m: float, altitude_m: float):
    """Camera pose of viewpoint ``(angle, radius)`` around a target: bearing
    ``angle_rad`` from the target (NED, clockwise from north), ``altitude_m``
    above the ground, aimed at the target's centre."""
    from vantage_shared.camera_model import CameraPose

    c = target_center_ned_m
    eye = (c[0] + radius_m * math.cos(angle_rad), c[1] + radius_m * math.sin(angle_rad),
           -altitude_m)
    return CameraPose.look_at(eye, c)


def visible_box(segmentation: np.ndarray, body_id: int):
    mask = segmentation == body_id
    if not mask.any():
        return None, 0
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1), int(mask.sum())


def target_manifold(world, target, detector, cfg: ManifoldConfig, progress=None,
                    angle_indices=None) -> dict:
    """Confidence (and visible pixels) over the grid for one target; only the
    rows ``angle_indices`` when given (a worker's share), the rest left 0."""
    grid = cfg.grid
    conf = np.zeros((grid.n_angles, grid.n_radii), np.float32)
    pixels = np.zeros((grid.n_angles, grid.n_radii), np.int32)
    angles = grid.angles_rad
    for a in (range(grid.n_angles) if angle_indices is None else angle_indices):
        for r, rad in enumerate(grid.radii_m):
            shot = world.render(viewpoint_pose(target.center_ned_m, angles[a], rad,
                                               cfg.altitude_m), ground_truth=False)
            box, n = visible_box(shot.segmentation, target.body_id)
            pixels[a, r] = n
            if box is not None:
                dets: list[Detection] = detector.detect(shot.image)
                conf[a, r] = ground_truth_confidence(dets, target.cls, box)
            if progress is not None:
                progress.update(1)
    return {"confidence": conf, "visible_pixels": pixels}


# ------------------------------------------------------------ parallel workers
# Each worker process holds one detector (1 torch thread) and one open world;
# a task is (world seed, target index, angle rows) and returns those rows.

_WORKER: dict = {}


def _worker_init(cfg_json: dict) -> None:
    import torch

    from perception.detectors.registry import from_file

    cfg = ManifoldConfig(**cfg_json)
    detector = from_file(cfg.detector, cfg.checkpoint, threads=1)
    torch.set_num_threads(1)  # after the detector, which sets its own default
    _WORKER.update(cfg=cfg, detector=detector, world=None, seed=None)


def _worker_rows(seed: int, target_index: int, angle_indices: list[int]):
    from flightsim.world.scene import World

    w = _WORKER
    if w["seed"] != seed:
        if w["world"] is not None:
            w["world"].close()
        w["world"], w["seed"] = World.load(w["cfg"].world, seed=seed), seed
    t = w["world"].targets[target_index]
    m = target_manifold(w["world"], t, w["detector"], w["cfg"], angle_indices=angle_indices)
    return angle_indices, m["confidence"][angle_indices], m["visible_pixels"][angle_indices]


def _save_target(path: Path, m: dict, grid: ViewpointGrid, cfg: ManifoldConfig, seed: int,
                 target) -> None:
    buf = io.BytesIO()
    np.savez_compressed(
        buf, confidence=m["confidence"], visible_pixels=m["visible_pixels"],
        angles_rad=grid.angles_rad, radii_m=grid.radii_m, altitude_m=cfg.altitude_m,
        world_seed=seed, target_id=target.target_id, cls=target.cls,
        center_ned_m=np.asarray(target.center_ned_m))
    write_bytes_atomic(path, buf.getvalue())


def _world_targets(cfg: ManifoldConfig, seed: int) -> list:
    from flightsim.world.scene import World

    with World.load(cfg.world, seed=seed) as world:
        return [(i, t) for i, t in enumerate(world.targets[:cfg.max_targets_per_world])]


def build(cfg: ManifoldConfig, out: str | Path, progress: bool = True,
          command: str | None = None, detector=None, workers: int = 1) -> dict:
    """Build (or resume) the manifold in ``out``. ``workers > 1`` renders and
    detects in that many processes (1 torch thread each), splitting every
    target's angles among them; a passed-in ``detector`` runs in this process."""
    import time

    from tqdm import tqdm

    from perception.detectors.registry import from_file

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    serial = detector is not None or workers == 1
    files = None if detector is not None else detector_files(cfg)
    # built here in any case: a wrong detector or file leaves no folder behind
    detector = detector or from_file(cfg.detector, cfg.checkpoint)
    out = Path(out)
    cfg_json = cfg.model_dump(mode="json")
    if (out / "config.json").exists():
        if json.loads((out / "config.json").read_text()) != cfg_json:
            raise ValueError(f"{out}: holds a manifold built with a different config; "
                             "use another folder or the same config to resume")
    record = out / "detector.json"
    if files is not None and record.exists():
        # the same path and config, but a retrained detector: its confidences and the
        # ones already built would be mixed in one manifold
        kept = json.loads(record.read_text())
        if kept != files:
            changed = sorted(k for k in {*kept, *files} if kept.get(k) != files.get(k))
            raise ValueError(f"{out}: holds a manifold of another {cfg.detector} "
                             f"({', '.join(changed)} changed since it was built); use another "
                             "folder, or remove this one to build it again")
    (out / "targets").mkdir(parents=True, exist_ok=True)
    if not (out / "config.json").exists():
        write_text_atomic(out / "config.json", json.dumps(cfg_json, indent=2))
    if files is not None and not record.exists():
        write_text_atomic(record, json.dumps(files, indent=2))
    grid = cfg.grid
    per_target = grid.n_angles * grid.n_radii
    jobs = [(seed, i, t, out / "targets" / f"w{seed}_t{t.target_id}.npz")
            for seed in cfg.seeds for i, t in _world_targets(cfg, seed)]
    todo = [j for j in jobs if not j[3].exists()]
    bar = tqdm(total=per_target * len(jobs), initial=per_target * (len(jobs) - len(todo)),
               desc=f"manifold {cfg.world}", unit="view", disable=not progress)
    t0 = time.perf_counter()
    if serial:
        from flightsim.world.scene import World

        for seed in sorted({j[0] for j in todo}):
            with World.load(cfg.world, seed=seed) as world:
                for _, i, t, path in (j for j in todo if j[0] == seed):
                    m = target_manifold(world, world.targets[i], detector, cfg, bar)
                    _save_target(path, m, grid, cfg, seed, t)
    else:
        _build_parallel(cfg, cfg_json, grid, todo, workers, bar)
    bar.close()
    built = len(todo) * per_target
    wall = time.perf_counter() - t0
    meta = getattr(detector, "meta", None) or _checkpoint_meta(cfg.checkpoint)
    summary = {"kind": "vantage confidence manifold", "config": cfg_json,
               "command": command or " ".join(sys.argv),
               "detector_meta": (meta or {}).get("metrics"),
               "targets": [j[3].name for j in jobs],
               "last_run": {"viewpoints": built, "wall_s": round(wall, 1), "workers": workers,
                            "viewpoints_per_s": round(built / wall, 1) if built else None}}
    write_text_atomic(out / "manifold.json", json.dumps(summary, indent=2, default=str))
    return summary


def detector_files(cfg: DetectorChoice) -> dict[str, str]:
    """The sha256 of each file the config's detector is made of, by path
    (perception.detectors.registry.source_files); a missing one is left to the
    detector's own build to report."""
    from perception.detectors.registry import source_files
    from vantage_shared.artifacts import file_sha256

    return {str(p): file_sha256(p) for p in source_files(cfg.detector, cfg.checkpoint)
            if p.is_file()}


def _checkpoint_meta(checkpoint: str | None) -> dict | None:
    if checkpoint is None:
        return None
    side = Path(checkpoint).with_suffix(".json")
    return json.loads(side.read_text()) if side.exists() else None


def _build_parallel(cfg, cfg_json, grid, todo, workers, bar) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # angle rows in interleaved shares, so every share sees the same mix of views
    shares = [list(range(k, grid.n_angles, 2 * workers)) for k in range(2 * workers)]
    shares = [s for s in shares if s]
    pending: dict[int, dict] = {}
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             initializer=_worker_init, initargs=(cfg_json,)) as pool:
        futs = {}
        for n, (seed, i, _, _) in enumerate(todo):
            pending[n] = {"confidence": np.zeros((grid.n_angles, grid.n_radii), np.float32),
                          "visible_pixels": np.zeros((grid.n_angles, grid.n_radii), np.int32),
                          "left": len(shares)}
            for s in shares:
                futs[pool.submit(_worker_rows, seed, i, s)] = n
        for fut in as_completed(futs):
            n = futs[fut]
            rows, conf, pix = fut.result()
            p = pending[n]
            p["confidence"][rows] = conf
            p["visible_pixels"][rows] = pix
            p["left"] -= 1
            bar.update(len(rows) * grid.n_radii)
            if p["left"] == 0:
                seed, _, t, path = todo[n]
                _save_target(path, p, grid, cfg, seed, t)
                del pending[n]


def load_target(path: str | Path) -> dict:
    """One target's manifold file; a damaged one is a ``ValueError`` naming it."""
    from vantage_shared.artifacts import error_line

    try:
        with np.load(path, allow_pickle=False) as z:
            m = {k: z[k] for k in z.files}
    except Exception as err:  # zipfile, numpy and the OS each raise their own kinds
        raise ValueError(f"{path}: not a readable manifold target ({type(err).__name__}: "
                         f"{error_line(err)}); delete it and run vantage manifold build "
                         "again to remake it") from None
    missing = {"confidence", "visible_pixels", "angles_rad", "radii_m"} - set(m)
    if missing:
        raise ValueError(f"{path}: not a manifold target (no {', '.join(sorted(missing))})")
    return m


def plot_polar(m: dict, path: str | Path, threshold: float = 0.9) -> Path:
    """Polar heat map: angle around the target, radius outwards (Figs. 5/6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ang, rad, conf = m["angles_rad"], m["radii_m"], m["confidence"]
    step = ang[1] - ang[0] if len(ang) > 1 else 2 * math.pi
    a_edges = np.append(ang - step / 2, ang[-1] + step / 2)
    dr = rad[1] - rad[0] if len(rad) > 1 else 1.0
    r_edges = np.append(rad - dr / 2, rad[-1] + dr / 2)
    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)  # clockwise from north, as the bearing
    mesh = ax.pcolormesh(a_edges, r_edges, conf.T, vmin=0, vmax=1, cmap="viridis",
                         shading="flat")
    ax.contour(ang, rad, conf.T, levels=[threshold], colors="white", linewidths=0.8)
    fig.colorbar(mesh, ax=ax, label="confidence", shrink=0.8)
    ax.set_title(f"{m['cls']} (world {int(m['world_seed'])}, target {int(m['target_id'])}), "
                 f"altitude {float(m['altitude_m']):.0f} m", fontsize=9)
    return write_figure_png(path, fig)


def plot_label_mapping(m: dict, path: str | Path, radius_index: int | None = None,
                       threshold: float = 0.9) -> Path:
    """Fig. 4: confidence along the circle at one radius, the threshold, and for
    one viewpoint the bar to its nearest above-threshold viewpoint (its label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ang, rad, conf = m["angles_rad"], m["radii_m"], m["confidence"]
    grid = ViewpointGrid(len(ang), len(rad), float(rad[0]), float(rad[-1]))
    lab = labels(conf, grid, threshold)
    r = radius_index if radius_index is not None else int(np.argmax((conf < threshold).sum(0)))
    row = conf[:, r]
    # a viewpoint below threshold whose label is a pure rotation, if any
    # the example viewpoint: below threshold, its bar on the axis (no wrap past 0 / 2 pi),
    # a real rotation, and of those the smallest radial leg (a slice shows rotation best)
    cands = [a for a in range(len(ang)) if not lab.stay[a, r]
             and abs(lab.rotation_rad[a, r]) > 1e-9
             and 0.0 <= ang[a] + lab.rotation_rad[a, r] < 2 * math.pi]
    if cands:
        least = min(abs(lab.translation_m[a, r]) for a in cands)
        cands = [a for a in cands if abs(lab.translation_m[a, r]) == least]
    a0 = cands[len(cands) // 2] if cands else int(np.argmin(row))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(ang, row, "-o", ms=2, label=f"confidence at r = {rad[r]:.0f} m")
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"threshold {threshold}")
    ax.plot([ang[a0]], [row[a0]], "o", color="tab:red", ms=8, label="current viewpoint")
    rot = lab.rotation_rad[a0, r]
    ax.annotate("", xy=(ang[a0] + rot, -0.06), xytext=(ang[a0], -0.06),
                arrowprops=dict(arrowstyle="->", color="tab:red", lw=3))
    ax.text(ang[a0] + rot / 2, -0.13, f"label {rot:+.2f} rad, {lab.translation_m[a0, r]:+.0f} m",
            color="tab:red", ha="center", fontsize=8)
    ax.set_xlabel("angle around the target (rad, clockwise from north)")
    ax.set_ylim(-0.18, 1.02)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return write_figure_png(path, fig)


#: the detector whose confidence the manifold maps, over the ``--config`` file's
MANIFOLD_FLAGS = ConfigFlags(ManifoldConfig, only=("detector", "checkpoint"),
                             overrides="the --config file's")


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("action", choices=["build", "plot"], help="build, or plot a built one")
    parser.add_argument("--out", default="data/manifold", help="manifold folder")
    parser.add_argument("--config", default=None, help="YAML ManifoldConfig")
    MANIFOLD_FLAGS.add_to(parser)
    parser.add_argument("--workers", type=int, default=2,
                        help="processes rendering and detecting (default 2: one per core)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (for logs and CI)")

    def run(args) -> int:
        extra = {}
        if args.detector not in (None, "ssd-vgg") and args.checkpoint is None:
            extra["checkpoint"] = None  # not the config's ssd-vgg file: that detector's own
        cfg = MANIFOLD_FLAGS.build(args, file=args.config, **extra)
        out = Path(args.out)
        if args.action == "build":
            build(cfg, out, progress=not args.no_progress, workers=args.workers,
                  command="vantage " + " ".join(sys.argv[1:]))
        files = sorted((out / "targets").glob("*.npz"))
        if not files:
            raise ValueError(f"{out}: no targets built yet (run: vantage manifold build)")
        for f in files:
            m = load_target(f)
            plot_polar(m, out / "plots" / f"{f.stem}_polar.png")
            plot_label_mapping(m, out / "plots" / f"{f.stem}_labels.png")
        print(f"{len(files)} targets; plots in {out / 'plots'}")
        return 0

    return run
