"""A second stage for ``ssd-vgg``: each detection looked at again, up close.

Within 30 m the shipped detector's errors are of two kinds (models/README.md,
"Where the rest goes"): boxes of small targets a pixel off (IoU 0.1–0.5 with
the box they meant), and the world's distractors — signs on poles, bins,
benches, 3–6 px wide — taken for far persons. Both are things a look at the
box's own pixels can settle, at a resolution the detector's stride-8 map does
not have. So, as in the second stage of a two-stage detector (Fast R-CNN):

* each of the detector's best ``max_boxes`` detections of a frame gives a
  square region around its box, ``context`` times its longer side (at least
  ``min_side_px``), cut from the normalised frame by torchvision's
  ``roi_align`` at ``crop``×``crop`` pixels: a person 12 px tall at 30 m is
  seen at the frame's own resolution, with the context that tells a person
  from a post;
* a small VGG-style network (:class:`BoxRefiner`) looks at the crop, with the
  detector's score (its logit), label and the box's size in pixels (the crop
  no longer shows how big the target was), and gives the class (background or
  one of the detector's) and a correction of the box, torchvision's
  ``BoxCoder`` deltas for the detection's own label;
* the detection keeps its label; its box becomes the corrected one and its
  score ``first ** (1 - score_weight) * refiner ** score_weight``, the
  refiner's probability of that label weighed with the first stage's score
  (0.5: their geometric mean, so that both must agree); then NMS again (two
  corrected boxes may now be one), best first.

Detections after the ``max_boxes`` best are dropped: their scores come from
another model and would not rank with the refined ones. The refiner is
trained on the detector's own detections of the training worlds
(:mod:`perception.training.train_refiner`) and saved in the detector's checkpoint, whose
calibration is then fitted on the refined scores.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torchvision.models.detection._utils import BoxCoder
from torchvision.ops import boxes as box_ops
from torchvision.ops import roi_align

from perception.detectors.ssd_decode import fold_batchnorm

#: torchvision's second-stage box coding (Faster R-CNN's ROI heads)
BOX_WEIGHTS = (10.0, 10.0, 5.0, 5.0)
_EPS = 1e-4


@dataclass(frozen=True)
class RefinerConfig:
    """The refiner's architecture and how it is applied; saved with its weights."""

    classes: tuple[str, ...] = ("car", "person")
    crop: int = 24
    context: float = 2.0
    min_side_px: float = 8.0
    widths: tuple[int, int, int] = (16, 32, 48)
    hidden: int = 96
    max_boxes: int = 24
    nms_thresh: float = 0.45
    # the refined score: first stage's ** (1 - w) * refiner's ** w. Both must
    # agree: in worlds of a look it was not trained on (the evaluation worlds),
    # the refiner alone (w = 1) called dark bushes cars at 0.9 or more
    score_weight: float = 0.5

    def __post_init__(self):
        if self.crop < 8 or self.crop % 4:
            raise ValueError(f"crop must be a multiple of 4 and >= 8, got {self.crop}")
        if not self.context >= 1.0:
            raise ValueError(f"context must be >= 1, got {self.context}")
        if self.max_boxes < 1:
            raise ValueError(f"max_boxes must be >= 1, got {self.max_boxes}")
        if not 0.0 < self.nms_thresh <= 1.0:
            raise ValueError(f"nms_thresh must be in (0, 1], got {self.nms_thresh}")
        if not 0.0 <= self.score_weight <= 1.0:
            raise ValueError(f"score_weight must be in [0, 1], got {self.score_weight}")

    @classmethod
    def from_dict(cls, d: dict) -> RefinerConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        for k in ("classes", "widths"):
            if k in known:
                known[k] = tuple(known[k])
        return cls(**known)

    def to_dict(self) -> dict:
        return asdict(self)


def _conv(cin: int, cout: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True)]


def regions(boxes: torch.Tensor, context: float, min_side_px: float) -> torch.Tensor:
    """The square region each ``xyxy`` box is looked at in: centred on it,
    ``context`` × its longer side (at least ``min_side_px``) on a side."""
    c = (boxes[:, :2] + boxes[:, 2:]) / 2
    side = (boxes[:, 2:] - boxes[:, :2]).amax(1).clamp(min=min_side_px) * context
    half = (side / 2)[:, None]
    return torch.cat([c - half, c + half], 1)


def box_features(boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor,
                 n_classes: int) -> torch.Tensor:
    """What the crop does not show: the box's width and height (log pixels,
    a far target is small), the detector's score (logit) and label (one-hot,
    labels from 1)."""
    wh = (boxes[:, 2:] - boxes[:, :2]).clamp(min=1.0).log()
    s = scores.clamp(_EPS, 1 - _EPS)
    logit = (s.log() - (-s).log1p())[:, None]
    onehot = nn.functional.one_hot(labels - 1, n_classes).to(boxes.dtype)
    return torch.cat([wh, logit, onehot], 1)


