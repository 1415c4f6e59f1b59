"""The MAVLink link of the companion: one pymavlink connection, a receive thread,
a 1 Hz heartbeat, and commands answered by COMMAND_ACK.

Connection strings are pymavlink's (``udpin:0.0.0.0:14540``, ``udpout:HOST:PORT``,
``tcp:HOST:PORT``, a ``.tlog`` file), so the same code runs against ``vantage sim``,
a replayed log or hardware. The companion identifies itself as
``MAV_TYPE_ONBOARD_CONTROLLER``, component 191 (``MAV_COMP_ID_ONBOARD_COMPUTER``)
of the vehicle's system.

::

    link = Link("udpin:0.0.0.0:14540")
    link.start()                               # receive thread + heartbeat
    link.wait_heartbeat(timeout_s=10)          # LinkTimeout if the vehicle is silent
    link.command(400, 1)                       # arm: CommandDenied / LinkTimeout on failure
    link.param("GF_ACTION")                    # read: PARAM_REQUEST_READ -> PARAM_VALUE
    link.param("GF_ACTION", 3)                 # set: PARAM_SET -> the value kept (3.0)
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 (signing, extensions) before pymavlink loads

from pymavlink import mavutil  # noqa: E402

from vantage_shared.mavlink_units import int32_to_param_float, param_float_to_int32  # noqa: E402

log = logging.getLogger(__name__)
mavlink = mavutil.mavlink

COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
}


class CompanionError(Exception):
    """Base of the companion's errors."""


class CommandDenied(CompanionError):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int | str, result: int):
        self.command = command
        self.result = int(result)
        name = RESULT_NAMES.get(self.result, str(self.result))
        super().__init__(f"command {command_name(command)} refused by the vehicle: {name}")


class ParamRejected(CompanionError):
    """The vehicle answered a PARAM_SET with another value than the one sent."""

    def __init__(self, name: str, wanted: float, kept: float):
        super().__init__(f"parameter {name}: set to {wanted:g}, the vehicle keeps {kept:g}")
        self.name, self.wanted, self.kept = name, wanted, kept


class LinkTimeout(CompanionError):
    """Nothing (or not the expected answer) came within ``seconds``."""

    def __init__(self, what: str, seconds: float):
        self.what = what
        self.seconds = float(seconds)
        super().__init__(f"no {what} within {self.seconds:.1f} s")


def command_name(command: int | str) -> str:
    if isinstance(command, str):
        return command
    entry = mavlink.enums["MAV_CMD"].get(int(command))
    return f"{entry.name} ({command})" if entry is not None else str(command)


Listener = Callable[[object], None]


