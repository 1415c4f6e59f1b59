"""The commander: arming, modes, land detector, failsafes (PX4's ``commander``).

It sits between the MAVLink endpoint and the vehicle: the endpoint turns
messages into calls (:meth:`Commander.arm`, :meth:`set_mode`, :meth:`takeoff`,
:meth:`offboard_setpoint` …) that answer with a :class:`Verdict`, and the SITL
loop calls :meth:`update` once per control tick, which runs the active mode's
executor (:mod:`flightsim.autopilot.navigator`,
:mod:`flightsim.autopilot.auto_mission`) and gives its
setpoint to the controller.

Everything is timed on the simulation clock (``sim.time_us``), never the wall
clock, so every timeout scales with ``--speed-factor``. Every failsafe and
refusal is queued as a STATUSTEXT in :attr:`Commander.messages`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from flightsim.autopilot.auto_mission import MissionItem, MissionRunner
from flightsim.autopilot.navigator import (
    ORBIT_MIN_RADIUS_M,
    Executor,
    Hold,
    Land,
    NavContext,
    Orbit,
    OrbitRequest,
    ReturnToLaunch,
    Takeoff,
    orbit_speed_limit,
)
from flightsim.autopilot.offboard import MAX_DISTANCE_M, MAX_HEIGHT_M
from flightsim.autopilot.params import ParamTable
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import Simulation, VehicleState
from vantage_shared.frames import Vec3
from vantage_shared.px4_modes import FlightMode

log = logging.getLogger(__name__)

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force arm/disarm
LAND_TRIGGER_US = 300_000  # PX4 land detector trigger time (multicopter)
OFFBOARD_STREAM_MIN_US = 1_000_000  # setpoints must stream this long before OFFBOARD
BATTERY_NOMINAL_V = 11.1  # 3S LiPo
BATTERY_FULL_V, BATTERY_EMPTY_V = 12.6, 10.5

# MAV_SEVERITY
# STATUSTEXT severities, pymavlink's MAV_SEVERITY
CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
WARNING = mavlink.MAV_SEVERITY_WARNING
INFO = mavlink.MAV_SEVERITY_INFO

# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4


class Result(IntEnum):
    """MAV_RESULT values the commander answers with."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


@dataclass(frozen=True, slots=True)
class Verdict:
    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


ACCEPTED = Verdict(Result.ACCEPTED)


def _denied(reason: str) -> Verdict:
    return Verdict(Result.DENIED, reason)


class OffboardSignal:
    """When offboard setpoints arrived, sim time; PX4's ``offboard_control_signal``."""

    def __init__(self):
        self.setpoint: Setpoint | None = None
        self.last_us: int | None = None
        self.stream_start_us: int | None = None

    def received(self, setpoint: Setpoint, now_us: int, loss_us: int) -> None:
        if self.last_us is None or now_us - self.last_us > loss_us:
            self.stream_start_us = now_us
        self.last_us = now_us
        self.setpoint = setpoint

    def present(self, now_us: int, loss_us: int) -> bool:
        return self.last_us is not None and now_us - self.last_us <= loss_us

    def available(self, now_us: int, loss_us: int) -> bool:
        """Present, and streaming for at least one second (the rule for engaging OFFBOARD)."""
        return (self.present(now_us, loss_us) and self.stream_start_us is not None
                and now_us - self.stream_start_us >= OFFBOARD_STREAM_MIN_US)


class _OffboardExecutor(Executor):
    def __init__(self, signal: OffboardSignal):
        self.signal = signal

    def update(self, ctx: NavContext) -> Setpoint | None:
        return self.signal.setpoint


@dataclass(slots=True)
class _PendingAction:
    name: str
    action: int  # COM_OBL_RC_ACT value
    at_us: int


class CameraInfoProvider(Protocol):
    """What the camera attaches as :attr:`Commander.camera_info`.

    Each method returns the keyword arguments of pymavlink's
    ``camera_information_encode`` / ``video_stream_information_encode`` (field
    names as in MAVLink's common.xml). While none is attached, REQUEST_MESSAGE for
    CAMERA_INFORMATION (259) and VIDEO_STREAM_INFORMATION (269) is answered
    UNSUPPORTED, as PX4 does without a camera.
    """

    def camera_information(self) -> dict: ...

    def video_stream_information(self) -> dict: ...


