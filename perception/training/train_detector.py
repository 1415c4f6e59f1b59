"""``vantage train detector``: train ``ssd-vgg`` on a COCO dataset folder.

torchvision's SSD losses (box matching, hard-negative mining 3:1, smooth-L1 +
cross-entropy; ``ssd_losses``), with each box's k best anchors matched as well
(``match_anchors``; k=1 is SSD's own rule), photometric augmentation and
horizontal flips of the whole batch at once, Adam with a one-cycle schedule.
Training images are decoded once and kept in memory (``TrainImages``). After
every epoch the full training state is written atomically (``<out>.state.pt``:
model, optimiser, epoch, RNG), so a killed run resumes where it stopped; at the
end the model is evaluated on the val split (COCO mAP, binned), calibrated on
it (temperature or isotonic, ECE before and after, reliability diagram), and
saved as a small fp16 checkpoint whose metadata names the classes, input size,
normalisation, metrics, calibration and the command that made it. A CSV log has
one row per epoch.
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
from typing import Annotated, Literal

import numpy as np
import torch
from pydantic import Field, PositiveInt
from torch import nn

from perception.detectors.calibration import (
    FITTERS,
    expected_calibration_error,
    reliability_diagram,
)
from perception.detectors.registry import Detection
from perception.detectors.ssd_vgg import SSDVGGConfig, SSDVGGDetector, build_model, save_checkpoint
from perception.training.coco import CocoDetectionDataset
from perception.training.detector_metrics import (
    detector_plots,
    evaluate,
    run_detector,
    score_correct_pairs,
)
from vantage_shared.artifacts import load_training_state, write_bytes_atomic, write_text_atomic
from vantage_shared.config_cli import Cli, ConfigFlags
from vantage_shared.configfile import StrictModel

# match_anchors: the lowest IoU at which a box's k best anchors are positives
MATCH_FLOOR_IOU = 0.2
# ignored_anchors: an anchor holding this share of an ignored region is neutral
IGNORE_COVER = 0.5
# zoom_batch: a box cut by the crop stays a box while this share of it is inside;
# a smaller remnant becomes an ignored region
ZOOM_KEEP = 0.5


class TrainConfig(StrictModel):
    """How ``train`` trains ``ssd-vgg``; the defaults are the shipped detector's
    recipe (models/README.md). ``vantage train detector`` takes its flags from
    these fields (:class:`~vantage_shared.config_cli.ConfigFlags`)."""

    data: str = Field(description="the COCO dataset folder (vantage data detection): "
                                  "train.json, val.json, images/")
    out: str = Field("models/ssd_vgg.pt", description="the checkpoint to write; its sidecar "
                     ".json, .log.csv and plots go beside it")
    epochs: int = Field(3, ge=1, le=1000, description="passes over the train split, one "
                        "one-cycle schedule across them")
    batch_size: int = Field(16, ge=1, le=256, description="images a step")
    lr: float = Field(2e-3, gt=0, le=1, description="Adam's peak learning rate, on a "
                                                    "one-cycle schedule")
    weight_decay: float = Field(1e-4, ge=0, description="Adam's weight decay")
    seed: int = Field(0, description="seeds the weights, the image order and the augmentation")
    widths: Annotated[tuple[PositiveInt, PositiveInt, PositiveInt, PositiveInt, PositiveInt],
                      Cli(metavar="W")] = Field(
        (16, 32, 48, 64, 96), description="channels of the stem, the stride-4 block, the "
        "stride-8 map, the stride-16 block and conv6/7")
    extra_width: int = Field(96, ge=2, multiple_of=2, description=(
        "channels of the stride-32, 64 and 128 maps, their 1x1 convs taking half"))
    top_down: bool = Field(True, description="an FPN-style path from the stride-16 map into "
                                             "the stride-8 one")
    fine_width: Annotated[int, Cli(metavar="C")] = Field(0, ge=0, le=128, description=(
        "channels of a stride-4 feature map (FPN's P2: the stem's features plus the "
        "stride-8 map's) for the smallest anchors, 0 for none; with init, a five-map "
        "checkpoint grows it, n_anchors then counting the kept anchors too"))
    flip: bool = Field(True, description="horizontal flips, each image with probability 0.5")
    photometric: float = Field(0.3, ge=0, le=1, description="jitter strength: brightness, "
                               "contrast and saturation factors uniform in 1 +- this")
    calibration: Literal["temperature", "isotonic", "none"] = Field(
        "isotonic", description="the score calibration, fitted on the val split's "
        "detections; its ECE is scored held out, world by world")
    threads: int = Field(2, ge=1, le=64, description="torch threads")
    max_steps_per_epoch: int | None = Field(None, ge=1, description="cut each epoch short "
                                            "(None: every image)")
    init: str | None = Field(None, description="warm start from this ssd-vgg checkpoint")
    anchors: Literal["fit", "torchvision"] = Field(
        "fit", description="fit: anchors in pixels fitted to the train boxes "
                           "(perception.detectors.anchors); torchvision: SSD's scales x "
                           "aspect ratios, relative to W and H")
    n_anchors: int = Field(26, ge=5, le=64, description="anchors per image location, summed "
                                                        "over the maps")
    match_topk: Annotated[int, Cli(metavar="K")] = Field(4, ge=1, le=64, description=(
        f"each box's K best anchors are positives too where their IoU reaches "
        f"{MATCH_FLOOR_IOU} (match_anchors); 1 is SSD's own matching"))
    crowd: Literal["ignore", "positive"] = Field("ignore", description=(
        "the dataset's ignored (iscrowd) boxes, targets under min_box_px or mostly hidden: "
        "ignore leaves their anchors out of both positives and background "
        "(ignored_anchors); positive trains them as objects"))
    zoom: Annotated[float, Cli(metavar="P")] = Field(0.0, ge=0, le=1, description=(
        "zoom into a random crop of the frame with probability P (SSD's random-crop "
        "augmentation at the frame's aspect ratio; zoom_batch): more large targets"))
    zoom_min_scale: Annotated[float, Cli(metavar="S")] = Field(0.5, ge=0.1, le=1, description=(
        "the smallest zoom crop, as a share of the frame's width and height: 0.5 makes "
        "targets up to 2x larger"))
    cls_loss: Literal["mining", "focal"] = Field("mining", description=(
        "the classification loss (ssd_losses). mining: SSD's cross-entropy of the "
        "positives and the 3:1 hardest negatives; focal: RetinaNet's focal loss over every "
        "anchor (softmax: each anchor's cross-entropy times (1 - p_true)^focal_gamma), the "
        "heads starting at 1 % objects"))
    focal_gamma: float = Field(2.0, ge=0, le=5, description="the focal loss's exponent")
    near_weight: Annotated[float, Cli(metavar="W")] = Field(1.0, ge=1, le=100, description=(
        "draw images that show a target within near_m metres W times as often as the "
        "others, with replacement (near_order); 1 draws each image once an epoch"))
    near_m: Annotated[float, Cli(metavar="M")] = Field(30.0, gt=0, description=(
        "the distance, m, that near_weight counts as near: issue 5's accuracy range"))
    diou_weight: Annotated[float, Cli(metavar="W")] = Field(0.0, ge=0, le=20, description=(
        "add W times the distance-IoU loss of the decoded positive boxes to the smooth-L1 "
        "box loss (ssd_losses); 0 is SSD's box loss alone"))


#: the fields ``vantage train detector`` has no flag for: what the recipe fixes
#: (weight decay, flips, jitter), the run's threads and a test's short epochs
TRAIN_FLAGS = ConfigFlags(TrainConfig, exclude=("weight_decay", "flip", "photometric",
                                                "threads", "max_steps_per_epoch"))


def available_memory_mb() -> float | None:
    """The memory the kernel says a new allocation can have without swapping
    (``MemAvailable`` of ``/proc/meminfo``); None where that is not known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


