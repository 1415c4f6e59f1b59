"""``vantage companion`` and ``vantage demo`` as processes against ``vantage sim``.

The detector is a real ssd-vgg, tiny and untrained (its scores mean nothing);
these tests are about the processes: flags, SIGTERM leaving the vehicle in Hold,
the demo's orchestration and its outputs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml
from companionkit import REPO, WORLD, start_sim, stop_proc
from pymavlink import mavutil
from waits import wait_for, written_events

from perception.detectors.ssd_vgg import SSDVGGConfig, build_model, save_checkpoint
from vantage.procs import start_companion, stop

HOLD = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16


@pytest.fixture
def tiny_models(tmp_path):
    torch.manual_seed(0)
    cfg = SSDVGGConfig(widths=(8, 8, 8, 8, 8), extra_width=8)
    d = tmp_path / "models"
    save_checkpoint(d / "ssd_vgg.pt", build_model(cfg), cfg, {})
    return d


def gcs_heartbeat(conn, wall_s: float = 20.0, cond=lambda m: True):
    end = time.monotonic() + wall_s
    last = 0.0
    while time.monotonic() < end:
        if time.monotonic() - last > 0.5:
            last = time.monotonic()
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if m is not None and m.get_srcComponent() == 1 and cond(m):
            return m
    return None


@pytest.mark.sitl
def test_sigterm_stops_streaming_and_leaves_the_vehicle_in_hold(tmp_path, tiny_models):
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump({"name": "long", "steps": [
        {"takeoff": {"altitude_m": 5}}, {"goto": {"ned_m": [2, 0, -5]}},
        {"hold": {"seconds": 300}}, {"land": {}}]}))
    # the companion first, on ports the OS picks; the sim sends to them
    comp, api, video = start_companion(tiny_models, mission, tmp_path / "run")
    sim = gcs = None
    try:
        sim, _, gcs_port = start_sim(tmp_path, video, api, speed_factor=2.0, world=WORLD)
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255,
                                         source_component=190, dialect="common")
        hb = gcs_heartbeat(gcs, 90.0, lambda m: m.custom_mode == OFFBOARD)
        assert hb is not None, "the companion never took the vehicle to OFFBOARD"
        events = tmp_path / "run" / "events.jsonl"
        wait_for(lambda: any(e.get("kind") == "step" and e.get("step") == "hold"
                             for e in written_events(events)), 60.0,
                 "the companion to start the mission's 300 s hold step")
        os.killpg(comp.pid, signal.SIGTERM)
        out, _ = comp.communicate(timeout=30)
        out = comp.startup_output + out
        assert comp.returncode == 0, out
        assert "stopping, vehicle left in Hold" in out
        hb = gcs_heartbeat(gcs, 10.0, lambda m: m.custom_mode == HOLD)
        assert hb is not None, "the vehicle is not in Hold"
        assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # still flying, holding
        # and it stays in Hold with no setpoints arriving: every heartbeat of the next
        # 4 s of sim time (its stamps; COM_OF_LOSS_T is 1 s) says so
        later = heartbeat_modes(gcs, 4.0)
        assert len(later) >= 3 and set(later) == {HOLD}, [hex(x) for x in later]
    finally:
        if gcs is not None:
            gcs.close()
        stop(comp, signal.SIGKILL)
        if sim is not None:
            print(stop_proc(sim))


def heartbeat_modes(conn, sim_s: float, wall_s: float = 60.0) -> list[int]:
    """The vehicle's ``custom_mode`` in every heartbeat during ``sim_s`` of its own
    clock (``time_boot_ms`` of the messages between), as a GCS that keeps its
    heartbeat going; ``TimeoutError`` if that much sim time does not pass in ``wall_s``."""
    modes, t0, t = [], None, None
    end = time.monotonic() + wall_s
    last = 0.0
    while time.monotonic() < end:
        if time.monotonic() - last > 0.5:
            last = time.monotonic()
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
            continue
        if hasattr(m, "time_boot_ms"):
            t = m.time_boot_ms / 1000.0
            t0 = t if t0 is None else t0
            if t - t0 >= sim_s:
                return modes
        elif m.get_type() == "HEARTBEAT" and t0 is not None:
            modes.append(m.custom_mode)
    raise TimeoutError(f"{sim_s} s of the vehicle's clock did not pass in {wall_s} s "
                       f"(it read {t0} -> {t}); heartbeats seen: {modes}")


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(600)  # its own demo --timeout 240 and subprocess limit 300, loaded
def test_demo_runs_sim_and_companion_processes_and_writes_outputs(tmp_path, tiny_models):
    world = tmp_path / "w.yaml"
    world.write_text(yaml.safe_dump(WORLD))
    out = tmp_path / "demo"
    r = subprocess.run(
        [sys.executable, "-m", "vantage.cli", "demo", "--models", str(tiny_models), "--world",
         str(world), "--mission", os.path.join(REPO, "mission", "examples",
                                                "perceive_car.yaml"),
         "--out", str(out), "--timeout", "240"],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    print(r.stdout[-3000:], r.stderr[-2000:])
    assert r.returncode == 0
    # no navigation network in the models folder: the random baseline, said so
    assert "nav_proposed.pt is missing: flying the random-proposal baseline" in r.stdout
    assert "vantage train nav" in r.stdout
    for key in ("completed", "landed", "confidence", "plot", "video"):
        assert key in r.stdout
    for name in ("track.png", "camera.mp4", "events.jsonl", "trajectory.csv", "result.json"):
        assert (out / "run" / name).stat().st_size > 0, name


def test_demo_without_a_detector_says_which_command_makes_it(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vantage.cli", "demo", "--models", str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "ssd_vgg.pt is missing" in r.stderr and "make models" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.sitl
@pytest.mark.timeout(600)  # two sims and a companion process, one after another
def test_bench_e2e_measures_latency_rate_and_rss(tmp_path, tiny_models):
    from vantage.bench.bench_e2e import bench_e2e

    world = tmp_path / "w.yaml"
    world.write_text(yaml.safe_dump(WORLD))
    r = bench_e2e(seconds=3.0, checkpoint=str(tiny_models / "ssd_vgg.pt"), world=str(world))
    print(r)
    assert r["frames"] >= 5 and r["detector_hz"] > 1.0
    assert r["camera_hz"] >= r["detector_hz"] - 0.5
    # the reader cannot count more frames than the sim sends (the world's camera:
    # 30 fps of sim time, at speed factor 1): a frame counted twice would show here
    assert r["camera_hz"] <= 30.0 * 1.1
    assert 0 < r["frame_to_setpoint_ms_p50"] <= r["frame_to_setpoint_ms_p95"] < 2000
    # the memory is vantage companion's own (its detector and the shipped proposed
    # network loaded, or the random baseline without one), read from /proc
    shipped_nav = os.path.exists(os.path.join(REPO, "models", "nav_proposed.pt"))
    assert r["companion_policy"] == ("proposed" if shipped_nav else "random")
    assert r["peak_rss_mb"] >= r["companion_rss_mb"] > 50


def test_bench_e2e_without_a_detector_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vantage.cli", "bench", "e2e", "--checkpoint",
                        str(tmp_path / "none.pt")], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "none.pt is missing" in r.stderr
    assert "Traceback" not in r.stderr
