"""``vantage bench soak``: the companion daemon in watch mode for a long flight.

:func:`run_soak` starts ``vantage companion`` (watch mode: no mission, a high
``--max-runs``) and ``vantage sim`` (a small world with one car, headless) as a
user starts them, with the faults of a long day in the field between them:

* a UDP relay on the MAVLink link that drops ``loss`` of the datagrams, both ways;
* a relay on the camera stream that the driver pauses for ``stall_s`` of sim
  time every ``stall_every_s`` (a camera stall: no frame reaches the companion);
* a ground station (pymavlink on the sim's GCS link) that arms, takes off, and
  again and again repositions the vehicle near the car and leaves it in Hold, so
  that the daemon triggers; it takes the vehicle back after every run (the
  daemon leaves it holding in OFFBOARD: a handover, an override to the daemon)
  and, every ``override_every_s``, in the middle of one (to Hold, to a
  reposition or to an orbit, in turn) — pilot overrides, all of them.

Every wait of the ground station is in the vehicle's sim time (``time_boot_ms``
of its messages) with a wall-clock guard, and says what it waited for. The
driver samples the daemon's RSS and thread count (``/proc/PID/status``) and at
the end reads what the daemon wrote (``events.jsonl``, its log, one JSON line
per run) to check that every stall and every override was seen and handled.

Sim time is compressed (``speed_factor``), wall time is not: growth that scales
with frames, messages or runs shows at the speed factor's pace; growth per wall
second (the run folder's 10 Hz trajectory sampler) shows 1 / speed_factor as much
as it would in a real day.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from vantage.bench.ground_station import BenchError, GroundStation
from vantage.bench.lossy_proxy import LossyProxy
from vantage.procs import COMPANION_PORTS

REPO = Path(__file__).resolve().parents[2]
CAR_NE = (25.0, 0.0)
#: one red car on grass and nothing else, a cheap scene to render at a high speed factor
WORLD = {
    "name": "soak", "extent_m": 80, "spawn_radius_m": 20,
    "ground": {"base": "grass", "texture_size": 512, "parking_lot": False},
    "sun": {"azimuth_deg": [200, 200], "elevation_deg": [45, 45]},
    "population": {k: 0 for k in ("cars", "persons", "trees", "hedges", "walls", "buildings",
                                  "distractors")},
    "objects": [{"kind": "car", "style": "saloon", "pos_ne_m": list(CAR_NE), "yaw_deg": 90.0,
                 "color": [0.8, 0.1, 0.1]}],
}
OVERRIDE_KINDS = ("hold", "reposition", "orbit")
HOLD_SPEED_M_S = 0.3  # the ground station calls a reposition done below this, within 1 m
FAILSAFE_TEXT = "offboard control lost"
GCS_STREAMS_HZ = {"LOCAL_POSITION_NED": 5.0, "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 0.0,
                  "GLOBAL_POSITION_INT": 0.0, "VFR_HUD": 0.0, "POSITION_TARGET_LOCAL_NED": 0.0,
                  "ORBIT_EXECUTION_STATUS": 0.0, "GPS_RAW_INT": 0.0, "SYS_STATUS": 0.0}


#: the daemon's first line: its MAVLink and video ports, bound before its models load
_COMPANION_PORTS = re.compile(COMPANION_PORTS, re.M)


def _read_status(pid: int) -> tuple[int, int] | None:
    """``(VmRSS kB, Threads)`` of process ``pid``; None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    rss = re.search(r"^VmRSS:\s+(\d+) kB", text, re.M)
    threads = re.search(r"^Threads:\s+(\d+)", text, re.M)
    if rss is None or threads is None:
        return None
    return int(rss.group(1)), int(threads.group(1))


def _cpu_s(pid: int | None = None) -> float:
    """CPU seconds (user + system) process ``pid`` (None: this one) has used."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of ``ys`` over ``xs`` (0 for fewer than two points)."""
    n = len(xs)
    if n < 2:
        return 0.0
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
    return 0.0 if sxx == 0 else sxy / sxx


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(nothing)"


