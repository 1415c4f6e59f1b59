"""The commander in-process: modes, transitions, failsafes, all in sim time."""

import math

import pytest

from flightsim.autopilot.commander import Commander, Result
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import Simulation
from vantage_shared.px4_modes import FlightMode


def make():
    sim = Simulation()
    return sim, Commander(sim)


def run(sim, cmd, seconds, each=None):
    for _ in range(int(round(seconds * 100))):
        if each is not None:
            each()
        cmd.update()
        sim.step(5)


def run_while(sim, cmd, cond, sim_s: float, what: str, step_s: float = 0.01) -> None:
    """Run while ``cond()`` holds, at most ``sim_s`` of sim time (then fail saying
    what it waited for)."""
    end_s = sim.time_s + sim_s
    while cond():
        assert sim.time_s < end_s, f"{what}: still not after {sim_s} s of sim time"
        run(sim, cmd, step_s)


def texts(cmd):
    out = [t for _, t in cmd.messages]
    cmd.messages.clear()
    return out


def flying(alt=5.0):
    sim, cmd = make()
    cmd.params.set("MIS_TAKEOFF_ALT", alt)
    assert cmd.arm().ok and cmd.takeoff().ok
    run(sim, cmd, alt / 1.5 + 3)
    assert cmd.mode == FlightMode.HOLD and not cmd.landed
    return sim, cmd


# (mode requested, allowed when landed and disarmed, allowed when flying) — PX4 without RC
TRANSITIONS = [
    (FlightMode.MANUAL, False, False),
    (FlightMode.ALTCTL, False, False),
    (FlightMode.POSCTL, False, False),
    (FlightMode.STABILIZED, False, False),
    (FlightMode.ACRO, False, False),
    (FlightMode.OFFBOARD, False, False),  # no setpoint stream
    (FlightMode.MISSION, False, False),  # no mission
    (FlightMode.ORBIT, False, False),  # only through DO_ORBIT
    (FlightMode.HOLD, True, True),
    (FlightMode.LAND, True, True),
    (FlightMode.RTL, True, True),
    (FlightMode.TAKEOFF, True, True),
]


@pytest.mark.parametrize("mode,on_ground,in_air", TRANSITIONS)
def test_mode_transition_table(mode, on_ground, in_air):
    sim, cmd = make()
    cmd.update()
    start = cmd.mode
    v = cmd.set_mode(mode)
    assert v.ok is on_ground or mode == start, v
    if not v.ok:
        assert v.result == Result.DENIED and cmd.mode == start
        assert any("not possible" in t for t in texts(cmd))


@pytest.fixture(scope="module")
def airborne():
    return flying(4.0)


@pytest.mark.parametrize("mode,on_ground,in_air", TRANSITIONS)
def test_mode_transition_table_in_air(airborne, mode, on_ground, in_air):
    sim, cmd = airborne
    cmd.set_mode(FlightMode.HOLD)
    v = cmd.set_mode(mode)
    assert v.ok is in_air, v
    if v.ok:
        assert cmd.mode == mode
    else:
        assert cmd.mode == FlightMode.HOLD
    cmd.set_mode(FlightMode.HOLD)
    run(sim, cmd, 0.1)


def test_offboard_needs_one_second_of_setpoints_then_engages():
    sim, cmd = flying()
    sp = Setpoint.position(3.0, 0.0, -5.0)
    run(sim, cmd, 0.5, lambda: cmd.offboard_setpoint(sp))
    assert not cmd.set_mode(FlightMode.OFFBOARD).ok
    run(sim, cmd, 0.6, lambda: cmd.offboard_setpoint(sp))
    assert cmd.set_mode(FlightMode.OFFBOARD).ok
    run(sim, cmd, 8.0, lambda: cmd.offboard_setpoint(sp))
    assert math.dist(cmd.state.pos_ned_m, sp.pos_ned_m) < 0.3


def test_offboard_loss_holds_after_com_of_loss_t_then_does_com_obl_rc_act():
    sim, cmd = flying()
    cmd.params.set("COM_OBL_RC_ACT", 4)  # Land
    cmd.params.set("COM_OF_LOSS_T", 0.5)
    sp = Setpoint.position(0.0, 0.0, -5.0)
    run(sim, cmd, 1.2, lambda: cmd.offboard_setpoint(sp))
    assert cmd.set_mode(FlightMode.OFFBOARD).ok
    run(sim, cmd, 0.5, lambda: cmd.offboard_setpoint(sp))
    t_last = cmd.offboard.last_us
    texts(cmd)
    run_while(sim, cmd, lambda: cmd.mode == FlightMode.OFFBOARD, 5.0, "offboard loss")
    assert cmd.mode == FlightMode.HOLD
    assert 0.5 <= (sim.time_us - t_last) * 1e-6 <= 0.52  # COM_OF_LOSS_T in sim time
    assert any("offboard control lost" in t for t in texts(cmd))
    t_hold = sim.time_us
    run_while(sim, cmd, lambda: cmd.mode == FlightMode.HOLD, 30.0, "COM_OBL_RC_ACT after Hold")
    assert cmd.mode == FlightMode.LAND
    assert (sim.time_us - t_hold) * 1e-6 == pytest.approx(cmd.params["COM_FAIL_ACT_T"], abs=0.02)


