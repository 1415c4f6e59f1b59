import json
import subprocess
import sys
from pathlib import Path

from vantage.fly import run_fly

VANTAGE = [sys.executable, "-m", "vantage.cli"]


def vantage(*args, timeout=120):
    return subprocess.run(VANTAGE + list(args), capture_output=True, text=True, timeout=timeout)


def vantage_here(capsys, *args) -> tuple[int, str]:
    """``vantage ARGS`` in this process (the same ``main`` the command runs): its
    exit code and stderr, for refusals made before any work, without a
    subprocess importing torch each time (``vantage`` checks the real entry)."""
    from vantage.cli import main

    capsys.readouterr()
    try:
        rc = main([str(a) for a in args])
    except SystemExit as stop:  # argparse's own refusals
        rc = stop.code
    return rc, capsys.readouterr().err


def test_help_lists_commands():
    r = vantage("--help")
    assert r.returncode == 0
    for name in ("bench", "demo", "fly"):
        assert name in r.stdout


def test_bench_sim_json_last_line():
    r = vantage("bench", "sim", "--json", "--seconds", "6", "--repeats", "1")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("physics_hz", "sim_s", "wall_s", "rtf", "raw_jsbsim_rtf", "ratio", "cpu"):
        assert key in result
    assert result["physics_hz"] == 500 and result["sim_s"] == 6.0
    assert result["rtf"] > 1.0 and 0 < result["ratio"] < 2.0
    assert result["ratio"] == round(result["rtf"] / result["raw_jsbsim_rtf"], 3) or \
        abs(result["ratio"] - result["rtf"] / result["raw_jsbsim_rtf"]) < 0.01


def test_bad_flag_value_is_one_clear_line_and_exit_2():
    r = vantage("fly", "--side", "0")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert "side_m" in r.stderr and "Traceback" not in r.stderr


def test_bad_values_are_refused_before_any_work(capsys):
    rc, err = vantage_here(capsys, "bench", "sim", "--seconds", "-1")
    assert rc == 2 and "--seconds" in err
    rc, err = vantage_here(capsys, "bench", "detector", "--data", "/nonexistent/set")
    assert rc == 2 and "/nonexistent/set: no val.json" in err, err
    rc, err = vantage_here(capsys, "bench", "sim", "--data", "data/detection")
    assert rc == 2 and "bench sim takes no --data" in err, err
    for flag, value in (("--detect-hz", "0"), ("--detect-hz", "nan"), ("--trigger-frames", "0")):
        rc, err = vantage_here(capsys, "companion", flag, value)  # before connecting to anything
        assert rc == 2 and flag in err, err


def test_fly_journey_lands_and_writes_plot_and_telemetry(tmp_path):
    summary = run_fly(altitude_m=5.0, side_m=8.0, out_dir=tmp_path)
    assert summary["landed"] and not summary["armed"]
    assert summary["max_altitude_m"] > 4.8
    assert max(abs(c) for c in summary["final_pos_ned_m"][:2]) < 0.3
    png = Path(summary["plot"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    lines = Path(summary["telemetry"]).read_text().splitlines()
    assert lines[0].startswith("t_s,phase,n_m") and len(lines) > 100
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp files


def test_bench_all_writes_json_and_markdown_and_reports_failures(tmp_path, monkeypatch):
    import json
    import sys
    import types

    from vantage import bench

    mod = types.ModuleType("fake_benches")
    mod.ok = lambda: {"bench": "ok", "fps": 61.5, "latency_ms": {"p50": 16.2, "p95": 20.0}}

    def broken():
        raise RuntimeError("no checkpoint")

    mod.broken = broken
    monkeypatch.setitem(sys.modules, "fake_benches", mod)
    monkeypatch.setattr(bench, "BENCHES", {"detector": ("ok", "fake_benches:ok"),
                                           "nav": ("broken", "fake_benches:broken")})
    combined = bench.run_all(out_dir=str(tmp_path), progress=lambda m: None, isolate=False)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["results"].keys() == {"detector", "nav"} == combined["results"].keys()
    assert on_disk["results"]["detector"]["fps"] == 61.5
    assert "RuntimeError: no checkpoint" in on_disk["results"]["nav"]["error"]
    assert "cores" in on_disk["machine"] and bench.cpu_name() in on_disk["machine"]
    assert on_disk["date"]
    md = (tmp_path / "results.md").read_text()
    assert "| detector | fps 61.5, latency_ms.p50 16.2, latency_ms.p95 20 |" in md
    assert "| nav | **failed**: RuntimeError: no checkpoint |" in md


def test_bench_names_the_cpu_with_its_family_and_model(tmp_path, monkeypatch):
    import builtins

    from vantage import bench

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\n"
                       "model\t\t: 1\nmodel name\t: AMD EPYC\n\nprocessor\t: 1\n"
                       "model name\t: Other\n")
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: real_open(
        cpuinfo if f == "/proc/cpuinfo" else f, *a, **k))
    assert bench.cpu_name() == "AMD EPYC (family 23, model 1)"
    def no_cpuinfo(f, *a, **k):
        if f == "/proc/cpuinfo":
            raise FileNotFoundError(f)
        return real_open(f, *a, **k)

    monkeypatch.setattr(builtins, "open", no_cpuinfo)
    assert bench.cpu_name()  # platform's name, where there is no /proc/cpuinfo


