import math

import pytest

from flightsim.autopilot.params import MAV_PARAM_TYPE_INT32, ParamError, ParamTable
from vantage_shared.px4_modes import FlightMode, mode_from_custom_mode, mode_from_main_sub


def test_defaults_are_px4s():
    t = ParamTable()
    assert t["MIS_TAKEOFF_ALT"] == 2.5
    assert t["COM_OF_LOSS_T"] == 1.0
    assert t["COM_DISARM_LAND"] == 2.0
    assert t["COM_DISARM_PRFLT"] == 10.0
    assert t.specs["COM_OBL_RC_ACT"].mav_type == MAV_PARAM_TYPE_INT32


@pytest.mark.parametrize("name,value", [("MIS_TAKEOFF_ALT", math.nan), ("MIS_TAKEOFF_ALT", 1e9),
                                        ("COM_OBL_RC_ACT", 2.5), ("COM_OBL_RC_ACT", 99),
                                        ("MIS_TAKEOFF_ALT", math.inf), ("NO_SUCH_PARAM", 1)])
def test_bad_values_refused_and_old_value_kept(name, value):
    t = ParamTable()
    before = t[name] if name in t else None
    with pytest.raises(ParamError):
        t.set(name, value)
    if before is not None:
        assert t[name] == before


def test_listeners_see_changes():
    t = ParamTable()
    seen = []
    t.on_change(lambda n, v: seen.append((n, v)))
    t.set("COM_OBL_RC_ACT", 4)
    assert seen == [("COM_OBL_RC_ACT", 4)] and isinstance(t["COM_OBL_RC_ACT"], int)


@pytest.mark.parametrize("mode,custom", [
    (FlightMode.POSCTL, 3 << 16), (FlightMode.ORBIT, (3 << 16) | (1 << 24)),
    (FlightMode.OFFBOARD, 6 << 16), (FlightMode.TAKEOFF, (4 << 16) | (2 << 24)),
    (FlightMode.HOLD, (4 << 16) | (3 << 24)), (FlightMode.MISSION, (4 << 16) | (4 << 24)),
    (FlightMode.RTL, (4 << 16) | (5 << 24)), (FlightMode.LAND, (4 << 16) | (6 << 24)),
])
def test_custom_mode_encoding_is_px4s(mode, custom):
    assert mode.custom_mode == custom
    assert mode_from_custom_mode(custom) is mode


def test_unknown_modes_are_none():
    assert mode_from_main_sub(9, 0) is None
    assert mode_from_main_sub(4, 42) is None
    assert mode_from_main_sub(4, 0) is FlightMode.HOLD
