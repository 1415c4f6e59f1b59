"""``vantage bench detector``: speed and quality of the shipped detector.

``fps`` is throughput: frames through ``detect()`` end to end (tensor
conversion, network, NMS, calibration) per second over one timed run of
``frames`` frames, one after another, on real 420×240 frames from the val
worlds, on 2 CPU threads; ``latency_ms`` (p50/p95) is each call's own time in
that run (slow frames count in ``fps`` in full; in a median latency they do
not). ``map50``/``map`` and ``ece_*`` are recomputed on the val split when the
dataset folder is present, else read from the checkpoint's metadata (measured
when it was trained) and marked so. With the dataset there
are also the per-class and per-world mAP@0.5 within 30 m (a val split holds few
worlds, and one world's persons can move the whole figure) and the confident
false positives: detections of nothing at a calibrated score of 0.5 or 0.9
(the method's threshold). ``--data`` names
another folder, such as the evaluation worlds' (configs/detection/evalworlds.yaml).
A checkpoint with a second stage (perception.detectors.refine) is measured with it, and
``first_stage`` gives the same figures for its first stage alone, measured in
the same run. ``backend`` is the one ``ssd-vgg`` runs by default (onnxruntime
on a CPU); ``torch_backend`` times the same detector in PyTorch in the same run.
``reference_resnet18_ms`` is the machine's yardstick, timed just before and after
``fps``: eager ResNet-18 on a full frame, which issue 5 measured at about 77 ms
when it set the 60 fps target (``vantage.bench.bench_nav.resnet18_reference``).
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np
import torch


def _held_out_ece(det, val, dets, scores, correct):
    """ECE of the checkpoint's kind of calibration, fitted on the other val worlds."""
    from perception.detectors.calibration import FITTERS, expected_calibration_error
    from perception.training.train_detector import cross_fitted, detection_worlds

    kind = (det.meta.get("calibration") or {}).get("kind")
    if kind is None:
        return None
    held = cross_fitted(FITTERS[kind], scores, correct, detection_worlds(val, dets))
    return round(expected_calibration_error(held, correct), 4)


def _timed(det, images, frames: int) -> tuple[float, np.ndarray]:
    """After 10 frames of warm-up, one run of ``frames`` ``detect()`` calls:
    its throughput (frames per wall second over the whole run) and each call's
    wall time (ms)."""
    for im in images[:10]:
        det.detect(im)
    lat = []
    start = time.perf_counter()
    for k in range(frames):
        t0 = time.perf_counter()
        det.detect(images[k % len(images)])
        lat.append(time.perf_counter() - t0)
    return frames / (time.perf_counter() - start), np.asarray(lat) * 1000


