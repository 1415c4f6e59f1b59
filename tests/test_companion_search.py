"""companion.search patterns: inside the area, covering it, starting where asked."""

import math

import pytest

from companion.search import expanding_square, lawnmower


def test_lawnmower_lanes_cover_the_area_from_the_nearest_corner():
    pts = lawnmower((20, 10), (30, 30), 15, -10, start_ne_m=(0, 0))
    assert pts[0] == (5, 2.5, -10)  # south-west corner lane, nearest home
    assert sorted({p[1] for p in pts}) == [2.5, 17.5]  # 2 lanes, spacing 15, centred
    assert all(5 <= p[0] <= 35 and -5 <= p[1] <= 25 and p[2] == -10 for p in pts)
    far = lawnmower((20, 10), (30, 30), 15, -10, start_ne_m=(40, 30))
    assert far[0] == (35, 17.5, -10)


def test_expanding_square_grows_from_the_centre_and_stays_inside():
    pts = expanding_square((0, 0), (20, 20), 4, -8)
    assert pts[:3] == [(0, 0, -8), (4, 0, -8), (4, 4, -8)]
    legs = [math.dist(a[:2], b[:2]) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    assert legs[:4] == [4, 4, 8, 8]
    assert all(abs(p[0]) <= 10 and abs(p[1]) <= 10 for p in pts)
    assert max(abs(p[0]) for p in pts) == 10 and max(abs(p[1]) for p in pts) == 10


def test_patterns_reject_empty_areas():
    with pytest.raises(ValueError):
        lawnmower((0, 0), (0, 10), 5, -8)
    with pytest.raises(ValueError):
        expanding_square((0, 0), (10, 10), 0, -8)
