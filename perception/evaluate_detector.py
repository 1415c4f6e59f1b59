"""Offline evaluation of a detector on a COCO split: COCO mAP and mAP@0.5
(pycocotools), the same binned by distance and visible fraction, and the
(score, correct) pairs that calibration is fitted on."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import numpy as np

from .calibration import match_detections
from .coco import CocoDetectionDataset
from .detection import Detection, Detector, box_iou

DISTANCE_BINS_M = ((0, 15), (15, 30), (30, 45), (45, 60))
VISIBLE_BINS = ((0.0, 0.5), (0.5, 0.8), (0.8, 1.01))


def run_detector(detector: Detector, dataset: CocoDetectionDataset, batch_size: int = 8,
                 progress: bool = False) -> list[list[Detection]]:
    out: list[list[Detection]] = []
    it = range(0, len(dataset), batch_size)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="detect", unit="batch")
    for start in it:
        images = [dataset.load_image(i) for i in range(start, min(start + batch_size,
                                                                  len(dataset)))]
        out.extend(detector.detect_batch(images))
    return out


def coco_map(dataset: CocoDetectionDataset, detections: Sequence[Sequence[Detection]],
             keep_ann=None) -> dict:
    """``{"map", "map50"}`` by pycocotools; ``keep_ann(ann) -> bool`` restricts the
    ground truth (others become crowd/ignored, so detecting them is not penalised)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    data = dataset.data
    anns = []
    for a in data["annotations"]:
        a = dict(a)
        if keep_ann is not None and not keep_ann(a):
            a["iscrowd"] = 1  # ignored region
        anns.append(a)
    if not any(a["iscrowd"] == 0 for a in anns):
        return {"map": None, "map50": None, "map50_per_class": {}, "n_gt": 0}
    gt = COCO()
    gt.dataset = {**data, "annotations": anns}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
    cat = {name: i + 1 for i, name in enumerate(dataset.classes)}
    results = []
    for im, dets in zip(dataset.images, detections, strict=True):
        for d in dets:
            x1, y1, x2, y2 = d.box_xyxy
            results.append({"image_id": im["id"], "category_id": cat[d.label],
                            "bbox": [x1, y1, x2 - x1, y2 - y1], "score": d.score})
    if not results:  # no detections: every class with a box scores 0
        kept = {a["category_id"] for a in anns if a["iscrowd"] == 0}
        return {"map": 0.0, "map50": 0.0,
                "map50_per_class": {dataset.classes[c - 1]: 0.0 for c in sorted(kept)},
                "n_gt": sum(a["iscrowd"] == 0 for a in anns)}
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    # AP@0.5 per class: precision[iou 0.5, recall, class, area all, maxDets 100]
    prec = ev.eval["precision"][0, :, :, 0, -1]
    per_class = {}
    for k, cat_id in enumerate(ev.params.catIds):
        p = prec[:, k]
        per_class[dataset.classes[cat_id - 1]] = (float(p[p > -1].mean())
                                                  if np.any(p > -1) else None)
    return {"map": float(max(ev.stats[0], 0.0)), "map50": float(max(ev.stats[1], 0.0)),
            "map50_per_class": per_class, "n_gt": sum(a["iscrowd"] == 0 for a in anns)}


def _xyxy(ann: dict) -> tuple[float, float, float, float]:
    """A COCO annotation's ``bbox`` (x, y, w, h) as ``xyxy``."""
    x, y, w, h = ann["bbox"]
    return (x, y, x + w, y + h)


def coco_map_by_world(dataset: CocoDetectionDataset,
                      detections: Sequence[Sequence[Detection]], keep_ann=None) -> dict:
    """``{world_seed: coco_map(...)}``, each over its own world's images alone:
    another world's detections stay out (on that world's background they would
    count as false positives against this world's boxes)."""
    seeds = sorted({im.get("world_seed", 0) for im in dataset.images})
    out = {}
    for seed in seeds:
        ids = {im["id"] for im in dataset.images if im.get("world_seed", 0) == seed}
        dets = [d if im["id"] in ids else [] for im, d in zip(dataset.images, detections,
                                                                strict=True)]
        out[seed] = coco_map(dataset, dets, lambda a, ids=ids: a["image_id"] in ids and (
            keep_ann is None or keep_ann(a)))
    return out


def confident_false_positives(dataset: CocoDetectionDataset,
                              detections: Sequence[Sequence[Detection]],
                              thresholds: Sequence[float] = (0.5, 0.9),
                              iou_max: float = 0.3) -> dict:
    """Per class and score threshold, the detections at that score or above that
    overlap no annotated box of any class (IoU < ``iou_max`` with every one,
    ignored regions included): confident detections of nothing, the kind an
    active-perception loop would accept as a target."""
    counts = {c: {f"{t:g}": 0 for t in thresholds} for c in dataset.classes}
    for i, dets in enumerate(detections):
        boxes = [_xyxy(a) for a in dataset.annotations(i)]
        for d in dets:
            if d.score < min(thresholds) or any(box_iou(d.box_xyxy, b) >= iou_max
                                                for b in boxes):
                continue
            for t in thresholds:
                if d.score >= t:
                    counts[d.label][f"{t:g}"] += 1
    return counts


def score_correct_pairs(dataset: CocoDetectionDataset,
                        detections: Sequence[Sequence[Detection]]) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Every detection's score and whether it is a true positive (IoU >= 0.5)."""
    names = dataset.classes
    scores, correct = [], []
    for i, dets in enumerate(detections):
        truths = [(names[a["category_id"] - 1], _xyxy(a)) for a in dataset.annotations(i)]
        for d, ok in zip(dets, match_detections(dets, truths), strict=True):
            scores.append(d.score)
            correct.append(ok)
    return np.asarray(scores, dtype=np.float64), np.asarray(correct, dtype=bool)


def evaluate(detector: Detector, dataset: CocoDetectionDataset, progress: bool = False,
             detections=None) -> dict:
    """mAP overall and binned by distance / visible fraction (where annotated)."""
    dets = detections if detections is not None else run_detector(detector, dataset,
                                                                  progress=progress)
    metrics = {"overall": coco_map(dataset, dets)}
    has_dist = any("distance_m" in a for a in dataset.data["annotations"])
    if has_dist:
        for lo, hi in DISTANCE_BINS_M:
            metrics[f"distance_{lo}_{hi}m"] = coco_map(
                dataset, dets, lambda a, lo=lo, hi=hi: lo <= a.get("distance_m", -1) < hi)
        metrics["within_30m"] = coco_map(dataset, dets,
                                         lambda a: a.get("distance_m", 1e9) < 30)
    if any("visible_fraction" in a for a in dataset.data["annotations"]):
        for lo, hi in VISIBLE_BINS:
            metrics[f"visible_{lo:.1f}_{min(hi, 1.0):.1f}"] = coco_map(
                dataset, dets, lambda a, lo=lo, hi=hi: lo <= a.get("visible_fraction", -1) < hi)
    return metrics