def bench_detector(checkpoint: str = "models/ssd_vgg.pt", data: str | None = None,
                   frames: int = 200) -> dict:
    """``data``: a ``vantage data detection`` folder whose val split measures
    quality; by default the dataset the checkpoint was trained on (its
    ``train_config.data``) where present, else the metadata's figures."""
    from perception.detectors.calibration import expected_calibration_error
    from perception.detectors.ssd_vgg import SSDVGGDetector
    from perception.training.coco import CocoDetectionDataset
    from perception.training.detector_metrics import (
        coco_map_by_world,
        confident_false_positives,
        evaluate,
        run_detector,
        score_correct_pairs,
    )
    from vantage.bench.bench_nav import call_ms, resnet18_reference

    if data is not None and not (Path(data) / "val.json").exists():
        raise ValueError(f"{data}: no val.json there (a folder made by vantage data detection)")
    det = SSDVGGDetector(checkpoint=checkpoint, threads=2, device="cpu")
    data = data or str((det.meta.get("train_config") or {}).get("data") or "data/detection")
    have_data = (Path(data) / "val.json").exists()
    if have_data:
        val = CocoDetectionDataset(data, "val")
        images = [val.load_image(i) for i in range(min(len(val), 50))]
    else:
        rng = np.random.default_rng(0)
        images = [rng.integers(0, 255, (*det.config.image_hw, 3), dtype=np.uint8)
                  for _ in range(10)]
    # the machine's speed, timed just before and after the detector: the VM's
    # speed has varied threefold between spells (README, Benchmarks)
    reference, n_ref = resnet18_reference(), min(10, frames)
    ref_ms = call_ms(reference, images[0], n_ref, warmup=2)
    fps, lat_ms = _timed(det, images, frames)
    ref_ms = np.concatenate([ref_ms, call_ms(reference, images[0], n_ref, warmup=0)])
    result = {
        "bench": "detector", "checkpoint": checkpoint,
        "checkpoint_bytes": Path(checkpoint).stat().st_size,
        "threads": torch.get_num_threads(), "frames": frames,
        "fps": round(fps, 1),
        "latency_ms": {"p50": round(float(np.percentile(lat_ms, 50)), 2),
                       "p95": round(float(np.percentile(lat_ms, 95)), 2)},
        "reference_resnet18_ms": {"p50": round(float(np.percentile(ref_ms, 50)), 2),
                                  "p95": round(float(np.percentile(ref_ms, 95)), 2),
                                  "frames": len(ref_ms)},
        "second_stage": det.refine is not None,
        "backend": det.backend,
    }
    if det.backend != "torch":  # the same network in PyTorch, measured now beside it
        in_torch = SSDVGGDetector(checkpoint=checkpoint, threads=2, device="cpu",
                                  backend="torch")
        torch_fps, torch_ms = _timed(in_torch, images, frames)
        result["torch_backend"] = {"fps": round(torch_fps, 1),
                                   "latency_ms_p50": round(float(np.percentile(torch_ms, 50)), 2),
                                   "latency_ms_p95": round(float(np.percentile(torch_ms, 95)), 2)}
    if have_data:
        raw = SSDVGGDetector(checkpoint=checkpoint, threads=2, device="cpu", calibrate=False)
        dets = run_detector(raw, val)
        m = evaluate(raw, val, detections=dets)
        s, c = score_correct_pairs(val, dets)
        within = (lambda a: a.get("distance_m", 1e9) < 30) if "within_30m" in m else None
        by_world = coco_map_by_world(val, dets, within)
        result.update({
            "map50": m["overall"]["map50"], "map": m["overall"]["map"],
            "map50_within_30m": m.get("within_30m", {}).get("map50"),
            "map50_within_30m_per_class": m.get("within_30m", {}).get("map50_per_class"),
            # keyed by world seed; each world's every box where the split has no distances
            "map50_within_30m_by_world": {
                str(seed): {"map50": w["map50"], **(w.get("map50_per_class") or {})}
                for seed, w in by_world.items()},
            "map50_by_distance": {k: v["map50"] for k, v in m.items()
                                  if k.startswith("distance_")},
            "ece_before": round(expected_calibration_error(s, c), 4),
            "ece_after": _held_out_ece(det, val, dets, s, c),
            "ece_after_method": "calibration refitted on the other val worlds, per world",
            # the checkpoint's own calibration as it ships, on these scores: on
            # another dataset (--data) this is the error a user of it meets there;
            # on the val split it was fitted on, it is in-sample
            "ece_checkpoint_calibration": (
                round(expected_calibration_error(det.calibration(s), c), 4)
                if det.calibration is not None and len(s) else None),
            # scored as the rest of Vantage sees them: calibrated where the checkpoint is
            "confident_false_positives": {
                "scores": "calibrated" if det.calibration is not None else "raw",
                "iou_below": 0.3, "images": len(val),
                **confident_false_positives(val, [det.calibrated(d) for d in dets])},
            "quality_source": f"measured now on {data}/val.json ({len(val)} images)",
        })
    else:
        meta = det.meta
        result.update({
            "map50": meta.get("metrics", {}).get("overall", {}).get("map50"),
            "map": meta.get("metrics", {}).get("overall", {}).get("map"),
            "ece_before": meta.get("ece_before"), "ece_after": meta.get("ece_after"),
            "quality_source": "checkpoint metadata (measured at training time)",
        })
    if det.refine is not None:  # what the second stage adds: the first alone, measured now
        first = SSDVGGDetector(checkpoint=checkpoint, threads=2, device="cpu", refine=False)
        first_fps, first_ms = _timed(first, images, frames)
        result["first_stage"] = {"fps": round(first_fps, 1),
                                 "latency_ms_p50": round(float(np.percentile(first_ms, 50)), 2)}
        if have_data:
            first_raw = SSDVGGDetector(checkpoint=checkpoint, threads=2, device="cpu",
                                       refine=False, calibrate=False)
            first_dets = run_detector(first_raw, val)
            f = evaluate(first_raw, val, detections=first_dets)
            result["first_stage"].update({
                "confident_false_positives": confident_false_positives(
                    val, [first.calibrated(d) for d in first_dets]),
                "map50": f["overall"]["map50"], "map": f["overall"]["map"],
                "map50_within_30m": f.get("within_30m", {}).get("map50"),
                "map50_within_30m_per_class": f.get("within_30m", {}).get("map50_per_class")})
    result["machine"] = f"{platform.machine()}, {torch.get_num_threads()} threads"
    return result
