"""``vantage train nav``: the navigation networks, trained on a confidence manifold.

Samples are the manifold's viewpoints: the image is re-rendered
deterministically from the world (:func:`perception.training.manifold.viewpoint_pose`),
the label is the nearest above-threshold viewpoint
(:func:`perception.navigation.viewpoints.labels`). Targets are split into train and val
*by world*, and training stops early on the val loss.

* ``--model proposed``: ResNet-18, sigmoid outputs, MSE on labels normalised to
  (0, 1), Adam lr 1e-3 — the paper's settings. A horizontal flip mirrors the
  scene, so it negates the rotation label. One option departs from the plain
  MSE: ``approach_expectile`` < 0.5 makes a prediction that stops short of the
  label's approach cost more than one that flies past it (Phase 3 keeps the
  best view on the way).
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
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from perception.navigation.policies import DiscreteMoves, MoveClassifier, ProposalNet, to_tensor
from perception.navigation.policy_files import NAV_FORMAT
from perception.navigation.viewpoints import LabelNormalizer, ViewpointGrid, labels
from perception.training.manifold import load_target, viewpoint_pose
from vantage_shared.artifacts import (
    load_training_state,
    write_bytes_atomic,
    write_text_atomic,
)
from vantage_shared.config_cli import Cli, ConfigFlags
from vantage_shared.configfile import StrictModel


def _hw_text(hw: tuple[int, int] | None) -> str:
    return "full" if hw is None else f"{hw[0]}x{hw[1]}"


def _hw(flag: str, text: str, alternative: str = "") -> tuple[int, int]:
    try:
        hw = tuple(int(v) for v in text.lower().split("x"))
    except ValueError:
        hw = ()
    if len(hw) != 2 or min(hw) < 32:
        raise ValueError(f"{flag} must be HxW (each >= 32){alternative}, got {text!r}")
    return hw


def _internal_size(text: str) -> tuple[int, int] | None:
    return None if text == "full" else _hw("--internal-size", text, " or 'full'")


def _crop(text: str) -> tuple[int, int]:
    crop = _hw("--crop", text)
    if crop[0] > 240 or crop[1] > 420:
        raise ValueError(f"--crop {text} is larger than the 240x420 image")
    return crop


class NavTrainConfig(StrictModel):
    """How ``train_nav`` trains a navigation network; ``vantage train nav``
    takes its flags from these fields (:data:`NAV_FLAGS`)."""

    manifold: str = Field("data/manifold", description="the manifold folder, as vantage "
                                                       "manifold build writes it")
    model: Literal["proposed", "classification"] = Field(
        "proposed", description="proposed: the paper's regression network; classification: "
        "its baseline over discrete moves")
    out: str | None = Field(None, description="the checkpoint to write (default: "
                                              "models/nav_MODEL.pt)")
    threshold: Annotated[float, Cli(choices=(0.7, 0.8, 0.9, 0.95, 0.98))] = Field(
        0.9, gt=0, le=1, description="the label threshold: a viewpoint's label is the move "
        "to the nearest viewpoint at least this sure")
    val_seeds: tuple[int, ...] = Field((3,), description="manifold worlds held out for early "
                                                          "stopping")
    epochs: int = Field(20, ge=1, description="at most")
    batch_size: int = Field(16, ge=1, description="images a step")
    lr: float = Field(1e-3, gt=0, description="Adam's learning rate")
    patience: int = Field(4, ge=1, description="early stopping: epochs without a better val "
                                               "loss")
    flip: bool = Field(True, description="horizontal flips, each image with probability 0.5 "
                                         "(the rotation label negated)")
    jitter: float = Field(0.2, ge=0, le=1, description="photometric jitter (gain and offset "
                          "on the normalised image), 0 = off")
    seed: int = Field(0, description="initial weights, sample draw and augmentation")
    max_samples_per_target: Annotated[int | None, Cli(flag="--samples-per-target")] = Field(
        None, ge=1, description="subsample each target's viewpoints to this many (seeded)")
    below_threshold_only: bool = Field(True, description=(
        "train only on the viewpoints where the pipeline triggers (target visible, "
        "confidence below the threshold): the only images the network is shown"))
    image_hw: tuple[int, int] = Field((240, 420), description="the camera image's size")
    internal_hw: Annotated[tuple[int, int] | None, Cli(
        flag="--internal-size", metavar="HxW", parse=_internal_size, text=_hw_text)] = Field(
        (120, 210), description="the size the network resizes its 240x420 input to; "
        "None ('full') for none")
    crop_hw: Annotated[tuple[int, int] | None, Cli(flag="--crop", metavar="HxW",
                                                   parse=_crop)] = Field(
        None, description="cut this centre window out of the 240x420 image before the "
        "resize: the target at a finer scale, the surroundings cut off (the camera is "
        "aimed at the target; default: the whole frame)")
    threads: int = Field(2, ge=1, description="torch threads")
    cache: bool = Field(True, description="keep the rendered views in <manifold>/cache for "
                                          "the next run")
    approach_expectile: Annotated[float, Cli(metavar="TAU")] = Field(
        0.5, gt=0, lt=1, description=(
            "proposed: tau of an expectile loss on the translation. Below 0.5, a prediction "
            "short of the label's approach costs more than one past it (weights 2(1 - tau) "
            "and 2 tau): Phase 3 keeps the best view on the way, so flying past the nearest "
            "sure viewpoint costs only path. 0.5 is squared error"))

    @model_validator(mode="before")
    @classmethod
    def _out_by_model(cls, data):
        if isinstance(data, dict) and data.get("out") is None:
            data = {**data, "out": f"models/nav_{data.get('model', 'proposed')}.pt"}
        return data


#: the fields ``vantage train nav`` has no flag for: what the paper's recipe
#: fixes (learning rate, flips, jitter, the pipeline's images), the camera's
#: size, the run's threads and cache
NAV_FLAGS = ConfigFlags(NavTrainConfig, exclude=(
    "lr", "flip", "jitter", "below_threshold_only", "image_hw", "threads", "cache"))


class ManifoldSamples:
    """(world seed, target center, angle, radius, rotation label, translation label)."""

    def __init__(self, folder: str | Path, threshold: float,
                 max_per_target: int | None = None, seed: int = 0,
                 below_threshold_only: bool = False):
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
            conf = m["confidence"]
            cells = [(a, r) for a in range(len(ang)) for r in range(len(rad))
                     if m["visible_pixels"][a, r] > 0
                     and not (below_threshold_only and conf[a, r] >= threshold)]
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
        from flightsim.world.scene import World

        if self._seed != seed:
            if self._world is not None:
                self._world.close()
            self._world = World.load(self.name, seed=seed)
            self._seed = seed
        return self._world.render(viewpoint_pose(center, angle, radius, self.alt),
                                  ground_truth=False).image


def _targets(cfg: NavTrainConfig, normalizer, moves, rotation_rad, translation_m):
    """Training targets: normalised (rotation, translation) for the regressor,
    move classes for the classifier."""
    if cfg.model == "proposed":
        return torch.from_numpy(normalizer.encode(rotation_rad, translation_m)).float()
    return torch.from_numpy(moves.quantise(rotation_rad, translation_m))


def proposal_loss(pred: torch.Tensor, y: torch.Tensor,
                  approach_expectile: float = 0.5) -> torch.Tensor:
    """The proposed network's loss on normalised ``[rotation, translation]``:
    the squared error, weighted on the translation as an expectile's —
    ``2 (1 - tau)`` where the prediction stops short of the label's approach,
    ``2 tau`` where it flies past. ``tau = 0.5``: the paper's MSE."""
    tau = approach_expectile
    short = pred[:, 1] > y[:, 1]  # approaches less than the label (or retreats more)
    asym = torch.stack([torch.ones_like(pred[:, 1]),
                        torch.where(short, 2.0 * (1.0 - tau), 2.0 * tau)], dim=1)
    return ((pred - y) ** 2 * asym).mean()


