"""The autopilot's MAVLink 2 endpoint over UDP, PX4 conventions.

:class:`MavlinkEndpoint` owns the sockets (one :class:`MavlinkInstance` per PX4 MAVLink
instance: the offboard-API link and the ground-station link), parses what
arrives with pymavlink (robust parsing: bad packets become counted drops,
never exceptions), dispatches messages to handler tables, answers commands
with COMMAND_ACK, streams telemetry at sim-time rates, and writes every
message in and out to a ``.tlog``.

It never steps the vehicle: the SITL loop calls :meth:`poll` (read and
handle) and :meth:`send_due` (telemetry whose sim time has come) between
physics chunks. :meth:`handle_datagram` is the same path without a socket,
used by the fuzz test.

Sockets, signing and the ``.tlog`` live in :mod:`flightsim.mavlink.transport`, the
mission protocol in :mod:`flightsim.mavlink.mission_protocol`, the messages themselves
in :mod:`flightsim.mavlink.telemetry`, unit conversions in :mod:`vantage_shared.mavlink_units`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from flightsim.autopilot.commander import WARNING, Commander, Result, Verdict
from flightsim.autopilot.offboard import global_int_setpoint, local_ned_setpoint
from flightsim.autopilot.params import ParamError
from flightsim.mavlink import telemetry
from flightsim.mavlink.mission_protocol import MissionProtocolMixin
from flightsim.mavlink.transport import MavlinkInstance, TlogWriter
from vantage_shared.mavlink_dialect import MAVLink_protocol_version_message
from vantage_shared.mavlink_units import (
    INT32_MAX,
    dege7_to_deg,
    int32_to_param_float,
    param_float_to_int32,
)
from vantage_shared.px4_modes import FlightMode, mode_from_custom_mode, mode_from_main_sub
from vantage_shared.statustext import statustext_chunks

log = logging.getLogger(__name__)

PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0, FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
MAX_DATAGRAMS_PER_POLL = 2000


@dataclass
class Counters:
    """What arrived, per kind; reported by the fuzz test and the SITL log."""

    datagrams: int = 0
    messages: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    malformed: int = 0
    truncated: int = 0
    unknown: int = 0
    rejected_setpoints: int = 0
    handler_errors: int = 0
    sent: int = 0
    send_errors: int = 0

    @property
    def rx_errors(self) -> int:
        return self.bad_crc + self.bad_signature + self.malformed + self.truncated


Handler = Callable[["MavlinkEndpoint", MavlinkInstance, object], None]


class MavlinkEndpoint(MissionProtocolMixin):
    """See the module docstring. ``links`` are built by :func:`px4_links`."""

    def __init__(self, commander: Commander, links: list[MavlinkInstance], *, sysid: int = 1,
                 compid: int = 1, uid: int = 1, tlog: str | Path | None = None,
                 epoch_us: int | None = None):
        self.commander = commander
        self.links = links
        self.sysid = sysid
        self.compid = compid
        self.uid = uid
        self.counters = Counters()
        self.epoch_us = int(time.time() * 1e6) if epoch_us is None else epoch_us
        self.tlog = TlogWriter(tlog) if tlog else None
        self.ctx = telemetry.TelemetryContext(commander, self.epoch_us)
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._transfer = None
        self._mission_link: MavlinkInstance = links[0] if links else None  # type: ignore[assignment]
        self._last_reject_text_us = -10**12
        self._statustext_id = 0  # a long text's chunks share the next one
        self._last_mission_current: tuple | None = None

    # ------------------------------------------------------------ sending

    def _send(self, link: MavlinkInstance, msg, dest: tuple[str, int] | None = None) -> None:
        buf = msg.pack(link.tx)
        link.tx.seq = (link.tx.seq + 1) % 256
        if self.tlog is not None:
            self.tlog.write(self.epoch_us + self.commander.now_us, buf)
        dests = (dest,) if dest is not None else link.destinations()
        for addr in dests:
            try:
                link.sock.sendto(buf, addr)
                self.counters.sent += 1
            except OSError:
                self.counters.send_errors += 1

    def broadcast(self, msg) -> None:
        for link in self.links:
            self._send(link, msg)

    def send_due(self) -> None:
        """Send queued events (STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT on
        change), then every stream whose sim-time interval has elapsed: events first,
        so a periodic MISSION_CURRENT never overtakes the ITEM_REACHED it reflects."""
        now = self.commander.now_us
        self._send_events()
        ctx = self.ctx
        ctx.rx_errors = self.counters.rx_errors
        built: dict[str, object] = {}
        enc = self._encoder
        for link in self.links:
            due = link.next_due_us
            for name, interval in link.intervals_us.items():
                if interval <= 0 or now < due[name]:
                    continue
                nxt = due[name] + interval
                due[name] = nxt if nxt > now else now + interval
                msg = built.get(name)
                if msg is None:
                    msg = telemetry.BUILDERS[name](enc, ctx)
                    if msg is None:
                        continue
                    built[name] = msg
                self._send(link, msg)
        self._mission_retry(now)

    def _send_events(self) -> None:
        c = self.commander
        enc = self._encoder
        while c.messages:
            severity, text = c.messages.popleft()
            self._statustext_id = self._statustext_id % 65535 + 1
            for chunk, text_id, seq in statustext_chunks(text, self._statustext_id):
                self.broadcast(enc.statustext_encode(severity, chunk, text_id, seq))
        while c.mission_reached:
            self.broadcast(enc.mission_item_reached_encode(c.mission_reached.popleft()))
        key = (c.mission_current, len(c.mission_items), c.mission_finished, c.mode)
        if key != self._last_mission_current:
            self._last_mission_current = key
            self.broadcast(telemetry.mission_current(enc, self.ctx))

    # ------------------------------------------------------------ receiving

    def poll(self) -> int:
        """Read and handle every datagram waiting on every link; return how many."""
        n = 0
        for link in self.links:
            for _ in range(MAX_DATAGRAMS_PER_POLL):
                try:
                    data, addr = link.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.counters.send_errors += 1  # e.g. ICMP port unreachable
                    break
                self.handle_datagram(data, addr, link)
                n += 1
        return n

    def handle_datagram(self, data: bytes, addr: tuple[str, int], link: MavlinkInstance) -> None:
        """Parse one UDP datagram; handle each good message; count every bad one."""
        c = self.counters
        c.datagrams += 1
        rx = link.rx
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raising on garbage must not escape
            msgs = []
            c.malformed += 1
        if rx.buf_len() > 0:
            c.truncated += 1  # an incomplete packet at the end of the datagram
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                reason = str(getattr(m, "reason", ""))
                if "CRC" in reason:
                    c.bad_crc += 1
                elif "signature" in reason:
                    c.bad_signature += 1
                else:
                    c.malformed += 1
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                c.unknown += 1
                continue
            c.messages += 1
            link.peers[addr] = self.commander.now_us
            if self.tlog is not None:  # what came in, packet by packet, as it was
                self.tlog.write(self.epoch_us + self.commander.now_us, m.get_msgbuf())
            handler = HANDLERS.get(m.get_type())
            if handler is None:
                continue
            try:
                handler(self, link, m)
            except Exception:  # noqa: BLE001 - one bad message never stops the vehicle
                c.handler_errors += 1
                log.exception("handling %s", m.get_type())

    def _for_us(self, m, comp_field: str = "target_component") -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, comp_field, 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def close(self) -> None:
        for link in self.links:
            link.close()
        if self.tlog is not None:
            self.tlog.close()

    # ------------------------------------------------------------ handlers

    def _on_heartbeat(self, link: MavlinkInstance, m) -> None:
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:  # a GCS or companion, not a vehicle
            self.commander.link_heartbeat()

    def _on_command_long(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self._command(link, m, m.command, p, frame=None)

    def _on_command_int(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        def coord(v):
            return math.nan if v == INT32_MAX else dege7_to_deg(v)
        p = [m.param1, m.param2, m.param3, m.param4, coord(m.x), coord(m.y), m.z]
        self._command(link, m, m.command, p, frame=m.frame)

    def _command(self, link: MavlinkInstance, m, command: int, p: list[float],
                 frame: int | None) -> None:
        handler = COMMANDS.get(command)
        if handler is None:
            verdict = Verdict(Result.UNSUPPORTED)
        elif any(math.isinf(v) for v in p):
            # NaN means "unset" in MAVLink; an infinity is never a valid argument
            self.commander.say(WARNING, f"Command {command} rejected: infinite parameter")
            verdict = Verdict(Result.DENIED, "infinite parameter")
        else:
            try:
                verdict = handler(self, link, p, frame, m)
            except (ValueError, OverflowError) as err:
                self.commander.say(WARNING, f"Command {command} rejected: {err}")
                verdict = Verdict(Result.DENIED, str(err))
        ack = self._encoder.command_ack_encode(command, int(verdict.result), 0, 0,
                                               m.get_srcSystem(), m.get_srcComponent())
        self._send(link, ack)

    def _on_set_mode(self, link: MavlinkInstance, m) -> None:
        if m.target_system not in (0, self.sysid):
            return
        mode = mode_from_custom_mode(m.custom_mode) if m.base_mode & 1 else None
        if mode is None:
            self.commander.say(WARNING, f"Unknown mode {m.custom_mode:#x}")
            return
        self.commander.set_mode(mode)

    def _on_set_position_target_local_ned(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        s = self.commander.state
        try:
            sp = local_ned_setpoint(m.coordinate_frame, m.type_mask, (m.x, m.y, m.z),
                                    (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw,
                                    m.yaw_rate, s.pos_ned_m, s.yaw_rad)
        except ValueError as err:
            self._reject_setpoint(err)
            return
        self.commander.offboard_setpoint(sp)

    def _on_set_position_target_global_int(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        try:
            sp = global_int_setpoint(m.coordinate_frame, m.type_mask, m.lat_int, m.lon_int,
                                     m.alt, (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw,
                                     m.yaw_rate, self.commander.sim.fdm.frame)
        except ValueError as err:
            self._reject_setpoint(err)
            return
        self.commander.offboard_setpoint(sp)

    def _reject_setpoint(self, err: Exception) -> None:
        self.counters.rejected_setpoints += 1
        now = self.commander.now_us
        if now - self._last_reject_text_us >= 1_000_000:  # one STATUSTEXT per sim second
            self._last_reject_text_us = now
            self.commander.say(WARNING, f"Offboard setpoint rejected: {err}")

    # ---- parameters

    def _param_value(self, link: MavlinkInstance, name: str) -> None:
        t = self.commander.params
        spec = t.specs[name]
        v = t[name]
        wire = int32_to_param_float(int(v)) if spec.is_int else float(v)
        self._send(link, self._encoder.param_value_encode(name.encode(), wire, spec.mav_type,
                                                          len(t), t.index(name)))

    def _on_param_request_list(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        for name in self.commander.params.names:
            self._param_value(link, name)

    def _on_param_request_read(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        t = self.commander.params
        name = _param_name(m.param_id)
        if m.param_index >= 0:
            try:
                name = t.name_at(m.param_index)
            except ParamError:
                return
        if name in t:
            self._param_value(link, name)

    def _on_param_set(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        t = self.commander.params
        name = _param_name(m.param_id)
        if name not in t:
            self.commander.say(WARNING, f"Parameter {name} unknown")
            return
        spec = t.specs[name]
        value = m.param_value
        if spec.is_int and m.param_type != mavlink.MAV_PARAM_TYPE_REAL32:
            value = param_float_to_int32(value)  # bytewise INT32
        try:
            t.set(name, value)
        except ParamError as err:
            self.commander.say(WARNING, f"Parameter rejected: {err}")
        self._param_value(link, name)  # the value now in force, changed or not

    # ------------------------------------------------------------ commands

    def _alt_amsl(self, alt: float, frame: int | None) -> float:
        """COMMAND_LONG altitudes are AMSL (PX4); COMMAND_INT follows its frame."""
        if frame in (3, 6, 10, 11):
            return self.commander.sim.fdm.frame.alt_m + alt
        return alt

    def _target_ned(self, p: list[float], frame: int | None):
        """(lat, lon, alt) from params 5-7 to NED; NaN (or 0, 0) keeps the current value."""
        c = self.commander
        cur = c.state.pos_ned_m
        lat, lon, alt = p[4], p[5], p[6]
        if frame not in (None, 0, 3, 5, 6, 10, 11):
            raise ValueError(f"frame {frame} not supported")
        f = c.sim.fdm.frame
        have_ll = math.isfinite(lat) and math.isfinite(lon) and not (lat == 0 and lon == 0)
        if have_ll and not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError("latitude/longitude out of range")
        amsl = self._alt_amsl(alt, frame) if math.isfinite(alt) else c.state.alt_m
        if have_ll:
            n, e, d = f.to_ned(lat, lon, amsl)
        else:
            n, e = cur[0], cur[1]
            d = f.to_ned(f.lat_deg, f.lon_deg, amsl)[2]
        return (n, e, d)

    def _cmd_arm(self, link, p, frame, m) -> Verdict:
        force = int(p[1]) == 21196 if math.isfinite(p[1]) else False
        if p[0] == 1.0:
            return self.commander.arm(force)
        if p[0] == 0.0:
            return self.commander.disarm(force)
        return Verdict(Result.DENIED, "param1 must be 0 or 1")

    def _cmd_takeoff(self, link, p, frame, m) -> Verdict:
        alt = self._alt_amsl(p[6], frame) if math.isfinite(p[6]) else None
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
        return self.commander.takeoff(alt, yaw)

    def _cmd_land(self, link, p, frame, m) -> Verdict:
        return self.commander.land()

    def _cmd_rtl(self, link, p, frame, m) -> Verdict:
        return self.commander.return_to_launch()

    def _cmd_set_mode(self, link, p, frame, m) -> Verdict:
        if not all(math.isfinite(v) for v in p[:3]):
            return Verdict(Result.DENIED, "mode not finite")
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Verdict(Result.UNSUPPORTED, "only PX4 custom modes")
        mode = mode_from_main_sub(int(p[1]), int(p[2]))
        if mode is None:
            return Verdict(Result.DENIED, f"unknown mode {int(p[1])}/{int(p[2])}")
        return self.commander.set_mode(mode)

    def _cmd_orbit(self, link, p, frame, m) -> Verdict:
        c = self.commander
        centre = None
        if any(math.isfinite(v) for v in p[4:7]):
            centre = self._target_ned(p, frame)
        elif c.orbit is None:
            centre = c.state.pos_ned_m
        speed = p[1] if math.isfinite(p[1]) else None
        yb = int(p[2]) if math.isfinite(p[2]) else -1
        return c.orbit_start(centre, p[0], speed, yb)

    def _cmd_reposition(self, link, p, frame, m) -> Verdict:
        target = self._target_ned(p, frame)
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
        return self.commander.reposition(target, yaw, speed)

    def _cmd_mission_start(self, link, p, frame, m) -> Verdict:
        c = self.commander
        if math.isfinite(p[0]) and p[0] >= 0 and c.mission_items:
            v = c.set_mission_current(int(p[0]))
            if not v.ok:
                return v
        return c.set_mode(FlightMode.MISSION)

    def _cmd_set_mission_current(self, link, p, frame, m) -> Verdict:
        if not math.isfinite(p[0]):
            return Verdict(Result.DENIED)
        v = self.commander.set_mission_current(int(p[0]))
        self._last_mission_current = None
        return v

    def _cmd_change_speed(self, link, p, frame, m) -> Verdict:
        if p[1] == -1.0:
            return Verdict(Result.ACCEPTED)  # MAVLink: -1 means no change
        return self.commander.change_speed(p[1])  # air or ground speed: the same here

    def _cmd_set_message_interval(self, link, p, frame, m) -> Verdict:
        name = telemetry.STREAM_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None:
            return Verdict(Result.UNSUPPORTED)
        interval = p[1]
        if not math.isfinite(interval) or interval > INT32_MAX:
            return Verdict(Result.DENIED, "interval not an int32 of µs")
        if name == "HEARTBEAT" and interval < 0:
            return Verdict(Result.DENIED, "the heartbeat keeps the link alive")
        if interval == 0:
            link.intervals_us[name] = link.default_intervals_us[name]
        elif interval < 0:
            link.intervals_us[name] = -1
        else:
            link.intervals_us[name] = max(int(interval), 1000)  # at most 1 kHz
        link.next_due_us[name] = self.commander.now_us
        return Verdict(Result.ACCEPTED)

    def _cmd_get_message_interval(self, link, p, frame, m) -> Verdict:
        if not (math.isfinite(p[0]) and 0 <= p[0] <= 65535):
            return Verdict(Result.DENIED, "message id out of range")
        msg_id = int(p[0])
        name = telemetry.STREAM_BY_ID.get(msg_id)
        interval = 0 if name is None else link.intervals_us[name]
        self._send(link, self._encoder.message_interval_encode(msg_id, interval))
        return Verdict(Result.ACCEPTED)

    def _cmd_request_message(self, link, p, frame, m) -> Verdict:
        if not math.isfinite(p[0]):
            return Verdict(Result.DENIED)
        msg_id = int(p[0])
        msg = self._one_off(msg_id)
        if msg is None:
            return Verdict(Result.UNSUPPORTED)
        self._send(link, msg)
        return Verdict(Result.ACCEPTED)

    def _one_off(self, msg_id: int):
        enc = self._encoder
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        if msg_id == 300:
            return MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)
        cam = self.commander.camera_info
        if msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION:
            return None if cam is None else enc.camera_information_encode(
                **cam.camera_information())
        if msg_id == mavlink.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION:
            return None if cam is None else enc.video_stream_information_encode(
                **cam.video_stream_information())
        name = telemetry.STREAM_BY_ID.get(msg_id)
        if name is not None:
            return telemetry.BUILDERS[name](enc, self.ctx)
        return None

    def autopilot_version(self):
        return self._encoder.autopilot_version_encode(
            CAPABILITIES, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.uid)

    def _cmd_request_autopilot_caps(self, link, p, frame, m) -> Verdict:
        self._send(link, self.autopilot_version())
        return Verdict(Result.ACCEPTED)

    def _cmd_request_protocol_version(self, link, p, frame, m) -> Verdict:
        self._send(link, self._one_off(300))
        return Verdict(Result.ACCEPTED)

    def _cmd_request_camera_information(self, link, p, frame, m) -> Verdict:
        msg = self._one_off(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        if msg is None:
            return Verdict(Result.UNSUPPORTED)
        self._send(link, msg)
        return Verdict(Result.ACCEPTED)

    def _cmd_gimbal_pitchyaw(self, link, p, frame, m) -> Verdict:
        pitch = math.radians(p[0]) if math.isfinite(p[0]) else None
        yaw = math.radians(p[1]) if math.isfinite(p[1]) else None
        return self.commander.set_gimbal(pitch, yaw)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


HANDLERS: dict[str, Handler] = {
    "HEARTBEAT": MavlinkEndpoint._on_heartbeat,
    "COMMAND_LONG": MavlinkEndpoint._on_command_long,
    "COMMAND_INT": MavlinkEndpoint._on_command_int,
    "SET_MODE": MavlinkEndpoint._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkEndpoint._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": MavlinkEndpoint._on_set_position_target_global_int,
    "PARAM_REQUEST_LIST": MavlinkEndpoint._on_param_request_list,
    "PARAM_REQUEST_READ": MavlinkEndpoint._on_param_request_read,
    "PARAM_SET": MavlinkEndpoint._on_param_set,
    "MISSION_COUNT": MavlinkEndpoint._on_mission_count,
    "MISSION_ITEM_INT": MavlinkEndpoint._on_mission_item,
    "MISSION_ITEM": MavlinkEndpoint._on_mission_item,
    "MISSION_REQUEST_LIST": MavlinkEndpoint._on_mission_request_list,
    "MISSION_REQUEST_INT": MavlinkEndpoint._on_mission_request_int,
    "MISSION_REQUEST": MavlinkEndpoint._on_mission_request_int,
    "MISSION_CLEAR_ALL": MavlinkEndpoint._on_mission_clear_all,
    "MISSION_SET_CURRENT": MavlinkEndpoint._on_mission_set_current,
}

COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: MavlinkEndpoint._cmd_arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: MavlinkEndpoint._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: MavlinkEndpoint._cmd_land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: MavlinkEndpoint._cmd_rtl,
    mavlink.MAV_CMD_DO_SET_MODE: MavlinkEndpoint._cmd_set_mode,
    mavlink.MAV_CMD_DO_ORBIT: MavlinkEndpoint._cmd_orbit,
    mavlink.MAV_CMD_DO_REPOSITION: MavlinkEndpoint._cmd_reposition,
    mavlink.MAV_CMD_MISSION_START: MavlinkEndpoint._cmd_mission_start,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: MavlinkEndpoint._cmd_change_speed,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: MavlinkEndpoint._cmd_set_mission_current,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: MavlinkEndpoint._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: MavlinkEndpoint._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: MavlinkEndpoint._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MavlinkEndpoint._cmd_request_autopilot_caps,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: MavlinkEndpoint._cmd_request_protocol_version,
    mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION: MavlinkEndpoint._cmd_request_camera_information,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: MavlinkEndpoint._cmd_gimbal_pitchyaw,
}