def test_prearm_check_refuses_low_battery_unless_forced():
    sim, cmd = make()
    sim.energy_j = 0.99 * 5.0 * 3600 * 11.1
    v = cmd.arm()
    assert v.result == Result.DENIED and "battery" in v.reason and not cmd.armed
    assert cmd.arm(force=True).ok and cmd.armed


def test_auto_disarm_preflight_and_after_landing():
    sim, cmd = make()
    cmd.params.set("COM_DISARM_PRFLT", 3.0)
    cmd.arm()
    run(sim, cmd, 2.9)
    assert cmd.armed
    run(sim, cmd, 0.2)
    assert not cmd.armed and any("preflight" in t for t in texts(cmd))

    sim, cmd = flying(3.0)
    assert cmd.land().ok
    run_while(sim, cmd, lambda: not cmd.landed, 30.0, "landing", 0.05)
    landed_at = sim.time_s
    run_while(sim, cmd, lambda: cmd.armed, 10.0, "auto-disarm after landing", 0.05)
    assert sim.time_s - landed_at == pytest.approx(2.0, abs=0.06)  # COM_DISARM_LAND


def test_disarm_in_air_refused_unless_forced():
    sim, cmd = flying(3.0)
    assert cmd.disarm().result == Result.DENIED and cmd.armed
    assert cmd.disarm(force=True).ok and not cmd.armed


def test_geofence_breach_returns_home():
    sim, cmd = flying(4.0)
    cmd.params.set("GF_MAX_HOR_DIST", 6.0)
    cmd.params.set("GF_ACTION", 3)
    cmd.params.set("RTL_RETURN_ALT", 5.0)
    assert cmd.reposition((10.0, 0.0, -4.0)).ok
    run(sim, cmd, 6.0)
    assert cmd.mode == FlightMode.RTL
    assert any("Geofence" in t for t in texts(cmd))


def test_data_link_loss_action():
    sim, cmd = flying(3.0)
    cmd.params.set("NAV_DLL_ACT", 3)  # Land
    cmd.params.set("COM_DL_LOSS_T", 5)
    cmd.link_heartbeat()
    run(sim, cmd, 4.9)
    assert cmd.mode == FlightMode.HOLD
    run(sim, cmd, 0.3)
    assert cmd.mode == FlightMode.LAND and any("data link" in t for t in texts(cmd))


def test_collision_ends_the_flight_as_a_crash():
    sim, cmd = flying(3.0)
    cmd.report_collision("hit tree_3")
    assert not cmd.armed and cmd.crashed and cmd.collisions == 1
    assert any("Collision: hit tree_3" in t for t in texts(cmd))


def test_orbit_limits_and_centripetal_cap():
    sim, cmd = flying(4.0)
    assert cmd.orbit_start((0, 0, -4), 0.5, 1.0, 0).result == Result.DENIED
    assert cmd.orbit_start((0, 0, -4), 5000.0, 1.0, 0).result == Result.DENIED
    assert cmd.orbit_start((0, 0, -4), 2.0, 10.0, 0).ok
    assert cmd.orbit.speed_m_s == pytest.approx(2.0)  # sqrt(2 m/s^2 * 2 m)


def test_gimbal_pitch_clamped():
    sim, cmd = make()
    cmd.set_gimbal(math.radians(-120), None)
    assert cmd.gimbal_pitch_rad == pytest.approx(math.radians(-90))
    cmd.set_gimbal(math.radians(45), None)
    assert cmd.gimbal_pitch_rad == pytest.approx(math.radians(30))
    cmd.set_gimbal(math.nan, None)
    assert cmd.gimbal_pitch_rad == pytest.approx(math.radians(30))


def test_teleport_mode_places_the_vehicle_without_flying():
    sim = Simulation()
    cmd = Commander(sim, teleport=True)
    cmd.offboard_setpoint(Setpoint.position(12.0, -4.0, -20.0, yaw_rad=1.0))
    cmd.update()
    sim.advance_clock(5)
    s = sim.state()
    assert math.dist(s.pos_ned_m, (12.0, -4.0, -20.0)) < 0.01
    assert s.yaw_rad == pytest.approx(1.0, abs=1e-6)
    assert sim.time_us == 10_000


