"""Manifold builder on a tiny pinned world: geometry, the confidence rule, resume, plots."""

import math

import numpy as np
import pytest
from worldkit import tiny_world_config

from flightsim.world.scene import World
from perception.detectors.registry import Detection, Detector
from perception.training.manifold import (
    ManifoldConfig,
    build,
    load_target,
    plot_label_mapping,
    plot_polar,
    viewpoint_pose,
    visible_box,
)

PERSON = {"kind": "person", "style": "standing", "pos_ne_m": [0.0, 0.0], "height_m": 1.8}
WALL = {"kind": "wall", "pos_ne_m": [-3.0, 0.0], "yaw_deg": 90.0, "height_m": 2.4}


class SegmentationOracle(Detector):
    """A test detector whose score is the target's visible share of its box (x
    ``gain``, at most 0.98): it sees exactly what the renderer shows, so the
    manifold must mirror occlusion. Beside each person it reports a decoy: a car
    on the same box at 0.99, which a person target's confidence must never take."""

    classes = ("person", "car")

    def __init__(self, world, gain: float = 2.0):
        self.world = world
        self.gain = gain
        self.last = None

    def detect_batch(self, images):
        out = []
        for _ in images:
            box, n = visible_box(self.last.segmentation, self.world.targets[0].body_id)
            if box is None:
                out.append([])
                continue
            area = (box[2] - box[0]) * (box[3] - box[1])
            out.append([Detection("person", min(0.98, n / area * self.gain), box),
                        Detection("car", 0.99, box)])
        return out


def oracle_world(monkeypatch, gain: float = 2.0):
    """The tiny person-and-wall world, served by ``World.load`` for any name and
    kept open across ``with`` blocks, with the oracle seeing every render."""
    world = World(tiny_world_config([PERSON, WALL]), seed=0)
    oracle = SegmentationOracle(world, gain)
    real_render = World.render

    def render(self, pose, *a, **k):
        oracle.last = real_render(self, pose, *a, **k)
        return oracle.last

    monkeypatch.setattr(World, "render", render)
    monkeypatch.setattr(World, "load", classmethod(lambda cls, name, seed=0: world))
    monkeypatch.setattr(World, "__exit__", lambda self, *exc: None)
    return world, oracle


def test_viewpoint_pose_bearing_and_aim():
    pose = viewpoint_pose((10.0, 0.0, -0.9), math.pi / 2, 20.0, 6.0)
    assert pose.pos_ned_m == pytest.approx((10.0, 20.0, -6.0))  # east of the target


def test_build_mirrors_occlusion_resumes_and_plots(tmp_path, monkeypatch):
    cfg = ManifoldConfig(seeds=(0,), n_angles=8, n_radii=3, min_radius_m=6.0,
                         max_radius_m=18.0, altitude_m=2.0)
    world, oracle = oracle_world(monkeypatch)
    out = tmp_path / "m"
    summary = build(cfg, out, progress=False, detector=oracle, command="test")
    assert summary["targets"] == ["w0_t0.npz"]
    m = load_target(out / "targets" / "w0_t0.npz")
    conf = m["confidence"]
    assert conf.shape == (8, 3) and str(m["cls"]) == "person"
    # the wall stands south of the person: from the south (bearing pi) it hides
    # the person; from the north (bearing 0) the person is in full view
    south, north = conf[4], conf[0]
    assert north.min() > 0.5 and south.max() < north.min()
    # the car decoy on the person's own box never counts for a person target (the
    # class rule): every view is the person's score, at most 0.98
    assert conf.max() == pytest.approx(0.98) and not np.any(conf > 0.985)
    # resume: the target file exists, nothing is re-rendered
    calls = []
    monkeypatch.setattr(World, "render", lambda *a, **k: calls.append(1))
    build(cfg, out, progress=False, detector=oracle)
    assert calls == []
    with pytest.raises(ValueError, match="different config"):
        build(cfg.model_copy(update={"altitude_m": 3.0}), out, progress=False, detector=oracle)
    assert plot_polar(m, tmp_path / "p.png").stat().st_size > 10_000
    assert plot_label_mapping(m, tmp_path / "l.png").stat().st_size > 10_000
    world.close()
    assert np.all(m["visible_pixels"][0] > 0)
    # a damaged target file is one error naming it and saying how to remake it
    target = out / "targets" / "w0_t0.npz"
    target.write_bytes(target.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"w0_t0\.npz: not a readable manifold target "
                                         r"\(.*\); delete it and run vantage manifold build"):
        load_target(target)
    np.savez(target, confidence=conf)
    with pytest.raises(ValueError, match=r"w0_t0\.npz: not a manifold target \(no angles_rad, "
                                         r"radii_m, visible_pixels\)"):
        load_target(target)


