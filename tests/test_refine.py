"""ssd-vgg's second stage (perception.detectors.refine, perception.training.train_refiner)."""

import numpy as np
import pytest
import torch
from test_detector import TINY, synthetic_dataset

from perception.detectors.refine import (
    BoxRefiner,
    Refine,
    RefinerConfig,
    crop_boxes,
    refiner_blob,
    regions,
)
from perception.detectors.registry import DetectorError
from perception.detectors.ssd_vgg import SSDVGGDetector, build_model, load_detector, save_checkpoint
from perception.training.train_refiner import augment, colour_jitter, label_examples, refiner_losses

SMALL = RefinerConfig(crop=12, widths=(4, 4, 4), hidden=8, max_boxes=5)


def _output(n=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * torch.tensor([380.0, 200.0])
    wh = 4 + torch.rand(n, 2, generator=g) * 40
    scores = torch.sort(torch.rand(n, generator=g), descending=True).values
    labels = 1 + (torch.rand(n, generator=g) < 0.5).long()
    return {"boxes": torch.cat([xy, xy + wh], 1), "scores": scores, "labels": labels}


def test_config_errors():
    for bad in ({"crop": 10}, {"crop": 4}, {"context": 0.5}, {"max_boxes": 0},
                {"nms_thresh": 0.0}, {"score_weight": 1.5}):
        with pytest.raises(ValueError):
            RefinerConfig(**bad)
    assert RefinerConfig.from_dict(SMALL.to_dict()) == SMALL


def test_regions_are_squares_around_the_box_with_context():
    boxes = torch.tensor([[10.0, 20.0, 14.0, 32.0], [100.0, 100.0, 102.0, 101.0]])
    r = regions(boxes, context=2.0, min_side_px=8.0)
    # the first: 12 px tall -> 24 px square on the same centre (12, 26)
    assert torch.allclose(r[0], torch.tensor([0.0, 14.0, 24.0, 38.0]))
    # the second: smaller than min_side_px -> 16 px square
    assert torch.allclose(r[1], torch.tensor([93.0, 92.5, 109.0, 108.5]))


def test_crops_show_the_region_at_the_crop_size():
    image = torch.zeros(1, 3, 240, 420)
    image[:, :, 100:124, 200:212] = 1.0  # a 12x24 "person"
    cfg = RefinerConfig(crop=24, context=2.0, min_side_px=8.0)
    crop = crop_boxes(image, [torch.tensor([[200.0, 100.0, 212.0, 124.0]])], cfg)
    assert crop.shape == (1, 3, 24, 24)
    # a 48 px region at 24 px: the box fills the middle half of the crop
    assert crop[0, 0, 12, 12] == pytest.approx(1.0) and crop[0, 0, 12, 1] == 0.0
    assert crop[0, 0, 1, 12] == 0.0 and crop[0, 0, 6:18, 9:15].min() > 0.9
    assert crop[0, 0, 5, 12] < 0.1 and crop[0, 0, 18, 12] < 0.1


def test_labels_follow_the_best_box_and_leave_ignored_regions_out():
    truth = np.array([[0, 0, 10, 20], [100, 100, 160, 130]], np.float32)
    truth_labels = np.array([2, 1])
    ignore = np.array([[300, 0, 310, 10]], np.float32)
    boxes = np.array([[0, 0, 10, 18],        # person at IoU 0.9: person, learns the box
                      [0, 0, 10, 18],        # labelled car by the detector: person, no box
                      [3, 0, 13, 20],        # IoU 0.54: person
                      [5, 0, 15, 20],        # IoU 0.33: background, but learns the box
                      [200, 200, 210, 210],  # nothing there: background
                      [301, 1, 309, 9]],     # inside the ignored region: left out
                     np.float32)
    labels = np.array([2, 1, 2, 2, 2, 2])
    cls, target, reg = label_examples(boxes, labels, truth, truth_labels, ignore, 0.5, 0.3)
    assert cls.tolist() == [2, 2, 2, 0, 0, -1]
    assert reg.tolist() == [True, False, True, True, False, False]
    assert np.allclose(target[3], truth[0]) and np.allclose(target[4], boxes[4])
    # an image without boxes: all background
    cls, _, reg = label_examples(boxes, labels, np.zeros((0, 4), np.float32),
                                 np.zeros(0, np.int64), np.zeros((0, 4), np.float32), 0.5, 0.3)
    assert cls.tolist() == [0] * 6 and not reg.any()


def test_flip_mirrors_the_target_about_the_box_centre():
    boxes = torch.tensor([[10.0, 10.0, 20.0, 30.0]])
    target = torch.tensor([[12.0, 11.0, 23.0, 31.0]])  # 2 px right on the left, 3 on the right
    crops = torch.arange(2 * 3 * 12 * 12, dtype=torch.float32).view(2, 3, 12, 12)[:1]
    seen = set()
    for seed in range(20):
        g = torch.Generator().manual_seed(seed)
        out, t = augment(crops, target, boxes, g)
        flipped = not torch.allclose(t, target)
        if flipped:  # the mirror image: 3 px left on the left, 2 on the right
            assert torch.allclose(t, torch.tensor([[7.0, 11.0, 18.0, 31.0]]))
        seen.add(flipped)
    assert seen == {True, False}


def test_colour_jitter_scales_saturation_and_channel_gains_in_pixel_values():
    mean, std = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
    m, sd = torch.tensor(mean).view(1, 3, 1, 1), torch.tensor(std).view(1, 3, 1, 1)
    grey = ((torch.full((64, 3, 6, 6), 0.5) - m) / sd)  # saturation cannot change grey
    g = torch.Generator().manual_seed(0)
    assert colour_jitter(grey, g, 0.0, mean, std) is grey
    out = colour_jitter(grey, g, 0.3, mean, std) * sd + m
    gains = out[:, :, 0, 0] / 0.5  # per crop and channel
    assert torch.allclose(out, out[:, :, :1, :1].expand_as(out))  # uniform crops stay uniform
    assert gains.min() >= 0.85 - 1e-5 and gains.max() <= 1.15 + 1e-5
    assert gains.std(0).min() > 0.05  # each channel's gain varies from crop to crop
    # a pure red crop at saturation s and gains (1, 1, 1) would be grey + s (red - grey):
    # its channels keep their order, red above green and blue
    red = ((torch.tensor([0.8, 0.2, 0.2]).view(1, 3, 1, 1).expand(64, 3, 4, 4) - m) / sd)
    out = colour_jitter(red, torch.Generator().manual_seed(1), 0.3, mean, std) * sd + m
    assert (out[:, 0] > out[:, 1]).all() and (out[:, 0] > out[:, 2]).all()


def test_refine_keeps_labels_limits_boxes_and_folds_batchnorm():
    torch.manual_seed(0)
    ref = BoxRefiner(SMALL)
    for m in ref.modules():  # BatchNorm statistics that folding must carry
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    ref.eval()
    image = torch.randn(1, 3, 240, 420)
    out = _output()
    got = Refine(ref, (240, 420))(image, [out])[0]
    assert len(got["boxes"]) <= SMALL.max_boxes
    assert (got["scores"][:-1] >= got["scores"][1:]).all()
    assert (got["boxes"][:, 2] <= 420).all() and (got["boxes"][:, 0] >= 0).all()
    # the unfolded refiner on the first max_boxes gives the same scores
    k = SMALL.max_boxes
    with torch.no_grad():
        logits, _ = ref(crop_boxes(image, [out["boxes"][:k]], SMALL), out["boxes"][:k],
                        out["scores"][:k], out["labels"][:k])
    p = torch.softmax(logits, 1).gather(1, out["labels"][:k, None]).squeeze(1)
    p = (out["scores"][:k] * p).sqrt()  # score_weight 0.5: the geometric mean
    assert torch.allclose(torch.sort(got["scores"]).values,
                          torch.sort(p).values[-len(got["scores"]):], atol=1e-5)
    assert set(got["labels"].tolist()) <= set(out["labels"][:k].tolist())
    # no detections: none
    empty = {k: v[:0] for k, v in out.items()}
    assert len(Refine(ref, (240, 420))(image, [empty])[0]["boxes"]) == 0


def test_refiner_learns_a_handful_of_crops():
    torch.manual_seed(0)
    ref = BoxRefiner(SMALL)
    g = torch.Generator().manual_seed(0)
    n = 32
    crops = torch.randn(n, 3, 12, 12, generator=g)
    cls = torch.randint(0, 3, (n,), generator=g)
    crops[:, 0] += cls[:, None, None].float()  # the class shows in the first channel
    boxes = torch.tensor([[10.0, 10.0, 20.0, 30.0]]).repeat(n, 1)
    target = boxes + torch.tensor([1.0, 0.0, 1.0, 0.0])
    labels = torch.ones(n, dtype=torch.long)
    scores = torch.full((n,), 0.5)
    reg = torch.ones(n, dtype=torch.bool)
    from torchvision.models.detection._utils import BoxCoder

    coder = BoxCoder((10.0, 10.0, 5.0, 5.0))
    opt = torch.optim.Adam(ref.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        c, b = refiner_losses(ref, crops, boxes, scores, labels, cls, target, reg, coder)
        first = first if first is not None else (c.item(), b.item())
        opt.zero_grad()
        (c + b).backward()
        opt.step()
    assert c.item() < 0.5 * first[0] and b.item() < 0.5 * first[1]


def test_checkpoint_keeps_the_refiner_and_detect_uses_it(tmp_path):
    torch.manual_seed(0)
    model = build_model(TINY).eval()
    ref = BoxRefiner(RefinerConfig(crop=12, widths=(4, 4, 4), hidden=8)).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, TINY, {}, half=False, refiner=ref)
    _, _, _, loaded = load_detector(path)
    assert loaded is not None and loaded.config == ref.config
    for k, v in ref.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])
    image = np.random.default_rng(0).integers(0, 255, (240, 420, 3), dtype=np.uint8)
    refined = SSDVGGDetector(checkpoint=path, calibrate=False)
    first = SSDVGGDetector(checkpoint=path, calibrate=False, refine=False)
    assert refined.refine is not None and first.refine is None
    a, b = refined.detect(image), first.detect(image)
    assert len(a) <= ref.config.max_boxes < len(b)  # an untrained TINY detects many
    # the same as the first stage's boxes refined by hand
    frames = torch.from_numpy(image[None])
    want = Refine(ref, (240, 420))(first.frozen.normalise(frames), first.frozen(frames))[0]
    assert [d.score for d in a] == pytest.approx(want["scores"].tolist(), abs=1e-5)
    # calibrated on the refined scores; the first stage alone keeps its own
    meta = {"calibration": {"kind": "temperature", "temperature": 2.0},
            "refiner": {"first_stage_calibration": {"kind": "temperature", "temperature": 0.5}}}
    path = save_checkpoint(tmp_path / "cal.pt", model, TINY, meta, refiner=ref)
    assert SSDVGGDetector(checkpoint=path).calibration.temperature == 2.0
    assert SSDVGGDetector(checkpoint=path, refine=False).calibration.temperature == 0.5
    # a checkpoint without one has none
    plain = save_checkpoint(tmp_path / "plain.pt", model, TINY, {})
    assert load_detector(plain)[3] is None


