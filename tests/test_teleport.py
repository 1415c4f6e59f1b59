import math

import numpy as np
import pytest

from flightsim.vehicle.teleport import TeleportVehicle
from vantage_shared.camera_model import camera_pose_from_vehicle


def test_teleport_pose_clock_and_velocity():
    v = TeleportVehicle()
    v.set_pose((0.0, 0.0, -5.0), yaw_rad=0.5)
    v.run_for(0.5)
    v.set_pose((1.0, 2.0, -5.0))
    s = v.state()
    assert s.time_us == 500_000 and s.pos_ned_m == (1.0, 2.0, -5.0)
    assert np.allclose(s.vel_ned_m_s, (2.0, 4.0, 0.0))
    assert s.yaw_rad == pytest.approx(0.5)
    assert not s.landed
    # a level vehicle's accelerometer reads -g on its z axis
    assert np.allclose(s.specific_force_frd_m_s2, (0, 0, -9.80665))
    cam = camera_pose_from_vehicle(s.pos_ned_m, s.q_ned_frd, math.radians(-30))
    assert cam.pos_ned_m == s.pos_ned_m
    with pytest.raises(ValueError):
        v.set_pose((0.0, math.nan, 0.0))