def test_eval_with_a_missing_nav_checkpoint_says_which_command_makes_it(tmp_path, capsys):
    rc, err = vantage_here(capsys, "eval", "--mode", "teleport", "--policies", "static",
                           "proposed", "--models", tmp_path, "--episodes", "2",
                           "--out", tmp_path / "e")
    assert rc == 2, err
    assert "nav_proposed.pt" in err and "vantage train nav --model proposed" in err
    assert not (tmp_path / "e").exists()


def test_eval_refuses_a_policy_outside_its_mode(tmp_path, capsys):
    for mode, policy, says in (("sitl", "oracle", "teleport only"),
                               ("teleport", "proposed_multi", "flown only")):
        rc, err = vantage_here(capsys, "eval", "--mode", mode, "--policies", policy,
                               "--episodes", "1", "--out", tmp_path / mode)
        assert rc == 2 and says in err, (mode, err)
        assert not (tmp_path / mode).exists()


def test_a_chosen_detector_is_checked_before_anything_flies_or_is_written(tmp_path, capsys):
    """--detector / --detector-file: a detector that cannot see the label or a
    missing file is refused first (the other wrong files: test_detector's
    from_file test)."""
    cases = [
        (("companion", "--detector", "hog-person", "--label", "car"),
         "hog-person does not detect 'car'; it detects person"),
        (("manifold", "build", "--detector", "onnx", "--out", str(tmp_path / "m")),
         "onnx needs its adapter file"),
    ]
    for args, says in cases:
        rc, err = vantage_here(capsys, *args)
        assert rc == 2 and says in err, (args, err)
    assert not any(tmp_path.iterdir())


def test_train_detector_rejects_bad_widths(tmp_path, capsys):
    for flags, says in ((["--widths", "16", "24", "0", "48", "64"],
                         "widths[2]: Input should be greater than 0"),
                        (["--extra-width", "63"], "extra_width: Input should be a multiple of 2")):
        rc, err = vantage_here(capsys, "train", "detector", "--data", tmp_path, "--out",
                               tmp_path / "m.pt", *flags)
        assert rc == 2 and says in err, err
        assert not (tmp_path / "m.pt").exists()


def test_train_nav_rejects_a_bad_internal_size_or_crop(capsys):
    for flags, says in ((["--internal-size", "12xfoo"], "--internal-size must be HxW"),
                        (["--crop", "120"], "--crop must be HxW"),
                        (["--crop", "240x480"], "larger than the 240x420 image")):
        rc, err = vantage_here(capsys, "train", "nav", *flags)
        assert rc == 2 and says in err, err


def test_bench_all_runs_each_bench_in_its_own_process_and_reports_its_failure():
    import pytest

    from vantage import bench

    with pytest.raises(RuntimeError, match="exit 2: .*invalid choice: 'nosuch'"):
        bench._run_isolated("nosuch")
