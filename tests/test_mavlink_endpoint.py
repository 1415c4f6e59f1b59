"""The MAVLink endpoint in-process, one message family at a time, with a
pymavlink client on free UDP ports. Sim time is stepped by the test."""

import math
import random
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vantage_shared.mavlink_units import int32_to_param_float, param_float_to_int32
from vantage_shared.px4_modes import FlightMode

HOLD = FlightMode.HOLD.custom_mode
OFFBOARD = FlightMode.OFFBOARD.custom_mode


def test_heartbeat_identity_and_px4_mode(harness):
    hb = harness.wait("HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == HOLD
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert harness.command(400, 1).result == 0
    hb = harness.wait("HEARTBEAT", 1.5)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    # the names pymavlink (and so MAVProxy) shows for PX4 modes
    from pymavlink import mavutil

    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert harness.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    hb = harness.wait("HEARTBEAT", 1.5)
    assert hb.custom_mode == FlightMode.TAKEOFF.custom_mode
    assert mavutil.mode_string_v10(hb) == "TAKEOFF"


def test_telemetry_rates_and_sim_time_stamps(harness):
    harness.keep = True
    harness.pump(2.0)
    counts = {}
    for m in harness.received:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    # PX4 onboard rates over 2 s of sim time (first message at t=0 counts too)
    assert counts["ATTITUDE"] in (200, 201)
    assert counts["GLOBAL_POSITION_INT"] in (100, 101)
    assert counts["HEARTBEAT"] in (2, 3)
    for name in ("SYS_STATUS", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GPS_RAW_INT",
                 "EXTENDED_SYS_STATE", "HOME_POSITION", "VFR_HUD", "BATTERY_STATUS",
                 "POSITION_TARGET_LOCAL_NED", "SYSTEM_TIME", "HIGHRES_IMU"):
        assert counts.get(name, 0) >= 1, name
    last = [m for m in harness.received if m.get_type() == "ATTITUDE"][-1]
    assert abs(last.time_boot_ms - harness.sim.time_us // 1000) <= 10
    sys = [m for m in harness.received if m.get_type() == "SYS_STATUS"][-1]
    gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert sys.onboard_control_sensors_health & gps and sys.onboard_control_sensors_present & gps
    assert sys.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    home = [m for m in harness.received if m.get_type() == "HOME_POSITION"][-1]
    assert home.latitude == round(40.6301 * 1e7) and home.altitude == 10_000


def test_set_message_interval_changes_the_rate(harness):
    ack = harness.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000)  # 5 Hz
    assert ack.result == 0
    harness.keep = True
    harness.pump(2.0)
    n = sum(1 for m in harness.received if m.get_type() == "ATTITUDE")
    assert n in (10, 11)
    assert harness.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
    harness.received.clear()
    harness.pump(1.0)
    assert not any(m.get_type() == "ATTITUDE" for m in harness.received)
    assert harness.command(511, 99999, 1000).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_request_message_autopilot_version_home_protocol(harness):
    assert harness.command(512, 148).result == 0
    harness.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    av = harness.wait("AUTOPILOT_VERSION")
    assert harness.wait("COMMAND_ACK").result == 0
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.uid != 0
    harness.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
    assert harness.wait("HOME_POSITION") is not None
    assert harness.wait("COMMAND_ACK").result == 0
    harness.mav.command_long_send(1, 1, 512, 0, 300, 0, 0, 0, 0, 0, 0)
    pv = harness.wait("PROTOCOL_VERSION")
    assert pv is not None and pv.max_version == 200
    assert harness.wait("COMMAND_ACK").result == 0
    # no camera attached: UNSUPPORTED, as PX4 without a camera
    assert harness.command(512, 259).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert harness.command(512, 269).result == mavlink.MAV_RESULT_UNSUPPORTED


class FakeCamera:
    """A camera_info provider as the world engineer's camera will attach one."""

    def camera_information(self):
        return dict(time_boot_ms=0, vendor_name=[ord(c) for c in "Vantage"] + [0] * 25,
                    model_name=[ord(c) for c in "sim420"] + [0] * 26, firmware_version=1,
                    focal_length=4.0, sensor_size_h=6.0, sensor_size_v=3.4, resolution_h=420,
                    resolution_v=240, lens_id=0, flags=0, cam_definition_version=0,
                    cam_definition_uri=b"")

    def video_stream_information(self):
        return dict(stream_id=1, count=1, type=0, flags=0, framerate=30.0, resolution_h=420,
                    resolution_v=240, bitrate=0, rotation=0, hfov=90, name=b"sim",
                    uri=b"tcp://127.0.0.1:5600")


def test_camera_provider_answers_and_gimbal_is_set(harness):
    harness.commander.camera_info = FakeCamera()
    harness.mav.command_long_send(1, 1, 512, 0, 259, 0, 0, 0, 0, 0, 0)
    ci = harness.wait("CAMERA_INFORMATION")
    assert ci is not None and ci.resolution_h == 420
    assert harness.wait("COMMAND_ACK").result == 0
    assert harness.command(512, 269).result == 0
    ack = harness.command(1000, -45.0, 0.0, math.nan, math.nan, 0, 0, 0)
    assert ack.result == 0
    assert harness.commander.gimbal_pitch_rad == pytest.approx(math.radians(-45))
    harness.command(1000, -200.0)
    assert harness.commander.gimbal_pitch_rad == pytest.approx(math.radians(-90))


def test_unknown_command_unsupported_and_bad_params_denied(harness):
    assert harness.command(31999).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert harness.command(400, math.nan).result == mavlink.MAV_RESULT_DENIED
    assert harness.command(176, 1, 3, 0).result == mavlink.MAV_RESULT_DENIED  # POSCTL, no RC
    assert harness.command(176, 1, 42, 0).result == mavlink.MAV_RESULT_DENIED
    assert harness.command(176, 1, 6, 0).result == mavlink.MAV_RESULT_DENIED  # no setpoints
    assert harness.command(22).result == mavlink.MAV_RESULT_DENIED  # disarmed
    st = harness.wait("STATUSTEXT", 1.0)
    assert st is not None


def test_params_list_read_set_round_trip_incl_int32_bytewise(harness):
    harness.mav.param_request_list_send(1, 1)
    got = {}
    harness.pump(1.0, lambda m: m.get_type() == "PARAM_VALUE" and got.setdefault(
        m.param_id, m) is None and len(got) == m.param_count)
    t = harness.commander.params
    assert set(got) == set(t.names)
    assert got["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    rc = got["COM_OBL_RC_ACT"]
    assert rc.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert param_float_to_int32(rc.param_value) == 0
    # set an INT32 bytewise, read it back
    harness.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", int32_to_param_float(4),
                               mavlink.MAV_PARAM_TYPE_INT32)
    pv = harness.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert param_float_to_int32(pv.param_value) == 4 and t["COM_OBL_RC_ACT"] == 4
    # a float, and its effect: take-off altitude
    harness.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert harness.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT"
                        ).param_value == pytest.approx(7.5)
    # NaN and out of range: refused, old value answered
    for bad in (math.nan, math.inf, 500.0):
        harness.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", bad, mavlink.MAV_PARAM_TYPE_REAL32)
        pv = harness.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert pv.param_value == pytest.approx(7.5)
    harness.mav.param_request_read_send(1, 1, b"", t.index("MPC_XY_CRUISE"))
    assert harness.wait("PARAM_VALUE", 1.0).param_id == "MPC_XY_CRUISE"
    # the speed limit parameter reaches the controller
    harness.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 6.0, mavlink.MAV_PARAM_TYPE_REAL32)
    harness.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert harness.sim.pos_ctl.lim.max_horizontal_speed_m_s == 6.0


