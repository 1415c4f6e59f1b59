"""The vehicle as the companion sees it: a telemetry mirror, an offboard
setpoint streamer, and the actions a mission needs (arm, take off, offboard,
hold, land), with every wait in the vehicle's *sim* time and a wall guard.

Pilot override: once the companion has put the vehicle in OFFBOARD, a mode
change it did not ask for (a ground station, an RC switch, a failsafe) stops
the streamer at once, is logged, and makes every later action raise
:class:`PilotOverride` — the companion yields and commands nothing more,
until its owner hands the vehicle back with :meth:`Vehicle.clear_override`
(the daemon, once the pilot has moved the vehicle somewhere new).
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.link import CommandDenied, CompanionError, Link, LinkTimeout, mavlink
from vantage_shared.px4_modes import landed_state_name, main_sub, mode_name
from vantage_shared.statustext import StatustextAssembler, statustext_chunks

log = logging.getLogger(__name__)

POS_YAW_MASK = 0b100111111000  # SET_POSITION_TARGET_LOCAL_NED: position + yaw
# a mode or arming change shows in the next HEARTBEAT (PX4 sends 1 Hz): 5 s holds four
# or five, so a link losing 20 % of its packets misses them all once in 600-3,000
# changes (with 3 s: once in 25-125)
HEARTBEAT_CONFIRM_S = 5.0
# start_offboard: a vehicle unheard this long (wall seconds) is not asked again
SILENT_AFTER_S = 3.0


class PilotOverride(CompanionError):
    """Someone else took the vehicle out of OFFBOARD; the companion has yielded."""


class VehicleCrashed(CompanionError):
    """The vehicle reported a collision (emergency state)."""


@dataclass
class Telemetry:
    """The mirror. NED local frame from home, SI units, sim time in µs."""

    time_us: int = 0
    pos_ned_m: tuple[float, float, float] | None = None
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    mode: str = "UNKNOWN"
    armed: bool = False
    system_status: int = 0
    landed_state: str = "UNDEFINED"
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_alt_amsl_m: float | None = None
    battery_remaining_pct: int | None = None
    battery_voltage_v: float | None = None
    #: BATTERY_STATUS.energy_consumed since boot (J); None until one arrives or if unknown
    energy_consumed_j: float | None = None
    texts: list[str] = field(default_factory=list)


class PoseHistory:
    """Vehicle position and yaw over sim time, interpolated at a frame's stamp."""

    def __init__(self, maxlen: int = 2000):
        self._t: deque[int] = deque(maxlen=maxlen)
        self._pos: deque[tuple[float, float, float]] = deque(maxlen=maxlen)
        self._yt: deque[int] = deque(maxlen=maxlen)
        self._yaw: deque[float] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add_position(self, time_us: int, pos) -> None:
        with self._lock:
            if self._t and time_us <= self._t[-1]:
                if time_us < self._t[-1] - 1_000_000:  # clock went back: the sim restarted
                    self._t.clear()
                    self._pos.clear()
                else:
                    return
            self._t.append(time_us)
            self._pos.append(tuple(pos))

    def add_yaw(self, time_us: int, yaw: float) -> None:
        with self._lock:
            if self._yt and time_us <= self._yt[-1]:
                if time_us < self._yt[-1] - 1_000_000:
                    self._yt.clear()
                    self._yaw.clear()
                else:
                    return
            self._yt.append(time_us)
            self._yaw.append(yaw)

    def at(self, time_us: int, max_gap_us: int = 200_000):
        """``(pos_ned_m, yaw_rad)`` at ``time_us``, linearly interpolated; None when
        no sample lies within ``max_gap_us`` of it."""
        with self._lock:
            pos = _interp(list(self._t), list(self._pos), time_us, max_gap_us)
            yaw = _interp(list(self._yt), [(y,) for y in self._yaw], time_us, max_gap_us,
                          angle=True)
        if pos is None or yaw is None:
            return None
        return pos, yaw[0]


def _interp(ts: list[int], vs: list[tuple], t: int, max_gap: int, angle: bool = False):
    if not ts:
        return None
    i = bisect.bisect_left(ts, t)
    if i < len(ts) and ts[i] == t:
        return vs[i]
    if i == 0 or i == len(ts):
        j = 0 if i == 0 else len(ts) - 1
        return vs[j] if abs(ts[j] - t) <= max_gap else None
    t0, t1 = ts[i - 1], ts[i]
    if t1 - t0 > 2 * max_gap:
        return None
    f = (t - t0) / (t1 - t0)
    out = []
    for a, b in zip(vs[i - 1], vs[i], strict=True):
        d = b - a
        if angle:
            d = (d + math.pi) % (2 * math.pi) - math.pi
        out.append(a + f * d)
    return tuple(out)


