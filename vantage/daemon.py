"""``vantage companion``: the onboard daemon.

::

    vantage companion --connect udpin:0.0.0.0:14540 --video 5600 --models models/ \\
        [--mission mission/examples/demo.yaml] [--label car] [--policy proposed] [--out DIR]

With ``--mission`` it flies that mission. Without, it watches: it detects on the
camera frames and, whenever the vehicle is holding in the air (Hold, hardly
moving) and the target's confidence has stayed below ``p_thres`` for
``--trigger-frames`` frames, it runs active perception once (Phases 1-3) and
leaves the vehicle holding (in OFFBOARD) at the end point, up to ``--max-runs``
runs. One run per place: after a run, and after a pilot override (the pilot
taking the vehicle back, during a run or after it), it triggers again only once
the vehicle holds at least ``--rearm-m`` from where that run ended or the pilot
took over. A run that fails (a command refused, no frame in time) is logged,
the vehicle is left in Hold, and the daemon watches on.

SIGTERM / SIGINT: stop streaming cleanly and leave the vehicle in Hold. Link loss
(no vehicle heartbeat for ``--link-loss-s``): logged, and the link is reopened
(for connection kinds that need it) until heartbeats return; the vehicle's own
failsafe keeps it safe meanwhile.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path

from companion.active import ActiveConfig, ActivePerception
from companion.frame_input import VideoInput
from companion.link import CompanionError, Link
from companion.record import RunRecorder
from companion.vehicle import Vehicle
from perception import POLICIES
from vantage_shared.mavlink_signing import load_signing_key

log = logging.getLogger(__name__)


class Session:
    """Link + vehicle mirror + video, started together, closed together."""

    def __init__(self, connect: str, video_port: int, signing_key: bytes | None = None,
                 max_speed_m_s: float = 4.0, link_loss_s: float = 3.0):
        self.link = Link(connect, signing_key=signing_key).start()
        self.vehicle = Vehicle(self.link, max_speed_m_s=max_speed_m_s)
        self.video = VideoInput(port=video_port, history=self.vehicle.history,
                                clock_us=lambda: self.vehicle.tm.time_us).start()
        self.link_loss_s = link_loss_s
        self.link_lost = False
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watchdog, name="companion-watchdog",
                                       daemon=True)
        self._watch.start()

    def _watchdog(self) -> None:
        last_reopen = 0.0
        while not self._stop.wait(0.5):
            age = self.link.heartbeat_age_s()
            if age is None:
                continue
            if age > self.link_loss_s:
                if not self.link_lost:
                    self.link_lost = True
                    log.warning("link lost: no vehicle heartbeat for %.1f s", age)
                # udpin keeps listening on its socket; other kinds are reopened
                if not self.link.url.startswith("udpin:") and time.monotonic() - last_reopen > 5:
                    last_reopen = time.monotonic()
                    self.link.reconnect()
            elif self.link_lost:
                self.link_lost = False
                log.warning("link back")

    def close(self) -> None:
        self._stop.set()
        try:
            self.vehicle.stop()
        finally:
            self.video.close()
            self.link.close()


def next_frame_after(time_us: int, detect_hz: float | None) -> int:
    """The ``after_us`` for :meth:`VideoInput.wait_frame` once the frame stamped
    ``time_us`` is detected: the next frame (every frame), or the first one
    stamped at least ``1 / detect_hz`` s of sim time later."""
    if detect_hz is None:
        return time_us
    if not (math.isfinite(detect_hz) and detect_hz > 0):
        raise ValueError(f"detect_hz must be > 0, got {detect_hz}")
    return time_us + max(0, round(1e6 / detect_hz) - 1)


#: the vehicle "holds" (may trigger a run) below this ground speed, m/s
HOLDING_SPEED_M_S = 0.5


def _holding(veh) -> bool:
    tm = veh.tm
    return tm.landed_state == "IN_AIR" and tm.mode == "HOLD" \
        and math.hypot(tm.vel_ned_m_s[0], tm.vel_ned_m_s[1]) < HOLDING_SPEED_M_S


def watch(session: Session, detector, policy, cfg: ActiveConfig, recorder: RunRecorder | None,
          stop: threading.Event, trigger_frames: int = 5, max_runs: int = 1,
          detect_hz: float | None = None, rearm_m: float = 5.0) -> list:
    """The daemon without a mission: trigger active perception on an unsure target.

    Detects on every camera frame, or at most ``detect_hz`` times a second of
    sim time (the frames between are skipped: a slower companion computer, or a
    CPU kept for other work); ``trigger_frames`` detections in a row, with the
    vehicle holding, must be unsure. After each run (whatever its outcome, a
    failed one included) and each pilot override it stands by until the vehicle
    holds ``rearm_m`` or more from where it was then. Returns the results of the
    runs that did not fail (the camera images of the last one's views only); a
    crash ends the watch."""
    if not (math.isfinite(rearm_m) and rearm_m >= 0):
        raise ValueError(f"rearm_m must be >= 0, got {rearm_m}")
    veh, video = session.vehicle, session.video
    next_frame_after(0, detect_hz)  # a bad rate fails here, before any frame
    event = recorder.event if recorder else (lambda kind, data: None)
    results = []
    runs = 0
    low = 0
    after = -1
    stand_by_at = None  # where the last run ended / the pilot took over; None: armed
    while not stop.is_set() and runs < max_runs:
        if veh.override is not None:
            # the pilot has the vehicle (the streamer stopped when the mode changed):
            # the companion yields until the pilot has moved it somewhere new
            stand_by_at = veh.override_pos_ned_m or veh.tm.pos_ned_m
            log.warning("standing by after the override (%s): watching again once the "
                        "vehicle holds %.1f m or more from here", veh.override, rearm_m)
            event("standing_by", {"reason": "override", "time_s": veh.tm.time_us / 1e6})
            veh.clear_override()
        try:
            pf = video.wait_frame(after, 1.0)
        except CompanionError:
            continue
        after = next_frame_after(pf.time_us, detect_hz)
        dets = detector.detect(pf.frame.image)
        conf = max((d.score for d in dets if d.label == cfg.label), default=None)
        holding = _holding(veh)
        if holding and stand_by_at is not None and veh.distance_to(stand_by_at) >= rearm_m:
            stand_by_at = None
            log.warning("vehicle holding somewhere new: watching again")
        armed = holding and stand_by_at is None
        low = low + 1 if (armed and conf is not None and conf < cfg.p_thres) else 0
        if low < trigger_frames:
            continue
        low = 0
        runs += 1
        log.warning("target %s unsure (%.2f < %.2f): active perception", cfg.label, conf,
                    cfg.p_thres)
        ap = ActivePerception(veh, video, detector, policy, cfg,
                              on_event=recorder.event if recorder else None,
                              on_frame=(lambda p, d, c: recorder.frame(p, d, c))
                              if recorder else None)
        try:
            res = ap.run()
        except CompanionError as err:
            log.warning("active perception failed: %s: %s; leaving the vehicle in Hold, "
                        "watching on", type(err).__name__, err)
            event("run_failed", {"error": f"{type(err).__name__}: {err}",
                                 "time_s": veh.tm.time_us / 1e6})
            print(json.dumps({"outcome": "failed", "message": str(err)}), flush=True)
            veh.stop()
            stand_by_at = veh.tm.pos_ned_m
            continue
        if results:  # only the last run's views are drawn at exit: a long watch
            for view in results[-1].views:  # keeps no camera image of the others
                view.image = None
        results.append(res)
        print(json.dumps(res.summary()), flush=True)
        if res.outcome == "crash":
            break
        stand_by_at = veh.tm.pos_ned_m
    return results


# ------------------------------------------------------------ CLI


def add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", default="udpin:0.0.0.0:14540",
                        help="pymavlink connection string (udpin:0.0.0.0:14540, tcp:HOST:PORT, "
                             "a .tlog; udpin:HOST:0: a port the OS picks, printed at start)")
    parser.add_argument("--video", type=int, default=5600,
                        help="UDP port of the camera stream (0: one the OS picks, printed at "
                             "start)")
    parser.add_argument("--models", default="models", help="folder with ssd_vgg.pt, nav_*.pt")
    parser.add_argument("--detector", default="ssd-vgg",
                        help="the detector: ssd-vgg (default: MODELS/ssd_vgg.pt), onnx (your "
                             "own model, through its adapter YAML), hog-person (OpenCV's)")
    parser.add_argument("--detector-file", default=None,
                        help="its file: an ssd-vgg checkpoint or an onnx adapter YAML (vantage "
                             "export detector writes one); hog-person takes none")
    parser.add_argument("--signing-key", type=Path, default=None,
                        help="MAVLink 2 signing key file (as vantage sim --signing-key)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run folder (default out/companion/<UTC time>)")
    parser.add_argument("--speed", type=float, default=4.0, help="offboard speed limit, m/s")
    parser.add_argument("--threads", type=int, default=default_threads(),
                        help="CPU threads for the detector and the navigation network "
                             f"(default: all cores but one, here {default_threads()}; more "
                             "threads than free cores make every inference far slower)")


def default_threads() -> int:
    """All cores but one, which the link, video and setpoint threads need."""
    return max(1, (os.cpu_count() or 2) - 1)


def setup(parser: argparse.ArgumentParser):
    add_common(parser)
    parser.add_argument("--mission", type=Path, default=None, help="fly this mission YAML")
    parser.add_argument("--label", default="car", help="class of the object of interest")
    parser.add_argument("--policy", default="proposed", choices=POLICIES,
                        help="where to fly next when unsure (default proposed: "
                             "MODELS/nav_proposed.pt)")
    parser.add_argument("--threshold", type=float, default=0.9, help="p_thres")
    parser.add_argument("--trigger-frames", type=int, default=5,
                        help="unsure detections in a row that start active perception")
    parser.add_argument("--detect-hz", type=float, default=None,
                        help="detect at most this often (sim time) while watching; "
                             "default: every camera frame")
    parser.add_argument("--max-runs", type=int, default=1,
                        help="without --mission: active-perception runs before it exits "
                             "(default 1)")
    parser.add_argument("--rearm-m", type=float, default=5.0,
                        help="without --mission: after a run or a pilot override, trigger "
                             "again only once the vehicle holds this far (m) from where it "
                             "was then (default 5)")
    return run_cli


def run_folder(out: Path | None, name: str) -> Path:
    if out is not None:
        return out
    return Path("out") / name / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def serve(args, mission=None) -> int:
    """Shared by ``vantage companion`` and ``vantage mission run``."""
    from companion.model_files import check_labels, detector_source, load_detector, load_policy
    from perception.navigation.policy_files import other_detector

    threads = getattr(args, "threads", None) or default_threads()
    if threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    # the link and the video port first, and which ports they are: with port 0 the OS
    # picks them, and whoever started this process reads them here and points the
    # vehicle at them while the models load
    session = Session(args.connect, args.video, key, max_speed_m_s=args.speed)
    udp = session.link.udp_port
    print(f"vantage companion: mavlink {args.connect}"
          f"{f' (udp port {udp})' if udp is not None else ''}, video udp {session.video.port}",
          flush=True)
    try:
        detector = load_detector(args.models, threads=threads,
                                 name=getattr(args, "detector", "ssd-vgg"),
                                 path=getattr(args, "detector_file", None))
        check_labels(detector, [getattr(args, "label", "car")] if mission is None else
                     [s.label for k, s in mission.steps if hasattr(s, "label")])
        policies: dict[str, object] = {}

        def policy_for(name: str):
            if name not in policies:
                policies[name] = load_policy(args.models, name)
            return policies[name]

        if mission is None:
            policy_for(args.policy)  # fail before flying if the model is missing
        else:
            for kind, step in mission.steps:
                if kind == "perceive":
                    policy_for(step.policy)
        source = detector_source(args.models, detector.name,
                                 getattr(args, "detector_file", None))
        for policy in policies.values():
            if (why := other_detector(policy, detector.name, source)) is not None:
                log.warning(why)
        folder = run_folder(args.out,
                            "companion" if mission is None else f"mission-{mission.name}")
        label = getattr(args, "label", "car") if mission is None else next(
            (s.label for k, s in mission.steps if k == "perceive"), "car")
        recorder = RunRecorder(folder, label)
    except BaseException:
        session.close()
        raise
    stop = threading.Event()
    session.vehicle.on_event = recorder.event
    session.video.on_event = recorder.event
    print(f"vantage companion: detector {detector.name}{f' ({source})' if source else ''}, "
          f"run folder {folder}", flush=True)

    def _term(signum, frame):
        stop.set()
        raise KeyboardInterrupt

    old = {s: signal.signal(s, _term) for s in (signal.SIGTERM, signal.SIGINT)}
    sampler_stop = threading.Event()

    def _sample():
        while not sampler_stop.wait(0.1):
            recorder.sample(session.vehicle.tm)

    sampler = threading.Thread(target=_sample, daemon=True)
    rc = 0
    results = []
    try:
        session.vehicle.wait_connected(30.0)
        # energy per run comes from BATTERY_STATUS (PX4 sends it at 0.5 Hz by default)
        session.vehicle.request_rate("BATTERY_STATUS", 5.0)
        sampler.start()
        if mission is not None:
            from mission.runner import run_mission

            mres = run_mission(mission, session.vehicle, session.video, detector, policy_for,
                               on_event=recorder.event,
                               on_frame=lambda p, d, c: recorder.frame(p, d, c))
            results = mres.perceive
            print(json.dumps(mres.summary()), flush=True)
            rc = 0 if mres.completed else 1
        else:
            cfg = ActiveConfig(label=args.label, p_thres=args.threshold)
            results = watch(session, detector, policy_for(args.policy), cfg, recorder, stop,
                            args.trigger_frames, args.max_runs, args.detect_hz,
                            args.rearm_m)
    except KeyboardInterrupt:
        log.warning("stopping: leaving the vehicle in Hold")
        print("vantage companion: stopping, vehicle left in Hold", flush=True)
        rc = 0
    finally:
        sampler_stop.set()
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
        if results:
            files = recorder.finish(results[-1])
            print(json.dumps({"files": files}), flush=True)
        else:
            recorder.close()
    return rc


def run_cli(args) -> int:
    from vantage_shared.errors import UserError

    hz = getattr(args, "detect_hz", None)
    if hz is not None and not (math.isfinite(hz) and hz > 0):
        raise UserError(f"--detect-hz must be > 0, got {hz}")
    if getattr(args, "trigger_frames", 1) < 1:
        raise UserError(f"--trigger-frames must be >= 1, got {args.trigger_frames}")
    rearm = getattr(args, "rearm_m", 0.0)
    if not (math.isfinite(rearm) and rearm >= 0):
        raise UserError(f"--rearm-m must be >= 0, got {rearm}")
    mission = None
    if args.mission is not None:
        from mission.schema import load_mission

        mission = load_mission(args.mission)
    try:
        return serve(args, mission)
    except CompanionError as err:
        raise UserError(str(err)) from None