def _upload(h, items, mission_type=0):
    h.mav.mission_count_send(1, 1, len(items), mission_type)
    for _ in range(2 * len(items) + 1):  # a request per item (a lost one asked again), an ack
        m = h.pump(3.0, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
        assert m is not None, "no mission request or ack"
        if m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        h.mav.mission_item_int_send(1, 1, m.seq, *it, mission_type)
    raise AssertionError(f"no MISSION_ACK after {2 * len(items)} requests for {len(items)} items")


def _wp(lat, lon, rel_alt, cmd=16, p1=0.0):
    return (6, cmd, 0, 1, p1, 0.0, 0.0, math.nan, int(lat * 1e7), int(lon * 1e7), rel_alt)


def test_mission_upload_download_and_empty_lists(harness):
    home = harness.sim.fdm.frame
    items = [_wp(home.lat_deg, home.lon_deg, 5.0, 22),
             _wp(home.lat_deg + 1e-4, home.lon_deg, 5.0),
             _wp(home.lat_deg + 1e-4, home.lon_deg + 1e-4, 6.0, 19, 2.0),
             (2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0.0)]
    assert _upload(harness, items).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(harness.commander.mission_items) == 4
    harness.mav.mission_request_list_send(1, 1, 0)
    cnt = harness.wait("MISSION_COUNT")
    assert cnt.count == 4
    for seq in range(4):
        harness.mav.mission_request_int_send(1, 1, seq, 0)
        it = harness.wait("MISSION_ITEM_INT", 1.0, lambda m, s=seq: m.seq == s)
        assert (it.frame, it.command, it.x, it.y, it.z) == (items[seq][0], items[seq][1],
                                                           items[seq][8], items[seq][9],
                                                           pytest.approx(items[seq][10]))
    # ground stations ask for fence and rally lists on connect: answered empty
    for mtype in (1, 2):
        harness.mav.mission_request_list_send(1, 1, mtype)
        assert harness.wait("MISSION_COUNT", 1.0, lambda m, t=mtype: m.mission_type == t
                            ).count == 0
    harness.mav.mission_request_int_send(1, 1, 9, 0)
    assert harness.wait("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    # unsupported command refused at upload, old mission kept
    bad = [_wp(home.lat_deg, home.lon_deg, 5.0, 31000)]
    assert _upload(harness, bad).type == mavlink.MAV_MISSION_UNSUPPORTED
    assert len(harness.commander.mission_items) == 4
    assert _upload(harness, []).type == mavlink.MAV_MISSION_ACCEPTED
    assert harness.commander.mission_items == []


def test_offboard_setpoint_type_masks_and_bad_values(harness):
    c = harness.commander
    # position + yaw (MAVSDK set_position_ned)
    harness.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b100111111000, 1.0, 2.0, -3.0,
                                                   0, 0, 0, 0, 0, 0, 0.5, 0)
    harness.pump(0.05)
    sp = c.offboard.setpoint
    assert sp.pos_ned_m == (1.0, 2.0, -3.0) and sp.vel_ned_m_s is None and sp.yaw_rad == 0.5
    # BODY_NED velocity + yaw rate: rotated by the heading (0 here)
    harness.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0b010111000111, 0, 0, 0,
                                                   1.0, 0.5, 0, 0, 0, 0, 0, 0.2)
    harness.pump(0.05)
    sp = c.offboard.setpoint
    assert sp.vel_ned_m_s == pytest.approx((1.0, 0.5, 0.0), abs=1e-6) and sp.yaw_rate_rad_s \
        == pytest.approx(0.2)
    # NaN, partial mask, beyond the envelope: ignored, last good setpoint kept
    before = c.offboard.setpoint
    n0 = harness.endpoint.counters.rejected_setpoints
    harness.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b110111111000, math.nan, 0, -3,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
    harness.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b110111111100, 1, 0, 0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
    harness.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b110111000111, 0, 0, 0,
                                                   300, 0, 0, 0, 0, 0, 0, 0)
    harness.keep = True
    harness.pump(0.05)
    assert c.offboard.setpoint is before
    assert harness.endpoint.counters.rejected_setpoints == n0 + 3
    assert any(m.get_type() == "STATUSTEXT" and "rejected" in m.text for m in harness.received)
    # GLOBAL_INT, relative altitude
    home = harness.sim.fdm.frame
    harness.mav.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111000,
                                                    int((home.lat_deg + 1e-5) * 1e7),
                                                    int(home.lon_deg * 1e7), 8.0,
                                                    0, 0, 0, 0, 0, 0, 0, 0)
    harness.pump(0.05)
    n, e, d = c.offboard.setpoint.pos_ned_m
    assert n == pytest.approx(1.11, abs=0.02) and abs(e) < 0.01 and d == pytest.approx(-8.0,
                                                                                     abs=0.01)


