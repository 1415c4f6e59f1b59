"""Telemetry messages built from the commander's state, and PX4's stream rates.

Each builder takes ``(mav, ctx)`` — a pymavlink ``MAVLink`` object used only
for its ``*_encode`` helpers, and a :class:`TelemetryContext` — and returns one
message. All stamps come from the sim clock. Rates are PX4's defaults
(``mavlink_main.cpp``): ``ONBOARD_RATES_HZ`` for the offboard-API link (14540),
``NORMAL_RATES_HZ`` for the ground-station link (14550), both in sim time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from flightsim.autopilot.commander import Commander
from vantage_shared import mavlink_units as u
from vantage_shared.frames import quat_rotate_inv
from vantage_shared.px4_modes import FlightMode

ONBOARD_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 10.0,
    "EXTENDED_SYS_STATE": 5.0, "HOME_POSITION": 0.5, "VFR_HUD": 10.0, "BATTERY_STATUS": 0.5,
    "POSITION_TARGET_LOCAL_NED": 10.0, "ORBIT_EXECUTION_STATUS": 5.0, "SYSTEM_TIME": 1.0,
    "HIGHRES_IMU": 50.0, "MISSION_CURRENT": 1.0, "NAMED_VALUE_INT": 1.0,
}
NORMAL_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 15.0, "ATTITUDE_QUATERNION": 0.0,
    "LOCAL_POSITION_NED": 1.0, "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 1.0,
    "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5, "VFR_HUD": 4.0, "BATTERY_STATUS": 0.5,
    "POSITION_TARGET_LOCAL_NED": 1.5, "ORBIT_EXECUTION_STATUS": 2.0, "SYSTEM_TIME": 1.0,
    "HIGHRES_IMU": 0.0, "MISSION_CURRENT": 1.0, "NAMED_VALUE_INT": 1.0,
}

# SYS_STATUS sensor bits the simulated vehicle has (all healthy: ideal sensors)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_GEOFENCE)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
EARTH_FIELD_NED_GAUSS = (0.21, 0.01, 0.42)  # roughly Thessaloniki (home)


@dataclass(slots=True)
class TelemetryContext:
    commander: Commander
    epoch_us: int  # wall-clock µs at sim time 0 (only for absolute stamps)
    rx_errors: int = 0
    load_permille: int = 0

    @property
    def time_boot_ms(self) -> int:
        """The stamp of the state snapshot the messages describe (taken at the start
        of the tick), so every stamped sample matches its time exactly."""
        return u.us_to_ms(self.commander.state.time_us)


def base_mode(cmd: Commander) -> int:
    """PX4's HEARTBEAT.base_mode flags for the current mode and arming state."""
    f = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if cmd.armed:
        f |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    m = cmd.mode
    if m.needs_manual_control:
        f |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if m == FlightMode.POSCTL:
            f |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    elif m == FlightMode.ORBIT:
        f |= (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
              | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
    else:  # auto modes and offboard
        f |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
              | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
    return f


def system_status(cmd: Commander) -> int:
    if cmd.crashed:
        return mavlink.MAV_STATE_EMERGENCY
    if cmd.armed:
        return mavlink.MAV_STATE_ACTIVE
    return mavlink.MAV_STATE_STANDBY


def heartbeat(mav, ctx: TelemetryContext):
    c = ctx.commander
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                base_mode(c), c.mode.custom_mode, system_status(c), 3)


def sys_status(mav, ctx: TelemetryContext):
    c = ctx.commander
    health = SENSORS | (PREARM if not c.prearm_failures() else 0)
    present = SENSORS | PREARM
    power = sum(c.state.motors.power_w)
    volts = c.battery_voltage_v
    return mav.sys_status_encode(present, present, health, ctx.load_permille, u.v_to_mv(volts),
                                 u.a_to_ca(power / volts), int(round(c.battery_remaining * 100)),
                                 0, min(ctx.rx_errors, 65535), 0, 0, 0, 0)