class BoxRefiner(nn.Module):
    """``BoxRefiner(config)(crops [K, 3, crop, crop], boxes [K, 4], scores [K],
    labels [K]) -> (class logits [K, 1 + classes], deltas [K, 4])``: the deltas
    for each box's own label (torchvision's ``BoxCoder`` with
    :data:`BOX_WEIGHTS`)."""

    def __init__(self, config: RefinerConfig):
        super().__init__()
        self.config = config
        w1, w2, w3 = config.widths
        self.features = nn.Sequential(*_conv(3, w1), *_conv(w1, w1), nn.MaxPool2d(2),
                                      *_conv(w1, w2), *_conv(w2, w2), nn.MaxPool2d(2),
                                      *_conv(w2, w3), nn.Flatten())
        n = len(config.classes)
        cells = (config.crop // 4) ** 2
        self.fc = nn.Sequential(nn.Linear(w3 * cells + 2 + 1 + n, config.hidden),
                                nn.ReLU(inplace=True))
        self.cls = nn.Linear(config.hidden, n + 1)
        self.box = nn.Linear(config.hidden, 4 * n)
        nn.init.normal_(self.box.weight, std=0.001)
        nn.init.zeros_(self.box.bias)

    def forward(self, crops: torch.Tensor, boxes: torch.Tensor, scores: torch.Tensor,
                labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = len(self.config.classes)
        h = self.fc(torch.cat([self.features(crops), box_features(boxes, scores, labels, n)], 1))
        deltas = self.box(h).view(-1, n, 4)
        # a gather, not deltas[arange(len(labels)), ...]: under the ONNX tracer
        # len() would freeze the traced frame's count of boxes into the graph
        own = deltas.gather(1, (labels - 1).view(-1, 1, 1).expand(-1, 1, 4)).squeeze(1)
        return self.cls(h), own


def crop_boxes(images: torch.Tensor, boxes: Sequence[torch.Tensor],
               config: RefinerConfig) -> torch.Tensor:
    """``[sum K, 3, crop, crop]``: each image's boxes' regions, from the
    normalised ``images [N, 3, H, W]`` (outside the frame: 0, the mean colour)."""
    rois = [regions(b, config.context, config.min_side_px) for b in boxes]
    return roi_align(images, rois, output_size=config.crop, spatial_scale=1.0,
                     sampling_ratio=2, aligned=True)


class Refine(nn.Module):
    """``Refine(refiner, image_hw)(images, outputs) -> outputs``: a detector's
    per-image ``{"boxes", "scores", "labels"}`` (best first, as NMS leaves
    them) refined by :class:`BoxRefiner` on the normalised ``images``."""

    def __init__(self, refiner: BoxRefiner, image_hw: tuple[int, int]):
        super().__init__()
        # BatchNorm folded into a copy, in channels-last memory (as FrozenSSD)
        self.refiner = fold_batchnorm(copy.deepcopy(refiner).eval()).to(
            memory_format=torch.channels_last).requires_grad_(False)
        self.config = refiner.config
        self.image_hw = tuple(int(v) for v in image_hw)
        self.box_coder = BoxCoder(BOX_WEIGHTS)

    @torch.inference_mode()
    def forward(self, images: torch.Tensor,
                outputs: list[dict[str, torch.Tensor]]) -> list[dict[str, torch.Tensor]]:
        return [self.one(images[i:i + 1], o) for i, o in enumerate(outputs)]

    def one(self, image: torch.Tensor, output: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One image's (``[1, 3, H, W]``); image by image, so that the sizes stay
        tensors and the ONNX export (perception.detectors.onnx_detector) traces them."""
        k = self.config.max_boxes
        boxes, scores, labels = (output[key][:k] for key in ("boxes", "scores", "labels"))
        crops = crop_boxes(image, [boxes], self.config)
        logits, deltas = self.refiner(crops.contiguous(memory_format=torch.channels_last),
                                      boxes, scores, labels)
        prob = torch.softmax(logits, 1).gather(1, labels[:, None]).squeeze(1)
        w = self.config.score_weight
        score = scores.clamp(min=_EPS) ** (1.0 - w) * prob ** w
        new = box_ops.clip_boxes_to_image(self.box_coder.decode_single(deltas, boxes),
                                          self.image_hw)
        keep = box_ops.batched_nms(new, score, labels, self.config.nms_thresh)
        return {"boxes": new[keep], "scores": score[keep], "labels": labels[keep]}


def refiner_blob(refiner: BoxRefiner, half: bool = True) -> dict:
    """What a checkpoint keeps of a refiner: ``{config, state_dict}``."""
    state = {k: (v.half() if half and v.is_floating_point() else v).cpu()
             for k, v in refiner.state_dict().items()}
    return {"config": refiner.config.to_dict(), "state_dict": state}


def refiner_from_blob(blob: dict) -> BoxRefiner:
    """The inverse of :func:`refiner_blob`; ``KeyError``/``TypeError``/
    ``ValueError``/``RuntimeError`` where it does not fit."""
    refiner = BoxRefiner(RefinerConfig.from_dict(blob["config"]))
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    refiner.load_state_dict(state, strict=True)
    return refiner.eval()