def test_signing_accepts_signed_and_rejects_unsigned_or_wrong(make_harness, tmp_path):
    key = bytes(range(32))
    kf = tmp_path / "key"
    kf.write_text(key.hex())
    h = make_harness(signing_key=kf)
    hb = h.wait("HEARTBEAT")
    assert hb is not None and hb._signed is False  # client has no key: cannot verify
    # unsigned command: dropped and counted, no ACK
    h.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert h.wait("COMMAND_ACK", 1.0) is None
    assert not h.commander.armed and h.endpoint.counters.bad_signature >= 1
    # wrong key: rejected
    h.client.setup_signing(b"\x01" * 32, sign_outgoing=True)
    h.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    h.pump(0.5)
    assert not h.commander.armed
    # right key: accepted, and the vehicle's messages verify
    h.client.setup_signing(key, sign_outgoing=True)
    ack = h.command(400, 1)
    assert ack is not None and ack.result == 0 and h.commander.armed
    assert ack._signed


def test_fuzz_datagrams_never_stop_the_endpoint(harness):
    """100,000 random and mutated datagrams: all counted, heartbeats and commands go on."""
    rng = random.Random(1234)
    ep = harness.endpoint
    link = ep.links[0]
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    seeds = [
        enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc),
        enc.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(enc),
        enc.set_position_target_local_ned_encode(0, 1, 1, 1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9,
                                                 1, 1).pack(enc),
        enc.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, 9).pack(enc),
        enc.mission_count_encode(1, 1, 3, 0).pack(enc),
        enc.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3).pack(enc),
        enc.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(enc),
    ]
    addr = ("127.0.0.1", 9)
    from flightsim.mavlink.endpoint import COMMANDS

    commands = sorted(COMMANDS) + [0, 65535]
    odd = [math.nan, math.inf, -math.inf, 0.0, -1.0, 1.0, 21196.0, 1e30, -1e30, 300.0, 148.0]

    def val():
        return rng.choice(odd) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)

    def valid_random():  # well-formed packets with hostile field values
        k = rng.randrange(4)
        if k == 0:
            return enc.command_long_encode(1, 1, rng.choice(commands), 0,
                                           *[val() for _ in range(7)]).pack(enc)
        if k == 1:
            return enc.set_position_target_local_ned_encode(
                0, 1, 1, rng.choice([1, 7, 8, 9, 12, 0, 99]), rng.getrandbits(12),
                *[val() for _ in range(11)]).pack(enc)
        if k == 2:
            return enc.param_set_encode(1, 1, rng.choice([b"MIS_TAKEOFF_ALT", b"COM_OBL_RC_ACT",
                                                          b"\xff\xfe", b"X" * 16]),
                                        val(), rng.choice([6, 9, 0])).pack(enc)
        return enc.mission_item_int_encode(1, 1, rng.randrange(3), rng.randrange(12),
                                           rng.choice([16, 19, 20, 21, 22, 178, 5]), 0, 1,
                                           val(), val(), val(), val(),
                                           rng.randint(-2**31, 2**31 - 1),
                                           rng.randint(-2**31, 2**31 - 1), val()).pack(enc)

    for i in range(100_000):
        kind = i % 5
        if kind == 4:
            ep.handle_datagram(valid_random(), addr, link)
            if i % 5000 == 4:
                harness.sitl.tick()
            continue
        if kind == 0:  # random bytes, sometimes with a MAVLink magic
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
            if data and rng.random() < 0.5:
                data = bytes([0xFD]) + data[1:]
        elif kind == 1:  # bit flips in a valid packet (bad CRC mostly)
            b = bytearray(rng.choice(seeds))
            for _ in range(rng.randint(1, 3)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        elif kind == 2:  # truncated
            s = rng.choice(seeds)
            data = s[:rng.randrange(1, len(s))]
        else:  # valid packet with a random message id (unknown or wrong-length)
            b = bytearray(rng.choice(seeds))
            b[7], b[8], b[9] = rng.getrandbits(8), rng.getrandbits(8), rng.getrandbits(8)
            data = bytes(b)
        ep.handle_datagram(data, addr, link)
        if i % 5000 == 0:
            harness.sitl.tick()
    c = ep.counters
    dropped = c.bad_crc + c.malformed + c.truncated + c.unknown + c.bad_signature
    print(f"fuzz: {c.datagrams} datagrams, {c.messages} decoded, bad_crc={c.bad_crc} "
          f"malformed={c.malformed} truncated={c.truncated} unknown={c.unknown} "
          f"handler_errors={c.handler_errors}")
    assert c.datagrams >= 100_000
    assert c.bad_crc > 10_000 and c.truncated > 10_000 and c.unknown + c.malformed > 1_000
    assert dropped > 60_000 and c.handler_errors == 0
    assert c.messages > 15_000  # the well-formed hostile ones reached the handlers
    # still alive: heartbeats flow and a command is answered
    harness.sitl.commander.disarm(force=True)
    assert harness.wait("HEARTBEAT", 1.5) is not None
    assert harness.command(512, 148).result == 0


def test_teleport_mode_over_mavlink(make_harness):
    h = make_harness(teleport=True)
    home = h.sim.fdm.frame
    h.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b100111111000, 5.0, -2.0, -15.0,
                                             0, 0, 0, 0, 0, 0, 1.0, 0)
    h.pump(0.05)
    s = h.sim.state()
    assert math.dist(s.pos_ned_m, (5.0, -2.0, -15.0)) < 0.01 and s.yaw_rad == \
        pytest.approx(1.0, abs=1e-6)
    t0 = h.sim.time_us
    h.pump(1.0)
    assert h.sim.time_us - t0 >= 1_000_000  # the clock runs; the pose does not move
    assert math.dist(h.sim.state().pos_ned_m, (5.0, -2.0, -15.0)) < 0.01
    ack = h.command(192, -1, 0, 0, math.nan, home.lat_deg, home.lon_deg, home.alt_m + 30.0)
    assert ack.result == 0
    assert h.sim.state().pos_ned_m[2] == pytest.approx(-30.0, abs=0.01)


