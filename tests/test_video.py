import math

import numpy as np
import pytest
from worldkit import tiny_world_config

from flightsim.camera.streamer import CameraStreamer
from flightsim.world.scene import World
from vantage_shared.camera_model import CameraInfo, CameraPose, camera_pose_from_vehicle
from vantage_shared.camera_stream import FrameReader
from vantage_shared.frames import euler_to_quat

CAR = {"kind": "car", "style": "suv", "pos_ne_m": [15.0, 0.0]}


class FakeSim:
    """The two things an observer reads from flightsim.vehicle.Simulation."""

    def __init__(self):
        self.time_us = 0
        self.q = euler_to_quat(0.05, -0.1, 0.3)

    def state(self):
        return type("S", (), {"time_us": self.time_us, "pos_ned_m": (0.0, 0.0, -8.0),
                              "q_ned_frd": self.q})()


class Commander:
    gimbal_pitch_rad = math.radians(-35)


@pytest.fixture(scope="module")
def world():
    with World(tiny_world_config([CAR]), seed=2) as w:
        yield w


def test_streamer_sends_30_stamped_frames_per_sim_second(world):
    with FrameReader(port=0, host="127.0.0.1") as reader:
        cam = CameraStreamer(world, [("127.0.0.1", reader.port)])
        sim, cmd = FakeSim(), Commander()
        frames = []
        try:
            while sim.time_us < 1_000_000:
                cam.on_step(sim, cmd)
                f = reader.read(timeout_s=0.0005) if cam.frame_id > len(frames) else None
                if f is not None:
                    frames.append(f)
                sim.time_us += 4000  # a 250 Hz observer
            while (f := reader.read(timeout_s=0.5)) is not None:
                frames.append(f)
        finally:
            cam.close()
    assert len(frames) == 30 and cam.frame_id == 30
    assert [f.frame_id for f in frames] == list(range(30))
    stamps = np.array([f.time_usec for f in frames])
    assert stamps[0] == 0 and np.all(np.diff(stamps) >= 32000) and np.all(np.diff(stamps) <= 36000)
    expect = camera_pose_from_vehicle((0.0, 0.0, -8.0), sim.q, math.radians(-35),
                                      world.camera.mount_frd_m)
    assert np.allclose(frames[-1].pose.pos_ned_m, expect.pos_ned_m)
    assert np.allclose(frames[-1].pose.q_ned_cam, expect.q_ned_cam)
    assert frames[0].intrinsics == world.intrinsics
    assert frames[0].image.shape == (240, 420, 3)


def test_gimbal_pitch_from_commander_or_config(world):
    cam = CameraStreamer(world, [("127.0.0.1", 9)])
    try:
        assert cam.pitch_rad(Commander()) == pytest.approx(math.radians(-35))
        assert cam.pitch_rad(object()) == pytest.approx(math.radians(-20))  # config default
        assert cam.pitch_rad(None) == pytest.approx(math.radians(-20))
    finally:
        cam.close()


def test_gimbal_pose_keeps_yaw_drops_roll():
    q = euler_to_quat(0.3, 0.2, 1.0)  # vehicle rolled and pitched
    pose = camera_pose_from_vehicle((1.0, 2.0, -5.0), q, -0.5)
    level = CameraPose.from_gimbal((1.0, 2.0, -5.0), 1.0, -0.5)
    assert np.allclose(pose.q_ned_cam, level.q_ned_cam)


def test_camera_info_for_mavlink(world):
    info = CameraInfo.from_config(world.camera, port=5600)
    assert (info.resolution_h, info.resolution_v, info.framerate_hz) == (420, 240, 30.0)
    assert info.stream_uri == "udp://127.0.0.1:5600"
    assert info.hfov_deg == pytest.approx(78.0)
    # focal length and sensor width give the same field of view
    assert 2 * math.degrees(math.atan(info.sensor_size_h_mm / 2 / info.focal_length_mm)) == \
        pytest.approx(78.0)


@pytest.mark.slow
def test_render_worker_process_sends_the_same_frames(world):
    pose = CameraPose.look_at((0.0, -3.0, -4.0), world.targets[0].center_ned_m)
    got = {}
    with FrameReader(port=0, host="127.0.0.1") as reader:
        for worker in (False, True):
            cam = CameraStreamer(world, [("127.0.0.1", reader.port)], encoding="raw",
                                 worker=worker)
            cam.frame_id = 10 if worker else 0
            cam.render_done_ns = {}
            try:
                cam.capture(pose, 123_456)
            finally:
                cam.close()
            got[worker] = reader.read(timeout_s=10.0)
            assert list(cam.render_done_ns) == [cam.frame_id - 1]
    assert got[True].frame_id == 10 and got[True].time_usec == 123_456
    assert np.array_equal(got[True].image, got[False].image)


def test_camera_info_packs_into_mavlink_messages(world):
    from pymavlink.dialects.v20 import common as mav

    info = CameraInfo.from_config(world.camera, port=5600)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=100)
    for msg in (mav.MAVLink_camera_information_message(**info.camera_information_fields(1234)),
                mav.MAVLink_video_stream_information_message(
                    **info.video_stream_information_fields())):
        decoded = link.decode(bytearray(msg.pack(link)))
        assert decoded.get_type() == msg.get_type()
    cam = link.decode(bytearray(mav.MAVLink_camera_information_message(
        **info.camera_information_fields(1234)).pack(link)))
    assert (cam.resolution_h, cam.resolution_v) == (420, 240)
    assert cam.focal_length == pytest.approx(info.focal_length_mm, rel=1e-6)
    assert cam.flags & mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
    vs = link.decode(bytearray(mav.MAVLink_video_stream_information_message(
        **info.video_stream_information_fields()).pack(link)))
    assert vs.uri == "udp://127.0.0.1:5600" and vs.hfov == 78 and vs.framerate == 30.0