class _Soak:
    def __init__(self, out: Path, sim_minutes: float, speed_factor: float, loss: float,
                 stall_every_s: float, stall_s: float, override_every_s: float,
                 camera_fps: float, detect_hz: float, threshold: float, models: Path,
                 warmup_s: float, rearm_m: float, seed: int, progress):
        self.out = out
        self.flight_s = sim_minutes * 60.0
        self.sf = speed_factor
        self.loss = loss
        self.stall_every_s, self.stall_s = stall_every_s, stall_s
        self.override_every_s = override_every_s
        self.camera_fps, self.detect_hz, self.threshold = camera_fps, detect_hz, threshold
        self.models = models
        self.warmup_s = warmup_s
        self.rearm_m = rearm_m
        self.rng = random.Random(seed)
        self.seed = seed
        self.progress = progress
        self.sim = self.comp = None
        self.link = self.video = self.gcs = None
        self.t0 = None  # sim s at take-off: the soak's clock starts there
        self.samples: list[tuple[float, float, int, int]] = []  # flight s, wall s, kB, threads
        self.stalls: list[list[float]] = []  # [start, end] sim s (end None while stalled)
        self.next_stall = None
        self.overrides: list[dict] = []
        self.fought: list[str] = []
        self.anchor = None  # the vehicle where the last run ended / the pilot took over
        self.results: list[dict] = []
        self._stdout_pos = 0
        self._stopped = False
        self.cpu0 = self.cpu1 = None
        self.flight_end_s = None
        self._last_sample = 0.0
        self._last_progress = 0.0
        self.wall0 = time.monotonic()
        self.flight_wall0 = None

    # ------------------------------------------------------------ processes

    def start(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        world = self.out / "world.yaml"
        world.write_text(yaml.safe_dump(WORLD))
        self.gcs = GroundStation(10.0 / max(self.sf, 1.0) + 1.0, self._tick)
        # the companion first, on ports the OS picks (it says which once bound, before
        # its models load: tens of seconds on a busy machine; then it waits 30 s for
        # a heartbeat); the relays send to those ports, the sim to the relays
        self.comp = subprocess.Popen(
            [sys.executable, "-m", "vantage.cli", "companion", "--connect",
             "udpin:127.0.0.1:0", "--video", "0", "--models", str(self.models),
             "--out", str(self.out / "run"), "--max-runs", "100000", "--trigger-frames", "3",
             "--detect-hz", str(self.detect_hz), "--threshold", str(self.threshold),
             "--rearm-m", str(self.rearm_m)],
            cwd=REPO, stdout=open(self.out / "companion.out", "w"),
            stderr=open(self.out / "companion.log", "w"), start_new_session=True, env=env)
        ports = []

        def said_ports() -> bool:
            m = _COMPANION_PORTS.search(self._read(self.out / "companion.out"))
            if m is not None:
                ports[:] = [int(m[1]), int(m[2])]
            return m is not None

        self._wait_wall(said_ports, 120.0, "the companion's ports")
        api, video = ports
        self.link = LossyProxy(api, loss=self.loss, seed=self.seed)
        self.video = LossyProxy(video)
        self._wait_wall(lambda: "vantage companion: detector" in
                        self._read(self.out / "companion.out"),
                        240.0, "the companion's start-up (loading its models)")
        self.sim = subprocess.Popen(
            [sys.executable, "-m", "vantage.cli", "sim", "--world", str(world),
             "--speed-factor", str(self.sf), "--camera-fps", str(self.camera_fps),
             "--api-port", "0", "--gcs-port", "0", "--api-target", str(self.link.sim_side_port),
             "--gcs-target", str(self.gcs.port), "--video-port", str(self.video.sim_side_port),
             "--headless"],
            cwd=REPO, stdout=open(self.out / "sim.log", "w"), stderr=subprocess.STDOUT,
            start_new_session=True, env=env)

    @staticmethod
    def _read(path: Path) -> str:
        try:
            return path.read_text(errors="replace")
        except OSError:
            return ""

    def _wait_wall(self, pred, wall_s: float, what: str) -> None:
        end = time.monotonic() + wall_s
        while not pred():
            self._check_alive()
            if time.monotonic() > end:
                raise BenchError(f"no {what} within {wall_s:g} s")
            time.sleep(0.2)

    def _check_alive(self) -> None:
        for name, proc, log in (("companion", self.comp, "companion.log"),
                                ("sim", self.sim, "sim.log")):
            if proc is not None and proc.poll() is not None:
                raise BenchError(f"{name} exited with status {proc.returncode}; its log ends:\n"
                                f"{_tail(self.out / log)}")

    def stop(self) -> int | None:
        """SIGTERM the companion (it leaves the vehicle in Hold), then the sim,
        SIGKILL for either after 20 s; the companion's exit status (None when it
        had to be killed). Each is stopped whatever happened to the other."""
        if self._stopped:
            return None
        self._stopped = True
        rc = None
        for proc in (self.comp, self.sim):
            if proc is None or proc.poll() is not None:
                continue
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(20)
                if proc is self.comp:
                    rc = proc.returncode
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(10)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass
            except ProcessLookupError:
                pass
        for relay in (self.link, self.video):
            if relay is not None:
                relay.close()
        if self.gcs is not None:
            self.gcs.close()
        return rc

    # ------------------------------------------------------------ every tick

    def flight_s_now(self) -> float:
        return 0.0 if self.t0 is None else self.gcs.sim_s - self.t0

    def _tick(self) -> None:
        now = time.monotonic()
        if now - self._last_sample >= 0.5:
            self._last_sample = now
            self._check_alive()
            st = _read_status(self.comp.pid)
            if st is not None and self.t0 is not None:
                self.samples.append((self.flight_s_now(), now - self.wall0, *st))
            self._read_results()
        if self.t0 is None:
            return
        t = self.flight_s_now()
        if self.stalls and self.stalls[-1][1] is None:
            if t >= self.stalls[-1][0] + self.stall_s:
                self.video.paused = False
                self.stalls[-1][1] = t
        elif t >= self.next_stall and t + self.stall_s + 5.0 <= self.flight_s:
            # (a stall the flight would cut short is not made: the daemon could not
            # tell it from a late frame)
            self.video.paused = True
            self.stalls.append([t, None])
            self.next_stall = t + self.stall_every_s
        if self.progress is not None and now - self._last_progress >= 15.0:
            self._last_progress = now
            rss = self.samples[-1][2] / 1024 if self.samples else float("nan")
            self.progress(f"soak: {t / 60:.1f}/{self.flight_s / 60:g} sim min, "
                          f"{len(self.results)} runs, {len(self.overrides)} overrides, "
                          f"{len(self.stalls)} stalls, daemon RSS {rss:.0f} MB")

    def _read_results(self) -> None:
        """The run summaries the daemon printed since the last look."""
        path = self.out / "companion.out"
        try:
            with open(path, errors="replace") as f:
                f.seek(self._stdout_pos)
                chunk = f.read()
        except OSError:
            return
        whole = chunk[:chunk.rfind("\n") + 1]
        self._stdout_pos += len(whole.encode())
        for line in whole.splitlines():
            if line.startswith("{") and '"outcome"' in line:
                self.results.append(json.loads(line))

    # ------------------------------------------------------------ flying

    def fly(self) -> None:
        g = self.gcs
        g.wait(lambda: g.mode != "UNKNOWN" and g.pos is not None, 60.0, "vehicle heartbeat")
        if g.home is None:
            g.command(g.mavlink.MAV_CMD_REQUEST_MESSAGE,
                      g.mavlink.MAVLINK_MSG_ID_HOME_POSITION, what="HOME_POSITION request")
            g.wait(lambda: g.home is not None, 5.0, "HOME_POSITION")
        # the companion's setpoints are paced in wall time (25 Hz): PX4's 1 s
        # offboard-loss timeout is 25 of them at real time; at speed factor X the
        # same 25 take X s of sim time
        g.set_param("COM_OF_LOSS_T", min(60.0, max(1.0, float(self.sf))))
        # what this ground station reads, at 5 Hz: the rest of its link's streams
        # off (CPU the sim and this driver need at a high speed factor)
        for name, hz in GCS_STREAMS_HZ.items():
            g.command(g.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                      getattr(g.mavlink, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz if hz else -1,
                      what=f"{name} at {hz:g} Hz")
        self._take_off()
        self.t0 = g.sim_s
        self.flight_wall0 = time.monotonic()
        self.cpu0 = self._cpu()
        self.next_stall = min(60.0, self.stall_every_s)
        next_override = self.override_every_s / 2
        kind_i = 0
        angle = self.rng.uniform(0, 2 * math.pi)
        target = None  # where a mid-run reposition sent the vehicle
        while self.flight_s_now() < self.flight_s:
            if g.landed_state != "IN_AIR":
                self._take_off()
            if target is None:
                angle, target, yaw = self._next_viewpoint(angle)
                handover = g.mode == "OFFBOARD"  # the daemon holds it after its run
                t_sent = g.sim_s
                g.reposition(target, yaw)
                if handover:
                    self._override("handover", t_sent)
            self._arrive(target)
            target = None
            n_runs = len(self.results)
            if not g.wait(lambda: g.mode == "OFFBOARD", 60.0, "a run (OFFBOARD)", fail=False):
                continue  # the detector was sure, or did not see the car, from here
            if self.flight_s_now() >= next_override:
                next_override = self.flight_s_now() + self.override_every_s
                g.sleep(self.rng.uniform(3.0, 10.0), "flying in OFFBOARD before the override")
                if g.mode == "OFFBOARD":
                    kind = OVERRIDE_KINDS[kind_i % len(OVERRIDE_KINDS)]
                    kind_i += 1
                    t_sent = g.sim_s
                    if kind == "reposition":  # to the next place: the daemon may run there
                        angle, target, yaw = self._next_viewpoint(angle)
                        g.reposition(target, yaw)
                        self._override(kind, t_sent)
                    else:
                        if kind == "hold":
                            g.set_mode("HOLD")
                        else:
                            r = math.dist(g.pos[:2], CAR_NE)
                            g.orbit(CAR_NE, max(5.0, min(r, 25.0)), 2.0)
                        self._override(kind, t_sent)
                        self._hands_off(kind, t_sent)
                    continue
            g.wait(lambda n=n_runs: len(self.results) > n or g.mode != "OFFBOARD", 300.0,
                   "the end of the run (the daemon's summary line)")
            self.anchor = g.pos

    def _take_off(self) -> None:
        g = self.gcs
        g.wait(lambda: g.landed_state == "ON_GROUND", 30.0, "landed state ON_GROUND")
        g.command(g.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
        g.command(g.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                  g.home.alt_m + 8.0, what="take-off to 8 m")
        g.wait(lambda: g.mode == "HOLD" and g.landed_state == "IN_AIR" and g.pos is not None
               and -g.pos[2] > 7.0, 60.0, "Hold at 8 m after the take-off")

    def _next_viewpoint(self, angle: float):
        """A point 12-20 m from the car, 6-10 m up, facing it, 2 × rearm_m or more
        from the vehicle and from where the last run ended or the pilot took over
        (the daemon triggers once per place)."""
        away = [p for p in (self.gcs.pos, self.anchor) if p is not None]
        for _ in range(100):
            a = angle + self.rng.uniform(math.radians(60), math.radians(150))
            r = self.rng.uniform(12.0, 20.0)
            n, e = CAR_NE[0] + r * math.cos(a), CAR_NE[1] + r * math.sin(a)
            target = (n, e, -self.rng.uniform(6.0, 10.0))
            if all(math.dist(target, p) >= 2 * self.rearm_m for p in away):
                break
        yaw = math.atan2(CAR_NE[1] - e, CAR_NE[0] - n)
        return a, target, yaw

    def _arrive(self, target) -> None:
        g = self.gcs
        g.wait(lambda: g.mode == "OFFBOARD" or (
            g.pos is not None and math.dist(g.pos, target) < 1.0 and g.speed() < HOLD_SPEED_M_S),
            90.0, f"arrival at {tuple(round(v, 1) for v in target)}")
        if g.mode == "OFFBOARD":
            # the daemon took the vehicle before it held at the place it was sent to
            self.fought.append(f"OFFBOARD at {g.sim_s:.1f} s, before arriving at {target}")
            return
        # the camera on the car, as a pilot would point it (a run leaves it elsewhere)
        g.point_gimbal(-math.atan2(-target[2], math.dist(target[:2], CAR_NE)))

    def _override(self, kind: str, t_sent: float) -> None:
        """Record an override sent at ``t_sent`` once the vehicle shows it left OFFBOARD."""
        g = self.gcs
        g.wait(lambda: g.mode != "OFFBOARD", 10.0, f"the vehicle out of OFFBOARD ({kind})")
        self.anchor = g.pos
        self.overrides.append({"kind": kind, "sent_s": t_sent, "mode": g.mode})

    def _hands_off(self, kind: str, t_sent: float) -> None:
        """15 s of sim after an override to Hold or an orbit: the daemon stands by
        where the pilot took over; taking OFFBOARD now would fight the pilot."""
        g = self.gcs
        t_end = g.sim_s + 15.0
        g.wait(lambda: g.mode == "OFFBOARD" or g.sim_s >= t_end, 20.0,
               "15 s of sim after the override")
        if g.mode == "OFFBOARD":
            self.fought.append(f"OFFBOARD at {g.sim_s:.1f} s, {g.sim_s - t_sent:.1f} s after "
                               f"the {kind} override")

    def _cpu(self) -> dict[str, float]:
        return {"sim": _cpu_s(self.sim.pid), "companion": _cpu_s(self.comp.pid),
                "driver": _cpu_s()}

    def finish_flight(self) -> None:
        """End a stall under way; let the last summaries and events be written."""
        self.cpu1 = self._cpu()
        self.flight_end_s = self.flight_s_now()
        if self.stalls and self.stalls[-1][1] is None:
            self.video.paused = False
            self.stalls[-1][1] = self.flight_s_now()
        self.gcs.sleep(2.0, "the last events to be written")
        self._read_results()

    # ------------------------------------------------------------ the report

    def report(self, alive: bool, exit_rc) -> dict:
        with open(self.out / "samples.csv", "w") as f:
            f.write("flight_s,wall_s,rss_kb,threads\n")
            for t, w, kb, n in self.samples:
                f.write(f"{t:.1f},{w:.1f},{kb},{n}\n")
        events = []
        for line in self._read(self.out / "run" / "events.jsonl").splitlines():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                pass
        log_text = self._read(self.out / "companion.log")
        t0 = self.t0 or 0.0
        # overrides: each one the ground station sent, and the one the daemon logged
        logged = [e["time_s"] for e in events
                  if e.get("kind") == "pilot_override" and "mode" in e]
        matched, free = 0, list(logged)
        for o in self.overrides:
            hit = next((x for x in free if o["sent_s"] - 1.0 <= x <= o["sent_s"] + 10.0), None)
            if hit is not None:
                free.remove(hit)
                matched += 1
        failsafes = sum(FAILSAFE_TEXT in text for _, text in self.gcs.texts)
        # stalls: each made one, and a camera_stall + camera_resumed the daemon logged
        # for it (stamps: the vehicle's clock, as the driver's)
        stall_ev = [(e["last_frame_s"] - t0, e.get("first_frame_s", 0) - t0, e["kind"])
                    for e in events if e.get("kind") in ("camera_stall", "camera_resumed")]
        starts = [s for s, _, k in stall_ev if k == "camera_stall"]
        ends = [(s, f) for s, f, k in stall_ev if k == "camera_resumed"]
        period = 1.0 / self.camera_fps
        handled = 0
        for s, e in self.stalls:
            # the driver's clock (the last stamp it heard) lags the sim's a little
            ok_start = any(s - 2 * period - 1.0 <= x <= s + 1.0 for x in starts)
            ok_end = any(s - 2 * period - 1.0 <= a <= s + 1.0 and e - 1.0 <= b <= e + 2 * period
                         + 1.0 for a, b in ends)
            handled += ok_start and ok_end
        after = [x for x in self.samples if x[0] >= self.warmup_s]
        flown = self.flight_s_now()
        rss = {}
        threads = {}
        if after:
            minute = [x[2] for x in after if x[0] < after[0][0] + 60.0]
            last = [x[2] for x in after if x[0] > after[-1][0] - 60.0]
            first_kb, last_kb = statistics.median(minute), statistics.median(last)
            rss = {"first_mb": round(first_kb / 1024, 1), "last_mb": round(last_kb / 1024, 1),
                   "max_mb": round(max(x[2] for x in after) / 1024, 1),
                   "growth_pct": round(100.0 * (last_kb - first_kb) / first_kb, 2),
                   "slope_mb_per_sim_h": round(_slope([x[0] for x in after],
                                                      [x[2] for x in after]) * 3600 / 1024, 1)}
            # the lowest count of the first and of the last 2 sim minutes: the threads
            # that stay (the setpoint streamer runs only while the daemon flies, and
            # libraries start threads that end within milliseconds)
            early = [x[3] for x in after if x[0] < after[0][0] + 120.0]
            late = [x[3] for x in after if x[0] > after[-1][0] - 120.0]
            threads = {"min": min(x[3] for x in after), "max": max(x[3] for x in after),
                       "first": min(early), "last": min(late)}
        flight_wall = time.monotonic() - self.flight_wall0 if self.flight_wall0 else 0.0
        outcomes: dict[str, int] = {}
        for r in self.results:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        kinds: dict[str, int] = {}
        for o in self.overrides:
            kinds[o["kind"]] = kinds.get(o["kind"], 0) + 1
        total = self.link.passed + self.link.dropped
        cpu = {}
        if self.cpu0 and self.cpu1 and self.flight_end_s:
            cpu = {k: round(60.0 * (self.cpu1[k] - self.cpu0[k]) / self.flight_end_s, 2)
                   for k in self.cpu0}
        return {
            "bench": "soak", "sim_minutes": round(flown / 60.0, 1),
            "wall_s": round(time.monotonic() - self.wall0, 1),
            "flight_wall_s": round(flight_wall, 1),
            "speed_factor": self.sf,
            "speed_factor_achieved": round(flown / flight_wall, 2) if flight_wall else None,
            "loss": self.loss, "loss_measured": round(self.link.dropped / total, 4)
            if total else None,
            "runs": len(self.results), "outcomes": outcomes,
            "run_failed_events": sum(e.get("kind") == "run_failed" for e in events),
            "overrides_sent": len(self.overrides), "overrides_by_kind": kinds,
            "overrides_logged": matched, "overrides_logged_unmatched": len(free),
            "override_log_lines": log_text.count("pilot override:"),
            "standing_by_events": sum(e.get("kind") == "standing_by" for e in events),
            "overrides_fought": self.fought, "failsafes": failsafes,
            "stalls_made": len(self.stalls), "stalls_logged": handled,
            "stall_events": len(starts), "stall_resumed_events": len(ends),
            "stall_log_lines": log_text.count("camera stall on udp"),
            "stall_s": self.stall_s, "stall_every_s": self.stall_every_s,
            "warmup_s": self.warmup_s, "samples": len(after), "rss": rss, "threads": threads,
            "daemon_alive": alive, "daemon_exit_status": exit_rc,
            "cpu_s_per_sim_min": cpu, "cpus": os.cpu_count(),
            "camera_fps": self.camera_fps, "detect_hz": self.detect_hz,
            "threshold": self.threshold, "out": str(self.out),
        }


def run_soak(sim_minutes: float = 30.0, speed_factor: float = 10.0, loss: float = 0.10,
             stall_every_s: float = 180.0, stall_s: float = 12.0,
             override_every_s: float = 150.0, camera_fps: float = 0.5, detect_hz: float = 0.5,
             threshold: float = 1.0, models: str | Path | None = None,
             out: str | Path | None = None,
             warmup_s: float = 300.0, rearm_m: float = 5.0, seed: int = 0,
             progress=None) -> dict:
    """Fly the soak (module docstring) and report it.

    ``sim_minutes`` of sim time from take-off at ``speed_factor``; ``loss`` of the
    MAVLink datagrams dropped; a camera stall of ``stall_s`` every
    ``stall_every_s`` (sim s, the first after 60 s); a mid-run override every
    ``override_every_s``; the camera at ``camera_fps`` and the daemon detecting at
    ``detect_hz`` (both per sim second: the sim's render and the detector are
    what limit the speed factor); ``threshold`` the daemon's ``p_thres`` (1.0:
    only a score of exactly 1 is sure, so nearly every Hold with the car in view
    is a run — the soak is of the daemon, not of the detector). RSS growth is measured from the
    first sim minute after ``warmup_s`` to the last. ``out``: keep the logs and
    run folder there (default: a temporary folder, removed)."""
    for name, v in (("sim_minutes", sim_minutes), ("speed_factor", speed_factor),
                    ("stall_every_s", stall_every_s), ("stall_s", stall_s),
                    ("override_every_s", override_every_s), ("camera_fps", camera_fps),
                    ("detect_hz", detect_hz)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0, got {v}")
    if not 0 <= loss < 1:
        raise ValueError(f"loss must be in [0, 1), got {loss}")
    if warmup_s + 120.0 > sim_minutes * 60:
        raise ValueError(f"{sim_minutes} sim minutes leave less than 2 after the warm-up "
                         f"of {warmup_s:g} s")
    models = Path(models) if models is not None else REPO / "models"
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="vantage-soak-")
        folder = Path(tmp.name)
    else:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
    soak = _Soak(folder, sim_minutes, speed_factor, loss, stall_every_s, stall_s,
                 override_every_s, camera_fps, detect_hz, threshold, models, warmup_s, rearm_m,
                 seed, progress)
    try:
        soak.start()
        soak.fly()
        soak.finish_flight()
        alive = soak.comp.poll() is None
        soak._tick()  # the last sample
        rc = soak.stop()
        report = soak.report(alive, rc)
        if tmp is not None:
            report["out"] = None  # removed below
        return report
    finally:
        soak.stop()
        if tmp is not None:
            tmp.cleanup()


def bench_soak(seconds: float | None = None) -> dict:
    """``vantage bench soak``: 120 sim minutes (``--seconds`` sets another length)."""
    minutes = 120.0 if seconds is None else seconds / 60.0
    return run_soak(sim_minutes=minutes, progress=lambda m: print(m, file=sys.stderr,
                                                                   flush=True))