class SetpointStreamer:
    """Sends SET_POSITION_TARGET_LOCAL_NED at ``rate_hz`` (wall) in its own thread.

    The commanded point moves towards the goal at no more than
    ``max_speed_m_s`` of the vehicle's *sim* time (a carrot), so the vehicle
    flies at a controlled speed whatever the sim's speed factor. With a
    ``look_at_ned_m`` point, yaw keeps it ahead (centred in the camera).
    """

    def __init__(self, link: Link, telemetry: Telemetry, rate_hz: float = 25.0,
                 max_speed_m_s: float = 3.0):
        if not rate_hz >= 20:
            raise ValueError(f"offboard setpoints need >= 20 Hz, got {rate_hz}")
        self.link = link
        self.tm = telemetry
        self.rate_hz = rate_hz
        self.max_speed_m_s = max_speed_m_s
        self._lock = threading.Lock()
        self.goal_ned_m: tuple[float, float, float] | None = None
        self.carrot_ned_m: tuple[float, float, float] | None = None
        self.yaw_rad: float | None = None
        self.look_at_ned_m: tuple[float, float, float] | None = None
        self._last_time_us: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.last_sent_wall: float | None = None
        #: each set() is a new generation; ``sends`` holds (generation, wall time)
        #: of the recent setpoints, so a caller can tell when its set() went out
        self.generation = 0
        self.sends: deque[tuple[int, float]] = deque(maxlen=4096)

    def keep_sends(self, n: int) -> None:
        """Hold the last ``n`` sends in ``sends`` instead of 4096 (a bench that
        matches every decision of a long run to its setpoint sizes it to the run)."""
        self.sends = deque(self.sends, maxlen=int(n))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set(self, goal_ned_m, yaw_rad: float | None = None, look_at_ned_m=None) -> None:
        g = tuple(float(x) for x in goal_ned_m)
        if len(g) != 3 or not all(math.isfinite(x) for x in g):
            raise ValueError(f"goal must be 3 finite NED metres, got {goal_ned_m}")
        with self._lock:
            self.goal_ned_m = g
            if self.carrot_ned_m is None:
                self.carrot_ned_m = g
            self.yaw_rad = yaw_rad
            self.look_at_ned_m = None if look_at_ned_m is None else tuple(look_at_ned_m)
            self.generation += 1

    def start(self) -> None:
        if self.goal_ned_m is None:
            raise ValueError("set a goal before streaming")
        if self.running:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="companion-setpoints",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None

    def _step(self) -> tuple[tuple[float, float, float], float, int]:
        with self._lock:
            generation = self.generation
            goal, carrot = self.goal_ned_m, self.carrot_ned_m
            now = self.tm.time_us
            dt = 0.0 if self._last_time_us is None else max(0.0, (now - self._last_time_us) / 1e6)
            self._last_time_us = now
            d = [g - c for g, c in zip(goal, carrot, strict=True)]
            dist = math.sqrt(sum(x * x for x in d))
            step = self.max_speed_m_s * min(dt, 0.5)
            if dist <= step or dist == 0.0:
                carrot = goal
            else:
                carrot = tuple(c + x * step / dist for c, x in zip(carrot, d, strict=True))
            self.carrot_ned_m = carrot
            yaw = self.yaw_rad
            if self.look_at_ned_m is not None:
                here = self.tm.pos_ned_m or carrot
                dn, de = self.look_at_ned_m[0] - here[0], self.look_at_ned_m[1] - here[1]
                if math.hypot(dn, de) > 0.5:
                    yaw = math.atan2(de, dn)
            if yaw is None:
                yaw = self.tm.yaw_rad
            return carrot, yaw, generation

    def send_once(self) -> None:
        (n, e, d), yaw, generation = self._step()
        self.link.send("set_position_target_local_ned", self.tm.time_us // 1000 & 0xFFFFFFFF,
                       self.link.target_system, self.link.target_component,
                       mavlink.MAV_FRAME_LOCAL_NED, POS_YAW_MASK, n, e, d, 0, 0, 0, 0, 0, 0,
                       yaw, 0)
        self.sent += 1
        self.last_sent_wall = time.monotonic()
        self.sends.append((generation, self.last_sent_wall))

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.send_once()
            nxt += period
            wait = nxt - time.monotonic()
            if wait < -1.0:
                nxt = time.monotonic()
            self._stop.wait(max(0.0, wait))


