"""mission.schema: examples validate; a bad file names every bad field with its line."""

import glob
import os

import pytest

from mission.schema import load_mission, validate_mission
from vantage.cli import main
from vantage.configfile import ConfigError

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
                   "  - perceive: {threshold: 1.5, colour: red}\n")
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
    assert len(lines) == 6


def test_geofence_and_order_checked_before_flight():
    data = {"geofence": {"radius_m": 20, "min_alt_m": 3, "max_alt_m": 10},
            "steps": [{"goto": {"ned_m": [30, 0, -12]}}, {"land": {}}]}
    with pytest.raises(ConfigError) as err:
        validate_mission(data)
    text = str(err.value)
    assert "altitude 12.0 m outside the geofence band" in text
    assert "outside the geofence radius 20.0 m" in text
    assert "a mission starts with takeoff" in text


def test_cli_check(tmp_path, capsys):
    assert main(["mission", "check", EXAMPLES[0]]) == 0
    assert "ok: mission" in capsys.readouterr().out
    bad = tmp_path / "b.yaml"
    bad.write_text("steps: [{takeoff: {altitude_m: 500}}]\n")
    assert main(["mission", "check", str(bad)]) == 2
    assert "steps[0].takeoff.altitude_m: line 1:" in capsys.readouterr().err
