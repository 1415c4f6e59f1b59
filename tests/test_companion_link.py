"""companion.link / companion.vehicle against a scripted fake autopilot over UDP:
ACCEPTED returns, a refusal raises CommandDenied, silence raises LinkTimeout after
the retries; heartbeats as an onboard controller; pilot override detection."""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil
from waits import wait_for

from companion.link import COMPANION_COMPID, CommandDenied, Link, LinkTimeout
from companion.vehicle import PilotOverride, Vehicle
from vantage_shared.px4_modes import landed_state_name, mode_name
from vantage_shared.statustext import StatustextAssembler, statustext_chunks

mavlink = mavutil.mavlink
OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)


class FakeAutopilot:
    """Sends heartbeats (sysid 1, compid 1) and answers COMMAND_LONG per ``results``
    (command -> MAV_RESULT; a command not in it gets no answer at all)."""

    def __init__(self, port: int, results: dict[int, int]):
        """Talks to the companion's link bound on ``port``."""
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1, dialect="common")
        self.results = results
        self.received: list = []
        self.custom_mode = HOLD
        self.silent = False  # stop sending heartbeats (a lost link)
        self.lose_first_ack = False  # the first try's ACK is lost on the way back
        # a clock: LOCAL_POSITION_NED with time_boot_ms at this many times wall time
        self.clock_rate: float | None = None
        # DO_SET_MODE: accepted; from this request on (1 = the first) the mode changes
        self.mode_from_request = 1
        self.mode_requests = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        last_hb = 0.0
        t0 = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self.clock_rate:
                self.conn.mav.local_position_ned_send(int((now - t0) * 1000 * self.clock_rate),
                                                      0.0, 0.0, -5.0, 0.0, 0.0, 0.0)
            if now - last_hb > 0.1 and not self.silent:
                last_hb = now
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR,
                                             mavlink.MAV_AUTOPILOT_PX4,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             self.custom_mode, mavlink.MAV_STATE_STANDBY)
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None:
                continue
            self.received.append(m)
            if m.get_type() == "COMMAND_LONG" and self.lose_first_ack and m.confirmation == 0:
                continue
            if (m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE
                    and m.confirmation == 0
                    and self.results.get(m.command) == mavlink.MAV_RESULT_ACCEPTED):
                self.mode_requests += 1
                if self.mode_requests >= self.mode_from_request:
                    self.custom_mode = (int(m.param2) << 16) | (int(m.param3) << 24)
            if m.get_type() == "COMMAND_LONG" and m.command in self.results:
                self.conn.mav.command_ack_send(m.command, self.results[m.command], 0, 0,
                                               m.get_srcSystem(), m.get_srcComponent())

    def got(self, msg_type: str) -> list:
        return [m for m in list(self.received) if m.get_type() == msg_type]

    def wait_got(self, msg_type: str, n: int, timeout_s: float = 5.0) -> list:
        """The ``msg_type`` messages received once there are at least ``n``."""
        wait_for(lambda: len(self.got(msg_type)) >= n, timeout_s,
                 f"{n} {msg_type} at the fake autopilot (got {len(self.got(msg_type))})")
        return self.got(msg_type)

    def close(self):
        self._stop.set()
        self.thread.join(2)
        self.conn.close()


def flush(link: Link, ap: FakeAutopilot) -> None:
    """Everything the link sent so far has reached ``ap``: a marker sent now
    arrives after it (UDP on loopback keeps one socket's order)."""
    n = len(ap.got("STATUSTEXT"))
    link.send("statustext", mavlink.MAV_SEVERITY_DEBUG, b"flush", 0, 0)
    ap.wait_got("STATUSTEXT", n + 1)


@pytest.fixture
def pair():
    made = []

    def make(results):
        # the link binds first, on a port the OS picks; the autopilot sends to it
        link = Link("udpin:127.0.0.1:0", heartbeat_hz=10.0).start()
        ap = FakeAutopilot(link.udp_port, results)
        made.append((link, ap))
        link.wait_heartbeat(5.0)
        return link, ap

    try:
        yield make
    finally:
        for link, ap in made:
            link.close()
            ap.close()