def _fake_manifold(folder, seeds, cfg):
    """Manifold files with a known confidence pattern (good to the north)."""
    import json

    (folder / "targets").mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(cfg.model_dump(mode="json")))
    grid = cfg.grid
    for s in seeds:
        conf = np.where(np.cos(grid.angles_rad)[:, None] > 0.5, 0.95, 0.3) * \
            np.ones((1, grid.n_radii))
        np.savez(folder / "targets" / f"w{s}_t0.npz", confidence=conf.astype(np.float32),
                 visible_pixels=np.ones_like(conf, dtype=np.int32), angles_rad=grid.angles_rad,
                 radii_m=grid.radii_m, altitude_m=cfg.altitude_m, world_seed=s, target_id=0,
                 cls="person", center_ned_m=np.array([0.0, 0.0, -0.9]))


@pytest.mark.slow
@pytest.mark.parametrize("model", ["proposed", "classification"])
def test_nav_training_round_trip(tmp_path, model):
    from perception.navigation.policy_files import load_policy
    from perception.training.train_nav import NavTrainConfig, train_nav

    cfg = ManifoldConfig(seeds=(0, 1), n_angles=6, n_radii=2, min_radius_m=6.0,
                         max_radius_m=12.0, altitude_m=2.0)
    _fake_manifold(tmp_path / "m", (0, 1), cfg)
    import json

    (tmp_path / "m" / "manifold.json").write_text(json.dumps(
        {"command": "test", "config": cfg.model_dump(mode="json"), "targets": ["w0_t0.npz"]}))
    (tmp_path / "m" / "detector.json").write_text(json.dumps({"models/ssd_vgg.pt": "ab12"}))
    world = World(tiny_world_config([PERSON, WALL]), seed=0)

    class TinyRenderer:
        def image(self, seed, center, angle, radius):
            return world.render(viewpoint_pose(center, angle, radius, 2.0),
                                ground_truth=False).image

    out = tmp_path / f"{model}.pt"
    meta = train_nav(NavTrainConfig(manifold=str(tmp_path / "m"), model=model, out=str(out),
                                    val_seeds=(1,), epochs=2, batch_size=4,
                                    max_samples_per_target=4),
                     progress=False, command="test", renderer=TinyRenderer())
    world.close()
    assert meta["n_train"] == 4 and meta["n_val"] == 4 and len(meta["log"]) == 2
    # the network says which detector's manifold it learnt: its files' sha256
    assert meta["manifold"]["detector_files"] == {"models/ssd_vgg.pt": "ab12"}
    assert meta["normalizer"]["max_translation_m"] == 6.0
    if model == "proposed":
        assert "val_mse_rotation" in meta["log"][-1]
        header = out.with_suffix(".log.csv").read_text().splitlines()[0]
        assert header.endswith("val_mse_rotation,val_mse_translation")
    policy = load_policy(out)
    assert policy.name == model
    r, t = policy.propose(np.zeros((240, 420, 3), np.uint8))
    assert abs(r) <= math.pi and abs(t) <= 12.0
    if model == "classification":
        import torch

        from perception.detectors.registry import DetectorError

        assert policy.moves.to_dict() == meta["moves"]
        # a checkpoint from before the fitted move set: one clear error, not a TypeError
        blob = torch.load(out, weights_only=True)
        blob["moves"] = {"rotation_step_rad": 0.5, "translation_step_m": 10.0,
                         "rotation_deadband_rad": 0.17, "translation_deadband_m": 3.0}
        torch.save(blob, tmp_path / "old.pt")
        with pytest.raises(DetectorError, match="old.pt: its move set .* earlier Vantage"):
            load_policy(tmp_path / "old.pt")


def test_proposal_loss_is_mse_or_an_expectile_on_the_approach():
    import torch

    from perception.training.train_nav import proposal_loss

    y = torch.tensor([[0.5, 0.3]])
    short, past = torch.tensor([[0.5, 0.4]]), torch.tensor([[0.5, 0.2]])  # 0.1 either side
    mse = torch.nn.functional.mse_loss
    for pred in (short, past, torch.tensor([[0.6, 0.1]])):
        assert torch.isclose(proposal_loss(pred, y), mse(pred, y))
    # tau = 0.2: stopping 0.1 short costs four times flying 0.1 past; rotation unweighted
    assert torch.isclose(proposal_loss(short, y, 0.2), 4 * proposal_loss(past, y, 0.2))
    assert torch.isclose(proposal_loss(short, y, 0.2), 1.6 * mse(short, y))
    rot_off = torch.tensor([[0.6, 0.3]])
    assert torch.isclose(proposal_loss(rot_off, y, 0.2), mse(rot_off, y))


