import math

import numpy as np
import pytest

from vantage_shared.frames import (
    euler_to_quat,
    look_at_ned_optical,
    ned_to_enu,
    opengl_view_matrix_enu,
    quat_enu_to_ned,
    quat_ned_frd_to_ned_optical,
    quat_ned_optical_to_ned_frd,
    quat_ned_to_enu,
    quat_rotate,
)


def _close(a, b, tol=1e-9):
    # quaternions q and -q are the same rotation
    a, b = np.asarray(a), np.asarray(b)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@pytest.mark.parametrize("rpy", [(0, 0, 0), (0.1, -0.4, 2.0), (-0.3, 0.2, -2.9)])
def test_optical_round_trips(rpy):
    q = euler_to_quat(*rpy)
    assert _close(quat_ned_optical_to_ned_frd(quat_ned_frd_to_ned_optical(q)), q)
    assert _close(quat_enu_to_ned(quat_ned_to_enu(q)), q)


def test_optical_axes_level_camera_facing_east():
    q = quat_ned_frd_to_ned_optical(euler_to_quat(0.0, 0.0, math.pi / 2))  # yaw east
    assert np.allclose(quat_rotate(q, (0, 0, 1)), (0, 1, 0))  # forward = east
    assert np.allclose(quat_rotate(q, (1, 0, 0)), (-1, 0, 0))  # right = south
    assert np.allclose(quat_rotate(q, (0, 1, 0)), (0, 0, 1))  # image down = down


def test_quat_ned_to_enu_rotates_vectors_consistently():
    q = euler_to_quat(0.2, -0.5, 1.1)
    v = (0.3, -1.2, 0.7)
    assert np.allclose(quat_rotate(quat_ned_to_enu(q), v), ned_to_enu(quat_rotate(q, v)))


def test_look_at_points_optical_axis_at_target():
    eye, target = (1.0, 2.0, -10.0), (5.0, -3.0, 0.0)
    q = look_at_ned_optical(eye, target)
    d = np.subtract(target, eye)
    assert np.allclose(quat_rotate(q, (0, 0, 1)), d / np.linalg.norm(d))
    assert abs(quat_rotate(q, (1, 0, 0))[2]) < 1e-12  # image x horizontal: no roll
    with pytest.raises(ValueError, match="vertical"):
        look_at_ned_optical((0, 0, -5), (0, 0, 0))


def test_view_matrix_maps_camera_axes():
    eye = (3.0, -4.0, -7.0)
    q = look_at_ned_optical(eye, (10.0, 5.0, 0.0))
    v = np.array(opengl_view_matrix_enu(eye, q)).reshape(4, 4).T  # column-major
    # a point 5 m along the optical axis is at OpenGL (0, 0, -5)
    p_ned = np.add(eye, 5 * np.array(quat_rotate(q, (0, 0, 1))))
    p_gl = v @ np.r_[ned_to_enu(p_ned), 1.0]
    assert np.allclose(p_gl[:3], (0, 0, -5))
    # a point 1 m to the image right is at OpenGL +x; 1 m image-down at -y
    p_ned = np.add(eye, quat_rotate(q, (1, 2, 5)))
    assert np.allclose((v @ np.r_[ned_to_enu(p_ned), 1.0])[:3], (1, -2, -5))


def test_object_flu_to_ned_matrix_matches_quaternion_conversion():
    from vantage_shared.frames import (
        frd_to_flu,
        ned_points_to_enu,
        object_flu_to_ned_matrix,
        quat_ned_frd_to_enu_flu,
    )

    yaw = 0.7
    m = object_flu_to_ned_matrix(yaw)
    v_flu = np.array([1.0, 2.0, 3.0])
    # the same vector through the scalar conversions: FLU → FRD → NED
    q = euler_to_quat(0, 0, yaw)
    assert np.allclose(m @ v_flu, quat_rotate(q, frd_to_flu(v_flu)))
    # and the ENU/FLU attitude pybullet uses agrees with ned_points_to_enu
    q_enu = quat_ned_frd_to_enu_flu(q)
    assert np.allclose(ned_points_to_enu(m @ v_flu), quat_rotate(q_enu, v_flu))
    pts = np.random.default_rng(0).normal(size=(5, 3))
    assert np.allclose(ned_points_to_enu(ned_points_to_enu(pts)), pts)
