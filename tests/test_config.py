import pytest

from flightsim.vehicle import VehicleConfig
from vantage_shared.configfile import ConfigError


def write(tmp_path, text):
    p = tmp_path / "vehicle.yaml"
    p.write_text(text)
    return p


def test_shipped_vehicle_loads():
    c = VehicleConfig.named("f450")
    assert c.physics_hz == 500 and c.home.lat_deg == pytest.approx(40.6301)


def test_unknown_vehicle_lists_known_ones():
    with pytest.raises(ValueError, match="known: f450"):
        VehicleConfig.named("x500")


@pytest.mark.parametrize("text,field,reason", [
    ("physics_hz: fast\n", "physics_hz", "integer"),
    ("limits:\n  max_tilt_deg: 90\n", "limits.max_tilt_deg", "less than or equal"),
    ("wind:\n  velocity_ned_m_s: [1, .nan, 0]\n", "wind.velocity_ned_m_s", "finite"),
    ("home:\n  latt_deg: 3\n", "home.latt_deg", "Extra inputs"),
    ("position_divisor: 5\nattitude_divisor: 2\n", "<root>", "multiple"),
    ("initial_pos_ned_m: [0, 0, 5]\n", "initial_pos_ned_m", "above home"),
])
def test_bad_files_name_file_field_and_reason(tmp_path, text, field, reason):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        VehicleConfig.from_yaml(path)
    msg = str(err.value)
    assert msg.startswith(str(path)), msg
    assert field in msg and reason in msg, msg
    assert "\n" not in msg  # one line per problem, here one problem


def test_invalid_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="line 2, column 1: invalid YAML"):
        VehicleConfig.from_yaml(write(tmp_path, "home: [1, 2\n"))
    with pytest.raises(ConfigError, match="cannot read"):
        VehicleConfig.from_yaml(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="expected a mapping"):
        VehicleConfig.from_yaml(write(tmp_path, "- 1\n- 2\n"))


def test_overrides_merge_nested(tmp_path):
    path = write(tmp_path, "home:\n  lat_deg: 10\n  lon_deg: 20\n")
    c = VehicleConfig.from_yaml(path, home={"lon_deg": 21.0}, seed=4)
    assert (c.home.lat_deg, c.home.lon_deg, c.seed) == (10.0, 21.0, 4)


def test_every_shipped_world_dataset_and_manifold_config_validates():
    from pathlib import Path

    from flightsim.world.world_config import load_world_config
    from perception.training.dataset_detection import DetectionDatasetConfig
    from perception.training.manifold import ManifoldConfig
    from vantage_shared.configfile import load_yaml

    root = Path(__file__).resolve().parents[1] / "configs"
    worlds = sorted((root / "worlds").glob("*.yaml"))
    assert {p.stem for p in worlds} >= {"train", "eval", "train_dr"}
    for p in worlds:
        assert load_world_config(p.stem).name == p.stem
    for kind, model in (("detection", DetectionDatasetConfig), ("manifold", ManifoldConfig)):
        files = sorted((root / kind).glob("*.yaml"))
        assert files
        for p in files:
            cfg = load_yaml(model, p)
            load_world_config(cfg.world)  # each names a world that exists