def test_bad_refiners_are_one_clear_error(tmp_path):
    model = build_model(TINY).eval()
    ref = BoxRefiner(SMALL)
    with pytest.raises(ValueError, match="refiner's classes"):
        save_checkpoint(tmp_path / "x.pt", model, TINY, {},
                        refiner=BoxRefiner(RefinerConfig(classes=("car",), crop=12)))
    path = save_checkpoint(tmp_path / "m.pt", model, TINY, {}, refiner=ref)
    blob = torch.load(path, weights_only=True)
    blob["refiner"]["config"]["widths"] = [8, 8, 8]
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(DetectorError, match=r"bad\.pt: its refiner does not match"):
        SSDVGGDetector(checkpoint=tmp_path / "bad.pt")
    blob["refiner"] = refiner_blob(BoxRefiner(RefinerConfig(classes=("a", "b", "c"), crop=12)))
    torch.save(blob, tmp_path / "classes.pt")
    with pytest.raises(DetectorError, match="refiner's classes"):
        SSDVGGDetector(checkpoint=tmp_path / "classes.pt")
    with pytest.raises(DetectorError, match="refiner= goes with model="):
        SSDVGGDetector(checkpoint=path, refiner=ref)


def test_train_refiner_end_to_end_resumes_and_recalibrates(tmp_path, monkeypatch):
    from perception.training.train_detector import TrainConfig, train
    from perception.training.train_refiner import RefinerTrainConfig, train_refiner

    data = synthetic_dataset(tmp_path / "data")
    det = tmp_path / "det.pt"
    train(TrainConfig(data=str(data), out=str(det), epochs=3, batch_size=3, lr=5e-3,
                      widths=TINY.widths, extra_width=TINY.extra_width), progress=False,
          command="test")
    out = tmp_path / "refined.pt"
    cfg = RefinerTrainConfig(detector=str(det), data=str(data), out=str(out), image_step=1,
                             epochs=2, batch_size=32, crop=12, widths=(4, 4, 4), hidden=8)
    import perception.training.train_detector as td
    import perception.training.train_refiner as tr

    class Killed(Exception):
        pass

    def killed(*args, **kwargs):
        raise Killed

    # killed after training, before the checkpoint is written: the work is kept
    with monkeypatch.context() as m:
        m.setattr(td, "evaluate_and_calibrate", killed)
        with pytest.raises(Killed):
            train_refiner(cfg, progress=False)
    assert out.with_suffix(".refiner-dets.npz").exists() and not out.exists()
    state = torch.load(out.with_suffix(".refiner-state.pt"), weights_only=True)
    assert state["epoch"] == 2
    # a damaged cache of detections is detected again, never trusted
    dets_file = out.with_suffix(".refiner-dets.npz")
    state_file = out.with_suffix(".refiner-state.pt")
    kept_dets, kept_state = dets_file.read_bytes(), state_file.read_bytes()
    dets_file.write_bytes(kept_dets[:50])
    with monkeypatch.context() as m:
        m.setattr(tr, "detect_split", killed)
        with pytest.raises(Killed):
            train_refiner(cfg, progress=False)
    dets_file.write_bytes(kept_dets)
    # a damaged training state is one clear error, and it is left for the user
    state_file.write_bytes(kept_state[:100])
    with pytest.raises(ValueError, match=r"refiner-state\.pt: unreadable training state "
                                         r"\(truncated: .*\); delete it to start over"):
        train_refiner(cfg, progress=False)
    state_file.write_bytes(kept_state)
    # and resumed: no detecting again, no epoch again
    with monkeypatch.context() as m:
        m.setattr(tr, "detect_split", killed)
        m.setattr(tr, "refiner_losses", killed)
        result = train_refiner(cfg, progress=False, command="refine test")
    d = SSDVGGDetector(checkpoint=out)
    assert d.refine is not None and d.calibration is not None
    # a state made for another recipe is not resumed: trained afresh
    with monkeypatch.context() as m:
        m.setattr(td, "evaluate_and_calibrate", killed)
        with pytest.raises(Killed):
            train_refiner(cfg, progress=False)
    with monkeypatch.context() as m:
        m.setattr(tr, "refiner_losses", killed)  # resumed, it would not train at all
        with pytest.raises(Killed):
            train_refiner(cfg.model_copy(update={"lr": 1e-3}), progress=False)
    out.with_suffix(".refiner-state.pt").unlink()
    out.with_suffix(".refiner-dets.npz").unlink()
    info = d.meta["refiner"]
    assert info["command"] == "refine test" and len(info["log"]) == 2
    assert info["examples"] == sum(info["examples_by_class"].values()) > 0
    first = SSDVGGDetector(checkpoint=det)
    assert info["first_stage_metrics"] == first.meta["metrics"]
    # the first stage alone keeps its own calibration
    alone = SSDVGGDetector(checkpoint=out, refine=False)
    assert alone.calibration == first.calibration
    # refining again starts from the first stage: what it was is kept
    again = train_refiner(cfg.model_copy(update={"epochs": 1, "detector": str(out)}),
                          progress=False)
    assert again["refiner"]["first_stage_metrics"] == first.meta["metrics"]
    assert again["refiner"]["first_stage_calibration"] == first.meta["calibration"]
    assert result["refiner"]["train_config"]["epochs"] == 2 and "overall" in result["metrics"]
    # the bench measures both stages, and the first alone as it was measured
    from vantage.bench.bench_detector import bench_detector

    bench = bench_detector(str(out), data=str(data), frames=3)
    assert bench["second_stage"] and bench["map50"] == again["metrics"]["overall"]["map50"]
    assert bench["first_stage"]["map50"] == first.meta["metrics"]["overall"]["map50"]
    assert bench["first_stage"]["fps"] > 0
    assert not bench_detector(str(det), frames=3)["second_stage"]
    # the work files are gone once it is done
    assert not out.with_suffix(".refiner-dets.npz").exists()
    assert not out.with_suffix(".refiner-state.pt").exists()
    # recalibrating keeps the refiner
    from perception.training.train_detector import recalibrate

    recalibrate(out, data, "temperature", "recal")
    again = SSDVGGDetector(checkpoint=out)
    assert again.refine is not None and again.meta["calibration"]["kind"] == "temperature"


def test_onnx_export_has_the_second_stage(tmp_path):
    from perception.detectors.onnx_detector import ONNXDetector, export_ssd_vgg

    torch.manual_seed(0)
    model = build_model(TINY).eval()
    ref = BoxRefiner(RefinerConfig(crop=12, widths=(4, 4, 4), hidden=8, max_boxes=10)).eval()
    ckpt = save_checkpoint(tmp_path / "m.pt", model, TINY, {}, half=False, refiner=ref)
    onnx_path = export_ssd_vgg(ckpt, tmp_path / "m.onnx")
    torch_det = SSDVGGDetector(checkpoint=ckpt)
    onnx_det = ONNXDetector(adapter=onnx_path.with_suffix(".yaml"))
    image = np.random.default_rng(1).integers(0, 255, size=(240, 420, 3), dtype=np.uint8)
    a, b = torch_det.detect(image), onnx_det.detect(image)
    assert 0 < len(a) == len(b) <= 10
    for da, db in zip(a, b, strict=True):
        assert da.label == db.label and abs(da.score - db.score) < 1e-4
        assert np.allclose(da.box_xyxy, db.box_xyxy, atol=1e-2)
