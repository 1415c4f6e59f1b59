"""The JSBSim edge: units, the thrust curve we control with, forces and energy."""

import math

import pytest

from flightsim.vehicle import Setpoint, Simulation, VehicleConfig
from flightsim.vehicle.control import esc_to_thrust
from flightsim.vehicle.fdm import F450, FT_TO_M, GEAR_HEIGHT_M, LBF_TO_N, M_S_TO_FPS, SLUG_TO_KG
from vantage_shared.frames import GRAVITY_M_S2


def test_unit_constants_are_the_definitions_and_agree_with_jsbsim():
    # the international foot and pound-force, exactly as defined (1959; g_n)
    assert FT_TO_M == 0.3048
    assert LBF_TO_N == pytest.approx(0.45359237 * GRAVITY_M_S2, rel=1e-12)
    assert M_S_TO_FPS == pytest.approx(1 / 0.3048, rel=1e-15)
    # and JSBSim's own metres and kilograms, read beside its feet and slugs
    fdm = F450(VehicleConfig())
    assert fdm["position/h-sl-meters"] == pytest.approx(fdm["position/h-sl-ft"] * FT_TO_M,
                                                        rel=1e-9)
    assert fdm["inertia/mass-slugs"] * SLUG_TO_KG == pytest.approx(1.4, rel=1e-6)


def test_starts_on_the_gear_at_home():
    fdm = F450(VehicleConfig())
    assert fdm.ground_contact()
    n, e, d = fdm.pos_ned_m()
    assert abs(n) < 0.01 and abs(e) < 0.01 and abs(d + GEAR_HEIGHT_M) < 0.01
    lat, lon, alt = fdm.geodetic()
    assert lat == pytest.approx(40.6301, abs=1e-6) and lon == pytest.approx(22.9563, abs=1e-6)
    assert fdm.mass_kg() == pytest.approx(1.4, rel=1e-6)


@pytest.mark.parametrize("esc", [0.15, 0.25, 0.35, 0.40])
def test_thrust_curve_matches_model(esc):
    """Static thrust measured on the ground (below lift-off) vs the curve we invert."""
    fdm = F450(VehicleConfig())
    fdm.set_motors(esc, esc, esc, esc)
    for _ in range(1000):
        fdm.step()
    assert fdm.ground_contact()
    measured = fdm.motors().thrust_n
    for t in measured:
        assert t == pytest.approx(esc_to_thrust(esc), rel=0.03)


def test_hover_thrust_is_weight_and_imu_reads_one_g():
    sim = Simulation(VehicleConfig(initial_pos_ned_m=(0.0, 0.0, -10.0)))
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -10.0))
    sim.run_for(5.0)
    s = sim.state()
    assert sum(s.motors.thrust_n) == pytest.approx(1.4 * GRAVITY_M_S2, rel=0.02)
    fx, fy, fz = s.specific_force_frd_m_s2
    assert abs(fx) < 0.1 and abs(fy) < 0.1 and fz == pytest.approx(-GRAVITY_M_S2, rel=0.02)
    # motors: plausible hover rpm of a 9.4-inch prop, all spinning
    assert all(4000 < rpm < 6000 for rpm in s.motors.rpm)


def test_energy_is_integrated_power():
    sim = Simulation(VehicleConfig(initial_pos_ned_m=(0.0, 0.0, -10.0)))
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -10.0))
    sim.run_for(3.0)
    e0 = sim.state().energy_j
    p = sum(sim.state().motors.power_w)
    sim.run_for(10.0)
    e1 = sim.state().energy_j
    assert 100.0 < p < 400.0  # an F450 hovers on ~150-250 W
    assert (e1 - e0) == pytest.approx(10.0 * p, rel=0.02)


def test_disarmed_motors_stop():
    sim = Simulation(VehicleConfig())
    sim.arm()
    sim.run_for(1.0)
    assert all(r > 500 for r in sim.state().motors.rpm)  # idle spin when armed
    sim.disarm()
    sim.run_for(3.0)
    assert all(r < 50 for r in sim.state().motors.rpm)
    assert not math.isnan(sim.state().pos_ned_m[2])
