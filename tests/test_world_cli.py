import json

import pytest
import yaml
from PIL import Image

from vantage.cli import main


def _tiny_world_file(tmp_path, name, car_styles):
    data = {
        "name": name, "extent_m": 40, "spawn_radius_m": 20,
        "ground": {"texture_size": 512},
        "population": {"cars": 2, "persons": 2, "trees": 2, "hedges": 1, "walls": 1,
                       "buildings": 0, "distractors": 2},
        "styles": {"car_styles": car_styles, "child_fraction": 0.5},
        "occlusion": {"fraction": 1.0},
    }
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_world_sheet_writes_a_png_of_both_worlds(tmp_path):
    a = _tiny_world_file(tmp_path, "mini_train", ["saloon"])
    b = _tiny_world_file(tmp_path, "mini_eval", ["van"])
    out = tmp_path / "sheet.png"
    assert main(["world", "sheet", "--out", str(out), "--worlds", a, b]) == 0
    with Image.open(out) as img:
        assert img.width == 4 * 420 and img.height % (240 + 14) == 0
        assert img.height >= 2 * (240 + 14)


def test_world_info_lists_targets(capsys, tmp_path):
    a = _tiny_world_file(tmp_path, "mini", ["suv"])
    assert main(["world", "info", "--world", a, "--world-seed", "3"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["seed"] == 3 and info["objects"]["car"] == 2
    assert {t["class"] for t in info["targets"]} == {"car", "person"}


def test_bad_world_file_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("population:\n  cars: many\n")
    assert main(["world", "info", "--world", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: population.cars" in err


@pytest.mark.slow
def test_bench_camera_reports_all_numbers():
    from vantage.bench.bench_camera import bench_camera

    r = bench_camera(seconds=1.0, repeats=1)
    for key in ("render_fps", "render_gt_fps", "rtf_camera", "rtf_camera_worker"):
        assert r[key] > 0
    assert r["frame_latency_ms"]["n"] >= 25 and r["frame_latency_ms"]["p95"] > 0
    assert r["reader"]["dropped"] == 0


def test_world_render_writes_png_and_truth(tmp_path, capsys):
    a = _tiny_world_file(tmp_path, "mini", ["saloon"])
    out = tmp_path / "one.png"
    assert main(["world", "render", "--world", a, "--eye", "-15", "0", "-6", "--target", "0",
                 "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    with Image.open(out) as img:
        assert lines[0] == str(out) and img.size == (420, 254)
    truths = [json.loads(x) for x in lines[1:]]
    assert any(t["id"] == 0 and t["bbox_xyxy"] and t["in_frame_fraction"] == 1.0
               for t in truths)
    assert main(["world", "render", "--world", a, "--eye", "0", "0", "-5", "--target", "99"]) == 2