class TrainImages:
    """The training split as the loop takes it: each image decoded once, at the
    model's input size (another size is resized, its boxes scaled), and kept in
    memory as uint8 while the cache holds less than ``cache_mb`` (5,600 camera
    frames are 1.7 GB); past that, images are decoded on every visit. Decoding a
    batch's 16 PNGs costs ~100 ms of a ~1 s step on 2 threads.

    The cache never takes more than ``MEMORY_SHARE`` of the memory available
    when it is made: asked for more, it holds less and says so, rather than
    growing into the out-of-memory killer an epoch later."""

    MEMORY_SHARE = 0.7

    def __init__(self, dataset: CocoDetectionDataset, image_hw: tuple[int, int],
                 cache_mb: float = 4096, available_mb: float | None = None):
        self.dataset = dataset
        self.hw = tuple(image_hw)
        self.targets = [dataset.target(i) for i in range(len(dataset))]
        h, w = self.hw
        frame_mb = h * w * 3 / 2**20
        wanted = min(len(dataset), int(cache_mb // frame_mb))
        free = available_memory_mb() if available_mb is None else available_mb
        if free is not None and wanted * frame_mb > self.MEMORY_SHARE * free:
            fits = int(self.MEMORY_SHARE * free // frame_mb)
            print(f"--cache-mb {cache_mb:g}: {wanted * frame_mb:,.0f} MB of decoded images "
                  f"asked for, {free:,.0f} MB of memory available; caching "
                  f"{fits * frame_mb:,.0f} MB ({fits} of {len(dataset)} images), the rest "
                  "decoded on every visit", file=sys.stderr)
            wanted = fits
        self._capacity = wanted
        self._cache = np.empty((self._capacity, h, w, 3), dtype=np.uint8)
        self._cached = np.zeros(self._capacity, dtype=bool)

    def image(self, index: int) -> np.ndarray:
        if index < self._capacity and self._cached[index]:
            return self._cache[index]
        im = self.dataset.load_image(index)
        if im.shape[:2] != self.hw:
            import cv2

            im = cv2.resize(im, (self.hw[1], self.hw[0]), interpolation=cv2.INTER_AREA)
        if index < self._capacity:
            self._cache[index] = im
            self._cached[index] = True
        return im

    def boxes(self, index: int, key: str = "boxes") -> np.ndarray:
        """The image's boxes (``key="ignore"``: its ignored regions) at the
        model's input size."""
        b = self.targets[index][key]
        im = self.dataset.images[index]
        sy, sx = self.hw[0] / im["height"], self.hw[1] / im["width"]
        return b if (sx, sy) == (1.0, 1.0) else b * np.array([sx, sy, sx, sy], np.float32)


def augment_batch(images: np.ndarray, boxes: list[np.ndarray], rng: random.Random,
                  cfg: TrainConfig, mean: torch.Tensor, std: torch.Tensor):
    """Flips and photometric jitter of a batch, then the model's normalisation.

    ``images`` is uint8 ``[B, H, W, 3]``; the result is float ``[B, 3, H, W]`` in
    channels-last memory (what the backbone runs in, so no copy is made) and each
    image's boxes as a tensor, flipped with it. Per image, in this order: a flip
    with probability 0.5, then brightness gain, contrast and saturation factors,
    each uniform in ``1 ± photometric`` (contrast about the image's mean,
    saturation about each pixel's grey), clamped to [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(images)).float()  # 0–255 until the jitter
    n, _, w = x.shape[:3]
    flip = torch.zeros(n, dtype=torch.bool)
    gain, contrast, sat = torch.ones(n), torch.ones(n), torch.ones(n)
    s = cfg.photometric
    out_boxes = []
    for k in range(n):
        b = torch.from_numpy(np.array(boxes[k], dtype=np.float32).reshape(-1, 4))
        if cfg.flip and rng.random() < 0.5:
            flip[k] = True
            b = torch.stack([w - b[:, 2], b[:, 1], w - b[:, 0], b[:, 3]], dim=1)
        if s > 0:
            gain[k] = 1.0 + rng.uniform(-s, s)
            contrast[k] = 1.0 + rng.uniform(-s, s)
            sat[k] = 1.0 + rng.uniform(-s, s)
        out_boxes.append(b)
    if flip.any():
        x[flip] = x[flip].flip(2)
    if s > 0:
        # contrast c about the mean m, then saturation t about the grey y, then
        # gain g: g·(t·(c·(x − m) + m − y') + y') with y' = c·(y − m) + m, which
        # is g·(t·c·x + (c − t·c)·y + (1 − c)·m), and /255: one pass over the batch
        gray = x @ torch.full((3, 1), 1.0 / 3.0)  # a matmul: half a mean's time here
        m = gray.mean(dim=(1, 2, 3), keepdim=True)
        c, t, g = (v.view(n, 1, 1, 1) for v in (contrast, sat, gain))
        k = g / 255.0
        x.mul_(k * t * c).add_(gray.mul_(k * (c - t * c))).add_(k * (1 - c) * m)
        x.clamp_(0.0, 1.0)
    else:
        x.div_(255.0)
    x.sub_(mean).div_(std)
    return x.permute(0, 3, 1, 2), out_boxes


def zoom_batch(images: np.ndarray, boxes: list[np.ndarray], rng: random.Random,
               cfg: TrainConfig) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """SSD's zoom-in ("random crop") augmentation, at the frame's aspect ratio.

    With probability ``cfg.zoom`` an image becomes a crop of ``s·H × s·W`` pixels
    (``s`` uniform in ``[cfg.zoom_min_scale, 1]``, the corner uniform over the
    frame) resized back to ``H × W`` (bilinear), so its targets are ``1/s``
    times larger (persons 28 px tall or more, most of them within 15 m, are 6 %
    of the training persons). ``images`` (uint8 ``[B, H, W, 3]``) is changed in
    place and returned, with each image's boxes mapped into its crop (clipped
    to it) and each box's share of area left inside the crop (1 where the image
    was not zoomed, 0 for a box outside it). With ``cfg.zoom == 0`` no random
    number is drawn."""
    import cv2

    inside = [np.ones(len(b), dtype=np.float32) for b in boxes]
    if cfg.zoom <= 0:
        return images, boxes, inside
    _, h, w = images.shape[:3]
    out_boxes = list(boxes)
    for k in range(len(images)):
        if rng.random() >= cfg.zoom:
            continue
        s = rng.uniform(cfg.zoom_min_scale, 1.0)
        ch, cw = max(1, round(s * h)), max(1, round(s * w))
        y0, x0 = rng.randint(0, h - ch), rng.randint(0, w - cw)
        images[k] = cv2.resize(images[k, y0:y0 + ch, x0:x0 + cw], (w, h),
                               interpolation=cv2.INTER_LINEAR)
        b = np.asarray(boxes[k], dtype=np.float32).reshape(-1, 4)
        lo = np.array([x0, y0, x0, y0], dtype=np.float32)
        clipped = np.clip(b, lo, lo + np.array([cw, ch, cw, ch], dtype=np.float32))
        area = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).clip(min=1e-6)
        kept = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
        inside[k] = (kept / area).clip(0, 1).astype(np.float32)
        out_boxes[k] = (clipped - lo) * np.array([w / cw, h / ch, w / cw, h / ch], np.float32)
    return images, out_boxes, inside


def near_images(dataset: CocoDetectionDataset, near_m: float) -> np.ndarray:
    """bool[N]: which images show a target (not an ignored region) within
    ``near_m`` metres of the camera, by the annotations' ``distance_m``."""
    return np.array([any(not a.get("iscrowd") and a.get("distance_m", math.inf) <= near_m
                         for a in dataset.annotations(i)) for i in range(len(dataset))],
                    dtype=bool)


def near_order(near: np.ndarray, weight: float, rng: random.Random) -> list[int]:
    """An epoch's image order, as many draws as images, where a near image
    (``near[i]``) is ``weight`` times as likely as another: drawn with
    replacement, so an epoch sees some near images twice and skips some far
    ones. ``weight`` 1 is a plain shuffle of every image, the same order
    ``rng.shuffle`` gives."""
    order = list(range(len(near)))
    if weight == 1:
        rng.shuffle(order)
        return order
    w = np.where(near, weight, 1.0)
    return rng.choices(order, weights=w.tolist(), k=len(order))


def match_anchors(iou: torch.Tensor, topk: int = 1, threshold: float = 0.5,
                  floor: float = MATCH_FLOOR_IOU) -> torch.Tensor:
    """Each anchor's box index, or -1 for background, from ``iou[boxes, anchors]``.

    ``topk=1`` is torchvision's ``SSDMatcher``: an anchor belongs to the box it
    overlaps most if that IoU is at least ``threshold``, and each box also takes
    its single best anchor. With ``topk=k`` each box's ``k`` best anchors are
    positives too where their IoU reaches ``floor``, each going to the box it
    overlaps most. A person 6 px wide and 15 px tall sits between the stride-8
    grid's anchors: on the randomised training set 55 % of persons 12–20 px tall
    have no anchor at IoU 0.5, so with ``topk=1`` one anchor, the forced one,
    learns each of them."""
    vals, best_box = iou.max(dim=0)
    matched = torch.where(vals >= threshold, best_box, torch.full_like(best_box, -1))
    if topk > 1:
        top_v, top_i = iou.topk(min(topk, iou.size(1)), dim=1)
        extra = top_i[top_v >= floor]
        matched[extra] = best_box[extra]
    best_anchor = iou.max(dim=1).indices
    matched[best_anchor] = torch.arange(iou.size(0), dtype=matched.dtype, device=iou.device)
    return matched


def ignored_anchors(ignore: torch.Tensor, anchors: torch.Tensor,
                    cover: float = IGNORE_COVER) -> torch.Tensor:
    """``bool[A]``: anchors that hold at least ``cover`` of an ignored region's
    area (an ``iscrowd`` box: a target under ``min_box_px`` or mostly hidden).
    They are left out of the classification loss unless matched to a box, so
    a speck of a far person is learnt neither as a person nor as background."""
    from perception.detectors.anchors import box_intersection

    if ignore.numel() == 0:
        return torch.zeros(anchors.size(0), dtype=torch.bool, device=anchors.device)
    area = ((ignore[:, 2] - ignore[:, 0]) * (ignore[:, 3] - ignore[:, 1])).clamp(min=1e-6)
    return (box_intersection(ignore, anchors) >= cover * area[:, None]).any(0)


def ssd_losses(model, x: torch.Tensor, targets: list[dict], match_topk: int = 1,
               cls_loss: str = "mining", focal_gamma: float = 2.0,
               diou_weight: float = 0.0) -> dict[str, torch.Tensor]:
    """torchvision ``SSD``'s training losses for a batch already at the input size
    and normalised (``augment_batch``): the same anchors, box coding, smooth-L1
    and cross-entropy, and 3:1 hard-negative mining, so with ``match_topk=1``
    (``match_anchors``, SSD's own matching) the same numbers as
    ``model(images, targets)``. A target's optional ``ignore`` boxes
    (``ignored_anchors``) take their anchors out of the background: those are
    neither positives nor hard negatives.
    Three things are done faster: the transform's per-image normalise-and-copy
    is skipped, the IoU with every anchor is ``perception.detectors.anchors.box_iou``
    (torchvision's numbers, ~4× faster), and the hardest negatives are summed
    from one ``topk`` instead of torchvision's two sorts of every anchor.

    ``cls_loss="focal"`` replaces the mining with the focal loss of RetinaNet
    (Lin et al. 2017) on the softmax: every anchor that is not neutral adds its
    cross-entropy times ``(1 - p)^focal_gamma``, ``p`` the probability it gives
    its true class (background included), so the many easy negatives weigh
    almost nothing and no anchor is dropped; both losses are divided by the
    number of positives.

    ``diou_weight > 0`` adds that many times the distance-IoU loss (Zheng et al.
    2020; ``torchvision.ops.distance_box_iou_loss``) of each positive's decoded
    box against its target box to the box loss: 1 - IoU plus the squared
    distance of the centres over the enclosing box's squared diagonal. The
    smooth-L1 of the codes weighs each coordinate apart; this weighs the overlap
    that evaluation counts, which for a person 6 px wide turns on a pixel."""
    from torchvision.models.detection.image_list import ImageList
    from torchvision.ops import distance_box_iou_loss

    from perception.detectors.anchors import box_iou

    if cls_loss not in ("mining", "focal"):
        raise ValueError(f"cls_loss {cls_loss!r}: 'mining' or 'focal'")
    features = list(model.backbone(x).values())
    head = model.head(features)
    hw = (int(x.shape[-2]), int(x.shape[-1]))
    anchors = model.anchor_generator(ImageList(x, [hw] * len(x)), features)
    bbox_loss, cls_targets, neutral, num_foreground = [], [], [], 0
    for t, reg, a in zip(targets, head["bbox_regression"], anchors, strict=True):
        if t["boxes"].numel() == 0:
            matched = torch.full((a.size(0),), -1, dtype=torch.int64, device=a.device)
        else:
            matched = match_anchors(box_iou(t["boxes"], a), match_topk)
        fg = torch.where(matched >= 0)[0]
        gt_idx = matched[fg]
        num_foreground += gt_idx.numel()
        target_reg = model.box_coder.encode_single(t["boxes"][gt_idx], a[fg])
        box_sum = nn.functional.smooth_l1_loss(reg[fg], target_reg, reduction="sum")
        if diou_weight > 0 and gt_idx.numel():
            decoded = model.box_coder.decode_single(reg[fg], a[fg])
            box_sum = box_sum + diou_weight * distance_box_iou_loss(
                decoded, t["boxes"][gt_idx], reduction="sum")
        bbox_loss.append(box_sum)
        cls_t = torch.zeros(a.size(0), dtype=torch.int64, device=a.device)
        cls_t[fg] = t["labels"][gt_idx]
        cls_targets.append(cls_t)
        ign = t.get("ignore")
        neutral.append(ignored_anchors(ign, a) & (matched < 0) if ign is not None
                       else torch.zeros_like(cls_t, dtype=torch.bool))
    cls_targets = torch.stack(cls_targets)
    logits = head["cls_logits"]
    ce = nn.functional.cross_entropy(logits.reshape(-1, logits.size(-1)),
                                     cls_targets.view(-1),
                                     reduction="none").view(cls_targets.shape)
    n = max(1, num_foreground)
    box = torch.stack(bbox_loss).sum() / n
    if cls_loss == "focal":
        weight = (1.0 - torch.exp(-ce)).pow(focal_gamma)  # exp(-ce): the true class's p
        return {"bbox_regression": box,
                "classification": (weight * ce).masked_fill(torch.stack(neutral), 0).sum() / n}
    foreground = cls_targets > 0
    num_negative = model.neg_to_pos_ratio * foreground.sum(1, keepdim=True)
    negative_loss = ce.masked_fill(foreground | torch.stack(neutral), -math.inf)
    k = min(int(num_negative.max()), negative_loss.size(1))
    hardest = negative_loss.topk(k, dim=1).values
    keep = (torch.arange(k, device=x.device) < num_negative) & torch.isfinite(hardest)
    return {"bbox_regression": box,
            "classification": (ce[foreground].sum() + hardest[keep].sum()) / n}


def background_prior(model, foreground_p: float = 0.01) -> None:
    """Start every anchor at ``foreground_p`` for the objects (RetinaNet's prior):
    the background logit's bias of each classification conv is set so that the
    softmax gives background ``1 - foreground_p`` while the other logits are near
    0. Without it the focal loss of thousands of unsure negatives swamps the
    first steps."""
    head = model.head.classification_head
    k = head.num_columns
    with torch.no_grad():
        for conv in head.module_list:
            conv.bias.view(-1, k)[:, 0] = math.log((k - 1) * (1 - foreground_p) / foreground_p)


def crowd_target(boxes: torch.Tensor, n_kept: int, target: dict, crowd: str,
                 inside: np.ndarray | None = None) -> dict:
    """A training target from an image's augmented boxes (its kept boxes, then
    its ignored regions): ``crowd="ignore"`` keeps the regions apart as
    ``ignore``, ``"positive"`` trains them as boxes of their class.

    ``inside`` (``zoom_batch``): each row's share left in a zoom-in crop. A box
    with less than ``ZOOM_KEEP`` of itself inside becomes an ignored region (a
    cut-off part is neither an object nor background), and rows wholly outside
    are dropped."""
    labels = np.concatenate([target["labels"], target["ignore_labels"]]).astype(np.int64)
    is_box = np.arange(len(labels)) < n_kept
    if crowd == "positive":
        is_box[:] = True
    if inside is None:
        inside = np.ones(len(labels), dtype=np.float32)
    box_rows = torch.from_numpy(np.flatnonzero(is_box & (inside >= ZOOM_KEEP)))
    ignore_rows = torch.from_numpy(np.flatnonzero((~is_box | (inside < ZOOM_KEEP)) & (inside > 0)))
    out = {"boxes": boxes[box_rows], "labels": torch.from_numpy(labels)[box_rows]}
    if crowd == "ignore" or len(ignore_rows):
        out["ignore"] = boxes[ignore_rows]
    return out


def _write_log(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def train(cfg: TrainConfig, progress: bool = True, command: str | None = None,
          cache_mb: float = 4096) -> dict:
    """Train (resuming if a state file exists), evaluate, calibrate, save.

    ``cache_mb``: decoded training images kept in memory (``TrainImages``); it
    changes the speed, not the result."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    state_path = out.with_suffix(".state.pt")
    log_path = out.with_suffix(".log.csv")
    train_set = CocoDetectionDataset(cfg.data, "train")
    val_set = CocoDetectionDataset(cfg.data, "val")
    model_cfg = SSDVGGConfig(classes=train_set.classes, widths=tuple(cfg.widths),
                             extra_width=cfg.extra_width, top_down=cfg.top_down,
                             fine_width=cfg.fine_width)
    init_model = None
    grow = False
    if cfg.init:
        from perception.detectors.ssd_vgg import load_checkpoint

        init_model, init_cfg, _ = load_checkpoint(cfg.init)
        grow = init_cfg.fine_width == 0 and cfg.fine_width > 0
        if (init_cfg.classes, init_cfg.widths, init_cfg.top_down) != (
                model_cfg.classes, model_cfg.widths, model_cfg.top_down) or (
                init_cfg.fine_width != cfg.fine_width and not grow):
            raise ValueError(f"{cfg.init}: classes/widths/top_down/fine_width differ from this "
                             "training config")
        # a warm start keeps the architecture, anchors included; growing a
        # stride-4 map fits its anchors beside the kept ones
        model_cfg = init_cfg
        if grow:
            if init_cfg.anchor_wh_px is None:
                raise ValueError(f"{cfg.init}: growing a stride-4 map needs pixel anchors")
            kept = sum(len(m) for m in init_cfg.anchor_wh_px)
            if cfg.n_anchors <= kept:
                raise ValueError(f"--n-anchors {cfg.n_anchors}: {cfg.init} has {kept} "
                                 "anchors already; the stride-4 map needs more")
            model_cfg = replace(init_cfg, fine_width=cfg.fine_width)
            model_cfg = replace(model_cfg, anchor_wh_px=fitted_anchors(
                train_set, model_cfg, cfg.n_anchors, keep=(*init_cfg.anchor_wh_px, ())))
    elif cfg.anchors == "fit":
        model_cfg = replace(model_cfg, anchor_wh_px=fitted_anchors(train_set, model_cfg,
                                                                   cfg.n_anchors))
    torch.manual_seed(cfg.seed)
    model = build_model(model_cfg)
    if init_model is not None:
        missing, unexpected = model.load_state_dict(init_model.state_dict(), strict=not grow)
        new = [k for k in missing if "fine_" not in k and not k.startswith(
            ("head.classification_head.module_list.5.", "head.regression_head.module_list.5."))]
        if new or unexpected:  # growing adds the stride-4 map and its heads, nothing else
            raise ValueError(f"{cfg.init}: grown model differs beyond the stride-4 map "
                             f"({(new + unexpected)[:3]})")
    elif cfg.cls_loss == "focal":
        background_prior(model)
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
        state = load_training_state(state_path)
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
    images = TrainImages(train_set, model_cfg.image_hw, cache_mb)
    mean, std = torch.tensor(model_cfg.image_mean), torch.tensor(model_cfg.image_std)
    near = near_images(train_set, cfg.near_m)
    if cfg.near_weight != 1:
        share = cfg.near_weight * near.sum() / (cfg.near_weight * near.sum() + (~near).sum())
        print(f"--near-weight {cfg.near_weight:g}: {near.sum()} of {len(near)} training images "
              f"show a target within {cfg.near_m:g} m, {share:.0%} of the draws",
              file=sys.stderr)
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = near_order(near, cfg.near_weight, rng)
        t0 = time.perf_counter()
        losses = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{cfg.epochs}",
                   disable=not progress, unit="step")
        for step in bar:
            idx = order[step * cfg.batch_size:(step + 1) * cfg.batch_size]
            # the ignored regions ride along with the boxes through the flips
            kept = [images.boxes(i) for i in idx]
            both = [np.concatenate([b, images.boxes(i, "ignore")])
                    for i, b in zip(idx, kept, strict=True)]
            batch, both, inside = zoom_batch(np.stack([images.image(i) for i in idx]),
                                             both, rng, cfg)
            x, boxes = augment_batch(batch, both, rng, cfg, mean, std)
            targets = [crowd_target(b, len(k), images.targets[i], cfg.crowd, f)
                       for i, b, k, f in zip(idx, boxes, kept, inside, strict=True)]
            loss_dict = ssd_losses(model, x, targets, cfg.match_topk, cfg.cls_loss,
                                   cfg.focal_gamma, cfg.diou_weight)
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


def fitted_anchors(dataset: CocoDetectionDataset, model_cfg: SSDVGGConfig, n_anchors: int,
                   keep=None):
    from perception.detectors.anchors import fit_anchors
    from perception.detectors.ssd_vgg import feature_grid_hw

    t0 = time.perf_counter()
    boxes = train_boxes(dataset)
    wh = fit_anchors(boxes, feature_grid_hw(model_cfg), tuple(model_cfg.image_hw),
                     n_anchors=n_anchors, keep=keep)
    print(f"anchors fitted to {len(boxes)} train boxes in "
          f"{time.perf_counter() - t0:.0f} s: {[len(m) for m in wh]} per map", file=sys.stderr)
    return wh


def anchor_summary(dataset: CocoDetectionDataset, model_cfg: SSDVGGConfig) -> dict:
    """How the anchors cover the train boxes, beside torchvision's defaults."""
    from perception.detectors.anchors import coverage_report
    from perception.detectors.ssd_vgg import model_anchors

    boxes = train_boxes(dataset)
    out = {"kind": "fitted (perception.detectors.anchors.fit_anchors)" if model_cfg.anchor_wh_px
           else "torchvision scales x aspect ratios",
           "per_map": [len(m) for m in model_cfg.anchor_wh_px] if model_cfg.anchor_wh_px
           else None,
           "train_coverage": coverage_report(boxes, model_anchors(model_cfg))}
    if model_cfg.anchor_wh_px:
        default = replace(model_cfg, anchor_wh_px=None, fine_width=0)  # SSD's five maps
        out["train_coverage_torchvision"] = coverage_report(boxes, model_anchors(default))
    return out


def evaluate_and_calibrate(model, model_cfg: SSDVGGConfig, meta: dict,
                           val_set: CocoDetectionDataset, out: Path, kind: str,
                           threads: int = 2, progress: bool = False,
                           refiner=None) -> dict:
    """Evaluate on val (mAP, binned), calibrate, save the checkpoint and sidecar.

    The calibration shipped is fitted on all val detections; ``ece_after`` is
    measured *held out*: fitted on the other val worlds, applied to each world
    (cross-fitting by world), so it is not the in-sample fit error.
    """
    raw = SSDVGGDetector(model=model, config=model_cfg, threads=threads, device="cpu",
                         calibrate=False, refiner=refiner)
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
    shown = dets  # the scores the rest of Vantage sees: calibrated where it is
    if kind != "none" and len(scores) >= 2:
        shown = [[Detection(d.label, float(c), d.box_xyxy)
                  for d, c in zip(ds, cal(np.array([d.score for d in ds])), strict=True)]
                 if ds else ds for ds in dets]
    detector_plots(val_set, dets, shown, out, "ssd-vgg on val worlds")
    save_checkpoint(out, model, model_cfg, meta, refiner=refiner)
    sidecar = {k: meta.get(k) for k in ("classes", "input_hw", "anchors", "metrics", "command",
                                        "ece_before", "ece_after", "ece_after_in_sample",
                                        "ece_after_method", "calibration", "train_config",
                                        "recalibrated_by", "refiner")}
    sidecar["box_voting_iou"] = model_cfg.box_voting_iou  # what the metrics were measured with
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
    from perception.detectors.ssd_vgg import load_detector

    model, model_cfg, meta, refiner = load_detector(checkpoint)
    meta["recalibrated_by"] = command
    return evaluate_and_calibrate(model, model_cfg, meta, CocoDetectionDataset(data, "val"),
                                  Path(checkpoint), kind, refiner=refiner)


def setup(parser: argparse.ArgumentParser):
    TRAIN_FLAGS.add_to(parser)
    parser.add_argument("--recalibrate", action="store_true",
                        help="only re-evaluate and re-calibrate the trained --out checkpoint")
    parser.add_argument("--cache-mb", type=float, default=4096,
                        help="keep up to this many MB of decoded training images in memory "
                             "(default 4096; 0 decodes every image on every visit; never "
                             "more than 70 %% of the memory available, with a warning)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (for logs and CI)")

    def run(args) -> int:
        if args.recalibrate:
            result = recalibrate(args.out, args.data, args.calibration,
                                 "vantage " + " ".join(sys.argv[1:]))
            print(json.dumps({k: result[k] for k in ("ece_before", "ece_after") if k in result}))
            return 0
        cfg = TRAIN_FLAGS.build(args)
        if args.cache_mb < 0:
            raise ValueError(f"--cache-mb: {args.cache_mb} is negative")
        result = train(cfg, progress=not args.no_progress, command="vantage " +
                       " ".join(sys.argv[1:]), cache_mb=args.cache_mb)
        print(json.dumps({k: result[k] for k in ("metrics", "ece_before", "ece_after")
                          if k in result}, default=str))
        return 0

    return run