def _item(seq, cmd, n=None, e=None, rel_alt=0.0, p1=0.0, frame=6):
    from flightsim.autopilot.auto_mission import MissionItem

    home = Simulation().fdm.frame if not hasattr(_item, "home") else _item.home
    _item.home = home
    if n is None:
        x = y = 0
    else:
        lat, lon, _ = home.to_geodetic(n, e, 0.0)
        x, y = round(lat * 1e7), round(lon * 1e7)
    return MissionItem(seq, frame, cmd, 0, 1, p1, 0.0, 0.0, math.nan, x, y, rel_alt)


def test_mission_takeoff_waypoint_loiter_time_land_then_disarm():
    sim, cmd = make()
    cmd.set_mission([_item(0, 22, rel_alt=4.0), _item(1, 16, 8.0, 0.0, 4.0),
                     _item(2, 19, 8.0, 6.0, 5.0, p1=3.0), _item(3, 21, 0.0, 6.0)])
    assert cmd.set_mode(FlightMode.MISSION).ok and cmd.arm().ok
    reached_at = {}
    for _ in range(6000):
        run(sim, cmd, 0.01)
        while cmd.mission_reached:
            reached_at[cmd.mission_reached.popleft()] = sim.time_s
        if not cmd.armed:
            break
    assert sorted(reached_at) == [0, 1, 2, 3]
    p = cmd.state.pos_ned_m
    assert math.hypot(p[0] - 0.0, p[1] - 6.0) < 1.0 and cmd.landed and not cmd.armed
    assert cmd.mission_finished
    # NAV_LOITER_TIME held its 3 s: item 2 completes >= 3 s after the vehicle got there
    assert reached_at[2] - reached_at[1] >= 3.0 + 6.0 / cmd.params["MPC_XY_CRUISE"]


def test_mission_return_to_launch_item_lands_at_home():
    sim, cmd = make()
    cmd.params.set("RTL_RETURN_ALT", 6.0)
    cmd.set_mission([_item(0, 22, rel_alt=4.0), _item(1, 16, 10.0, 5.0, 4.0), _item(2, 20)])
    assert cmd.set_mode(FlightMode.MISSION).ok and cmd.arm().ok
    max_alt = 0.0
    for _ in range(8000):
        run(sim, cmd, 0.01)
        max_alt = max(max_alt, -cmd.state.pos_ned_m[2])
        if not cmd.armed:
            break
    p = cmd.state.pos_ned_m
    assert math.hypot(p[0], p[1]) < 1.0 and not cmd.armed
    assert max_alt == pytest.approx(6.0, abs=0.4)  # climbed to RTL_RETURN_ALT first


def test_rtl_mode_returns_and_lands():
    sim, cmd = flying(4.0)
    cmd.params.set("RTL_RETURN_ALT", 5.0)
    assert cmd.reposition((8.0, -6.0, -4.0)).ok
    run(sim, cmd, 6.0)
    assert cmd.return_to_launch().ok
    for _ in range(4000):
        run(sim, cmd, 0.01)
        if cmd.landed:
            break
    assert math.hypot(*cmd.state.pos_ned_m[:2]) < 1.0


def test_reposition_refuses_out_of_envelope_and_keeps_holding():
    sim, cmd = flying(3.0)
    assert cmd.reposition((50_000.0, 0.0, -5.0)).result == Result.DENIED
    assert cmd.reposition((0.0, 0.0, math.nan)).result == Result.DENIED
    assert cmd.mode == FlightMode.HOLD


def test_step_observers_run_every_tick_at_a_fixed_sim_rate():
    from flightsim.sitl import Sitl, SitlOptions

    seen = []

    class Probe:
        def on_step(self, sim, commander):
            seen.append(sim.time_us)

    s = Sitl(SitlOptions(speed_factor=0, api_port=0, gcs_port=0, api_target=0, gcs_target=0))
    try:
        s.add_observer(Probe())
        s.run(0.5)
    finally:
        s.close()
    assert len(seen) == 50 and all(b - a == 10_000 for a, b in zip(seen, seen[1:], strict=False))


# NAV_DLL_ACT (PX4): 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm
@pytest.mark.parametrize("act, mode", [(1, FlightMode.HOLD), (2, FlightMode.RTL),
                                       (3, FlightMode.LAND), (5, None), (6, None)])