def _cache_images(rows, renderer, net, desc: str, progress: bool,
                  cache_dir: Path | None = None) -> torch.Tensor:
    """Render every sample once and keep it at the network's input size (fp16):
    training then costs only the network, and every epoch sees the same pixels.
    With ``cache_dir``, the tensor is also kept on disk, keyed by the samples'
    viewpoints and the input size, so the next training run (the other model,
    a resume) does not render again."""
    import hashlib

    from tqdm import tqdm

    path = None
    if cache_dir is not None:
        key = hashlib.sha256(json.dumps([[r[0], list(r[1]), r[2], r[3]] for r in rows] +
                                        [list(net.internal_hw or ())] +
                                        ([list(net.crop_hw)] if net.crop_hw else [])
                                        ).encode()).hexdigest()
        path = Path(cache_dir) / f"views_{key[:16]}.pt"
        if path.exists():
            try:
                x = torch.load(path, map_location="cpu", weights_only=True)
                if len(x) == len(rows):
                    return x
            except Exception:  # a damaged cache is rebuilt, never trusted
                pass
    out = []
    for s in tqdm(range(0, len(rows), 32), desc=desc, disable=not progress):
        ims = [renderer.image(r[0], r[1], r[2], r[3]) for r in rows[s:s + 32]]
        with torch.no_grad():
            out.append(net.prepare(to_tensor(ims)).half())
    x = torch.cat(out)
    if path is not None:
        buf = io.BytesIO()
        torch.save(x, buf)
        write_bytes_atomic(path, buf.getvalue())
    return x