def test_tlog_is_readable_by_pymavlink(make_harness, tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "flight.tlog"
    h = make_harness(tlog=path)
    h.command(400, 1)
    h.pump(1.0)
    h.sitl.close()
    log = mavutil.mavlink_connection(str(path))
    types = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        types[m.get_type()] = types.get(m.get_type(), 0) + 1
    assert types.get("HEARTBEAT", 0) >= 1 and types.get("COMMAND_ACK", 0) == 1
    assert types.get("COMMAND_LONG", 0) == 1  # what came in is logged too
    # and pymavlink's own mavlogdump.py reads it
    import os
    import subprocess
    import sys

    dump = os.path.join(os.path.dirname(sys.executable), "mavlogdump.py")
    out = subprocess.run([sys.executable, dump, "--types", "COMMAND_ACK", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "COMMAND_ACK" in out.stdout and "command : 400" in out.stdout


def test_instance_shifts_ports_sysid_and_uid():
    from flightsim.mavlink.transport import px4_ports
    from flightsim.sitl import Sitl, SitlOptions

    # PX4's port plan, shifted by the instance (computed, not bound: a fixed port
    # may be taken on a shared machine)
    assert px4_ports(0) == (14580, 18570, 14540, 14550)
    assert px4_ports(150) == (14580 + 150, 18570 + 150, 14540 + 150, 14550)
    assert px4_ports(150, api_port=0, gcs_target=0) == (0, 18570 + 150, 14540 + 150, 0)
    # the vehicle of instance 150 on ports the OS picks, sending to a client's
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    free = dict(api_port=0, gcs_port=0, api_target=client.getsockname()[1], gcs_target=0)
    a = Sitl(SitlOptions(instance=150, speed_factor=0, **free))
    try:
        api, gcs = a.endpoint.links
        assert api.sock.getsockname()[1] != 0 and api.target == ("127.0.0.1", free["api_target"])
        assert gcs.target is None
        assert a.endpoint.sysid == 151 and api.tx.srcSystem == 151
        uid_a = a.endpoint.autopilot_version().uid
    finally:
        a.close()
        client.close()
    b = Sitl(SitlOptions(instance=151, speed_factor=0, api_port=0, gcs_port=0, api_target=0,
                         gcs_target=0))
    try:
        assert b.endpoint.autopilot_version().uid != uid_a
    finally:
        b.close()


def test_collision_is_visible_in_telemetry(harness):
    harness.commander.report_collision("car_2")
    harness.keep = True
    harness.pump(1.1)
    texts = [m.text for m in harness.received if m.get_type() == "STATUSTEXT"]
    assert "Collision: car_2" in texts
    nv = [m for m in harness.received if m.get_type() == "NAMED_VALUE_INT"][-1]
    assert nv.name == "collisions" and nv.value == 1
    hb = [m for m in harness.received if m.get_type() == "HEARTBEAT"][-1]
    assert hb.system_status == mavlink.MAV_STATE_EMERGENCY


def test_a_long_statustext_goes_in_mavlink2_chunks(harness):
    """A collision report names where: over 50 bytes, it is sent as chunks sharing
    an id (MAVLink 2's long STATUSTEXT), and they put back together exactly."""
    report = "collision with tree (deciduous) at N 12.34 E -5.67 D -5.90 m"
    harness.commander.report_collision(report)
    harness.keep = True
    harness.pump(0.5)
    chunks = [m for m in harness.received if m.get_type() == "STATUSTEXT"]
    assert len(chunks) == 2 and len({m.id for m in chunks}) == 1 and chunks[0].id > 0
    assert [m.chunk_seq for m in chunks] == [0, 1]
    assert "".join(m.text for m in chunks) == f"Collision: {report}"


def test_infinite_command_parameters_denied_and_reposition_flies(harness):
    h = harness
    assert h.command(400, 1).result == 0
    h.commander.params.set("MIS_TAKEOFF_ALT", 5.0)
    assert h.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    h.pump(7.0)
    assert h.command(34, math.inf, 1.0).result == mavlink.MAV_RESULT_DENIED
    assert h.commander.mode == FlightMode.HOLD
    home = h.sim.fdm.frame
    lat, lon, _ = home.to_geodetic(6.0, 3.0, 0.0)
    h.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 192, 0, 0, -1, 1, 0,
                           math.nan, round(lat * 1e7), round(lon * 1e7), 7.0)
    assert h.wait("COMMAND_ACK", 1.0, lambda m: m.command == 192).result == 0
    h.pump(8.0)
    assert math.dist(h.commander.state.pos_ned_m, (6.0, 3.0, -7.0)) < 0.3
    # a reposition 50 km away is out of the envelope: denied, still holding there
    far_lat, far_lon, _ = home.to_geodetic(50_000.0, 0.0, 0.0)
    assert h.command(192, -1, 1, 0, math.nan, far_lat, far_lon, home.alt_m + 7).result == \
        mavlink.MAV_RESULT_DENIED
    h.pump(1.0)
    assert math.dist(h.commander.state.pos_ned_m, (6.0, 3.0, -7.0)) < 0.3


def test_several_clients_and_other_systems(harness):
    from pymavlink.dialects.v20 import common as mav2

    # a second client, from another port, is answered and streamed to as well
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.0)
    enc = mav2.MAVLink(None, srcSystem=254, srcComponent=191)
    api_port = harness.endpoint.links[0].sock.getsockname()[1]
    other.sendto(enc.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(enc), ("127.0.0.1", api_port))
    harness.pump(0.2)
    parser = mav2.MAVLink(None)
    got = []
    while True:
        try:
            data = other.recv(65535)
        except BlockingIOError:
            break
        got += parser.parse_buffer(data) or []
    other.close()
    assert any(m.get_type() == "ATTITUDE" for m in got)
    # a command for another system is not ours: no ACK, no effect
    harness.mav.command_long_send(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert harness.wait("COMMAND_ACK", 0.5) is None and not harness.commander.armed


def test_cli_refuses_a_taken_port_and_bad_speed_in_one_line(capsys):
    from vantage.cli import main

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        rc = main(["sim", "--api-port", str(port), "--api-target", "0", "--gcs-target", "0",
                   "--gcs-port", "0", "--duration", "0.1"])
    finally:
        s.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot bind the api link" in err[0]
    rc = main(["sim", "--speed-factor", "-3", "--duration", "0.1"])
    assert rc == 2 and "--speed-factor" in capsys.readouterr().err


def test_legacy_mission_item_protocol(harness):
    """Old clients upload MISSION_ITEM (float degrees) and download with MISSION_REQUEST."""
    home = harness.sim.fdm.frame
    lat, lon = home.lat_deg + 2e-4, home.lon_deg - 1e-4
    harness.mav.mission_count_send(1, 1, 1, 0)
    req = harness.wait("MISSION_REQUEST_INT")
    assert req.seq == 0
    harness.mav.mission_item_send(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                  0, 0, 0, math.nan, lat, lon, 12.0, 0)
    assert harness.wait("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    harness.mav.mission_request_send(1, 1, 0, 0)
    it = harness.wait("MISSION_ITEM")
    # MISSION_ITEM carries float32 degrees: about 0.3 m of resolution here
    assert it.x == pytest.approx(lat, abs=5e-6) and it.y == pytest.approx(lon, abs=5e-6)
    harness.mav.mission_request_int_send(1, 1, 0, 0)
    it = harness.wait("MISSION_ITEM_INT")
    assert it.x == pytest.approx(round(lat * 1e7), abs=50) and it.z == pytest.approx(12.0)


def test_data_link_loss_over_mavlink(harness):
    h = harness
    h.mav.param_set_send(1, 1, b"NAV_DLL_ACT", int32_to_param_float(2),
                         mavlink.MAV_PARAM_TYPE_INT32)  # RTL
    h.mav.param_set_send(1, 1, b"COM_DL_LOSS_T", int32_to_param_float(5),
                         mavlink.MAV_PARAM_TYPE_INT32)
    h.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
    h.pump(0.1)
    assert h.commander.params["NAV_DLL_ACT"] == 2 and h.commander.params["COM_DL_LOSS_T"] == 5
    h.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert h.command(400, 1).result == 0
    assert h.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    h.keep = True
    # heartbeats every second keep the link alive for 8 s, then stop
    for _ in range(8):
        h.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        h.pump(1.0)
    assert h.commander.mode == FlightMode.HOLD
    h.pump(3.8)  # 4.8 s since the last heartbeat
    assert h.commander.mode == FlightMode.HOLD
    h.pump(0.5)  # 5.3 s: past COM_DL_LOSS_T
    assert h.commander.mode == FlightMode.RTL
    assert any(m.get_type() == "STATUSTEXT" and "data link lost" in m.text for m in h.received)


def test_stamps_are_the_times_of_the_samples(harness):
    """time_boot_ms of every stamped sample is the sim time of the state it carries."""
    from flightsim.mavlink import telemetry
    h = harness
    h.command(400, 1)
    h.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    h.pump(1.0)  # climbing: the state changes from tick to tick
    st = h.commander.state
    assert st.time_us != h.sim.time_us  # the snapshot is from the start of the tick
    enc = mavlink.MAVLink(None)
    lp = telemetry.local_position_ned(enc, h.endpoint.ctx)
    att = telemetry.attitude(enc, h.endpoint.ctx)
    assert lp.time_boot_ms == att.time_boot_ms == st.time_us // 1000
    assert (lp.x, lp.y, lp.z) == pytest.approx(st.pos_ned_m)
    assert att.yaw == pytest.approx(st.euler_rad[2])


def test_do_change_speed_applies_to_the_leg_being_flown(harness):
    h = harness
    h.commander.params.set("MIS_TAKEOFF_ALT", 5.0)
    h.command(400, 1)
    h.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    h.pump(6.0)
    home = h.sim.fdm.frame
    lat, lon, _ = home.to_geodetic(80.0, 0.0, 0.0)
    assert h.command(192, -1, 1, 0, math.nan, lat, lon, home.alt_m + 5.0).result == 0
    h.pump(6.0)
    v = h.commander.state.vel_ned_m_s
    assert math.hypot(v[0], v[1]) == pytest.approx(h.commander.params["MPC_XY_CRUISE"], abs=0.3)
    assert h.command(178, 1, 2.0, -1).result == 0
    h.pump(4.0)
    v = h.commander.state.vel_ned_m_s
    assert math.hypot(v[0], v[1]) == pytest.approx(2.0, abs=0.3)
    assert h.command(178, 1, 50.0, -1).result == mavlink.MAV_RESULT_DENIED
    assert h.command(178, 1, -1.0, -1).result == 0
    h.pump(1.0)
    v = h.commander.state.vel_ned_m_s
    assert math.hypot(v[0], v[1]) == pytest.approx(2.0, abs=0.3)


def test_message_interval_beyond_int32_is_denied(harness):
    """Found by the fuzz test: a huge interval must not break GET_MESSAGE_INTERVAL."""
    assert harness.command(511, 30, 1e30).result == mavlink.MAV_RESULT_DENIED
    harness.keep = True
    assert harness.command(510, 30).result == 0
    mi = [m for m in harness.received if m.get_type() == "MESSAGE_INTERVAL"][-1]
    assert mi.message_id == 30 and mi.interval_us == 10_000  # ATTITUDE at 100 Hz
