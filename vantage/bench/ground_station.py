"""A ground station for benches: pymavlink on ``vantage sim``'s GCS link, its
waits in the vehicle's sim time (``time_boot_ms``) with a wall-clock guard, each
saying what it waited for."""

from __future__ import annotations

import math
import os
import time

from vantage_shared.frames import LocalFrame
from vantage_shared.px4_modes import main_sub, mode_name


class BenchError(RuntimeError):
    """A bench could not go on: a wait that ran out (it says for what), a command
    the vehicle refused, a process that died."""


class GroundStation:
    """pymavlink on a free local port (``port``: pass it to ``vantage sim
    --gcs-target``); ``sim_s`` is the vehicle's clock as last heard. ``on_tick``
    runs after every message (or quiet spell) it pumps: the bench's own work."""

    def __init__(self, wall_factor: float, on_tick):
        os.environ.setdefault("MAVLINK20", "1")  # as the companion's link: MAVLink 2
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common

        self.mavlink = common  # the constants, whichever dialect mavutil last loaded
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                               source_component=190, dialect="common")
        self.port = self.conn.port.getsockname()[1]
        self.wall_factor = wall_factor  # wall s per sim s, with a margin
        self.on_tick = on_tick
        self.sim_s = 0.0
        self.mode = "UNKNOWN"
        self.armed = False
        self.landed_state = "UNDEFINED"
        self.pos = None
        self.vel = (0.0, 0.0, 0.0)
        self.home: LocalFrame | None = None
        self.texts: list[tuple[float, str]] = []
        self.modes: list[tuple[float, str]] = []  # (sim s, mode) at each change
        self._acks: dict[int, int] = {}
        self.params: dict[str, float] = {}
        self._last_hb = 0.0

    def pump(self) -> None:
        now = time.monotonic()
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self.conn.mav.heartbeat_send(self.mavlink.MAV_TYPE_GCS,
                                         self.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = self.conn.recv_match(blocking=True, timeout=0.02)
        if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            self._handle(m)
        self.on_tick()

    def _handle(self, m) -> None:
        t = m.get_type()
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.sim_s = max(self.sim_s, tb / 1000.0)
        if t == "HEARTBEAT":
            mode = mode_name(m.custom_mode)
            self.armed = bool(m.base_mode & self.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != self.mode:
                self.modes.append((self.sim_s, mode))
            self.mode = mode
        elif t == "LOCAL_POSITION_NED":
            self.pos, self.vel = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = {1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF",
                                 4: "LANDING"}.get(m.landed_state, "UNDEFINED")
        elif t == "HOME_POSITION":
            self.home = LocalFrame(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            self.texts.append((self.sim_s, text))
        elif t == "COMMAND_ACK":
            self._acks[m.command] = m.result
        elif t == "PARAM_VALUE":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            self.params[pid.rstrip("\x00")] = m.param_value

    def wait(self, pred, sim_s: float, what: str, fail: bool = True) -> bool:
        """Pump until ``pred()``; ``sim_s`` of the vehicle's clock (from the first
        stamp heard), guarded by ``sim_s × wall_factor + 30`` wall seconds. Out of
        time: :class:`BenchError` naming ``what``, or False when not ``fail``."""
        wall_end = time.monotonic() + sim_s * self.wall_factor + 30.0
        t_end = self.sim_s + sim_s if self.sim_s > 0 else None
        while True:
            if pred():
                return True
            if t_end is None and self.sim_s > 0:
                t_end = self.sim_s + sim_s
            if t_end is not None and self.sim_s > t_end:
                if fail:
                    raise BenchError(f"no {what} within {sim_s:g} s of sim time")
                return False
            if time.monotonic() > wall_end:
                raise BenchError(f"no {what} within {sim_s * self.wall_factor + 30:.0f} s of "
                                f"wall time (the guard of {sim_s:g} s of sim time; vehicle "
                                f"clock at {self.sim_s:.1f} s)")
            self.pump()

    def sleep(self, sim_s: float, what: str) -> None:
        t_end = self.sim_s + sim_s
        self.wait(lambda: self.sim_s >= t_end, sim_s + 5.0, f"{what} ({sim_s:g} s of sim)")

    def command(self, command: int, *params: float, what: str, frame: int | None = None,
                xyz=(0, 0, 0.0)) -> None:
        """COMMAND_LONG (or COMMAND_INT in ``frame``), three tries of 3 s of sim for
        its ACK; :class:`BenchError` unless ACCEPTED."""
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(3):
            self._acks.pop(command, None)
            if frame is None:
                self.conn.mav.command_long_send(1, 1, command, 0, *p)
            else:
                self.conn.mav.command_int_send(1, 1, frame, command, 0, 0, *p[:4], *xyz)
            if self.wait(lambda: command in self._acks, 3.0, f"COMMAND_ACK for {what}",
                         fail=False):
                result = self._acks[command]
                if result != self.mavlink.MAV_RESULT_ACCEPTED:
                    raise BenchError(f"{what} refused by the vehicle (result {result}); it "
                                    f"said {[t for _, t in self.texts[-3:]]}")
                return
        raise BenchError(f"no COMMAND_ACK for {what} in three tries of 3 s of sim time")

    def set_param(self, name: str, value: float) -> None:
        for _ in range(3):
            self.params.pop(name, None)
            self.conn.mav.param_set_send(1, 1, name.encode(), value,
                                         self.mavlink.MAV_PARAM_TYPE_REAL32)
            if self.wait(lambda: name in self.params, 3.0, f"PARAM_VALUE {name}", fail=False):
                if abs(self.params[name] - value) > 1e-3:
                    raise BenchError(f"parameter {name}: set to {value:g}, the vehicle keeps "
                                    f"{self.params[name]:g}")
                return
        raise BenchError(f"no PARAM_VALUE for {name} in three tries of 3 s of sim time")

    def set_mode(self, name: str) -> None:
        main, sub = main_sub(name)
        self.command(self.mavlink.MAV_CMD_DO_SET_MODE,
                     self.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                     what=f"mode {name}")

    def _global(self, n: float, e: float) -> tuple[int, int]:
        lat, lon, _ = self.home.to_geodetic(n, e, 0.0)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def reposition(self, ned, yaw_rad: float) -> None:
        x, y = self._global(ned[0], ned[1])
        self.command(self.mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.degrees(yaw_rad),
                     what=f"reposition to {tuple(round(v, 1) for v in ned)}",
                     frame=self.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, xyz=(x, y, -ned[2]))

    def point_gimbal(self, pitch_rad: float) -> None:
        self.command(self.mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, math.degrees(pitch_rad),
                     math.nan, math.nan, math.nan, 0, 0, 0, what="gimbal pitch")

    def orbit(self, centre_ne, radius_m: float, speed_m_s: float) -> None:
        x, y = self._global(*centre_ne)
        self.command(self.mavlink.MAV_CMD_DO_ORBIT, radius_m, speed_m_s, 0, math.nan,
                     what=f"orbit of {radius_m:.1f} m",
                     frame=self.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     xyz=(x, y, math.nan))

    def speed(self) -> float:
        return math.hypot(self.vel[0], self.vel[1])

    def close(self) -> None:
        self.conn.close()
