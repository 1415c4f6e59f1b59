"""The inference form of a trained ``ssd-vgg`` SSD: the same detections, faster.

torchvision's ``SSD`` is written for training and for any input size. The
detector only ever sees the camera's fixed frame, so :class:`FrozenSSD` does
four things once, or not at all:

* BatchNorm is folded into the convolution before it
  (``torch.nn.utils.fusion.fuse_conv_bn_eval``).
* The network runs in channels-last memory. That is oneDNN's fast path for
  these narrow convolutions and for max pooling: on 2 CPU threads the backbone
  takes 3.1 ms against 7.9 ms in NCHW. The NCHW max pool alone takes 1.2 ms.
* The anchors are computed once. Only the candidate boxes are decoded: those
  above ``score_thresh``, and the top ``topk_candidates`` of each class.
* The softmax runs over a class-major copy of the logits. Over a last dimension
  of size 3 it is 14× slower (0.93 against 0.07 ms).

The box coding, clipping, batched NMS and limits are torchvision's own, in
torchvision's order. So with ``box_voting_iou=None`` the output is
``SSD.forward``'s in eval mode to float rounding: ``tests/test_detector.py``
checks it, and on 100 rendered val frames the shipped detector's 5,000
detections kept their labels, with boxes within 0.0007 px.

With ``box_voting_iou`` set (the ``ssd-vgg`` default, 0.5), each box NMS keeps
is then replaced by the score-weighted mean of the candidates of its class
that overlap it at that IoU or more, itself included (box voting: Gidaris &
Komodakis 2015). Labels, scores and their order are unchanged. NMS throws away
the neighbours' evidence of where the edges are; for a person 6 px wide a
pixel is the difference between IoU 0.4 and 0.6. On the shipped detector it
lifts mAP@0.5 within 30 m by 0.007–0.010 on three sets of val worlds
(models/README.md, "Box voting").

The weights are copied when it is built: later changes to the ``SSD`` do not
reach it.

:class:`OnnxSSD` runs the same modules (and the second stage, where there is
one) as one ONNX graph in onnxruntime, which ``ssd-vgg`` does by default on a
CPU: onnxruntime fuses each convolution with its ReLU and runs them in its own
blocked layout. On 2 threads it runs the two-stage detector in about 30 ms a
frame (p50, ``vantage bench detector``) where PyTorch takes about 52, with the
same detections to 2e-4 px and 1e-4 in score.
"""

from __future__ import annotations

import copy
import io
import warnings
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval
from torchvision.models.detection._utils import _topk_min
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.ssd import SSD
from torchvision.ops import boxes as box_ops

from perception.detectors.anchors import box_iou

