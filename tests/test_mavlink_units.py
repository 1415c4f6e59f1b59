import math

import pytest

from vantage_shared import mavlink_units as u


@pytest.mark.parametrize("deg", [0.0, 40.6301234, -179.9999999, 89.9999999, 22.9563])
def test_dege7_round_trip_within_half_unit(deg):
    assert abs(u.dege7_to_deg(u.deg_to_dege7(deg)) - deg) <= 0.5e-7


@pytest.mark.parametrize("m", [0.0, 10.0015, -3.2, 1234.5678])
def test_mm_round_trip(m):
    assert abs(u.mm_to_m(u.m_to_mm(m)) - m) <= 0.0005 + 1e-9


@pytest.mark.parametrize("v", [0.0, 1.234, -5.678, 12.0])
def test_cm_s_round_trip(v):
    assert abs(u.cm_s_to_m_s(u.m_s_to_cm_s(v)) - v) <= 0.005


def test_int16_speed_clamps_instead_of_overflowing():
    assert u.m_s_to_cm_s(1000.0) == u.INT16_MAX
    assert u.m_s_to_cm_s(-1000.0) == u.INT16_MIN
    assert u.m_s_to_cm_s(math.nan) in (u.INT16_MIN, u.INT16_MAX)


def test_heading_cdeg_wraps_into_range():
    assert u.rad_to_cdeg_heading(-math.pi / 2) == 27000
    assert u.rad_to_cdeg_heading(2 * math.pi) == 0
    assert abs(u.cdeg_to_rad(u.rad_to_cdeg_heading(1.0)) - 1.0) < math.radians(0.01)
    assert u.rad_to_deg_heading(math.radians(359.7)) == 0


def test_time_boot_ms_from_sim_us():
    assert u.us_to_ms(1_234_567) == 1234
    assert u.us_to_ms(2**32 * 1000 + 5000) == 5  # wraps like uint32


@pytest.mark.parametrize("value", [0, 1, 5, 7, 300, 2**23, 0x7F7FFFFF])
def test_int32_param_bytewise_round_trip(value):
    f = u.int32_to_param_float(value)
    assert u.param_float_to_int32(f) == value


def test_int32_param_is_bytewise_not_a_cast():
    # 1 as a bytewise float is the smallest denormal, not 1.0
    assert u.int32_to_param_float(1) == pytest.approx(1.4e-45, rel=0.01)
    with pytest.raises(ValueError):
        u.int32_to_param_float(2**31)
