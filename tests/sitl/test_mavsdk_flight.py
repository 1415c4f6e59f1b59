"""MAVSDK-Python (``mavsdk<4``: the gRPC API with its bundled ``mavsdk_server``)
flies ``vantage sim`` with nothing but its standard calls."""

import asyncio
import math
import socket
import warnings

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)  # the package's rename notice
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.action import OrbitYawBehavior
    from mavsdk.mission import MissionItem, MissionPlan
    from mavsdk.offboard import PositionNedYaw

from vantage_shared.frames import LocalFrame

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

HOME = LocalFrame(40.6301, 22.9563, 10.0)
SPEED = 5.0


def free_tcp_port() -> int:
    """A TCP port for mavsdk_server's gRPC API. (The one port handed on after its
    socket closes: MAVSDK-Python must name the port before it starts the server,
    and the server does not say which it got for port 0.)"""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


async def first(gen, pred, wall_s):
    async def scan():
        async for x in gen:
            if pred(x):
                return x
    return await asyncio.wait_for(scan(), wall_s)


async def fly(address: str, log: list):
    drone = mavsdk.System(port=free_tcp_port())
    try:
        return await _fly(drone, address, log)
    finally:
        drone._stop_mavsdk_server()  # the bundled server is a child process: never leave it


async def _fly(drone, address: str, log: list):
    await drone.connect(system_address=address)
    await first(drone.core.connection_state(), lambda s: s.is_connected, 20)
    await first(drone.telemetry.health(),
                lambda h: h.is_global_position_ok and h.is_home_position_ok, 20)
    log.append("health ok")
    await drone.action.set_takeoff_altitude(10.0)
    await drone.action.arm()
    await drone.action.takeoff()
    await first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 9.7, 30)
    log.append("at 10 m")
    await asyncio.sleep(3.0 / SPEED)

    target = (5.0, 5.0, -10.0)
    await drone.offboard.set_position_ned(PositionNedYaw(*target, 0.0))
    await asyncio.sleep(1.5 / SPEED + 0.3)  # PX4 wants a stream before the switch
    await drone.offboard.start()

    def near(pv):
        p = pv.position
        return math.dist((p.north_m, p.east_m, p.down_m), target) < 0.3
    await first(drone.telemetry.position_velocity_ned(), near, 30)
    log.append("offboard reached")

    lat, lon, alt = HOME.to_geodetic(5.0, 10.0, -10.0)
    await drone.action.do_orbit(5.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER,
                                lat, lon, alt)
    await asyncio.sleep(4.0 / SPEED)
    radii = []

    async def sample():
        async for pv in drone.telemetry.position_velocity_ned():
            p = pv.position
            radii.append(math.hypot(p.north_m - 5.0, p.east_m - 10.0))
            if len(radii) >= 60:
                return
    await asyncio.wait_for(sample(), 30)
    log.append(f"orbit radius {min(radii):.2f}..{max(radii):.2f}")

    items = []
    for n, e in [(12.0, 0.0), (12.0, 12.0), (0.0, 12.0), (0.0, 0.0)]:
        la, lo, _ = HOME.to_geodetic(n, e, 0.0)
        items.append(MissionItem(la, lo, 10.0, math.nan, True, math.nan, math.nan,
                                 MissionItem.CameraAction.NONE, math.nan, math.nan, math.nan,
                                 math.nan, math.nan, MissionItem.VehicleAction.NONE))
    await drone.mission.upload_mission(MissionPlan(items))
    await drone.mission.start_mission()
    await first(drone.mission.mission_progress(), lambda mp: mp.current == mp.total == 4, 60)
    log.append("mission done")

    await drone.action.land()
    await first(drone.telemetry.in_air(), lambda a: not a, 60)
    await first(drone.telemetry.armed(), lambda a: not a, 30)
    log.append("landed and disarmed")
    return radii


@pytest.mark.timeout(600)  # its own limit: 240 s of flight
def test_mavsdk_connect_arm_takeoff_offboard_orbit_mission_land(sitl):
    sp, client = sitl(SPEED)
    client.close()
    log: list = []
    # MAVSDK sends to the port the sim bound (and said), and the sim answers it: no
    # port is handed from one socket to another
    radii = asyncio.run(asyncio.wait_for(fly(f"udpout://127.0.0.1:{sp.api_port}", log), 240))
    print(log)
    assert log[-1] == "landed and disarmed", log
    assert max(abs(r - 5.0) for r in radii) <= 0.5, (min(radii), max(radii))
