"""Search: fly a pattern with the camera pitched down, detecting on every frame
that comes in, until the object of interest is seen; then localise it.

* :func:`lawnmower` / :func:`expanding_square`: the pattern's waypoints (local
  NED, m) over an area given by its centre and its north x east size.
* :class:`Search`: flies them with offboard setpoints (yaw along each leg),
  runs the detector on the newest frame whenever there is one, and stops when
  ``label`` scored >= ``min_score`` on ``confirm_frames`` frames in a row. Each
  such detection is localised (:func:`~companion.geometry.localise`, smoothed by
  a :class:`~companion.geometry.TargetTrack`); at the end the vehicle holds,
  facing the target with the gimbal on it, so a following perceive starts with
  the target in view.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.frame_input import VideoInput
from companion.geometry import SIZE_PRIOR_HEIGHT_M, TargetTrack, localise, look_angles
from companion.link import CompanionError
from companion.vehicle import Vehicle

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]


def lawnmower(centre_ne_m, size_m, spacing_m: float, d_m: float,
              start_ne_m=None) -> list[Vec3]:
    """Lanes running north-south, ``spacing_m`` apart (centred in the area),
    joined end to end; the variant whose first point is nearest ``start_ne_m``."""
    (cn, ce), (sn, se) = centre_ne_m, size_m
    if not (spacing_m > 0 and sn > 0 and se > 0):
        raise ValueError("spacing and size must be > 0")
    lanes = max(1, math.ceil(se / spacing_m - 1e-9))
    step = se / lanes
    es = [ce - se / 2 + step / 2 + k * step for k in range(lanes)]
    lo, hi = cn - sn / 2, cn + sn / 2
    best = None
    for east_first in (es, es[::-1]):
        for north_first in (True, False):
            pts, up = [], north_first
            for e in east_first:
                a, b = (lo, hi) if up else (hi, lo)
                pts += [(a, e, d_m), (b, e, d_m)]
                up = not up
            if start_ne_m is None:
                return pts
            dist = math.hypot(pts[0][0] - start_ne_m[0], pts[0][1] - start_ne_m[1])
            if best is None or dist < best[0]:
                best = (dist, pts)
    return best[1]


def expanding_square(centre_ne_m, size_m, spacing_m: float, d_m: float) -> list[Vec3]:
    """From the centre, legs north, east, south, west of 1, 1, 2, 2, 3, 3 ... x
    ``spacing_m``, each end clipped into the area; stops once legs have reached
    beyond the area both north-south and east-west."""
    (cn, ce), (sn, se) = centre_ne_m, size_m
    if not (spacing_m > 0 and sn > 0 and se > 0):
        raise ValueError("spacing and size must be > 0")
    dirs = ((1, 0), (0, 1), (-1, 0), (0, -1))
    n, e = cn, ce
    pts = [(n, e, d_m)]
    k = 0
    out_n = out_e = False
    while not (out_n and out_e):
        length = (k // 2 + 1) * spacing_m
        dn, de = dirs[k % 4]
        n, e = n + dn * length, e + de * length
        out_n |= abs(n - cn) >= sn / 2
        out_e |= abs(e - ce) >= se / 2
        n, e = min(max(n, cn - sn / 2), cn + sn / 2), min(max(e, ce - se / 2), ce + se / 2)
        if (n, e, d_m) != pts[-1]:
            pts.append((n, e, d_m))
        k += 1
    return pts


def _r2(p):
    return None if p is None else [round(x, 2) for x in p]


PATTERNS = {"lawnmower": lawnmower, "expanding_square": expanding_square}


@dataclass(frozen=True)
class SearchConfig:
    label: str = "car"
    min_score: float = 0.5
    confirm_frames: int = 2
    waypoints: tuple[Vec3, ...] = ()
    speed_m_s: float | None = None  # None: the streamer's
    gimbal_pitch_rad: float = math.radians(-50)
    timeout_s: float = 300.0
    arrive_tol_m: float = 1.5
    leg_timeout_s: float = 120.0
    face_target: bool = True

    def __post_init__(self):
        if not self.waypoints:
            raise ValueError("a search needs at least one waypoint")
        if not 0 < self.min_score <= 1 or self.confirm_frames < 1:
            raise ValueError("min_score must be in (0, 1], confirm_frames >= 1")


@dataclass
class SearchResult:
    label: str
    found: bool = False
    target_ned_m: Vec3 | None = None  # the target's centre (d at half its height)
    score: float = 0.0  # best score among the confirming detections
    frames_detected: int = 0
    found_at_ned_m: Vec3 | None = None  # where the vehicle was
    waypoints_done: int = 0
    waypoints: int = 0
    sim_time_s: float = 0.0
    distance_m: float = 0.0
    message: str = ""
    fixes: list[Vec3] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        return {"label": self.label, "found": self.found, "target_ned_m": _r2(self.target_ned_m),
                "score": round(self.score, 4), "frames_detected": self.frames_detected,
                "found_at_ned_m": _r2(self.found_at_ned_m),
                "waypoints_done": self.waypoints_done, "waypoints": self.waypoints,
                "sim_time_s": round(self.sim_time_s, 1), "distance_m": round(self.distance_m, 1),
                "message": self.message}


class Search:
    def __init__(self, vehicle: Vehicle, video: VideoInput, detector, config: SearchConfig,
                 on_event: Callable[[str, dict], None] | None = None,
                 on_frame: Callable | None = None):
        self.vehicle = vehicle
        self.video = video
        self.detector = detector
        self.cfg = config
        self.on_event = on_event
        self.on_frame = on_frame
        self.height_m = SIZE_PRIOR_HEIGHT_M.get(config.label, 1.5)
        self.track = TargetTrack()

    def _event(self, kind: str, **data) -> None:
        log.info("%s %s", kind, data)
        if self.on_event is not None:
            self.on_event(kind, data)

    def run(self) -> SearchResult:
        """Fly the pattern until found, exhausted or timed out. Pilot override and
        crash propagate (:class:`PilotOverride`, :class:`VehicleCrashed`)."""
        cfg, v = self.cfg, self.vehicle
        res = SearchResult(cfg.label, waypoints=len(cfg.waypoints))
        t0 = v.tm.time_us
        speed0 = v.streamer.max_speed_m_s
        if cfg.speed_m_s is not None:
            v.streamer.max_speed_m_s = cfg.speed_m_s
        self._event("search_start", label=cfg.label, waypoints=len(cfg.waypoints),
                    first=[round(x, 2) for x in cfg.waypoints[0]])
        v.say(f"SEARCH {cfg.label}: {len(cfg.waypoints)} waypoints")
        try:
            try:
                v.set_gimbal_pitch(cfg.gimbal_pitch_rad)
            except CompanionError as err:  # no gimbal manager: the fixed camera it is
                log.warning("gimbal pitch not set: %s", err)
            self._fly(res, t0)
        finally:
            v.streamer.max_speed_m_s = speed0
            res.sim_time_s = (v.tm.time_us - t0) / 1e6
        if res.found:
            if cfg.face_target and res.target_ned_m is not None:
                self._face(res.target_ned_m)
            t = res.target_ned_m
            self._event("search_found", **res.summary())
            v.say(f"SEARCH: {cfg.label} found" + ("" if t is None else
                  f" N{t[0]:.1f} E{t[1]:.1f}"))
        else:
            self._event("search_not_found", **res.summary())
            v.say(f"SEARCH: {cfg.label} not found")
        return res

    def _fly(self, res: SearchResult, t0: int) -> None:
        cfg, v = self.cfg, self.vehicle
        state = {"last_us": -1, "run": 0, "best": 0.0, "pos": v.tm.pos_ned_m}

        def odometer():
            p = v.tm.pos_ned_m
            if p is not None and state["pos"] is not None:
                res.distance_m += math.dist(p, state["pos"])
            state["pos"] = p

        def look() -> bool:
            """Detect on the newest frame (if new); True once confirmed."""
            odometer()
            pf = self.video.latest
            if pf is None or pf.time_us <= state["last_us"]:
                return False
            state["last_us"] = pf.time_us
            dets = self.detector.detect(pf.frame.image)
            cands = [d for d in dets if d.label == cfg.label and d.score >= cfg.min_score]
            best = max(cands, key=lambda d: d.score) if cands else None
            if self.on_frame is not None:
                self.on_frame(pf, dets, float(best.score) if best else 0.0)
            if best is None:
                state["run"], state["best"] = 0, 0.0
                return False
            res.frames_detected += 1
            state["run"] += 1
            state["best"] = max(state["best"], float(best.score))
            fix = localise(best.box_xyxy, pf.frame.pose, pf.frame.intrinsics, self.height_m)
            if fix is not None:
                res.fixes.append(fix.pos_ned_m)
                self.track.add(fix)
            self._event("search_detect", score=round(float(best.score), 4),
                        box=[round(x, 1) for x in best.box_xyxy], run=state["run"],
                        target_ned_m=None if fix is None else
                        [round(x, 2) for x in fix.pos_ned_m], time_s=pf.time_us / 1e6)
            if state["run"] < cfg.confirm_frames:
                return False
            res.found = True
            res.score = state["best"]
            res.found_at_ned_m = tuple(pf.frame.pose.pos_ned_m)
            est = self.track.estimate
            if est is None and res.fixes:  # only size-inconsistent fixes: the latest
                est = res.fixes[-1]
                res.message = "localised from a size-inconsistent fix"
            res.target_ned_m = est
            if est is None:
                res.message = "seen but not localised (box above the horizon)"
            return True

        def timed_out() -> bool:
            return (v.tm.time_us - t0) / 1e6 > cfg.timeout_s

        prev = v.tm.pos_ned_m
        for i, wp in enumerate(cfg.waypoints):
            dn, de = wp[0] - prev[0], wp[1] - prev[1]
            yaw = math.atan2(de, dn) if math.hypot(dn, de) > 0.5 else v.tm.yaw_rad
            v.goto(wp, yaw_rad=yaw)
            self._event("search_leg", index=i, to=[round(x, 2) for x in wp])
            v.wait_until(lambda wp=wp: look() or timed_out()
                         or v.distance_to(wp) <= cfg.arrive_tol_m, cfg.leg_timeout_s,
                         f"search leg {i}")
            if res.found:
                here = v.tm.pos_ned_m
                v.goto(here, yaw_rad=v.tm.yaw_rad)  # stop where it was seen
                return
            if timed_out():
                res.message = f"not found within {cfg.timeout_s:g} s"
                return
            res.waypoints_done = i + 1
            prev = wp
        res.message = f"not found: pattern of {len(cfg.waypoints)} waypoints flown"

    def _face(self, target: Vec3) -> None:
        """Hold, yaw at the target and point the gimbal at it (down <= 0)."""
        v = self.vehicle
        here = v.tm.pos_ned_m
        yaw, pitch = look_angles(here, target)
        v.goto(here, yaw_rad=yaw)
        try:
            v.set_gimbal_pitch(min(0.0, max(-math.pi / 2, pitch)))
        except CompanionError as err:
            log.warning("gimbal pitch not set: %s", err)
        v.wait_until(lambda: abs(math.remainder(v.tm.yaw_rad - yaw, 2 * math.pi)) < 0.1, 15.0,
                     "facing the target")
