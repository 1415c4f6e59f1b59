"""SSD anchors in pixels, fitted to a dataset's boxes.

torchvision's ``DefaultBoxGenerator`` sizes anchors as fractions of the
image's width *and* height, so on the camera's 420×240 its "square" anchors are
1.75 : 1 wide in pixels and its tallest (aspect ratio 3) only 1.7 : 1 tall. A
standing person's box is about 1 : 2.1 (median w/h 0.47 over our training
boxes), and with those anchors 63–97 % of the persons in the training set (by
distance bin, 0–15 to 45–60 m) have no anchor at IoU ≥ 0.5 — SSD's matcher then
gives each of them one low-quality match at best.

Here an anchor set is, per feature map, a list of ``(w, h)`` in pixels.
:func:`fit_anchors` picks it from a pool of candidate shapes (sizes around each
map's stride × pixel aspect ratios) greedily, to maximise how many training
boxes have at least ``cap`` anchors at IoU ≥ 0.5 — with the real anchor grid,
so an anchor's position matters as well as its shape. The objective (a sum of
truncated counts) is monotone submodular, so the greedy set is within
1 − 1/e of the best set of that size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

AnchorSet = tuple[tuple[tuple[float, float], ...], ...]

# a candidate's size is mult × the map's stride (√(w·h) in pixels), its pixel
# aspect ratio w/h one of RATIOS: 0.3 is a person seen level, 3.4 a car side-on
SIZE_MULTS = (0.6, 0.85, 1.2, 1.7, 2.4)
# a stride-4 map (FPN's P2: anchors there are 8x its stride) may also hold the
# sizes of the stride-8 map's smallest anchors, at twice the positions
FINE_SIZE_MULTS = SIZE_MULTS + (3.4, 4.8)
RATIOS = (0.3, 0.42, 0.6, 0.85, 1.2, 1.7, 2.4, 3.4)


def grid_anchors(anchors: AnchorSet, grid_hw: Sequence[tuple[int, int]],
                 image_hw: tuple[int, int]) -> torch.Tensor:
    """``Tensor[N, 4]`` xyxy pixels, in the order torchvision's SSD lays them
    out: map by map, location by location (row-major), shape by shape."""
    h_img, w_img = image_hw
    out = []
    for (gh, gw), shapes in zip(grid_hw, anchors, strict=True):
        if not shapes:
            continue
        cy = (torch.arange(gh, dtype=torch.float32) + 0.5) / gh * h_img
        cx = (torch.arange(gw, dtype=torch.float32) + 0.5) / gw * w_img
        yy, xx = torch.meshgrid(cy, cx, indexing="ij")
        centre = torch.stack([xx.reshape(-1), yy.reshape(-1)], 1)
        half = torch.tensor([[min(w, w_img), min(h, h_img)] for w, h in shapes]) / 2
        c = centre[:, None, :]
        out.append(torch.cat([c - half, c + half], 2).reshape(-1, 4))
    return torch.cat(out) if out else torch.zeros(0, 4)


def box_iou(boxes1: torch.Tensor, boxes2: torch.Tensor) -> torch.Tensor:
    """``torchvision.ops.box_iou``'s numbers (the same float operations in the
    same order: equal bit for bit, tested), ``Tensor[N, M]`` for xyxy boxes.
    It works on coordinate columns where torchvision builds ``[N, M, 2]``
    corner pairs: for a training image's few boxes against the detector's
    28,130 anchors, ~1.1 ms against ~4 ms (2 threads): with torchvision's, most
    of a training step's matching time."""
    inter = box_intersection(boxes1, boxes2)
    x1, y1, x2, y2 = boxes2.unbind(1)
    bx1, by1, bx2, by2 = (c[:, None] for c in boxes1.unbind(1))
    return inter / ((bx2 - bx1) * (by2 - by1) + (x2 - x1) * (y2 - y1) - inter)


def box_intersection(boxes1: torch.Tensor, boxes2: torch.Tensor) -> torch.Tensor:
    """``Tensor[N, M]``: the area each of ``boxes1`` shares with each of
    ``boxes2`` (xyxy), on coordinate columns as :func:`box_iou` needs it."""
    x1, y1, x2, y2 = (c.contiguous() for c in boxes2.unbind(1))
    bx1, by1, bx2, by2 = (c[:, None] for c in boxes1.unbind(1))
    w = (torch.minimum(bx2, x2) - torch.maximum(bx1, x1)).clamp_(min=0)
    h = (torch.minimum(by2, y2) - torch.maximum(by1, y1)).clamp_(min=0)
    return w.mul_(h)


