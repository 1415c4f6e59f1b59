"""``vantage train detector``: train ``ssd-vgg`` on a COCO dataset folder.

torchvision's SSD losses (box matching, hard-negative mining 3:1, smooth-L1 +
cross-entropy), photometric augmentation and horizontal flips, Adam with a
cosine schedule. After every epoch the full training state is written
atomically (``<out>.state.pt``: model, optimiser, epoch, RNG), so a killed run
resumes where it stopped; at the end the model is evaluated on the val split
(COCO mAP, binned), calibrated on it (temperature or isotonic, ECE before and
after, reliability diagram), and saved as a small fp16 checkpoint whose
metadata names the classes, input size, normalisation, metrics, calibration
and the command that made it. A CSV log has one row per epoch.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import random
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field, PositiveInt

from vantage.artifacts import write_bytes_atomic, write_text_atomic
from vantage.configfile import StrictModel

from .calibration import FITTERS, expected_calibration_error, reliability_diagram
from .coco import CocoDetectionDataset
from .evaluate_detector import evaluate, run_detector, score_correct_pairs
from .ssd_vgg import SSDVGGConfig, SSDVGGDetector, build_model, save_checkpoint


class TrainConfig(StrictModel):
    data: str = Field(description="dataset folder with train.json, val.json, images/")
    out: str = "models/ssd_vgg.pt"
    epochs: int = Field(30, ge=1, le=1000)
    batch_size: int = Field(16, ge=1, le=256)
    lr: float = Field(2e-3, gt=0, le=1)
    weight_decay: float = Field(1e-4, ge=0)
    seed: int = 0
    widths: tuple[PositiveInt, PositiveInt, PositiveInt, PositiveInt, PositiveInt] = (
        16, 24, 32, 48, 64)
    extra_width: int = Field(64, ge=2, multiple_of=2,
                             description="the auxiliary layers' width (their 1x1 convs take half)")
    top_down: bool = Field(True, description="FPN-style top-down path into the stride-8 map")
    flip: bool = True
    photometric: float = Field(0.3, ge=0, le=1, description="jitter strength")
    calibration: Literal["temperature", "isotonic", "none"] = "isotonic"
    threads: int = Field(2, ge=1, le=64)
    max_steps_per_epoch: int | None = Field(None, ge=1)
    init: str | None = Field(None, description="warm start from this ssd-vgg checkpoint")
    anchors: Literal["fit", "torchvision"] = Field(
        "fit", description="fit: pixel anchors fitted to the train boxes (perception.anchors); "
                           "torchvision: its scales x aspect ratios")
    n_anchors: int = Field(26, ge=5, le=64, description="anchors per image location, all maps")


def _augment(image: np.ndarray, boxes: np.ndarray, rng: random.Random, cfg: TrainConfig):
    x = torch.from_numpy(np.array(image)).permute(2, 0, 1).float() / 255.0
    b = torch.from_numpy(boxes.copy())
    if cfg.flip and rng.random() < 0.5:
        w = x.shape[2]
        x = x.flip(2)
        if len(b):
            b = torch.stack([w - b[:, 2], b[:, 1], w - b[:, 0], b[:, 3]], dim=1)
    s = cfg.photometric
    if s > 0:
        gain = 1.0 + rng.uniform(-s, s)                 # brightness
        contrast = 1.0 + rng.uniform(-s, s)
        sat = 1.0 + rng.uniform(-s, s)
        mean = x.mean()
        x = (x - mean) * contrast + mean
        gray = x.mean(0, keepdim=True)
        x = (x - gray) * sat + gray
        x = (x * gain).clamp(0.0, 1.0)
    return x, b


def _write_log(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def train(cfg: TrainConfig, progress: bool = True, command: str | None = None) -> dict:
    """Train (resuming if a state file exists), evaluate, calibrate, save."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    state_path = out.with_suffix(".state.pt")
    log_path = out.with_suffix(".log.csv")
    train_set = CocoDetectionDataset(cfg.data, "train")
    val_set = CocoDetectionDataset(cfg.data, "val")
    model_cfg = SSDVGGConfig(classes=train_set.classes, widths=tuple(cfg.widths),
                             extra_width=cfg.extra_width, top_down=cfg.top_down)
    init_model = None
    if cfg.init:
        from .ssd_vgg import load_checkpoint

        init_model, init_cfg, _ = load_checkpoint(cfg.init)
        if (init_cfg.classes, init_cfg.widths, init_cfg.top_down) != (
                model_cfg.classes, model_cfg.widths, model_cfg.top_down):
            raise ValueError(f"{cfg.init}: classes/widths/top_down differ from this training "
                             "config")
        model_cfg = init_cfg  # a warm start keeps the architecture, anchors included
    elif cfg.anchors == "fit":
        model_cfg = replace(model_cfg, anchor_wh_px=fitted_anchors(train_set, model_cfg,
                                                                   cfg.n_anchors))
    torch.manual_seed(cfg.seed)
    model = build_model(model_cfg)
    if init_model is not None:
        model.load_state_dict(init_model.state_dict())
    # channels-last: a training step takes ~380 ms against ~490 ms in NCHW (batch 16,
    # 2 threads); the weights are the same numbers in another memory order
    model.backbone.channels_last = True
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(train_set) / cfg.batch_size)
    if cfg.max_steps_per_epoch:
        steps_per_epoch = min(steps_per_epoch, cfg.max_steps_per_epoch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, pct_start=0.1,
                                                total_steps=cfg.epochs * steps_per_epoch)
    start_epoch, log_rows = 0, []
    if state_path.exists():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        if state.get("config") != cfg.model_dump(mode="json"):
            raise ValueError(f"{state_path}: a training state for a different config exists; "
                             "remove it or use the same config to resume")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch = state["epoch"]
        log_rows = state["log"]
        random.setstate(state["py_rng"])
        torch.set_rng_state(state["torch_rng"])
        print(f"resuming from {state_path} after epoch {start_epoch}", file=sys.stderr)
    rng = random.Random(cfg.seed * 1000 + start_epoch)
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = list(range(len(train_set)))
        rng.shuffle(order)
        t0 = time.perf_counter()
        losses = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{cfg.epochs}",
                   disable=not progress, unit="step")
        for step in bar:
            idx = order[step * cfg.batch_size:(step + 1) * cfg.batch_size]
            images, targets = [], []
            for i in idx:
                im, t = train_set[i]
                x, b = _augment(im, t["boxes"], rng, cfg)
                images.append(x)
                targets.append({"boxes": b, "labels": torch.from_numpy(t["labels"])})
            loss_dict = model(images, targets)
            loss = loss_dict["bbox_regression"] + loss_dict["classification"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        log_rows.append({"epoch": epoch + 1, "loss": float(np.mean(losses)),
                         "lr": sched.get_last_lr()[0], "seconds": time.perf_counter() - t0})
        buf = io.BytesIO()
        torch.save({"config": cfg.model_dump(mode="json"), "model": model.state_dict(),
                    "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                    "epoch": epoch + 1, "log": log_rows, "py_rng": random.getstate(),
                    "torch_rng": torch.get_rng_state()}, buf)
        write_bytes_atomic(state_path, buf.getvalue())
        _write_log(log_path, log_rows)

    meta: dict = {
        "classes": list(model_cfg.classes), "input_hw": list(model_cfg.image_hw),
        "anchors": anchor_summary(train_set, model_cfg),
        "normalisation": {"mean": list(model_cfg.image_mean), "std": list(model_cfg.image_std),
                          "scale": "1/255, RGB"},
        "train_config": cfg.model_dump(mode="json"),
        "command": command or " ".join(sys.argv), "log": log_rows,
        "n_train_images": len(train_set), "n_val_images": len(val_set),
    }
    model.eval()
    return evaluate_and_calibrate(model, model_cfg, meta, val_set, out, cfg.calibration,
                                  cfg.threads, progress)


def train_boxes(dataset: CocoDetectionDataset) -> np.ndarray:
    """The boxes COCO evaluation counts (not ``iscrowd``), xyxy pixels."""
    b = np.array([a["bbox"] for i in range(len(dataset)) for a in dataset.annotations(i)
                  if not a.get("iscrowd")], dtype=np.float64).reshape(-1, 4)
    b[:, 2:] += b[:, :2]
    return b


def fitted_anchors(dataset: CocoDetectionDataset, model_cfg: SSDVGGConfig, n_anchors: int):
    from .anchors import fit_anchors
    from .ssd_vgg import feature_grid_hw

    t0 = time.perf_counter()
    boxes = train_boxes(dataset)
    wh = fit_anchors(boxes, feature_grid_hw(model_cfg), tuple(model_cfg.image_hw),
                     n_anchors=n_anchors)
    print(f"anchors fitted to {len(boxes)} train boxes in "
          f"{time.perf_counter() - t0:.0f} s: {[len(m) for m in wh]} per map", file=sys.stderr)
    return wh


def anchor_summary(dataset: CocoDetectionDataset, model_cfg: SSDVGGConfig) -> dict:
    """How the anchors cover the train boxes, beside torchvision's defaults."""
    from .anchors import coverage_report
    from .ssd_vgg import model_anchors

    boxes = train_boxes(dataset)
    out = {"kind": "fitted (perception.anchors.fit_anchors)" if model_cfg.anchor_wh_px
           else "torchvision scales x aspect ratios",
           "per_map": [len(m) for m in model_cfg.anchor_wh_px] if model_cfg.anchor_wh_px
           else None,
           "train_coverage": coverage_report(boxes, model_anchors(model_cfg))}
    if model_cfg.anchor_wh_px:
        default = replace(model_cfg, anchor_wh_px=None)
        out["train_coverage_torchvision"] = coverage_report(boxes, model_anchors(default))
    return out


def evaluate_and_calibrate(model, model_cfg: SSDVGGConfig, meta: dict,
                           val_set: CocoDetectionDataset, out: Path, kind: str,
                           threads: int = 2, progress: bool = False) -> dict:
    """Evaluate on val (mAP, binned), calibrate, save the checkpoint and sidecar.

    The calibration shipped is fitted on all val detections; ``ece_after`` is
    measured *held out*: fitted on the other val worlds, applied to each world
    (cross-fitting by world), so it is not the in-sample fit error.
    """
    raw = SSDVGGDetector(model=model, config=model_cfg, threads=threads, device="cpu",
                         calibrate=False)
    dets = run_detector(raw, val_set, progress=progress)
    meta["metrics"] = evaluate(raw, val_set, detections=dets)
    scores, correct = score_correct_pairs(val_set, dets)
    meta["ece_before"] = expected_calibration_error(scores, correct)
    meta.pop("calibration", None)
    meta.pop("ece_after", None)
    if kind != "none" and len(scores) >= 2:
        groups = detection_worlds(val_set, dets)
        method = f"{kind} fitted on the other val worlds, applied per world"
        if len(set(groups.tolist())) < 2:  # one val world: 2-fold by image instead
            groups = np.asarray([i % 2 for i, d in enumerate(dets) for _ in d])
            method = f"{kind}, 2-fold cross-fitted by image (one val world)"
        held_out = cross_fitted(FITTERS[kind], scores, correct, groups)
        cal = FITTERS[kind](scores, correct)
        meta["calibration"] = cal.to_dict()
        meta["ece_after"] = expected_calibration_error(held_out, correct)
        meta["ece_after_in_sample"] = expected_calibration_error(cal(scores), correct)
        meta["ece_after_method"] = method
        reliability_diagram(scores, correct, out.with_suffix(".reliability.png"),
                            title=f"ssd-vgg on val worlds ({kind}, held out per world)",
                            calibrated_scores=held_out)
    save_checkpoint(out, model, model_cfg, meta)
    sidecar = {k: meta.get(k) for k in ("classes", "input_hw", "anchors", "metrics", "command",
                                        "ece_before", "ece_after", "ece_after_in_sample",
                                        "ece_after_method", "calibration", "train_config",
                                        "recalibrated_by")}
    write_text_atomic(out.with_suffix(".json"), json.dumps(sidecar, indent=2, default=str))
    return sidecar


def detection_worlds(dataset: CocoDetectionDataset, detections) -> np.ndarray:
    """The world seed of every detection's image (for cross-fitting by world)."""
    return np.asarray([im.get("world_seed", 0) for im, dets in zip(dataset.images, detections,
                                                                   strict=True)
                       for _ in dets])


def cross_fitted(fit, scores: np.ndarray, correct: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Each group's scores calibrated by a map fitted on the other groups."""
    out = np.array(scores, dtype=np.float64)
    for g in np.unique(groups):
        m = groups == g
        if (~m).sum() >= 2:
            out[m] = fit(scores[~m], correct[~m])(scores[m])
    return out


def recalibrate(checkpoint: str | Path, data: str | Path, kind: str, command: str) -> dict:
    """Re-evaluate and re-calibrate a trained checkpoint on ``data``'s val split."""
    from .ssd_vgg import load_checkpoint

    model, model_cfg, meta = load_checkpoint(checkpoint)
    meta["recalibrated_by"] = command
    return evaluate_and_calibrate(model, model_cfg, meta, CocoDetectionDataset(data, "val"),
                                  Path(checkpoint), kind)


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("--data", required=True, help="COCO dataset folder")
    parser.add_argument("--out", default="models/ssd_vgg.pt")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--init", default=None, help="warm start from this checkpoint")
    parser.add_argument("--calibration", choices=["temperature", "isotonic", "none"],
                        default="isotonic")
    parser.add_argument("--anchors", choices=["fit", "torchvision"], default="fit",
                        help="fit: anchors in pixels fitted to the train boxes (default); "
                             "torchvision: SSD's scales x aspect ratios, relative to W and H")
    parser.add_argument("--n-anchors", type=int, default=26,
                        help="anchors per location summed over the five maps (default 26)")
    parser.add_argument("--top-down", action=argparse.BooleanOptionalAction, default=True,
                        help="FPN-style path from the stride-16 map into the stride-8 one "
                             "(default: on; --no-top-down for the detector shipped until 17 Dec)")
    parser.add_argument("--widths", type=int, nargs=5, default=[16, 24, 32, 48, 64],
                        metavar="W", help="channels of the stem, the stride-4 block, the "
                        "stride-8 map, the stride-16 block and conv6/7 (default 16 24 32 48 64)")
    parser.add_argument("--extra-width", type=int, default=64,
                        help="channels of the stride-32, 64 and 128 maps (default 64)")
    parser.add_argument("--recalibrate", action="store_true",
                        help="only re-evaluate and re-calibrate the trained --out checkpoint")
    parser.add_argument("--no-progress", action="store_true")

    def run(args) -> int:
        from vantage.configfile import validate_mapping

        if args.recalibrate:
            result = recalibrate(args.out, args.data, args.calibration,
                                 "vantage " + " ".join(sys.argv[1:]))
            print(json.dumps({k: result[k] for k in ("ece_before", "ece_after") if k in result}))
            return 0
        cfg = validate_mapping(TrainConfig, {
            "data": args.data, "out": args.out, "epochs": args.epochs,
            "batch_size": args.batch_size, "lr": args.lr, "seed": args.seed, "init": args.init,
            "calibration": args.calibration, "anchors": args.anchors,
            "n_anchors": args.n_anchors, "top_down": args.top_down, "widths": args.widths,
            "extra_width": args.extra_width}, "command line")
        result = train(cfg, progress=not args.no_progress, command="vantage " +
                       " ".join(sys.argv[1:]))
        print(json.dumps({k: result[k] for k in ("metrics", "ece_before", "ece_after")
                          if k in result}, default=str))
        return 0

    return run
