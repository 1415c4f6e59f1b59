"""``onnx``: any user-supplied ONNX detector through onnxruntime.

An adapter config (YAML, :class:`ONNXAdapter`) says how to feed the model and
read its outputs::

    model: models/my_detector.onnx
    classes: [car, person]          # label index i -> classes[i - label_offset]
    input: {name: images, layout: CHW, height: 240, width: 420, scale: 0.00392157}
    outputs: {boxes: boxes, scores: scores, labels: labels, box_format: xyxy,
              normalized: false, label_offset: 1}

:func:`export_ssd_vgg` (``vantage export detector --out m.onnx``) writes our
own ``ssd-vgg`` in that form, with its adapter file beside it (tests check
onnxruntime against PyTorch).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from perception.detectors.registry import (
    Detection,
    Detector,
    DetectorError,
    register,
    validate_image,
)
from vantage_shared.artifacts import error_line
from vantage_shared.configfile import StrictModel, load_yaml


class InputSpec(StrictModel):
    name: str | None = None  # default: the model's first input
    layout: Literal["CHW", "NCHW", "HWC", "NHWC"] = "NCHW"
    height: int = Field(240, gt=0, le=4096)
    width: int = Field(420, gt=0, le=4096)
    scale: float = Field(1.0 / 255.0, gt=0)
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    bgr: bool = False


class OutputSpec(StrictModel):
    boxes: str = "boxes"
    scores: str = "scores"
    labels: str | None = "labels"  # None: single-class model
    box_format: Literal["xyxy", "xywh", "cxcywh"] = "xyxy"
    normalized: bool = False
    label_offset: int = Field(1, ge=0, description="index of classes[0] in the model's labels")


class ONNXAdapter(StrictModel):
    model: str
    classes: tuple[str, ...] = Field(min_length=1)
    input: InputSpec = InputSpec()
    outputs: OutputSpec = OutputSpec()
    score_thresh: float = Field(0.05, ge=0, le=1)
    calibration: dict | None = Field(None, description="perception.detectors.calibration to_dict()")


@register("onnx")
class ONNXDetector(Detector):
    """``ONNXDetector(adapter="adapter.yaml")`` or ``ONNXDetector(adapter=ONNXAdapter(...))``."""

    file_arg = "adapter"

    @classmethod
    def source_files(cls, path):
        """The adapter YAML and the model it names."""
        if path is None:
            return []
        try:
            model = Path(load_yaml(ONNXAdapter, path).model)
        except ValueError:  # the detector's own build says what is wrong with it
            return [Path(path)]
        return [Path(path), model if model.is_absolute() else Path(path).parent / model]

    def __init__(self, adapter: str | Path | ONNXAdapter, threads: int = 2):
        import onnxruntime as ort

        base = Path(".")
        if not isinstance(adapter, ONNXAdapter):
            base = Path(adapter).parent
            adapter = load_yaml(ONNXAdapter, adapter)
        self.adapter = adapter
        model_path = Path(adapter.model)
        if not model_path.is_absolute():
            model_path = base / model_path
        if not model_path.is_file():
            raise DetectorError(f"{model_path}: no such ONNX model")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(model_path), opts,
                                                providers=ort.get_available_providers())
        except Exception as err:
            raise DetectorError(f"{model_path}: onnxruntime cannot load it "
                                f"({error_line(err)})") from None
        names = {o.name for o in self.session.get_outputs()}
        out = adapter.outputs
        for want in (out.boxes, out.scores, out.labels):
            if want is not None and want not in names:
                raise DetectorError(f"{model_path}: no output {want!r}; outputs are "
                                    f"{sorted(names)}")
        self.input_name = adapter.input.name or self.session.get_inputs()[0].name
        self.classes = tuple(adapter.classes)
        if adapter.calibration:
            from perception.detectors.calibration import calibration_from_dict

            try:
                self.calibration = calibration_from_dict(adapter.calibration)
            except (KeyError, TypeError, ValueError) as err:
                raise DetectorError(f"adapter calibration: {err}") from None

    def _prepare(self, image: np.ndarray) -> np.ndarray:
        spec = self.adapter.input
        validate_image(image, (spec.height, spec.width))
        x = image[..., ::-1] if spec.bgr else image
        x = x.astype(np.float32) * spec.scale
        x = (x - np.asarray(spec.mean, np.float32)) / np.asarray(spec.std, np.float32)
        if spec.layout in ("CHW", "NCHW"):
            x = x.transpose(2, 0, 1)
        if spec.layout.startswith("N"):
            x = x[None]
        return np.ascontiguousarray(x)

    def detect_batch(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        return [self._detect_one(im) for im in images]

    def _detect_one(self, image: np.ndarray) -> list[Detection]:
        a = self.adapter
        out = a.outputs
        wanted = [out.boxes, out.scores] + ([out.labels] if out.labels else [])
        res = self.session.run(wanted, {self.input_name: self._prepare(image)})
        boxes = np.asarray(res[0], dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(res[1], dtype=np.float64).reshape(-1)
        labels = (np.asarray(res[2]).reshape(-1).astype(int) if out.labels
                  else np.full(len(scores), out.label_offset))
        if out.box_format == "xywh":
            boxes[:, 2:] += boxes[:, :2]
        elif out.box_format == "cxcywh":
            c, wh = boxes[:, :2].copy(), boxes[:, 2:].copy()
            boxes[:, :2], boxes[:, 2:] = c - wh / 2, c + wh / 2
        h, w = image.shape[:2]
        if out.normalized:
            boxes *= np.array([w, h, w, h], dtype=np.float64)
        dets = []
        for b, s, lab in zip(boxes, scores, labels, strict=True):
            k = lab - out.label_offset
            if s < a.score_thresh or not (0 <= k < len(self.classes)):
                continue
            box = (max(0.0, b[0]), max(0.0, b[1]), min(float(w), b[2]), min(float(h), b[3]))
            if box[2] > box[0] and box[3] > box[1]:
                dets.append(Detection(self.classes[k], float(s), box))
        return self.calibrated(dets)


def export_ssd_vgg(checkpoint: str | Path, out_path: str | Path) -> Path:
    """Export a trained ``ssd-vgg`` checkpoint to ONNX plus ``<out>.yaml`` adapter.

    The graph is the detector's :class:`perception.detectors.ssd_decode.FrozenSSD` (BatchNorm
    folded, box voting as the checkpoint's config says), then its second stage
    where it has one (:class:`perception.detectors.refine.Refine`), for one frame, ``[1, H,
    W, 3]`` RGB 0–255 as float32: what ``ssd-vgg`` detects, onnxruntime detects."""
    import yaml

    from perception.detectors.refine import Refine
    from perception.detectors.ssd_decode import FrozenSSD, onnx_graph
    from perception.detectors.ssd_vgg import load_detector
    from vantage_shared.artifacts import write_bytes_atomic, write_text_atomic

    model, config, meta, refiner = load_detector(checkpoint)
    h, w = config.image_hw
    frozen = FrozenSSD(model.float().eval(), config.image_hw, config.box_voting_iou)
    refine = Refine(refiner, config.image_hw) if refiner is not None else None
    out_path = write_bytes_atomic(out_path, onnx_graph(frozen, refine))
    adapter = {
        "model": out_path.name,
        "classes": list(config.classes),
        "input": {"name": "images", "layout": "NHWC", "height": h, "width": w,
                  "scale": 1.0},
        "outputs": {"boxes": "boxes", "scores": "scores", "labels": "labels",
                    "box_format": "xyxy", "normalized": False, "label_offset": 1},
        # the graph applies the first stage's score_thresh itself; a second
        # stage's scores may then fall below it, and ssd-vgg keeps them
        "score_thresh": 0.0,
        "calibration": meta.get("calibration"),
    }
    write_text_atomic(out_path.with_suffix(".yaml"), yaml.safe_dump(adapter, sort_keys=False))
    return out_path


# ------------------------------------------------------------------ vantage export


def setup(parser):
    """``vantage export detector``: the ssd-vgg checkpoint as ONNX plus adapter."""
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    p = sub.add_parser("detector", help="an ssd-vgg checkpoint as ONNX, with its adapter YAML",
                       description="Write an ssd-vgg checkpoint as one ONNX graph (both "
                                   "stages, for one 420×240 RGB frame as float32 0–255) and "
                                   "<out>.yaml, the adapter the 'onnx' detector reads; then "
                                   "check onnxruntime against PyTorch on a few frames.")
    p.add_argument("--checkpoint", default="models/ssd_vgg.pt",
                   help="the ssd-vgg checkpoint (default: %(default)s)")
    p.add_argument("--out", required=True, help="the .onnx file to write")
    return _run_export


def _run_export(args) -> int:
    out = Path(args.out)
    if out.suffix != ".onnx":
        raise DetectorError(f"--out {out}: name the .onnx file to write")
    path = export_ssd_vgg(args.checkpoint, out)
    worst = _parity(args.checkpoint, path)
    print(f"wrote {path} and {path.with_suffix('.yaml')}: onnxruntime matches PyTorch on "
          f"4 frames to {worst:.1e} px")
    print("use it: perception.detectors.registry.create('onnx', "
          f"adapter='{path.with_suffix('.yaml')}')")
    return 0


def _parity(checkpoint, onnx_path: Path) -> float:
    """The largest box difference between the export (in onnxruntime) and the
    checkpoint in PyTorch over four frames; DetectorError where they disagree."""
    from perception.detectors.ssd_vgg import SSDVGGDetector

    torch_det = SSDVGGDetector(checkpoint=checkpoint, backend="torch")
    onnx_det = ONNXDetector(adapter=onnx_path.with_suffix(".yaml"))
    h, w = torch_det.config.image_hw
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8), np.zeros((h, w, 3), np.uint8),
              np.full((h, w, 3), 128, np.uint8),
              rng.integers(60, 200, (h, w, 3), dtype=np.uint8)]
    worst = 0.0
    for k, frame in enumerate(frames):
        # scores the calibration sets to 0 tie, and float rounding may settle their NMS
        # either way: those are left out
        a = [d for d in torch_det.detect(frame) if d.score > 1e-3]
        b = [d for d in onnx_det.detect(frame) if d.score > 1e-3]
        if len(a) != len(b) or any(da.label != db.label or abs(da.score - db.score) > 1e-3
                                   for da, db in zip(a, b, strict=False)):
            raise DetectorError(f"{onnx_path}: onnxruntime's detections of test frame {k} "
                                f"are not PyTorch's ({len(b)} against {len(a)})")
        for da, db in zip(a, b, strict=True):
            worst = max(worst, float(np.abs(np.subtract(da.box_xyxy, db.box_xyxy)).max()))
    if worst > 0.05:
        raise DetectorError(f"{onnx_path}: onnxruntime's boxes are {worst:.3f} px from "
                            f"PyTorch's")
    return worst
