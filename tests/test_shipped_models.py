"""Checks of the shipped models themselves (``models/``): what ships must run the
same in each backend it runs in, and export. Every test here is named
``test_shipped_...`` and marked ``shipped`` (``pytest -m shipped`` runs them with
the demo's, tests/sitl/test_demo_shipped.py); each is skipped where the models
are absent. The frames they use are chosen at run time from the detector in use,
so a retrain changes which frames, not whether the test holds."""

from pathlib import Path

import numpy as np
import pytest

from perception.detectors.ssd_vgg import SSDVGGDetector

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "ssd_vgg.pt"

pytestmark = [pytest.mark.shipped,
              pytest.mark.skipif(not SHIPPED.exists(),
                                 reason="needs the shipped detector (make models)")]


def _candidate_frames() -> dict[str, np.ndarray]:
    """Frames likely to give every count of detections: a tiny world's car and
    person from near and far, noise, flat greys, sky over ground."""
    from worldkit import tiny_world_config

    from flightsim.world.scene import World
    from vantage_shared.camera_model import CameraPose

    car = {"kind": "car", "style": "saloon", "pos_ne_m": [10.0, 0.0], "yaw_deg": 90.0}
    person = {"kind": "person", "pos_ne_m": [12.0, 4.0], "yaw_deg": 0.0}
    frames = {}
    with World(tiny_world_config([car, person]), seed=3) as world:
        for eye in [(-5.0, -3.0, -6.0), (-25.0, 10.0, -12.0), (-40.0, -20.0, -10.0)]:
            pose = CameraPose.look_at(eye, world.targets[0].center_ned_m)
            frames[f"world from {eye}"] = world.render(pose, ground_truth=False).image
    rng = np.random.default_rng(0)
    frames["noise"] = rng.integers(0, 255, size=(240, 420, 3), dtype=np.uint8)
    frames["grey"] = np.full((240, 420, 3), 128, dtype=np.uint8)
    frames["black"] = np.zeros((240, 420, 3), dtype=np.uint8)
    frames["sky over ground"] = np.concatenate(
        [np.full((120, 420, 3), (150, 190, 230), dtype=np.uint8),
         rng.integers(60, 120, size=(120, 420, 3), dtype=np.uint8)])
    return frames


def _empty_frame(det, tries: int = 300, seed: int = 0) -> tuple[str, np.ndarray] | None:
    """A flat colour ``det`` finds nothing at all in (not even a box it scores 0),
    searched at run time among ``tries`` random ones; None if none is empty."""
    rng = np.random.default_rng(seed)
    colours = rng.integers(0, 256, size=(tries, 3))
    for k in range(0, tries, 20):
        batch = [np.full((240, 420, 3), c, dtype=np.uint8) for c in colours[k:k + 20]]
        for c, dets in zip(colours[k:k + 20], det.detect_batch(batch), strict=True):
            if not dets:
                return f"flat {tuple(int(x) for x in c)}", np.full((240, 420, 3), c, np.uint8)
    return None


def test_shipped_detector_in_onnxruntime_detects_what_it_detects_in_pytorch(tmp_path):
    """ssd-vgg's default backend on a CPU (its graph in onnxruntime) and the ONNX
    export, against PyTorch. The graph is traced on one random frame; frames
    with other counts of candidates and boxes must run too: a top-k of the
    traced count, or an index of the traced count of boxes, failed in
    onnxruntime on every real frame with fewer than 200 candidates of a class
    or fewer boxes than the second stage takes."""
    from perception.detectors.onnx_detector import ONNXDetector, export_ssd_vgg

    torch_det = SSDVGGDetector(checkpoint=SHIPPED, backend="torch")
    ort_det = SSDVGGDetector(checkpoint=SHIPPED)
    assert ort_det.backend == "onnxruntime"
    onnx_path = export_ssd_vgg(SHIPPED, tmp_path / "m.onnx")
    exported = ONNXDetector(adapter=onnx_path.with_suffix(".yaml"))
    frames = _candidate_frames()
    empty = _empty_frame(torch_det)
    if empty is not None:
        frames[empty[0]] = empty[1]
    want = {name: torch_det.detect(im) for name, im in frames.items()}
    # what makes the frames unlike each other (and unlike the traced one), chosen
    # from what this detector finds in them: no box at all, fewer boxes than the
    # second stage takes, as many as it takes
    cap = torch_det.refine.config.max_boxes
    counts = {name: len(d) for name, d in want.items()}
    assert any(0 < n < cap for n in counts.values()), counts
    assert any(n == cap for n in counts.values()), counts
    near = want["world from (-5.0, -3.0, -6.0)"]
    assert {d.label for d in near if d.score > 0.9} == {"car", "person"}
    for name, image in frames.items():
        for det in (ort_det, exported):
            # boxes the calibration scores 0 tie: float rounding may settle their
            # NMS either way (on the black frame, two boxes at 0.0 differ)
            a = [d for d in want[name] if d.score > 1e-3]
            b = [d for d in det.detect(image) if d.score > 1e-3]
            assert len(a) == len(b), (name, det.name)
            for da, db in zip(a, b, strict=True):
                assert da.label == db.label and abs(da.score - db.score) < 1e-3, name
                assert np.allclose(da.box_xyxy, db.box_xyxy, atol=1e-2), name
    if empty is None:  # not a failure of the graph: no frame showed the case
        pytest.xfail(f"no flat colour of 300 is empty for this detector ({counts}): the "
                     f"zero-detection case went unchecked")


def test_shipped_detector_exports_with_vantage_export_detector(tmp_path, capsys):
    from vantage.cli import main

    out = tmp_path / "ssd_vgg.onnx"
    assert main(["export", "detector", "--checkpoint", str(SHIPPED), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert out.stat().st_size > 1_000_000
    assert "label_offset: 1" in out.with_suffix(".yaml").read_text()
    assert "onnxruntime matches PyTorch on 4 frames" in said
    assert main(["export", "detector", "--out", str(tmp_path / "m.txt")]) == 2
    assert "name the .onnx file" in capsys.readouterr().err
    assert main(["export", "detector", "--checkpoint", str(tmp_path / "no.pt"),
                 "--out", str(out)]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
