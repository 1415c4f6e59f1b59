"""The vehicle flying in a world, with the camera and the collision checker as
step observers, the way the `vantage sim` loop will run them."""

import math

from worldkit import tiny_world_config

from flightsim.camera.streamer import CameraStreamer
from flightsim.vehicle import Setpoint, Simulation, VehicleConfig
from flightsim.world.collision import CollisionChecker
from flightsim.world.scene import World
from vantage_shared.camera_stream import FrameReader


class Commander:
    def __init__(self):
        self.gimbal_pitch_rad = math.radians(-10)
        self.collisions = []

    def report_collision(self, text):
        self.collisions.append(text)


def test_flying_into_a_pole_is_reported_and_frames_are_streamed():
    objects = [{"kind": "distractor", "style": "pole", "pos_ne_m": [12.0, 0.0]},
               {"kind": "car", "style": "hatchback", "pos_ne_m": [25.0, 4.0]}]
    with World(tiny_world_config(objects), seed=0) as world, \
            FrameReader(port=0, host="127.0.0.1") as reader:
        sim, cmd = Simulation(VehicleConfig()), Commander()
        camera = CameraStreamer(world, [("127.0.0.1", reader.port)])
        checker = CollisionChecker(world, radius_m=0.3)
        observers = [camera, checker]
        frames = []
        try:
            sim.arm()
            sim.set_setpoint(Setpoint.position(0.0, 0.0, -2.0))
            steps = sim.config.physics_hz // 50  # observers at 50 Hz of sim time
            while sim.time_s < 12.0 and not cmd.collisions:
                if sim.time_s > 4.0:
                    sim.set_setpoint(Setpoint.position(20.0, 0.0, -2.0))
                sim.step(steps)
                for ob in observers:
                    ob.on_step(sim, cmd)
                # the companion reads as frames come (raw frames would overflow the
                # socket buffer if left to the end)
                while camera.frame_id > len(frames) and (f := reader.read(0.05)) is not None:
                    frames.append(f)
        finally:
            camera.close()
    assert len(cmd.collisions) == 1 and "pole" in cmd.collisions[0]
    assert 10.5 < sim.state().pos_ned_m[0] < 12.0  # stopped at the pole, not past it
    # 30 Hz of sim time from the start (on the ground too), stamps from the sim clock
    assert frames[0].time_usec <= 40_000 and abs(len(frames) - 30 * sim.time_s) <= 2
    assert frames[-1].pose.pos_ned_m[0] > 9.0  # the last frames were taken near the pole
    assert all(b.time_usec > a.time_usec for a, b in zip(frames, frames[1:], strict=False))
