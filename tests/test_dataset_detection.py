"""The detection dataset's annotation rule (perception.training.dataset_detection.annotate)."""
from types import SimpleNamespace

import pytest

from flightsim.world.scene import TargetTruth
from perception.training.dataset_detection import DetectionDatasetConfig, annotate


def _truth(box, visible=1.0, in_frame=1.0, cls="person", target_id=0):
    return TargetTruth(target_id=target_id, cls=cls, box3d_center_ned_m=(0.0, 0.0, 0.0),
                       box3d_size_m=(0.5, 0.5, 1.8), box3d_yaw_rad=0.0, distance_m=20.0,
                       visible_pixels=100, full_pixels=100, visible_fraction=visible,
                       bbox_xyxy=box, full_bbox_xyxy=box, truncated=in_frame != 1.0,
                       in_frame_fraction=in_frame)


@pytest.mark.parametrize(("visible", "in_frame", "ignored"), [
    (1.0, 1.0, False),
    (0.15, 1.0, True),    # hidden behind something: ignored, as before
    (1.0, 0.15, True),    # cut by the frame's border to the same share: ignored too
    (0.5, 0.5, False),    # a quarter of it seen
    (0.5, 0.3, True),     # 0.15 of it seen
    (0.5, None, False),   # straddling the camera plane: occlusion alone decides
])
def test_the_share_of_the_whole_target_seen_decides_what_is_ignored(visible, in_frame, ignored):
    shot = SimpleNamespace(targets=[_truth((10, 20, 18, 40), visible, in_frame)])
    (ann,) = annotate(shot, DetectionDatasetConfig())
    assert ann["iscrowd"] == int(ignored)
    assert ann["bbox"] == [10, 20, 8, 20] and ann["category_id"] == 2
    assert ann["visible_fraction"] == visible
    assert ann.get("in_frame_fraction") == in_frame


def test_small_and_unseen_boxes():
    shot = SimpleNamespace(targets=[_truth((10, 20, 12, 40)),        # 2 px wide
                                    _truth(None, visible=0.0),       # not a pixel seen
                                    _truth((50, 60, 90, 80), cls="car", target_id=2)])
    small, car = annotate(shot, DetectionDatasetConfig(min_box_px=3))
    assert small["iscrowd"] == 1 and car["iscrowd"] == 0 and car["category_id"] == 1


def test_a_val_world_can_not_be_a_training_world(tmp_path):
    from vantage_shared.configfile import ConfigError, load_yaml

    bad = tmp_path / "leak.yaml"
    bad.write_text("world: train_dr\ntrain_seeds: [0, 1, 100]\nval_seeds: [100, 101]\n")
    with pytest.raises(ConfigError, match=r"share worlds \[100\]"):
        load_yaml(DetectionDatasetConfig, bad)
    with pytest.raises(ValueError, match=r"train_seeds lists worlds \[3\] more than once"):
        DetectionDatasetConfig(train_seeds=(3, 4, 3))


# ------------------------------------------------------------ rendering a dataset

CAR = {"kind": "car", "style": "saloon", "pos_ne_m": [8.0, 0.0], "yaw_deg": 90.0,
       "color": [0.8, 0.1, 0.1]}
PERSON = {"kind": "person", "style": "standing", "pos_ne_m": [0.0, 3.0], "height_m": 1.8}


def _tiny_config(tmp_path, **over) -> DetectionDatasetConfig:
    import yaml
    from worldkit import tiny_world_config

    world = tmp_path / "tiny.yaml"
    world.write_text(yaml.safe_dump(tiny_world_config([CAR, PERSON]).model_dump(mode="json")))
    return DetectionDatasetConfig(**{
        "world": str(world), "train_seeds": (0,), "val_seeds": (1,), "images_per_world": 4,
        "val_images_per_world": 2, "max_radius_m": 20.0, "altitudes_m": (3.0, 6.0), **over})


def _shards(out):
    return {p.name: p.read_text() for p in sorted((out / "shards").glob("*.json"))}


