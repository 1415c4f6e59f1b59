"""``vantage train refiner``: train ``ssd-vgg``'s second stage (perception.detectors.refine).

1. The trained detector (its first stage alone, raw scores) runs over the
   training split, every ``image_step``-th image, and its ``max_boxes`` best
   detections of each image are the examples, as the refiner will meet them.
2. Each is labelled by the box it overlaps best: at IoU >= ``fg_iou`` that
   box's class, else background; a detection mostly inside an ignored
   (``iscrowd``) region and matched to nothing is left out, as COCO evaluation
   leaves it out. Those of the right label at IoU >= ``reg_iou`` learn the
   correction to that box.
3. Their crops (perception.detectors.refine.crop_boxes) are cut once and kept in memory;
   training flips them and jitters their brightness and contrast (and their
   colour, with ``colour`` > 0).
4. The detector's checkpoint is written again with the refiner in it,
   evaluated on the val split and calibrated on the refined scores
   (train_detector.evaluate_and_calibrate).

The detections and the training state are saved as the work goes
(``<out>.refiner-dets.npz``, ``<out>.refiner-state.pt``), so a killed run
resumes where it stopped.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import torch
from pydantic import Field
from torch import nn
from torchvision.models.detection._utils import BoxCoder

from perception.detectors.anchors import box_iou
from perception.detectors.refine import BOX_WEIGHTS, BoxRefiner, RefinerConfig, crop_boxes
from perception.training.coco import CocoDetectionDataset
from vantage_shared.artifacts import (
    error_line,
    file_sha256,
    load_training_state,
    write_bytes_atomic,
)
from vantage_shared.config_cli import Cli, ConfigFlags
from vantage_shared.configfile import StrictModel


class RefinerTrainConfig(StrictModel):
    """How ``train_refiner`` trains the second stage; ``vantage train refiner``
    takes its flags from these fields (:data:`REFINER_FLAGS`)."""

    detector: str = Field("models/ssd_vgg.pt", description="the trained ssd-vgg checkpoint")
    data: str = Field(description="the COCO dataset folder it was trained on: train.json, "
                                  "val.json, images/")
    out: str | None = Field(None, description="where the detector with its refiner goes "
                                              "(default: the detector's file)")
    image_step: Annotated[int, Cli(metavar="N")] = Field(
        2, ge=1, description="every N-th training image gives examples")
    epochs: int = Field(4, ge=1, le=200, description="passes over the examples")
    batch_size: int = Field(256, ge=8, le=8192, description="examples a step")
    lr: float = Field(3e-3, gt=0, le=1, description="AdamW's peak learning rate, on a "
                                                    "one-cycle schedule")
    weight_decay: float = Field(1e-4, ge=0, description="AdamW's weight decay")
    fg_iou: float = Field(0.5, gt=0, le=1, description="a detection at this IoU with a box "
                                                       "is that box's class")
    reg_iou: float = Field(0.3, gt=0, le=1, description="a detection of the right class at "
                           "this IoU with a box learns the correction to it")
    box_weight: float = Field(1.0, ge=0, description="the box loss's weight beside the class "
                                                     "loss")
    colour: Annotated[float, Cli(metavar="C")] = Field(0.0, ge=0, le=1, description=(
        "colour jitter: saturation x (1 +- C), each channel's gain x (1 +- C/2)"))
    # the architecture: RefinerConfig's defaults
    crop: int = RefinerConfig.crop
    context: float = RefinerConfig.context
    widths: tuple[int, int, int] = RefinerConfig.widths
    hidden: int = RefinerConfig.hidden
    max_boxes: int = RefinerConfig.max_boxes
    seed: int = Field(0, description="the refiner's initial weights and the example order")
    threads: int = Field(2, ge=1, le=64, description="torch threads")
    calibration: Literal["temperature", "isotonic", "none"] = Field(
        "isotonic", description="the score calibration of the refined scores")


#: the fields ``vantage train refiner`` has a flag for; the others keep the
#: recipe's values (the architecture: RefinerConfig's)
REFINER_FLAGS = ConfigFlags(RefinerTrainConfig, only=(
    "detector", "data", "out", "image_step", "epochs", "lr", "fg_iou", "colour", "seed"))


def label_examples(boxes: np.ndarray, labels: np.ndarray, truth: np.ndarray,
                   truth_labels: np.ndarray, ignore: np.ndarray, fg_iou: float,
                   reg_iou: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per detection: the class it should get (0 background, -1 left out), the
    box it should become, and whether it learns that box.

    ``boxes``/``truth``/``ignore`` are ``xyxy`` pixels; labels count from 1."""
    n = len(boxes)
    cls = np.zeros(n, np.int64)
    target = boxes.astype(np.float32).copy()
    reg = np.zeros(n, bool)
    if n == 0:
        return cls, target, reg
    b = torch.as_tensor(boxes, dtype=torch.float32)
    if len(truth):
        iou = box_iou(b, torch.as_tensor(truth, dtype=torch.float32)).numpy()
        best = iou.argmax(1)
        best_iou = iou[np.arange(n), best]
        fg = best_iou >= fg_iou
        cls[fg] = truth_labels[best[fg]]
        reg = (best_iou >= reg_iou) & (truth_labels[best] == labels)
        target[reg] = truth[best[reg]]
    else:
        fg = np.zeros(n, bool)
    if len(ignore):
        ig = torch.as_tensor(ignore, dtype=torch.float32)
        lt = torch.maximum(b[:, None, :2], ig[None, :, :2])
        rb = torch.minimum(b[:, None, 2:], ig[None, :, 2:])
        inter = (rb - lt).clamp(min=0).prod(2)
        area = (b[:, 2:] - b[:, :2]).prod(1).clamp(min=1e-6)
        inside = (inter / area[:, None]).amax(1).numpy() >= 0.5
        cls[inside & ~fg] = -1
    return cls, target, reg


