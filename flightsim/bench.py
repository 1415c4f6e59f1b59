"""Benchmarks of the simulated vehicle (``vantage bench sim``).

``rtf`` is simulated seconds per wall second of the full loop (FDM + flight
controller), flying a take-off and a square; ``raw_jsbsim_rtf`` is bare JSBSim
F450 stepping at the same rate with the four motor commands written every step
and nothing else, measured in the same run; ``ratio = rtf / raw_jsbsim_rtf``.
"""

from __future__ import annotations

import os
import platform
import time

import jsbsim

from .config import VehicleConfig
from .control import Setpoint
from .fdm import MOTOR_NAMES, _quiet_stdout
from .sim import Simulation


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


def bench_sim(seconds: float = 120.0, physics_hz: int = 500, repeats: int = 3) -> dict:
    """Measure the sim's real-time factor against bare JSBSim.

    The two are interleaved ``repeats`` times and each keeps its best run (the
    one least disturbed by the rest of the machine); ``ratio`` is best / best.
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
    return {
        "bench": "sim",
        "physics_hz": physics_hz,
        "sim_s": seconds,
        "wall_s": round(min(walls), 3),
        "rtf": round(rtf, 1),
        "raw_jsbsim_rtf": round(raw, 1),
        "ratio": round(rtf / raw, 3),
        "repeats": repeats,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "jsbsim": jsbsim.__version__,
    }
