"""Pixel anchors fitted to boxes (perception.detectors.anchors) and their use in ssd-vgg."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from perception.detectors.anchors import (
    box_iou,
    coverage_report,
    fit_anchors,
    grid_anchors,
    positives,
)
from perception.detectors.ssd_vgg import (
    SSDVGGConfig,
    SSDVGGDetector,
    build_model,
    feature_grid_hw,
    load_checkpoint,
    model_anchors,
    save_checkpoint,
)

TINY = SSDVGGConfig(widths=(8, 8, 8, 8, 8), extra_width=8)
HW = (240, 420)


def tall_boxes(n=300, w=8.0, h=24.0, seed=0):
    """Person-like boxes (w/h 0.33) scattered over the image."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, HW[1] - w, n)
    y = rng.uniform(0, HW[0] - h, n)
    return np.stack([x, y, x + w, y + h], 1)


def test_grid_anchors_are_the_models_anchors_in_order():
    grid = feature_grid_hw(TINY)
    assert grid == [(30, 53), (15, 27), (8, 14), (4, 7), (2, 4)]
    wh = (((6.0, 16.0), (20.0, 10.0)), ((30.0, 20.0),), ((60.0, 40.0),), ((120.0, 80.0),),
          ((300.0, 200.0), (500.0, 100.0)))
    cfg = replace(TINY, anchor_wh_px=wh)
    ours = grid_anchors(wh, grid, HW)
    theirs = model_anchors(cfg)
    assert ours.shape == theirs.shape == (30 * 53 * 2 + 15 * 27 + 8 * 14 + 4 * 7 + 2 * 4 * 2, 4)
    # the 500 px wide anchor is clipped to the image width, as torchvision clips
    assert torch.allclose(ours, theirs, atol=1e-3)
    first = theirs[0]  # map 0, location (0, 0), shape 6 x 16 centred on the first cell
    cx, cy = 0.5 / 53 * 420, 0.5 / 30 * 240
    assert torch.allclose(first, torch.tensor([cx - 3, cy - 8, cx + 3, cy + 8]), atol=1e-3)
    head = build_model(cfg).head.classification_head.module_list
    assert [m.out_channels // 3 for m in head] == [2, 1, 1, 1, 2]


def test_positives_counts_and_best_iou():
    anchors = torch.tensor([[0.0, 0, 10, 10], [0, 0, 10, 20], [100, 100, 110, 110]])
    boxes = np.array([[0.0, 0, 10, 10], [200, 200, 210, 210]])
    count, best = positives(boxes, anchors)
    assert count.tolist() == [2, 0]  # IoU 1 and 0.5 (half of the 10 x 20 anchor)
    assert best[0] == pytest.approx(1.0) and best[1] == 0.0
    assert coverage_report(boxes, anchors) == {"covered": 0.5, "mean_best_iou": 0.5,
                                               "mean_positives": 1.0}


def test_box_iou_is_torchvisions_bit_for_bit():
    from torchvision.ops import box_iou as tv_box_iou

    anchors = model_anchors(TINY)
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(40, 2, generator=g) * torch.tensor([400.0, 220])
    wh = torch.rand(40, 2, generator=g) * torch.tensor([80.0, 60])
    wh[:3, 0] = 0  # zero-width boxes
    boxes = torch.cat([xy, xy + wh], 1)
    ours = box_iou(boxes, anchors)
    assert ours.shape == (40, len(anchors)) and bool((ours > 0).any())
    assert torch.equal(ours, tv_box_iou(boxes, anchors))
    assert torch.equal(box_iou(anchors[:50], boxes), tv_box_iou(anchors[:50], boxes))


def test_only_boxes_of_about_an_anchors_area_reach_iou_half():
    """fit_anchors counts a shape's positives only among boxes within 0.49–1/0.49
    of its area; with the real grid no box outside that band reaches IoU 0.5."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, [400, 220], size=(4000, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(2, 60, size=(4000, 2))], 1)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    grid = feature_grid_hw(TINY)
    for w, h in ((6.0, 16.0), (20.0, 10.0), (34.0, 34.0)):
        count, _ = positives(boxes, grid_anchors((((w, h),), (), (), (), ()), grid, HW))
        a = w * h
        near = (area >= 0.49 * a) & (area <= a / 0.49)
        assert count[near].sum() > 0 and count[~near].sum() == 0


def test_fit_anchors_covers_tall_boxes_torchvision_anchors_miss():
    boxes = tall_boxes()
    grid = feature_grid_hw(TINY)
    default = coverage_report(boxes, model_anchors(TINY))
    wh = fit_anchors(boxes, grid, HW, n_anchors=8)
    assert len(wh) == 5 and all(len(m) >= 1 for m in wh) and sum(map(len, wh)) == 8
    fitted = coverage_report(boxes, grid_anchors(wh, grid, HW))
    # torchvision's tallest anchor at 420 x 240 is only 1.7 : 1 in pixels
    assert default["covered"] < 0.3
    assert fitted["covered"] > default["covered"] + 0.3
    # the stride-8 map's best shape is a tall one, near the boxes' 8 x 24
    w, h = max(wh[0], key=lambda s: positives(boxes, grid_anchors(
        ((s,), (), (), (), ()), grid, HW))[0].sum())
    assert h / w > 2 and 120 < w * h < 300
    assert fit_anchors(boxes, grid, HW, n_anchors=8) == wh  # deterministic


def test_fit_anchors_bad_input():
    grid = feature_grid_hw(TINY)
    with pytest.raises(ValueError, match="no boxes"):
        fit_anchors(np.zeros((0, 4)), grid, HW)
    with pytest.raises(ValueError, match="3 anchors for 5 feature maps"):
        fit_anchors(tall_boxes(10), grid, HW, n_anchors=3)


def test_fit_anchors_keeps_trained_anchors_and_fills_only_the_empty_map():
    """A five-map detector growing a stride-4 map: the five keep their anchors in
    their order (the heads' output channels), the new ones all go on the sixth."""
    fine = replace(TINY, fine_width=8)
    grid = feature_grid_hw(fine)
    assert grid == [(30, 53), (15, 27), (8, 14), (4, 7), (2, 4), (60, 105)]
    boxes = tall_boxes(300, w=5.0, h=12.0)
    kept = (((30.0, 20.0), (6.0, 16.0)), ((30.0, 20.0),), ((60.0, 40.0),), ((120.0, 80.0),),
            ((300.0, 200.0),))  # not sorted by area: the order must survive
    wh = fit_anchors(boxes, grid, HW, n_anchors=9, keep=(*kept, ()))
    assert wh[:5] == kept and len(wh[5]) == 3
    before = coverage_report(boxes, grid_anchors((*kept, ()), grid, HW))
    after = coverage_report(boxes, grid_anchors(wh, grid, HW))
    # at twice the stride-8 map's positions a 5 x 12 box finds a close anchor
    assert after["mean_best_iou"] > before["mean_best_iou"] + 0.1
    assert min(w * h for w, h in wh[5]) < 100
    with pytest.raises(ValueError, match="nothing left"):
        fit_anchors(boxes, grid, HW, n_anchors=6, keep=(*kept, ()))
    with pytest.raises(ValueError, match="keep has 5 maps"):
        fit_anchors(boxes, grid, HW, n_anchors=9, keep=kept)
    with pytest.raises(ValueError, match="needs pixel anchors"):
        build_model(fine)
    with pytest.raises(ValueError, match="5 feature maps, the backbone has 6"):
        build_model(replace(fine, anchor_wh_px=kept))


def test_fitted_anchors_round_trip_and_bad_anchor_config(tmp_path):
    wh = fit_anchors(tall_boxes(50), feature_grid_hw(TINY), HW, n_anchors=7)
    cfg = replace(TINY, anchor_wh_px=wh)
    path = save_checkpoint(tmp_path / "m.pt", build_model(cfg), cfg, {})
    model, loaded, _ = load_checkpoint(path)
    assert loaded.anchor_wh_px == wh and loaded == cfg
    assert torch.allclose(model_anchors(loaded), model_anchors(cfg))
    assert isinstance(SSDVGGDetector(checkpoint=path).detect(np.zeros((*HW, 3), np.uint8)), list)
    # a checkpoint whose anchor list lost a map is one clear error naming the file
    blob = torch.load(path, weights_only=True)
    blob["config"]["anchor_wh_px"] = blob["config"]["anchor_wh_px"][:4]
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(Exception, match=r"bad\.pt: checkpoint does not match.*5"):
        SSDVGGDetector(checkpoint=tmp_path / "bad.pt")
    # checkpoints from before fitted anchors have none and keep torchvision's
    assert SSDVGGConfig.from_dict({"widths": [8] * 5}).anchor_wh_px is None
