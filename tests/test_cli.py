import json
import subprocess
import sys
from pathlib import Path

from vantage.demo import run_fly

VANTAGE = [sys.executable, "-m", "vantage.cli"]


def vantage(*args, timeout=120):
    return subprocess.run(VANTAGE + list(args), capture_output=True, text=True, timeout=timeout)


def test_help_lists_commands():
    r = vantage("--help")
    assert r.returncode == 0
    for name in ("bench", "demo", "fly"):
        assert name in r.stdout


def test_bench_sim_json_last_line():
    r = vantage("bench", "sim", "--json", "--seconds", "6", "--repeats", "1")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("physics_hz", "sim_s", "wall_s", "rtf", "raw_jsbsim_rtf", "ratio"):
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
    r = vantage("bench", "sim", "--seconds", "-1")
    assert r.returncode == 2 and "--seconds" in r.stderr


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
