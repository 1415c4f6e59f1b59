"""Missions: the stored plan (MISSION_ITEM_INT fields) and AUTO.MISSION's executor.

Items keep MAVLink's own fields and frames, so a download returns exactly what
was uploaded; :class:`MissionRunner` converts each to local NED when it flies
it. Supported items (PX4 semantics): NAV_WAYPOINT (16: param1 hold s, param2
acceptance radius m), NAV_LOITER_TIME (19: param1 s), NAV_RETURN_TO_LAUNCH (20),
NAV_LAND (21), NAV_TAKEOFF (22), DO_CHANGE_SPEED (178: param2 m/s).
Frames: GLOBAL (0, 5: AMSL), GLOBAL_RELATIVE_ALT (3, 6: above home),
GLOBAL_TERRAIN_ALT (10, 11: above the flat ground at home, same as relative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightsim.autopilot.navigator import (
    Executor,
    Land,
    Leg,
    NavContext,
    ReturnToLaunch,
    Takeoff,
    leg_for,
)
from vantage_shared.frames import LocalFrame, Vec3

NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
SUPPORTED_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
                                NAV_TAKEOFF, DO_CHANGE_SPEED})
_POSITIONLESS = frozenset({NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED})
FRAMES_AMSL = frozenset({0, 5})
FRAMES_RELATIVE = frozenset({3, 6, 10, 11})
FRAMES_INT = frozenset({5, 6, 11})
MAV_FRAME_MISSION = 2


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT: ``x``/``y`` degE7 (int frames) or deg, ``z`` m."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int | float
    y: int | float
    z: float

    def lat_lon_deg(self) -> tuple[float, float] | None:
        """Latitude/longitude in degrees, or ``None`` if the item leaves them unset."""
        if self.frame in FRAMES_INT:
            if (self.x == 0 and self.y == 0) or self.x == 2**31 - 1:
                return None
            return self.x / 1e7, self.y / 1e7
        if not (math.isfinite(self.x) and math.isfinite(self.y)) or (self.x == 0 and self.y == 0):
            return None
        return float(self.x), float(self.y)


class MissionError(ValueError):
    """An item that cannot be flown; ``result`` is the MAV_MISSION_RESULT to answer."""

    def __init__(self, message: str, result: int):
        super().__init__(message)
        self.result = result


MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_INVALID_PARAM1 = 6
MAV_MISSION_INVALID_PARAM2 = 7
MAV_MISSION_INVALID_PARAM5_X = 11
MAV_MISSION_INVALID_PARAM7 = 13


def validate_item(item: MissionItem) -> None:
    """Raise :class:`MissionError` for an item PX4 would reject at upload."""
    if item.command not in SUPPORTED_COMMANDS:
        raise MissionError(f"mission item {item.seq}: command {item.command} unsupported",
                           MAV_MISSION_UNSUPPORTED)
    if item.command in _POSITIONLESS:
        if item.command == DO_CHANGE_SPEED and not (
                math.isfinite(item.param2) and 0 < item.param2 <= 20):
            raise MissionError(f"mission item {item.seq}: speed {item.param2} invalid",
                               MAV_MISSION_INVALID_PARAM2)
        return
    if item.frame not in FRAMES_AMSL | FRAMES_RELATIVE:
        raise MissionError(f"mission item {item.seq}: frame {item.frame} unsupported",
                           MAV_MISSION_UNSUPPORTED_FRAME)
    for name in ("param1", "param2"):
        v = getattr(item, name)
        if not math.isfinite(v) and not math.isnan(v):
            raise MissionError(f"mission item {item.seq}: {name} not finite",
                               MAV_MISSION_INVALID_PARAM1)
    if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) and item.param1 < 0:
        raise MissionError(f"mission item {item.seq}: negative hold time",
                           MAV_MISSION_INVALID_PARAM1)
    ll = item.lat_lon_deg()
    if ll is not None and not (-90 <= ll[0] <= 90 and -180 <= ll[1] <= 180):
        raise MissionError(f"mission item {item.seq}: latitude/longitude out of range",
                           MAV_MISSION_INVALID_PARAM5_X)
    if not math.isfinite(item.z) and item.command != NAV_LAND:
        raise MissionError(f"mission item {item.seq}: altitude not finite",
                           MAV_MISSION_INVALID_PARAM7)


class MissionRunner(Executor):
    """Flies ``items`` from ``current``; ``reached`` collects seqs as they complete.

    After the last item the vehicle holds where it is (mode stays AUTO.MISSION,
    as PX4 does) unless the mission ended with a landing.
    """

    def __init__(self, items: list[MissionItem], frame: LocalFrame, current: int = 0):
        self.items = items
        self.frame = frame
        self.current = current
        self.reached: list[int] = []
        self.finished = False
        self.cruise_m_s: float | None = None
        self._sub: Executor | None = None
        self._leg: Leg | None = None
        self._hold_until_us: int | None = None
        self._hold_pos: Vec3 | None = None
        self.landing = False

    def legs(self):
        return super().legs() + (self._sub.legs() if self._sub is not None else [])

    def set_current(self, seq: int) -> None:
        self.current = seq
        self.finished = False
        self._reset_item()

    def _reset_item(self) -> None:
        self._sub = None
        self._leg = None
        self._hold_until_us = None
        self.landing = False

    def _target(self, item: MissionItem, pos: Vec3) -> Vec3:
        ll = item.lat_lon_deg()
        home_alt = self.frame.alt_m
        if item.command == NAV_LAND or not math.isfinite(item.z):
            alt = None
        elif item.frame in FRAMES_AMSL:
            alt = item.z
        else:
            alt = home_alt + item.z
        if ll is None:
            n, e = pos[0], pos[1]
            d = pos[2] if alt is None else -(alt - home_alt)
            return (n, e, d)
        lat, lon = ll
        n, e, d = self.frame.to_ned(lat, lon, home_alt if alt is None else alt)
        return (n, e, pos[2] if alt is None else d)

    def _next(self, ctx: NavContext) -> None:
        self.reached.append(self.current)
        self.current += 1
        self._reset_item()
        if self.current >= len(self.items):
            self.finished = True
            self.current = len(self.items) - 1
            self._hold_pos = ctx.state.pos_ned_m

    def update(self, ctx: NavContext):
        p = ctx.state.pos_ned_m
        if self.finished:
            if ctx.landed:
                self.done = True
                return None
            if self._hold_pos is None:
                self._hold_pos = p
            return leg_for(ctx, self._hold_pos, self._hold_pos).advance(ctx.dt_s, p)
        item = self.items[self.current]
        cmd = item.command
        if cmd == DO_CHANGE_SPEED:
            self.cruise_m_s = item.param2
            self._next(ctx)
            return self.update(ctx)
        if cmd == NAV_RETURN_TO_LAUNCH or cmd == NAV_LAND or (cmd == NAV_TAKEOFF and ctx.landed
                                                               and self._sub is None):
            if self._sub is None:
                if cmd == NAV_RETURN_TO_LAUNCH:
                    self._sub = ReturnToLaunch()
                elif cmd == NAV_LAND:
                    t = self._target(item, p)
                    self._sub = Land((t[0], t[1]))
                else:
                    self._sub = Takeoff(-self._target(item, p)[2])
            self.landing = cmd != NAV_TAKEOFF
            sp = self._sub.update(ctx)
            if self._sub.done:
                self._next(ctx)
                if cmd != NAV_TAKEOFF:
                    self.finished = True  # landed: the mission is over
                    self.done = True
            return sp
        if self._sub is not None and not self._sub.done:  # take-off climbing
            sp = self._sub.update(ctx)
            if self._sub.done:
                self._next(ctx)
            return sp
        # waypoint, loiter-time, or take-off while already flying: go there, then wait
        target = self._target(item, p)
        if self._leg is None:
            self._leg = leg_for(ctx, p, target, self.cruise_m_s)
        sp = self._leg.advance(ctx.dt_s, p)
        if self._hold_until_us is None:
            acc = item.param2 if cmd == NAV_WAYPOINT and item.param2 > 0 else \
                ctx.params["NAV_ACC_RAD"]
            horiz = math.hypot(target[0] - p[0], target[1] - p[1])
            if (self._leg.finished and horiz <= acc
                    and abs(target[2] - p[2]) <= ctx.params["NAV_MC_ALT_RAD"]):
                hold_s = item.param1 if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) and \
                    math.isfinite(item.param1) else 0.0
                self._hold_until_us = ctx.time_us + int(hold_s * 1e6)
        if self._hold_until_us is not None and ctx.time_us >= self._hold_until_us:
            self._next(ctx)
        return sp
