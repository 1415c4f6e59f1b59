"""``vantage train nav``: the navigation networks, trained on a confidence manifold.

Samples are the manifold's viewpoints: the image is re-rendered
deterministically from the world (:func:`perception.manifold.viewpoint_pose`),
the label is the nearest above-threshold viewpoint
(:func:`perception.viewpoints.labels`). Targets are split into train and val
*by world*, and training stops early on the val loss.

* ``--model proposed``: ResNet-18, sigmoid outputs, MSE on labels normalised to
  (0, 1), Adam lr 1e-3 — the paper's settings. A horizontal flip mirrors the
  scene, so it negates the rotation label.
* ``--model classification``: ResNet-18 over nine discrete moves, cross-entropy
  on the same labels quantised (the paper's classification baseline).

Checkpoints (fp16, atomic) carry the label normaliser / move set, threshold,
grid and the command; the training state is saved every epoch for resume.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field

from vantage.artifacts import write_bytes_atomic, write_text_atomic
from vantage.configfile import StrictModel

from .manifold import load_target, viewpoint_pose
from .navigation import DiscreteMoves, MoveClassifier, ProposalNet, to_tensor
from .viewpoints import LabelNormalizer, ViewpointGrid, labels

NAV_FORMAT = "vantage-nav/1"


class NavTrainConfig(StrictModel):
    manifold: str = "data/manifold"
    model: Literal["proposed", "classification"] = "proposed"
    out: str = "models/nav_proposed.pt"
    threshold: float = Field(0.9, gt=0, le=1)
    val_seeds: tuple[int, ...] = (3,)
    epochs: int = Field(20, ge=1)
    batch_size: int = Field(16, ge=1)
    lr: float = Field(1e-3, gt=0)
    patience: int = Field(4, ge=1)
    flip: bool = True
    seed: int = 0
    max_samples_per_target: int | None = Field(None, ge=1)
    image_hw: tuple[int, int] = (240, 420)
    threads: int = Field(2, ge=1)


class ManifoldSamples:
    """(world seed, target center, angle, radius, rotation label, translation label)."""

    def __init__(self, folder: str | Path, threshold: float,
                 max_per_target: int | None = None, seed: int = 0):
        folder = Path(folder)
        cfg = json.loads((folder / "config.json").read_text())
        self.world = cfg["world"]
        self.altitude_m = cfg["altitude_m"]
        files = sorted((folder / "targets").glob("*.npz"))
        if not files:
            raise ValueError(f"{folder}: no manifold targets (run: vantage manifold build)")
        rng = np.random.default_rng(seed)
        rows = []
        for f in files:
            m = load_target(f)
            ang, rad = m["angles_rad"], m["radii_m"]
            grid = ViewpointGrid(len(ang), len(rad), float(rad[0]), float(rad[-1]))
            self.grid = grid
            lab = labels(m["confidence"], grid, threshold)
            cells = [(a, r) for a in range(len(ang)) for r in range(len(rad))
                     if m["visible_pixels"][a, r] > 0]
            if max_per_target and len(cells) > max_per_target:
                cells = [cells[i] for i in rng.choice(len(cells), max_per_target,
                                                      replace=False)]
            for a, r in cells:
                rows.append((int(m["world_seed"]), tuple(m["center_ned_m"]), float(ang[a]),
                             float(rad[r]), float(lab.rotation_rad[a, r]),
                             float(lab.translation_m[a, r])))
        self.rows = rows

    def split(self, val_seeds) -> tuple[list, list]:
        tr = [r for r in self.rows if r[0] not in val_seeds]
        va = [r for r in self.rows if r[0] in val_seeds]
        return tr, va


class Renderer:
    """Re-renders manifold viewpoints, one cached world at a time."""

    def __init__(self, world_name: str, altitude_m: float):
        self.name, self.alt = world_name, altitude_m
        self._world = None
        self._seed = None

    def image(self, seed: int, center, angle: float, radius: float) -> np.ndarray:
        from flightsim.world import World

        if self._seed != seed:
            if self._world is not None:
                self._world.close()
            self._world = World.load(self.name, seed=seed)
            self._seed = seed
        return self._world.render(viewpoint_pose(center, angle, radius, self.alt),
                                  ground_truth=False).image


def _targets(rows, cfg: NavTrainConfig, normalizer, moves, flip_mask):
    rot = np.array([r[4] for r in rows])
    trans = np.array([r[5] for r in rows])
    rot = np.where(flip_mask, -rot, rot)
    if cfg.model == "proposed":
        return torch.from_numpy(normalizer.encode(rot, trans)).float()
    return torch.from_numpy(moves.quantise(rot, trans))


def train_nav(cfg: NavTrainConfig, progress: bool = True, command: str | None = None,
              renderer=None) -> dict:
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    samples = ManifoldSamples(cfg.manifold, cfg.threshold, cfg.max_samples_per_target, cfg.seed)
    train_rows, val_rows = samples.split(cfg.val_seeds)
    if not train_rows or not val_rows:
        raise ValueError(f"split by world left {len(train_rows)} train and {len(val_rows)} val "
                         f"samples; choose val_seeds among the manifold's worlds")
    renderer = renderer or Renderer(samples.world, samples.altitude_m)
    grid = samples.grid
    normalizer = LabelNormalizer(max_rotation_rad=float(np.pi),
                                 max_translation_m=grid.max_radius_m - grid.min_radius_m)
    moves = DiscreteMoves()
    net = ProposalNet() if cfg.model == "proposed" else MoveClassifier()
    loss_fn = (torch.nn.functional.mse_loss if cfg.model == "proposed"
               else torch.nn.functional.cross_entropy)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)

    def batch_images(rows, flips):
        ims = []
        for r, f in zip(rows, flips, strict=True):
            im = renderer.image(r[0], r[1], r[2], r[3])
            ims.append(np.ascontiguousarray(im[:, ::-1]) if f else im)
        return to_tensor(ims)

    # val images are fixed: render once (sorted by world to reuse the cache)
    val_rows = sorted(val_rows, key=lambda r: r[0])
    val_x = torch.cat([batch_images(val_rows[i:i + 32], [False] * len(val_rows[i:i + 32]))
                       for i in range(0, len(val_rows), 32)])
    val_y = _targets(val_rows, cfg, normalizer, moves, np.zeros(len(val_rows), bool))
    best, best_state, bad, log = float("inf"), None, 0, []
    train_rows = sorted(train_rows, key=lambda r: r[0])
    for epoch in range(cfg.epochs):
        net.train()
        # shuffle within world blocks, so the renderer reloads each world once per epoch
        order = []
        for seed in sorted({r[0] for r in train_rows}):
            idx = [i for i, r in enumerate(train_rows) if r[0] == seed]
            rng.shuffle(idx)
            order += idx
        losses = []
        steps = range(0, len(order), cfg.batch_size)
        for s in tqdm(steps, desc=f"{cfg.model} epoch {epoch + 1}", disable=not progress):
            rows = [train_rows[i] for i in order[s:s + cfg.batch_size]]
            flips = (rng.uniform(size=len(rows)) < 0.5) if cfg.flip else np.zeros(len(rows),
                                                                                  bool)
            x = batch_images(rows, flips)
            y = _targets(rows, cfg, normalizer, moves, flips)
            loss = loss_fn(net(x), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
        net.eval()
        with torch.inference_mode():
            val_loss = float(np.mean([loss_fn(net(val_x[i:i + 32]), val_y[i:i + 32]).item()
                                      for i in range(0, len(val_x), 32)]))
        log.append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                    "val_loss": val_loss})
        if val_loss < best:
            best, bad = val_loss, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    net.load_state_dict(best_state)
    meta = {"format": NAV_FORMAT, "model": cfg.model, "threshold": cfg.threshold,
            "grid": grid.to_dict(), "normalizer": normalizer.to_dict(),
            "moves": moves.to_dict(), "log": log, "best_val_loss": best,
            "n_train": len(train_rows), "n_val": len(val_rows),
            "config": cfg.model_dump(mode="json"), "command": command or " ".join(sys.argv)}
    save_nav(out, net, meta)
    write_text_atomic(out.with_suffix(".json"), json.dumps(
        {k: v for k, v in meta.items() if k != "format"}, indent=2))
    return meta


def save_nav(path: str | Path, net: torch.nn.Module, meta: dict) -> Path:
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    buf = io.BytesIO()
    torch.save({**meta, "state_dict": state}, buf)
    return write_bytes_atomic(path, buf.getvalue())


def load_policy(path: str | Path, device: str = "cpu"):
    """A :class:`~perception.navigation.Policy` from a nav checkpoint."""
    from .detection import DetectorError
    from .navigation import ClassificationPolicy, ProposalPolicy

    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise DetectorError(f"{path}: not a readable navigation checkpoint "
                            f"({type(err).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != NAV_FORMAT:
        raise DetectorError(f"{path}: not a navigation checkpoint (expected {NAV_FORMAT})")
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    if blob["model"] == "proposed":
        net = ProposalNet()
        net.load_state_dict(state)
        return ProposalPolicy(net, LabelNormalizer(**blob["normalizer"]), device)
    net = MoveClassifier()
    net.load_state_dict(state)
    return ClassificationPolicy(net, DiscreteMoves(**blob["moves"]), device)


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("--manifold", default="data/manifold")
    parser.add_argument("--model", choices=["proposed", "classification"], default="proposed")
    parser.add_argument("--out", default=None)
    parser.add_argument("--threshold", type=float, default=0.9,
                        choices=[0.7, 0.8, 0.9, 0.95, 0.98])
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--val-seeds", type=int, nargs="+", default=[3])
    parser.add_argument("--no-progress", action="store_true")

    def run(args) -> int:
        from vantage.configfile import validate_mapping

        cfg = validate_mapping(NavTrainConfig, {
            "manifold": args.manifold, "model": args.model,
            "out": args.out or f"models/nav_{args.model}.pt", "threshold": args.threshold,
            "epochs": args.epochs, "val_seeds": args.val_seeds}, "command line")
        meta = train_nav(cfg, progress=not args.no_progress,
                         command="vantage " + " ".join(sys.argv[1:]))
        print(json.dumps({"best_val_loss": meta["best_val_loss"], "epochs": len(meta["log"])}))
        return 0

    return run
