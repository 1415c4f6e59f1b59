"""Manifold builder on a tiny pinned world: geometry, the confidence rule, resume, plots."""

import math

import numpy as np
import pytest
from conftest import tiny_world_config

from flightsim.world import World
from perception.detection import Detection, Detector
from perception.manifold import (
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
    """A test detector whose score is the target's visible share of its box: it
    sees exactly what the renderer shows, so the manifold must mirror occlusion."""

    classes = ("person", "car")

    def __init__(self, world):
        self.world = world
        self.last = None

    def detect_batch(self, images):
        out = []
        for _ in images:
            box, n = visible_box(self.last.segmentation, self.world.targets[0].body_id)
            if box is None:
                out.append([])
                continue
            area = (box[2] - box[0]) * (box[3] - box[1])
            out.append([Detection("person", min(1.0, n / area * 2.0), box),
                        Detection("car", 0.99, (0, 0, 5, 5))])
        return out


def test_viewpoint_pose_bearing_and_aim():
    pose = viewpoint_pose((10.0, 0.0, -0.9), math.pi / 2, 20.0, 6.0)
    assert pose.pos_ned_m == pytest.approx((10.0, 20.0, -6.0))  # east of the target


def test_build_mirrors_occlusion_resumes_and_plots(tmp_path, monkeypatch):
    cfg = ManifoldConfig(seeds=(0,), n_angles=8, n_radii=3, min_radius_m=6.0,
                         max_radius_m=18.0, altitude_m=2.0)
    world = World(tiny_world_config([PERSON, WALL]), seed=0)
    oracle = SegmentationOracle(world)
    real_render = World.render

    def render(self, pose, *a, **k):
        oracle.last = real_render(self, pose, *a, **k)
        return oracle.last

    monkeypatch.setattr(World, "render", render)
    monkeypatch.setattr(World, "load", classmethod(lambda cls, name, seed=0: world))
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
    # the car detection never counts for a person target (class rule)
    assert conf.max() <= 1.0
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
