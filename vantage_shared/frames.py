"""Frames and rotations: the one place where Vantage converts between them.

Conventions (DESIGN.md):

* Local frame: NED (x north, y east, z down), origin at home.
* Body frame: FRD (x forward, y right, z down).
* pybullet world: ENU (x east, y north, z up); pybullet bodies: FLU.
* Quaternions are ``(w, x, y, z)`` tuples of plain floats, Hamilton product,
  rotating body vectors into the parent frame (``v_parent = q * v_body * q^-1``).
* Euler angles are ZYX (yaw, pitch, roll) as aerospace uses them.
* Geodetic positions are WGS-84 latitude/longitude (deg) and height above the
  ellipsoid (m).

The functions work on plain floats and tuples, because the hot loop (500 Hz)
calls some of them and small numpy arrays are slower than floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# WGS-84 ellipsoid
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

GRAVITY_M_S2 = 9.80665


# ---------------------------------------------------------------- vectors


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """NED vector to ENU (swap x/y, negate z). Its own inverse."""
    return (float(v[1]), float(v[0]), -float(v[2]))


enu_to_ned = ned_to_enu


def frd_to_flu(v: Sequence[float]) -> Vec3:
    """FRD body vector to FLU (negate y and z). Its own inverse."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


flu_to_frd = frd_to_flu


