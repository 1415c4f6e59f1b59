"""Offboard setpoints from MAVLink: PX4's ``type_mask`` and frame semantics.

:func:`local_ned_setpoint` and :func:`global_int_setpoint` turn the fields of
SET_POSITION_TARGET_LOCAL_NED / SET_POSITION_TARGET_GLOBAL_INT into a
:class:`~flightsim.vehicle.control.Setpoint` (local NED, SI), or raise ``ValueError``
saying why the message is refused (the vehicle then keeps its last good
setpoint). ``type_mask`` bits *ignore* fields, as in MAVLink's
POSITION_TARGET_TYPEMASK. Each of position, velocity and acceleration is used
whole or not at all (a partly ignored vector is refused); yaw wins over yaw
rate when both are given.

Frames (SET_POSITION_TARGET_LOCAL_NED): LOCAL_NED (1) absolute from home;
LOCAL_OFFSET_NED (7) position relative to the vehicle; BODY_NED (8) position as
LOCAL_NED, velocity/acceleration in the heading frame (rotated by yaw);
BODY_OFFSET_NED (9) and BODY_FRD (12): position offset and velocity/acceleration
both in the heading frame.
"""

from __future__ import annotations

import math

from flightsim.vehicle.control import Setpoint
from vantage_shared.frames import LocalFrame, Vec3

X_IGNORE, Y_IGNORE, Z_IGNORE = 1, 2, 4
VX_IGNORE, VY_IGNORE, VZ_IGNORE = 8, 16, 32
AX_IGNORE, AY_IGNORE, AZ_IGNORE = 64, 128, 256
FORCE_SET = 512
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048
POS_BITS = X_IGNORE | Y_IGNORE | Z_IGNORE
VEL_BITS = VX_IGNORE | VY_IGNORE | VZ_IGNORE
ACC_BITS = AX_IGNORE | AY_IGNORE | AZ_IGNORE

FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
FRAME_BODY_FRD = 12
FRAMES_GLOBAL_AMSL = frozenset({0, 5})
FRAMES_GLOBAL_RELATIVE = frozenset({3, 6, 10, 11})

# The envelope a setpoint must lie in (beyond it the message is refused).
MAX_DISTANCE_M = 10_000.0
MAX_HEIGHT_M = 1_000.0
MAX_BELOW_HOME_M = 1.0
MAX_SPEED_XY_M_S = 20.0
MAX_SPEED_Z_M_S = 8.0
MAX_ACCEL_M_S2 = 20.0
MAX_YAW_RATE_RAD_S = math.radians(720.0)


def _group(mask: int, bits: int, name: str, values) -> Vec3 | None:
    used = mask & bits
    if used == bits:
        return None
    if used:
        raise ValueError(f"{name} partly ignored (type_mask {mask:#x}); use all three or none")
    v = tuple(float(c) for c in values)
    if not all(math.isfinite(c) for c in v):
        raise ValueError(f"{name} not finite: {v}")
    return v  # type: ignore[return-value]


def _rotate_yaw(v: Vec3, yaw: float) -> Vec3:
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def _yaw(mask: int, yaw: float, yaw_rate: float) -> tuple[float | None, float | None]:
    if not mask & YAW_IGNORE:
        if not math.isfinite(yaw):
            raise ValueError(f"yaw not finite: {yaw}")
        return yaw, None
    if not mask & YAW_RATE_IGNORE:
        if not math.isfinite(yaw_rate) or abs(yaw_rate) > MAX_YAW_RATE_RAD_S:
            raise ValueError(f"yaw rate not finite or beyond 720 deg/s: {yaw_rate}")
        return None, yaw_rate
    return None, None


def check_envelope(sp: Setpoint) -> Setpoint:
    """Refuse setpoints outside what the vehicle can be asked to do."""
    if sp.pos_ned_m is not None:
        n, e, d = sp.pos_ned_m
        if math.hypot(n, e) > MAX_DISTANCE_M or -d > MAX_HEIGHT_M or d > MAX_BELOW_HOME_M:
            raise ValueError(f"position {sp.pos_ned_m} outside the envelope")
    if sp.vel_ned_m_s is not None:
        vn, ve, vd = sp.vel_ned_m_s
        if math.hypot(vn, ve) > MAX_SPEED_XY_M_S or abs(vd) > MAX_SPEED_Z_M_S:
            raise ValueError(f"velocity {sp.vel_ned_m_s} outside the envelope")
    if sp.acc_ned_m_s2 is not None and math.sqrt(sum(a * a for a in sp.acc_ned_m_s2)) > \
            MAX_ACCEL_M_S2:
        raise ValueError(f"acceleration {sp.acc_ned_m_s2} outside the envelope")
    return sp


