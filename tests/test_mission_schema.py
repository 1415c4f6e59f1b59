"""mission.schema: examples validate; a bad file names every bad field with its line."""

import glob
import os

import pytest

from mission.schema import load_mission, validate_mission
from vantage.cli import main
from vantage_shared.configfile import ConfigError

EXAMPLES = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "mission",
                                         "examples", "*.yaml")))


@pytest.mark.parametrize("path", EXAMPLES, ids=os.path.basename)
def test_examples_validate(path):
    m = load_mission(path)
    assert m.steps[0][0] == "takeoff"


def test_every_problem_is_reported_with_line_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nspeed_m_s: 40\nsteps:\n"
                   "  - takeoff: {altitude_m: 0.5}\n"
                   "  - goto:\n      ned_m: [1, 2, 5]\n"
                   "  - fly: {x: 1}\n"
                   "  - perceive: {threshold: 1.5, colour: red, budget_j: -5}\n")
    with pytest.raises(ConfigError) as err:
        load_mission(bad)
    text = str(err.value)
    lines = text.splitlines()
    assert all(line.startswith(f"{bad}: ") for line in lines)
    assert "speed_m_s: line 2:" in text
    assert "steps[0].takeoff.altitude_m: line 4:" in text
    assert "steps[1].goto.ned_m: line 6: Value error, down must be <= -1 m" in text
    assert "steps[2].fly: line 7: unknown step kind" in text
    assert "steps[3].perceive.threshold: line 8:" in text
    assert "steps[3].perceive.colour: line 8: Extra inputs" in text
    assert "steps[3].perceive.budget_j: line 8: Input should be greater than 0" in text
    assert len(lines) == 7


def test_geofence_and_order_checked_before_flight():
    data = {"geofence": {"radius_m": 20, "min_alt_m": 3, "max_alt_m": 10},
            "steps": [{"goto": {"ned_m": [30, 0, -12]}}, {"land": {}}]}
    with pytest.raises(ConfigError) as err:
        validate_mission(data)
    text = str(err.value)
    assert "altitude 12.0 m outside the geofence band" in text
    assert "outside the geofence radius 20.0 m" in text
    assert "a mission starts with takeoff" in text


def test_the_autopilots_fence_is_the_missions_widened_or_none():
    from mission.runner import autopilot_fence

    steps = [{"takeoff": {"altitude_m": 8}}, {"land": {}}]
    m = validate_mission({"geofence": {"radius_m": 20, "max_alt_m": 10}, "steps": steps})
    assert autopilot_fence(m) == {"GF_MAX_HOR_DIST": 25.0, "GF_MAX_VER_DIST": 15.0,
                                  "GF_ACTION": 2.0}  # hold, 5 m outside: the defaults
    m = validate_mission({"geofence": {"radius_m": 20, "max_alt_m": 10, "fc_action": "rtl",
                                       "fc_margin_m": 0}, "steps": steps})
    assert autopilot_fence(m) == {"GF_MAX_HOR_DIST": 20.0, "GF_MAX_VER_DIST": 10.0,
                                  "GF_ACTION": 3.0}
    m = validate_mission({"geofence": {"fc_action": "none"}, "steps": steps})
    assert autopilot_fence(m) == {}
    with pytest.raises(ConfigError, match="geofence.fc_action"):
        validate_mission({"geofence": {"fc_action": "terminate"}, "steps": steps})


def test_cli_check(tmp_path, capsys):
    assert main(["mission", "check", EXAMPLES[0]]) == 0
    out = capsys.readouterr().out
    assert "ok: mission" in out
    g = load_mission(EXAMPLES[0]).geofence  # what the mission will set on the autopilot
    assert (f"autopilot fence while it flies: GF_MAX_HOR_DIST {g.radius_m + 5:g}, "
            f"GF_MAX_VER_DIST {g.max_alt_m + 5:g}, GF_ACTION 2 (hold)") in out
    bad = tmp_path / "b.yaml"
    bad.write_text("steps: [{takeoff: {altitude_m: 500}}]\n")
    assert main(["mission", "check", str(bad)]) == 2
    assert "steps[0].takeoff.altitude_m: line 1:" in capsys.readouterr().err


GOOD_ORBIT = {"centre_ne_m": [20, 0], "radius_m": 8, "turns": 1.5,
              "direction": "counter-clockwise", "speed_m_s": 3}
GOOD_SEARCH = {"label": "car", "pattern": "expanding_square", "centre_ne_m": [20, 10],
               "size_m": [30, 30], "spacing_m": 10, "altitude_m": 12, "on_fail": "continue"}


def _mission(*steps, fence=None):
    data = {"steps": [{"takeoff": {"altitude_m": 10}}, *steps, {"land": {}}]}
    if fence:
        data["geofence"] = fence
    return data


