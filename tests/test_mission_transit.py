"""A mission's ``transit_alt_m``: a sideways ``goto`` below it climbs, crosses at it,
and descends at the goal; short or high moves go straight."""

from types import SimpleNamespace

import pytest

from mission.runner import MissionContext, MissionResult, _goto
from mission.schema import validate_mission
from vantage_shared.configfile import ConfigError


class FakeVehicle:
    def __init__(self, pos):
        self.tm = SimpleNamespace(pos_ned_m=pos)
        self.legs = []

    def fly_to(self, pos, tol_m=0.5, timeout_s=60.0, yaw_rad=None):
        self.legs.append(tuple(round(x, 3) for x in pos))
        self.tm.pos_ned_m = tuple(pos)


def mission(transit):
    data = {"name": "t", "geofence": {"radius_m": 100, "min_alt_m": 2, "max_alt_m": 30},
            "steps": [{"takeoff": {"altitude_m": 10}}, {"goto": {"ned_m": [20, 0, -6]}}]}
    if transit is not None:
        data["transit_alt_m"] = transit
    return validate_mission(data, "test")


def fly(m, start):
    v = FakeVehicle(start)
    ctx = MissionContext(v, None, None, None, m, MissionResult("t"))
    _goto(ctx, m.steps[1][1])
    return v.legs


def test_a_low_sideways_goto_climbs_crosses_and_descends():
    assert fly(mission(10.0), (0.0, 0.0, -6.0)) == \
        [(0.0, 0.0, -10.0), (20.0, 0.0, -10.0), (20.0, 0.0, -6.0)]


def test_already_at_transit_altitude_it_crosses_then_descends():
    assert fly(mission(10.0), (0.0, 0.0, -10.0)) == [(20.0, 0.0, -10.0), (20.0, 0.0, -6.0)]


def test_without_transit_altitude_or_for_a_short_move_it_goes_straight():
    assert fly(mission(None), (0.0, 0.0, -6.0)) == [(20.0, 0.0, -6.0)]
    assert fly(mission(10.0), (19.0, 0.5, -6.0)) == [(20.0, 0.0, -6.0)]


def test_transit_altitude_outside_the_fence_band_is_refused():
    with pytest.raises(ConfigError, match="transit_alt_m"):
        mission(50.0)
