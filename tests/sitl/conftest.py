"""SITL fixtures: ``vantage sim`` as a subprocess on free ports, and a small
pymavlink client whose waits are in *sim* time (from the vehicle's stamps) with
a wall-clock guard. The process group is killed in ``finally``."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from vantage_shared.net import free_udp_port

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class SimProcess:
    def __init__(self, speed_factor: float, *extra: str):
        self.api_target = free_udp_port()
        self.api_port = free_udp_port()
        self.gcs_port = free_udp_port()
        cmd = [sys.executable, "-m", "vantage.cli", "sim", "--speed-factor", str(speed_factor),
               "--api-port", str(self.api_port), "--gcs-port", str(self.gcs_port),
               "--api-target", str(self.api_target), "--gcs-target", "0", "--headless", *extra]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True, text=True)

    def stop(self) -> str:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        return self.proc.stdout.read() if self.proc.stdout else ""


class Client:
    """pymavlink client on the API link. ``sim_s`` is the vehicle's clock as last seen."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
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
        t = m.get_type()
        self.last[t] = m
        if hasattr(m, "time_boot_ms"):
            self.sim_s = m.time_boot_ms / 1000.0
        if t == "STATUSTEXT":
            self.texts.append((self.sim_s, m.text))
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        return m

    def wait(self, pred, sim_s: float, wall_s: float = 60.0):
        """First message with ``pred(msg)`` true within ``sim_s`` of sim time (None if not)."""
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
        raise TimeoutError(f"wall-clock guard: {wall_s} s")

    def wait_type(self, msg_type: str, sim_s: float = 5.0, cond=None):
        return self.wait(lambda m: m.get_type() == msg_type and (cond is None or cond(m)), sim_s)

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

    def sample(self, msg_type: str, sim_s: float, fn):
        """Collect ``fn(msg)`` for every ``msg_type`` during ``sim_s`` of sim time."""
        out = []
        t0 = None
        while True:
            m = self._pump_once()
            if t0 is None and self.sim_s > 0:
                t0 = self.sim_s
            if m is not None and m.get_type() == msg_type:
                out.append(fn(m))
            if t0 is not None and self.sim_s - t0 >= sim_s:
                return out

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
        sp = SimProcess(speed_factor, *extra)
        client = Client(sp.api_target)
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
