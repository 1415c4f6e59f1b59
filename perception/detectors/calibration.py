"""Confidence calibration: make a detector's score mean what it says.

The whole method thresholds the detector's confidence at 0.9, so a score of
0.9 must be right about 90 % of the time. Two calibrators, both fitted on
validation detections labelled correct (a true positive at IoU >= 0.5) or not:

* :class:`TemperatureCalibration` — temperature scaling of the score's logit,
  ``s' = sigmoid(logit(s) / T)``, ``T`` fitted by minimising the NLL (the
  binary form used for detectors, since NMS leaves one score per box);
* :class:`IsotonicCalibration` — a monotone step map fitted by isotonic
  regression (scipy), interpolated linearly between its knots.

:func:`expected_calibration_error` is the usual 15-bin ECE.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.detectors.registry import Detection, box_iou

_EPS = 1e-6


def _logit(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, _EPS, 1.0 - _EPS)
    return np.log(s) - np.log1p(-s)


@dataclass(frozen=True)
class TemperatureCalibration:
    temperature: float

    def __post_init__(self):
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature must be finite and > 0, got {self.temperature}")

    def __call__(self, scores: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-_logit(np.asarray(scores, dtype=np.float64))
                                   / self.temperature))

    @classmethod
    def fit(cls, scores: Sequence[float], correct: Sequence[bool]) -> TemperatureCalibration:
        from scipy.optimize import minimize_scalar

        s, y = _check(scores, correct)
        z = _logit(s)

        def nll(log_t: float) -> float:
            p = np.clip(1.0 / (1.0 + np.exp(-z / np.exp(log_t))), _EPS, 1 - _EPS)
            return float(-np.mean(y * np.log(p) + (1 - y) * np.log1p(-p)))

        res = minimize_scalar(nll, bounds=(-4.0, 4.0), method="bounded")
        return cls(float(np.exp(res.x)))

    def to_dict(self) -> dict:
        return {"kind": "temperature", "temperature": self.temperature}


@dataclass(frozen=True)
class IsotonicCalibration:
    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self):
        if len(self.x) != len(self.y) or len(self.x) < 2:
            raise ValueError("isotonic calibration needs >= 2 knots with x and y of equal length")
        if np.any(np.diff(self.x) < 0) or np.any(np.diff(self.y) < -1e-12):
            raise ValueError("isotonic calibration knots must be non-decreasing")

    def __call__(self, scores: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(scores, dtype=np.float64), self.x, self.y)

    @classmethod
    def fit(cls, scores: Sequence[float], correct: Sequence[bool]) -> IsotonicCalibration:
        from scipy.optimize import isotonic_regression

        s, y = _check(scores, correct)
        order = np.argsort(s, kind="stable")
        s, y = s[order], y[order]
        fitted = isotonic_regression(y, increasing=True).x
        # one knot per block of equal fitted value, at the block's mean score;
        # np.interp holds the end values outside the knots
        xs: list[float] = []
        ys: list[float] = []
        start = 0
        for i in range(1, len(s) + 1):
            if i == len(s) or fitted[i] != fitted[start]:
                x = float(np.mean(s[start:i]))
                if xs and x <= xs[-1]:
                    ys[-1] = max(ys[-1], float(fitted[start]))
                else:
                    xs.append(x)
                    ys.append(float(fitted[start]))
                start = i
        if len(xs) == 1:  # constant map
            xs, ys = [0.0, 1.0], [ys[0], ys[0]]
        return cls(tuple(xs), tuple(ys))

    def to_dict(self) -> dict:
        return {"kind": "isotonic", "x": list(self.x), "y": list(self.y)}


def calibration_from_dict(d: dict):
    kind = d.get("kind")
    if kind == "temperature":
        return TemperatureCalibration(float(d["temperature"]))
    if kind == "isotonic":
        return IsotonicCalibration(tuple(d["x"]), tuple(d["y"]))
    raise ValueError(f"unknown calibration kind {kind!r} (temperature or isotonic)")


FITTERS = {"temperature": TemperatureCalibration.fit, "isotonic": IsotonicCalibration.fit}


def _check(scores, correct) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(correct, dtype=np.float64)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError(f"scores and correct must be 1-D of equal length, got {s.shape}, "
                         f"{y.shape}")
    if len(s) < 2:
        raise ValueError("need at least 2 detections to fit a calibration")
    if not np.all(np.isfinite(s)) or np.any((s < 0) | (s > 1)):
        raise ValueError("scores must be finite and in [0, 1]")
    return s, y


def expected_calibration_error(scores: Sequence[float], correct: Sequence[bool],
                               n_bins: int = 15) -> float:
    """ECE: sum over equal-width score bins of |accuracy - confidence| * share."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(correct, dtype=np.float64)
    if len(s) == 0:
        return 0.0
    bins = np.minimum((s * n_bins).astype(int), n_bins - 1)
    ece = 0.0
    for b in range(n_bins):
        m = bins == b
        if m.any():
            ece += m.mean() * abs(y[m].mean() - s[m].mean())
    return float(ece)


def match_detections(dets: Sequence[Detection], truths: Sequence[tuple[str, Sequence[float]]],
                     iou_min: float = 0.5) -> list[bool]:
    """Label each detection correct (True) if it is the highest-scoring match of a
    same-class true box at IoU >= ``iou_min`` (greedy, COCO-style), else False."""
    order = sorted(range(len(dets)), key=lambda i: -dets[i].score)
    used = [False] * len(truths)
    correct = [False] * len(dets)
    for i in order:
        d = dets[i]
        best, best_iou = -1, iou_min
        for j, (label, box) in enumerate(truths):
            if used[j] or label != d.label:
                continue
            iou = box_iou(d.box_xyxy, box)
            if iou >= best_iou:
                best, best_iou = j, iou
        if best >= 0:
            used[best] = True
            correct[i] = True
    return correct


def reliability_diagram(scores, correct, path, title: str = "reliability", n_bins: int = 15,
                        calibrated_scores=None):
    """Save a reliability diagram (accuracy vs confidence per bin) as PNG."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vantage_shared.artifacts import write_figure_png

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect")
    y = np.asarray(correct, dtype=np.float64)
    series = [("raw", scores)] + ([("calibrated", calibrated_scores)]
                                  if calibrated_scores is not None else [])
    for name, sc in series:
        s = np.asarray(sc, dtype=np.float64)
        bins = np.minimum((s * n_bins).astype(int), n_bins - 1)
        xs, ys = [], []
        for b in range(n_bins):
            m = bins == b
            if m.sum() >= 3:
                xs.append(s[m].mean())
                ys.append(y[m].mean())
        ece = expected_calibration_error(s, y, n_bins)
        ax.plot(xs, ys, "o-", label=f"{name} (ECE {ece:.3f})")
    ax.set_xlabel("confidence")
    ax.set_ylabel("accuracy (TP at IoU ≥ 0.5)")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    return write_figure_png(path, fig)
