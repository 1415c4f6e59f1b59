"""``vantage sim --world``: stamped camera frames on the video port on the MAVLink
clock, CAMERA_INFORMATION / VIDEO_STREAM_INFORMATION answered."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from vantage_shared.camera_stream import FrameReader

# a red car well away from home (the vehicle sits at home on the ground)
TINY = {
    "name": "tiny", "extent_m": 60, "spawn_radius_m": 20,
    "ground": {"base": "grass", "texture_size": 512, "parking_lot": False},
    "sun": {"azimuth_deg": [200, 200], "elevation_deg": [45, 45]},
    "population": {k: 0 for k in ("cars", "persons", "trees", "hedges", "walls", "buildings",
                                  "distractors")},
    "objects": [{"kind": "car", "style": "saloon", "pos_ne_m": [25.0, 0.0], "yaw_deg": 90.0,
                 "color": [0.8, 0.1, 0.1]}],
}


REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def tiny_world_file(tmp_path, objects=None) -> str:
    data = dict(TINY)
    if objects is not None:
        data["objects"] = objects
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.sitl
def test_world_streams_frames_on_the_mavlink_clock(sitl, tmp_path):
    with FrameReader(port=0, host="127.0.0.1") as video:
        sp, c = sitl(1.0, "--world", tiny_world_file(tmp_path), "--video-port", str(video.port))
        frames = []
        for _ in range(6):
            f = video.read(timeout_s=10.0)
            latest = video.read_latest()  # the newest: the client's messages lag behind it
            f = latest or f
            assert f is not None, "no camera frame"
            # one clock: the first telemetry stamped at or after the frame's stamp
            # comes within 30 ms of it (ATTITUDE streams at 100 Hz of sim time)
            m = c.wait(lambda m, f=f: m.get_type() == "ATTITUDE"
                       and m.time_boot_ms * 1000 >= f.time_usec, 3.0)
            assert m is not None
            assert m.time_boot_ms * 1000 - f.time_usec <= 30_000, (f.time_usec, m.time_boot_ms)
            frames.append(f)
        ids = [f.frame_id for f in frames]
        assert ids == sorted(ids) and len(set(ids)) == len(ids)
        for a, b in zip(frames, frames[1:], strict=False):
            # stamps on the 30 Hz sim-time schedule (10 ms loop ticks)
            dt = b.time_usec - a.time_usec
            assert dt > 0 and abs(dt - round(dt / 33_333) * 33_333) <= 10_000
        f = frames[-1]
        assert f.image.shape == (240, 420, 3)
        assert (f.intrinsics.width, f.intrinsics.height) == (420, 240)
        # the vehicle is on the ground at home: the camera is just above it
        assert abs(f.pose.pos_ned_m[0]) < 0.2 and -0.5 < f.pose.pos_ned_m[2] < 0

        ack = c.command(512, 259)  # REQUEST_MESSAGE CAMERA_INFORMATION
        assert ack.result == 0
        info = c.last.get("CAMERA_INFORMATION") or c.wait_type("CAMERA_INFORMATION", 2.0)
        assert info is not None and (info.resolution_h, info.resolution_v) == (420, 240)
        assert bytes(info.vendor_name).rstrip(b"\0") == b"Vantage"
        assert c.command(512, 269).result == 0  # VIDEO_STREAM_INFORMATION
        vs = c.last.get("VIDEO_STREAM_INFORMATION") or c.wait_type("VIDEO_STREAM_INFORMATION", 2.0)
        assert vs is not None and vs.uri == f"udp://127.0.0.1:{video.port}"
        assert vs.framerate == pytest.approx(30.0) and vs.hfov == 78
    out = sp.stop()
    assert "world tiny seed 0, 1 targets" in out


@pytest.mark.sitl
def test_bad_world_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nextent_m: -3\n")
    r = subprocess.run([sys.executable, "-m", "vantage.cli", "sim", "--world", str(bad),
                        "--api-port", "0", "--gcs-port", "0", "--api-target", "0",
                        "--gcs-target", "0"], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert "bad.yaml: extent_m" in r.stderr and "Traceback" not in r.stderr
