"""Closed-loop flight: the measured targets of the vehicle issue."""

import math

import pytest

from flightsim.vehicle import Setpoint, Simulation, VehicleConfig
from flightsim.vehicle.config import WindConfig
from vantage_shared.frames import wrap_pi


def hovering(n=0.0, e=0.0, d=-10.0, **cfg) -> Simulation:
    sim = Simulation(VehicleConfig(initial_pos_ned_m=(n, e, d), **cfg))
    sim.arm()
    sim.set_setpoint(Setpoint.position(n, e, d, yaw_rad=0.0))
    sim.run_for(3.0)
    return sim


def tilt_deg(s) -> float:
    r, p, _ = s.euler_rad
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))


def position_rms(sim, target, seconds) -> float:
    acc = 0.0
    n = int(seconds * 50)
    for _ in range(n):
        sim.step(10)
        acc += math.dist(sim.fdm.pos_ned_m(), target) ** 2
    return math.sqrt(acc / n)


def test_hover_30s_rms_within_5cm():
    sim = hovering()
    assert position_rms(sim, (0.0, 0.0, -10.0), 30.0) <= 0.05


def test_hover_in_5ms_wind_with_moderate_turbulence_within_half_a_metre():
    sim = hovering(wind=WindConfig(velocity_ned_m_s=(5.0, 0.0, 0.0), turbulence="moderate"),
                   seed=11)
    sim.run_for(5.0)  # integrators take up the steady wind
    assert sim.fdm["atmosphere/turb-type"] == 3
    assert position_rms(sim, (0.0, 0.0, -10.0), 30.0) <= 0.5
    # the wind is really there: air moving north pushes north, so the vehicle
    # leans back against it (nose up)
    assert sim.state().euler_rad[1] > math.radians(0.3)


def test_10m_step_settles_within_6s_with_small_overshoot():
    sim = hovering()
    sim.set_setpoint(Setpoint.position(10.0, 0.0, -10.0, yaw_rad=0.0))
    t0, settled_at, peak = sim.time_s, None, 0.0
    for _ in range(10 * 50):
        sim.step(10)
        p = sim.fdm.pos_ned_m()
        peak = max(peak, p[0])
        inside = math.dist(p, (10.0, 0.0, -10.0)) <= 0.3
        if not inside:
            settled_at = None
        elif settled_at is None:
            settled_at = sim.time_s - t0
    assert settled_at is not None and settled_at <= 6.0
    assert (peak - 10.0) / 10.0 <= 0.10


def test_90deg_yaw_step_within_2s():
    sim = hovering()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -10.0, yaw_rad=math.pi / 2))
    t0, settled_at = sim.time_s, None
    for _ in range(4 * 100):
        sim.step(5)
        err = abs(wrap_pi(sim.fdm.get_psi() - math.pi / 2))
        if err > math.radians(3.0):
            settled_at = None
        elif settled_at is None:
            settled_at = sim.time_s - t0
    assert settled_at is not None and settled_at <= 2.0
    assert math.dist(sim.fdm.pos_ned_m(), (0.0, 0.0, -10.0)) < 0.1


def test_takeoff_and_landing_without_tip_over_nan_or_ground_penetration():
    sim = Simulation(VehicleConfig())
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -10.0))
    worst_tilt, lowest = 0.0, -1.0
    for _ in range(12 * 50):
        sim.step(10)
        s = sim.state()
        worst_tilt = max(worst_tilt, tilt_deg(s))
        lowest = max(lowest, s.pos_ned_m[2])
        assert all(math.isfinite(c) for c in s.pos_ned_m + s.vel_ned_m_s + s.q_ned_frd)
    assert abs(sim.state().pos_ned_m[2] + 10.0) < 0.2
    sim.set_setpoint(Setpoint.velocity(0.0, 0.0, 0.7))
    for _ in range(25 * 50):
        sim.step(10)
        s = sim.state()
        worst_tilt = max(worst_tilt, tilt_deg(s))
        lowest = max(lowest, s.pos_ned_m[2])
        if s.landed:
            break
    assert s.landed and s.ground_contact
    assert worst_tilt < 5.0
    # CG never below its resting height on the gear (0.15 m) by more than gear compression
    assert lowest < -0.13
    assert math.hypot(s.pos_ned_m[0], s.pos_ned_m[1]) < 0.2


