"""A PX4-style multicopter flight controller for the F450.

The cascade, outer to inner, as PX4's ``mc_pos_control``/``mc_att_control``/
``mc_rate_control`` and its control allocator:

position P ──▶ velocity PID (+ feed-forward) ──▶ acceleration setpoint
  ──▶ thrust vector & attitude setpoint (tilt-limited) ──▶ quaternion attitude P
  (roll/pitch prioritised over yaw) ──▶ body-rate PID (D on measurement)
  ──▶ quad-X allocation in thrust and torque ──▶ desaturation (attitude wins
  over collective thrust, yaw gives way first) ──▶ thrust curve ──▶ ESC commands.

Everything is in SI and plain floats: the rate loop runs every physics step.
Frames: NED local, FRD body; quaternions ``(w, x, y, z)`` body → NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flightsim.vehicle.config import GainsConfig, LimitsConfig
from flightsim.vehicle.fdm import MOTOR_ARM_M
from vantage_shared.frames import (
    GRAVITY_M_S2,
    Quat,
    Vec3,
    quat_from_matrix,
    quat_to_matrix,
    wrap_pi,
)

# Static thrust curve of one E305 + 9450 set on the JSBSim model, fitted to
# thrust measured on the ground at ESC 0.1-0.4 and in hover (a quadratic with
# the droop of a BLDC motor's winding resistance): thrust = C2 e^2 + C3 e^3 (N).
# tests/test_fdm.py::test_thrust_curve_matches_model re-measures it.
THRUST_C2 = 25.53
THRUST_C3 = -11.97
MOTOR_MAX_THRUST_N = THRUST_C2 + THRUST_C3
# Propeller torque per thrust, m: C_P * D / (2 pi C_T) at J = 0 (engine/DJI_9450.xml).
YAW_TORQUE_PER_THRUST_M = 0.0666 * (9.4 * 0.0254) / (2.0 * math.pi * 0.1288)
INERTIA_KG_M2 = (0.0190, 0.0190, 0.0252)  # aircraft/F450/Mass.xml


def _finite3(name: str, v) -> Vec3 | None:
    if v is None:
        return None
    try:
        t = tuple(float(c) for c in v)
    except (TypeError, ValueError):
        raise ValueError(f"setpoint {name} must be a sequence of 3 numbers, got {v!r}") from None
    if len(t) != 3:
        raise ValueError(f"setpoint {name} must have 3 components, got {len(t)}")
    if not all(math.isfinite(c) for c in t):
        raise ValueError(f"setpoint {name} must be finite, got {t}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A trajectory setpoint, as PX4 offboard accepts them (NED, SI).

    Kinds: position; velocity; position + velocity feed-forward; acceleration
    (optionally with velocity/position for feed-forward control). Yaw is absolute
    (``yaw_rad``) or a rate (``yaw_rate_rad_s``), or neither (hold heading).
    Non-finite or malformed fields raise ``ValueError`` naming the field.
    """

    pos_ned_m: Vec3 | None = None
    vel_ned_m_s: Vec3 | None = None
    acc_ned_m_s2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None

    def __post_init__(self):
        for name in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2"):
            object.__setattr__(self, name, _finite3(name, getattr(self, name)))
        for name in ("yaw_rad", "yaw_rate_rad_s"):
            v = getattr(self, name)
            if v is not None:
                try:
                    v = float(v)
                except (TypeError, ValueError):
                    raise ValueError(f"setpoint {name} must be a number, got {v!r}") from None
                if not math.isfinite(v):
                    raise ValueError(f"setpoint {name} must be finite, got {v}")
                object.__setattr__(self, name, v)
        if self.pos_ned_m is None and self.vel_ned_m_s is None and self.acc_ned_m_s2 is None:
            raise ValueError("setpoint needs at least one of pos_ned_m, vel_ned_m_s, acc_ned_m_s2")
        if self.yaw_rad is not None and self.yaw_rate_rad_s is not None:
            raise ValueError("setpoint takes yaw_rad or yaw_rate_rad_s, not both")

    @classmethod
    def position(cls, n: float, e: float, d: float, yaw_rad: float | None = None) -> Setpoint:
        return cls(pos_ned_m=(n, e, d), yaw_rad=yaw_rad)

    @classmethod
    def velocity(cls, vn: float, ve: float, vd: float, yaw_rad: float | None = None,
                 yaw_rate_rad_s: float | None = None) -> Setpoint:
        return cls(vel_ned_m_s=(vn, ve, vd), yaw_rad=yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)