class Link:
    """One MAVLink connection with a receive thread (see the module docstring).

    ``listeners`` get every message received (in the receive thread: keep them
    short). Sending is thread-safe. All timeouts here are wall-clock seconds.
    """

    def __init__(self, url: str, target_system: int = 1, target_component: int = 1,
                 source_system: int | None = None, signing_key: bytes | None = None,
                 heartbeat_hz: float = 1.0):
        self.url = url
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = target_system if source_system is None else source_system
        self.signing_key = signing_key
        self.heartbeat_hz = heartbeat_hz
        self.listeners: list[Listener] = []
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._acks: dict[int, tuple[int, float]] = {}  # command -> (result, wall time)
        # name -> (value, MAV_PARAM_TYPE, wall time) of the last PARAM_VALUE, INT32s decoded
        self._params: dict[str, tuple[float, int, float]] = {}
        self._last_heartbeat_wall: float | None = None
        self.vehicle_heartbeat = None  # the last HEARTBEAT of the target
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.conn = None
        self._open()

    # ------------------------------------------------------------ set-up

    def _open(self) -> None:
        self.conn = mavutil.mavlink_connection(self.url, source_system=self.source_system,
                                               source_component=COMPANION_COMPID,
                                               dialect="common", autoreconnect=True)
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True)

    @property
    def mav(self):
        return self.conn.mav

    @property
    def udp_port(self) -> int | None:
        """The local UDP port of a ``udpin:``/``udpout:`` link (for ``udpin:HOST:0``,
        the one the OS chose); None for other kinds of connection."""
        if not isinstance(self.conn, mavutil.mavudp):
            return None
        return self.conn.port.getsockname()[1]

    def start(self) -> Link:
        for name, target in (("rx", self._rx_loop), ("heartbeat", self._hb_loop)):
            t = threading.Thread(target=target, name=f"companion-link-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if self.conn is not None:
            self.conn.close()

    def reconnect(self) -> None:
        """Close and reopen the connection (a TCP link, a serial port); the
        receive thread picks up the new one."""
        log.warning("link %s: reconnecting", self.url)
        with self._send_lock:
            old = self.conn
            self._open()
        try:
            old.close()
        except OSError:
            pass

    # ------------------------------------------------------------ threads

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            conn = self.conn
            try:
                m = conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError) as err:  # socket closed under us, bad packet
                if self._stop.is_set():
                    return
                log.debug("link receive error: %s", err)
                time.sleep(0.05)
                continue
            if m is None:
                continue
            if m.get_type() == "BAD_DATA":
                continue
            self._handle(m)

    def _handle(self, m) -> None:
        t = m.get_type()
        src = m.get_srcSystem()
        if t == "HEARTBEAT" and src == self.target_system \
                and m.get_srcComponent() == self.target_component:
            self._last_heartbeat_wall = time.monotonic()
            self.vehicle_heartbeat = m
        elif t == "COMMAND_ACK" and src == self.target_system:
            if getattr(m, "target_component", 0) in (0, COMPANION_COMPID):
                with self._cond:
                    self._acks[m.command] = (m.result, time.monotonic())
                    self._cond.notify_all()
        elif t == "PARAM_VALUE" and src == self.target_system \
                and m.get_srcComponent() == self.target_component:
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(
                errors="replace")
            name = name.rstrip("\x00")
            value = m.param_value
            if m.param_type != mavlink.MAV_PARAM_TYPE_REAL32:
                value = float(param_float_to_int32(value))  # PX4 sends INT32s bytewise
            with self._cond:
                self._params[name] = (value, m.param_type, time.monotonic())
        for fn in list(self.listeners):
            try:
                fn(m)
            except Exception:  # a listener's bug must not kill the link
                log.exception("link listener failed on %s", t)
        with self._cond:
            self._cond.notify_all()

    def _hb_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz
        while not self._stop.is_set():
            self.send("heartbeat", mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                      mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
            self._stop.wait(period)

    # ------------------------------------------------------------ use

    def send(self, name: str, *args) -> None:
        """``send("heartbeat", ...)`` calls ``mav.heartbeat_send(...)`` under the send lock."""
        with self._send_lock:
            try:
                getattr(self.conn.mav, f"{name}_send")(*args)
            except OSError as err:  # no route yet (udpin before the first packet), closed
                log.debug("link send %s failed: %s", name, err)

    def heartbeat_age_s(self) -> float | None:
        """Wall seconds since the vehicle's last heartbeat (None: never heard)."""
        t = self._last_heartbeat_wall
        return None if t is None else time.monotonic() - t

    def wait_heartbeat(self, timeout_s: float = 10.0):
        """The vehicle's next heartbeat; :class:`LinkTimeout` if none comes."""
        start = time.monotonic()
        with self._cond:
            ok = self._cond.wait_for(lambda: self._last_heartbeat_wall is not None
                                     and self._last_heartbeat_wall >= start, timeout_s)
        if not ok:
            raise LinkTimeout(f"heartbeat from system {self.target_system} on {self.url}",
                              timeout_s)
        return self.vehicle_heartbeat

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait until ``predicate()`` holds, re-checked on every message received."""
        with self._cond:
            if not self._cond.wait_for(predicate, timeout_s):
                raise LinkTimeout(what, timeout_s)

    def command(self, command: int, *params: float, timeout_s: float = 0.5,
                retries: int = 8, done: Callable[[], bool] | None = None) -> None:
        """COMMAND_LONG ``command`` with up to 7 params; returns when ACCEPTED.

        Resent (``confirmation`` counting up) when no COMMAND_ACK comes within
        ``timeout_s``; raises :class:`CommandDenied` on any other result and
        :class:`LinkTimeout` after ``retries`` unanswered tries (8 × 0.5 s: on a
        link losing 20 % each way a try fails 36 % of the time, all 8 < 0.03 %). ``done()``: the
        command's effect is visible in telemetry — on a lossy link the first try
        may have worked and only its ACK was lost, so a retry refused because
        it is already done (take-off while climbing) counts as accepted.
        """
        if len(params) > 7:
            raise ValueError(f"a COMMAND_LONG has 7 params, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def send(attempt: int) -> None:
            self.send("command_long", self.target_system, self.target_component, command,
                      attempt, *p)

        self._command(command, send, timeout_s, retries, done)

    def command_int(self, command: int, frame: int, p1: float, p2: float, p3: float,
                    p4: float, x_dege7: int, y_dege7: int, z: float, timeout_s: float = 0.5,
                    retries: int = 8, done: Callable[[], bool] | None = None) -> None:
        """COMMAND_INT: as :meth:`command`, with the position as integers (lat/lon
        in degE7: centimetres, where COMMAND_LONG's float32 degrees are ~0.4 m)."""
        args = (float(p1), float(p2), float(p3), float(p4), int(x_dege7), int(y_dege7),
                float(z))

        def send(attempt: int) -> None:
            # COMMAND_INT has no confirmation field: a retry is the same message
            self.send("command_int", self.target_system, self.target_component, frame,
                      command, 0, 0, *args)

        self._command(command, send, timeout_s, retries, done)

    def param(self, name: str, value: float | None = None, timeout_s: float = 0.5,
              retries: int = 8) -> float:
        """The vehicle's parameter ``name``, read (``value`` None) or set.

        A read is PARAM_REQUEST_READ; a set needs the parameter's type (INT32
        or REAL32: PX4 takes an INT32 bytewise in the float field), so it reads
        the parameter first unless a PARAM_VALUE of it came before, then sends
        PARAM_SET. Either is answered by PARAM_VALUE, the value the vehicle
        now keeps: one other than ``value`` raises :class:`ParamRejected`
        (unknown names are never answered, so they end in :class:`LinkTimeout`).
        Resent after ``timeout_s`` without an answer, as :meth:`command` is.
        """
        if len(name.encode()) > 16:
            raise ValueError(f"parameter names have at most 16 characters: {name!r}")
        if value is not None and not math.isfinite(value):
            raise ValueError(f"parameter {name}: {value} is not a finite number")
        pid = name.encode()
        with self._cond:
            known = self._params.get(name)
        if value is None or known is None:
            kind, got = self._param_exchange(
                name, lambda: self.send("param_request_read", self.target_system,
                                        self.target_component, pid, -1), timeout_s, retries)
            if value is None:
                return got
        else:
            kind = known[1]  # a parameter's type does not change
        if kind != mavlink.MAV_PARAM_TYPE_REAL32:
            wire = int32_to_param_float(int(round(value)))
            want = float(int(round(value)))
        else:
            wire = want = float(value)
        _, kept = self._param_exchange(
            name, lambda: self.send("param_set", self.target_system, self.target_component,
                                    pid, wire, kind), timeout_s, retries)
        # REAL32 travels as a float32: compare at its precision
        if abs(kept - want) > 1e-6 * max(1.0, abs(want)):
            raise ParamRejected(name, want, kept)
        return kept

    def _param_exchange(self, name: str, send: Callable[[], None], timeout_s: float,
                        retries: int) -> tuple[int, float]:
        def answered(since: float) -> bool:
            return self._params.get(name, (0.0, 0, -1.0))[2] >= since

        for _ in range(retries):
            sent = time.monotonic()
            send()
            with self._cond:
                if self._cond.wait_for(lambda s=sent: answered(s), timeout_s):
                    value, kind, _ = self._params[name]
                    return kind, value
        raise LinkTimeout(f"PARAM_VALUE {name}", timeout_s * retries)

    def _command(self, command: int, send: Callable[[int], None], timeout_s: float,
                 retries: int, done: Callable[[], bool] | None) -> None:
        for attempt in range(retries):
            sent = time.monotonic()
            send(attempt)
            deadline = sent + timeout_s
            with self._cond:
                while True:
                    ack = self._acks.get(command)
                    if ack is not None and ack[1] >= sent:
                        result = ack[0]
                        if result == mavlink.MAV_RESULT_IN_PROGRESS:
                            deadline = time.monotonic() + timeout_s  # keep waiting
                            self._acks.pop(command, None)
                        elif result == mavlink.MAV_RESULT_ACCEPTED:
                            return
                        elif attempt > 0 and done is not None and done():
                            log.info("%s refused on retry but already done: accepted",
                                     command_name(command))
                            return
                        else:
                            raise CommandDenied(command, result)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
            if done is not None and done():
                return  # the ACK was lost, the effect is there
            log.info("no COMMAND_ACK for %s (try %d of %d)", command_name(command), attempt + 1,
                     retries)
        raise LinkTimeout(f"COMMAND_ACK for {command_name(command)} after {retries} tries",
                          retries * timeout_s)
