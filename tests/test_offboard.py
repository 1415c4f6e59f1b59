"""flightsim.autopilot.offboard: SET_POSITION_TARGET_* fields to a Setpoint, as
PX4 reads type_mask and the frames; what it refuses and why."""

import math

import pytest

from flightsim.autopilot import offboard as ob
from vantage_shared.frames import LocalFrame

ALL_BUT_POS = ob.VEL_BITS | ob.ACC_BITS | ob.YAW_IGNORE | ob.YAW_RATE_IGNORE
ALL_BUT_VEL = ob.POS_BITS | ob.ACC_BITS | ob.YAW_IGNORE | ob.YAW_RATE_IGNORE
HERE = (10.0, -5.0, -20.0)
EAST = math.pi / 2  # the vehicle's heading


def local(frame, mask, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=0.0, yaw_rate=0.0,
          here=HERE, heading=EAST):
    return ob.local_ned_setpoint(frame, mask, pos, vel, acc, yaw, yaw_rate, here, heading)


def test_local_ned_is_absolute_and_offset_ned_adds_the_vehicle_position():
    sp = local(ob.FRAME_LOCAL_NED, ALL_BUT_POS, pos=(1.0, 2.0, -3.0))
    assert sp.pos_ned_m == (1.0, 2.0, -3.0) and sp.vel_ned_m_s is None
    sp = local(ob.FRAME_LOCAL_OFFSET_NED, ALL_BUT_POS, pos=(1.0, 2.0, -3.0))
    assert sp.pos_ned_m == (11.0, -3.0, -23.0)


def test_body_frames_rotate_by_the_heading():
    # heading east: body forward (x) is east, body right (y) is south
    sp = local(ob.FRAME_BODY_FRD, ALL_BUT_POS, pos=(4.0, 1.0, -2.0))
    assert sp.pos_ned_m == pytest.approx((10.0 - 1.0, -5.0 + 4.0, -22.0))
    sp = local(ob.FRAME_BODY_OFFSET_NED, ALL_BUT_POS, pos=(4.0, 0.0, 0.0))
    assert sp.pos_ned_m == pytest.approx((10.0, -1.0, -20.0))
    # BODY_NED: position as LOCAL_NED, velocity in the heading frame
    sp = local(ob.FRAME_BODY_NED, ALL_BUT_POS, pos=(4.0, 1.0, -2.0))
    assert sp.pos_ned_m == (4.0, 1.0, -2.0)
    sp = local(ob.FRAME_BODY_NED, ALL_BUT_VEL, vel=(3.0, 1.0, 0.5))
    assert sp.vel_ned_m_s == pytest.approx((-1.0, 3.0, 0.5))
    sp = local(ob.FRAME_BODY_FRD, ob.POS_BITS | ob.VEL_BITS | ob.YAW_IGNORE | ob.YAW_RATE_IGNORE,
               acc=(2.0, 0.0, 0.0), heading=math.pi)  # facing south: forward is -north
    assert sp.acc_ned_m_s2 == pytest.approx((-2.0, 0.0, 0.0))


def test_yaw_wins_over_yaw_rate_and_both_ignored_holds_heading():
    mask = ob.VEL_BITS | ob.ACC_BITS
    sp = local(ob.FRAME_LOCAL_NED, mask, yaw=0.5, yaw_rate=1.0)
    assert (sp.yaw_rad, sp.yaw_rate_rad_s) == (0.5, None)
    sp = local(ob.FRAME_LOCAL_NED, mask | ob.YAW_IGNORE, yaw=0.5, yaw_rate=1.0)
    assert (sp.yaw_rad, sp.yaw_rate_rad_s) == (None, 1.0)
    sp = local(ob.FRAME_LOCAL_NED, ALL_BUT_POS, yaw=0.5, yaw_rate=1.0)
    assert (sp.yaw_rad, sp.yaw_rate_rad_s) == (None, None)


@pytest.mark.parametrize("why, kwargs", [
    ("partly ignored", dict(mask=ob.X_IGNORE | ob.VEL_BITS | ob.ACC_BITS)),
    ("not finite", dict(mask=ALL_BUT_POS, pos=(0.0, math.nan, 0.0))),
    ("force setpoints", dict(mask=ob.FORCE_SET | ob.POS_BITS | ob.VEL_BITS | ob.AX_IGNORE)),
    ("no position, velocity or acceleration", dict(mask=ob.POS_BITS | ob.VEL_BITS | ob.ACC_BITS)),
    ("yaw not finite", dict(mask=ob.VEL_BITS | ob.ACC_BITS, yaw=math.inf)),
    ("beyond 720 deg/s", dict(mask=ob.VEL_BITS | ob.ACC_BITS | ob.YAW_IGNORE,
                              yaw_rate=math.radians(721.0))),
    ("frame 3 not supported", dict(frame=3, mask=ALL_BUT_POS)),
])
def test_refusals_say_why(why, kwargs):
    frame = kwargs.pop("frame", ob.FRAME_LOCAL_NED)
    mask = kwargs.pop("mask")
    with pytest.raises(ValueError, match=why):
        local(frame, mask, **kwargs)