def esc_to_thrust(esc: float) -> float:
    """Static thrust (N) of one motor at normalised ESC command ``esc``."""
    return esc * esc * (THRUST_C2 + THRUST_C3 * esc)


def _inverse_table(n: int) -> list[float]:
    """ESC command at thrust ``(i / (n - 1))^2 * MOTOR_MAX_THRUST_N``, by bisection.

    Indexed by the square root of thrust, in which the ESC command is nearly
    linear, so linear interpolation is accurate down to zero thrust.
    """
    out = []
    for i in range(n):
        target = MOTOR_MAX_THRUST_N * (i / (n - 1)) ** 2
        lo, hi = 0.0, 1.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if esc_to_thrust(mid) < target:
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    out.append(1.0)  # guard for interpolation at the top end
    return out


_INV_N = 512
_INV_TABLE = _inverse_table(_INV_N)
_INV_SCALE = 1.0 / MOTOR_MAX_THRUST_N


def thrust_to_esc(thrust_n: float, _sqrt=math.sqrt) -> float:
    """Invert the thrust curve: per-motor thrust (N) → ESC command in [0, 1].

    Linear interpolation in a 512-entry table over sqrt(thrust); the error is
    below 1e-5 in ESC units (tests/test_control.py checks it).
    """
    if thrust_n <= 0.0:
        return 0.0
    if thrust_n >= MOTOR_MAX_THRUST_N:
        return 1.0
    x = _sqrt(thrust_n * _INV_SCALE) * (_INV_N - 1)
    i = int(x)
    e0 = _INV_TABLE[i]
    return e0 + (x - i) * (_INV_TABLE[i + 1] - e0)


