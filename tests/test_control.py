import math

import pytest

from flightsim.vehicle import Setpoint, Simulation, VehicleConfig
from flightsim.vehicle.control import (
    MOTOR_MAX_THRUST_N,
    Mixer,
    esc_to_thrust,
    thrust_to_esc,
)
from flightsim.vehicle.fdm import MOTOR_ARM_M


@pytest.mark.parametrize("bad", [
    dict(pos_ned_m=(0.0, float("nan"), -5.0)),
    dict(pos_ned_m=(0.0, 0.0, float("inf"))),
    dict(vel_ned_m_s=(1.0, 2.0)),
    dict(vel_ned_m_s="fast"),
    dict(acc_ned_m_s2=(0.0, None, 0.0)),
    dict(pos_ned_m=(0.0, 0.0, -5.0), yaw_rad=float("nan")),
    dict(pos_ned_m=(0.0, 0.0, -5.0), yaw_rate_rad_s="x"),
    dict(pos_ned_m=(0.0, 0.0, -5.0), yaw_rad=0.0, yaw_rate_rad_s=0.1),
    dict(),
    dict(yaw_rad=1.0),
])
def test_bad_setpoints_raise_value_error_naming_the_field(bad):
    with pytest.raises(ValueError) as err:
        Setpoint(**bad)
    named = [k for k in bad if k in str(err.value)]
    assert named or not bad or "at least one" in str(err.value)


def test_vehicle_never_ingests_a_bad_setpoint():
    sim = Simulation(VehicleConfig(initial_pos_ned_m=(0.0, 0.0, -10.0)))
    sim.arm()
    good = Setpoint.position(0.0, 0.0, -10.0)
    sim.set_setpoint(good)
    with pytest.raises(ValueError):
        sim.set_setpoint(Setpoint.position(float("nan"), 0.0, -10.0))
    with pytest.raises(TypeError):
        sim.set_setpoint((0.0, 0.0, -10.0))
    assert sim.setpoint is good
    sim.run_for(2.0)
    s = sim.state()
    assert all(math.isfinite(c) for c in s.pos_ned_m)
    assert math.dist(s.pos_ned_m, (0.0, 0.0, -10.0)) < 0.1


def test_thrust_curve_inverse():
    for i in range(1001):
        e = i / 1000
        assert abs(thrust_to_esc(esc_to_thrust(e)) - e) < 1e-5
    assert thrust_to_esc(-1.0) == 0.0
    assert thrust_to_esc(MOTOR_MAX_THRUST_N + 1.0) == 1.0


def _torques(f):
    """Torques (FRD) from per-motor thrusts, from the motor geometry directly."""
    from flightsim.vehicle.control import YAW_TORQUE_PER_THRUST_M
    from flightsim.vehicle.fdm import MOTOR_XY_FRD_M, MOTOR_YAW_SIGN
    tx = sum(-y * fi for (x, y), fi in zip(MOTOR_XY_FRD_M, f, strict=True))
    ty = sum(x * fi for (x, y), fi in zip(MOTOR_XY_FRD_M, f, strict=True))
    tz = sum(s * YAW_TORQUE_PER_THRUST_M * fi for s, fi in zip(MOTOR_YAW_SIGN, f, strict=True))
    return tx, ty, tz


def test_mixer_signs_and_allocation_exact_when_unsaturated():
    m = Mixer(min_thrust_n=0.5)
    for cmd in [(14.0, 0.2, 0.0, 0.0), (14.0, 0.0, -0.3, 0.0), (14.0, 0.0, 0.0, 0.05),
                (12.0, 0.1, 0.1, -0.02)]:
        f = m.mix(*cmd)
        assert abs(sum(f) - cmd[0]) < 1e-9
        assert all(abs(a - b) < 1e-9 for a, b in zip(_torques(f), cmd[1:], strict=True))
        assert not m.saturated_rp and not m.saturated_yaw
    # positive roll (right wing down) raises the left motors: AL (1) and FL (2)
    f = m.mix(14.0, 0.2, 0.0, 0.0)
    assert f[1] > 3.5 and f[2] > 3.5 and f[0] < 3.5 and f[3] < 3.5
    # positive pitch (nose up) raises the front motors: FR (0) and FL (2)
    f = m.mix(14.0, 0.0, 0.2, 0.0)
    assert f[0] > 3.5 and f[2] > 3.5
    # positive yaw (nose right) raises FR (0) and AL (1)
    f = m.mix(14.0, 0.0, 0.0, 0.05)
    assert f[0] > 3.5 and f[1] > 3.5


def test_mixer_attitude_wins_over_thrust_and_yaw_gives_way():
    m = Mixer(min_thrust_n=0.5)
    # full collective plus roll: roll torque kept whole, collective reduced
    f = m.mix(4 * MOTOR_MAX_THRUST_N, 1.0, 0.0, 0.0)
    assert all(0.5 - 1e-9 <= fi <= MOTOR_MAX_THRUST_N + 1e-9 for fi in f)
    assert abs(_torques(f)[0] - 1.0) < 1e-9
    assert sum(f) < 4 * MOTOR_MAX_THRUST_N and m.saturated_rp
    # huge yaw on top of roll/pitch: roll/pitch exact, yaw reduced, limits held
    f = m.mix(14.0, 0.3, -0.2, 5.0)
    tx, ty, tz = _torques(f)
    assert abs(tx - 0.3) < 1e-9 and abs(ty + 0.2) < 1e-9
    assert 0 < tz < 5.0 and m.saturated_yaw
    assert all(0.5 - 1e-9 <= fi <= MOTOR_MAX_THRUST_N + 1e-9 for fi in f)
    # impossible roll: scaled to the motors' range, never outside it
    f = m.mix(14.0, 10.0, 0.0, 0.0)
    assert all(0.5 - 1e-9 <= fi <= MOTOR_MAX_THRUST_N + 1e-9 for fi in f)
    assert _torques(f)[0] == pytest.approx((MOTOR_MAX_THRUST_N - 0.5) * 2 * MOTOR_ARM_M)


@pytest.mark.parametrize("axis,motors_up,rate_index,sign", [
    ("roll", (1, 2), 0, 1.0),
    ("pitch", (0, 2), 1, 1.0),
    ("yaw", (0, 1), 2, 1.0),
])
def test_each_motor_pair_turns_the_jsbsim_model_the_way_the_mixer_assumes(
        axis, motors_up, rate_index, sign):
    sim = Simulation(VehicleConfig(initial_pos_ned_m=(0.0, 0.0, -50.0)))
    esc = [0.40] * 4
    for i in motors_up:
        esc[i] = 0.45
    for _ in range(100):
        sim.fdm.set_motors(*esc)
        sim.fdm.step()
    rates = sim.state().rates_frd_rad_s
    assert sign * rates[rate_index] > 0.05, (axis, rates)
    others = [abs(r) for i, r in enumerate(rates) if i != rate_index]
    assert max(others) < 0.2 * abs(rates[rate_index])
