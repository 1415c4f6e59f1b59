"""``ssd-vgg``: torchvision's SSD around a narrow VGG-style backbone.

The paper's detector is SSD with a VGG feature extractor and auxiliary layers
from conv6 on. We keep that shape — plain 3×3 conv/BN/ReLU blocks with max
pooling (VGG), then ``conv6``/``conv7`` and SSD's auxiliary 1×1 → 3×3/2 layers
for the coarser scales — but with a stride-2 stem and narrow widths so that
it runs at ≥ 60 fps at the camera's 420×240 on two CPU threads. Losses
(matching, hard-negative mining), anchors, NMS and post-processing are
torchvision's; ``detect`` runs the trained network through
:class:`perception.detectors.ssd_decode.FrozenSSD`, which gives the same detections faster,
and on a CPU runs that as one ONNX graph in onnxruntime (``backend``).

Feature maps (for 240×420 input): stride 8 (30×53), 16 (15×27), 32 (8×14),
64 (4×7), 128 (2×4). The stride-8 map sees a person at 60 m (~8 px tall). With
``top_down`` (the shipped detector's) the stride-16 features are upsampled and
added into the stride-8 map, as in FPN. With ``fine_width`` a sixth map follows
them: stride 4 (60×105), the stem's features with the stride-8 map's upsampled
into them (FPN's P2), for the smallest anchors.
"""

from __future__ import annotations

import importlib.util
import json
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchvision.models.detection.anchor_utils import DefaultBoxGenerator
from torchvision.models.detection.ssd import SSD, SSDHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform

from perception.detectors.refine import BoxRefiner, Refine, refiner_blob, refiner_from_blob
from perception.detectors.registry import (
    Detection,
    Detector,
    DetectorError,
    register,
    validate_image,
)
from perception.detectors.ssd_decode import FrozenSSD, OnnxSSD
from vantage_shared.artifacts import UnreadableFile, error_line, load_torch_file

CHECKPOINT_FORMAT = "vantage-ssd-vgg/1"


@dataclass(frozen=True)
class SSDVGGConfig:
    """Architecture; saved in every checkpoint so it can be rebuilt exactly."""

    classes: tuple[str, ...] = ("car", "person")
    image_hw: tuple[int, int] = (240, 420)
    widths: tuple[int, int, int, int, int] = (16, 24, 32, 48, 64)
    extra_width: int = 64
    # top-down: the stride-16 features, upsampled, added into the stride-8 map
    # (as in FPN) before a 3×3 convolution; False in checkpoints made before it
    top_down: bool = False
    # channels of a stride-4 map appended after the five (VGGBackbone); 0: none,
    # as in checkpoints made before it
    fine_width: int = 0
    scales: tuple[float, ...] = (0.035, 0.08, 0.16, 0.32, 0.6, 0.9)
    aspect_ratios: tuple[tuple[int, ...], ...] = ((2, 3), (2, 3), (2, 3), (2,), (2,))
    # per feature map, anchors as (w, h) in pixels (perception.detectors.anchors); when
    # set, these replace torchvision's scales × aspect_ratios
    anchor_wh_px: tuple[tuple[tuple[float, float], ...], ...] | None = None
    score_thresh: float = 0.05
    nms_thresh: float = 0.45
    detections_per_img: int = 50
    topk_candidates: int = 200
    # after NMS, each box is the score-weighted mean of its class's candidates
    # that overlap it at this IoU (perception.detectors.ssd_decode.vote_boxes); None: off,
    # torchvision's SSD boxes exactly, and in checkpoints made before it
    box_voting_iou: float | None = 0.5
    # ImageNet-style normalisation; the values are ours, no pretrained weights
    image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict) -> SSDVGGConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        # a checkpoint saved before box voting was calibrated on NMS's own boxes:
        # it keeps them (voting moves boxes, so a score is right more often)
        known.setdefault("box_voting_iou", None)
        for k in ("classes", "image_hw", "widths", "scales", "image_mean", "image_std"):
            if k in known:
                known[k] = tuple(known[k])
        if "aspect_ratios" in known:
            known["aspect_ratios"] = tuple(tuple(a) for a in known["aspect_ratios"])
        if known.get("anchor_wh_px") is not None:
            known["anchor_wh_px"] = tuple(tuple((float(w), float(h)) for w, h in m)
                                          for m in known["anchor_wh_px"])
        return cls(**known)


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation,
                      bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


