"""SITL fixtures: ``vantage sim`` as a subprocess on ports the OS picks, and a
small pymavlink client whose waits are in *sim* time (from the vehicle's stamps)
with a wall-clock guard. The process group is killed in ``finally``.

Ports: the client binds port 0 first and the sim is told to send there; the sim
binds port 0 itself and says which ports it got (read from its output)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from vantage.procs import SIM_PORTS
from vantage_shared.net import local_port, wait_for_line

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class SimProcess:
    """``vantage sim`` sending its API link to ``api_target`` (a port already
    bound); ``api_port`` / ``gcs_port`` are the ones it bound, as it says."""

    def __init__(self, speed_factor: float, api_target: int, *extra: str):
        self.api_target = api_target
        cmd = [sys.executable, "-m", "vantage.cli", "sim", "--speed-factor", str(speed_factor),
               "--api-port", "0", "--gcs-port", "0", "--api-target", str(api_target),
               "--gcs-target", "0", "--headless", *extra]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True, text=True)
        self.said = ""
        try:
            ports, self.said = wait_for_line(self.proc, SIM_PORTS, 120.0, "vantage sim's ports")
        except BaseException:
            self.stop()
            raise
        self.api_port, self.gcs_port = int(ports[1]), int(ports[2])

    def stop(self) -> str:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        return self.said + (self.proc.stdout.read() if self.proc.stdout else "")


class Client:
    """pymavlink client on the API link, on a port the OS picks (``port``).
    ``sim_s`` is the vehicle's clock as last seen."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                               source_component=190, dialect="common")
        self.port = local_port(self.conn)
        self.mav = self.conn.mav
        self.last: dict[str, object] = {}
        self.sim_s = 0.0
        self.texts: list[tuple[float, str]] = []
        self.reached: list[int] = []
        self.stream = None  # callable sent at 20 Hz wall while waiting
        self._last_stream = 0.0
        self.last_stream_sim_s = 0.0
        self.last_stream_wall_s = 0.0
        self._last_hb = 0.0

    def _pump_once(self, timeout: float = 0.01):
        now = time.monotonic()
        if self.stream is not None and now - self._last_stream >= 0.05:
            self._last_stream = now
            self.last_stream_sim_s = self.sim_s
            self.last_stream_wall_s = now
            self.stream()
        if now - self._last_hb >= 1.0 and "HEARTBEAT" in self.last:
            self._last_hb = now
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return None
        return self._note(m)

    def drain(self) -> None:
        """Read everything that has arrived: ``sim_s`` is then the vehicle's clock
        but for what is still in flight (a tick or two)."""
        while (m := self.conn.recv_match(blocking=False)) is not None:
            self._note(m)

    def _note(self, m):
        t = m.get_type()
        self.last[t] = m
        if hasattr(m, "time_boot_ms"):
            self.sim_s = m.time_boot_ms / 1000.0
        if t == "STATUSTEXT":
            self.texts.append((self.sim_s, m.text))
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        return m

    def wait(self, pred, sim_s: float, wall_s: float = 60.0, what: str = "a message"):
        """First message with ``pred(msg)`` true within ``sim_s`` of sim time (None if
        not); ``TimeoutError`` naming ``what`` if ``wall_s`` pass first (a vehicle
        that stopped sending, or a clock that stopped)."""
        t_end = None
        wall_end = time.monotonic() + wall_s
        while time.monotonic() < wall_end:
            m = self._pump_once()
            if t_end is None and self.sim_s > 0:
                t_end = self.sim_s + sim_s
            if m is not None and pred(m):
                return m
            if t_end is not None and self.sim_s > t_end:
                return None
        raise TimeoutError(f"wall-clock guard: {wall_s} s waiting for {what} within {sim_s} s "
                           f"of sim time; the vehicle's clock read {self.sim_s:.2f} s")

    def wait_type(self, msg_type: str, sim_s: float = 5.0, cond=None):
        return self.wait(lambda m: m.get_type() == msg_type and (cond is None or cond(m)), sim_s,
                         what=msg_type)

    def connect(self):
        hb = self.wait_type("HEARTBEAT", 10.0)
        assert hb is not None, "no heartbeat"
        return hb

    def command(self, command: int, *params, sim_s: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(3):
            self.mav.command_long_send(1, 1, command, 0, *p)
            ack = self.wait_type("COMMAND_ACK", sim_s, lambda m: m.command == command)
            if ack is not None:
                return ack
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def command_int(self, command: int, frame: int, p1, p2, p3, p4, x: int, y: int, z: float):
        self.mav.command_int_send(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.wait_type("COMMAND_ACK", 3.0, lambda m: m.command == command)

    def set_mode(self, main: int, sub: int = 0):
        return self.command(176, 1, main, sub)

    def local(self):
        m = self.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.x, m.y, m.z)

    def sample(self, msg_type: str, sim_s: float, fn, wall_s: float = 60.0):
        """Collect ``fn(msg)`` for every ``msg_type`` during ``sim_s`` of sim time;
        ``TimeoutError`` if that much sim time has not passed in ``wall_s``."""
        out = []
        t0 = None
        wall_end = time.monotonic() + wall_s
        while time.monotonic() < wall_end:
            m = self._pump_once()
            if t0 is None and self.sim_s > 0:
                t0 = self.sim_s
            if m is not None and m.get_type() == msg_type:
                out.append(fn(m))
            if t0 is not None and self.sim_s - t0 >= sim_s:
                return out
        raise TimeoutError(f"wall-clock guard: {wall_s} s sampling {msg_type} for {sim_s} s of "
                           f"sim time; the vehicle's clock went from "
                           f"{t0 if t0 is not None else 'nothing'} to {self.sim_s:.2f} s "
                           f"({len(out)} {msg_type})")

    def position_target(self, n, e, d, yaw=math.nan):
        mask = 0b100111111000 if math.isfinite(yaw) else 0b110111111000
        self.mav.set_position_target_local_ned_send(0, 1, 1, 1, mask, n, e, d, 0, 0, 0,
                                                    0, 0, 0, yaw if math.isfinite(yaw) else 0, 0)

    def close(self):
        self.conn.close()


@pytest.fixture
def sitl():
    """``sitl(speed_factor, *args) -> (SimProcess, Client)``; killed afterwards."""
    started = []

    def start(speed_factor: float = 1.0, *extra: str):
        client = Client()
        try:
            sp = SimProcess(speed_factor, client.port, *extra)
        except BaseException:
            client.close()
            raise
        started.append((sp, client))
        client.connect()
        return sp, client

    try:
        yield start
    finally:
        for sp, client in started:
            client.close()
            out = sp.stop()
            print(out[-2000:])