def positives(boxes: np.ndarray, anchors: torch.Tensor, iou: float = 0.5,
              chunk: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Per box: the number of anchors at IoU ≥ ``iou`` and the best IoU."""
    n = len(boxes)
    count, best = np.zeros(n, np.int32), np.zeros(n)
    if n == 0 or len(anchors) == 0:
        return count, best
    bt = torch.as_tensor(np.asarray(boxes, np.float32))
    for i in range(0, n, chunk):
        m = box_iou(bt[i:i + chunk], anchors)
        count[i:i + chunk] = (m >= iou).sum(1).numpy()
        best[i:i + chunk] = m.max(1).values.numpy()
    return count, best


def fit_anchors(boxes: np.ndarray, grid_hw: Sequence[tuple[int, int]],
                image_hw: tuple[int, int], n_anchors: int = 26, cap: int = 2,
                keep: AnchorSet | None = None) -> AnchorSet:
    """Greedy anchor set for ``boxes`` (xyxy pixels): every feature map gets at
    least one anchor (SSD's head wants one per map), the rest go wherever they
    add the most boxes with ``cap`` positives. Deterministic.

    With ``keep`` (per map, anchors already trained) those stay as they are,
    in their order, counted as chosen; ``n_anchors`` counts them too, and the
    new ones go only on the maps ``keep`` leaves empty: a trained detector
    grows a map without its other heads changing shape."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        raise ValueError("fit_anchors: no boxes to fit")
    n_maps = len(grid_hw)
    if n_anchors < n_maps:
        raise ValueError(f"fit_anchors: {n_anchors} anchors for {n_maps} feature maps")
    if keep is not None:
        if len(keep) != n_maps:
            raise ValueError(f"fit_anchors: keep has {len(keep)} maps, the grid {n_maps}")
        free = [k for k in range(n_maps) if not keep[k]]
        n_kept = sum(len(m) for m in keep)
        if not free or n_anchors - n_kept < len(free):
            raise ValueError(f"fit_anchors: {n_anchors} anchors, {n_kept} kept: "
                             f"nothing left for the {len(free)} empty maps")
    h_img, w_img = image_hw
    strides = [w_img / gw for _, gw in grid_hw]
    # IoU is at most the smaller area over the larger, so a shape can only reach
    # 0.5 with boxes of about its own area (a margin keeps float rounding out)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    cands, counts = [], []
    for k, stride in enumerate(strides):
        if keep is not None and k not in free:
            continue  # a kept map takes no new anchors
        for mult in FINE_SIZE_MULTS if stride <= 4.5 else SIZE_MULTS:
            for r in RATIOS:
                s = mult * stride
                w, h = s * math.sqrt(r), s / math.sqrt(r)
                if w > 1.1 * w_img or h > 1.1 * h_img:
                    continue
                one = tuple(((w, h),) if j == k else () for j in range(n_maps))
                cands.append((k, (round(w, 1), round(h, 1))))
                a = min(w, w_img) * min(h, h_img)
                near = (area >= 0.49 * a) & (area <= a / 0.49)
                count = np.zeros(len(boxes), np.int32)
                count[near] = positives(boxes[near], grid_anchors(one, grid_hw, image_hw))[0]
                counts.append(count)
    counts_arr = np.array(counts)
    maps = np.array([k for k, _ in cands])
    have = np.zeros(len(boxes), np.int64)
    chosen: list[int] = []
    per_map: list[list[tuple[float, float]]] = [[] for _ in range(n_maps)]
    if keep is not None:
        kept_anchors = grid_anchors(keep, grid_hw, image_hw)
        have[:] = positives(boxes, kept_anchors)[0] if len(kept_anchors) else 0
        per_map = [list(m) for m in keep]
        allowed_maps = np.isin(maps, free)
        n_new = n_anchors - n_kept
    else:
        allowed_maps = np.ones(len(cands), bool)
        n_new = n_anchors

    def pick(allowed: np.ndarray) -> None:
        gain = (np.minimum(have[None] + counts_arr, cap) - np.minimum(have, cap)[None]).sum(1)
        gain = np.where(allowed, gain, -1)
        gain[chosen] = -1
        j = int(np.argmax(gain))
        chosen.append(j)
        have[:] += counts_arr[j]

    empty = [k for k in range(n_maps) if not per_map[k]]
    for k in empty:
        pick(maps == k)
    for _ in range(n_new - len(empty)):
        pick(allowed_maps)
    for j in chosen:
        k, wh = cands[j]
        per_map[k].append(wh)
    return tuple(tuple(keep[k]) if keep is not None and keep[k] else  # their order is the head's
                 tuple(sorted(p, key=lambda wh: wh[0] * wh[1])) for k, p in enumerate(per_map))


def coverage_report(boxes: np.ndarray, anchors: torch.Tensor) -> dict:
    """``{"covered": share of boxes with an anchor at IoU ≥ 0.5, "mean_best_iou",
    "mean_positives"}`` — how well an anchor set fits a set of boxes."""
    count, best = positives(boxes, anchors)
    if len(count) == 0:
        return {"covered": 0.0, "mean_best_iou": 0.0, "mean_positives": 0.0}
    return {"covered": round(float(np.mean(best >= 0.5)), 4),
            "mean_best_iou": round(float(np.mean(best)), 4),
            "mean_positives": round(float(np.mean(count)), 3)}
