"""The detector interface: every detector Vantage can use speaks this.

``detect(image) -> list[Detection]`` takes one ``H×W×3 uint8`` RGB image and
returns detections with ``label`` (a class name the detector states in
``classes``), ``score`` in [0, 1] (calibrated where a calibration is attached:
the rest of Vantage thresholds it at 0.9) and ``box_xyxy`` in pixels,
``0 <= x1 < x2 <= W``, ``0 <= y1 < y2 <= H``.

Implementations register by name (:func:`register`) and are built with
:func:`create`::

    det = create("ssd-vgg", checkpoint="models/ssd_vgg.pt")
    dets = det.detect(image)

or, where a command line or a config names a detector and its one file (an
``ssd-vgg`` checkpoint, an ``onnx`` adapter YAML; ``hog-person`` has none),
with :func:`from_file`::

    det = from_file("onnx", "my_detector.yaml", threads=1)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from vantage_shared.config_cli import Cli
from vantage_shared.configfile import StrictModel


class DetectorError(ValueError):
    """A detector could not be built or loaded (bad checkpoint, bad config)."""


@dataclass(frozen=True, slots=True)
class Detection:
    label: str
    score: float
    box_xyxy: tuple[float, float, float, float]

    @property
    def area(self) -> float:
        x1, y1, x2, y2 = self.box_xyxy
        return max(0.0, x2 - x1) * max(0.0, y2 - y1)


def validate_image(image, expected_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Check an RGB image is ``H×W×3 uint8`` (and of ``expected_hw`` if given)."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be H×W×3 RGB, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {image.dtype}")
    if expected_hw is not None and image.shape[:2] != tuple(expected_hw):
        raise ValueError(f"image must be {expected_hw[0]}×{expected_hw[1]} (H×W), "
                         f"got {image.shape[0]}×{image.shape[1]}")
    return image


class Detector:
    """Base class. Subclasses set ``name`` and ``classes`` and implement
    :meth:`detect_batch`; :meth:`detect` is one image of a batch."""

    name: str = "detector"
    classes: tuple[str, ...] = ()
    #: the keyword of the one file it is built from (:func:`from_file`); None: no file
    file_arg: str | None = None
    #: maps a raw score to a calibrated one (see perception.detectors.calibration)
    calibration = None

    @classmethod
    def source_files(cls, path: str | Path | None) -> list[Path]:
        """The files that detector ``path`` is made of (what decides its
        detections, for a cache key): the file itself by default."""
        return [] if path is None else [Path(path)]

    def detect(self, image: np.ndarray) -> list[Detection]:
        return self.detect_batch([image])[0]

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        raise NotImplementedError

    def calibrated(self, dets: list[Detection]) -> list[Detection]:
        """``dets`` (raw scores) with this detector's calibration applied, as
        ``detect`` returns them; unchanged where it has none."""
        if self.calibration is None or not dets:
            return dets
        scores = self.calibration(np.array([d.score for d in dets], dtype=np.float64))
        return [Detection(d.label, float(s), d.box_xyxy) for d, s in zip(dets, scores, strict=True)]

    def confidence(self, image: np.ndarray, label: str) -> float:
        """Run-time confidence of the object of interest (DESIGN.md): the highest
        score among detections of ``label``, 0 if none."""
        if label not in self.classes:
            raise ValueError(f"{self.name} does not detect {label!r}; it detects {self.classes}")
        return max((d.score for d in self.detect(image) if d.label == label), default=0.0)


_REGISTRY: dict[str, Callable[..., Detector]] = {}


def register(name: str):
    """Class decorator: make a detector constructible by ``create(name, ...)``."""

    def deco(factory):
        _REGISTRY[name] = factory
        factory.name = name
        return factory

    return deco


#: the detectors that ship with Vantage: name -> the module that registers it,
#: imported on first use so that importing this interface imports neither torch
#: nor OpenCV
BUILTIN: dict[str, str] = {
    "hog-person": "perception.detectors.hog",
    "onnx": "perception.detectors.onnx_detector",
    "ssd-vgg": "perception.detectors.ssd_vgg",
}


def available() -> list[str]:
    return sorted(set(_REGISTRY) | set(BUILTIN))


def create(name: str, **kwargs) -> Detector:
    return _factory(name)(**kwargs)


def _factory(name: str) -> Callable[..., Detector]:
    if name not in _REGISTRY and name in BUILTIN:
        importlib.import_module(BUILTIN[name])
    if name not in _REGISTRY:
        raise DetectorError(f"unknown detector {name!r}; available: {', '.join(available())}")
    return _REGISTRY[name]


def from_file(name: str, path: str | Path | None = None, threads: int | None = None) -> Detector:
    """Detector ``name`` built from its one file (its ``file_arg``: ``ssd-vgg``'s
    checkpoint, ``onnx``'s adapter YAML) and, where it takes them, ``threads``
    CPU threads. A file given to a detector that takes none, or none given to
    one that needs it, is a :class:`DetectorError`."""
    import inspect

    factory = _factory(name)
    arg = getattr(factory, "file_arg", None)
    if arg is None and path is not None:
        raise DetectorError(f"{name} is built from no file, got {path}")
    if arg is not None and path is None:
        raise DetectorError(f"{name} needs its {arg} file (--detector-file; checkpoint: in "
                            "a config)")
    kwargs = {arg: str(path)} if arg is not None else {}
    if threads is not None and "threads" in inspect.signature(factory).parameters:
        kwargs["threads"] = int(threads)
    return factory(**kwargs)


def source_files(name: str, path: str | Path | None) -> list[Path]:
    """The files detector ``name`` built from ``path`` is made of (an ``onnx``
    adapter and its model; an ``ssd-vgg`` checkpoint)."""
    return _factory(name).source_files(path)


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """IoU of two ``xyxy`` boxes."""
    ix1, iy1 = max(a[0], b[0]), max(a[1], b[1])
    ix2, iy2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, ix2 - ix1) * max(0.0, iy2 - iy1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def ground_truth_confidence(dets: Sequence[Detection], label: str,
                            true_box: Sequence[float], iou_min: float = 0.5) -> float:
    """Confidence where ground truth exists (DESIGN.md): the highest score among
    detections of ``label`` whose box has IoU >= 0.5 with the true box, else 0."""
    return max((d.score for d in dets if d.label == label and box_iou(d.box_xyxy, true_box)
                >= iou_min), default=0.0)


class DetectorChoice(StrictModel):
    """The config fields that name a detector and its one file
    (:func:`from_file`), for configs that run one (the manifold, the teleport
    evaluation). ``checkpoint``'s default is ``ssd-vgg``'s file; a config naming
    another detector and no file of its own gets none."""

    detector: str = Field("ssd-vgg", description="a registered detector: ssd-vgg, onnx, "
                                                 "hog-person")
    checkpoint: Annotated[str | None, Cli(flag="--detector-file", aliases=("--checkpoint",))] = \
        Field("models/ssd_vgg.pt", description="the detector's file: an ssd-vgg checkpoint, an "
              "onnx adapter YAML (vantage export detector writes one), none for hog-person; a "
              "detector other than ssd-vgg takes none unless one is named")

    @model_validator(mode="before")
    @classmethod
    def _no_ssd_file_for_another_detector(cls, data):
        if isinstance(data, dict) and data.get("detector", "ssd-vgg") != "ssd-vgg" \
                and "checkpoint" not in data:
            data = {**data, "checkpoint": None}
        return data
