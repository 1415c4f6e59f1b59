import math
import random

import pytest

from vantage_shared import frames as F


def close(a, b, tol=1e-9):
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def test_ned_enu_round_trip_and_axes():
    assert F.ned_to_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert F.enu_to_ned(F.ned_to_enu((1.5, -2.0, 7.0))) == (1.5, -2.0, 7.0)
    assert F.flu_to_frd(F.frd_to_flu((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    assert F.frd_to_flu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)


def test_euler_quaternion_round_trip():
    rng = random.Random(1)
    for _ in range(500):
        e = (rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        q = F.euler_to_quat(*e)
        assert close(F.quat_to_euler(q), e, 1e-9)
        assert abs(sum(c * c for c in q) - 1.0) < 1e-12


def test_quat_rotate_matches_matrix_and_inverse():
    rng = random.Random(2)
    for _ in range(200):
        q = F.quat_normalize([rng.gauss(0, 1) for _ in range(4)])
        v = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5))
        m = F.quat_to_matrix(q)
        mv = tuple(sum(m[i][j] * v[j] for j in range(3)) for i in range(3))
        assert close(F.quat_rotate(q, v), mv, 1e-9)
        assert close(F.quat_rotate_inv(q, F.quat_rotate(q, v)), v, 1e-9)
        assert close(F.quat_from_matrix(m), q, 1e-9) or close(F.quat_from_matrix(m),
                                                            tuple(-c for c in q), 1e-9)


def test_yaw_is_clockwise_from_above_and_body_x_forward():
    # yaw +90 deg in NED: nose points east
    q = F.euler_to_quat(0.0, 0.0, math.pi / 2)
    assert close(F.quat_rotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), 1e-12)
    # pitch up: the nose rises (negative down)
    q = F.euler_to_quat(0.0, 0.3, 0.0)
    assert F.quat_rotate(q, (1.0, 0.0, 0.0))[2] < 0


def test_ned_frd_to_enu_flu():
    # a vehicle facing north, level: in ENU its forward (x) axis is +y (north)
    q_enu = F.quat_ned_frd_to_enu_flu(F.euler_to_quat(0.0, 0.0, 0.0))
    assert close(F.quat_rotate(q_enu, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), 1e-12)
    assert close(F.quat_rotate(q_enu, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0), 1e-12)  # up is up
    rng = random.Random(3)
    for _ in range(200):
        q = F.euler_to_quat(rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3))
        back = F.quat_enu_flu_to_ned_frd(F.quat_ned_frd_to_enu_flu(q))
        assert close(back, q, 1e-9) or close(back, tuple(-c for c in q), 1e-9)
        # the same physical body axis, expressed in both conventions
        v_frd = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        v_ned = F.quat_rotate(q, v_frd)
        v_enu = F.quat_rotate(F.quat_ned_frd_to_enu_flu(q), F.frd_to_flu(v_frd))
        assert close(F.ned_to_enu(v_ned), v_enu, 1e-9)


def test_geodetic_round_trip_and_local_frame():
    rng = random.Random(4)
    for _ in range(100):
        g = (rng.uniform(-80, 80), rng.uniform(-179, 179), rng.uniform(-100, 5000))
        back = F.ecef_to_geodetic(*F.geodetic_to_ecef(*g))
        assert close(back[:2], g[:2], 1e-9) and abs(back[2] - g[2]) < 1e-4
    home = F.LocalFrame(40.6301, 22.9563, 10.0)
    for _ in range(100):
        ned = (rng.uniform(-2000, 2000), rng.uniform(-2000, 2000), rng.uniform(-300, 10))
        assert close(home.to_ned(*home.to_geodetic(*ned)), ned, 1e-4)
    # 0.001 deg of latitude is ~111 m north at 40.6 deg
    n, e, d = home.to_ned(40.6311, 22.9563, 10.0)
    assert 110.0 < n < 112.0 and abs(e) < 1e-6 and 0 < d < 0.01  # earth curves away


def test_home_out_of_range_rejected():
    with pytest.raises(ValueError):
        F.LocalFrame(91.0, 0.0, 0.0)


def test_wrap_pi():
    assert abs(F.wrap_pi(3 * math.pi / 2) + math.pi / 2) < 1e-12
    assert abs(F.wrap_pi(-3 * math.pi / 2) - math.pi / 2) < 1e-12
    assert F.wrap_pi(0.25) == 0.25
