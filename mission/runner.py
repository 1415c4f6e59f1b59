"""Fly a validated :class:`~mission.schema.Mission` through the companion.

Each step is one small handler in :data:`HANDLERS`; ``perceive`` runs the
companion's :class:`~companion.active.ActivePerception` with the detector and a
policy from ``policy_for(name)``; ``orbit`` hands the vehicle to the autopilot's
ORBIT mode (:func:`companion.orbit.fly_orbit`) and takes it back; ``search``
flies a pattern until the detector confirms the label
(:class:`companion.search.Search`) and keeps where it is, by label, for the next
``perceive`` without ``target_ne_m``. A pilot override or a crash ends the
mission (the companion stops commanding); any other error, and a search that
finds nothing with ``on_fail: abort``, puts the vehicle in Hold.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.active import ActiveConfig, ActivePerception, ActiveResult
from companion.frame_input import VideoInput
from companion.geometry import SIZE_PRIOR_HEIGHT_M, Geofence, ground_swath_m
from companion.link import CompanionError
from companion.orbit import OrbitResult, fly_orbit
from companion.search import PATTERNS, Search, SearchConfig, SearchResult
from companion.vehicle import PilotOverride, Vehicle, VehicleCrashed
from mission.schema import FC_FENCE_ACTIONS, Mission

log = logging.getLogger(__name__)


@dataclass
class MissionResult:
    name: str
    completed: bool = False
    steps_done: list[str] = field(default_factory=list)
    perceive: list[ActiveResult] = field(default_factory=list)
    orbits: list[OrbitResult] = field(default_factory=list)
    searches: list[SearchResult] = field(default_factory=list)
    error: str = ""
    landed: bool = False
    disarmed: bool = False

    def summary(self) -> dict:
        return {"mission": self.name, "completed": self.completed, "steps": self.steps_done,
                "error": self.error, "landed": self.landed, "disarmed": self.disarmed,
                "perceive": [r.summary() for r in self.perceive],
                "orbit": [r.summary() for r in self.orbits],
                "search": [r.summary() for r in self.searches]}


class SearchFailed(CompanionError):
    """A search with ``on_fail: abort`` did not find its label."""


@dataclass
class MissionContext:
    vehicle: Vehicle
    video: VideoInput
    detector: object
    policy_for: Callable[[str], object]
    mission: Mission
    result: MissionResult
    on_event: Callable[[str, dict], None] | None = None
    on_frame: Callable | None = None
    #: label -> the last position a search found it at (NED, m; d of its centre)
    found_ned_m: dict[str, tuple[float, float, float]] = field(default_factory=dict)


def _takeoff(ctx: MissionContext, s) -> None:
    ctx.vehicle.takeoff(s.altitude_m)


def _goto(ctx: MissionContext, s) -> None:
    yaw = None if s.yaw_deg is None else math.radians(s.yaw_deg)
    v = ctx.vehicle
    transit = ctx.mission.transit_alt_m
    here = v.tm.pos_ned_m
    if transit is not None and here is not None and \
            math.dist(here[:2], s.ned_m[:2]) > 2.0 and min(-here[2], -s.ned_m[2]) < transit:
        # climb where it is, cross at the transit altitude, descend at the goal
        if -here[2] < transit - s.tolerance_m:
            v.fly_to((here[0], here[1], -transit), tol_m=s.tolerance_m, timeout_s=s.timeout_s)
        v.fly_to((s.ned_m[0], s.ned_m[1], min(-transit, s.ned_m[2])), tol_m=s.tolerance_m,
                 timeout_s=s.timeout_s, yaw_rad=yaw)
    v.fly_to(s.ned_m, tol_m=s.tolerance_m, timeout_s=s.timeout_s, yaw_rad=yaw)


def _yaw(ctx: MissionContext, s) -> None:
    v = ctx.vehicle
    here = v.streamer.goal_ned_m or v.tm.pos_ned_m
    v.goto(here, yaw_rad=math.radians(s.deg))
    target = math.radians(s.deg)
    v.wait_until(lambda: abs(math.remainder(v.tm.yaw_rad - target, 2 * math.pi)) < 0.05, 15.0,
                 f"yaw {s.deg} deg")


def _gimbal(ctx: MissionContext, s) -> None:
    ctx.vehicle.set_gimbal_pitch(math.radians(s.pitch_deg))


def _hold(ctx: MissionContext, s) -> None:
    ctx.vehicle.sleep_sim(s.seconds)


def _perceive(ctx: MissionContext, s) -> None:
    g = ctx.mission.geofence
    cfg = ActiveConfig(label=s.label, p_thres=s.threshold, max_rounds=s.rounds,
                       budget_m=s.budget_m, budget_s=s.budget_s,
                       budget_j=s.budget_j, settle_s=s.settle_s,
                       initial_frames=s.initial_frames,
                       geofence=Geofence(g.radius_m, g.min_alt_m, g.max_alt_m),
                       target_hint_ned_m=ctx.found_ned_m.get(s.label) if s.target_ne_m is None
                       else (*s.target_ne_m, -SIZE_PRIOR_HEIGHT_M.get(s.label, 1.5) / 2))
    policy = ctx.policy_for(s.policy)
    if s.seed is not None and hasattr(policy, "reseed"):
        policy.reseed(s.seed)  # the random policy: this run's draws from its own seed
    ap = ActivePerception(ctx.vehicle, ctx.video, ctx.detector, policy, cfg,
                          on_event=ctx.on_event, on_frame=ctx.on_frame)
    res = ap.run()
    ctx.result.perceive.append(res)
    if res.outcome == "override":
        raise PilotOverride(res.message)
    if res.outcome == "crash":
        raise VehicleCrashed(res.message)


def _orbit(ctx: MissionContext, s) -> None:
    speed = s.speed_m_s or ctx.mission.speed_m_s
    v = ctx.vehicle
    if s.point_gimbal:
        alt = s.altitude_m if s.altitude_m is not None else -v.tm.pos_ned_m[2]
        v.set_gimbal_pitch(-math.atan2(alt, s.radius_m))  # at the centre's ground
    if s.timeout_s is not None:
        timeout = s.timeout_s
    else:
        on_circle = s.seconds if s.turns is None else 2 * math.pi * s.radius_m * s.turns / speed
        timeout = 2 * on_circle + 30.0
    res = fly_orbit(v, s.centre_ne_m, s.radius_m, speed, s.direction == "clockwise",
                    turns=s.turns, seconds=s.seconds, altitude_m=s.altitude_m,
                    timeout_s=timeout, on_event=ctx.on_event)
    ctx.result.orbits.append(res)


def _search(ctx: MissionContext, s) -> None:
    v = ctx.vehicle
    here = v.tm.pos_ned_m
    make = PATTERNS[s.pattern]
    extra = {"start_ne_m": here[:2]} if s.pattern == "lawnmower" and here else {}
    spacing = s.spacing_m
    if spacing is None:
        # lanes as far apart as the camera sees, less the overlap (the frames say
        # what the camera is: its intrinsics travel with every frame)
        intr = ctx.video.wait_frame(-1, 10.0).frame.intrinsics
        swath = ground_swath_m(s.altitude_m, math.radians(-s.gimbal_pitch_deg), intr)
        spacing = max(1.0, (1.0 - s.overlap) * swath)
        if ctx.on_event is not None:
            ctx.on_event("search_spacing", {"spacing_m": round(spacing, 2),
                                            "swath_m": round(swath, 2), "overlap": s.overlap})
    wps = make(s.centre_ne_m, s.size_m, spacing, -s.altitude_m, **extra)
    cfg = SearchConfig(label=s.label, min_score=s.min_score, confirm_frames=s.confirm_frames,
                       waypoints=tuple(wps), speed_m_s=s.speed_m_s,
                       gimbal_pitch_rad=math.radians(s.gimbal_pitch_deg), timeout_s=s.timeout_s)
    res = Search(v, ctx.video, ctx.detector, cfg, on_event=ctx.on_event,
                 on_frame=ctx.on_frame).run()
    ctx.result.searches.append(res)
    if res.found and res.target_ned_m is not None:
        ctx.found_ned_m[s.label] = res.target_ned_m
    elif s.on_fail == "abort":
        raise SearchFailed(f"search for {s.label!r} failed: {res.message or 'not localised'}")


def _land(ctx: MissionContext, s) -> None:
    ctx.vehicle.land(s.timeout_s)
    ctx.result.landed = True
    ctx.vehicle.wait_disarmed()
    ctx.result.disarmed = True


def _rtl(ctx: MissionContext, s) -> None:
    v = ctx.vehicle
    v._owns_offboard = False  # RTL is the autopilot's; not an override
    v.streamer.stop()
    v.link.command(20)  # MAV_CMD_NAV_RETURN_TO_LAUNCH
    v.wait_until(lambda: v.tm.landed_state == "ON_GROUND", s.timeout_s, "return and land")
    ctx.result.landed = True
    v.wait_disarmed()
    ctx.result.disarmed = True


HANDLERS: dict[str, Callable[[MissionContext, object], None]] = {
    "takeoff": _takeoff, "goto": _goto, "yaw": _yaw, "gimbal": _gimbal, "hold": _hold,
    "perceive": _perceive, "orbit": _orbit, "search": _search, "land": _land, "rtl": _rtl,
}


def autopilot_fence(mission: Mission) -> dict[str, float]:
    """The autopilot's fence parameters for ``mission`` (empty: ``fc_action: none``):
    the mission's cylinder about home, ``fc_margin_m`` wider and higher, so the
    companion's own clipping acts first and the autopilot's only if it fails."""
    g = mission.geofence
    if g.fc_action == "none":
        return {}
    return {"GF_MAX_HOR_DIST": g.radius_m + g.fc_margin_m,
            "GF_MAX_VER_DIST": g.max_alt_m + g.fc_margin_m,
            "GF_ACTION": float(FC_FENCE_ACTIONS[g.fc_action])}


def set_params(vehicle: Vehicle, params: dict[str, float], before: dict[str, float]) -> None:
    """Set each parameter (:meth:`companion.link.Link.param`), keeping in
    ``before`` the value each had as it goes, so the ones set before a failure
    can be put back too."""
    for name, value in params.items():
        old = vehicle.link.param(name)
        before.setdefault(name, old)
        vehicle.link.param(name, value)


def run_mission(mission: Mission, vehicle: Vehicle, video: VideoInput, detector,
                policy_for: Callable[[str], object],
                on_event: Callable[[str, dict], None] | None = None,
                on_frame: Callable | None = None) -> MissionResult:
    result = MissionResult(mission.name)
    vehicle.streamer.max_speed_m_s = mission.speed_m_s
    ctx = MissionContext(vehicle, video, detector, policy_for, mission, result, on_event,
                         on_frame)

    def event(kind, **data):
        log.info("mission %s: %s %s", mission.name, kind, data)
        if on_event is not None:
            on_event(kind, data)

    fence, before = autopilot_fence(mission), {}
    try:
        if fence:
            set_params(vehicle, fence, before)
            event("autopilot_fence", params=fence, before=before)
        for i, (kind, step) in enumerate(mission.steps):
            event("step", index=i, step=kind, args=step.model_dump())
            HANDLERS[kind](ctx, step)
            result.steps_done.append(kind)
        result.completed = True
    except (PilotOverride, VehicleCrashed) as err:
        result.error = f"{type(err).__name__}: {err}"
        event("mission_stopped", reason=result.error)
    except CompanionError as err:
        result.error = f"{type(err).__name__}: {err}"
        event("mission_failed", reason=result.error)
        vehicle.stop()  # leave it in Hold
    if before:
        _restore_params(vehicle, before, event)
    event("mission_end", **result.summary())
    return result


def _restore_params(vehicle: Vehicle, before: dict[str, float], event) -> None:
    """Put the autopilot's parameters back once the vehicle is disarmed; armed (a
    mission that failed or was taken over in the air) its fence stays up."""
    if vehicle.tm.armed:
        log.warning("mission ended armed: the autopilot's fence stays set (%s)",
                    ", ".join(before))
        event("autopilot_fence_kept", params=list(before), reason="armed")
        return
    try:
        set_params(vehicle, before, {})
    except CompanionError as err:
        log.warning("the autopilot's fence parameters were not put back: %s", err)
        event("autopilot_fence_kept", params=list(before), reason=str(err))
        return
    event("autopilot_fence_restored", params=before)