def detect_split(model, model_cfg, dataset: CocoDetectionDataset, indices: list[int],
                 max_boxes: int, progress: bool) -> dict[str, np.ndarray]:
    """The first stage's best ``max_boxes`` raw detections of each image."""
    from perception.detectors.ssd_vgg import SSDVGGDetector

    det = SSDVGGDetector(model=model, config=model_cfg, device="cpu", calibrate=False)
    cls = {c: i + 1 for i, c in enumerate(det.classes)}
    n, boxes, scores, labels = [], [], [], []
    starts = range(0, len(indices), 8)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="detect train images", unit="batch")
    for s in starts:
        images = [dataset.load_image(i) for i in indices[s:s + 8]]
        for dets in det.detect_batch(images):
            dets = dets[:max_boxes]
            n.append(len(dets))
            boxes.extend(d.box_xyxy for d in dets)
            scores.extend(d.score for d in dets)
            labels.extend(cls[d.label] for d in dets)
    return {"index": np.asarray(indices, np.int64), "n": np.asarray(n, np.int64),
            "boxes": np.asarray(boxes, np.float32).reshape(-1, 4),
            "scores": np.asarray(scores, np.float32), "labels": np.asarray(labels, np.int64)}


def build_examples(dataset: CocoDetectionDataset, dets: dict, rcfg: RefinerConfig,
                   mean: torch.Tensor, std: torch.Tensor, fg_iou: float, reg_iou: float,
                   progress: bool) -> dict[str, torch.Tensor]:
    """Crops (float16, normalised) and labels of every detection in ``dets``."""
    offsets = np.concatenate([[0], np.cumsum(dets["n"])])
    crops, cls_all, target_all, reg_all = [], [], [], []
    it = range(len(dets["index"]))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="cut crops", unit="image")
    for k in it:
        lo, hi = offsets[k], offsets[k + 1]
        if hi == lo:
            continue
        i = int(dets["index"][k])
        boxes = dets["boxes"][lo:hi]
        t = dataset.target(i)
        cls, target, reg = label_examples(boxes, dets["labels"][lo:hi], t["boxes"],
                                          t["labels"], t["ignore"], fg_iou, reg_iou)
        im = torch.from_numpy(np.array(dataset.load_image(i))).permute(2, 0, 1)[None] / 255.0
        im = (im - mean) / std
        crops.append(crop_boxes(im, [torch.from_numpy(boxes)], rcfg).half())
        cls_all.append(cls)
        target_all.append(target)
        reg_all.append(reg)
    return {"crops": torch.cat(crops), "boxes": torch.from_numpy(dets["boxes"]),
            "scores": torch.from_numpy(dets["scores"]),
            "labels": torch.from_numpy(dets["labels"]),
            "cls": torch.from_numpy(np.concatenate(cls_all)),
            "target": torch.from_numpy(np.concatenate(target_all)),
            "reg": torch.from_numpy(np.concatenate(reg_all))}


