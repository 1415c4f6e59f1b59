"""Detector interface, ssd-vgg training/checkpoints/ONNX, calibration, HOG."""

import io
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from perception.detectors import registry as detection
from perception.detectors.calibration import (
    IsotonicCalibration,
    TemperatureCalibration,
    calibration_from_dict,
    expected_calibration_error,
    match_detections,
)
from perception.detectors.registry import Detection, DetectorError, ground_truth_confidence
from perception.detectors.ssd_vgg import SSDVGGConfig, SSDVGGDetector, build_model, save_checkpoint
from perception.training.coco import CocoDetectionDataset, DatasetError, coco_dict, write_coco

TINY = SSDVGGConfig(widths=(8, 8, 8, 8, 8), extra_width=8)
PIXEL_ANCHORS = (((6.0, 16.0), (20.0, 10.0)), ((30.0, 20.0),), ((60.0, 40.0),),
                 ((120.0, 80.0),), ((300.0, 200.0),))
# with a stride-4 map after the five, as --fine-width builds it
FINE = replace(TINY, top_down=True, fine_width=8,
               anchor_wh_px=(*PIXEL_ANCHORS, ((4.0, 10.0), (12.0, 6.0))))


def synthetic_dataset(root, n=12, seed=0):
    """Red wide boxes ('car') and blue tall boxes ('person') on grey noise."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    splits = {"train": ([], []), "val": ([], [])}
    ann_id = 1
    for i in range(n):
        split = "val" if i % 4 == 3 else "train"
        im = rng.integers(90, 140, size=(240, 420, 3), dtype=np.uint8)
        images, anns = splits[split]
        for _ in range(int(rng.integers(0, 3))):
            cls = int(rng.integers(1, 3))
            w, h = (80, 40) if cls == 1 else (24, 64)
            x, y = int(rng.integers(0, 420 - w)), int(rng.integers(0, 240 - h))
            im[y:y + h, x:x + w] = (220, 30, 30) if cls == 1 else (30, 30, 220)
            anns.append({"id": ann_id, "image_id": i + 1, "category_id": cls,
                         "bbox": [x, y, w, h], "area": w * h, "iscrowd": 0,
                         "distance_m": float(rng.uniform(5, 55))})
            ann_id += 1
        if i % 3 == 0:  # a speck of a far person: ignored, as the dataset builder marks it
            anns.append({"id": ann_id, "image_id": i + 1, "category_id": 2,
                         "bbox": [400, 10, 2, 4], "area": 8, "iscrowd": 1,
                         "distance_m": 58.0})
            ann_id += 1
        name = f"{i:04d}.png"
        Image.fromarray(im).save(root / "images" / name)
        images.append({"id": i + 1, "file_name": name, "width": 420, "height": 240})
    for split, (images, anns) in splits.items():
        write_coco(root / f"{split}.json", coco_dict(("car", "person"), images, anns))
    return root


def test_registry_and_bad_inputs():
    assert {"ssd-vgg", "hog-person", "onnx"} <= set(detection.available())
    with pytest.raises(DetectorError, match="unknown detector"):
        detection.create("yolo")
    det = SSDVGGDetector(model=build_model(TINY).eval(), config=TINY)
    for bad in (np.zeros((240, 420), np.uint8), np.zeros((240, 420, 3), np.float32),
                np.zeros((100, 420, 3), np.uint8), [[1, 2, 3]]):
        with pytest.raises(ValueError):
            det.detect(bad)
    out = det.detect(np.zeros((240, 420, 3), np.uint8))
    assert isinstance(out, list)
    for d in out:
        x1, y1, x2, y2 = d.box_xyxy
        assert 0 <= x1 < x2 <= 420 and 0 <= y1 < y2 <= 240 and 0 <= d.score <= 1
    assert det.detect_batch([]) == []
    with pytest.raises(DetectorError, match="backend must be one of auto, onnxruntime, torch"):
        SSDVGGDetector(model=build_model(TINY).eval(), config=TINY, backend="tensorrt")


@pytest.mark.parametrize("base", [TINY, replace(TINY, top_down=True), FINE],
                         ids=["plain", "top_down", "fine"])
def test_frozen_ssd_gives_torchvision_ssd_detections(base):
    """detect() runs FrozenSSD (BatchNorm folded, channels-last, candidates-only
    decoding): the boxes, scores and labels must be SSD.forward's in eval mode.
    (In PyTorch: an untrained net ties scores to 1e-6, and onnxruntime's float
    rounding breaks NMS's ties otherwise. Its graph is checked against this
    one on the shipped detector, in tests/test_shipped_models.py.)"""
    torch.manual_seed(0)
    config = replace(base, box_voting_iou=None)
    model = build_model(config)
    for m in model.modules():  # BatchNorm with non-trivial statistics to fold
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    model.eval()
    det = SSDVGGDetector(model=model, config=config, calibrate=False, backend="torch")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (240, 420, 3), dtype=np.uint8) for _ in range(3)]
    frames[2].setflags(write=False)  # e.g. a decoded video buffer
    with torch.no_grad():
        ref = model([torch.from_numpy(f.copy()).permute(2, 0, 1).float() / 255 for f in frames])
    got = det.detect_batch(frames)
    assert sum(len(r["scores"]) for r in ref) >= 30  # an untrained net: many candidates
    for r, dets in zip(ref, got, strict=True):
        assert [det.classes[int(k) - 1] for k in r["labels"]] == [d.label for d in dets]
        np.testing.assert_allclose([d.score for d in dets], r["scores"].numpy(), atol=1e-5)
        np.testing.assert_allclose([d.box_xyxy for d in dets],
                                   r["boxes"].numpy().clip(0, [420, 240, 420, 240]), atol=1e-3)
    model.head.classification_head.module_list[0].bias.data += 5.0  # a copy was frozen
    np.testing.assert_allclose([d.score for d in det.detect(frames[0])],
                               [d.score for d in got[0]], atol=1e-5)


def test_vote_boxes_is_the_score_weighted_mean_of_overlapping_candidates():
    from perception.detectors.ssd_decode import vote_boxes

    boxes = torch.tensor([[10.0, 10, 20, 30], [12, 10, 22, 30], [10, 15, 20, 35],
                          [100, 100, 110, 120], [11, 10, 21, 30]])
    scores = torch.tensor([0.9, 0.3, 0.6, 0.8, 0.5])
    labels = torch.tensor([1, 1, 1, 1, 2])
    keep = torch.tensor([0, 3])
    got = vote_boxes(boxes[keep], labels[keep], boxes, scores, labels, 0.5)
    # box 0 meets 1 (IoU 0.67) and 2 (0.6); 4 overlaps it but is another class;
    # box 3 meets nothing but itself
    want0 = (0.9 * boxes[0] + 0.3 * boxes[1] + 0.6 * boxes[2]) / 1.8
    torch.testing.assert_close(got, torch.stack([want0, boxes[3]]))
    # at IoU 0.65 box 2 (0.6) is out
    got = vote_boxes(boxes[:1], labels[:1], boxes, scores, labels, 0.65)
    torch.testing.assert_close(got[0], (0.9 * boxes[0] + 0.3 * boxes[1]) / 1.2)


def test_box_voting_moves_boxes_only():
    torch.manual_seed(0)
    model = build_model(TINY).eval()
    voted = SSDVGGDetector(model=model, config=TINY, calibrate=False)
    assert voted.config.box_voting_iou == 0.5  # the default
    plain = SSDVGGDetector(model=model, config=replace(TINY, box_voting_iou=None),
                           calibrate=False)
    image = np.random.default_rng(1).integers(0, 256, (240, 420, 3), dtype=np.uint8)
    a, b = voted.detect(image), plain.detect(image)
    assert len(a) == len(b) >= 10
    assert [d.label for d in a] == [d.label for d in b]
    assert [d.score for d in a] == [d.score for d in b]
    moved = [np.abs(np.subtract(da.box_xyxy, db.box_xyxy)).max()
             for da, db in zip(a, b, strict=True)]
    assert max(moved) > 0.5  # an untrained net's candidates crowd: voting moves some
    for d in a:
        x1, y1, x2, y2 = d.box_xyxy
        assert 0 <= x1 < x2 <= 420 and 0 <= y1 < y2 <= 240
    with pytest.raises(ValueError, match="box_voting_iou"):
        SSDVGGDetector(model=model, config=replace(TINY, box_voting_iou=1.5))
    # a checkpoint's config from before voting (calibrated without it) keeps it off
    from dataclasses import asdict

    old = {k: v for k, v in asdict(TINY).items() if k != "box_voting_iou"}
    assert SSDVGGConfig.from_dict(old).box_voting_iou is None
    assert SSDVGGConfig.from_dict(asdict(TINY)).box_voting_iou == 0.5


def test_ground_truth_confidence_rule():
    dets = [Detection("car", 0.8, (0, 0, 10, 10)), Detection("car", 0.95, (50, 50, 60, 60)),
            Detection("person", 0.99, (0, 0, 10, 10))]
    assert ground_truth_confidence(dets, "car", (0, 0, 10, 11)) == 0.8
    assert ground_truth_confidence(dets, "car", (100, 100, 110, 110)) == 0.0


def test_training_reduces_loss_and_checkpoint_round_trips(tmp_path):
    from perception.training.train_detector import TrainConfig, train

    data = synthetic_dataset(tmp_path / "data")
    out = tmp_path / "model.pt"
    cfg = TrainConfig(data=str(data), out=str(out), epochs=6, batch_size=3, lr=5e-3,
                      widths=TINY.widths, extra_width=TINY.extra_width, calibration="isotonic")
    result = train(cfg, progress=False, command="test")
    log = result["train_config"]
    assert log["epochs"] == 6
    rows = json.loads(out.with_suffix(".json").read_text())
    assert rows["classes"] == ["car", "person"] and "overall" in rows["metrics"]
    meta_log = [r["loss"] for r in SSDVGGDetector(checkpoint=out).meta["log"]]
    assert meta_log[-1] < meta_log[0] * 0.8  # it learns
    det = SSDVGGDetector(checkpoint=out)
    assert det.classes == ("car", "person") and det.calibration is not None
    assert det.meta["command"] == "test" and "ece_before" in det.meta
    # anchors fitted to the train boxes by default, and they cover them at
    # least as well as torchvision's relative scales x aspect ratios
    assert det.config.anchor_wh_px is not None and rows["anchors"]["per_map"]
    cov = rows["anchors"]
    assert cov["train_coverage"]["covered"] >= cov["train_coverage_torchvision"]["covered"]
    # held-out ECE (one val world here: 2-fold by image), not the in-sample fit
    assert "2-fold" in det.meta["ece_after_method"]
    # the calibration works: held out, its error is below the raw scores' (an
    # untrained net's scores are far from calibrated); that it is held out is
    # test_cross_fitted_calibration_is_held_out's
    assert "ece_after_in_sample" in det.meta
    assert 0 <= det.meta["ece_after"] < det.meta["ece_before"] - 0.05, det.meta
    assert out.with_suffix(".reliability.png").stat().st_size > 5000
    # PR curves and each target's confidence against distance and visibility
    assert out.with_suffix(".pr.png").stat().st_size > 5000
    assert out.with_suffix(".score_vs_distance.png").stat().st_size > 5000
    # resume: a finished state resumes to nothing new and gives the same model
    result2 = train(cfg, progress=False, command="test")
    assert result2["metrics"] == result["metrics"]
    # a damaged state is one clear error naming it, not a traceback from torch
    state = out.with_suffix(".state.pt")
    state.write_bytes(b"")
    with pytest.raises(ValueError, match=r"\.state\.pt: unreadable training state \(the file is "
                                         r"empty\); delete it"):
        train(cfg, progress=False)
    # bench detector --data: the shipped calibration's own error on that set; on
    # the val split it was fitted on, that is the in-sample error training saw
    from vantage.bench.bench_detector import bench_detector

    bench = bench_detector(str(out), data=str(data), frames=3)
    assert bench["ece_checkpoint_calibration"] == pytest.approx(
        det.meta["ece_after_in_sample"], abs=0.02)
    assert bench["map50"] == pytest.approx(rows["metrics"]["overall"]["map50"], abs=0.02)
    assert list(bench["map50_within_30m_by_world"]) == ["0"]  # the synthetic set: one world
    # timed as it runs by default on a CPU, and in PyTorch beside it
    assert bench["backend"] == "onnxruntime" and bench["torch_backend"]["fps"] > 0
    # the machine's yardstick, timed before and after the detector
    ref = bench["reference_resnet18_ms"]
    assert ref["frames"] == 6 and 0 < ref["p50"] <= ref["p95"]
    assert set(bench["map50_within_30m_per_class"]) <= {"car", "person"}
    fp = bench["confident_false_positives"]
    assert fp["scores"] == "calibrated" and fp["images"] == 3 and set(fp["car"]) == {"0.5", "0.9"}
    # with no --data, the dataset the checkpoint was trained on (its metadata says which)
    assert str(data) in bench_detector(str(out), frames=3)["quality_source"]


def test_warm_start_grows_a_stride4_map(tmp_path):
    """--init with --fine-width: a five-map checkpoint keeps its weights and
    anchors, and gains the stride-4 map, its anchors fitted beside the kept."""
    from perception.detectors.ssd_vgg import load_checkpoint
    from perception.training.train_detector import TrainConfig, train

    data = synthetic_dataset(tmp_path / "data")
    base_cfg = replace(TINY, anchor_wh_px=PIXEL_ANCHORS)
    torch.manual_seed(1)  # training builds its model from seed 0: another draw
    base = build_model(base_cfg)
    init = save_checkpoint(tmp_path / "base.pt", base, base_cfg, {}, half=False)
    cfg = TrainConfig(data=str(data), out=str(tmp_path / "grown.pt"), epochs=1, batch_size=3,
                      lr=1e-4, widths=TINY.widths, extra_width=TINY.extra_width,
                      top_down=False, init=str(init), fine_width=8, n_anchors=8,
                      max_steps_per_epoch=1, calibration="none")
    train(cfg, progress=False, command="test")
    model, grown, _ = load_checkpoint(tmp_path / "grown.pt")
    assert grown.fine_width == 8 and grown.anchor_wh_px[:5] == PIXEL_ANCHORS
    assert len(grown.anchor_wh_px[5]) == 2
    assert len(model.head.classification_head.module_list) == 6
    # one Adam step at lr ≤ 1e-4 moves each weight by at most 1e-4 (fp16 saving
    # by 1e-3 of it): the five maps' weights are the checkpoint's, not a new draw
    for name in ("block1.0.weight", "conv67.0.weight"):
        a, b = model.backbone.state_dict()[name], base.backbone.state_dict()[name]
        assert torch.allclose(a, b, atol=1e-3) and a.std() > 0.05
    with pytest.raises(ValueError, match="needs more"):
        train(cfg.model_copy(update={"n_anchors": 6, "out": str(tmp_path / "b.pt")}),
              progress=False, command="test")


def _batch(n=4, seed=0):
    """Random uint8 frames and boxes (the last image has none)."""
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(n, 240, 420, 3), dtype=np.uint8)
    boxes = []
    for k in range(n):
        xy = rng.uniform(0, 1, size=(3 if k < n - 1 else 0, 2)) * [380, 200]
        wh = rng.uniform(4, 100, size=xy.shape)
        boxes.append(np.concatenate([xy, np.minimum(xy + wh, [419, 239])], 1).astype(np.float32))
    labels = [torch.from_numpy(rng.integers(1, 3, size=len(b))) for b in boxes]
    return images, boxes, labels


def _augmented(config=TINY):
    """A tiny model in training mode and an augmented ``_batch`` with its targets."""
    import random

    from perception.training.train_detector import TrainConfig, augment_batch

    torch.manual_seed(0)
    model = build_model(config).train()
    images, boxes, labels = _batch()
    mean, std = torch.tensor(config.image_mean), torch.tensor(config.image_std)
    x, b = augment_batch(images, boxes, random.Random(0), TrainConfig(data="unused"), mean, std)
    return model, x, [{"boxes": bb, "labels": lab} for bb, lab in zip(b, labels, strict=True)]


def test_augment_batch_is_the_per_image_jitter_in_channels_last():
    import random

    from perception.training.train_detector import TrainConfig, augment_batch

    images, boxes, _ = _batch(n=6)
    mean, std = torch.tensor(TINY.image_mean), torch.tensor(TINY.image_std)
    cfg = TrainConfig(data="unused", photometric=0.3)
    x, got = augment_batch(images, boxes, random.Random(3), cfg, mean, std)
    assert x.shape == (6, 3, 240, 420) and x.is_contiguous(memory_format=torch.channels_last)
    rng, flips = random.Random(3), 0
    for k in range(6):  # the same draws, one image at a time, as the docstring says
        ref = torch.from_numpy(images[k]).permute(2, 0, 1).float() / 255
        b = torch.from_numpy(boxes[k])
        if rng.random() < 0.5:
            flips += 1
            ref = ref.flip(2)
            b = torch.stack([420 - b[:, 2], b[:, 1], 420 - b[:, 0], b[:, 3]], 1)
        gain, contrast, sat = (1 + rng.uniform(-0.3, 0.3) for _ in range(3))
        ref = (ref - ref.mean()) * contrast + ref.mean()
        gray = ref.mean(0, keepdim=True)
        ref = ((ref - gray) * sat + gray).mul(gain).clamp(0, 1)
        ref = (ref - mean[:, None, None]) / std[:, None, None]
        torch.testing.assert_close(x[k], ref, atol=1e-5, rtol=0)
        assert torch.equal(got[k], b)
    assert 0 < flips < 6
    plain = TrainConfig(data="unused", photometric=0.0, flip=False)
    x0, b0 = augment_batch(images, boxes, random.Random(0), plain, mean, std)
    torch.testing.assert_close(x0[1], (torch.from_numpy(images[1]).permute(2, 0, 1) / 255
                                       - mean[:, None, None]) / std[:, None, None])
    assert torch.equal(b0[0], torch.from_numpy(boxes[0]))


def test_match_anchors_is_ssds_matcher_and_topk_gives_small_boxes_more():
    from torchvision.models.detection._utils import SSDMatcher
    from torchvision.ops import box_iou

    from perception.training.train_detector import MATCH_FLOOR_IOU, match_anchors

    # a stride-8 grid of three shapes, a person between its centres, two overlapping cars
    cy, cx = torch.meshgrid(torch.arange(4.0, 240, 8), torch.arange(4.0, 420, 8), indexing="ij")
    c = torch.stack([cx.flatten(), cy.flatten()], 1).repeat_interleave(3, 0)
    wh = torch.tensor([[6.0, 16], [20, 10], [40, 30]]).repeat(len(c) // 3, 1)
    anchors = torch.cat([c - wh / 2, c + wh / 2], 1)
    boxes = torch.tensor([[10.0, 10, 16, 25], [100, 100, 160, 140], [105, 102, 150, 139]])
    iou = box_iou(boxes, anchors)
    assert torch.equal(match_anchors(iou, 1), SSDMatcher(0.5)(iou))
    got = match_anchors(iou, 4)
    vals, best_box = iou.max(0)
    for j in range(len(boxes)):
        top = iou[j].topk(4)
        for v, a in zip(top.values, top.indices, strict=True):
            if v >= MATCH_FLOOR_IOU:
                assert got[a] >= 0
        best = iou[j].argmax()
        if (iou.argmax(1) == best).sum() == 1:  # SSD's rule: a box's best anchor is its own
            assert got[best] == j
    extra = (got >= 0) & (match_anchors(iou, 1) < 0)
    assert extra.any() and torch.equal(got[extra], best_box[extra])
    assert (got >= 0).sum() > (match_anchors(iou, 1) >= 0).sum()


@pytest.mark.parametrize("cfg", [TINY, replace(TINY, top_down=True), FINE],
                         ids=["plain", "top_down", "fine"])
def test_ssd_losses_are_torchvisions_training_losses(cfg):
    import random

    from perception.training.train_detector import TrainConfig, augment_batch, ssd_losses

    torch.manual_seed(0)
    model = build_model(cfg).train()
    images, boxes, labels = _batch()
    mean, std = torch.tensor(cfg.image_mean), torch.tensor(cfg.image_std)
    x, b = augment_batch(images, boxes, random.Random(0), TrainConfig(data="unused"), mean, std)
    targets = [{"boxes": bb, "labels": lab} for bb, lab in zip(b, labels, strict=True)]
    ours = ssd_losses(model, x, targets)
    grads = torch.autograd.grad(sum(ours.values()), list(model.parameters()))
    # torchvision's own path: the un-normalised images through SSD's transform
    theirs = model([(xi * std[:, None, None] + mean[:, None, None]) for xi in x], targets)
    their_grads = torch.autograd.grad(sum(theirs.values()), list(model.parameters()))
    for k in ("bbox_regression", "classification"):
        torch.testing.assert_close(ours[k], theirs[k], rtol=1e-5, atol=1e-5)
    for g, h in zip(grads, their_grads, strict=True):
        torch.testing.assert_close(g, h, rtol=1e-3, atol=1e-4)  # conv order: NHWC vs NCHW
    more = ssd_losses(model, x, targets, match_topk=4)  # more positives, another loss
    assert more["bbox_regression"].item() != pytest.approx(ours["bbox_regression"].item())


def test_diou_term_is_the_positives_distance_iou_loss():
    from torchvision.models.detection.image_list import ImageList

    from perception.detectors.anchors import box_iou
    from perception.training.train_detector import match_anchors, ssd_losses

    model, x, targets = _augmented()
    plain = ssd_losses(model, x, targets, 4)
    with_diou = ssd_losses(model, x, targets, 4, diou_weight=2.0)
    torch.testing.assert_close(with_diou["classification"], plain["classification"])
    # by hand: 1 - IoU + (centre distance / enclosing diagonal)^2 of each positive's
    # decoded box against its box, summed, over the number of positives
    with torch.no_grad():
        feats = list(model.backbone(x).values())
        reg = model.head(feats)["bbox_regression"]
        anchors = model.anchor_generator(ImageList(x, [tuple(x.shape[-2:])] * len(x)), feats)
    total, n = 0.0, 0
    for t, r, a in zip(targets, reg, anchors, strict=True):
        if t["boxes"].numel() == 0:
            continue
        matched = match_anchors(box_iou(t["boxes"], a), 4)
        fg = torch.where(matched >= 0)[0]
        p = model.box_coder.decode_single(r[fg], a[fg]).double()
        g = t["boxes"][matched[fg]].double()
        inter = ((torch.minimum(p[:, 2:], g[:, 2:]) - torch.maximum(p[:, :2], g[:, :2]))
                 .clamp(min=0).prod(1))
        union = (p[:, 2:] - p[:, :2]).prod(1) + (g[:, 2:] - g[:, :2]).prod(1) - inter
        centre = ((p[:, :2] + p[:, 2:]) / 2 - (g[:, :2] + g[:, 2:]) / 2).pow(2).sum(1)
        diag = (torch.maximum(p[:, 2:], g[:, 2:]) - torch.minimum(p[:, :2], g[:, :2])).pow(2).sum(1)
        total += float((1 - inter / union + centre / diag).sum())
        n += fg.numel()
    assert n > 0
    extra = (with_diou["bbox_regression"] - plain["bbox_regression"]).item()
    assert extra == pytest.approx(2.0 * total / n, rel=1e-4)
    with_diou["bbox_regression"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_focal_loss_is_every_anchors_cross_entropy_down_weighted():
    from perception.training.train_detector import background_prior, ssd_losses

    model, x, targets = _augmented()
    mined = ssd_losses(model, x, targets, 4)
    # gamma 0 is plain cross-entropy over every anchor: mining that keeps every
    # negative, where each image has a box (mining takes none from an empty image)
    model.neg_to_pos_ratio = 10**9
    every = ssd_losses(model, x[:3], targets[:3], 4)
    model.neg_to_pos_ratio = 3
    flat = ssd_losses(model, x[:3], targets[:3], 4, "focal", 0.0)
    torch.testing.assert_close(flat["classification"], every["classification"])
    torch.testing.assert_close(flat["bbox_regression"], every["bbox_regression"])
    flat = ssd_losses(model, x, targets, 4, "focal", 0.0)
    torch.testing.assert_close(flat["bbox_regression"], mined["bbox_regression"])
    focal = ssd_losses(model, x, targets, 4, "focal", 2.0)
    assert 0 < focal["classification"] < flat["classification"]
    focal["classification"].backward()  # a loss the optimiser can follow
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    with pytest.raises(ValueError, match="cls_loss"):
        ssd_losses(model, x, targets, 4, "hinge")
    # RetinaNet's prior: every anchor starts at ~1 % for the objects
    background_prior(model)
    with torch.no_grad():
        logits = model.head(list(model.backbone(x).values()))["cls_logits"]
    p_objects = logits.softmax(-1)[..., 1:].sum(-1)
    assert 0.003 < float(p_objects.median()) < 0.03
    # and from there it learns: a few Adam steps on the batch lower the loss
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    seen = []
    for _ in range(15):
        loss = sum(ssd_losses(model, x, targets, 4, "focal", 2.0).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        seen.append(loss.item())
    assert seen[-1] < 0.7 * seen[0]


def test_ignored_regions_are_neither_objects_nor_background():
    import random

    from torchvision.ops import box_iou

    from perception.detectors.ssd_vgg import model_anchors
    from perception.training.train_detector import (
        TrainConfig,
        augment_batch,
        crowd_target,
        ignored_anchors,
        match_anchors,
        ssd_losses,
    )

    anchors = model_anchors(TINY)
    speck = torch.tensor([[300.0, 50, 302, 54]])
    near = ignored_anchors(speck, anchors)
    # the anchors holding half the speck or more: small ones around it, none far off
    holds = ((torch.minimum(anchors[:, 2], speck[0, 2]) - torch.maximum(anchors[:, 0], speck[0, 0]))
             .clamp(min=0) * (torch.minimum(anchors[:, 3], speck[0, 3])
                              - torch.maximum(anchors[:, 1], speck[0, 1])).clamp(min=0))
    assert torch.equal(near, holds >= 4.0) and 0 < int(near.sum()) < len(anchors) // 20
    assert not ignored_anchors(torch.zeros(0, 4), anchors).any()

    torch.manual_seed(0)
    model = build_model(TINY).train()
    images, _, _ = _batch(n=2)
    boxes = [np.array([[20.0, 30, 100, 70], [40, 100, 64, 164]], np.float32)] * 2
    mean, std = torch.tensor(TINY.image_mean), torch.tensor(TINY.image_std)
    cfg = TrainConfig(data="unused", flip=False)
    x, b = augment_batch(images, boxes, random.Random(0), cfg, mean, std)
    labels = torch.tensor([1, 2])
    ignore = torch.tensor([[300.0, 50, 302, 54], [350, 150, 353, 160], [380, 200, 384, 210]])
    plain = [{"boxes": bb, "labels": labels} for bb in b]
    with_ignore = [{**t, "ignore": ignore} for t in plain]
    neutral = ignored_anchors(ignore, anchors) & (match_anchors(box_iou(b[0], anchors), 4) < 0)
    assert neutral.any()
    head = model.head

    class ConfidentPersonAtNeutral(torch.nn.Module):  # the net scoring the specks high
        def forward(self, features):
            out = head(features)
            logits = out["cls_logits"].clone()
            logits[:, neutral, 2] += 30.0
            return {**out, "cls_logits": logits}

    with torch.no_grad():
        base_plain, base_ign = ssd_losses(model, x, plain, 4), ssd_losses(model, x, with_ignore, 4)
        model.head = ConfidentPersonAtNeutral()
        hot_plain, hot_ign = ssd_losses(model, x, plain, 4), ssd_losses(model, x, with_ignore, 4)
        model.head = head
    # without the regions those scores are hard negatives; with them they cost nothing
    assert hot_plain["classification"] > base_plain["classification"] + 1.0
    torch.testing.assert_close(hot_ign["classification"], base_ign["classification"])
    for r in (base_ign, hot_ign, hot_plain):  # positives, and so box losses, unchanged
        torch.testing.assert_close(r["bbox_regression"], base_plain["bbox_regression"])
    # --crowd positive: the regions become boxes of their class
    target = {"labels": np.array([1, 2]), "ignore_labels": np.array([2, 2, 2])}
    both = torch.cat([b[0], ignore])
    assert crowd_target(both, 2, target, "ignore")["ignore"].shape == (3, 4)
    pos = crowd_target(both, 2, target, "positive")
    assert pos["labels"].tolist() == [1, 2, 2, 2, 2] and "ignore" not in pos


def test_zoom_batch_crops_scales_and_cuts_boxes():
    import random

    import cv2

    from perception.training.train_detector import TrainConfig, crowd_target, zoom_batch

    images, _, _ = _batch(n=3)
    boxes = [np.array([[10.0, 10, 30, 50], [200, 100, 240, 180], [400, 220, 419, 239]],
                      np.float32)] * 3
    state = random.Random(5).getstate()
    rng = random.Random(5)
    same, b0, inside0 = zoom_batch(images.copy(), boxes, rng, TrainConfig(data="unused"))
    assert rng.getstate() == state  # zoom 0: the recipe's random stream is untouched
    assert np.array_equal(same, images)
    assert all(np.array_equal(a, b) for a, b in zip(b0, boxes, strict=True))
    assert all(np.all(f == 1) for f in inside0)

    cfg = TrainConfig(data="unused", zoom=1.0, zoom_min_scale=0.5)
    out, got, inside = zoom_batch(images.copy(), boxes, random.Random(5), cfg)
    rng = random.Random(5)
    for k in range(3):  # the same draws, as the docstring says
        assert rng.random() < 1.0
        s = rng.uniform(0.5, 1.0)
        ch, cw = round(s * 240), round(s * 420)
        y0, x0 = rng.randint(0, 240 - ch), rng.randint(0, 420 - cw)
        ref = cv2.resize(images[k, y0:y0 + ch, x0:x0 + cw], (420, 240),
                         interpolation=cv2.INTER_LINEAR)
        assert np.array_equal(out[k], ref)
        b = boxes[k]
        c = np.clip(b, [x0, y0, x0, y0], [x0 + cw, y0 + ch, x0 + cw, y0 + ch])
        share = ((c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
                 / ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])))
        np.testing.assert_allclose(inside[k], share, rtol=1e-6)
        scale = np.tile([420 / cw, 240 / ch], 2)
        np.testing.assert_allclose(got[k], (c - [x0, y0, x0, y0]) * scale, rtol=1e-5)
        assert got[k].min() >= 0 and got[k][:, [0, 2]].max() <= 420
    # s = 1: the crop is the whole frame, the boxes stay as they were
    crop = TrainConfig(data="unused", zoom=1.0, zoom_min_scale=1.0)
    _, whole, _ = zoom_batch(images[:1].copy(), boxes[:1], random.Random(0), crop)
    np.testing.assert_allclose(whole[0], boxes[0], rtol=1e-6)

    # cut boxes: under half inside -> ignored region; wholly outside -> dropped
    target = {"labels": np.array([1, 2, 1]), "ignore_labels": np.array([2])}
    rows = torch.arange(16, dtype=torch.float32).reshape(4, 4)
    t = crowd_target(rows, 3, target, "ignore", np.array([1.0, 0.3, 0.0, 0.6], np.float32))
    assert t["labels"].tolist() == [1] and torch.equal(t["boxes"], rows[:1])
    assert torch.equal(t["ignore"], rows[[1, 3]])
    t = crowd_target(rows, 3, target, "positive", np.array([1.0, 0.3, 0.0, 0.6], np.float32))
    assert t["labels"].tolist() == [1, 2] and torch.equal(t["ignore"], rows[[1]])
    t = crowd_target(rows, 3, target, "ignore")  # no zoom: as before
    assert t["labels"].tolist() == [1, 2, 1] and torch.equal(t["ignore"], rows[3:])


def test_near_weight_draws_images_with_a_near_target_more_often(tmp_path):
    import random

    from perception.training.train_detector import TrainConfig, near_images, near_order

    data = CocoDetectionDataset(synthetic_dataset(tmp_path / "d", n=40), "train")
    near = near_images(data, 30.0)
    # by hand: a kept box within 30 m; the ignored speck at 58 m never counts
    expected = [any(not a["iscrowd"] and a["distance_m"] <= 30 for a in data.annotations(i))
                for i in range(len(data))]
    assert near.tolist() == expected and 0 < near.sum() < len(near)
    assert not near_images(data, 1.0).any()

    # weight 1: the plain shuffle of every image, the stream the recipe always drew
    order, ref = near_order(near, 1.0, random.Random(3)), list(range(len(near)))
    random.Random(3).shuffle(ref)
    assert order == ref

    # weight 4: as many draws as images, each near image ~4x as likely as a far one
    rng = random.Random(0)
    counts = np.zeros(len(near))
    for _ in range(500):
        drawn = near_order(near, 4.0, rng)
        assert len(drawn) == len(near)
        np.add.at(counts, drawn, 1)
    ratio = counts[near].mean() / counts[~near].mean()
    assert 3.6 < ratio < 4.4
    with pytest.raises(ValueError, match="near_weight"):
        TrainConfig(data="unused", near_weight=0.5)


def test_train_images_cache_and_resize(tmp_path):
    from PIL import Image

    from perception.training.train_detector import TrainImages

    data = synthetic_dataset(tmp_path / "data")
    ds = CocoDetectionDataset(data, "train")
    for mb in (0, 100):  # no cache, and a cache holding all
        imgs = TrainImages(ds, (240, 420), cache_mb=mb)
        for i in (0, 1, 0):
            assert np.array_equal(imgs.image(i), ds.load_image(i))
            assert np.array_equal(imgs.boxes(i), ds.target(i)["boxes"])
    # what the cache holds is not read again: image 0 survives its file's removal
    first = data / "images" / ds.images[0]["file_name"]
    kept = first.read_bytes()
    first.unlink()
    assert np.array_equal(imgs.image(0), np.asarray(Image.open(io.BytesIO(kept)).convert("RGB")))
    with pytest.raises(DatasetError):
        TrainImages(ds, (240, 420), cache_mb=0).image(0)
    first.write_bytes(kept)
    # a frame of another size is resized to the model's and its boxes scaled
    i = next(k for k in range(len(ds)) if len(ds.target(k)["boxes"]))
    path = data / "images" / ds.images[i]["file_name"]
    Image.open(path).resize((840, 480)).save(path)
    ds.images[i].update(width=840, height=480)
    imgs = TrainImages(ds, (240, 420), cache_mb=100)
    assert imgs.image(i).shape == (240, 420, 3)
    np.testing.assert_allclose(imgs.boxes(i), ds.target(i)["boxes"] / 2)


def test_corrupt_and_mismatched_checkpoints_are_one_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(DetectorError, match=r"bad\.pt: not a readable checkpoint \(not a PyTorch"):
        SSDVGGDetector(checkpoint=bad)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")  # torch raises an EOFError with no message for it
    with pytest.raises(DetectorError, match=r"empty\.pt: not a readable checkpoint \(the file is "
                                            r"empty\)"):
        SSDVGGDetector(checkpoint=empty)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(DetectorError, match="not an ssd-vgg checkpoint"):
        SSDVGGDetector(checkpoint=other)
    ok = tmp_path / "ok.pt"
    save_checkpoint(ok, build_model(TINY), TINY, {})
    blob = torch.load(ok, weights_only=True)
    blob["config"]["widths"] = [16, 16, 16, 16, 16]
    mismatched = tmp_path / "mismatch.pt"
    torch.save(blob, mismatched)
    with pytest.raises(DetectorError, match="does not match the ssd-vgg architecture"):
        SSDVGGDetector(checkpoint=mismatched)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(ok.read_bytes()[:len(ok.read_bytes()) // 2])  # a copy that stopped halfway
    with pytest.raises(DetectorError, match=r"cut\.pt: not a readable checkpoint \(truncated"):
        SSDVGGDetector(checkpoint=cut)
    with pytest.raises(DetectorError, match="no such checkpoint"):
        SSDVGGDetector(checkpoint=tmp_path / "missing.pt")


@pytest.mark.parametrize("cfg", [TINY, replace(TINY, anchor_wh_px=PIXEL_ANCHORS), FINE],
                         ids=["torchvision", "pixel", "fine"])
def test_onnx_export_matches_pytorch(tmp_path, cfg):
    from perception.detectors.onnx_detector import ONNXDetector, export_ssd_vgg

    torch.manual_seed(0)
    model = build_model(cfg)
    ckpt = save_checkpoint(tmp_path / "m.pt", model, cfg, {}, half=False)
    onnx_path = export_ssd_vgg(ckpt, tmp_path / "m.onnx")
    torch_det = SSDVGGDetector(checkpoint=ckpt)
    onnx_det = ONNXDetector(adapter=onnx_path.with_suffix(".yaml"))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, size=(240, 420, 3), dtype=np.uint8)
    def key(d):  # an untrained model ties scores: order ties by box
        return (d.label, round(d.score, 4), tuple(round(c, 1) for c in d.box_xyxy))

    a, b = sorted(torch_det.detect(image), key=key), sorted(onnx_det.detect(image), key=key)
    assert len(a) == len(b) > 0
    for da, db in zip(a, b, strict=True):
        assert da.label == db.label and abs(da.score - db.score) < 1e-4
        assert np.allclose(da.box_xyxy, db.box_xyxy, atol=1e-2)


def test_from_file_builds_each_detector_from_its_one_file(tmp_path):
    """What a command line or a config names (``--detector``, ``--detector-file``)
    builds every registered detector; the wrong file is one clear error."""
    from perception.detectors.onnx_detector import ONNXDetector, export_ssd_vgg
    from perception.detectors.registry import DetectorChoice, from_file

    ckpt = save_checkpoint(tmp_path / "m.pt", build_model(TINY), TINY, {}, half=False)
    adapter = export_ssd_vgg(ckpt, tmp_path / "m.onnx").with_suffix(".yaml")
    ssd = from_file("ssd-vgg", ckpt, threads=1)
    assert isinstance(ssd, SSDVGGDetector) and ssd.classes == TINY.classes
    onnx = from_file("onnx", adapter, threads=1)
    assert isinstance(onnx, ONNXDetector) and onnx.classes == TINY.classes
    image = np.random.default_rng(0).integers(0, 255, size=(240, 420, 3), dtype=np.uint8)
    assert [d.label for d in onnx.detect(image)] == [d.label for d in ssd.detect(image)]
    assert from_file("hog-person", threads=1).classes == ("person",)  # OpenCV's: no threads
    with pytest.raises(DetectorError, match="hog-person is built from no file, got m.yaml"):
        from_file("hog-person", "m.yaml")
    with pytest.raises(DetectorError, match="onnx needs its adapter file"):
        from_file("onnx")
    with pytest.raises(DetectorError, match="unknown detector 'yolo'; available: hog-person, "
                                            "onnx, ssd-vgg"):
        from_file("yolo", "y.pt")
    # in a config the default file is ssd-vgg's, and another detector's is its own
    assert DetectorChoice().checkpoint == "models/ssd_vgg.pt"
    assert DetectorChoice(detector="hog-person").checkpoint is None
    assert DetectorChoice(detector="onnx", checkpoint="a.yaml").checkpoint == "a.yaml"


def test_calibration_maths():
    rng = np.random.default_rng(0)
    s = rng.uniform(0.001, 0.999, 4000)
    logit = np.log(s / (1 - s))
    cases = [
        # over-confident logits (the usual case for deep nets): temperature 2.5
        (TemperatureCalibration.fit, rng.uniform(0, 1, 4000) < 1 / (1 + np.exp(-logit / 2.5))),
        # any monotone distortion: isotonic
        (IsotonicCalibration.fit, rng.uniform(0, 1, 4000) < s ** 3),
    ]
    for fit, y in cases:
        before = expected_calibration_error(s, y)
        cal = fit(s, y)
        after = expected_calibration_error(cal(s), y)
        assert after < before / 2 and after < 0.04, (fit, before, after)
        assert calibration_from_dict(cal.to_dict())(np.array([0.5])) == \
            pytest.approx(cal(np.array([0.5])))
        assert np.all(np.diff(cal(np.linspace(0, 1, 50))) >= -1e-12)  # monotone
    # perfectly calibrated scores have ~0 ECE; temperature stays ~1
    y2 = rng.uniform(0, 1, 20000) < (s2 := rng.uniform(0, 1, 20000))
    assert expected_calibration_error(s2, y2) < 0.02
    assert TemperatureCalibration.fit(s2, y2).temperature == pytest.approx(1.0, abs=0.1)
    assert TemperatureCalibration.fit(s, cases[0][1]).temperature == pytest.approx(2.5, rel=0.15)
    with pytest.raises(ValueError):
        TemperatureCalibration.fit([0.5], [True])
    with pytest.raises(ValueError):
        calibration_from_dict({"kind": "platt"})


def test_cross_fitted_calibration_is_held_out():
    from perception.training.train_detector import cross_fitted

    rng = np.random.default_rng(1)
    s = rng.uniform(0, 1, 3000)
    y = rng.uniform(0, 1, 3000) < s ** 2
    groups = np.arange(3000) % 3
    held = cross_fitted(IsotonicCalibration.fit, s, y, groups)
    in_sample = IsotonicCalibration.fit(s, y)(s)
    assert expected_calibration_error(held, y) < expected_calibration_error(s, y) / 2
    # isotonic regression fits its own sample better than unseen data
    assert expected_calibration_error(in_sample, y) <= expected_calibration_error(held, y)


def test_match_detections_greedy_by_score():
    truths = [("car", (0, 0, 10, 10))]
    dets = [Detection("car", 0.6, (0, 0, 10, 10)), Detection("car", 0.9, (1, 0, 10, 10)),
            Detection("person", 0.99, (0, 0, 10, 10))]
    assert match_detections(dets, truths) == [False, True, False]


def test_per_world_map_and_confident_false_positives(tmp_path):
    from perception.training.detector_metrics import (
        coco_map,
        coco_map_by_world,
        confident_false_positives,
    )

    images = [{"id": i, "file_name": f"{i}.png", "width": 420, "height": 240,
               "world_seed": 0 if i <= 2 else 7} for i in (1, 2, 3, 4)]
    car, person, speck = (10, 10, 40, 30), (100, 100, 10, 25), (300, 20, 3, 6)
    anns = [{"id": k, "image_id": im, "category_id": cat, "bbox": list(b), "area": b[2] * b[3],
             "iscrowd": crowd} for k, (im, cat, b, crowd) in enumerate(
                 [(1, 1, car, 0), (2, 2, person, 0), (3, 1, car, 0), (4, 2, speck, 1)], 1)]
    write_coco(tmp_path / "val.json", coco_dict(("car", "person"), images, anns))
    ds = CocoDetectionDataset(tmp_path, "val")

    def xyxy(b):
        return (b[0], b[1], b[0] + b[2], b[1] + b[3])

    dets = [[Detection("car", 0.9, xyxy(car))], [Detection("person", 0.8, xyxy(person))],
            [Detection("car", 0.9, xyxy(car))],
            [Detection("car", 0.95, (200, 150, 260, 190)),        # nothing there
             Detection("person", 0.6, xyxy(speck)),               # an ignored region
             Detection("person", 0.7, (150, 100, 170, 130)),      # nothing there
             Detection("car", 0.3, (10, 150, 50, 190))]]          # not confident
    by_world = coco_map_by_world(ds, dets)
    assert sorted(by_world) == [0, 7]
    assert by_world[0]["map50"] == pytest.approx(1.0)  # world 7's false positive stays out
    assert by_world[7]["map50_per_class"]["car"] == pytest.approx(0.5, abs=0.01)
    # restricting the ground truth alone would have charged world 0 with it
    only_gt = coco_map(ds, dets, lambda a: a["image_id"] in (1, 2))
    assert only_gt["map50_per_class"]["car"] < 0.9
    fp = confident_false_positives(ds, dets, thresholds=(0.5, 0.9))
    assert fp == {"car": {"0.5": 1, "0.9": 1}, "person": {"0.5": 1, "0.9": 0}}


def test_coco_validation_and_dataset(tmp_path):
    data = synthetic_dataset(tmp_path / "d", n=4)
    ds = CocoDetectionDataset(data, "train")
    image, target = ds[0]
    assert image.shape == (240, 420, 3) and image.dtype == np.uint8
    assert target["boxes"].shape[1] == 4 and target["boxes"].dtype == np.float32
    # iscrowd boxes are apart: not among the boxes to learn
    anns = ds.annotations(0)
    assert len(target["boxes"]) == sum(not a["iscrowd"] for a in anns)
    assert target["ignore"].tolist() == [[400.0, 10.0, 402.0, 14.0]]
    assert target["ignore_labels"].tolist() == [2]
    bad = coco_dict(("car",), [{"id": 1, "file_name": "a.png", "width": 10, "height": 10}],
                    [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [5, 5, 10, 10],
                      "area": 100, "iscrowd": 0}])
    with pytest.raises(DatasetError, match="outside"):
        write_coco(tmp_path / "bad.json", bad)
    assert not (tmp_path / "bad.json").exists()


def test_hog_person_detector_is_real_opencv():
    det = detection.create("hog-person")
    assert det.classes == ("person",)
    assert det.detect(np.full((240, 420, 3), 120, np.uint8)) == []
    with pytest.raises(ValueError):
        detection.create("hog-person", upscale=10)


def test_the_image_cache_stays_inside_the_memory_available(tmp_path, capsys, monkeypatch):
    from perception.training.train_detector import TrainImages, available_memory_mb

    ds = CocoDetectionDataset(synthetic_dataset(tmp_path / "data"), "train")
    frame_mb = 240 * 420 * 3 / 2**20
    # asked for every image, with memory for two of them at the 0.7 share
    imgs = TrainImages(ds, (240, 420), cache_mb=1000, available_mb=3 * frame_mb)
    assert imgs._capacity == 2 < len(ds)
    assert f"(2 of {len(ds)} images), the rest decoded on every visit" in capsys.readouterr().err
    for i in range(len(ds)):  # the images past the cache are still read, every visit
        assert np.array_equal(imgs.image(i), ds.load_image(i))
    # room enough: what was asked, and nothing said
    assert TrainImages(ds, (240, 420), cache_mb=1000, available_mb=1e6)._capacity == len(ds)
    assert capsys.readouterr().err == ""
    # MemAvailable (what a new allocation can have), not MemFree or MemTotal; None
    # where the kernel does not say
    import io

    import perception.training.train_detector as td

    meminfo = "MemTotal:       8000000 kB\nMemFree:         300000 kB\n" \
              "MemAvailable:   2048000 kB\nBuffers:          10000 kB\n"
    monkeypatch.setattr(td, "open", lambda path, *a, **k: io.StringIO(meminfo), raising=False)
    assert available_memory_mb() == 2000.0
    monkeypatch.setattr(td, "open", lambda path, *a, **k: io.StringIO("MemTotal: 8 kB\n"),
                        raising=False)
    assert available_memory_mb() is None


def test_truth_confidences_and_pr_curves(tmp_path):
    from perception.training.detector_metrics import coco_map, truth_confidences

    data = synthetic_dataset(tmp_path / "data")
    val = CocoDetectionDataset(data, "val")
    perfect = []
    for i in range(len(val)):
        dets = []
        for a in val.annotations(i):
            if not a["iscrowd"]:
                x, y, w, h = a["bbox"]
                dets.append(Detection(val.classes[a["category_id"] - 1], 0.8, (x, y, x + w, y + h)))
        perfect.append(dets)
    rows = truth_confidences(val, perfect)
    assert rows and all(r["confidence"] == 0.8 for r in rows)  # crowd boxes left out
    assert all(r["distance_m"] is not None for r in rows)
    empty = truth_confidences(val, [[] for _ in range(len(val))])
    assert all(r["confidence"] == 0.0 for r in empty)
    m = coco_map(val, perfect, pr=True)
    assert set(m["pr50"]) == {"car", "person"}
    assert all(len(prec) == 101 for prec in m["pr50"].values())
    # the val split's one person found and nothing else: precision 1 at every recall;
    # it has no car, so pycocotools gives cars -1 throughout
    assert min(m["pr50"]["person"]) == pytest.approx(1.0)
    assert max(m["pr50"]["car"]) == -1