def test_build_writes_coco_resumes_after_a_kill_and_refuses_another_config(tmp_path):
    from pycocotools.coco import COCO

    from perception.training import dataset_detection as dd
    from vantage_shared.configfile import ConfigError

    cfg, out = _tiny_config(tmp_path), tmp_path / "ds"
    sidecar = dd.build(cfg, out, workers=1, progress=False, command="test")
    assert sidecar["stats"]["train"]["images"] == 4 and sidecar["stats"]["val"]["images"] == 2
    assert sidecar["command"] == "test" and sidecar["config"]["world"] == cfg.world
    for split, n in (("train", 4), ("val", 2)):
        coco = COCO(str(out / f"{split}.json"))
        assert len(coco.getImgIds()) == n
        assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {"car", "person"}
        for img in coco.loadImgs(coco.getImgIds()):
            assert (out / "images" / img["file_name"]).stat().st_size > 1000
            assert (img["width"], img["height"]) == (420, 240)
    anns = COCO(str(out / "train.json")).dataset["annotations"]
    assert anns and all(0 < a["distance_m"] < 60 and 0 <= a["visible_fraction"] <= 1
                        for a in anns)
    first = _shards(out)

    # a kill mid-job: one image written, its shard not; another not begun
    (out / "shards" / "train_w0_00002.json").unlink()
    (out / "shards" / "val_w1_00001.json").unlink()
    (out / "images" / "val_w1_00001.png").unlink()
    kept = (out / "shards" / "train_w0_00000.json").stat().st_mtime_ns
    again = dd.build(cfg, out, workers=1, progress=False, command="test")
    assert _shards(out) == first  # the same images, drawn from the same seeds
    assert (out / "shards" / "train_w0_00000.json").stat().st_mtime_ns == kept  # not redone
    assert again["annotations_sha256"] == sidecar["annotations_sha256"]
    assert not list(out.rglob("*.tmp")) and not list(out.rglob(".*.tmp"))

    with pytest.raises(ValueError, match="different config"):
        dd.build(cfg.model_copy(update={"seed": 1}), out, workers=1, progress=False)
    with pytest.raises(ValueError, match="--backend ray"):
        dd.build(cfg, out, progress=False, address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="nosuch"):  # a wrong world: no folder left behind
        dd.build(cfg.model_copy(update={"world": "nosuch"}), tmp_path / "none", progress=False)
    assert not (tmp_path / "none").exists()


@pytest.mark.slow
def test_worker_processes_and_ray_tasks_render_the_same_dataset(tmp_path):
    pytest.importorskip("ray")
    from perception.training import dataset_detection as dd
    cfg = _tiny_config(tmp_path, images_per_world=30)  # two jobs of the train world
    dd.build(cfg, tmp_path / "one", workers=1, progress=False)
    dd.build(cfg, tmp_path / "pool", workers=2, progress=False)
    dd.build(cfg, tmp_path / "ray", workers=2, progress=False, backend="ray")
    one = _shards(tmp_path / "one")
    assert len(one) == 32 and _shards(tmp_path / "pool") == one == _shards(tmp_path / "ray")
    for png in (tmp_path / "one" / "images").iterdir():
        for other in ("pool", "ray"):
            assert (tmp_path / other / "images" / png.name).read_bytes() == png.read_bytes()


def test_a_failed_ray_task_is_reported_and_the_other_jobs_are_kept(tmp_path, monkeypatch):
    """Ray stood in for by a fake that runs each task here when its result is
    asked for: what the builder does with a task that raised."""
    from contextlib import contextmanager
    from types import SimpleNamespace

    from perception.training import dataset_detection as dd
    from vantage_shared import cluster
    class Ref:  # hashable, as Ray's object refs are
        def __init__(self, run, job):
            self.run, self.job = run, job

    class FakeRay:
        def remote(self, **_):
            return lambda f: SimpleNamespace(remote=lambda job: Ref(f, job))

        def wait(self, pending, num_returns):
            return pending[:num_returns], pending[num_returns:]

        def get(self, ref):
            return ref.run(ref.job)

    @contextmanager
    def fake_session(address, num_cpus):
        yield FakeRay()

    monkeypatch.setattr(cluster, "ray_session", fake_session)
    real = dd._render_job

    def render(job):
        if job[2] == "val":
            raise OSError("worker lost")
        return real(job)

    monkeypatch.setattr(dd, "_render_job", render)
    cfg, out = _tiny_config(tmp_path), tmp_path / "ds"
    with pytest.raises(RuntimeError, match=r"1 of 2 render jobs failed on Ray .*the first: "
                                           r"val world 1, images 0-1: OSError: worker lost"):
        dd.build(cfg, out, progress=False, backend="ray")
    assert sorted(p.name for p in (out / "shards").iterdir()) == [
        f"train_w0_0000{i}.json" for i in range(4)]  # the train job's images are kept
    assert not (out / "train.json").exists()  # no COCO file from half a dataset