def attitude(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    r, p, y = s.euler_rad
    w = s.rates_frd_rad_s
    return mav.attitude_encode(ctx.time_boot_ms, r, p, y, w[0], w[1], w[2])


def attitude_quaternion(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    q, w = s.q_ned_frd, s.rates_frd_rad_s
    return mav.attitude_quaternion_encode(ctx.time_boot_ms, q[0], q[1], q[2], q[3],
                                          w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])


def local_position_ned(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    p, v = s.pos_ned_m, s.vel_ned_m_s
    return mav.local_position_ned_encode(ctx.time_boot_ms, p[0], p[1], p[2], v[0], v[1], v[2])


def global_position_int(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    v = s.vel_ned_m_s
    return mav.global_position_int_encode(
        ctx.time_boot_ms, u.deg_to_dege7(s.lat_deg), u.deg_to_dege7(s.lon_deg), u.m_to_mm(s.alt_m),
        u.m_to_mm(-s.pos_ned_m[2]), u.m_s_to_cm_s(v[0]), u.m_s_to_cm_s(v[1]),
        u.m_s_to_cm_s(v[2]), u.rad_to_cdeg_heading(s.yaw_rad))


def gps_raw_int(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    v = s.vel_ned_m_s
    gs = math.hypot(v[0], v[1])
    cog = u.rad_to_cdeg_u16(math.atan2(v[1], v[0])) if gs > 0.2 else 65535
    return mav.gps_raw_int_encode(
        s.time_us, mavlink.GPS_FIX_TYPE_3D_FIX, u.deg_to_dege7(s.lat_deg),
        u.deg_to_dege7(s.lon_deg), u.m_to_mm(s.alt_m), 70, 100, u.m_s_to_cm_s_u16(gs), cog, 16,
        u.m_to_mm(s.alt_m), 300, 500, 100, 1000, 0)


def extended_sys_state(mav, ctx: TelemetryContext):
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                         ctx.commander.landed_state)


def home_position(mav, ctx: TelemetryContext):
    f = ctx.commander.sim.fdm.frame
    return mav.home_position_encode(u.deg_to_dege7(f.lat_deg), u.deg_to_dege7(f.lon_deg),
                                    u.m_to_mm(f.alt_m), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                    0.0, 0.0, 0.0, ctx.commander.now_us)


def vfr_hud(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    v = s.vel_ned_m_s
    gs = math.hypot(v[0], v[1])
    throttle = int(round(100 * sum(s.motors.esc) / 4))
    return mav.vfr_hud_encode(gs, gs, u.rad_to_deg_heading(s.yaw_rad), throttle, s.alt_m, -v[2])


def battery_status(mav, ctx: TelemetryContext):
    c = ctx.commander
    volts = c.battery_voltage_v
    cell = u.v_to_mv(volts / 3)
    cells = [cell, cell, cell] + [65535] * 7
    amps = sum(c.state.motors.power_w) / volts
    used_mah = int(c.sim.energy_j / 3600.0 / 11.1 * 1000.0)
    return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                     mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells, u.a_to_ca(amps),
                                     used_mah, u.j_to_hj(c.sim.energy_j),
                                     int(round(c.battery_remaining * 100)))


def position_target_local_ned(mav, ctx: TelemetryContext):
    st = ctx.commander.sim.status
    mask = 0x800  # yaw rate ignored
    pos = st.pos_sp
    if pos is None:
        mask |= 0x7
        pos = (0.0, 0.0, 0.0)
    v, a = st.vel_sp, st.acc_sp
    return mav.position_target_local_ned_encode(ctx.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED,
                                                mask, pos[0], pos[1], pos[2], v[0], v[1], v[2],
                                                a[0], a[1], a[2], st.yaw_sp, 0.0)


def orbit_execution_status(mav, ctx: TelemetryContext):
    c = ctx.commander
    orbit = c.orbit
    if orbit is None:
        return None  # PX4 sends it only while orbiting
    lat, lon, alt = c.sim.fdm.frame.to_geodetic(*orbit.centre_ned_m)
    return mav.orbit_execution_status_encode(c.now_us, orbit.radius_m, mavlink.MAV_FRAME_GLOBAL,
                                             u.deg_to_dege7(lat), u.deg_to_dege7(lon), alt)


def system_time(mav, ctx: TelemetryContext):
    c = ctx.commander
    return mav.system_time_encode(ctx.epoch_us + c.now_us, ctx.time_boot_ms)


def highres_imu(mav, ctx: TelemetryContext):
    s = ctx.commander.state
    a, w = s.specific_force_frd_m_s2, s.rates_frd_rad_s
    mag = quat_rotate_inv(s.q_ned_frd, EARTH_FIELD_NED_GAUSS)
    alt = s.alt_m
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return mav.highres_imu_encode(s.time_us, a[0], a[1], a[2], w[0], w[1], w[2], mag[0], mag[1],
                                  mag[2], pressure_hpa, 0.0, alt, 25.0, 0x1FFF, 0)


def mission_current(mav, ctx: TelemetryContext):
    c = ctx.commander
    n = len(c.mission_items)
    if n == 0:
        state = mavlink.MISSION_STATE_NO_MISSION
    elif c.mission_finished:
        state = mavlink.MISSION_STATE_COMPLETE
    elif c.mode == FlightMode.MISSION and c.armed:
        state = mavlink.MISSION_STATE_ACTIVE
    else:
        state = mavlink.MISSION_STATE_NOT_STARTED
    return mav.mission_current_encode(c.mission_current, n, state,
                                      1 if c.mode == FlightMode.MISSION else 0)


def named_value_int(mav, ctx: TelemetryContext):
    """Collisions reported by the world so far (name ``collisions``)."""
    return mav.named_value_int_encode(ctx.time_boot_ms, b"collisions", ctx.commander.collisions)


BUILDERS = {
    "HEARTBEAT": heartbeat, "SYS_STATUS": sys_status, "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion, "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int, "GPS_RAW_INT": gps_raw_int,
    "EXTENDED_SYS_STATE": extended_sys_state, "HOME_POSITION": home_position,
    "VFR_HUD": vfr_hud, "BATTERY_STATUS": battery_status,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned,
    "ORBIT_EXECUTION_STATUS": orbit_execution_status, "SYSTEM_TIME": system_time,
    "HIGHRES_IMU": highres_imu, "MISSION_CURRENT": mission_current,
    "NAMED_VALUE_INT": named_value_int,
}
# message id -> stream name, for SET_MESSAGE_INTERVAL and REQUEST_MESSAGE
STREAM_BY_ID = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in BUILDERS}
