"""Tiny pinned worlds for tests (import: ``from worldkit import tiny_world_config``)."""

from flightsim.world.world_config import WorldConfig


def tiny_world_config(objects, **over) -> WorldConfig:
    """A world with only the pinned ``objects`` and a small ground texture."""
    data = {
        "name": "tiny",
        "extent_m": 40,
        "spawn_radius_m": 20,
        "ground": {"base": "grass", "texture_size": 512, "parking_lot": False},
        "sun": {"azimuth_deg": [200, 200], "elevation_deg": [45, 45]},
        "population": {k: 0 for k in ("cars", "persons", "trees", "hedges", "walls",
                                      "buildings", "distractors")},
        "objects": objects,
    }
    data.update(over)
    return WorldConfig.model_validate(data)