class Commander:
    """Arming, modes and failsafes of one vehicle. See the module docstring.

    Hooks for the world and camera:

    * :meth:`report_collision` ends the flight as a crash (disarm, STATUSTEXT,
      :attr:`collisions` counter, streamed as NAMED_VALUE_INT ``collisions``);
    * :attr:`gimbal_pitch_rad` / :attr:`gimbal_yaw_rad`: what DO_GIMBAL_MANAGER_PITCHYAW
      asked for (pitch clamped to [-90°, +30°], FRD: negative looks down);
    * :attr:`camera_info`: an optional :class:`CameraInfoProvider`;
    * step observers are attached to the SITL loop (:meth:`flightsim.sitl.Sitl.add_observer`).
    """

    def __init__(self, sim: Simulation, params: ParamTable | None = None, *,
                 teleport: bool = False):
        self.sim = sim
        self.params = params or ParamTable()
        self.teleport_mode = teleport
        self.messages: deque[tuple[int, str]] = deque(maxlen=64)
        self.mode = FlightMode.HOLD
        self._executor: Executor | None = Hold()
        self.offboard = OffboardSignal()
        self.mission_items: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached: deque[int] = deque(maxlen=64)
        self.mission_finished = False
        self._mission: MissionRunner | None = None
        self.collisions = 0
        self.crashed = False
        self.gimbal_pitch_rad = 0.0
        self.gimbal_yaw_rad = 0.0
        self.camera_info: CameraInfoProvider | None = None
        self.landed = True
        self._landed_candidate_since_us: int | None = None
        self._armed_at_us: int | None = None
        self._landed_at_us: int | None = None
        self._flown_since_arming = False
        self._pending: _PendingAction | None = None
        self._last_link_us: int | None = None
        self._link_lost = False
        self._fence_breached = False
        self._last_update_us: int | None = None
        self.cruise_override_m_s: float | None = None
        self.state: VehicleState = sim.state()
        self.params.on_change(self._param_changed)
        self._apply_limits()

    # ------------------------------------------------------------ bookkeeping

    @property
    def now_us(self) -> int:
        return self.sim.time_us

    @property
    def armed(self) -> bool:
        return self.sim.armed

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (and log it)."""
        self.messages.append((severity, text))  # long ones go in chunks
        log.log(logging.WARNING if severity <= WARNING else logging.INFO, "%s", text)

    def _loss_us(self) -> int:
        return int(self.params["COM_OF_LOSS_T"] * 1e6)

    def _param_changed(self, name: str, value) -> None:
        if name.startswith("MPC_"):
            self._apply_limits()

    def _apply_limits(self) -> None:
        """Speed limits from the parameters into the position controller (PX4 MPC_*)."""
        p = self.params
        ctl = self.sim.pos_ctl
        ctl.lim = ctl.lim.model_copy(update={
            "max_horizontal_speed_m_s": p["MPC_XY_VEL_MAX"],
            "max_climb_m_s": p["MPC_Z_VEL_MAX_UP"],
            "max_descent_m_s": p["MPC_Z_VEL_MAX_DN"],
        })

    @property
    def battery_remaining(self) -> float:
        cap_j = self.params["BAT1_CAPACITY"] / 1000.0 * 3600.0 * BATTERY_NOMINAL_V
        return max(0.0, 1.0 - self.sim.energy_j / cap_j)

    @property
    def battery_voltage_v(self) -> float:
        return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * self.battery_remaining

    @property
    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.mode == FlightMode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode == FlightMode.LAND or (
                isinstance(self._executor, ReturnToLaunch | MissionRunner)
                and self._executor.landing):
            return LANDED_LANDING
        return LANDED_IN_AIR

    @property
    def orbit(self) -> OrbitRequest | None:
        return self._executor.req if isinstance(self._executor, Orbit) else None

    # ------------------------------------------------------------ pre-arm

    def prearm_failures(self) -> list[str]:
        """Why arming would be refused now (empty: pre-arm checks pass)."""
        out = []
        if self.battery_remaining < self.params["BAT_CRIT_THR"]:
            out.append("battery critically low")
        if self._fence_violation(self.state) is not None:
            out.append("vehicle outside geofence")
        if self.mode == FlightMode.OFFBOARD and not self.offboard.present(self.now_us,
                                                                         self._loss_us()):
            out.append("offboard signal lost")
        if self.mode == FlightMode.MISSION and not self.mission_items:
            out.append("no valid mission")
        return out

    # ------------------------------------------------------------ commands

    def arm(self, force: bool = False) -> Verdict:
        if self.armed:
            return ACCEPTED
        if not force:
            if not self.landed and not self.teleport_mode:
                return self._refuse("Arming denied: not landed")
            failures = self.prearm_failures()
            if failures:
                return self._refuse(f"Arming denied: {failures[0]}")
        self.sim.arm()
        self.crashed = False
        self._armed_at_us = self.now_us
        self._landed_at_us = None
        self._flown_since_arming = False
        self.mission_finished = False
        if self.mode == FlightMode.MISSION:
            self._start_mission()
        else:
            self._restart_executor()
        self.say(INFO, "Armed by external command")
        return ACCEPTED

    def disarm(self, force: bool = False, reason: str = "external command") -> Verdict:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed and not self.teleport_mode:
            return self._refuse("Disarming denied: not landed")
        self._disarm(reason)
        return ACCEPTED

    def _disarm(self, reason: str, severity: int = INFO) -> None:
        self.sim.disarm()
        self._pending = None
        self._armed_at_us = None
        self.say(severity, f"Disarmed by {reason}")

    def _refuse(self, text: str) -> Verdict:
        self.say(CRITICAL, text)
        return _denied(text)

    def set_mode(self, mode: FlightMode) -> Verdict:
        """A mode change asked for over MAVLink; refused where PX4 would refuse it."""
        if mode == self.mode:
            return ACCEPTED
        why = self._mode_refusal(mode)
        if why:
            return self._refuse(f"Switching to {mode.label} is currently not possible: {why}")
        self._pending = None
        if mode == FlightMode.MISSION:
            self._start_mission()
            return ACCEPTED
        if mode == FlightMode.TAKEOFF:
            self._enter(mode, Takeoff(self.params["MIS_TAKEOFF_ALT"]))
            return ACCEPTED
        self._enter(mode, self._executor_for(mode))
        return ACCEPTED

    def _mode_refusal(self, mode: FlightMode) -> str:
        if mode.needs_manual_control:
            return "no manual control input"
        if mode == FlightMode.OFFBOARD and not self.offboard.available(self.now_us,
                                                                      self._loss_us()):
            return "no offboard setpoints streamed for 1 s"
        if mode == FlightMode.MISSION and not self.mission_items:
            return "no valid mission"
        if mode == FlightMode.ORBIT:
            return "use DO_ORBIT to start an orbit"
        return ""

    def _executor_for(self, mode: FlightMode) -> Executor:
        return {
            FlightMode.HOLD: Hold,
            FlightMode.LAND: Land,
            FlightMode.RTL: ReturnToLaunch,
            FlightMode.OFFBOARD: lambda: _OffboardExecutor(self.offboard),
        }[mode]()

    def _enter(self, mode: FlightMode, executor: Executor) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode.label, mode.label)
            self.cruise_override_m_s = None  # DO_CHANGE_SPEED lasts until a mode change
        self.mode = mode
        self._executor = executor

    def _restart_executor(self) -> None:
        if self.mode == FlightMode.TAKEOFF:
            self._executor = Takeoff(self.params["MIS_TAKEOFF_ALT"])
        elif self.mode in (FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL, FlightMode.OFFBOARD):
            self._executor = self._executor_for(self.mode)

    def takeoff(self, alt_amsl_m: float | None = None, yaw_rad: float | None = None) -> Verdict:
        """MAV_CMD_NAV_TAKEOFF: to ``alt_amsl_m`` if it is above the vehicle, else
        MIS_TAKEOFF_ALT above home."""
        if not self.armed:
            return self._refuse("Takeoff denied: disarmed")
        if not self.landed:
            return self._refuse("Takeoff denied: already flying")
        home_alt = self.sim.fdm.frame.alt_m
        if alt_amsl_m is not None and math.isfinite(alt_amsl_m) and \
                alt_amsl_m > self.state.alt_m + 0.5:
            alt = alt_amsl_m - home_alt
        else:
            alt = self.params["MIS_TAKEOFF_ALT"]
        if not 0.5 <= alt <= 500.0:
            return self._refuse(f"Takeoff denied: altitude {alt:.1f} m out of range")
        self._pending = None
        self._enter(FlightMode.TAKEOFF, Takeoff(alt, yaw_rad))
        self.say(INFO, f"Takeoff to {alt:.1f} m above home")
        return ACCEPTED

    def land(self) -> Verdict:
        return self.set_mode(FlightMode.LAND)

    def return_to_launch(self) -> Verdict:
        return self.set_mode(FlightMode.RTL)

    def orbit_start(self, centre_ned_m: Vec3 | None, radius_m: float, speed_m_s: float | None,
                    yaw_behaviour: int) -> Verdict:
        """MAV_CMD_DO_ORBIT with PX4's limits: 1 m <= |radius| <= MC_ORBIT_RAD_MAX,
        speed capped for 2 m/s² centripetal acceleration. NaN fields keep defaults."""
        if not self.armed or self.landed:
            return self._refuse("Orbit denied: not flying")
        cur = self.orbit
        if not math.isfinite(radius_m):
            radius_m = cur.radius_m if cur else ORBIT_MIN_RADIUS_M * 10
        if not ORBIT_MIN_RADIUS_M <= abs(radius_m) <= self.params["MC_ORBIT_RAD_MAX"]:
            return self._refuse(f"Orbit denied: radius {radius_m:g} m out of range")
        if speed_m_s is None or not math.isfinite(speed_m_s):
            speed_m_s = cur.speed_m_s if cur else 1.0
        speed_m_s = min(abs(speed_m_s), orbit_speed_limit(radius_m))
        if yaw_behaviour not in range(5):
            yaw_behaviour = cur.yaw_behaviour if cur else 0
        if centre_ned_m is None:
            centre_ned_m = cur.centre_ned_m if cur else self.state.pos_ned_m
        if not all(math.isfinite(c) for c in centre_ned_m):
            return self._refuse("Orbit denied: centre not finite")
        req = OrbitRequest(tuple(centre_ned_m), float(radius_m), speed_m_s, int(yaw_behaviour))
        self._pending = None
        if isinstance(self._executor, Orbit):
            self._executor.retarget(req)
        else:
            self._enter(FlightMode.ORBIT, Orbit(req))
        return ACCEPTED

    def reposition(self, target_ned_m: Vec3, yaw_rad: float | None = None,
                   speed_m_s: float | None = None) -> Verdict:
        """MAV_CMD_DO_REPOSITION: fly to ``target`` and hold there (AUTO.LOITER)."""
        if not all(math.isfinite(c) for c in target_ned_m):
            return self._refuse("Reposition denied: target not finite")
        n, e, d = target_ned_m
        if math.hypot(n, e) > MAX_DISTANCE_M or -d > MAX_HEIGHT_M:
            return self._refuse("Reposition denied: target outside the envelope")
        if self.teleport_mode:
            self.teleport(target_ned_m, yaw_rad)
            return ACCEPTED
        if not self.armed or self.landed:
            return self._refuse("Reposition denied: not flying")
        if target_ned_m[2] > -0.5:
            return self._refuse("Reposition denied: target below 0.5 m above home")
        self._pending = None
        self._enter(FlightMode.HOLD, Hold(tuple(target_ned_m), yaw_rad, speed_m_s))
        return ACCEPTED

    def change_speed(self, speed_m_s: float) -> Verdict:
        """MAV_CMD_DO_CHANGE_SPEED: the horizontal speed of the auto legs being flown,
        and of those that follow until the next mode change."""
        limit = self.params["MPC_XY_VEL_MAX"]
        if not (math.isfinite(speed_m_s) and 0.1 <= speed_m_s <= limit):
            return self._refuse(f"Speed change denied: {speed_m_s:g} m/s outside "
                                f"[0.1, {limit:g}]")
        self.cruise_override_m_s = float(speed_m_s)
        if self._executor is not None:
            for leg in self._executor.legs():
                leg.set_max_xy(speed_m_s)
        return ACCEPTED

    def offboard_setpoint(self, setpoint: Setpoint) -> None:
        """A valid offboard setpoint arrived now (the endpoint has decoded and checked it)."""
        if self.teleport_mode and setpoint.pos_ned_m is not None:
            self.teleport(setpoint.pos_ned_m, setpoint.yaw_rad)
        self.offboard.received(setpoint, self.now_us, self._loss_us())

    def link_heartbeat(self) -> None:
        """A GCS or companion heartbeat arrived (data-link liveness)."""
        self._last_link_us = self.now_us
        if self._link_lost:
            self._link_lost = False
            self.say(INFO, "Data link regained")

    def report_collision(self, text: str) -> None:
        """The world saw the vehicle hit something: a crash ends the flight."""
        self.collisions += 1
        self.crashed = True
        self.say(CRITICAL, f"Collision: {text}")
        if self.armed:
            self._disarm("crash", CRITICAL)

    def set_gimbal(self, pitch_rad: float | None, yaw_rad: float | None) -> Verdict:
        """DO_GIMBAL_MANAGER_PITCHYAW: pitch clamped to [-90°, +30°]; NaN keeps the old."""
        if pitch_rad is not None and math.isfinite(pitch_rad):
            self.gimbal_pitch_rad = min(max(pitch_rad, math.radians(-90)), math.radians(30))
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self.gimbal_yaw_rad = yaw_rad
        return ACCEPTED

    def teleport(self, pos_ned_m: Vec3, yaw_rad: float | None) -> None:
        yaw = self.state.yaw_rad if yaw_rad is None else yaw_rad
        self.sim.teleport(pos_ned_m, yaw)
        self.state = self.sim.state()

    # ------------------------------------------------------------ missions

    def set_mission(self, items: list[MissionItem]) -> None:
        """A new mission was uploaded (already validated)."""
        self.mission_items = list(items)
        self.mission_current = 0
        self.mission_finished = False
        if self.mode == FlightMode.MISSION:
            if items:
                self._start_mission()
            else:
                self._enter(FlightMode.HOLD, Hold())

    def set_mission_current(self, seq: int) -> Verdict:
        if not 0 <= seq < len(self.mission_items):
            return _denied(f"no mission item {seq}")
        self.mission_current = seq
        if self._mission is not None:
            self._mission.set_current(seq)
        return ACCEPTED

    def _start_mission(self) -> None:
        start = self.mission_current if not self.mission_finished else 0
        self._mission = MissionRunner(self.mission_items, self.sim.fdm.frame, start)
        self.mission_finished = False
        self._enter(FlightMode.MISSION, self._mission)

    # ------------------------------------------------------------ the tick

    def update(self) -> None:
        """Once per control tick, before the physics steps: detect, fail safe, steer."""
        now = self.now_us
        dt = 0.0 if self._last_update_us is None else (now - self._last_update_us) * 1e-6
        self._last_update_us = now
        s = self.sim.state()
        self.state = s
        if self.teleport_mode:
            self.landed = s.pos_ned_m[2] > -0.3
            return
        self._land_detector(s, now)
        if self.armed:
            self._auto_disarm(now)
        if self.armed:
            self._failsafes(s, now)
        self._run_pending(now)
        if not self.armed:
            self.sim.set_setpoint(None)
            return
        ex = self._executor
        ctx = NavContext(s, self.params, now, dt, self.landed, self.cruise_override_m_s)
        sp = ex.update(ctx) if ex else None
        self._after_executor(ex)
        if sp is None:
            if self.sim.setpoint is not None and self.landed:
                self.sim.set_setpoint(None)
            elif self.sim.setpoint is not None:
                pass  # keep the last setpoint rather than cut the motors in the air
        else:
            self.sim.set_setpoint(sp)

    def _after_executor(self, ex: Executor | None) -> None:
        if isinstance(ex, MissionRunner):
            while ex.reached:
                seq = ex.reached.pop(0)
                self.mission_reached.append(seq)
            self.mission_current = ex.current
            if ex.finished and not self.mission_finished:
                self.mission_finished = True
                self.say(INFO, "Mission finished")
        elif isinstance(ex, Takeoff) and ex.done:
            self._enter(FlightMode.HOLD, Hold(ex.target, ex.yaw_rad))

    def _land_detector(self, s: VehicleState, now: int) -> None:
        if s.landed:
            if self._landed_candidate_since_us is None:
                self._landed_candidate_since_us = now
            if not self.landed and now - self._landed_candidate_since_us >= LAND_TRIGGER_US:
                self.landed = True
                self._landed_at_us = now
                if self.armed:
                    self.say(INFO, "Landing detected")
        else:
            self._landed_candidate_since_us = None
            if self.landed and self.armed:
                self.landed = False
                self._flown_since_arming = True
                self._landed_at_us = None
            elif not self.armed:
                self.landed = s.ground_contact

    def _auto_disarm(self, now: int) -> None:
        prm = self.params
        if not self.landed:
            return
        if self._flown_since_arming:
            t = prm["COM_DISARM_LAND"]
            if t > 0 and self._landed_at_us is not None and now - self._landed_at_us >= t * 1e6:
                self._disarm("auto disarm on land")
        else:
            t = prm["COM_DISARM_PRFLT"]
            if t > 0 and self._armed_at_us is not None and now - self._armed_at_us >= t * 1e6:
                self._disarm("auto preflight disarming")

    def _failsafes(self, s: VehicleState, now: int) -> None:
        prm = self.params
        # offboard loss -> Hold now, then COM_OBL_RC_ACT after COM_FAIL_ACT_T
        if self.mode == FlightMode.OFFBOARD and not self.offboard.present(now, self._loss_us()):
            self.say(CRITICAL, "Failsafe activated: offboard control lost, holding")
            self._enter(FlightMode.HOLD, Hold())
            delay = int(prm["COM_FAIL_ACT_T"] * 1e6)
            self._pending = _PendingAction("offboard loss", int(prm["COM_OBL_RC_ACT"]), now + delay)
        # data-link loss (only once a link has existed, as PX4)
        act = int(prm["NAV_DLL_ACT"])
        if act and self._last_link_us is not None and not self._link_lost and not self.landed:
            if now - self._last_link_us > prm["COM_DL_LOSS_T"] * 1e6:
                self._link_lost = True
                self.say(CRITICAL, "Failsafe activated: data link lost")
                self._do_action(_DLL_TO_ACTION.get(act, 5), "data link lost")
        # geofence
        why = self._fence_violation(s)
        if why and not self._fence_breached:
            self._fence_breached = True
            ga = int(prm["GF_ACTION"])
            if ga:
                self.say(CRITICAL, f"Geofence violated: {why}")
            if ga >= 2:
                self._do_action(_GF_TO_ACTION[ga], "geofence")
        elif not why:
            self._fence_breached = False

    def _fence_violation(self, s: VehicleState) -> str | None:
        prm = self.params
        hmax, vmax = prm["GF_MAX_HOR_DIST"], prm["GF_MAX_VER_DIST"]
        p = s.pos_ned_m
        if hmax > 0 and math.hypot(p[0], p[1]) > hmax:
            return "max distance from home"
        if vmax > 0 and -p[2] > vmax:
            return "max altitude"
        return None

    def _run_pending(self, now: int) -> None:
        pa = self._pending
        if pa is not None and now >= pa.at_us:
            self._pending = None
            self._do_action(pa.action, pa.name)

    def _do_action(self, action: int, cause: str) -> None:
        """Apply a COM_OBL_RC_ACT-style action (0-2 need RC: Hold instead)."""
        if action in (0, 1, 2):
            self.say(WARNING, f"Failsafe ({cause}): no RC, holding")
            if self.mode != FlightMode.HOLD:
                self._enter(FlightMode.HOLD, Hold())
        elif action == 3:
            self.say(WARNING, f"Failsafe ({cause}): returning")
            self._enter(FlightMode.RTL, ReturnToLaunch())
        elif action == 4:
            self.say(WARNING, f"Failsafe ({cause}): landing")
            self._enter(FlightMode.LAND, Land())
        elif action == 5:
            if self.mode != FlightMode.HOLD:
                self._enter(FlightMode.HOLD, Hold())
            self.say(WARNING, f"Failsafe ({cause}): holding")
        elif action in (6, 7):
            word = "flight termination" if action == 6 else "failsafe"
            self._disarm(f"{word} ({cause})", CRITICAL)


# NAV_DLL_ACT -> action code (as COM_OBL_RC_ACT): 1 Hold, 2 RTL, 3 Land, 5 Terminate, 6 Disarm
_DLL_TO_ACTION = {1: 5, 2: 3, 3: 4, 5: 6, 6: 7}
# GF_ACTION -> action code: 2 Hold, 3 RTL, 4 Terminate, 5 Land
_GF_TO_ACTION = {2: 5, 3: 3, 4: 6, 5: 4}
