"""Benchmarks of the simulated vehicle (``vantage bench sim``).

``rtf`` is simulated seconds per wall second of the full loop (FDM + flight
controller), flying a take-off and a square; ``raw_jsbsim_rtf`` is bare JSBSim
F450 stepping at the same rate with the four motor commands written every step
and nothing else, measured in the same run; ``ratio = rtf / raw_jsbsim_rtf``.

``rtf_mavlink`` is the real-time factor of the whole ``vantage sim`` loop
(commander + FDM + controller + MAVLink endpoint) running as fast as possible
while it streams telemetry at PX4's rates (onboard rates on the API link,
normal rates on the GCS link) to a connected pymavlink client in another
process, which decodes every message and sends heartbeats; the vehicle takes
off and orbits. ``mavlink_msgs_per_sim_s`` is what the endpoint sent per
simulated second, ``client_received`` what the client decoded.
"""

from __future__ import annotations

import json
import os
import platform
import select
import signal
import subprocess
import sys
import time

import jsbsim

from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.fdm import MOTOR_NAMES, _quiet_stdout
from flightsim.vehicle.sim import Simulation


def raw_jsbsim_rtf(physics_hz: int, steps: int) -> float:
    """Bare JSBSim F450: write four ESC commands, run, nothing else."""
    with _quiet_stdout():
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir(), None)
        fdm.set_debug_level(0)
        fdm.load_model("F450")
        fdm.set_dt(1.0 / physics_hz)
        fdm["ic/h-agl-ft"] = 300.0
        fdm.run_ic()
    pm = fdm.get_property_manager()
    setters = [pm.get_node(f"fcs/cmd{m}_ext_nd", False).set_double_value for m in MOTOR_NAMES]
    s0, s1, s2, s3 = setters
    run = fdm.run
    t0 = time.perf_counter()
    for _ in range(steps):
        s0(0.41)
        s1(0.41)
        s2(0.41)
        s3(0.41)
        run()
    wall = time.perf_counter() - t0
    return steps / physics_hz / wall


def _square_mission(sim: Simulation, seconds: float) -> None:
    """Take off, then fly a 20 m square of position setpoints until ``seconds``."""
    corners = [(0, 0), (20, 0), (20, 20), (0, 20)]
    sim.arm()
    i = 0
    while sim.time_s < seconds:
        n, e = corners[i % 4]
        sim.set_setpoint(Setpoint.position(n, e, -10.0))
        sim.run_for(min(6.0, seconds - sim.time_s))
        i += 1


def _client_main(links: int = 2) -> None:
    """The benchmark's MAVLink client: ``links`` sockets on ports the OS picks
    (said on its first line, ``ready PORT...``), decode everything on them,
    heartbeat at 1 Hz, print the counts as JSON on SIGTERM."""
    from pymavlink import mavutil

    conns = [mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                        source_component=190, dialect="common")
             for _ in range(links)]
    counts = {"messages": 0}
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    print("ready", *(c.port.getsockname()[1] for c in conns), flush=True)
    last_hb = 0.0
    socks = {c.port.fileno(): c for c in conns}
    while not stop:
        try:
            r, _, _ = select.select(list(socks), [], [], 0.1)
        except InterruptedError:
            continue
        for fd in r:
            c = socks[fd]
            while True:
                m = c.recv_msg()
                if m is None:
                    break
                counts["messages"] += 1
        now = time.monotonic()
        if now - last_hb > 1.0 and counts["messages"]:
            last_hb = now
            for c in conns:
                c.mav.heartbeat_send(6, 8, 0, 0, 0)
    print(json.dumps(counts), flush=True)


def mavlink_rtf(seconds: float, physics_hz: int) -> dict:
    """``vantage sim``'s loop as fast as possible, streaming to a client process."""
    from flightsim.sitl import Sitl, SitlOptions

    client = subprocess.Popen([sys.executable, "-m", "vantage.bench.bench_sim", "--client"],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    sitl = None
    try:
        said = client.stdout.readline().split()
        if len(said) != 3 or said[0] != "ready":
            raise RuntimeError(f"benchmark client did not start (it said {said})")
        ports = [int(p) for p in said[1:]]
        opts = SitlOptions(speed_factor=0, api_port=0, gcs_port=0,
                           api_target=ports[0], gcs_target=ports[1])
        sitl = Sitl(opts, VehicleConfig(physics_hz=physics_hz))
        wall_end = time.monotonic() + 10.0
        while sitl.endpoint.counters.messages == 0:  # connected: the client's heartbeat came
            sitl.run(0.1)
            time.sleep(0.01)
            if time.monotonic() > wall_end:
                raise RuntimeError("benchmark client never answered")
        c = sitl.commander
        c.params.set("MIS_TAKEOFF_ALT", 10.0)
        sent0, sim0 = sitl.endpoint.counters.sent, sitl.sim.time_s
        t0 = time.perf_counter()
        c.arm()
        c.takeoff()
        sitl.run(min(12.0, seconds / 2))
        c.orbit_start((10.0, 0.0, -10.0), 10.0, 4.0, 0)
        sitl.run(seconds - (sitl.sim.time_s - sim0))
        wall = time.perf_counter() - t0
        sim_s = sitl.sim.time_s - sim0
        sent = sitl.endpoint.counters.sent - sent0
    finally:
        if sitl is not None:
            sitl.close()
        if client.poll() is None:
            client.send_signal(signal.SIGTERM)
        out, _ = client.communicate(timeout=10)
    received = json.loads(out.strip().splitlines()[-1])["messages"] if out.strip() else 0
    return {"rtf_mavlink": sim_s / wall, "mavlink_msgs_per_sim_s": sent / sim_s,
            "client_received": received, "mavlink_sim_s": sim_s}


def bench_sim(seconds: float = 120.0, physics_hz: int = 500, repeats: int = 3) -> dict:
    """Measure the sim's real-time factor against bare JSBSim, and with MAVLink.

    The full loop and bare JSBSim are interleaved ``repeats`` times and each
    keeps its best run (the one least disturbed by the rest of the machine);
    ``ratio`` is best / best. ``rtf_mavlink`` is the best of ``repeats`` runs of
    ``vantage sim``'s loop streaming at PX4 rates to a client process.
    """
    config = VehicleConfig(physics_hz=physics_hz)
    rtfs, raws, walls = [], [], []
    for _ in range(repeats):
        sim = Simulation(config)
        t0 = time.perf_counter()
        _square_mission(sim, seconds)
        walls.append(time.perf_counter() - t0)
        rtfs.append(sim.time_s / walls[-1])
        raws.append(raw_jsbsim_rtf(physics_hz, int(seconds * physics_hz)))
    rtf, raw = max(rtfs), max(raws)
    mav = max((mavlink_rtf(seconds, physics_hz) for _ in range(repeats)),
              key=lambda r: r["rtf_mavlink"])
    return {
        "bench": "sim",
        "physics_hz": physics_hz,
        "sim_s": seconds,
        "wall_s": round(min(walls), 3),
        "rtf": round(rtf, 1),
        "raw_jsbsim_rtf": round(raw, 1),
        "ratio": round(rtf / raw, 3),
        "rtf_mavlink": round(mav["rtf_mavlink"], 1),
        "mavlink_msgs_per_sim_s": round(mav["mavlink_msgs_per_sim_s"], 1),
        "mavlink_client_received": mav["client_received"],
        "repeats": repeats,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "jsbsim": jsbsim.__version__,
    }


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--client":
        _client_main()
