"""Offline evaluation of a detector on a COCO split: COCO mAP and mAP@0.5
(pycocotools), the same binned by distance and visible fraction, and the
(score, correct) pairs that calibration is fitted on."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import numpy as np

from perception.detectors.calibration import match_detections
from perception.detectors.registry import Detection, Detector, box_iou
from perception.training.coco import CocoDetectionDataset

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
             keep_ann=None, pr: bool = False) -> dict:
    """``{"map", "map50"}`` by pycocotools; ``keep_ann(ann) -> bool`` restricts the
    ground truth (others become crowd/ignored, so detecting them is not penalised).
    With ``pr``, also ``"pr50"``: per class, the precision at IoU 0.5 at
    pycocotools' 101 recall points (-1 past the highest recall reached)."""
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
    out = {"map": float(max(ev.stats[0], 0.0)), "map50": float(max(ev.stats[1], 0.0)),
           "map50_per_class": per_class, "n_gt": sum(a["iscrowd"] == 0 for a in anns)}
    if pr:
        out["pr50"] = {dataset.classes[c - 1]: prec[:, k].tolist()
                       for k, c in enumerate(ev.params.catIds)}
    return out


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


def truth_confidences(dataset: CocoDetectionDataset,
                      detections: Sequence[Sequence[Detection]]) -> list[dict]:
    """Per annotated (not ignored) target: its class, distance, visible fraction
    and ground-truth confidence (DESIGN.md: the best score of a detection of
    its class at IoU >= 0.5 with its box, else 0)."""
    from perception.detectors.registry import ground_truth_confidence

    names = dataset.classes
    rows = []
    for i, dets in enumerate(detections):
        for a in dataset.annotations(i):
            if a.get("iscrowd"):
                continue
            label = names[a["category_id"] - 1]
            rows.append({"label": label, "distance_m": a.get("distance_m"),
                         "visible_fraction": a.get("visible_fraction"),
                         "confidence": ground_truth_confidence(dets, label, _xyxy(a))})
    return rows


def detector_plots(dataset: CocoDetectionDataset, raw: Sequence[Sequence[Detection]],
                   calibrated: Sequence[Sequence[Detection]], out, title: str) -> list:
    """``<out>.pr.png``: precision-recall at IoU 0.5 per class, every target and
    those within 30 m (from ``raw``; calibration does not reorder them); and
    ``<out>.score_vs_distance.png``: each target's ground-truth confidence as
    the rest of Vantage sees it (``calibrated``) against its distance and its
    visible fraction, with the mean of each 5 m / 0.1 bin. The manifold needs the
    confidence to fall with distance and occlusion; this shows whether it does."""
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    from vantage_shared.artifacts import write_figure_png

    out = Path(out)
    recall = np.linspace(0, 1, 101)
    sets = [("all targets", None)]
    if any("distance_m" in a for a in dataset.data["annotations"]):
        sets.append(("within 30 m", lambda a: a.get("distance_m", 1e9) < 30))
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 4.5), squeeze=False)
    for ax, (name, keep) in zip(axes[0], sets, strict=True):
        m = coco_map(dataset, raw, keep, pr=True)
        for label, prec in (m.get("pr50") or {}).items():
            p = np.asarray(prec)
            ok = p > -1
            ap = m["map50_per_class"].get(label)
            ax.plot(recall[ok], p[ok], label=f"{label} (AP@0.5 {ap:.3f})" if ap is not None
                    else label)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{title}: {name}")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # none where nothing was detected
            ax.legend(loc="lower left")
    paths = [write_figure_png(out.with_suffix(".pr.png"), fig)]

    rows = truth_confidences(dataset, calibrated)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, key, width, xlabel in ((axes[0], "distance_m", 5.0, "distance (m)"),
                                   (axes[1], "visible_fraction", 0.1, "visible fraction")):
        for k, label in enumerate(dataset.classes):
            pts = np.asarray([(r[key], r["confidence"]) for r in rows
                              if r["label"] == label and r[key] is not None], dtype=np.float64)
            if not len(pts):
                continue
            color = f"C{k}"
            ax.scatter(pts[:, 0], pts[:, 1], s=3, alpha=0.15, color=color)
            edges = np.arange(0.0, pts[:, 0].max() + width, width)
            idx = np.digitize(pts[:, 0], edges) - 1
            centres = [pts[idx == b].mean(0) for b in range(len(edges)) if (idx == b).sum() >= 5]
            if centres:
                c = np.asarray(centres)
                ax.plot(c[:, 0], c[:, 1], "o-", color=color, label=f"{label} (mean per bin)")
        ax.axhline(0.9, color="k", ls="--", lw=1, label="the method's 0.9")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("ground-truth confidence (calibrated)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left" if key == "distance_m" else "upper left", fontsize=8)
    fig.suptitle(f"{title}: each target's confidence")
    paths.append(write_figure_png(out.with_suffix(".score_vs_distance.png"), fig))
    return paths