def test_teleport_eval_static_never_succeeds_and_reports(tmp_path, monkeypatch):
    from perception.evaluation.eval_teleport import (
        TeleportEvalConfig,
        confidence_at,
        evaluate,
    )
    from perception.navigation.viewpoints import trajectory

    # a person fills about half its box: the oracle is unsure, the pipeline triggers
    world, oracle = oracle_world(monkeypatch, gain=1.0)
    cfg = TeleportEvalConfig(seeds=(0,), episodes=6, altitude_m=2.0, min_radius_m=5.0,
                             max_radius_m=15.0, policies={"static": None, "random": None})
    result = evaluate(cfg, tmp_path, progress=False, detector=oracle, command="test")
    table = result["table"]
    assert table["static"]["episodes"] == 6 and table["static"]["success_rate"] == 0.0
    assert all(0 < s["initial"] < 0.9 for s in result["spawns"])
    # each random episode ends with the best of the start and the five points of its
    # own move, each rendered again here, named where it was seen
    names = ("start", "a1", "a2", "a3", "a4", "end")
    for s, e in zip(result["spawns"], result["episodes"]["random"], strict=True):
        t = world.targets[s["target"]]
        pts = trajectory(s["angle_rad"], s["radius_m"], e["rotation_rad"], e["translation_m"],
                         min_radius_m=cfg.min_radius_m)
        seen = [e["initial"]] + [confidence_at(world, t, oracle, a, r, cfg.altitude_m)[1]
                                 for a, r in pts]
        assert e["final"] == pytest.approx(max(seen)), (e, seen)
        assert seen[names.index(e["best_at"])] == pytest.approx(e["final"]), (e, seen)
    improved = [e["final"] > e["initial"] for e in result["episodes"]["random"]]
    assert table["random"]["success_rate"] == pytest.approx(sum(improved) / len(improved))
    world.close()
    md = (tmp_path / "teleport.md").read_text()
    assert "| static | 0 %" in md and "| random |" in md
    assert (tmp_path / "teleport_success_vs_initial.png").stat().st_size > 10_000


def test_teleport_spawns_only_at_targets_the_detector_detects(tmp_path, monkeypatch):
    from perception.evaluation.eval_teleport import TeleportEvalConfig, evaluate

    world, oracle = oracle_world(monkeypatch, gain=1.0)
    oracle.classes = ("car",)  # the tiny world's one target is a person
    cfg = TeleportEvalConfig(seeds=(0,), episodes=2, altitude_m=2.0, min_radius_m=5.0,
                             max_radius_m=15.0, policies={"static": None})
    with pytest.raises(ValueError, match=r"world eval/0: no target of a class detector detects "
                                         r"\(car\)"):
        evaluate(cfg, tmp_path, progress=False, detector=oracle, command="test")
    world.close()


def test_teleport_oracle_keeps_the_best_move_of_its_grid(tmp_path, monkeypatch):
    from flightsim.world.scene import World
    from perception.evaluation.eval_teleport import TeleportEvalConfig, evaluate, phase3

    world, oracle = oracle_world(monkeypatch, gain=1.0)
    cfg = TeleportEvalConfig(seeds=(0,), episodes=3, altitude_m=2.0, min_radius_m=5.0,
                             max_radius_m=15.0, policies={"static": None, "oracle": None},
                             oracle_rotations_rad=(-0.4, 0.4), oracle_translations_m=(-6.0, 3.0))
    result = evaluate(cfg, tmp_path, progress=False, detector=oracle, command="test")
    moves = [(r, t) for r in (-0.4, 0.4) for t in (-6.0, 3.0)]
    for s, e in zip(result["spawns"], result["episodes"]["oracle"], strict=True):
        assert (e["rotation_rad"], e["translation_m"]) in moves
        # each move rendered on its own, with no shared cache: the oracle kept the best
        with World.load("tiny") as w:
            each = [phase3(w, w.targets[s["target"]], oracle, s, r, t, cfg)[0] for r, t in moves]
            chosen = phase3(w, w.targets[s["target"]], oracle, s, e["rotation_rad"],
                            e["translation_m"], cfg)
        assert e["final"] == pytest.approx(max(each))
        assert (e["final"], e["path_m"]) == pytest.approx(chosen[::2])  # its own move's result
    # the best of four moves beats the start somewhere (else the checks above are empty)
    assert any(e["final"] > s["initial"] for s, e in
               zip(result["spawns"], result["episodes"]["oracle"], strict=True)), result
    world.close()