def test_force_with_acceleration_ignored_is_a_position_setpoint():
    sp = local(ob.FRAME_LOCAL_NED, ob.FORCE_SET | ALL_BUT_POS, pos=(1.0, 1.0, -1.0))
    assert sp.pos_ned_m == (1.0, 1.0, -1.0)


@pytest.mark.parametrize("pos, ok", [
    ((10_000.0, 0.0, -10.0), True), ((10_000.1, 0.0, -10.0), False),
    ((0.0, 0.0, -1_000.0), True), ((0.0, 0.0, -1_000.1), False),
    ((0.0, 0.0, 1.0), True), ((0.0, 0.0, 1.1), False),
])
def test_the_position_envelope_edges(pos, ok):
    if ok:
        assert local(ob.FRAME_LOCAL_NED, ALL_BUT_POS, pos=pos).pos_ned_m == pos
    else:
        with pytest.raises(ValueError, match="outside the envelope"):
            local(ob.FRAME_LOCAL_NED, ALL_BUT_POS, pos=pos)


@pytest.mark.parametrize("vel, ok", [
    ((12.0, 16.0, 0.0), True), ((12.0, 16.1, 0.0), False),
    ((0.0, 0.0, -8.0), True), ((0.0, 0.0, 8.1), False),
])
def test_the_velocity_envelope_edges(vel, ok):
    if ok:
        assert local(ob.FRAME_LOCAL_NED, ALL_BUT_VEL, vel=vel).vel_ned_m_s == vel
    else:
        with pytest.raises(ValueError, match="outside the envelope"):
            local(ob.FRAME_LOCAL_NED, ALL_BUT_VEL, vel=vel)


def test_the_acceleration_envelope():
    mask = ob.POS_BITS | ob.VEL_BITS | ob.YAW_IGNORE | ob.YAW_RATE_IGNORE
    assert local(ob.FRAME_LOCAL_NED, mask, acc=(12.0, 16.0, 0.0)).acc_ned_m_s2 == (12.0, 16.0, 0.0)
    with pytest.raises(ValueError, match="outside the envelope"):
        local(ob.FRAME_LOCAL_NED, mask, acc=(12.0, 16.0, 0.1))


HOME = LocalFrame(47.397742, 8.545594, 488.0)


def glob(frame, mask, lat, lon, alt, vel=(0, 0, 0)):
    return ob.global_int_setpoint(frame, mask, round(lat * 1e7), round(lon * 1e7), alt, vel,
                                  (0, 0, 0), 0.0, 0.0, HOME)


def test_global_altitudes_amsl_and_relative_to_home():
    n, e, d = HOME.to_ned(47.398, 8.546, 500.0)
    sp = glob(0, ALL_BUT_POS, 47.398, 8.546, 500.0)  # GLOBAL (AMSL)
    assert sp.pos_ned_m == pytest.approx((n, e, d), abs=0.02)
    sp = glob(6, ALL_BUT_POS, 47.398, 8.546, 12.0)  # GLOBAL_RELATIVE_ALT_INT
    assert sp.pos_ned_m == pytest.approx((n, e, -12.0), abs=0.02)
    assert d == pytest.approx(-12.0, abs=0.01)


@pytest.mark.parametrize("lat, lon, ok", [(90.0, 0.0, True), (90.0000001, 0.0, False),
                                          (0.0, -180.0, True), (0.0, 180.0000001, False)])
def test_global_latitude_and_longitude_ranges(lat, lon, ok):
    home = LocalFrame(max(-90.0, min(90.0, lat)), max(-180.0, min(180.0, lon)), 0.0)

    def call():
        return ob.global_int_setpoint(6, ALL_BUT_POS, round(lat * 1e7), round(lon * 1e7), 5.0,
                                      (0, 0, 0), (0, 0, 0), 0.0, 0.0, home)

    if ok:
        assert call().pos_ned_m == pytest.approx((0.0, 0.0, -5.0), abs=0.01)  # 5 m over home
    else:
        with pytest.raises(ValueError, match="out of range"):
            call()


def test_global_refusals():
    with pytest.raises(ValueError, match="partly ignored"):
        glob(6, ob.X_IGNORE | ob.VEL_BITS | ob.ACC_BITS, 47.398, 8.546, 10.0)
    with pytest.raises(ValueError, match="frame 1 not supported"):
        glob(1, ALL_BUT_POS, 47.398, 8.546, 10.0)
    with pytest.raises(ValueError, match="force setpoints"):
        glob(6, ob.FORCE_SET | ob.POS_BITS | ob.VEL_BITS, 47.398, 8.546, 10.0)
    with pytest.raises(ValueError, match="no position, velocity or acceleration"):
        glob(6, ob.POS_BITS | ob.VEL_BITS | ob.ACC_BITS, 47.398, 8.546, 10.0)
    sp = glob(6, ALL_BUT_VEL, 0.0, 0.0, 0.0, vel=(1.0, 2.0, 0.0))  # velocity only
    assert sp.pos_ned_m is None and sp.vel_ned_m_s == (1.0, 2.0, 0.0)