class Mixer:
    """Quad-X allocation in physical units with PX4-style desaturation.

    ``mix(thrust_n, tx, ty, tz)`` takes the collective thrust (N, along -z body)
    and body torques (N·m, FRD) and returns per-motor thrusts (N), JSBSim/PX4
    motor order (FR, AL, FL, AR). Roll/pitch torque is kept whole whenever the
    motors can make it, at the cost of collective thrust; yaw gives way first.
    ``saturated`` tells the rate controller which axes to stop integrating.
    """

    __slots__ = ("max_n", "min_n", "_kr", "_kp", "_ky", "saturated_rp", "saturated_yaw")

    # sign of each motor's contribution to (roll, pitch, yaw), FRD
    ROLL = (-1.0, 1.0, 1.0, -1.0)
    PITCH = (1.0, -1.0, 1.0, -1.0)
    YAW = (1.0, 1.0, -1.0, -1.0)

    def __init__(self, max_thrust_n: float = MOTOR_MAX_THRUST_N, min_thrust_n: float = 0.0):
        self.max_n = max_thrust_n
        self.min_n = min_thrust_n
        self._kr = 1.0 / (4.0 * MOTOR_ARM_M)
        self._kp = 1.0 / (4.0 * MOTOR_ARM_M)
        self._ky = 1.0 / (4.0 * YAW_TORQUE_PER_THRUST_M)
        self.saturated_rp = False
        self.saturated_yaw = False

    def mix(self, thrust_n: float, tx: float, ty: float, tz: float):
        """Per-motor thrusts (N) for collective ``thrust_n`` and torques ``t*`` (N·m)."""
        lo, hi = self.min_n, self.max_n
        r = tx * self._kr
        p = ty * self._kp
        y = tz * self._ky
        # roll/pitch part per motor
        rp0 = p - r
        rp1 = -rp0
        rp2 = r + p
        rp3 = -rp2
        if rp0 > 0.0:
            rp_hi, rp_lo = rp0, rp1
        else:
            rp_hi, rp_lo = rp1, rp0
        if rp2 > rp_hi:
            rp_hi = rp2
        if rp3 > rp_hi:
            rp_hi = rp3
        if rp2 < rp_lo:
            rp_lo = rp2
        if rp3 < rp_lo:
            rp_lo = rp3
        sat_rp = False
        span = rp_hi - rp_lo
        if span > hi - lo:  # not even zero thrust makes this torque: scale it
            s = (hi - lo) / span
            rp0 *= s
            rp1 *= s
            rp2 *= s
            rp3 *= s
            rp_hi *= s
            rp_lo *= s
            sat_rp = True
        # collective per motor, shifted so attitude fits (attitude wins over thrust)
        t = thrust_n * 0.25
        if t + rp_hi > hi:
            t = hi - rp_hi
            sat_rp = True
        if t + rp_lo < lo:
            t = lo - rp_lo
            sat_rp = True
        m0 = t + rp0
        m1 = t + rp1
        m2 = t + rp2
        m3 = t + rp3
        # yaw (+ on motors 0, 1; - on 2, 3): scale it down until it fits
        if y > 0.0:
            head = hi - (m0 if m0 > m1 else m1)
            foot = (m2 if m2 < m3 else m3) - lo
        else:
            head = (m0 if m0 < m1 else m1) - lo
            foot = hi - (m2 if m2 > m3 else m3)
        ay = y if y > 0.0 else -y
        room = head if head < foot else foot
        if room < 0.0:
            room = 0.0
        self.saturated_rp = sat_rp
        if ay > room:
            y = room if y > 0.0 else -room
            self.saturated_yaw = True
        else:
            self.saturated_yaw = False
        return (m0 + y, m1 + y, m2 - y, m3 - y)

    def mix_esc(self, thrust_n: float, tx: float, ty: float, tz: float):
        """As :meth:`mix`, through the thrust curve to normalised ESC commands."""
        f0, f1, f2, f3 = self.mix(thrust_n, tx, ty, tz)
        return (thrust_to_esc(f0), thrust_to_esc(f1), thrust_to_esc(f2), thrust_to_esc(f3))


@dataclass(slots=True)
class _AttitudeTarget:
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    thrust_n: float = 0.0
    yaw_rate_ff: float = 0.0


@dataclass(slots=True)
class ControllerStatus:
    """What the controller is doing, for telemetry (POSITION_TARGET_LOCAL_NED)."""

    pos_sp: Vec3 | None = None
    vel_sp: Vec3 = (0.0, 0.0, 0.0)
    acc_sp: Vec3 = (0.0, 0.0, 0.0)
    yaw_sp: float = 0.0
    thrust_n: float = 0.0
    rate_sp: Vec3 = field(default=(0.0, 0.0, 0.0))


