"""Benchmarks of the simulated vehicle (``vantage bench sim``).

``rtf`` is simulated seconds per wall second of the full loop (FDM + flight
controller), flying a take-off and a square; ``raw_jsbsim_rtf`` is bare JSBSim
F450 stepping at the same rate with the four motor commands written every step
and nothing else, measured in the same run; ``ratio = rtf / raw_jsbsim_rtf``.
"""

from __future__ import annotations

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
    """Measure the sim's real-time factor against bare JSBSim, best of ``repeats``."""
    config = VehicleConfig(physics_hz=physics_hz)
    best = None
    for _ in range(repeats):
        sim = Simulation(config)
        t0 = time.perf_counter()
        _square_mission(sim, seconds)
        wall = time.perf_counter() - t0
        raw = raw_jsbsim_rtf(physics_hz, int(seconds * physics_hz))
        rtf = sim.time_s / wall
        if best is None or rtf / raw > best["ratio"]:
            best = {"rtf": rtf, "raw_jsbsim_rtf": raw, "ratio": rtf / raw, "wall_s": wall}
    return {
        "bench": "sim",
        "physics_hz": physics_hz,
        "sim_s": seconds,
        "wall_s": round(best["wall_s"], 3),
        "rtf": round(best["rtf"], 1),
        "raw_jsbsim_rtf": round(best["raw_jsbsim_rtf"], 1),
        "ratio": round(best["ratio"], 3),
        "repeats": repeats,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "python": platform.python_version(),
        "jsbsim": jsbsim.__version__,
    }
