"""``vantage fly``: the F450 in-process, no MAVLink.

The vehicle takes off from the ground, flies a square of position setpoints,
comes back, descends and lands, disarms on touchdown; it prints a telemetry
summary and saves a plot of the track and a CSV of the telemetry.
(``vantage demo``, the active-perception journey, is :mod:`vantage.demo`.)
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from flightsim.vehicle import Setpoint, Simulation, VehicleConfig
from flightsim.vehicle.config import WindConfig
from vantage_shared.artifacts import write_figure_png, write_text_atomic


@dataclass
class FlightLog:
    """Telemetry sampled at ``rate_hz`` of sim time."""

    rate_hz: float
    rows: list[dict] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    def record(self, sim: Simulation, phase: str) -> None:
        s = sim.state()
        self.rows.append({
            "t_s": s.time_us / 1e6,
            "phase": phase,
            "n_m": s.pos_ned_m[0], "e_m": s.pos_ned_m[1], "d_m": s.pos_ned_m[2],
            "vn_m_s": s.vel_ned_m_s[0], "ve_m_s": s.vel_ned_m_s[1], "vd_m_s": s.vel_ned_m_s[2],
            "roll_deg": math.degrees(s.euler_rad[0]), "pitch_deg": math.degrees(s.euler_rad[1]),
            "yaw_deg": math.degrees(s.euler_rad[2]),
            "thrust_n": sum(s.motors.thrust_n), "power_w": sum(s.motors.power_w),
            "energy_j": s.energy_j, "armed": s.armed, "landed": s.landed,
        })

    def csv_text(self) -> str:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(self.rows[0]))
        writer.writeheader()
        writer.writerows(self.rows)
        return buf.getvalue()


class FlightError(RuntimeError):
    """The scripted flight did not do what it should (timeout, not landed)."""


def _fly_until(sim: Simulation, log: FlightLog, phase: str, done, timeout_s: float) -> float:
    """Step until ``done(state)`` holds, logging; timeout in *sim* seconds."""
    t0 = sim.time_s
    every = max(1, round(sim.config.physics_hz / log.rate_hz))
    while True:
        sim.step(every)
        log.record(sim, phase)
        if done(sim.state()):
            return sim.time_s - t0
        if sim.time_s - t0 > timeout_s:
            raise FlightError(f"{phase}: not done after {timeout_s:.0f} s of sim time")


def fly_square(config: VehicleConfig | None = None, altitude_m: float = 10.0,
               side_m: float = 20.0, hold_s: float = 2.0, log_rate_hz: float = 10.0) -> FlightLog:
    """Take off to ``altitude_m``, fly a ``side_m`` square, return, land, disarm."""
    if not (1.0 <= altitude_m <= 100.0):
        raise ValueError(f"altitude_m must be in [1, 100], got {altitude_m}")
    if not (1.0 <= side_m <= 500.0):
        raise ValueError(f"side_m must be in [1, 500], got {side_m}")
    sim = Simulation(config or VehicleConfig())
    log = FlightLog(log_rate_hz)
    log.record(sim, "ground")
    sim.arm()
    log.events.append((sim.time_s, "armed"))
    d = -altitude_m

    def near(n, e, dd, tol=0.3):
        return lambda s: math.dist(s.pos_ned_m, (n, e, dd)) < tol and \
            math.hypot(*s.vel_ned_m_s) < 0.3

    sim.set_setpoint(Setpoint.position(0.0, 0.0, d, yaw_rad=0.0))
    _fly_until(sim, log, "takeoff", near(0.0, 0.0, d), 30.0)
    log.events.append((sim.time_s, f"at {altitude_m:.0f} m"))
    for n, e in ((side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)):
        yaw = math.atan2(e - log.rows[-1]["e_m"], n - log.rows[-1]["n_m"])
        sim.set_setpoint(Setpoint.position(n, e, d, yaw_rad=yaw))
        _fly_until(sim, log, "square", near(n, e, d), 30.0)
        log.events.append((sim.time_s, f"corner ({n:.0f}, {e:.0f})"))
        t_hold = sim.time_s + hold_s
        _fly_until(sim, log, "square", lambda s, t=t_hold: s.time_us / 1e6 >= t, hold_s + 1)
    # descend: fast to 2 m, then PX4's MPC_LAND_SPEED (0.7 m/s) to touchdown
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -2.0))
    _fly_until(sim, log, "descend", near(0.0, 0.0, -2.0, 0.5), 30.0)
    sim.set_setpoint(Setpoint.velocity(0.0, 0.0, 0.7))
    _fly_until(sim, log, "land", lambda s: s.landed, 30.0)
    log.events.append((sim.time_s, "touchdown"))
    # PX4 disarms after COM_DISARM_LAND (2 s) on the ground
    t_disarm = sim.time_s + 2.0
    _fly_until(sim, log, "landed", lambda s: s.time_us / 1e6 >= t_disarm, 3.0)
    sim.disarm()
    log.events.append((sim.time_s, "disarmed"))
    _fly_until(sim, log, "disarmed", lambda s: True, 1.0)
    return log


def summarize(log: FlightLog) -> dict:
    rows = log.rows
    dist = sum(math.dist((a["n_m"], a["e_m"], a["d_m"]), (b["n_m"], b["e_m"], b["d_m"]))
               for a, b in zip(rows, rows[1:], strict=False))
    airborne = [r for r in rows if r["phase"] in ("square",)]
    return {
        "flight_time_s": round(rows[-1]["t_s"], 2),
        "distance_m": round(dist, 1),
        "max_speed_m_s": round(max(math.hypot(r["vn_m_s"], r["ve_m_s"], r["vd_m_s"])
                                   for r in rows), 2),
        "max_altitude_m": round(-min(r["d_m"] for r in rows), 2),
        "max_tilt_deg": round(max(math.hypot(r["roll_deg"], r["pitch_deg"]) for r in rows), 1),
        "mean_power_w": round(sum(r["power_w"] for r in airborne) / max(len(airborne), 1), 1),
        "energy_j": round(rows[-1]["energy_j"], 1),
        "final_pos_ned_m": [round(rows[-1][k], 3) for k in ("n_m", "e_m", "d_m")],
        "landed": bool(rows[-1]["landed"]),
        "armed": bool(rows[-1]["armed"]),
    }


def plot(log: FlightLog, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = log.rows
    t = [r["t_s"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    ax.plot([r["e_m"] for r in rows], [r["n_m"] for r in rows], lw=1.5)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("track, top view")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, [-r["d_m"] for r in rows], label="altitude (m)")
    ax.plot(t, [math.hypot(r["vn_m_s"], r["ve_m_s"]) for r in rows], label="ground speed (m/s)")
    for ts, text in log.events:
        ax.axvline(ts, color="grey", lw=0.5)
        ax.text(ts, ax.get_ylim()[1] if ax.get_ylim()[1] > 1 else 10, text, rotation=90,
                fontsize=7, va="top", ha="right", color="grey")
    ax.set_xlabel("sim time (s)")
    ax.set_title("altitude and speed")
    ax.legend(loc="center right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t, [r["power_w"] for r in rows], color="tab:red", label="electrical power (W)")
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("W")
    ax2 = ax.twinx()
    ax2.plot(t, [r["energy_j"] / 1000 for r in rows], color="tab:purple", label="energy (kJ)")
    ax2.set_ylabel("kJ")
    ax.set_title("motor power and energy")
    ax.grid(alpha=0.3)
    fig.suptitle("Vantage F450 SITL: take-off, square, landing (JSBSim + PX4-style cascade)")
    fig.tight_layout()
    return write_figure_png(path, fig, dpi=110)


def run_fly(altitude_m: float = 10.0, side_m: float = 20.0, wind_ned_m_s=(0.0, 0.0, 0.0),
            turbulence: str = "none", out_dir: str | Path = "out/demo", seed: int = 0) -> dict:
    """Fly the scripted journey, write ``track.png`` and ``telemetry.csv``; return summary."""
    config = VehicleConfig(seed=seed, wind=WindConfig(velocity_ned_m_s=tuple(wind_ned_m_s),
                                                      turbulence=turbulence))
    t0 = time.perf_counter()
    log = fly_square(config, altitude_m=altitude_m, side_m=side_m)
    wall = time.perf_counter() - t0
    out = Path(out_dir)
    summary = summarize(log)
    summary["wall_s"] = round(wall, 2)
    summary["plot"] = str(plot(log, out / "track.png"))
    summary["telemetry"] = str(write_text_atomic(out / "telemetry.csv", log.csv_text()))
    return summary


def _add_fly_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--altitude", type=float, default=10.0, help="flight altitude, m")
    parser.add_argument("--side", type=float, default=20.0, help="side of the square, m")
    parser.add_argument("--wind", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("N", "E", "D"), help="steady wind, m/s NED")
    parser.add_argument("--turbulence", choices=["none", "light", "moderate", "severe"],
                        default="none", help="Dryden turbulence (default none)")
    parser.add_argument("--seed", type=int, default=0,
                        help="JSBSim's random seed: its turbulence (default 0)")
    parser.add_argument("--out", default="out/demo", help="output folder")


def _print_summary(summary: dict) -> None:
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"  {key:<{width}}  {value}")


def _runner(banner: str):
    def run(args) -> int:
        print(banner)
        summary = run_fly(args.altitude, args.side, args.wind, args.turbulence, args.out,
                          args.seed)
        _print_summary(summary)
        return 0 if summary["landed"] and not summary["armed"] else 1

    return run


def setup_fly(parser: argparse.ArgumentParser):
    _add_fly_args(parser)
    return _runner("Flying a take-off, a square of position setpoints and a landing ...")