if TYPE_CHECKING:
    from perception.detectors.refine import Refine


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """In place: every ``Conv2d`` directly followed by a ``BatchNorm2d`` in a
    ``Sequential`` becomes one convolution (the BatchNorm an ``Identity``)."""
    for child in module.children():
        fold_batchnorm(child)
    if isinstance(module, nn.Sequential):
        layers = list(module)
        for i in range(len(layers) - 1):
            conv, bn = layers[i], layers[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(conv, bn)
                module[i + 1] = nn.Identity()
    return module


class FrozenSSD(nn.Module):
    """``FrozenSSD(model, image_hw, box_voting_iou=None)(frames: uint8 Tensor[N, H, W, 3])
    -> list[{"boxes", "scores", "labels"}]``, as ``SSD`` in eval mode gives (then
    box voting where ``box_voting_iou`` is set)."""

    def __init__(self, model: SSD, image_hw: tuple[int, int],
                 box_voting_iou: float | None = None):
        super().__init__()
        if box_voting_iou is not None and not 0.0 < box_voting_iou <= 1.0:
            raise ValueError(f"box_voting_iou must be in (0, 1] or None, got {box_voting_iou}")
        self.box_voting_iou = box_voting_iou
        self.image_hw = tuple(int(v) for v in image_hw)
        cl = torch.channels_last
        self.backbone = fold_batchnorm(copy.deepcopy(model.backbone).eval()).to(memory_format=cl)
        self.head = copy.deepcopy(model.head).eval().to(memory_format=cl)
        self.box_coder = model.box_coder
        self.score_thresh = float(model.score_thresh)
        self.topk_candidates = int(model.topk_candidates)
        self.nms_thresh = float(model.nms_thresh)
        self.detections_per_img = int(model.detections_per_img)
        # uint8 -> (x / 255 - mean) / std, as one multiply-add
        mean = torch.tensor(model.transform.image_mean, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(model.transform.image_std, dtype=torch.float32).view(1, 3, 1, 1)
        self.register_buffer("scale", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("shift", -mean / std, persistent=False)
        with torch.inference_mode():  # on the model's device; the model is left as it was
            x = torch.zeros(1, 3, *self.image_hw, device=next(model.parameters()).device)
            feats = list(self.backbone(x.contiguous(memory_format=cl)).values())
            anchors = model.anchor_generator(ImageList(x, [self.image_hw]), feats)[0]
        self.register_buffer("anchors", anchors.clone(), persistent=False)
        self.to(x.device)

    @torch.inference_mode()
    def forward(self, frames: torch.Tensor) -> list[dict[str, torch.Tensor]]:
        if frames.dim() != 4 or tuple(frames.shape[1:]) != (*self.image_hw, 3):
            raise ValueError(f"frames must be [N, {self.image_hw[0]}, {self.image_hw[1]}, 3], "
                             f"got {list(frames.shape)}")
        return self.detect_normalised(self.normalise(frames))

    @torch.inference_mode()
    def detect_normalised(self, x: torch.Tensor) -> list[dict[str, torch.Tensor]]:
        """:meth:`forward` of frames already through :meth:`normalise` (the
        second stage crops from the same tensor)."""
        feats = list(self.backbone(x).values())
        head = self.head(feats)
        logits = head["cls_logits"].transpose(1, 2).contiguous()  # [N, K, A]
        scores = torch.softmax(logits, dim=1)
        return [self._postprocess(reg, sc) for reg, sc in zip(head["bbox_regression"], scores,
                                                              strict=True)]

    def normalise(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[N, H, W, 3]`` frames as the network's float ``[N, 3, H, W]``."""
        # NHWC uint8 seen as NCHW is already channels-last; .float() keeps the layout
        return frames.permute(0, 3, 1, 2).float().mul_(self.scale).add_(self.shift)

    def _postprocess(self, rel_codes: torch.Tensor, scores: torch.Tensor) -> dict:
        boxes, kept_scores, labels = [], [], []
        for label in range(1, scores.shape[0]):
            score = scores[label]
            idx = torch.nonzero(score > self.score_thresh).squeeze(1)
            score = score[idx]
            # torchvision's own min: under the ONNX tracer a Python min() of the
            # sizes would freeze into the graph the count of the frame it traced
            score, order = score.topk(_topk_min(score, self.topk_candidates, 0))
            idx = idx[order]
            box = self.box_coder.decode_single(rel_codes[idx], self.anchors[idx])
            boxes.append(box_ops.clip_boxes_to_image(box, self.image_hw))
            kept_scores.append(score)
            labels.append(torch.full_like(score, label, dtype=torch.int64))
        boxes_t, scores_t, labels_t = torch.cat(boxes), torch.cat(kept_scores), torch.cat(labels)
        keep = box_ops.batched_nms(boxes_t, scores_t, labels_t, self.nms_thresh)
        keep = keep[: self.detections_per_img]
        boxes_k = boxes_t[keep]
        if self.box_voting_iou is not None and keep.numel():
            boxes_k = vote_boxes(boxes_k, labels_t[keep], boxes_t, scores_t, labels_t,
                                 self.box_voting_iou)
            # a mean of clipped boxes is inside the image but for float rounding
            # (an untrained net's voted box ended a hair past 420 px): clip again
            boxes_k = box_ops.clip_boxes_to_image(boxes_k, self.image_hw)
        return {"boxes": boxes_k, "scores": scores_t[keep], "labels": labels_t[keep]}


def vote_boxes(kept: torch.Tensor, kept_labels: torch.Tensor, boxes: torch.Tensor,
               scores: torch.Tensor, labels: torch.Tensor, iou: float) -> torch.Tensor:
    """Box voting: each of ``kept`` (``[K, 4]`` xyxy, NMS's survivors, themselves
    among ``boxes``) becomes the ``scores``-weighted mean of the ``boxes`` of its
    label that overlap it at IoU ≥ ``iou``."""
    # on coordinate columns: torchvision's box_iou builds [K, N, 2] tensors that
    # PyTorch splits across threads, which for a few hundred boxes costs more
    # than it saves (29 ms against 0.1 ms beside another busy process)
    near = (box_iou(kept, boxes) >= iou) & (kept_labels[:, None] == labels[None, :])
    weight = torch.where(near, scores[None, :], torch.zeros((), dtype=scores.dtype))
    return (weight @ boxes) / weight.sum(1, keepdim=True)


class _OneFrame(nn.Module):
    """One frame, ``[1, H, W, 3]`` RGB 0–255 float32, through ``net`` and then
    ``refine`` (None: the first stage alone) -> ``(boxes, scores, labels)``."""

    def __init__(self, net: FrozenSSD, refine: Refine | None):
        super().__init__()
        self.net = net
        self.refine = refine

    def forward(self, frames: torch.Tensor):
        x = self.net.normalise(frames)
        out = self.net.detect_normalised(x)[0]
        if self.refine is not None:
            out = self.refine.one(x, out)
        return out["boxes"], out["scores"], out["labels"]


def onnx_graph(net: FrozenSSD, refine: Refine | None) -> bytes:
    """``net`` (then ``refine``) as an ONNX model: input ``images`` (one frame,
    ``[1, H, W, 3]`` RGB 0–255 float32), outputs ``boxes`` (xyxy pixels),
    ``scores`` (uncalibrated) and ``labels`` (from 1)."""
    h, w = net.image_hw
    # a random frame: the graph must not depend on which (tests/test_shipped_models.py)
    frame = torch.rand(1, h, w, 3, generator=torch.Generator().manual_seed(0)) * 255
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # the tracer warns that anchors become constants: right for a fixed input size
        warnings.simplefilter("ignore")
        torch.onnx.export(_OneFrame(net, refine), (frame.to(net.anchors.device),), buf,
                          opset_version=17, input_names=["images"],
                          output_names=["boxes", "scores", "labels"], dynamo=False)
    return buf.getvalue()


class OnnxSSD:
    """``OnnxSSD(net, refine=None, threads=2)(frame: uint8 [H, W, 3]) ->
    {"boxes", "scores", "labels"}`` (numpy), what ``refine(x, net(frames))``
    gives for that one frame, run by onnxruntime on the CPU.

    Its worker threads do not spin between frames (onnxruntime's
    ``allow_spinning`` off): in the companion they share two cores with the
    flight link, and on 50 frames the spin saved nothing measurable."""

    def __init__(self, net: FrozenSSD, refine: Refine | None = None, threads: int = 2):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(onnx_graph(net, refine), opts,
                                            providers=["CPUExecutionProvider"])

    def __call__(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        boxes, scores, labels = self.session.run(
            None, {"images": frame[None].astype(np.float32)})
        return {"boxes": boxes, "scores": scores, "labels": labels}