class PositionController:
    """Position P → velocity PID → acceleration → thrust vector and attitude.

    Runs at the position-loop rate (default 50 Hz).
    """

    def __init__(self, gains: GainsConfig, limits: LimitsConfig, mass_kg: float):
        self.g = gains
        self.lim = limits
        self.mass_kg = mass_kg
        self.tilt_max = math.radians(limits.max_tilt_deg)
        self.reset()

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.prev_vel: Vec3 | None = None
        self.acc_meas_f = [0.0, 0.0, 0.0]
        self.yaw_sp: float | None = None

    def update(self, sp: Setpoint, pos: Vec3, vel: Vec3, yaw: float, dt: float, q: Quat,
               landed: bool, status: ControllerStatus) -> _AttitudeTarget:
        g, lim = self.g, self.lim
        # ---- position → velocity
        if sp.pos_ned_m is not None:
            px, py, pz = sp.pos_ned_m
            vx = g.pos_xy_p * (px - pos[0])
            vy = g.pos_xy_p * (py - pos[1])
            vz = g.pos_z_p * (pz - pos[2])
            if sp.vel_ned_m_s is not None:
                vx += sp.vel_ned_m_s[0]
                vy += sp.vel_ned_m_s[1]
                vz += sp.vel_ned_m_s[2]
            vel_loop = True
        elif sp.vel_ned_m_s is not None:
            vx, vy, vz = sp.vel_ned_m_s
            vel_loop = True
        else:
            vx = vy = vz = 0.0
            vel_loop = False
        # speed limits (horizontal norm; climb/descent separately)
        vh = math.hypot(vx, vy)
        if vh > lim.max_horizontal_speed_m_s:
            s = lim.max_horizontal_speed_m_s / vh
            vx *= s
            vy *= s
        vz = min(max(vz, -lim.max_climb_m_s), lim.max_descent_m_s)

        # ---- measured acceleration (velocity D term on measurement), filtered
        if self.prev_vel is None or dt <= 0.0:
            self.prev_vel = vel
        af = self.acc_meas_f
        alpha = 0.4
        for i in range(3):
            a = (vel[i] - self.prev_vel[i]) / dt if dt > 0 else 0.0
            af[i] += alpha * (a - af[i])
        self.prev_vel = vel

        # ---- velocity PID → acceleration
        acc_ff = sp.acc_ned_m_s2 or (0.0, 0.0, 0.0)
        if vel_loop:
            ex, ey, ez = vx - vel[0], vy - vel[1], vz - vel[2]
            vi = self.vel_int
            ax = g.vel_xy_p * ex + g.vel_xy_i * vi[0] - g.vel_xy_d * af[0] + acc_ff[0]
            ay = g.vel_xy_p * ey + g.vel_xy_i * vi[1] - g.vel_xy_d * af[1] + acc_ff[1]
            az = g.vel_z_p * ez + g.vel_z_i * vi[2] - g.vel_z_d * af[2] + acc_ff[2]
        else:
            ex = ey = ez = 0.0
            ax, ay, az = acc_ff
        # horizontal acceleration limit
        ah = math.hypot(ax, ay)
        sat_xy = False
        if ah > lim.max_acceleration_m_s2:
            s = lim.max_acceleration_m_s2 / ah
            ax *= s
            ay *= s
            ah = lim.max_acceleration_m_s2
            sat_xy = True
        # ---- acceleration → specific-force (thrust) vector, NED
        fz = az - GRAVITY_M_S2  # must point up (negative)
        fz_max = -0.1 * GRAVITY_M_S2  # at least 10 % of hover thrust
        sat_z = False
        if fz > fz_max:
            fz = fz_max
            sat_z = True
        # tilt limit: |f_xy| <= |f_z| tan(tilt_max), vertical has priority
        fh_max = -fz * math.tan(self.tilt_max)
        if ah > fh_max:
            s = fh_max / ah
            ax *= s
            ay *= s
            sat_xy = True
        # ---- integrators, with anti-windup and frozen on the ground
        if vel_loop and not landed:
            vi = self.vel_int
            # conditional integration: only near the setpoint, so that a large
            # step does not wind the integrator up (PX4 limits it through ARW).
            if not sat_xy and ex * ex + ey * ey < 1.0:
                vi[0] += ex * dt
                vi[1] += ey * dt
            if not sat_z and abs(ez) < 1.0:
                vi[2] += ez * dt
            ilim = 8.0
            for i in range(3):
                vi[i] = min(max(vi[i], -ilim), ilim)

        # ---- yaw setpoint
        if sp.yaw_rad is not None:
            self.yaw_sp = sp.yaw_rad
            yaw_rate_ff = 0.0
        elif sp.yaw_rate_rad_s is not None:
            base = yaw if self.yaw_sp is None else self.yaw_sp
            # keep the integrated setpoint close to the vehicle (no wind-up)
            if abs(wrap_pi(base - yaw)) > 0.5:
                base = yaw
            self.yaw_sp = wrap_pi(base + sp.yaw_rate_rad_s * dt)
            yaw_rate_ff = sp.yaw_rate_rad_s
        else:
            if self.yaw_sp is None:
                self.yaw_sp = yaw
            yaw_rate_ff = 0.0

        # ---- thrust vector → attitude (PX4 bodyzToAttitude)
        fx, fy = ax, ay
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        bz = (-fx / norm, -fy / norm, -fz / norm)  # body z (down) in NED
        yc = (-math.sin(self.yaw_sp), math.cos(self.yaw_sp), 0.0)
        bx = (yc[1] * bz[2] - yc[2] * bz[1], yc[2] * bz[0] - yc[0] * bz[2],
              yc[0] * bz[1] - yc[1] * bz[0])
        nx = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
        bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
        by = (bz[1] * bx[2] - bz[2] * bx[1], bz[2] * bx[0] - bz[0] * bx[2],
              bz[0] * bx[1] - bz[1] * bx[0])
        q_sp = quat_from_matrix(((bx[0], by[0], bz[0]), (bx[1], by[1], bz[1]),
                                 (bx[2], by[2], bz[2])))
        # collective thrust along the *current* body z (PX4 projects the same way)
        r = quat_to_matrix(q)
        cur_bz = (r[0][2], r[1][2], r[2][2])
        proj = -(fx * cur_bz[0] + fy * cur_bz[1] + fz * cur_bz[2])
        thrust = self.mass_kg * max(proj, 0.1 * norm)

        status.pos_sp = sp.pos_ned_m
        status.vel_sp = (vx, vy, vz) if vel_loop else (vel[0], vel[1], vel[2])
        status.acc_sp = (ax, ay, az)
        status.yaw_sp = self.yaw_sp
        status.thrust_n = thrust
        return _AttitudeTarget(q=q_sp, thrust_n=thrust, yaw_rate_ff=yaw_rate_ff)