@pytest.mark.slow
def test_parallel_build_matches_the_serial_one(tmp_path):
    """Two worker processes (spawned, each with its own world and detector) fill
    the same grid as one process does, and a rerun resumes without work."""
    import torch
    import yaml

    from perception.detectors.registry import create
    from perception.detectors.ssd_vgg import SSDVGGConfig, build_model, save_checkpoint

    tiny = SSDVGGConfig(widths=(8, 8, 8, 8, 8), extra_width=8)
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build_model(tiny), tiny, {}, half=False)
    world_file = tmp_path / "tiny.yaml"
    world_file.write_text(yaml.safe_dump(
        tiny_world_config([PERSON, WALL]).model_dump(mode="json")))
    cfg = ManifoldConfig(world=str(world_file), seeds=(0,), n_angles=6, n_radii=2,
                         min_radius_m=6.0, max_radius_m=12.0, altitude_m=2.0,
                         checkpoint=str(ckpt))
    par = build(cfg, tmp_path / "par", progress=False, workers=2)
    assert par["last_run"]["viewpoints"] == 12 and par["last_run"]["workers"] == 2
    ser = build(cfg, tmp_path / "ser", progress=False,
                detector=create("ssd-vgg", checkpoint=str(ckpt)))
    a = load_target(tmp_path / "par" / "targets" / "w0_t0.npz")
    b = load_target(tmp_path / "ser" / "targets" / "w0_t0.npz")
    assert np.array_equal(a["visible_pixels"], b["visible_pixels"])
    pix = a["visible_pixels"]
    assert np.all(pix[0] > 0) and np.all(pix[3] == 0)  # the wall hides the south (bearing pi)
    np.testing.assert_allclose(a["confidence"], b["confidence"], atol=1e-4)
    again = build(cfg, tmp_path / "par", progress=False, workers=2)
    assert again["last_run"]["viewpoints"] == 0 and ser["targets"] == again["targets"]
    # the detector retrained at the same path: its confidences are not mixed with these
    torch.manual_seed(1)
    save_checkpoint(ckpt, build_model(tiny), tiny, {}, half=False)
    with pytest.raises(ValueError, match=r"par: holds a manifold of another ssd-vgg "
                                         r"\(.*tiny\.pt changed since it was built\)"):
        build(cfg, tmp_path / "par", progress=False, workers=2)


@pytest.mark.slow
def test_nav_training_resumes_after_an_interruption(tmp_path, monkeypatch):
    import perception.training.train_nav as tn

    cfg = ManifoldConfig(seeds=(0, 1), n_angles=6, n_radii=2, min_radius_m=6.0,
                         max_radius_m=12.0, altitude_m=2.0)
    _fake_manifold(tmp_path / "m", (0, 1), cfg)
    world = World(tiny_world_config([PERSON, WALL]), seed=0)
    renders = []

    class TinyRenderer:
        def image(self, seed, center, angle, radius):
            renders.append(1)
            return world.render(viewpoint_pose(center, angle, radius, 2.0),
                                ground_truth=False).image

    nav_cfg = tn.NavTrainConfig(manifold=str(tmp_path / "m"), out=str(tmp_path / "p.pt"),
                                val_seeds=(1,), epochs=3, batch_size=4, patience=10,
                                max_samples_per_target=4, internal_hw=(48, 84),
                                crop_hw=(120, 210))
    real_log = tn.write_text_atomic

    def killed_after_first_epoch(path, text):
        raise KeyboardInterrupt  # the session ends right after epoch 1's state was saved

    monkeypatch.setattr(tn, "write_text_atomic", killed_after_first_epoch)
    with pytest.raises(KeyboardInterrupt):
        tn.train_nav(nav_cfg, progress=False, renderer=TinyRenderer())
    state = tmp_path / "p.pt.state.pt"
    assert state.exists() and not (tmp_path / "p.pt").exists()
    first_renders = len(renders)
    monkeypatch.setattr(tn, "write_text_atomic", real_log)
    with pytest.raises(ValueError, match="different config"):
        tn.train_nav(nav_cfg.model_copy(update={"lr": 1e-4}), progress=False,
                     renderer=TinyRenderer())
    meta = tn.train_nav(nav_cfg, progress=False, renderer=TinyRenderer())
    world.close()
    assert [e["epoch"] for e in meta["log"]] == [1, 2, 3]  # epoch 1 not trained again
    assert len(renders) == first_renders  # views came from the cache
    assert not state.exists() and meta["internal_hw"] == (48, 84)
    assert meta["crop_hw"] == (120, 210)
    from perception.navigation.policy_files import load_policy

    r, t = load_policy(tmp_path / "p.pt").propose(np.zeros((240, 420, 3), np.uint8))
    assert abs(r) <= math.pi and abs(t) <= 6.0