class VGGBackbone(nn.Module):
    """VGG-style feature extractor with SSD's conv6/7 and auxiliary layers.

    ``forward(x: Tensor[N, 3, H, W]) -> OrderedDict`` of five feature maps, or
    six with ``fine_width``: the stride-4 one last, so that the five keep their
    places (and a trained five-map detector's weights theirs).
    """

    def __init__(self, widths: Sequence[int], extra_width: int, top_down: bool = False,
                 fine_width: int = 0):
        super().__init__()
        self.channels_last = False
        w1, w2, w3, w4, w5 = widths
        # stem: stride 2, then VGG blocks with pooling
        self.block1 = nn.Sequential(*_conv(3, w1, stride=2), *_conv(w1, w1),
                                    nn.MaxPool2d(2, ceil_mode=True))            # /4
        self.block2 = nn.Sequential(*_conv(w1, w2), nn.MaxPool2d(2, ceil_mode=True),
                                    *_conv(w2, w3), *_conv(w3, w3))            # /8
        self.block3 = nn.Sequential(nn.MaxPool2d(2, ceil_mode=True), *_conv(w3, w4),
                                    *_conv(w4, w4))                            # /16
        # conv6 (dilated 3×3) and conv7 (1×1), as SSD's fc6/fc7 replacements
        self.conv67 = nn.Sequential(*_conv(w4, w5, dilation=2),
                                    nn.Conv2d(w5, w5, 1), nn.ReLU(inplace=True))
        e = extra_width
        self.extras = nn.ModuleList([
            nn.Sequential(nn.Conv2d(w5, e // 2, 1), nn.ReLU(inplace=True),
                          *_conv(e // 2, e, stride=2)),                        # /32
            nn.Sequential(nn.Conv2d(e, e // 2, 1), nn.ReLU(inplace=True),
                          *_conv(e // 2, e, stride=2)),                        # /64
            nn.Sequential(nn.Conv2d(e, e // 2, 1), nn.ReLU(inplace=True),
                          *_conv(e // 2, e, stride=2)),                        # /128
        ])
        # the stride-8 map is five convolutions deep (a receptive field of 53 px):
        # a far person there is a few pixels of colour without context. The
        # top-down path gives it the stride-16 map's (189 px).
        self.lateral = (nn.Sequential(nn.Conv2d(w5, w3, 1, bias=False), nn.BatchNorm2d(w3))
                        if top_down else None)
        self.smooth = nn.Sequential(*_conv(w3, w3)) if top_down else None
        # the stride-4 map: the stem's features (two convolutions deep) plus the
        # finished stride-8 map's, upsampled. A person 6 px wide spans 1.5 of its
        # cells against 0.75 of the stride-8 map's, where the box edges of the
        # smallest targets were a pixel off (models/README.md)
        f = fine_width
        self.fine_in = (nn.Sequential(nn.Conv2d(w1, f, 1, bias=False), nn.BatchNorm2d(f))
                        if f else None)
        self.fine_lateral = (nn.Sequential(nn.Conv2d(w3, f, 1, bias=False), nn.BatchNorm2d(f))
                             if f else None)
        self.fine_smooth = nn.Sequential(*_conv(f, f)) if f else None

    def forward(self, x: torch.Tensor) -> OrderedDict:
        if self.channels_last:  # training sets it: oneDNN's fast path on a CPU
            x = x.contiguous(memory_format=torch.channels_last)
        f4 = self.block1(x)
        f8 = self.block2(f4)
        x = self.conv67(self.block3(f8))
        if self.lateral is not None:
            up = nn.functional.interpolate(self.lateral(x), size=f8.shape[-2:], mode="nearest")
            f8 = self.smooth(f8 + up)
        out = OrderedDict([("0", f8), ("1", x)])
        for i, layer in enumerate(self.extras):
            x = layer(x)
            out[str(i + 2)] = x
        if self.fine_smooth is not None:
            up = nn.functional.interpolate(self.fine_lateral(f8), size=f4.shape[-2:],
                                           mode="nearest")
            out[str(len(out))] = self.fine_smooth(self.fine_in(f4) + up)
        return out


class CachedDefaultBoxGenerator(DefaultBoxGenerator):
    """torchvision's SSD anchors, computed once per input geometry (the camera's
    size never changes, and recomputing them costs ~1 ms a frame).

    With ``wh_px`` (per map, ``(w, h)`` pixels at ``image_hw``) the anchors are
    those shapes instead of torchvision's scales × aspect ratios; the grid,
    clipping and box coding stay torchvision's."""

    def __init__(self, *args, wh_px=None, image_hw=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._cache: dict = {}
        self._per_map = None
        if wh_px is not None:
            h, w = image_hw
            self._wh_pairs = [torch.tensor([[pw / w, ph / h] for pw, ph in m],
                                           dtype=torch.float32).reshape(-1, 2)
                              for m in wh_px]
            self._per_map = [len(m) for m in wh_px]

    def num_anchors_per_location(self) -> list[int]:
        if self._per_map is None:
            return super().num_anchors_per_location()
        return list(self._per_map)

    def forward(self, image_list, feature_maps):
        key = (tuple(image_list.tensors.shape[-2:]), tuple(image_list.image_sizes),
               tuple(tuple(f.shape[-2:]) for f in feature_maps), feature_maps[0].device,
               feature_maps[0].dtype)
        if key not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[key] = super().forward(image_list, feature_maps)
        return [a.clone() for a in self._cache[key]]


class FixedSizeTransform(GeneralizedRCNNTransform):
    """SSD's transform, but images already at the fixed size are not resampled
    (torchvision interpolates even then, costing time and blurring the image)."""

    def resize(self, image, target=None):
        if self.fixed_size is not None and tuple(image.shape[-2:]) == tuple(self.fixed_size):
            return image, target
        return super().resize(image, target)


def n_feature_maps(config: SSDVGGConfig) -> int:
    """Five (strides 8 to 128), or six with the stride-4 map of ``fine_width``."""
    return 6 if config.fine_width else 5


def build_model(config: SSDVGGConfig) -> SSD:
    backbone = VGGBackbone(config.widths, config.extra_width, config.top_down,
                           config.fine_width)
    wh = config.anchor_wh_px
    n_maps = n_feature_maps(config)
    if wh is not None and len(wh) != n_maps:
        raise ValueError(f"anchor_wh_px: {len(wh)} feature maps, the backbone has {n_maps}")
    if wh is None and config.fine_width:
        raise ValueError("fine_width: the stride-4 map needs pixel anchors (anchor_wh_px)")
    if wh is not None and any(not m for m in wh):
        raise ValueError("anchor_wh_px: every feature map needs at least one anchor")
    anchors = CachedDefaultBoxGenerator([list(a) for a in config.aspect_ratios],
                                        scales=list(config.scales), wh_px=wh,
                                        image_hw=tuple(config.image_hw))
    w = config.widths
    e = config.extra_width
    in_channels = [w[2], w[4], e, e, e] + ([config.fine_width] if config.fine_width else [])
    head = SSDHead(in_channels, anchors.num_anchors_per_location(), len(config.classes) + 1)
    model = SSD(backbone, anchors, tuple(config.image_hw), len(config.classes) + 1,
                image_mean=list(config.image_mean), image_std=list(config.image_std),
                head=head, score_thresh=config.score_thresh, nms_thresh=config.nms_thresh,
                detections_per_img=config.detections_per_img,
                topk_candidates=config.topk_candidates)
    t = model.transform
    model.transform = FixedSizeTransform(t.min_size, t.max_size, t.image_mean, t.image_std,
                                         size_divisible=t.size_divisible, fixed_size=t.fixed_size)
    return model


def feature_grid_hw(config: SSDVGGConfig) -> list[tuple[int, int]]:
    """The feature maps' (rows, cols) at the configured input size."""
    backbone = VGGBackbone(config.widths, config.extra_width, config.top_down,
                           config.fine_width).eval()
    with torch.no_grad():
        feats = backbone(torch.zeros(1, 3, *config.image_hw))
    return [tuple(f.shape[-2:]) for f in feats.values()]


def model_anchors(config: SSDVGGConfig) -> torch.Tensor:
    """All anchors of a model with this config, ``Tensor[N, 4]`` xyxy pixels."""
    from torchvision.models.detection.image_list import ImageList

    model = build_model(config).eval()
    x = torch.zeros(1, 3, *config.image_hw)
    with torch.no_grad():
        feats = list(model.backbone(x).values())
    return model.anchor_generator(ImageList(x, [tuple(config.image_hw)]), feats)[0]


# ------------------------------------------------------------------ checkpoints


def save_checkpoint(path: str | Path, model: SSD, config: SSDVGGConfig, meta: dict,
                    half: bool = True, refiner: BoxRefiner | None = None) -> Path:
    """Write ``{format, config, meta, state_dict}`` atomically, and ``refiner``
    (its config and weights) where there is one; fp16 weights by default."""
    from vantage_shared.artifacts import write_bytes_atomic

    state = {k: (v.half() if half and v.is_floating_point() else v).cpu()
             for k, v in model.state_dict().items()}
    import io

    blob = {"format": CHECKPOINT_FORMAT, "config": asdict(config), "meta": meta,
            "state_dict": state}
    if refiner is not None:
        if tuple(refiner.config.classes) != tuple(config.classes):
            raise ValueError(f"the refiner's classes {refiner.config.classes} are not the "
                             f"detector's {config.classes}")
        blob["refiner"] = refiner_blob(refiner, half=half)
    buf = io.BytesIO()
    torch.save(blob, buf)
    return write_bytes_atomic(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> tuple[SSD, SSDVGGConfig, dict]:
    """Load a checkpoint's SSD; any problem is one :class:`DetectorError` naming
    the file. (:func:`load_detector` gives its refiner too.)"""
    return load_detector(path)[:3]


def load_detector(path: str | Path) -> tuple[SSD, SSDVGGConfig, dict, BoxRefiner | None]:
    """Load a checkpoint: the SSD, its config, metadata and second stage
    (perception.detectors.refine; None in a checkpoint without one). Any problem is one
    :class:`DetectorError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DetectorError(f"{path}: no such checkpoint")
    try:
        blob = load_torch_file(path)
    except UnreadableFile as err:
        raise DetectorError(f"{path}: not a readable checkpoint ({err})") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        got = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise DetectorError(f"{path}: not an ssd-vgg checkpoint (format {got!r}, "
                            f"expected {CHECKPOINT_FORMAT!r})")
    try:
        config = SSDVGGConfig.from_dict(blob["config"])
        model = build_model(config)
        state = {k: v.float() if v.is_floating_point() else v
                 for k, v in blob["state_dict"].items()}
        model.load_state_dict(state, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        first = error_line(err)
        raise DetectorError(f"{path}: checkpoint does not match the ssd-vgg architecture "
                            f"({first})") from None
    refiner = None
    if blob.get("refiner") is not None:
        try:
            refiner = refiner_from_blob(blob["refiner"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            first = error_line(err)
            raise DetectorError(f"{path}: its refiner does not match the refiner "
                                f"architecture ({first})") from None
        if tuple(refiner.config.classes) != tuple(config.classes):
            raise DetectorError(f"{path}: its refiner's classes {refiner.config.classes} are "
                                f"not the detector's {config.classes}")
    model.eval()
    return model, config, dict(blob.get("meta", {})), refiner


# ------------------------------------------------------------------ detector


@register("ssd-vgg")
class SSDVGGDetector(Detector):
    """The shipped detector. ``SSDVGGDetector(checkpoint=path)`` or
    ``SSDVGGDetector(model=..., config=...)`` for a model in memory.

    Uses two CPU threads by default (``torch.set_num_threads``), or CUDA when
    ``device="cuda"`` and one is present. ``detect`` runs :class:`FrozenSSD`, a
    copy of the weights made here; ``self.model`` is the torchvision ``SSD``.
    Where the checkpoint has a second stage (perception.detectors.refine; ``refiner=``
    for one in memory), its detections are refined by it, unless
    ``refine=False`` (the first stage alone).

    ``backend``: ``"onnxruntime"`` runs both stages as one ONNX graph
    (:class:`perception.detectors.ssd_decode.OnnxSSD`, traced here in a second or two),
    ``"torch"`` in PyTorch; ``"auto"`` (the default) is onnxruntime on a CPU
    and PyTorch on CUDA. ``self.backend`` says which it is.
    """

    BACKENDS = ("auto", "onnxruntime", "torch")
    file_arg = "checkpoint"

    def __init__(self, checkpoint: str | Path | None = None, model: SSD | None = None,
                 config: SSDVGGConfig | None = None, device: str | None = None,
                 threads: int | None = 2, calibrate: bool = True,
                 refiner: BoxRefiner | None = None, refine: bool = True,
                 backend: str = "auto"):
        if (checkpoint is None) == (model is None):
            raise DetectorError("give exactly one of checkpoint= or model=")
        if checkpoint is not None and refiner is not None:
            raise DetectorError("refiner= goes with model=; a checkpoint brings its own")
        if backend not in self.BACKENDS:
            raise DetectorError(f"backend must be one of {', '.join(self.BACKENDS)}, "
                                f"got {backend!r}")
        self.meta: dict = {}
        if checkpoint is not None:
            model, config, self.meta, refiner = load_detector(checkpoint)
        self.config = config or SSDVGGConfig()
        self.classes = tuple(self.config.classes)
        if threads:
            torch.set_num_threads(threads)
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.model = model.to(self.device).eval()
        # what detect() runs: the same detections, BatchNorm folded, channels-last
        self.frozen = FrozenSSD(self.model, self.config.image_hw, self.config.box_voting_iou)
        self.refine = (Refine(refiner, self.config.image_hw).to(self.device)
                       if refiner is not None and refine else None)
        have_ort = importlib.util.find_spec("onnxruntime") is not None
        if backend == "auto":
            backend = "onnxruntime" if self.device.type == "cpu" and have_ort else "torch"
        if backend == "onnxruntime" and self.device.type != "cpu":
            raise DetectorError(f"backend 'onnxruntime' runs on the CPU, not {self.device}")
        if backend == "onnxruntime" and not have_ort:
            raise DetectorError("backend 'onnxruntime': onnxruntime is not installed "
                                "(it is in requirements.txt)")
        self.backend = backend
        self.onnx = (OnnxSSD(self.frozen, self.refine, threads or torch.get_num_threads())
                     if backend == "onnxruntime" else None)
        cal = self.meta.get("calibration")
        if refiner is not None and not refine:  # the first stage's own calibration
            cal = (self.meta.get("refiner") or {}).get("first_stage_calibration")
        if calibrate and cal:
            from perception.detectors.calibration import calibration_from_dict

            self.calibration = calibration_from_dict(cal)

    @torch.inference_mode()
    def detect_batch(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        if len(images) == 0:
            return []
        for im in images:
            validate_image(im, self.config.image_hw)
        if self.onnx is not None:  # one frame at a time: faster than PyTorch's batches
            outputs = [self.onnx(im) for im in images]
        else:
            x = self.frozen.normalise(torch.from_numpy(np.stack(images)).to(self.device))
            outputs = self.frozen.detect_normalised(x)
            if self.refine is not None:
                outputs = self.refine(x, outputs)
            outputs = [{k: v.cpu().numpy() for k, v in out.items()} for out in outputs]
        results = []
        for out in outputs:
            # clipped to the frame by FrozenSSD
            boxes, scores, labels = out["boxes"], out["scores"], out["labels"]
            dets = [Detection(self.classes[int(lab) - 1], float(s),
                              tuple(float(c) for c in b))  # type: ignore[arg-type]
                    for b, s, lab in zip(boxes, scores, labels, strict=True)
                    if b[2] > b[0] and b[3] > b[1]]
            results.append(self.calibrated(dets))
        return results

    def describe(self) -> str:
        return json.dumps({"detector": self.name, "classes": self.classes,
                           "image_hw": self.config.image_hw, "meta": self.meta}, default=str)