class AttitudeController:
    """PX4's quaternion attitude P with roll/pitch prioritised over yaw.

    Runs at the attitude-loop rate (default 250 Hz); returns body-rate setpoints.
    """

    def __init__(self, gains: GainsConfig, limits: LimitsConfig):
        self.kr, self.kp, self.ky = gains.att_roll_p, gains.att_pitch_p, gains.att_yaw_p
        # PX4 MC_YAW_WEIGHT: yaw error is blended in at this weight, and the yaw
        # gain divided by it so that small-error yaw response keeps MC_YAW_P.
        self.yaw_w = gains.att_yaw_weight
        self.ky = self.ky / self.yaw_w
        self.rp_max = math.radians(limits.max_roll_pitch_rate_deg_s)
        self.yaw_max = math.radians(limits.max_yaw_rate_deg_s)

    def update(self, q: Quat, target: _AttitudeTarget) -> Vec3:
        qw, qx, qy, qz = q
        dw, dx, dy, dz = target.q
        # current and desired body z axes in NED
        ez = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
        ezd = (2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy))
        # shortest rotation ez → ezd (in NED), applied to q: reduced attitude
        cw = 1.0 + ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
        cx = ez[1] * ezd[2] - ez[2] * ezd[1]
        cy = ez[2] * ezd[0] - ez[0] * ezd[2]
        cz = ez[0] * ezd[1] - ez[1] * ezd[0]
        if cw < 1e-6:  # opposite axes: rotate about any axis orthogonal (x)
            cw, cx, cy, cz = 0.0, 1.0, 0.0, 0.0
        n = math.sqrt(cw * cw + cx * cx + cy * cy + cz * cz)
        cw, cx, cy, cz = cw / n, cx / n, cy / n, cz / n
        # qd_red = c * q
        rw = cw * qw - cx * qx - cy * qy - cz * qz
        rx = cw * qx + cx * qw + cy * qz - cz * qy
        ry = cw * qy - cx * qz + cy * qw + cz * qx
        rz = cw * qz + cx * qy - cy * qx + cz * qw
        # q_mix = qd_red^-1 * qd : pure yaw (about body z) difference
        mw = rw * dw + rx * dx + ry * dy + rz * dz
        mz = rw * dz - rx * dy + ry * dx - rz * dw
        if mw < 0.0:
            mw, mz = -mw, -mz
        mw = min(max(mw, -1.0), 1.0)
        mz = min(max(mz, -1.0), 1.0)
        yw = self.yaw_w
        aw = math.cos(yw * math.acos(mw))
        az = math.sin(yw * math.asin(mz))
        # qd = qd_red * q_mix(aw, 0, 0, az)
        fw = rw * aw - rz * az
        fx = rx * aw + ry * az
        fy = ry * aw - rx * az
        fz = rz * aw + rw * az
        # error quaternion qe = q^-1 * qd
        ew = qw * fw + qx * fx + qy * fy + qz * fz
        ex = qw * fx - qx * fw - qy * fz + qz * fy
        ey = qw * fy + qx * fz - qy * fw - qz * fx
        ez_ = qw * fz - qx * fy + qy * fx - qz * fw
        s = 2.0 if ew >= 0.0 else -2.0
        p = s * ex * self.kr
        qr = s * ey * self.kp
        r = s * ez_ * self.ky
        # yaw-rate feed-forward, world z expressed in body
        if target.yaw_rate_ff != 0.0:
            ff = target.yaw_rate_ff
            # third row of R^T: NED z in body = (R[2][0], R[2][1], R[2][2])
            p += ff * 2 * (qx * qz - qw * qy)
            qr += ff * 2 * (qy * qz + qw * qx)
            r += ff * (1 - 2 * (qx * qx + qy * qy))
        rp = self.rp_max
        return (min(max(p, -rp), rp), min(max(qr, -rp), rp),
                min(max(r, -self.yaw_max), self.yaw_max))


