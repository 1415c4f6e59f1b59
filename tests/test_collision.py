import hashlib

import pytest
from worldkit import tiny_world_config

from flightsim.world.collision import CollisionChecker
from flightsim.world.scene import World
from vantage_shared.camera_model import CameraPose

POLE = {"kind": "distractor", "style": "pole", "pos_ne_m": [10.0, 0.0]}


@pytest.fixture(scope="module")
def pole_world():
    with World(tiny_world_config([POLE]), seed=1) as w:
        yield w


def test_fast_sweep_through_thin_pole_is_detected(pole_world):
    checker = CollisionChecker(pole_world, radius_m=0.25)
    # 20 m in one check (e.g. 40 m/s between two 0.5 s checks): both ends are clear
    assert checker.check((0.0, 0.0, -2.0), (0.0, 0.0, -2.0)) is None
    assert checker.check((20.0, 0.0, -2.0), (20.0, 0.0, -2.0)) is None
    hit = checker.check((0.0, 0.0, -2.0), (20.0, 0.0, -2.0))
    assert hit is not None and "pole" in hit
    # the hit is reported where the sphere first touches the pole (r 5-8 cm, at N 10)
    north = float(hit.split("N ")[1].split()[0])
    assert 9.4 <= north <= 9.8


def test_passing_beside_or_above_the_pole_is_clear(pole_world):
    checker = CollisionChecker(pole_world, radius_m=0.25)
    assert checker.check((0.0, 0.5, -2.0), (20.0, 0.5, -2.0)) is None  # 0.5 m to the side
    assert checker.check((0.0, 0.0, -8.0), (20.0, 0.0, -8.0)) is None  # above its top


def test_observer_reports_once_per_contact(pole_world):
    class Sim:
        def __init__(self):
            self.pos = (0.0, 0.0, -2.0)

        def state(self):
            return type("S", (), {"pos_ned_m": self.pos})()

    class Commander:
        def __init__(self):
            self.reports = []

        def report_collision(self, text):
            self.reports.append(text)

    sim, cmd = Sim(), Commander()
    checker = CollisionChecker(pole_world, radius_m=0.25)
    for north in (0.0, 5.0, 9.9, 10.0, 10.1):  # into the pole and stuck there
        sim.pos = (north, 0.0, -2.0)
        checker.on_step(sim, cmd)
    assert len(cmd.reports) == 1 and checker.collisions == 1
    for north in (14.0, 20.0):  # clear again, then back through it
        sim.pos = (north, 0.0, -2.0)
        checker.on_step(sim, cmd)
    sim.pos = (0.0, 0.0, -2.0)
    checker.on_step(sim, cmd)
    assert len(cmd.reports) == 2


def test_vehicle_body_is_invisible_to_the_camera(pole_world):
    pose = CameraPose.look_at((0.0, 0.0, -2.0), (10.0, 0.0, -1.5))
    before = hashlib.sha256(pole_world.render(pose).image.tobytes()).hexdigest()
    checker = CollisionChecker(pole_world, radius_m=0.3)
    checker.check((4.0, 0.0, -2.0), (4.0, 0.0, -2.0))  # sphere between camera and pole
    after = hashlib.sha256(pole_world.render(pose).image.tobytes()).hexdigest()
    assert before == after
