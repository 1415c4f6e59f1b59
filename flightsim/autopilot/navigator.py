"""Auto-mode executors: take-off, hold, land, return, orbit (PX4's navigator).

Each executor is a small strategy object the commander runs while its mode is
active: ``update(ctx) -> Setpoint | None`` once per control tick, and ``done``
once its job is finished (take-off at altitude, landed). They never touch the
vehicle directly; the commander hands their setpoint to the controller.

All positions are local NED from home (m), speeds m/s, angles rad, times µs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightsim.autopilot.params import ParamTable
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import VehicleState
from vantage_shared.frames import Vec3, wrap_pi

ORBIT_MAX_CENTRIPETAL_M_S2 = 2.0  # PX4 FlightTaskOrbit _acceleration_max
ORBIT_MIN_RADIUS_M = 1.0  # PX4 FlightTaskOrbit _radius_min
ORBIT_MAX_SPEED_M_S = 10.0  # PX4 FlightTaskOrbit _velocity_max
ORBIT_DEFAULT_SPEED_M_S = 1.0
ARRIVED_M = 0.05


@dataclass(slots=True)
class NavContext:
    """What an executor sees each tick."""

    state: VehicleState
    params: ParamTable
    time_us: int
    dt_s: float
    landed: bool
    cruise_m_s: float | None = None  # DO_CHANGE_SPEED, until the next mode change


class Leg:
    """A straight line from ``start`` to ``end`` flown at a speed limit.

    A carrot runs along the line at ``speed`` (the largest speed whose
    horizontal and vertical parts stay within ``max_xy``/``max_z``), and the
    setpoint is the carrot plus its velocity as feed-forward, so the vehicle
    cruises at that speed instead of the position loop's maximum.
    """

    __slots__ = ("start", "end", "dir", "length", "speed", "s", "max_up", "max_dn")

    def __init__(self, start: Vec3, end: Vec3, max_xy: float, max_up: float, max_dn: float):
        self.start = start
        self.end = end
        self.max_up, self.max_dn = max_up, max_dn
        d = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
        self.length = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        if self.length < 1e-6:
            self.dir = (0.0, 0.0, 0.0)
        else:
            self.dir = (d[0] / self.length, d[1] / self.length, d[2] / self.length)
        self.set_max_xy(max_xy)
        self.s = 0.0

    def set_max_xy(self, max_xy: float) -> None:
        """Change the horizontal speed limit of the rest of the leg (DO_CHANGE_SPEED)."""
        if self.length < 1e-6:
            self.speed = 0.0
            return
        h = math.hypot(self.dir[0], self.dir[1])
        vz_max = self.max_dn if self.dir[2] > 0 else self.max_up
        self.speed = min(max_xy / h if h > 1e-9 else math.inf,
                         vz_max / abs(self.dir[2]) if abs(self.dir[2]) > 1e-9 else math.inf)

    @property
    def finished(self) -> bool:
        return self.s >= self.length

    def advance(self, dt_s: float, pos: Vec3) -> Setpoint:
        # do not run away from a vehicle that lags (wind, saturation): pause the carrot
        cx, cy, cz = self._at(self.s)
        lag = math.sqrt((cx - pos[0]) ** 2 + (cy - pos[1]) ** 2 + (cz - pos[2]) ** 2)
        if lag < 3.0 + self.speed:
            self.s = min(self.length, self.s + self.speed * dt_s)
        p = self._at(self.s)
        if self.finished:
            return Setpoint(pos_ned_m=p)
        v = self.speed
        return Setpoint(pos_ned_m=p, vel_ned_m_s=(self.dir[0] * v, self.dir[1] * v,
                                                  self.dir[2] * v))

    def _at(self, s: float) -> Vec3:
        a, d = self.start, self.dir
        return (a[0] + d[0] * s, a[1] + d[1] * s, a[2] + d[2] * s)


def cruise_speed(ctx: NavContext, speed_xy: float | None = None) -> float:
    """The horizontal speed of auto legs: an explicit one, else DO_CHANGE_SPEED's,
    else MPC_XY_CRUISE; never above MPC_XY_VEL_MAX."""
    prm = ctx.params
    xy = speed_xy if speed_xy is not None else ctx.cruise_m_s
    if xy is None:
        xy = prm["MPC_XY_CRUISE"]
    return min(xy, prm["MPC_XY_VEL_MAX"])


def leg_for(ctx: NavContext, start: Vec3, end: Vec3, speed_xy: float | None = None) -> Leg:
    prm = ctx.params
    return Leg(start, end, cruise_speed(ctx, speed_xy), prm["MPC_Z_VEL_MAX_UP"],
               prm["MPC_Z_VEL_MAX_DN"])


def stopping_point(state: VehicleState, decel_m_s2: float = 4.0) -> Vec3:
    """Where the vehicle comes to rest braking at ``decel``: PX4 holds there."""
    p, v = state.pos_ned_m, state.vel_ned_m_s
    return (p[0] + v[0] * abs(v[0]) / (2 * decel_m_s2),
            p[1] + v[1] * abs(v[1]) / (2 * decel_m_s2),
            p[2] + v[2] * abs(v[2]) / (2 * decel_m_s2))


class Executor:
    done: bool = False

    def legs(self) -> list[Leg]:
        """The legs being flown now, for a speed change to reach them."""
        return [leg for leg in (getattr(self, "_leg", None), getattr(self, "_approach", None))
                if isinstance(leg, Leg)]

    def update(self, ctx: NavContext) -> Setpoint | None:  # pragma: no cover - interface
        raise NotImplementedError


class Hold(Executor):
    """Hold a position (AUTO.LOITER); optionally fly there first (DO_REPOSITION)."""

    def __init__(self, target_ned_m: Vec3 | None = None, yaw_rad: float | None = None,
                 speed_m_s: float | None = None):
        self.target = target_ned_m
        self.yaw_rad = yaw_rad
        self.speed = speed_m_s
        self._leg: Leg | None = None

    def update(self, ctx: NavContext) -> Setpoint | None:
        if ctx.landed and ctx.state.pos_ned_m[2] > -0.5 and self._leg is None:
            return None  # on the ground: idle, as PX4's Hold does when landed
        if self.target is None:
            self.target = stopping_point(ctx.state)
        if self._leg is None:
            self._leg = leg_for(ctx, ctx.state.pos_ned_m, self.target, self.speed)
        sp = self._leg.advance(ctx.dt_s, ctx.state.pos_ned_m)
        if self.yaw_rad is not None:
            sp = Setpoint(pos_ned_m=sp.pos_ned_m, vel_ned_m_s=sp.vel_ned_m_s, yaw_rad=self.yaw_rad)
        return sp


class Takeoff(Executor):
    """Climb vertically at MPC_TKO_SPEED to ``alt_m`` above home, then done."""

    def __init__(self, alt_above_home_m: float, yaw_rad: float | None = None):
        self.alt_m = alt_above_home_m
        self.yaw_rad = yaw_rad
        self._leg: Leg | None = None
        self.target: Vec3 | None = None

    def update(self, ctx: NavContext) -> Setpoint | None:
        p = ctx.state.pos_ned_m
        if self._leg is None:
            self.target = (p[0], p[1], -self.alt_m)
            v = ctx.params["MPC_TKO_SPEED"]
            self._leg = Leg(p, self.target, 1.0, v, v)
        sp = self._leg.advance(ctx.dt_s, p)
        alt_rad = ctx.params["NAV_MC_ALT_RAD"]
        if self._leg.finished and abs(p[2] - self.target[2]) < min(alt_rad, 0.3):
            self.done = True
        return Setpoint(pos_ned_m=sp.pos_ned_m, vel_ned_m_s=sp.vel_ned_m_s, yaw_rad=self.yaw_rad)


class Land(Executor):
    """Descend at MPC_Z_VEL_MAX_DN, then MPC_LAND_SPEED below MPC_LAND_ALT1; done when landed."""

    def __init__(self, target_ne_m: tuple[float, float] | None = None):
        self.target_ne = target_ne_m
        self._carrot_d: float | None = None
        self._approach: Leg | None = None

    def update(self, ctx: NavContext) -> Setpoint | None:
        s = ctx.state
        p = s.pos_ned_m
        if ctx.landed:
            self.done = True
            return None
        if self.target_ne is None:
            stop = stopping_point(s)
            self.target_ne = (stop[0], stop[1])
        n, e = self.target_ne
        if math.hypot(n - p[0], e - p[1]) > 1.0 and self._carrot_d is None:
            # first fly over the landing point at the current altitude
            if self._approach is None:
                self._approach = leg_for(ctx, p, (n, e, p[2]))
            if not self._approach.finished:
                return self._approach.advance(ctx.dt_s, p)
        return self._descend(ctx, p)

    def _descend(self, ctx: NavContext, p: Vec3) -> Setpoint:
        prm = ctx.params
        if self._carrot_d is None:
            self._carrot_d = p[2]
        agl = -p[2]
        v = prm["MPC_LAND_SPEED"] if agl < prm["MPC_LAND_ALT1"] else prm["MPC_Z_VEL_MAX_DN"]
        # the carrot goes 1 m into the ground so the vehicle keeps pressing down
        self._carrot_d = min(self._carrot_d + v * ctx.dt_s, 1.0)
        n, e = self.target_ne if self.target_ne is not None else (p[0], p[1])
        return Setpoint(pos_ned_m=(n, e, self._carrot_d), vel_ned_m_s=(0.0, 0.0, v))


class ReturnToLaunch(Executor):
    """Climb to RTL_RETURN_ALT (if lower), fly home at cruise speed, land."""

    def __init__(self):
        self._phase = "climb"
        self._leg: Leg | None = None
        self._land = Land((0.0, 0.0))

    @property
    def landing(self) -> bool:
        return self._phase == "land"

    def legs(self) -> list[Leg]:
        return super().legs() + self._land.legs()

    def update(self, ctx: NavContext) -> Setpoint | None:
        p = ctx.state.pos_ned_m
        if ctx.landed and self._leg is None:
            self.done = True
            return None
        if self._phase == "climb":
            alt = max(-p[2], ctx.params["RTL_RETURN_ALT"])
            if math.hypot(p[0], p[1]) < ctx.params["NAV_ACC_RAD"]:
                alt = -p[2]  # already over home: land straight away, as PX4 does
            if self._leg is None:
                self._leg = leg_for(ctx, p, (p[0], p[1], -alt))
            if not self._leg.finished:
                return self._leg.advance(ctx.dt_s, p)
            self._phase, self._leg = "return", None
        if self._phase == "return":
            if self._leg is None:
                self._leg = leg_for(ctx, p, (0.0, 0.0, p[2]))
            sp = self._leg.advance(ctx.dt_s, p)
            if not (self._leg.finished and math.hypot(p[0], p[1]) < 1.0):
                return sp
            self._phase = "land"
        sp = self._land.update(ctx)
        self.done = self._land.done
        return sp


@dataclass(frozen=True, slots=True)
class OrbitRequest:
    """A validated DO_ORBIT: centre NED (m), radius (m, > 0 clockwise seen from above),
    tangential speed (m/s, already capped), yaw behaviour (MAV_ORBIT_YAW_BEHAVIOUR)."""

    centre_ned_m: Vec3
    radius_m: float
    speed_m_s: float
    yaw_behaviour: int


def orbit_speed_limit(radius_m: float) -> float:
    """PX4 caps the orbit speed so the centripetal acceleration stays ≤ 2 m/s²."""
    return min(ORBIT_MAX_SPEED_M_S, math.sqrt(ORBIT_MAX_CENTRIPETAL_M_S2 * abs(radius_m)))


class Orbit(Executor):
    """Fly to the circle, then around it at constant speed (POSCTL sub-mode ORBIT)."""

    def __init__(self, req: OrbitRequest):
        self.req = req
        self._theta: float | None = None
        self._approach: Leg | None = None
        self._yaw0: float | None = None

    def retarget(self, req: OrbitRequest) -> None:
        """A new DO_ORBIT while orbiting: keep the phase, take the new circle."""
        self.req = req
        self._approach = None
        self._theta = None

    def update(self, ctx: NavContext) -> Setpoint:
        r = self.req
        p = ctx.state.pos_ned_m
        cn, ce, cd = r.centre_ned_m
        rad = abs(r.radius_m)
        if self._yaw0 is None:
            self._yaw0 = ctx.state.yaw_rad
        if self._theta is None:
            dn, de = p[0] - cn, p[1] - ce
            self._theta = math.atan2(de, dn) if math.hypot(dn, de) > 0.1 else 0.0
            entry = (cn + rad * math.cos(self._theta), ce + rad * math.sin(self._theta), cd)
            gap = math.dist(p, entry)
            self._approach = leg_for(ctx, p, entry) if gap > 1.0 else None
        if self._approach is not None and not self._approach.finished:
            return self._with_yaw(self._approach.advance(ctx.dt_s, p), p)
        self._approach = None
        sign = 1.0 if r.radius_m > 0 else -1.0  # +: clockwise from above = +theta in NED
        omega = sign * r.speed_m_s / rad
        self._theta = wrap_pi(self._theta + omega * ctx.dt_s)
        c, s = math.cos(self._theta), math.sin(self._theta)
        pos = (cn + rad * c, ce + rad * s, cd)
        v = r.speed_m_s * sign
        vel = (-v * s, v * c, 0.0)
        a = r.speed_m_s ** 2 / rad
        acc = (-a * c, -a * s, 0.0)
        return self._with_yaw(Setpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc), p)

    def _with_yaw(self, sp: Setpoint, p: Vec3) -> Setpoint:
        r = self.req
        cn, ce, _ = r.centre_ned_m
        yb = r.yaw_behaviour
        if yb in (0, 4):  # front to the centre (4: RC-controlled; no RC here)
            yaw = math.atan2(ce - p[1], cn - p[0]) if math.hypot(ce - p[1], cn - p[0]) > 0.3 \
                else None
        elif yb == 1:  # hold initial heading
            yaw = self._yaw0
        elif yb == 3 and self._theta is not None:  # front tangent to the circle
            yaw = wrap_pi(self._theta + (math.pi / 2 if r.radius_m > 0 else -math.pi / 2))
        else:  # 2: uncontrolled
            yaw = None
        return Setpoint(pos_ned_m=sp.pos_ned_m, vel_ned_m_s=sp.vel_ned_m_s,
                        acc_ned_m_s2=sp.acc_ned_m_s2, yaw_rad=yaw)
