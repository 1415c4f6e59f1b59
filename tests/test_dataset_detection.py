"""The detection dataset's annotation rule (perception.dataset_detection.annotate)."""
from types import SimpleNamespace

import pytest

from flightsim.world import TargetTruth
from perception.dataset_detection import DetectionDatasetConfig, annotate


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
    from vantage.configfile import ConfigError, load_yaml

    bad = tmp_path / "leak.yaml"
    bad.write_text("world: train_dr\ntrain_seeds: [0, 1, 100]\nval_seeds: [100, 101]\n")
    with pytest.raises(ConfigError, match=r"share worlds \[100\]"):
        load_yaml(DetectionDatasetConfig, bad)
    with pytest.raises(ValueError, match=r"train_seeds lists worlds \[3\] more than once"):
        DetectionDatasetConfig(train_seeds=(3, 4, 3))