def test_same_config_and_seed_give_the_same_trajectory_bit_for_bit():
    def fly(seed):
        sim = Simulation(VehicleConfig(seed=seed, wind=WindConfig(velocity_ned_m_s=(3.0, 1.0, 0.0),
                                                                  turbulence="severe")))
        sim.arm()
        sim.set_setpoint(Setpoint.position(5.0, 3.0, -8.0))
        track = []
        for _ in range(40):
            sim.step(50)
            track.append(sim.state().pos_ned_m)
        return track

    a, b, c = fly(5), fly(5), fly(6)
    assert a == b
    assert a != c  # the seed drives the turbulence


def test_velocity_acceleration_and_yaw_rate_setpoints():
    sim = hovering()
    sim.set_setpoint(Setpoint.velocity(2.0, -1.0, 0.0))
    sim.run_for(4.0)
    v = sim.state().vel_ned_m_s
    assert math.dist(v, (2.0, -1.0, 0.0)) < 0.1
    sim.set_setpoint(Setpoint(acc_ned_m_s2=(0.0, 1.0, 0.0)))
    v0 = sim.state().vel_ned_m_s[1]
    sim.run_for(2.0)
    assert sim.state().vel_ned_m_s[1] - v0 == pytest.approx(2.0, abs=0.4)
    sim = hovering()
    sim.set_setpoint(Setpoint(pos_ned_m=(0.0, 0.0, -10.0), yaw_rate_rad_s=0.5))
    sim.run_for(1.0)
    y0 = sim.state().yaw_rad
    sim.run_for(2.0)
    assert wrap_pi(sim.state().yaw_rad - y0) == pytest.approx(1.0, abs=0.05)


def test_limits_hold_speed_tilt_climb_and_descent():
    sim = hovering(d=-30.0)
    sim.set_setpoint(Setpoint.position(200.0, 0.0, -30.0))
    vmax = tmax = 0.0
    for _ in range(15 * 50):
        sim.step(10)
        s = sim.state()
        vmax = max(vmax, math.hypot(s.vel_ned_m_s[0], s.vel_ned_m_s[1]))
        tmax = max(tmax, tilt_deg(s))
    assert 11.0 < vmax <= 12.0 + 0.3
    assert tmax <= 35.0 + 2.0
    sim.set_setpoint(Setpoint.position(s.pos_ned_m[0], 0.0, -80.0))
    sim.run_for(6.0)
    assert -sim.state().vel_ned_m_s[2] == pytest.approx(3.0, abs=0.15)
    sim.set_setpoint(Setpoint.position(s.pos_ned_m[0], 0.0, -5.0))
    sim.run_for(6.0)
    assert sim.state().vel_ned_m_s[2] == pytest.approx(1.5, abs=0.1)


def test_disarmed_in_the_air_it_falls_and_stays_on_the_ground_as_a_wreck():
    # JSBSim's gear springs alone bounced a 10 m/s touchdown to 80 m and on to NaN
    sim = Simulation(VehicleConfig())
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -6.0))
    sim.run_for(8.0)
    sim.disarm()
    highest_after_impact = None
    for _ in range(40):
        sim.run_for(0.1)
        s = sim.state()
        assert all(math.isfinite(x) for x in s.pos_ned_m)
        if sim.wrecked:
            highest_after_impact = min(highest_after_impact or 0.0, s.pos_ned_m[2])
    assert sim.wrecked
    assert highest_after_impact > -0.5  # never above half a metre once it hit
    assert s.landed and s.ground_contact and math.hypot(*s.vel_ned_m_s) == 0.0
    # armed again, it flies again
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -3.0))
    sim.run_for(6.0)
    assert not sim.wrecked and abs(sim.state().pos_ned_m[2] + 3.0) < 0.3


def test_a_normal_landing_is_no_wreck():
    sim = Simulation(VehicleConfig())
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -5.0))
    sim.run_for(6.0)
    sim.set_setpoint(Setpoint.velocity(0.0, 0.0, 1.5))  # MPC_Z_VEL_MAX_DN
    sim.run_for(8.0)
    assert sim.state().landed and not sim.wrecked