def _log_csv(log: list[dict]) -> str:
    cols = list(log[-1])

    def cell(v):
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    return ",".join(cols) + "\n" + "".join(
        ",".join(cell(e.get(c, "")) for c in cols) + "\n" for e in log)


def _state_path(out: Path) -> Path:
    return out.with_name(out.name + ".state.pt")


def train_nav(cfg: NavTrainConfig, progress: bool = True, command: str | None = None,
              renderer=None) -> dict:
    """Train (or resume) one navigation network; returns its metadata.

    The training state (weights, optimiser, epoch, best weights, RNG) is saved
    atomically after every epoch next to the checkpoint (``<out>.state.pt``); a
    rerun with the same config continues from it and deletes it when done."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    samples = ManifoldSamples(cfg.manifold, cfg.threshold, cfg.max_samples_per_target, cfg.seed,
                              cfg.below_threshold_only)
    train_rows, val_rows = samples.split(cfg.val_seeds)
    if not train_rows or not val_rows:
        raise ValueError(f"split by world left {len(train_rows)} train and {len(val_rows)} val "
                         f"samples; choose val_seeds among the manifold's worlds")
    renderer = renderer or Renderer(samples.world, samples.altitude_m)
    grid = samples.grid
    normalizer = LabelNormalizer(max_rotation_rad=float(np.pi),
                                 max_translation_m=grid.max_radius_m - grid.min_radius_m)
    # the classifier's steps are fitted to the training labels (the val labels stay unseen)
    moves = DiscreteMoves.fit([r[4] for r in train_rows], [r[5] for r in train_rows])
    if cfg.crop_hw and (cfg.crop_hw[0] > cfg.image_hw[0] or cfg.crop_hw[1] > cfg.image_hw[1]):
        raise ValueError(f"crop_hw {cfg.crop_hw} is larger than the image {cfg.image_hw}")
    net = (ProposalNet(cfg.internal_hw, cfg.crop_hw) if cfg.model == "proposed"
           else MoveClassifier(internal_hw=cfg.internal_hw, crop_hw=cfg.crop_hw))
    if cfg.model == "proposed":
        def loss_fn(pred, y):
            return proposal_loss(pred, y, cfg.approach_expectile)
    else:
        loss_fn = torch.nn.functional.cross_entropy
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    cfg_json = cfg.model_dump(mode="json")
    best, best_state, bad, log, start = float("inf"), None, 0, [], 0
    state_path = _state_path(out)
    if state_path.exists():
        st = load_training_state(state_path)
        if st.get("config") != cfg_json:
            raise ValueError(f"{state_path}: a training state for a different config; "
                             "delete it or train with the same config to resume")
        net.load_state_dict(st["net"])
        opt.load_state_dict(st["opt"])
        best, best_state, bad, log, start = (st["best"], st["best_state"], st["bad"],
                                             st["log"], st["epoch"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
    net.to(device)

    # images are rendered once, sorted by world so the renderer loads each world once
    train_rows = sorted(train_rows, key=lambda r: r[0])
    val_rows = sorted(val_rows, key=lambda r: r[0])
    cache = Path(cfg.manifold) / "cache" if cfg.cache else None
    train_x = _cache_images(train_rows, renderer, net, "render train views", progress, cache)
    val_x = _cache_images(val_rows, renderer, net, "render val views", progress, cache)
    val_y = _targets(cfg, normalizer, moves, np.array([r[4] for r in val_rows]),
                     np.array([r[5] for r in val_rows]))
    rot = np.array([r[4] for r in train_rows])
    trans = np.array([r[5] for r in train_rows])
    stopped = bad >= cfg.patience
    for epoch in range(start, cfg.epochs):
        if stopped:
            break
        net.train()
        t_epoch = time.perf_counter()
        order = rng.permutation(len(train_rows))
        losses = []
        for s in tqdm(range(0, len(order), cfg.batch_size), desc=f"{cfg.model} epoch {epoch + 1}",
                      disable=not progress):
            idx = order[s:s + cfg.batch_size]
            n = len(idx)
            flips = (rng.uniform(size=n) < 0.5) if cfg.flip else np.zeros(n, bool)
            x = train_x[idx].float()
            if flips.any():
                x[flips] = torch.flip(x[flips], dims=[-1])
            if cfg.jitter > 0:
                gain = torch.from_numpy(rng.uniform(1 - cfg.jitter, 1 + cfg.jitter, (n, 1, 1, 1)))
                offset = torch.from_numpy(rng.uniform(-cfg.jitter, cfg.jitter, (n, 3, 1, 1)))
                x = x * gain.float() + offset.float()
            y = _targets(cfg, normalizer, moves, np.where(flips, -rot[idx], rot[idx]),
                         trans[idx])
            loss = loss_fn(net.head(net.body(x.to(device))), y.to(device))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
        net.eval()
        with torch.inference_mode():
            val_out = torch.cat([net.head(net.body(val_x[i:i + 64].float().to(device)))
                                 for i in range(0, len(val_x), 64)])
            val_loss = float(loss_fn(val_out, val_y.to(device)))
        entry = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                 "val_loss": val_loss, "wall_s": round(time.perf_counter() - t_epoch, 1)}
        if cfg.model == "proposed":  # per axis, in the (0, 1) units of the paper's MSE
            per_axis = ((val_out - val_y.to(device)) ** 2).mean(0).tolist()
            entry.update(val_mse_rotation=per_axis[0], val_mse_translation=per_axis[1])
        log.append(entry)
        if val_loss < best:
            best, bad = val_loss, 0
            best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
        else:
            bad += 1
            stopped = bad >= cfg.patience
        buf = io.BytesIO()
        torch.save({"config": cfg_json, "net": net.state_dict(), "opt": opt.state_dict(),
                    "best": best, "best_state": best_state, "bad": bad, "log": log,
                    "epoch": epoch + 1, "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state()}, buf)
        write_bytes_atomic(state_path, buf.getvalue())
        write_text_atomic(out.with_suffix(".log.csv"), _log_csv(log))
    net.load_state_dict(best_state)
    meta = {"format": NAV_FORMAT, "model": cfg.model, "threshold": cfg.threshold,
            "grid": grid.to_dict(), "normalizer": normalizer.to_dict(),
            "moves": moves.to_dict(), "internal_hw": cfg.internal_hw, "crop_hw": cfg.crop_hw,
            "input_hw": list(cfg.image_hw), "log": log, "best_val_loss": best,
            "n_train": len(train_rows), "n_val": len(val_rows),
            "train_worlds": sorted({r[0] for r in train_rows}),
            "val_worlds": sorted({r[0] for r in val_rows}),
            "manifold": _manifold_provenance(cfg.manifold), "device": device,
            "config": cfg_json, "command": command or " ".join(sys.argv)}
    save_nav(out, net.cpu(), meta)
    write_text_atomic(out.with_suffix(".json"), json.dumps(
        {k: v for k, v in meta.items() if k != "format"}, indent=2))
    state_path.unlink(missing_ok=True)
    return meta


def _manifold_provenance(folder: str) -> dict | None:
    side = Path(folder) / "manifold.json"
    if not side.exists():
        return None
    m = json.loads(side.read_text())
    record = Path(folder) / "detector.json"  # the sha256 of the detector's files
    return {"command": m.get("command"), "config": m.get("config"),
            "targets": len(m.get("targets", [])),
            "detector_files": json.loads(record.read_text()) if record.exists() else None}


def save_nav(path: str | Path, net: torch.nn.Module, meta: dict) -> Path:
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    buf = io.BytesIO()
    torch.save({**meta, "state_dict": state}, buf)
    return write_bytes_atomic(path, buf.getvalue())


def setup(parser: argparse.ArgumentParser):
    NAV_FLAGS.add_to(parser)
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (for logs and CI)")

    def run(args) -> int:
        cfg = NAV_FLAGS.build(args)
        meta = train_nav(cfg, progress=not args.no_progress,
                         command="vantage " + " ".join(sys.argv[1:]))
        print(json.dumps({"best_val_loss": meta["best_val_loss"], "epochs": len(meta["log"]),
                          "n_train": meta["n_train"], "n_val": meta["n_val"]}))
        return 0

    return run
