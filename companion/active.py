"""Active perception over MAVLink: the paper's Phases 1-3 on a flying vehicle.

1. Detect on incoming frames; the target of interest is the best-scoring
   detection of ``label`` at first, then the detection nearest to where the
   tracked target projects into the frame. If its confidence reaches
   ``p_thres`` on any of ``initial_frames`` frames, nothing moves.
2. Otherwise localise the target (ray to its plane, size prior, smoothed) and
   ask the policy for a proposal ``(rotation_rad, translation_m)`` on the frame.
3. Fly the arc + radial path with offboard position setpoints, yaw (and
   gimbal) keeping the target centred; at a1…a4 and the end wait until there,
   settle, take a fresh frame, detect; keep the best view. Optionally repeat from
   where it ended until the threshold is met or a budget is spent.

The detector and the policy are parameters: anything with
``detect(image) -> [Detection]`` and ``propose(image) -> (rad, m)``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from companion.frame_input import PosedFrame, VideoInput
from companion.geometry import (
    SIZE_PRIOR_HEIGHT_M,
    Geofence,
    TargetTrack,
    Waypoint,
    localise,
    proposal_waypoints,
)
from companion.link import CompanionError
from companion.vehicle import PilotOverride, Vehicle, VehicleCrashed
from vantage_shared.camera_model import project

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ActiveConfig:
    label: str = "car"
    p_thres: float = 0.9
    initial_frames: int = 3
    n_intermediate: int = 4
    settle_s: float = 1.0
    arrive_tol_m: float = 0.7
    leg_timeout_s: float = 60.0
    frame_timeout_s: float = 5.0
    max_rounds: int = 1
    budget_m: float = math.inf
    budget_s: float = math.inf
    #: electrical energy the run may draw (BATTERY_STATUS.energy_consumed), J; an
    #: autopilot that does not report it leaves this budget unchecked (logged once)
    budget_j: float = math.inf
    point_gimbal: bool = True
    min_radius_m: float = 3.0
    #: a proposal whose path (arc + radial leg) is shorter than this is no move: the
    #: vehicle stays and the initial view stands (the static policy's every proposal)
    min_move_m: float = 0.5
    #: a detection is the tracked (or hinted) target when its box, grown by this
    #: margin, contains the target's projection
    track_margin_px: float = 10.0
    #: where the object of interest roughly is (NED, m; d of its centre), e.g. from a
    #: search or the mission: until it is localised, the target is a detection whose
    #: box contains the hint's projection, not the best-scoring one anywhere
    target_hint_ned_m: tuple[float, float, float] | None = None
    geofence: Geofence = field(default_factory=Geofence)

    def __post_init__(self):
        if not 0 < self.p_thres <= 1:
            raise ValueError(f"p_thres must be in (0, 1], got {self.p_thres}")
        if self.initial_frames < 1 or self.max_rounds < 1 or self.n_intermediate < 0:
            raise ValueError("initial_frames and max_rounds must be >= 1, n_intermediate >= 0")


@dataclass
class View:
    """One detection point: where, when, how confident."""

    name: str  # "initial", "a1".."a4", "end" (prefixed "r2/" etc. on later rounds)
    confidence: float
    box_xyxy: tuple[float, float, float, float] | None
    camera_pos_ned_m: tuple[float, float, float]
    vehicle_yaw_rad: float | None
    time_us: int
    frame_id: int
    image: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("image")
        return d


@dataclass
class ActiveResult:
    label: str
    outcome: str  # already_confident | improved | not_improved | target_not_seen | override | crash
    initial: View | None
    best: View | None
    views: list[View] = field(default_factory=list)
    proposals: list[tuple[float, float]] = field(default_factory=list)
    waypoints: list[Waypoint] = field(default_factory=list)
    target_ned_m: tuple[float, float, float] | None = None
    clipped: list[str] = field(default_factory=list)
    distance_m: float = 0.0
    sim_time_s: float = 0.0
    #: electrical energy the motors drew during the run (BATTERY_STATUS), J; None unknown
    energy_j: float | None = None
    message: str = ""

    @property
    def initial_confidence(self) -> float:
        return self.initial.confidence if self.initial else 0.0

    @property
    def final_confidence(self) -> float:
        return self.best.confidence if self.best else 0.0

    def summary(self) -> dict:
        return {"label": self.label, "outcome": self.outcome,
                "initial_confidence": round(self.initial_confidence, 4),
                "final_confidence": round(self.final_confidence, 4),
                "best_view": self.best.name if self.best else None,
                "best_pos_ned_m": [round(x, 2) for x in self.best.camera_pos_ned_m]
                if self.best else None,
                "target_ned_m": [round(x, 2) for x in self.target_ned_m]
                if self.target_ned_m else None,
                "proposals": [[round(r, 3), round(t, 2)] for r, t in self.proposals],
                "visited": [v.name for v in self.views],
                "distance_m": round(self.distance_m, 1), "sim_time_s": round(self.sim_time_s, 1),
                "energy_j": None if self.energy_j is None else round(self.energy_j, 1),
                "clipped": self.clipped, "message": self.message}


class ActivePerception:
    def __init__(self, vehicle: Vehicle, video: VideoInput, detector, policy,
                 config: ActiveConfig | None = None,
                 on_event: Callable[[str, dict], None] | None = None,
                 on_frame: Callable[[PosedFrame, list, float], None] | None = None):
        self.vehicle = vehicle
        self.video = video
        self.detector = detector
        self.policy = policy
        self.cfg = config or ActiveConfig()
        self.track = TargetTrack()
        self.on_event = on_event
        self.on_frame = on_frame  # (frame, detections, confidence) for each frame detected
        self.height_m = SIZE_PRIOR_HEIGHT_M.get(self.cfg.label, 1.5)
        self._last_pos = None
        self.distance_m = 0.0
        self._e0_j: float | None = None
        self._warned_energy = False

    # ------------------------------------------------------------ helpers

    def _event(self, kind: str, **data) -> None:
        log.info("%s %s", kind, data)
        if self.on_event is not None:
            self.on_event(kind, data)
        text = None
        if kind == "proposal":
            text = f"AP: propose rot {data['rotation_rad']:+.2f} trans {data['translation_m']:+.1f}"
        elif kind == "result":
            text = f"AP: {data['outcome']} {data['initial_confidence']:.2f}->" \
                   f"{data['final_confidence']:.2f}"
        elif kind == "clipped":
            text = f"AP: {data['waypoint']} clipped to geofence"
        if text is not None:
            self.vehicle.say(text)

    def _odometer(self) -> None:
        p = self.vehicle.tm.pos_ned_m
        if p is not None and self._last_pos is not None:
            self.distance_m += math.dist(p, self._last_pos)
        self._last_pos = p

    def select(self, pf: PosedFrame, dets) -> tuple[float, tuple | None]:
        """The target of interest in this frame: (confidence, box). A detection the
        (calibrated) detector scores 0 is no evidence and does not count: its box
        neither triggers an episode nor moves the track, as in teleport evaluation,
        where a spawn needs 0 < confidence."""
        cands = [d for d in dets if d.label == self.cfg.label and d.score > 0.0]
        if not cands:
            return 0.0, None
        est = self.track.estimate
        if est is None:
            est = self.cfg.target_hint_ned_m
        f = pf.frame
        if est is not None:
            # the target's centre projects inside its own box: other boxes are other things
            uv, depth = project(np.asarray([est]), f.pose, f.intrinsics)
            if depth[0] <= 0:
                return 0.0, None
            u, v = uv[0]
            m = self.cfg.track_margin_px
            near = [d for d in cands if d.box_xyxy[0] - m <= u <= d.box_xyxy[2] + m
                    and d.box_xyxy[1] - m <= v <= d.box_xyxy[3] + m]
            if not near:
                return 0.0, None
            best = max(near, key=lambda d: d.score)
            return float(best.score), tuple(best.box_xyxy)
        best = max(cands, key=lambda d: d.score)
        return float(best.score), tuple(best.box_xyxy)

    def observe(self, name: str, after_us: int) -> View:
        """Detect on the first frame stamped after ``after_us``; update the track."""
        pf = self.video.wait_frame(after_us, self.cfg.frame_timeout_s)
        dets = self.detector.detect(pf.frame.image)
        conf, box = self.select(pf, dets)
        if box is not None:
            fix = localise(box, pf.frame.pose, pf.frame.intrinsics, self.height_m)
            self.track.add(fix)
        if self.on_frame is not None:
            self.on_frame(pf, dets, conf)
        v = View(name, conf, box, tuple(pf.frame.pose.pos_ned_m), pf.vehicle_yaw_rad,
                 pf.time_us, pf.frame.frame_id, pf.frame.image)
        self._event("detect", view=name, confidence=round(conf, 4), box=box,
                    time_s=pf.time_us / 1e6, camera_pos_ned_m=[round(x, 2)
                                                               for x in v.camera_pos_ned_m])
        return v

    # ------------------------------------------------------------ the run

    def run(self) -> ActiveResult:
        cfg = self.cfg
        veh = self.vehicle
        t0_us = veh.tm.time_us
        e0 = self._e0_j = veh.tm.energy_consumed_j
        self._last_pos = veh.tm.pos_ned_m
        res = ActiveResult(cfg.label, "not_improved", None, None)
        try:
            self._run(res)
        except PilotOverride as err:
            res.outcome, res.message = "override", str(err)
            self._event("pilot_override", message=str(err))
        except VehicleCrashed as err:
            res.outcome, res.message = "crash", str(err)
            self._event("crash", message=str(err))
        res.distance_m = self.distance_m
        res.sim_time_s = (veh.tm.time_us - t0_us) / 1e6
        e1 = veh.tm.energy_consumed_j
        if e0 is not None and e1 is not None:
            res.energy_j = e1 - e0
        res.target_ned_m = self.track.estimate
        self._event("result", **res.summary())
        return res

    def _run(self, res: ActiveResult) -> None:
        cfg = self.cfg
        veh = self.vehicle
        t0_us = veh.tm.time_us
        # Phase 1
        initial = self._initial_views()
        first = max(initial, key=lambda v: v.confidence)
        res.initial = first
        res.best = first
        res.views.append(first)
        if first.confidence >= cfg.p_thres:
            res.outcome = "already_confident"
            return
        hint = cfg.target_hint_ned_m
        if self.track.estimate is None:
            if hint is None or first.box_xyxy is None:
                res.outcome = "target_not_seen"
                res.message = f"no consistent {cfg.label} detection to localise in " \
                              f"{cfg.initial_frames} frames"
                return
            # the box at the hint's projection does not fit the size prior (cut by the
            # frame's edge, occluded): the mission's position of the target stands in
            self._event("localised_by_hint", target_ned_m=list(hint), box=first.box_xyxy)
        current = first
        for rnd in range(1, cfg.max_rounds + 1):
            # Phase 2
            rot, trans = self.policy.propose(current.image)
            rot, trans = float(rot), float(trans)
            res.proposals.append((rot, trans))
            target = self.track.estimate or hint
            here = veh.tm.pos_ned_m
            wps = proposal_waypoints(target, here, rot, trans, altitude_d_m=here[2],
                                     n_intermediate=cfg.n_intermediate,
                                     min_radius_m=cfg.min_radius_m)
            self._event("proposal", round=rnd, rotation_rad=round(rot, 4),
                        translation_m=round(trans, 2),
                        target_ned_m=[round(x, 2) for x in target])
            path = [here, *(wp.pos_ned_m for wp in wps)]
            move_m = sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False))
            if move_m < cfg.min_move_m:
                res.message = f"round {rnd}: the proposal moves {move_m:.2f} m " \
                              f"(< {cfg.min_move_m} m): stayed"
                self._event("no_move", round=rnd, move_m=round(move_m, 3))
                break
            # Phase 3
            prefix = "" if rnd == 1 else f"r{rnd}/"
            for wp in wps:
                pos, why = cfg.geofence.clip(wp.pos_ned_m)
                if why:
                    text = f"{prefix}{wp.name} clipped to the geofence: " + "; ".join(why)
                    log.warning(text)
                    res.clipped.append(text)
                    self._event("clipped", waypoint=wp.name, reason=why)
                res.waypoints.append(Waypoint(prefix + wp.name, pos, wp.yaw_rad,
                                              wp.gimbal_pitch_rad, wp.angle_rad, wp.radius_m))
                self._fly(pos, target, wp)
                veh.sleep_sim(cfg.settle_s)
                self._odometer()
                view = self.observe(prefix + wp.name, veh.tm.time_us)
                res.views.append(view)
                if view.confidence > res.best.confidence:
                    res.best = view
                over = self._over_budget(t0_us)
                if over:
                    res.message = over
                    break
            current = res.views[-1]
            if res.best.confidence >= cfg.p_thres or res.message:
                break
        res.outcome = "improved" if res.best.confidence > res.initial.confidence \
            else "not_improved"

    def _initial_views(self) -> list[View]:
        views = []
        after = self.vehicle.tm.time_us
        for _ in range(self.cfg.initial_frames):
            v = self.observe("initial", after)
            after = v.time_us
            views.append(v)
            if v.confidence >= self.cfg.p_thres:
                break
        return views

    def _fly(self, pos, target, wp: Waypoint) -> None:
        veh = self.vehicle
        if self.cfg.point_gimbal:
            try:
                veh.set_gimbal_pitch(wp.gimbal_pitch_rad)
            except CompanionError as err:  # a camera without a gimbal manager: fly on
                log.warning("gimbal pitch not set: %s", err)
        veh.goto(pos, look_at_ned_m=target)
        self._event("goto", waypoint=wp.name, pos_ned_m=[round(x, 2) for x in pos])

        def arrived():
            self._odometer()
            v = math.sqrt(sum(x * x for x in veh.tm.vel_ned_m_s))
            return veh.distance_to(pos) <= self.cfg.arrive_tol_m and v < 0.5

        veh.wait_until(arrived, self.cfg.leg_timeout_s, f"arrival at {wp.name}")

    def _over_budget(self, t0_us: int) -> str:
        if self.distance_m > self.cfg.budget_m:
            return f"distance budget {self.cfg.budget_m} m spent"
        if (self.vehicle.tm.time_us - t0_us) / 1e6 > self.cfg.budget_s:
            return f"time budget {self.cfg.budget_s} s spent"
        if math.isfinite(self.cfg.budget_j):
            e = self.vehicle.tm.energy_consumed_j
            if e is None or self._e0_j is None:
                if not self._warned_energy:
                    log.warning("energy budget not checked: the autopilot reports no "
                                "BATTERY_STATUS.energy_consumed")
                    self._warned_energy = True
            elif e - self._e0_j > self.cfg.budget_j:
                return f"energy budget {self.cfg.budget_j:g} J spent"
        return ""