class RateController:
    """Body-rate PID → torques (N·m), D on measurement, anti-windup from the mixer.

    Runs every physics step.
    """

    __slots__ = ("kp", "ki", "kd", "kpy", "kiy", "jx", "jy", "jz", "ix", "iy", "iz",
                 "prev_p", "prev_q", "dt", "dfx", "dfy", "_a")

    def __init__(self, gains: GainsConfig, dt: float):
        self.kp, self.ki, self.kd = gains.rate_rp_p, gains.rate_rp_i, gains.rate_rp_d
        self.kpy, self.kiy = gains.rate_yaw_p, gains.rate_yaw_i
        self.jx, self.jy, self.jz = INERTIA_KG_M2
        self.dt = dt
        # first-order low-pass on the D term, 40 Hz cut-off
        self._a = dt / (dt + 1.0 / (2.0 * math.pi * 40.0))
        self.reset()

    def reset(self) -> None:
        self.ix = self.iy = self.iz = 0.0
        self.prev_p = self.prev_q = 0.0
        self.dfx = self.dfy = 0.0

    def update(self, p: float, q: float, r: float, sp: Vec3, sat_rp: bool, sat_yaw: bool,
               integrate: bool) -> Vec3:
        dt = self.dt
        ex, ey, ez = sp[0] - p, sp[1] - q, sp[2] - r
        a = self._a
        self.dfx += a * ((p - self.prev_p) / dt - self.dfx)
        self.dfy += a * ((q - self.prev_q) / dt - self.dfy)
        self.prev_p = p
        self.prev_q = q
        if integrate:
            if not sat_rp:
                ix = self.ix + ex * dt
                iy = self.iy + ey * dt
                self.ix = 0.5 if ix > 0.5 else (-0.5 if ix < -0.5 else ix)
                self.iy = 0.5 if iy > 0.5 else (-0.5 if iy < -0.5 else iy)
            if not sat_yaw:
                iz = self.iz + ez * dt
                self.iz = 0.5 if iz > 0.5 else (-0.5 if iz < -0.5 else iz)
        kp, ki, kd = self.kp, self.ki, self.kd
        return (
            self.jx * (kp * ex + ki * self.ix - kd * self.dfx),
            self.jy * (kp * ey + ki * self.iy - kd * self.dfy),
            self.jz * (self.kpy * ez + self.kiy * self.iz),
        )
