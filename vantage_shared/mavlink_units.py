"""Unit conversions at the MAVLink edge: the one place they happen.

MAVLink carries positions in mm or degE7, speeds in cm/s, angles in cdeg and
rad, times in ms or µs, altitudes in mm. The rest of Vantage is SI (m, s, rad).
Every conversion the endpoint needs lives here, and ``tests/test_mavlink_units.py``
checks the round trips and the rounding.

Integer encoders round to nearest and clamp to the MAVLink field's range, so an
out-of-range value never raises inside ``struct.pack`` on the hot path.
"""

from __future__ import annotations

import math
import struct

INT32_MAX = 2**31 - 1
INT32_MIN = -(2**31)
INT16_MAX = 2**15 - 1
INT16_MIN = -(2**15)
UINT16_MAX = 2**16 - 1


def _clamp_int(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return lo if x < 0 else hi  # NaN/inf never reach the wire as garbage
    v = round(x)
    return lo if v < lo else hi if v > hi else int(v)


# ---------------------------------------------------------------- length


def m_to_mm(m: float) -> int:
    """Metres to int32 millimetres (GLOBAL_POSITION_INT.alt, HOME_POSITION.x…)."""
    return _clamp_int(m * 1000.0, INT32_MIN, INT32_MAX)


def mm_to_m(mm: int) -> float:
    return mm / 1000.0


def m_to_cm_u16(m: float) -> int:
    """Metres to uint16 centimetres (GPS_RAW_INT.eph/epv)."""
    return _clamp_int(m * 100.0, 0, UINT16_MAX)


# ---------------------------------------------------------------- speed


def m_s_to_cm_s(v_m_s: float) -> int:
    """m/s to int16 cm/s (GLOBAL_POSITION_INT.vx/vy/vz)."""
    return _clamp_int(v_m_s * 100.0, INT16_MIN, INT16_MAX)


def cm_s_to_m_s(v_cm_s: int) -> float:
    return v_cm_s / 100.0


def m_s_to_cm_s_u16(v_m_s: float) -> int:
    """m/s to uint16 cm/s (GPS_RAW_INT.vel)."""
    return _clamp_int(v_m_s * 100.0, 0, UINT16_MAX)


# ---------------------------------------------------------------- angles


def deg_to_dege7(deg: float) -> int:
    """Degrees (lat/lon) to int32 degE7."""
    return _clamp_int(deg * 1e7, INT32_MIN, INT32_MAX)


def dege7_to_deg(dege7: int) -> float:
    return dege7 / 1e7


def rad_to_cdeg_heading(rad: float) -> int:
    """Heading (rad, any wrap) to uint16 cdeg in [0, 35999] (GLOBAL_POSITION_INT.hdg)."""
    c = round(math.degrees(rad) * 100.0) % 36000
    return int(c)


def cdeg_to_rad(cdeg: int) -> float:
    return math.radians(cdeg / 100.0)


def rad_to_deg_heading(rad: float) -> int:
    """Heading (rad) to integer degrees in [0, 359] (VFR_HUD.heading)."""
    return int(round(math.degrees(rad))) % 360


def rad_to_cdeg_u16(rad: float) -> int:
    """Course over ground (rad) to uint16 cdeg (GPS_RAW_INT.cog), [0, 35999]."""
    return rad_to_cdeg_heading(rad)


# ---------------------------------------------------------------- time


def us_to_ms(time_us: int) -> int:
    """Sim time µs to uint32 ms (``time_boot_ms``), wrapping like a real FC."""
    return (int(time_us) // 1000) & 0xFFFFFFFF


# ---------------------------------------------------------------- electrics


def v_to_mv(volts: float) -> int:
    return _clamp_int(volts * 1000.0, 0, UINT16_MAX)


def a_to_ca(amps: float) -> int:
    """Amperes to int16 centi-amperes (SYS_STATUS.current_battery)."""
    return _clamp_int(amps * 100.0, -1, INT16_MAX)


def j_to_hj(joules: float) -> int:
    """Joules to int32 hecto-joules (BATTERY_STATUS.energy_consumed)."""
    return _clamp_int(joules / 100.0, -1, INT32_MAX)


# ---------------------------------------------------------------- parameters


def int32_to_param_float(value: int) -> float:
    """PX4 sends INT32 parameters bytewise in PARAM_VALUE's float field.

    The float returned has the int32's four bytes; ``param_float_to_int32``
    undoes it. Only values whose bit pattern is not a float NaN survive a trip
    through a Python float unchanged, so parameter tables keep INT32 values in
    ``[0, 0x7F7FFFFF]`` (all of PX4's enum/timeout parameters that we use).
    """
    if not INT32_MIN <= value <= INT32_MAX:
        raise ValueError(f"int32 parameter out of range: {value}")
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def param_float_to_int32(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]