# ---------------------------------------------------------------- quaternions


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Sequence[float]) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {tuple(q)}")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_rotate(q: Quat, v: Sequence[float]) -> Vec3:
    """Rotate vector ``v`` (child frame) by ``q`` into the parent frame."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(q.xyz, v); v' = v + w t + cross(q.xyz, t)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_rotate_inv(q: Quat, v: Sequence[float]) -> Vec3:
    """Rotate vector ``v`` (parent frame) into the child frame of ``q``."""
    return quat_rotate(quat_conj(q), v)


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """ZYX Euler angles to the quaternion rotating body (FRD) into NED."""
    cr, sr = math.cos(roll_rad * 0.5), math.sin(roll_rad * 0.5)
    cp, sp = math.cos(pitch_rad * 0.5), math.sin(pitch_rad * 0.5)
    cy, sy = math.cos(yaw_rad * 0.5), math.sin(yaw_rad * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Quat) -> Vec3:
    """Quaternion to ZYX Euler ``(roll, pitch, yaw)`` in rad."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_from_matrix(m: Sequence[Sequence[float]]) -> Quat:
    """Rotation matrix (rows) to quaternion (Shepperd's method)."""
    m00, m01, m02 = m[0]
    m10, m11, m12 = m[1]
    m20, m21, m22 = m[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return quat_normalize(q)


def quat_to_matrix(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Quaternion to rotation matrix (rows), child → parent."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


# The fixed rotations between the conventions, as quaternions.
# ENU ← NED: a rotation taking NED axes onto ENU axes.
_Q_ENU_NED = quat_from_matrix(((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)))
# FRD ← FLU: rotation of pi about x.
_Q_FRD_FLU: Quat = (0.0, 1.0, 0.0, 0.0)


def quat_ned_frd_to_enu_flu(q_ned_frd: Quat) -> Quat:
    """Attitude FRD→NED (MAVLink/PX4) to attitude FLU→ENU (ROS/pybullet)."""
    return quat_normalize(quat_mul(quat_mul(_Q_ENU_NED, q_ned_frd), _Q_FRD_FLU))


def quat_enu_flu_to_ned_frd(q_enu_flu: Quat) -> Quat:
    """Inverse of :func:`quat_ned_frd_to_enu_flu`."""
    return quat_normalize(quat_mul(quat_mul(quat_conj(_Q_ENU_NED), q_enu_flu), _Q_FRD_FLU))


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------- geodetic


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
    return (
        (n + alt_m) * c * math.cos(lon),
        (n + alt_m) * c * math.sin(lon),
        (n * (1.0 - WGS84_E2) + alt_m) * s,
    )


def ecef_to_geodetic(x: float, y: float, z: float) -> Vec3:
    """ECEF (m) to ``(lat_deg, lon_deg, alt_m)``; Bowring's iteration, sub-mm."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    alt = 0.0
    for _ in range(5):
        s = math.sin(lat)
        n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
        alt = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    return (math.degrees(lat), math.degrees(lon), alt)


class LocalFrame:
    """The local NED tangent frame at a geodetic origin (home).

    ``to_ned`` and ``to_geodetic`` are exact WGS-84 conversions (no flat-earth
    approximation), so they round-trip to well under a millimetre.
    """

    __slots__ = ("lat_deg", "lon_deg", "alt_m", "_origin", "_rot")

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        if not (-90.0 <= lat_deg <= 90.0) or not (-180.0 <= lon_deg <= 180.0):
            raise ValueError(f"home out of range: lat {lat_deg}, lon {lon_deg}")
        self.lat_deg = float(lat_deg)
        self.lon_deg = float(lon_deg)
        self.alt_m = float(alt_m)
        self._origin = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        # rows: north, east, down unit vectors in ECEF
        self._rot = (
            (-sl * co, -sl * so, cl),
            (-so, co, 0.0),
            (-cl * co, -cl * so, -sl),
        )

    def ecef_to_ned(self, x: float, y: float, z: float) -> Vec3:
        dx, dy, dz = x - self._origin[0], y - self._origin[1], z - self._origin[2]
        r = self._rot
        return (
            r[0][0] * dx + r[0][1] * dy + r[0][2] * dz,
            r[1][0] * dx + r[1][1] * dy + r[1][2] * dz,
            r[2][0] * dx + r[2][1] * dy + r[2][2] * dz,
        )

    def ned_to_ecef(self, n: float, e: float, d: float) -> Vec3:
        r = self._rot
        o = self._origin
        return (
            o[0] + r[0][0] * n + r[1][0] * e + r[2][0] * d,
            o[1] + r[0][1] * n + r[1][1] * e + r[2][1] * d,
            o[2] + r[0][2] * n + r[1][2] * e + r[2][2] * d,
        )

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
        return self.ecef_to_ned(*geodetic_to_ecef(lat_deg, lon_deg, alt_m))

    def to_geodetic(self, n: float, e: float, d: float) -> Vec3:
        return ecef_to_geodetic(*self.ned_to_ecef(n, e, d))


# ---------------------------------------------------------------- cameras
#
# The camera's *optical* frame is OpenCV's: x right, y down, z forward (along
# the optical axis). A gimbal frame is FRD whose x axis is the optical axis, so
# optical ← FRD is a fixed permutation. pybullet's view matrix wants OpenGL's
# camera frame (x right, y up, z backward) in ENU; both live here.

# FRD ← optical: optical x (right) = FRD y, optical y (down) = FRD z, optical z = FRD x.
_Q_FRD_OPTICAL = quat_from_matrix(((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))


def quat_ned_frd_to_ned_optical(q_ned_frd: Quat) -> Quat:
    """Attitude of a forward-looking FRD frame (gimbal) → attitude of its
    optical frame (x right, y down, z forward), both relative to NED."""
    return quat_normalize(quat_mul(q_ned_frd, _Q_FRD_OPTICAL))


def quat_ned_optical_to_ned_frd(q_ned_optical: Quat) -> Quat:
    """Inverse of :func:`quat_ned_frd_to_ned_optical`."""
    return quat_normalize(quat_mul(q_ned_optical, quat_conj(_Q_FRD_OPTICAL)))


def quat_ned_to_enu(q_ned_x: Quat) -> Quat:
    """Re-express an attitude ``x → NED`` as ``x → ENU`` (child frame unchanged)."""
    return quat_normalize(quat_mul(_Q_ENU_NED, q_ned_x))


def quat_enu_to_ned(q_enu_x: Quat) -> Quat:
    """Inverse of :func:`quat_ned_to_enu`."""
    return quat_normalize(quat_mul(quat_conj(_Q_ENU_NED), q_enu_x))


def look_at_ned_optical(eye_ned: Sequence[float], target_ned: Sequence[float]) -> Quat:
    """Optical-frame attitude (→ NED) of a camera at ``eye_ned`` looking at
    ``target_ned`` with no roll (image x axis horizontal).

    Raises ``ValueError`` when the two points coincide or the view is exactly
    vertical (the roll is then undefined).
    """
    dx = [float(t) - float(e) for t, e in zip(target_ned, eye_ned, strict=True)]
    n = math.sqrt(dx[0] ** 2 + dx[1] ** 2 + dx[2] ** 2)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = (dx[0] / n, dx[1] / n, dx[2] / n)  # forward
    # right = down × forward (so that right is horizontal), down = forward × right
    down = (0.0, 0.0, 1.0)
    rx = down[1] * z[2] - down[2] * z[1]
    ry = down[2] * z[0] - down[0] * z[2]
    rz = down[0] * z[1] - down[1] * z[0]
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn < 1e-9:
        raise ValueError("look_at: view is vertical, roll undefined")
    x = (rx / rn, ry / rn, rz / rn)
    y = (z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0])
    # columns are the optical axes expressed in NED
    return quat_from_matrix(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))


def opengl_view_matrix_enu(pos_ned_m: Sequence[float], q_ned_optical: Quat) -> list[float]:
    """pybullet/OpenGL view matrix (16 floats, column-major) for a camera at
    ``pos_ned_m`` with optical attitude ``q_ned_optical``, in pybullet's ENU world."""
    c = ned_to_enu(pos_ned_m)
    r = quat_to_matrix(quat_ned_to_enu(q_ned_optical))  # columns: optical axes in ENU
    xo = (r[0][0], r[1][0], r[2][0])
    yo = (r[0][1], r[1][1], r[2][1])
    zo = (r[0][2], r[1][2], r[2][2])
    # OpenGL camera axes: x = optical x, y = -optical y, z = -optical z
    rows = (xo, (-yo[0], -yo[1], -yo[2]), (-zo[0], -zo[1], -zo[2]))
    t = [-(row[0] * c[0] + row[1] * c[1] + row[2] * c[2]) for row in rows]
    return [
        rows[0][0], rows[1][0], rows[2][0], 0.0,
        rows[0][1], rows[1][1], rows[2][1], 0.0,
        rows[0][2], rows[1][2], rows[2][2], 0.0,
        t[0], t[1], t[2], 1.0,
    ]  # fmt: skip


# ---------------------------------------------------------------- point sets (numpy)


def object_flu_to_ned_matrix(yaw_rad: float):
    """3×3 matrix taking points of an upright object's FLU frame (x forward, y
    left, z up), turned to heading ``yaw_rad`` (from north, clockwise), into NED."""
    import numpy as np

    r = np.array(quat_to_matrix(euler_to_quat(0.0, 0.0, yaw_rad)))
    return r @ np.diag([1.0, -1.0, -1.0])  # FLU → FRD, then FRD → NED


def ned_points_to_enu(points_ned):
    """(N,3) NED points → (N,3) ENU (numpy version of :func:`ned_to_enu`)."""
    import numpy as np

    p = np.asarray(points_ned, dtype=float)
    return p[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])