class Vehicle:
    """Telemetry mirror + actions over one :class:`Link` (already started)."""

    def __init__(self, link: Link, max_speed_m_s: float = 3.0, wall_factor: float = 20.0):
        self.link = link
        self.tm = Telemetry()
        self.history = PoseHistory()
        self.streamer = SetpointStreamer(link, self.tm, max_speed_m_s=max_speed_m_s)
        #: wall-clock guard of a sim-time wait: sim seconds × wall_factor + 5 s
        self.wall_factor = wall_factor
        self._owns_offboard = False
        self._expected_modes: set[str] = set()
        self.override: str | None = None
        #: where the vehicle was (NED, m) when the override was seen
        self.override_pos_ned_m: tuple[float, float, float] | None = None
        self.crash: str | None = None
        self._crash_text_id = 0
        self._long_texts = StatustextAssembler()
        self._say_id = 0
        self.on_event: Callable[[str, dict], None] | None = None
        link.listeners.append(self._on_message)

    # ------------------------------------------------------------ mirror

    def _event(self, kind: str, **data) -> None:
        if self.on_event is not None:
            self.on_event(kind, data)

    def _on_message(self, m) -> None:
        t = m.get_type()
        tm = self.tm
        if m.get_srcSystem() != self.link.target_system:
            return
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            t_us = int(tb) * 1000
            if t_us >= tm.time_us or t_us < tm.time_us - 1_000_000:  # newer, or a restart
                tm.time_us = t_us
        if t == "LOCAL_POSITION_NED":
            tm.pos_ned_m = (m.x, m.y, m.z)
            tm.vel_ned_m_s = (m.vx, m.vy, m.vz)
            self.history.add_position(m.time_boot_ms * 1000, tm.pos_ned_m)
        elif t == "ATTITUDE":
            tm.roll_rad, tm.pitch_rad, tm.yaw_rad = m.roll, m.pitch, m.yaw
            self.history.add_yaw(m.time_boot_ms * 1000, m.yaw)
        elif t == "HEARTBEAT":
            if m.get_srcComponent() != self.link.target_component:
                return
            new = mode_name(m.custom_mode)
            tm.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            tm.system_status = m.system_status
            old, tm.mode = tm.mode, new
            if new != old:
                self._mode_changed(old, new)
            if m.system_status == mavlink.MAV_STATE_EMERGENCY and self.crash is None:
                self.streamer.stop()
                self.crash = "vehicle in emergency state"
                self._event("crash", reason=self.crash)
        elif t == "EXTENDED_SYS_STATE":
            tm.landed_state = landed_state_name(m.landed_state)
        elif t == "HOME_POSITION":
            tm.home_lat_deg, tm.home_lon_deg = m.latitude / 1e7, m.longitude / 1e7
            tm.home_alt_amsl_m = m.altitude / 1000.0
        elif t == "SYS_STATUS":
            tm.battery_remaining_pct = m.battery_remaining
            tm.battery_voltage_v = m.voltage_battery / 1000.0
        elif t == "BATTERY_STATUS":
            if m.energy_consumed >= 0:  # -1: the autopilot does not know
                tm.energy_consumed_j = m.energy_consumed * 100.0  # hJ
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            text_id = int(getattr(m, "id", 0) or 0)  # MAVLink 2: a chunk of a long text
            # a crash stops the streaming at its first chunk: the rest may be late or lost
            if "collision" in text.lower() and self.crash is None:
                self.streamer.stop()
                self.crash = text
                self._crash_text_id = text_id
                self._event("crash", reason=text)
            whole = self._long_texts.add(text_id, int(getattr(m, "chunk_seq", 0) or 0), text)
            if whole is None:
                return
            tm.texts.append(whole)
            del tm.texts[:-100]
            if text_id and text_id == self._crash_text_id and self.crash is not None:
                self.crash = whole  # the whole report: where it hit

    def _mode_changed(self, old: str, new: str) -> None:
        log.info("vehicle mode %s -> %s", old, new)
        if self._owns_offboard and old == "OFFBOARD" and new not in self._expected_modes:
            self._owns_offboard = False
            self.streamer.stop()  # first: once override is visible, nothing streams
            self.override = f"vehicle left OFFBOARD for {new}, not by the companion"
            self.override_pos_ned_m = self.tm.pos_ned_m
            log.warning("pilot override: %s; companion stopped commanding", self.override)
            self._event("pilot_override", mode=new, time_s=self.tm.time_us / 1e6)

    def clear_override(self) -> str | None:
        """Forget a pilot override, so that actions command the vehicle again; the
        caller decides when the pilot has handed it back. Returns what the override
        was (None if there was none)."""
        was, self.override = self.override, None
        if was is not None:
            log.info("override cleared: %s", was)
        return was

    # ------------------------------------------------------------ waits

    def check(self) -> None:
        """Raise if the companion must stop commanding (override, crash)."""
        if self.override is not None:
            raise PilotOverride(self.override)
        if self.crash is not None:
            raise VehicleCrashed(self.crash)

    def wait_until(self, predicate: Callable[[], bool], sim_timeout_s: float, what: str,
                   check: bool = True) -> None:
        """Wait ``sim_timeout_s`` of the vehicle's clock for ``predicate()``;
        raises :class:`LinkTimeout` (sim time out, or the wall guard)."""
        wall_end = time.monotonic() + sim_timeout_s * self.wall_factor + 5.0
        start_us = None
        while True:
            if check:
                self.check()
            if predicate():
                return
            now_us = self.tm.time_us
            if start_us is None and now_us > 0:
                start_us = now_us
            if start_us is not None and now_us - start_us > sim_timeout_s * 1e6:
                raise LinkTimeout(f"{what} (sim time)", sim_timeout_s)
            if time.monotonic() > wall_end:
                raise LinkTimeout(f"{what} (wall-clock guard)",
                                  sim_timeout_s * self.wall_factor + 5.0)
            with self.link._cond:
                self.link._cond.wait(0.05)

    def sleep_sim(self, seconds: float) -> None:
        t_end = self.tm.time_us + int(seconds * 1e6)
        self.wait_until(lambda: self.tm.time_us >= t_end, seconds + 1.0, f"{seconds} s of sim")

    def wait_connected(self, timeout_s: float = 10.0) -> None:
        self.link.wait_heartbeat(timeout_s)
        self.wait_until(lambda: self.tm.pos_ned_m is not None, 5.0, "LOCAL_POSITION_NED")

    def request_rate(self, message: str, hz: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``message`` (e.g. "BATTERY_STATUS"), as
        MAVSDK's ``set_rate_*`` do; False (logged) when the autopilot refuses or is silent."""
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message}")
        try:
            self.link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz,
                              retries=3)
        except CompanionError as err:
            log.warning("%s at %.1f Hz not set: %s", message, hz, err)
            return False
        return True

    # ------------------------------------------------------------ actions

    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT from the companion, for the ground station (a long text in
        MAVLink 2 chunks, :mod:`vantage_shared.statustext`)."""
        self._say_id = self._say_id % 65535 + 1
        for chunk, text_id, seq in statustext_chunks(text, self._say_id):
            self.link.send("statustext", severity, chunk, text_id, seq)

    def set_mode(self, name: str) -> None:
        main, sub = main_sub(name)
        self._expected_modes.add(name)
        try:
            self.link.command(mavlink.MAV_CMD_DO_SET_MODE,
                              mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                              done=lambda: self.tm.mode == name)
            self.wait_until(lambda: self.tm.mode == name, HEARTBEAT_CONFIRM_S, f"mode {name}",
                            check=False)
        finally:
            self._expected_modes.discard(name)

    def arm(self) -> None:
        self.check()
        self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, done=lambda: self.tm.armed)
        self.wait_until(lambda: self.tm.armed, HEARTBEAT_CONFIRM_S, "armed")

    def takeoff(self, altitude_m: float, timeout_s: float = 30.0) -> None:
        """Arm, take off to ``altitude_m`` above home, wait until within 0.5 m."""
        if not 1.0 <= altitude_m <= 120.0:
            raise ValueError(f"take-off altitude must be in [1, 120] m, got {altitude_m}")
        self.wait_until(lambda: self.tm.home_alt_amsl_m is not None, 5.0, "HOME_POSITION")
        if not self.tm.armed:
            self.arm()
        self.link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                          self.tm.home_alt_amsl_m + altitude_m,
                          done=lambda: self.tm.mode == "TAKEOFF"
                          or self.tm.landed_state in ("TAKEOFF", "IN_AIR"))
        self.wait_until(lambda: self.tm.pos_ned_m is not None
                        and -self.tm.pos_ned_m[2] >= altitude_m - 0.5, timeout_s,
                        f"take-off to {altitude_m} m")

    def start_offboard(self) -> None:
        """Stream a hold-here setpoint for 1.2 s of sim time, then ask for
        OFFBOARD (PX4 refuses it without a setpoint stream); refused, or
        accepted but never shown in a heartbeat, it streams 1 s more and asks
        again, three tries in all."""
        self.check()
        if self.tm.mode == "OFFBOARD" and self._owns_offboard and self.streamer.running:
            return
        p = self.tm.pos_ned_m
        if p is None:
            raise LinkTimeout("LOCAL_POSITION_NED", 0.0)
        self.streamer.carrot_ned_m = None
        self.streamer.set(p, self.tm.yaw_rad)
        self.streamer.start()
        self.sleep_sim(1.2)
        self._owns_offboard = True
        try:
            for attempt in range(3):
                try:
                    self.set_mode("OFFBOARD")
                    break
                except (CommandDenied, LinkTimeout) as err:
                    # PX4 refuses until it has seen 1 s of setpoints without a gap
                    # (lost packets, a stalled thread); on a lossy link the change
                    # can also be accepted and never seen: the heartbeats that
                    # showed it lost, or a gap in the stream sent the vehicle to
                    # Hold at once. Stream on and ask again, unless the vehicle
                    # has gone silent (then the error at once, as before).
                    age = self.link.heartbeat_age_s()
                    silent = isinstance(err, LinkTimeout) and (age is None or age > SILENT_AFTER_S)
                    if attempt == 2 or silent:
                        raise
                    log.warning("OFFBOARD not engaged (%s; mode %s); streaming 1 s more and "
                                "asking again", err, self.tm.mode)
                    self.sleep_sim(1.0)
        except CompanionError:
            self._owns_offboard = False
            self.streamer.stop()
            raise
        self._event("offboard")

    def goto(self, pos_ned_m, yaw_rad: float | None = None, look_at_ned_m=None) -> None:
        self.check()
        if not self._owns_offboard:
            self.start_offboard()
        self.streamer.set(pos_ned_m, yaw_rad, look_at_ned_m)

    def distance_to(self, pos_ned_m) -> float:
        p = self.tm.pos_ned_m
        if p is None:
            return math.inf
        return math.dist(p, pos_ned_m)

    def fly_to(self, pos_ned_m, tol_m: float = 0.5, timeout_s: float = 60.0,
               yaw_rad: float | None = None, look_at_ned_m=None) -> None:
        """Go to ``pos_ned_m`` (offboard) and wait until within ``tol_m`` and slow."""
        self.goto(pos_ned_m, yaw_rad, look_at_ned_m)

        def arrived():
            v = math.sqrt(sum(x * x for x in self.tm.vel_ned_m_s))
            return self.distance_to(pos_ned_m) <= tol_m and v < 0.5

        self.wait_until(arrived, timeout_s, f"arrival at {tuple(round(x, 1) for x in pos_ned_m)}")

    def set_gimbal_pitch(self, pitch_rad: float) -> None:
        self.link.command(mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, math.degrees(pitch_rad),
                          math.nan, math.nan, math.nan, 0, 0, 0)

    def hold(self) -> None:
        """Switch to Hold (AUTO.LOITER), then stop streaming setpoints."""
        if self.override is None:
            self.set_mode("HOLD")
        self._owns_offboard = False
        self.streamer.stop()

    def land(self, timeout_s: float = 60.0) -> None:
        self.check()
        self._expected_modes.add("LAND")
        self.link.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                          math.nan, done=lambda: self.tm.mode == "LAND")
        self._owns_offboard = False
        self.streamer.stop()
        self._expected_modes.discard("LAND")
        self.wait_until(lambda: self.tm.landed_state == "ON_GROUND", timeout_s, "landing")

    def wait_disarmed(self, timeout_s: float = 15.0) -> None:
        self.wait_until(lambda: not self.tm.armed, timeout_s, "auto-disarm")

    def stop(self) -> None:
        """Stop commanding: leave Offboard for Hold if we own it; stop streaming."""
        if self._owns_offboard and self.override is None and self.crash is None:
            try:
                self.hold()
            except CompanionError as err:
                log.warning("could not switch to Hold: %s", err)
        self._owns_offboard = False
        self.streamer.stop()