def test_accepted_command_returns_and_heartbeats_say_onboard_controller(pair):
    link, ap = pair({400: mavlink.MAV_RESULT_ACCEPTED})
    link.command(400, 1, timeout_s=1.0)
    hbs = ap.wait_got("HEARTBEAT", 1)
    assert hbs[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hbs[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hbs[0].get_srcComponent() == COMPANION_COMPID
    cmds = [m for m in ap.received if m.get_type() == "COMMAND_LONG"]
    assert len(cmds) == 1 and cmds[0].param1 == 1 and cmds[0].target_system == 1


def test_denied_command_raises_command_denied(pair):
    link, _ = pair({176: mavlink.MAV_RESULT_DENIED})
    with pytest.raises(CommandDenied) as err:
        link.command(176, 1, 6, 0, timeout_s=1.0)
    assert err.value.command == 176 and err.value.result == mavlink.MAV_RESULT_DENIED
    assert "DO_SET_MODE" in str(err.value) and "DENIED" in str(err.value)


def test_unanswered_command_is_retried_then_link_timeout(pair):
    link, ap = pair({})
    t0 = time.monotonic()
    with pytest.raises(LinkTimeout) as err:
        link.command(21, timeout_s=0.3, retries=3)
    # it waited out each try (a wait is never shorter than asked, however loaded
    # the machine; how much longer it took is not this test's business)
    assert time.monotonic() - t0 >= 0.9
    assert err.value.seconds == pytest.approx(0.9)
    assert "COMMAND_ACK for MAV_CMD_NAV_LAND" in err.value.what
    # all three were sent before it gave up (UDP on loopback keeps their order)
    tries = ap.wait_got("COMMAND_LONG", 3)
    assert [m.confirmation for m in tries] == [0, 1, 2]


def test_silent_vehicle_is_a_link_timeout():
    link = Link("udpin:127.0.0.1:0").start()
    try:
        with pytest.raises(LinkTimeout, match="heartbeat from system 1"):
            link.wait_heartbeat(0.3)
    finally:
        link.close()


def test_a_bad_parameter_is_refused_before_anything_is_sent():
    link = Link("udpin:127.0.0.1:0")
    try:
        for value in (math.nan, math.inf):
            with pytest.raises(ValueError, match="GF_MAX_HOR_DIST: .* not a finite number"):
                link.param("GF_MAX_HOR_DIST", value)
        with pytest.raises(ValueError, match="at most 16 characters"):
            link.param("GF_MAX_HOR_DIST_TOO_LONG")
    finally:
        link.close()


def test_mode_names_follow_px4_custom_mode():
    assert mode_name(OFFBOARD) == "OFFBOARD"
    assert mode_name(HOLD) == "HOLD"
    assert mode_name((4 << 16) | (6 << 24)) == "LAND"
    assert mode_name(99 << 16).startswith("UNKNOWN")
    assert mode_name((4 << 16) | (1 << 24)) == "READY"
    assert mode_name((6 << 16) | (3 << 24)) == "OFFBOARD"  # a stray sub-mode is ignored
    assert landed_state_name(1) == "ON_GROUND" and landed_state_name(4) == "LANDING"
    assert landed_state_name(99) == "99"


def test_pilot_override_stops_the_streamer_and_yields(pair):
    link, ap = pair({176: mavlink.MAV_RESULT_ACCEPTED})
    veh = Vehicle(link)
    veh.wait_until(lambda: veh.tm.mode == "HOLD", 2.0, "hold", check=False)
    veh.tm.pos_ned_m = (0.0, 0.0, -5.0)
    veh.streamer.set((0.0, 0.0, -5.0), 0.0)
    veh.streamer.start()
    veh._owns_offboard = True  # as after start_offboard()
    ap.custom_mode = OFFBOARD
    veh.wait_until(lambda: veh.tm.mode == "OFFBOARD", 2.0, "offboard", check=False)
    assert veh.override is None
    ap.custom_mode = HOLD  # a ground station switches to Hold
    veh.wait_until(lambda: veh.override is not None, 2.0, "override", check=False)
    assert "left OFFBOARD for HOLD" in veh.override
    n = len(ap.got("SET_POSITION_TARGET_LOCAL_NED"))
    # the streamer's thread has ended, so nothing more can come from it; what it
    # sent has all arrived once a marker sent now has: at most one was in flight
    assert not veh.streamer.running
    flush(link, ap)
    assert len(ap.got("SET_POSITION_TARGET_LOCAL_NED")) <= n + 1
    with pytest.raises(PilotOverride):
        veh.goto((5.0, 0.0, -5.0))


def test_offboard_accepted_but_never_shown_is_asked_again(pair, caplog):
    # a lossy link: the first OFFBOARD request is ACCEPTED, yet no heartbeat ever
    # shows it (they were lost, or a gap in the stream sent the vehicle to Hold)
    link, ap = pair({mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_ACCEPTED})
    ap.clock_rate, ap.mode_from_request = 10.0, 2
    veh = Vehicle(link)
    veh.wait_until(lambda: veh.tm.pos_ned_m is not None, 5.0, "position", check=False)
    veh.start_offboard()
    assert veh.tm.mode == "OFFBOARD" and veh.streamer.running
    assert ap.mode_requests == 2
    assert "OFFBOARD not engaged" in caplog.text and "mode HOLD" in caplog.text
    veh.streamer.stop()
    # never shown at all: three tries, then the error, the stream stopped
    link2, ap2 = pair({mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_ACCEPTED})
    ap2.clock_rate, ap2.mode_from_request = 10.0, 99
    veh2 = Vehicle(link2)
    veh2.wait_until(lambda: veh2.tm.pos_ned_m is not None, 5.0, "position", check=False)
    with pytest.raises(LinkTimeout, match="mode OFFBOARD"):
        veh2.start_offboard()
    assert ap2.mode_requests == 3 and not veh2.streamer.running
    # a vehicle gone silent (no heartbeat, no ACK) is not asked again
    link3, ap3 = pair({})
    ap3.clock_rate = 10.0
    veh3 = Vehicle(link3)
    veh3.wait_until(lambda: veh3.tm.pos_ned_m is not None, 5.0, "position", check=False)
    ap3.silent = True
    with pytest.raises(LinkTimeout, match="COMMAND_ACK"):
        veh3.start_offboard()
    assert sum(m.get_type() == "COMMAND_LONG" and m.confirmation == 0
               for m in ap3.received) == 1


def test_streamer_sends_at_least_20_hz_while_running(pair):
    link, ap = pair({})
    veh = Vehicle(link)
    s = veh.streamer
    with pytest.raises(ValueError, match=">= 20 Hz"):
        type(s)(link, veh.tm, rate_hz=10.0)
    s.set((1.0, 2.0, -5.0), 0.5)
    s.start()
    wait_for(lambda: s.sent >= 30, 30.0, "30 setpoints streamed")
    s.stop()
    assert not s.running
    flush(link, ap)
    sps = ap.got("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sps) == s.sent >= 30  # each one went out, and none after stop()
    m = sps[-1]
    assert (m.x, m.y, m.z) == pytest.approx((1.0, 2.0, -5.0)) and m.yaw == pytest.approx(0.5)
    assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and m.type_mask == 0b100111111000
    # its schedule, from its own send times (wall: the rate PX4 asks for): the
    # thread keeps a fixed period and catches up after a late wake-up, so on a
    # loaded machine the median interval still is the period, within 20 Hz's
    walls = [w for _, w in s.sends]
    gaps = sorted(b - a for a, b in zip(walls, walls[1:], strict=False))
    assert gaps[len(gaps) // 2] <= 1 / 20, gaps


def test_streamer_carrot_moves_at_the_speed_limit_in_sim_time(pair):
    link, ap = pair({})
    veh = Vehicle(link, max_speed_m_s=2.0)
    s = veh.streamer
    veh.tm.pos_ned_m = (0.0, 0.0, -5.0)
    s.set((0.0, 0.0, -5.0))
    s.send_once()
    s.set((10.0, 0.0, -5.0), look_at_ned_m=(10.0, 10.0, 0.0))
    for k in range(1, 6):  # 0.25 s of sim time per send, whatever the wall time
        veh.tm.time_us = k * 250_000
        s.send_once()
    assert s.carrot_ned_m == pytest.approx((2.5, 0.0, -5.0))  # 5 sends x 0.25 s x 2 m/s
    last = ap.wait_got("SET_POSITION_TARGET_LOCAL_NED", 6)[-1]
    assert last.yaw == pytest.approx(math.atan2(10.0, 10.0))  # facing the look-at point
    with pytest.raises(ValueError, match="finite"):
        s.set((math.nan, 0.0, -5.0))


def test_streamer_logs_which_goal_each_setpoint_carried(pair):
    link, _ = pair({})
    s = Vehicle(link).streamer
    s.set((0.0, 0.0, -5.0))
    s.send_once()
    s.send_once()
    s.set((1.0, 0.0, -5.0))
    s.send_once()
    assert [g for g, _ in s.sends] == [1, 1, 2]
    walls = [w for _, w in s.sends]
    assert walls == sorted(walls) and s.last_sent_wall == walls[-1]
    s.keep_sends(2)  # resized: the newest entries stay, older ones fall off
    assert [g for g, _ in s.sends] == [1, 2]
    s.send_once()
    assert [g for g, _ in s.sends] == [2, 2]


def test_e2e_latency_is_to_the_first_setpoint_with_that_frames_decision():
    from vantage.bench.bench_e2e import _latencies

    sends = [(1, 10.00), (1, 10.04), (3, 10.08), (4, 10.12)]
    # frame at 10.01 decided gen 2 -> first send with gen >= 2 is at 10.08;
    # frame at 10.05 decided gen 3 -> 10.08; gen 4 -> 10.12; gen 5 never sent
    got = _latencies([(10.01, 2), (10.05, 3), (10.09, 4), (10.11, 5)], sends)
    assert got == pytest.approx([0.07, 0.03, 0.03])


def test_link_loss_is_noticed_and_recovered():
    from vantage.daemon import Session

    session = Session("udpin:127.0.0.1:0", video_port=0, link_loss_s=0.5)
    ap = FakeAutopilot(session.link.udp_port, {})
    try:
        session.link.wait_heartbeat(5.0)
        assert not session.link_lost
        ap.silent = True
        wait_for(lambda: session.link_lost, 10.0, "the session to notice the lost link")
        ap.silent = False
        wait_for(lambda: not session.link_lost, 10.0, "the session to see the link back")
    finally:
        session.close()
        ap.close()


def test_say_sends_statustext_long_ones_in_chunks(pair):
    link, ap = pair({})
    v = Vehicle(link)
    v.say("AP: improved 0.42->0.58", 5)
    text = "AP: improved 0.42->0.58 and more text that is too long for one STATUSTEXT"
    v.say(text, 5)
    short, *chunks = ap.wait_got("STATUSTEXT", 3)
    assert short.severity == mavlink.MAV_SEVERITY_NOTICE
    assert short.text == "AP: improved 0.42->0.58" and short.id == 0
    assert [(c.id, c.chunk_seq) for c in chunks] == [(2, 0), (2, 1)]
    assert "".join(c.text for c in chunks) == text


def test_long_statustext_is_reassembled_and_a_crash_keeps_the_whole_report(pair):
    link, ap = pair({})
    v = Vehicle(link)
    report = "Collision: collision with tree (deciduous) at N 12.3 E -4.5 D -5.9 m"
    for chunk, text_id, seq in statustext_chunks(report, 7):
        ap.conn.mav.statustext_send(2, chunk, text_id, seq)
    for chunk, text_id, seq in statustext_chunks("short", 8):
        ap.conn.mav.statustext_send(6, chunk, text_id, seq)
    wait_for(lambda: "short" in v.tm.texts, 5.0, "the STATUSTEXT 'short' at the companion")
    assert v.tm.texts[-2:] == [report, "short"]
    assert v.crash == report  # flagged at the first chunk, then the whole text


def test_statustext_chunks_round_trip_and_a_lost_chunk():
    assert statustext_chunks("hello", 5) == [(b"hello", 0, 0)]
    exact = "x" * 100  # fills two chunks: an empty third one ends it
    assert [(len(c), i, s) for c, i, s in statustext_chunks(exact, 3)] == [
        (50, 3, 0), (50, 3, 1), (0, 3, 2)]
    assert len(statustext_chunks("y" * 5000, 9)) == 9  # cut at MAX_TEXT_BYTES: 8 full + end
    with pytest.raises(ValueError, match="1-65535"):
        statustext_chunks("z" * 60, 0)
    asm = StatustextAssembler(pending=2)
    text = "".join(f"{i:03d}," for i in range(30))  # 120 bytes: 3 chunks
    parts = [c.decode() for c, _, _ in statustext_chunks(text, 4)]
    assert asm.add(4, 0, parts[0]) is None and asm.add(4, 1, parts[1]) is None
    assert asm.add(4, 2, parts[2]) == text
    assert asm.add(5, 0, parts[0]) is None
    assert asm.add(5, 2, parts[2]) == parts[0] + "…" + parts[2]  # chunk 1 was lost
    for text_id in (6, 7, 8):  # ends lost: only the newest two are kept
        asm.add(text_id, 0, parts[0])
    assert list(asm._parts) == [7, 8]
    assert asm.add(0, 0, "one message") == "one message"


def test_retry_refused_because_already_done_counts_as_accepted(pair):
    # the take-off worked but its ACK was lost; the retry is refused ("already flying")
    link, ap = pair({22: mavlink.MAV_RESULT_DENIED})
    ap.lose_first_ack = True
    link.command(22, timeout_s=0.3, done=lambda: True)
    with pytest.raises(CommandDenied):
        link.command(22, timeout_s=0.3, done=lambda: False)


def test_watch_takes_every_frame_or_one_per_detect_period():
    from vantage.daemon import next_frame_after

    assert next_frame_after(1_000_000, None) == 1_000_000  # the next frame, whatever it is
    # 10 Hz of a 30 Hz camera: frames stamped every 33 333 us; the first one
    # stamped after 1 099 999 is the one 0.1 s later (t + 100 000), not t + 66 667
    after = next_frame_after(1_000_000, 10.0)
    stamps = [1_000_000 + round(k * 1e6 / 30) for k in range(1, 6)]
    assert next(t for t in stamps if t > after) == 1_100_000
    for bad in (0.0, -5.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="detect_hz"):
            next_frame_after(0, bad)