def local_ned_setpoint(frame: int, type_mask: int, pos, vel, acc, yaw: float, yaw_rate: float,
                       vehicle_pos_ned_m: Vec3, vehicle_yaw_rad: float) -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED fields → a checked :class:`Setpoint`."""
    if type_mask & FORCE_SET and (type_mask & ACC_BITS) != ACC_BITS:
        raise ValueError("force setpoints are not supported")
    p = _group(type_mask, POS_BITS, "position", pos)
    v = _group(type_mask, VEL_BITS, "velocity", vel)
    a = _group(type_mask, ACC_BITS, "acceleration", acc)
    if frame == FRAME_LOCAL_NED:
        pass
    elif frame == FRAME_LOCAL_OFFSET_NED:
        if p is not None:
            p = tuple(c + o for c, o in zip(vehicle_pos_ned_m, p, strict=True))
    elif frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED, FRAME_BODY_FRD):
        if p is not None and frame != FRAME_BODY_NED:
            off = _rotate_yaw(p, vehicle_yaw_rad)
            p = tuple(c + o for c, o in zip(vehicle_pos_ned_m, off, strict=True))
        v = _rotate_yaw(v, vehicle_yaw_rad) if v is not None else None
        a = _rotate_yaw(a, vehicle_yaw_rad) if a is not None else None
    else:
        raise ValueError(f"frame {frame} not supported for SET_POSITION_TARGET_LOCAL_NED")
    if p is None and v is None and a is None:
        raise ValueError("no position, velocity or acceleration given")
    y, yr = _yaw(type_mask, yaw, yaw_rate)
    return check_envelope(Setpoint(pos_ned_m=p, vel_ned_m_s=v, acc_ned_m_s2=a, yaw_rad=y,
                                   yaw_rate_rad_s=yr))


def global_int_setpoint(frame: int, type_mask: int, lat_int: int, lon_int: int, alt_m: float,
                        vel, acc, yaw: float, yaw_rate: float, local: LocalFrame) -> Setpoint:
    """SET_POSITION_TARGET_GLOBAL_INT fields → a checked :class:`Setpoint`.

    ``lat_int``/``lon_int`` degE7; ``alt_m`` AMSL (frames 0, 5) or above home
    (3, 6, and the terrain frames 10, 11: the ground is flat at home height).
    """
    if type_mask & FORCE_SET and (type_mask & ACC_BITS) != ACC_BITS:
        raise ValueError("force setpoints are not supported")
    p = None
    if (type_mask & POS_BITS) != POS_BITS:
        if type_mask & POS_BITS:
            raise ValueError(f"position partly ignored (type_mask {type_mask:#x})")
        lat, lon = lat_int / 1e7, lon_int / 1e7
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or not math.isfinite(alt_m):
            raise ValueError(f"global position out of range: {lat}, {lon}, {alt_m}")
        if frame in FRAMES_GLOBAL_AMSL:
            amsl = alt_m
        elif frame in FRAMES_GLOBAL_RELATIVE:
            amsl = local.alt_m + alt_m
        else:
            raise ValueError(f"frame {frame} not supported for SET_POSITION_TARGET_GLOBAL_INT")
        p = local.to_ned(lat, lon, amsl)
    v = _group(type_mask, VEL_BITS, "velocity", vel)
    a = _group(type_mask, ACC_BITS, "acceleration", acc)
    if p is None and v is None and a is None:
        raise ValueError("no position, velocity or acceleration given")
    y, yr = _yaw(type_mask, yaw, yaw_rate)
    return check_envelope(Setpoint(pos_ned_m=p, vel_ned_m_s=v, acc_ned_m_s2=a, yaw_rad=y,
                                   yaw_rate_rad_s=yr))