def test_every_data_link_loss_action(act, mode):
    sim, cmd = flying(3.0)
    cmd.params.set("NAV_DLL_ACT", act)
    cmd.params.set("COM_DL_LOSS_T", 5)
    cmd.params.set("RTL_RETURN_ALT", 5.0)
    cmd.link_heartbeat()
    run(sim, cmd, 5.3)
    said = texts(cmd)
    assert "Failsafe activated: data link lost" in said
    if mode is None:  # terminate / disarm: the motors stop in the air
        assert not cmd.armed
        assert any(("flight termination" if act == 5 else "failsafe (data link lost)") in t
                   for t in said)
    else:
        assert cmd.armed and cmd.mode == mode


# GF_ACTION (PX4): 1 Warning, 2 Hold, 3 Return, 4 Terminate, 5 Land
@pytest.mark.parametrize("action, mode", [(1, "warn only"), (2, FlightMode.HOLD),
                                          (3, FlightMode.RTL), (4, None), (5, FlightMode.LAND)])
def test_every_geofence_action_on_a_height_breach(action, mode):
    sim, cmd = flying(4.0)
    cmd.params.set("GF_MAX_VER_DIST", 6.0)
    cmd.params.set("GF_ACTION", action)
    cmd.params.set("RTL_RETURN_ALT", 5.0)
    assert cmd.reposition((0.0, 0.0, -8.0)).ok
    run(sim, cmd, 4.0)
    said = texts(cmd)
    assert "Geofence violated: max altitude" in said
    if mode is None:
        assert not cmd.armed
    elif mode == "warn only":  # the vehicle flies on to its goal, holding there
        assert cmd.armed and cmd.mode == FlightMode.HOLD and sim.state().pos_ned_m[2] < -7.0
    else:
        assert cmd.armed and cmd.mode == mode


def test_the_geofence_edge_is_inside():
    from types import SimpleNamespace as At

    sim, cmd = make()
    cmd.params.set("GF_MAX_VER_DIST", 5.0)
    cmd.params.set("GF_MAX_HOR_DIST", 30.0)
    assert cmd._fence_violation(At(pos_ned_m=(0.0, 0.0, -5.0))) is None
    assert cmd._fence_violation(At(pos_ned_m=(0.0, 0.0, -5.01))) == "max altitude"
    assert cmd._fence_violation(At(pos_ned_m=(18.0, 24.0, -1.0))) is None
    assert cmd._fence_violation(At(pos_ned_m=(18.0, 24.1, -1.0))) == "max distance from home"
    cmd.params.set("GF_MAX_VER_DIST", 0.0)  # 0: off
    assert cmd._fence_violation(At(pos_ned_m=(0.0, 0.0, -500.0))) is None


def test_battery_remaining_and_voltage_follow_the_energy_drawn():
    sim, cmd = make()
    cmd.params.set("BAT1_CAPACITY", 5000.0)
    capacity_j = 5.0 * 3600.0 * 11.1
    assert cmd.battery_remaining == 1.0 and cmd.battery_voltage_v == pytest.approx(12.6)
    sim.energy_j = capacity_j / 4
    assert cmd.battery_remaining == pytest.approx(0.75)
    assert cmd.battery_voltage_v == pytest.approx(10.5 + 2.1 * 0.75)
    sim.energy_j = capacity_j * 2
    assert cmd.battery_remaining == 0.0 and cmd.battery_voltage_v == pytest.approx(10.5)


def test_results_are_mavlinks_mav_result_numbers():
    from pymavlink.dialects.v20 import common as mavlink

    for r in Result:
        assert r.value == getattr(mavlink, f"MAV_RESULT_{r.name}"), r


def test_orbit_yaw_behaviour_out_of_range_keeps_the_current_one():
    sim, cmd = flying(4.0)
    assert cmd.orbit_start((10.0, 0.0, -4.0), 5.0, 1.0, 4).ok
    assert cmd.orbit.yaw_behaviour == 4
    assert cmd.orbit_start(None, 5.0, 1.0, 5).ok  # 5 is no MAV_YAW_BEHAVIOUR of PX4's
    assert cmd.orbit.yaw_behaviour == 4


@pytest.mark.parametrize("speed, ok", [(0.1, True), (0.09, False), (12.0, True), (12.01, False),
                                       (math.nan, False)])
def test_change_speed_range(speed, ok):
    sim, cmd = flying(3.0)
    cmd.params.set("MPC_XY_VEL_MAX", 12.0)
    v = cmd.change_speed(speed)
    assert v.ok == ok
    if ok:
        assert cmd.cruise_override_m_s == speed
    else:
        assert "Speed change denied" in v.reason