def test_orbit_and_search_steps_validate_with_defaults():
    m = validate_mission(_mission({"orbit": GOOD_ORBIT}, {"search": GOOD_SEARCH},
                                  {"orbit": {"centre_ne_m": [0, 0], "radius_m": 5,
                                             "seconds": 20}},
                                  {"search": {"centre_ne_m": [0, 0], "size_m": [20, 40],
                                              "altitude_m": 8}}))
    kinds = [k for k, _ in m.steps]
    assert kinds == ["takeoff", "orbit", "search", "orbit", "search", "land"]
    orbit, search = m.steps[1][1], m.steps[4][1]
    assert orbit.direction == "counter-clockwise" and orbit.turns == 1.5
    assert m.steps[3][1].direction == "clockwise" and m.steps[3][1].speed_m_s is None
    assert (search.pattern, search.min_score, search.confirm_frames, search.on_fail) == \
        ("lawnmower", 0.5, 2, "abort")


def test_bad_orbit_and_search_fields_reported_with_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsteps:\n"
                   "  - takeoff: {altitude_m: 10}\n"
                   "  - orbit: {centre_ne_m: [5, 0], radius_m: 0.5, turns: 1}\n"
                   "  - orbit:\n"
                   "      centre_ne_m: [5, .nan]\n"
                   "      radius_m: 4\n"
                   "      direction: sideways\n"
                   "      turns: 1\n"
                   "  - search: {centre_ne_m: [0, 0], size_m: [20, -5], altitude_m: 10,\n"
                   "             pattern: spiral, min_score: 0, confirm_frames: 0,\n"
                   "             on_fail: retry, colour: red, overlap: 0.9}\n"
                   "  - search: {centre_ne_m: [0, 0], size_m: [10, 10], spacing_m: 30,\n"
                   "             altitude_m: 10}\n"
                   "  - orbit: {centre_ne_m: [5, 0], radius_m: 4}\n")
    with pytest.raises(ConfigError) as err:
        load_mission(bad)
    text = str(err.value)
    assert "steps[1].orbit.radius_m: line 4: Input should be greater than or equal to 1" in text
    assert "steps[5].orbit: line 15: Value error, give exactly one of turns or seconds" in text
    assert "steps[2].orbit.centre_ne_m: line 6: Value error, must be finite" in text
    assert "steps[2].orbit.direction: line 8: Input should be 'clockwise' or " \
           "'counter-clockwise'" in text
    assert "steps[3].search.size_m: line 10: Value error, both sides must be finite" in text
    assert "steps[3].search.pattern: line 11: Input should be 'lawnmower' or " \
           "'expanding_square'" in text
    assert "steps[3].search.min_score: line 11:" in text
    assert "steps[3].search.confirm_frames: line 11:" in text
    assert "steps[3].search.on_fail: line 12: Input should be 'abort' or 'continue'" in text
    assert "steps[3].search.colour: line 12: Extra inputs" in text
    assert "steps[3].search.overlap: line 12: Input should be less than or equal to 0.8" \
        in text
    assert "steps[4].search: line 13: Value error, spacing_m 30.0 is larger than the area" \
           in text
    assert len(text.splitlines()) == 12


def test_orbit_and_search_checked_against_the_geofence():
    fence = {"radius_m": 45, "min_alt_m": 5, "max_alt_m": 20}
    with pytest.raises(ConfigError) as err:
        validate_mission(_mission(
            {"orbit": {**GOOD_ORBIT, "centre_ne_m": [30, 0], "radius_m": 18}},
            {"orbit": {**GOOD_ORBIT, "altitude_m": 25}},
            {"search": {**GOOD_SEARCH, "centre_ne_m": [30, 10]}},
            {"search": {**GOOD_SEARCH, "altitude_m": 4}}, fence=fence))
    lines = str(err.value).splitlines()
    assert lines == [
        "<mapping>: steps[1].orbit.radius_m: the circle reaches 48.0 m from home, "
        "outside the geofence radius 45.0 m",
        "<mapping>: steps[2].orbit.altitude_m: altitude 25.0 m outside the geofence band "
        "[5.0, 20.0] m",
        "<mapping>: steps[3].search.size_m: the area reaches 51.5 m from home, "
        "outside the geofence radius 45.0 m",
        "<mapping>: steps[4].search.altitude_m: altitude 4.0 m outside the geofence band "
        "[5.0, 20.0] m"]
    # inside the fence: fine
    validate_mission(_mission({"orbit": GOOD_ORBIT}, {"search": GOOD_SEARCH}, fence=fence))


def test_a_later_step_keeps_its_own_index_after_a_bad_one():
    data = _mission({"hold": {"seconds": -1}}, {"goto": {"ned_m": [100, 0, -10]}})
    with pytest.raises(ConfigError) as err:
        validate_mission(data)
    text = str(err.value)
    assert "steps[1].hold.seconds" in text
    assert "steps[2].goto.ned_m: outside the geofence radius" in text
