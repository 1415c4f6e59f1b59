"""A pymavlink client flies ``vantage sim`` (subprocess) the whole user journey."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vantage_shared.frames import LocalFrame

pytestmark = pytest.mark.sitl

HOME = LocalFrame(40.6301, 22.9563, 10.0)  # configs/vehicles/f450.yaml home
POSCTL, AUTO, OFFBOARD = 3, 4, 6


def mode_is(main, sub=0):
    return lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == (main << 16 | sub << 24)


@pytest.mark.slow
def test_connect_arm_takeoff_offboard_orbit_mission_land_disarm(sitl):
    sp, c = sitl(8.0)
    # health: GPS and pre-arm bits healthy, home known
    sys_status = c.wait_type("SYS_STATUS")
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_GPS, mavlink.MAV_SYS_STATUS_PREARM_CHECK):
        assert sys_status.onboard_control_sensors_health & bit
    assert c.wait_type("HOME_POSITION", 5.0) is not None

    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 10.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert c.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT"
                       ).param_value == pytest.approx(10.0)
    assert c.command(400, 1).result == 0
    assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    up = c.wait_type("GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > 9700)
    assert up is not None, "did not reach 10 m"
    assert c.wait(mode_is(AUTO, 3), 5.0) is not None  # Hold after take-off

    # OFFBOARD: stream for > 1 s first, then switch, reach within 0.3 m
    target = (5.0, 5.0, -10.0)
    c.stream = lambda: c.position_target(*target)
    c.sample("HEARTBEAT", 1.5, lambda m: m)
    assert c.set_mode(OFFBOARD).result == 0
    reached = c.wait_type("LOCAL_POSITION_NED", 15.0,
                          lambda m: math.dist((m.x, m.y, m.z), target) < 0.3)
    assert reached is not None, f"offboard target not reached: {c.local()}"
    c.sample("LOCAL_POSITION_NED", 2.0, lambda m: m)
    assert math.dist(c.local(), target) < 0.3

    # ORBIT around (5, 10) at 5 m radius, 2 m/s (COMMAND_INT, relative altitude)
    lat, lon, _ = HOME.to_geodetic(5.0, 10.0, 0.0)
    ack = c.command_int(34, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 5.0, 2.0, 0, math.nan,
                        round(lat * 1e7), round(lon * 1e7), 10.0)
    assert ack.result == 0
    c.stream = None
    assert c.wait(mode_is(POSCTL, 1), 3.0) is not None
    c.sample("LOCAL_POSITION_NED", 3.0, lambda m: m)
    radii = c.sample("LOCAL_POSITION_NED", 12.0, lambda m: math.hypot(m.x - 5.0, m.y - 10.0))
    assert len(radii) > 100
    assert max(abs(r - 5.0) for r in radii) <= 0.5, (min(radii), max(radii))
    status = c.wait_type("ORBIT_EXECUTION_STATUS", 2.0)
    assert status.radius == pytest.approx(5.0)

    # AUTO.MISSION: 4 waypoints of a 12 m square at 10 m
    corners = [(12.0, 0.0), (12.0, 12.0), (0.0, 12.0), (0.0, 0.0)]
    items = []
    for n, e in corners:
        la, lo, _ = HOME.to_geodetic(n, e, 0.0)
        items.append((round(la * 1e7), round(lo * 1e7)))
    c.mav.mission_count_send(1, 1, len(items), 0)
    for _ in range(2 * len(items) + 1):  # a request per item (a lost one asked again), an ack
        m = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0,
                   what="a mission request or ack")
        assert m is not None, "no mission request or ack in 5 s of sim time"
        if m.get_type() == "MISSION_ACK":
            assert m.type == mavlink.MAV_MISSION_ACCEPTED
            break
        x, y = items[m.seq]
        c.mav.mission_item_int_send(1, 1, m.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16,
                                    0, 1, 0, 0, 0, math.nan, x, y, 10.0, 0)
    else:
        raise AssertionError(f"no MISSION_ACK after {2 * len(items)} requests")
    assert c.set_mode(AUTO, 4).result == 0
    done = c.wait_type("MISSION_CURRENT", 60.0,
                       lambda m: m.mission_state == mavlink.MISSION_STATE_COMPLETE)
    assert done is not None, f"mission not finished; reached {c.reached}"
    assert c.reached == [0, 1, 2, 3]
    assert math.hypot(*c.local()[:2]) < 2.0  # the last waypoint is home

    # LAND, then auto-disarm (COM_DISARM_LAND)
    assert c.command(21).result == 0
    landed = c.wait_type("EXTENDED_SYS_STATE", 40.0,
                         lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
    assert landed is not None
    disarmed = c.wait_type("HEARTBEAT", 5.0,
                           lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert disarmed is not None
    assert any("auto disarm" in t for _, t in c.texts)


@pytest.mark.parametrize("speed_factor", [1.0, 5.0])
def test_offboard_loss_failsafe_timing_in_sim_time(sitl, speed_factor):
    """A 20 Hz wall-clock stream keeps OFFBOARD alive at X = 1 and 5; when it stops,
    Hold follows after COM_OF_LOSS_T (1 s) of *sim* time, read from the vehicle's
    own stamps (a failsafe timed in wall time would take X s of sim time here)."""
    sp, c = sitl(speed_factor)
    assert c.command(400, 1).result == 0
    c.stream = lambda: c.position_target(0.0, 0.0, -2.0)
    c.sample("HEARTBEAT", 1.3, lambda m: m)
    assert c.set_mode(OFFBOARD).result == 0
    beats = c.sample("HEARTBEAT", 2.0, lambda m: m.custom_mode)
    assert beats and all(b == 6 << 16 for b in beats)  # the stream kept offboard alive
    c.stream = None
    # the last setpoint goes out once the client has read all the vehicle sent, so
    # the client's clock then is the vehicle's but for a tick or two in flight
    c.drain()
    c.position_target(0.0, 0.0, -2.0)
    t_stop_sim = c.sim_s
    lost = c.wait_type("STATUSTEXT", 5.0, lambda m: "offboard control lost" in m.text)
    assert lost is not None, "no 'offboard control lost' within 5 s of sim time"
    # sim time of the last stamped message before the STATUSTEXT (same tick)
    dt_sim = c.texts[-1][0] - t_stop_sim
    assert c.wait(mode_is(AUTO, 3), 2.0, what="Hold") is not None  # Hold
    # the setpoint's arrival may lag the client's clock a little (only lengthening
    # dt_sim), and the vehicle checks the timeout once per tick
    assert 0.95 <= dt_sim <= 1.3, dt_sim
