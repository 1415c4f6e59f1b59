"""The MAVLink mission protocol (upload, download, clear, set current), as PX4.

A mixin of :class:`flightsim.mavlink.endpoint.MavlinkEndpoint`: it uses the
endpoint's ``commander``, ``_encoder``, ``_send`` and ``_for_us``. Uploads are
driven by MISSION_REQUEST_INT with retries timed in sim time; items are checked
with :func:`flightsim.autopilot.auto_mission.validate_item` and the whole list is handed to the
commander only once complete. Fence and rally lists are answered empty.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from flightsim.autopilot.auto_mission import FRAMES_INT, MissionError, MissionItem, validate_item
from flightsim.autopilot.commander import WARNING
from flightsim.mavlink.transport import MavlinkInstance
from vantage_shared.mavlink_units import deg_to_dege7, dege7_to_deg

MISSION_RETRY_US = 1_500_000
MISSION_MAX_RETRIES = 5


@dataclass
class _Transfer:
    """A mission upload in progress (client → vehicle)."""

    peer: tuple[int, int]
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_us: int = 0
    retries: int = 0


class MissionProtocolMixin:
    _transfer: _Transfer | None = None
    _mission_link = None

    def _on_mission_count(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        peer = (m.get_srcSystem(), m.get_srcComponent())
        mtype = getattr(m, "mission_type", 0)
        if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
            result = mavlink.MAV_MISSION_ACCEPTED if m.count == 0 else \
                mavlink.MAV_MISSION_UNSUPPORTED
            self._mission_ack(link, peer, result, mtype)
            return
        if m.count == 0:
            self._transfer = None
            self.commander.set_mission([])
            self._mission_ack(link, peer, mavlink.MAV_MISSION_ACCEPTED)
            return
        if m.count > 1000:
            self._mission_ack(link, peer, mavlink.MAV_MISSION_NO_SPACE)
            return
        self._transfer = _Transfer(peer, m.count)
        self._request_item(link, 0)

    def _request_item(self, link: MavlinkInstance, seq: int) -> None:
        t = self._transfer
        t.last_request_us = self.commander.now_us
        self._mission_link = link
        self._send(link, self._encoder.mission_request_int_encode(t.peer[0], t.peer[1], seq))

    def _mission_retry(self, now: int) -> None:
        t = self._transfer
        if t is None or now - t.last_request_us < MISSION_RETRY_US:
            return
        if t.retries >= MISSION_MAX_RETRIES:
            self._transfer = None
            self._mission_ack(self._mission_link, t.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            return
        t.retries += 1
        self._request_item(self._mission_link, len(t.items))

    def _on_mission_item(self, link: MavlinkInstance, m) -> None:
        t = self._transfer
        if t is None or not self._for_us(m) or getattr(m, "mission_type", 0) != 0:
            return
        if m.seq != len(t.items):
            return  # a duplicate or out of order: the pending request stands
        item = MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1,
                           m.param2, m.param3, m.param4, m.x, m.y, m.z)
        if m.get_type() == "MISSION_ITEM" and m.frame in FRAMES_INT:
            item = MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1,
                               m.param2, m.param3, m.param4, deg_to_dege7(m.x),
                               deg_to_dege7(m.y), m.z)
        try:
            validate_item(item)
        except MissionError as err:
            self._transfer = None
            self.commander.say(WARNING, str(err))
            self._mission_ack(link, t.peer, err.result)
            return
        t.items.append(item)
        t.retries = 0
        if len(t.items) < t.count:
            self._request_item(link, len(t.items))
            return
        self._transfer = None
        self.commander.set_mission(t.items)
        self._mission_ack(link, t.peer, mavlink.MAV_MISSION_ACCEPTED)

    def _mission_ack(self, link: MavlinkInstance, peer, result: int, mtype: int = 0) -> None:
        self._send(link, self._encoder.mission_ack_encode(peer[0], peer[1], result, mtype))

    def _on_mission_request_list(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", 0)
        n = len(self.commander.mission_items) if mtype == 0 else 0
        self._send(link, self._encoder.mission_count_encode(m.get_srcSystem(),
                                                            m.get_srcComponent(), n, mtype))

    def _on_mission_request_int(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        items = self.commander.mission_items
        peer = (m.get_srcSystem(), m.get_srcComponent())
        if getattr(m, "mission_type", 0) != 0 or not 0 <= m.seq < len(items):
            self._mission_ack(link, peer, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                              getattr(m, "mission_type", 0))
            return
        it = items[m.seq]
        x, y = it.x, it.y
        if m.get_type() == "MISSION_REQUEST_INT":
            if it.frame not in FRAMES_INT and isinstance(x, float):
                x, y = deg_to_dege7(x), deg_to_dege7(y)
            msg = self._encoder.mission_item_int_encode(
                peer[0], peer[1], it.seq, it.frame, it.command,
                1 if it.seq == self.commander.mission_current else 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, int(x), int(y), it.z)
        else:
            if it.frame in FRAMES_INT:
                x, y = dege7_to_deg(x), dege7_to_deg(y)
            msg = self._encoder.mission_item_encode(
                peer[0], peer[1], it.seq, it.frame, it.command,
                1 if it.seq == self.commander.mission_current else 0, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, float(x), float(y), it.z)
        self._send(link, msg)

    def _on_mission_clear_all(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        if getattr(m, "mission_type", 0) == 0:
            self.commander.set_mission([])
        self._mission_ack(link, (m.get_srcSystem(), m.get_srcComponent()),
                          mavlink.MAV_MISSION_ACCEPTED, getattr(m, "mission_type", 0))

    def _on_mission_set_current(self, link: MavlinkInstance, m) -> None:
        if not self._for_us(m):
            return
        self.commander.set_mission_current(m.seq)
        self._last_mission_current = None  # re-announce MISSION_CURRENT