def refiner_losses(refiner: BoxRefiner, crops, boxes, scores, labels, cls, target, reg,
                   coder: BoxCoder) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy of the class (left-out examples excluded) and smooth-L1
    of the box deltas of the examples that learn a box (Fast R-CNN's)."""
    logits, deltas = refiner(crops, boxes, scores, labels)
    cls_loss = nn.functional.cross_entropy(logits, cls, ignore_index=-1)
    if reg.any():
        want = coder.encode_single(target[reg], boxes[reg])
        box_loss = nn.functional.smooth_l1_loss(deltas[reg], want, beta=1 / 9)
    else:
        box_loss = deltas.sum() * 0.0
    return cls_loss, box_loss


def colour_jitter(crops: torch.Tensor, gen: torch.Generator, colour: float,
                  mean: tuple[float, float, float] | None,
                  std: tuple[float, float, float] | None) -> torch.Tensor:
    """Each crop's saturation scaled by ``1 +- colour`` and each channel's gain
    by ``1 +- colour / 2``, in pixel values (the crops are normalised by
    ``mean`` and ``std``); ``colour`` 0 leaves them as they are."""
    if colour <= 0:
        return crops
    if mean is None or std is None:
        raise ValueError("colour jitter needs the crops' normalisation (mean, std)")
    k = len(crops)
    m = torch.tensor(mean).view(1, 3, 1, 1)
    sd = torch.tensor(std).view(1, 3, 1, 1)
    rgb = crops * sd + m
    grey = (rgb * torch.tensor((0.299, 0.587, 0.114)).view(1, 3, 1, 1)).sum(1, True)
    sat = 1.0 + colour * (2 * torch.rand(k, 1, 1, 1, generator=gen) - 1)
    gain = 1.0 + colour * (torch.rand(k, 3, 1, 1, generator=gen) - 0.5)
    return ((grey + sat * (rgb - grey)) * gain - m) / sd


def augment(crops: torch.Tensor, target: torch.Tensor, boxes: torch.Tensor,
            gen: torch.Generator, colour: float = 0.0,
            mean: tuple[float, float, float] | None = None,
            std: tuple[float, float, float] | None = None,
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Horizontal flips (a region is centred on its box, so the box stays and
    its target mirrors about the box's centre), colour jitter
    (:func:`colour_jitter`; ``colour`` > 0 needs the crops' ``mean`` and
    ``std``) and brightness/contrast jitter."""
    k = len(crops)
    crops = colour_jitter(crops, gen, colour, mean, std)
    flip = torch.rand(k, generator=gen) < 0.5
    crops = torch.where(flip[:, None, None, None], crops.flip(3), crops)
    cx = (boxes[:, 0] + boxes[:, 2])[:, None]
    mirrored = torch.stack([cx[:, 0] - target[:, 2], target[:, 1],
                            cx[:, 0] - target[:, 0], target[:, 3]], 1)
    target = torch.where(flip[:, None], mirrored, target)
    gain = 1.0 + 0.4 * (torch.rand(k, 1, 1, 1, generator=gen) - 0.5)
    bias = 0.4 * (torch.rand(k, 1, 1, 1, generator=gen) - 0.5)
    return crops * gain + bias, target


def train_refiner(cfg: RefinerTrainConfig, progress: bool = True,
                  command: str | None = None) -> dict:
    from perception.detectors.ssd_vgg import load_detector

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out or cfg.detector)
    model, model_cfg, meta, _ = load_detector(cfg.detector)
    rcfg = RefinerConfig(classes=tuple(model_cfg.classes), crop=cfg.crop, context=cfg.context,
                         widths=tuple(cfg.widths), hidden=cfg.hidden, max_boxes=cfg.max_boxes)
    train_set = CocoDetectionDataset(cfg.data, "train")
    val_set = CocoDetectionDataset(cfg.data, "val")
    t_start = time.perf_counter()

    dets_path = out.with_suffix(".refiner-dets.npz")
    indices = list(range(0, len(train_set), cfg.image_step))
    detector_sha = file_sha256(cfg.detector)
    dets = None
    if dets_path.exists():
        try:
            with np.load(dets_path) as f:
                dets = {k: f[k] for k in f.files}
        except Exception as err:  # a cache: a damaged one is made again, never trusted
            print(f"{dets_path}: unreadable ({type(err).__name__}: {error_line(err)}); "
                  "detecting again", file=sys.stderr)
        if dets is not None and (dets.get("index") is None
                                 or dets["index"].tolist() != indices
                                 or "detector_sha256" not in dets
                                 or str(dets["detector_sha256"]) != detector_sha):
            dets = None  # another detector, image step or dataset: detect again
    if dets is None:
        dets = detect_split(model, model_cfg, train_set, indices, cfg.max_boxes, progress)
        buf = io.BytesIO()
        np.savez(buf, detector_sha256=np.array(detector_sha), **dets)
        write_bytes_atomic(dets_path, buf.getvalue())
    mean = torch.tensor(model_cfg.image_mean).view(1, 3, 1, 1)
    std = torch.tensor(model_cfg.image_std).view(1, 3, 1, 1)
    ex = build_examples(train_set, dets, rcfg, mean, std, cfg.fg_iou, cfg.reg_iou, progress)

    torch.manual_seed(cfg.seed)
    refiner = BoxRefiner(rcfg)
    opt = torch.optim.AdamW(refiner.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(ex["cls"])
    steps = math.ceil(n / cfg.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps * cfg.epochs,
                                                pct_start=0.1)
    state_path = out.with_suffix(".refiner-state.pt")
    # what the state was trained for: a run of another recipe starts afresh
    key = json.dumps({**cfg.model_dump(exclude={"threads", "out"}), "detector": detector_sha},
                     sort_keys=True, default=str)
    log, epoch0 = [], 0
    st = load_training_state(state_path) if state_path.exists() else None
    if st is not None and st.get("key") != key:
        print(f"{state_path}: made for another recipe or detector; training afresh",
              file=sys.stderr)
        st = None
    if st is not None:
        refiner.load_state_dict(st["refiner"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        epoch0, log = int(st["epoch"]), list(st["log"])
    coder = BoxCoder(BOX_WEIGHTS)
    gen = torch.Generator().manual_seed(cfg.seed)
    for epoch in range(epoch0, cfg.epochs):
        gen.manual_seed(cfg.seed * 1000 + epoch)
        order = torch.randperm(n, generator=gen)
        refiner.train()
        t0, sums = time.perf_counter(), np.zeros(2)
        it = range(steps)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"refiner epoch {epoch + 1}/{cfg.epochs}", unit="step")
        for s in it:
            b = order[s * cfg.batch_size:(s + 1) * cfg.batch_size]
            crops, target = augment(ex["crops"][b].float(), ex["target"][b], ex["boxes"][b],
                                    gen, cfg.colour, model_cfg.image_mean, model_cfg.image_std)
            cls_loss, box_loss = refiner_losses(
                refiner, crops.contiguous(memory_format=torch.channels_last), ex["boxes"][b],
                ex["scores"][b], ex["labels"][b], ex["cls"][b], target, ex["reg"][b], coder)
            loss = cls_loss + cfg.box_weight * box_loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            sums += (cls_loss.item(), box_loss.item())
        log.append({"epoch": epoch + 1, "cls_loss": float(sums[0] / steps),
                    "box_loss": float(sums[1] / steps),
                    "wall_s": round(time.perf_counter() - t0, 1)})
        buf = io.BytesIO()
        torch.save({"refiner": refiner.state_dict(), "opt": opt.state_dict(),
                    "sched": sched.state_dict(), "epoch": epoch + 1, "log": log, "key": key},
                   buf)
        write_bytes_atomic(state_path, buf.getvalue())
        print(json.dumps(log[-1]), file=sys.stderr)

    from perception.training.train_detector import evaluate_and_calibrate

    refiner.eval()
    # what the first stage alone was measured and calibrated at (kept from the
    # first refiner where this checkpoint had one already)
    before = meta.get("refiner") or {}
    first = {k: before.get(f"first_stage_{k}", meta.get(k))
             for k in ("metrics", "calibration", "ece_before", "ece_after")}
    meta["refiner"] = {
        "command": command, "train_config": cfg.model_dump(), "log": log,
        "examples": int(n), "examples_by_class": {
            name: int((ex["cls"] == k).sum()) for k, name in
            enumerate(("background", *model_cfg.classes))} | {
            "left_out": int((ex["cls"] == -1).sum())},
        "train_s": round(time.perf_counter() - t_start, 1),
        **{f"first_stage_{k}": v for k, v in first.items()},
    }
    result = evaluate_and_calibrate(model, model_cfg, meta, val_set, out, cfg.calibration,
                                    threads=cfg.threads, progress=progress, refiner=refiner)
    dets_path.unlink(missing_ok=True)
    state_path.unlink(missing_ok=True)
    return result


def setup(parser: argparse.ArgumentParser):
    REFINER_FLAGS.add_to(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")

    def run(args) -> int:
        cfg = REFINER_FLAGS.build(args)
        result = train_refiner(cfg, progress=not args.no_progress,
                               command="vantage " + " ".join(sys.argv[1:]))
        print(json.dumps({k: result[k] for k in ("metrics", "ece_before", "ece_after")
                          if k in result}, default=str))
        return 0

    return run
