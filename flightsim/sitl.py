"""``vantage sim``: the simulated vehicle as a PX4-compatible MAVLink process.

One loop, one clock. Each tick (``1 / loop_hz`` of sim time, 10 ms by default):

1. read and handle every waiting datagram (:meth:`MavlinkEndpoint.poll`);
2. the commander decides (modes, failsafes) and sets the controller's setpoint;
3. the physics advance one chunk (in ``--teleport`` mode only the clock does);
4. every step observer's ``on_step(sim, commander)`` runs — the hook for the
   camera streamer and the collision checker of the world;
5. telemetry whose sim-time interval has elapsed goes out.

``--speed-factor X`` paces sim time at X times wall time; ``0`` runs as fast as
possible. Every timeout (offboard loss, auto-disarm, mission retries) is in sim
time, so it scales with X.
"""

from __future__ import annotations

import argparse
import logging
import select
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from flightsim.autopilot.commander import Commander
from flightsim.mavlink.endpoint import MavlinkEndpoint
from flightsim.mavlink.transport import px4_links
from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.sim import Simulation
from vantage_shared.mavlink_signing import load_signing_key

log = logging.getLogger(__name__)

UID_BASE = 0x56414E5400000000  # "VANT" in the high bytes; + instance + 1


class StepObserver(Protocol):
    def on_step(self, sim: Simulation, commander: Commander) -> None: ...


@dataclass(frozen=True)
class SitlOptions:
    instance: int = 0
    speed_factor: float = 1.0  # 0: as fast as possible
    loop_hz: int = 100
    headless: bool = True
    teleport: bool = False
    signing_key: Path | None = None
    tlog: Path | None = None
    vehicle: str = "f450"
    duration_s: float | None = None  # sim seconds, then exit (None: until stopped)
    host: str = "127.0.0.1"
    api_port: int | None = None
    gcs_port: int | None = None
    api_target: int | None = None
    gcs_target: int | None = None

    def __post_init__(self):
        if not 0 <= self.instance <= 200:
            raise ValueError(f"--instance must be in [0, 200], got {self.instance}")
        if not (self.speed_factor == 0 or 0.01 <= self.speed_factor <= 1000):
            raise ValueError(f"--speed-factor must be 0 (as fast as possible) or in "
                             f"[0.01, 1000], got {self.speed_factor}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError("--duration must be > 0")


class Sitl:
    """The vehicle, its commander and its endpoint, stepped together."""

    def __init__(self, options: SitlOptions | None = None, config: VehicleConfig | None = None):
        o = options or SitlOptions()
        self.options = o
        if config is None:
            config = VehicleConfig.named(o.vehicle)
        self.sim = Simulation(config)
        self.commander = Commander(self.sim, teleport=o.teleport)
        key = load_signing_key(o.signing_key) if o.signing_key else None
        links = px4_links(o.instance, host=o.host, signing_key=key, api_port=o.api_port,
                          gcs_port=o.gcs_port, api_target=o.api_target,
                          gcs_target=o.gcs_target)
        self.endpoint = MavlinkEndpoint(self.commander, links, sysid=1 + o.instance,
                                        uid=UID_BASE + o.instance + 1, tlog=o.tlog)
        self.observers: list[StepObserver] = []
        hz = config.physics_hz
        if hz % o.loop_hz:
            raise ValueError(f"loop rate {o.loop_hz} Hz must divide the physics rate {hz} Hz")
        self.steps_per_tick = hz // o.loop_hz
        self._stop = False

    def add_observer(self, observer: StepObserver) -> None:
        """Call ``observer.on_step(sim, commander)`` after every tick (every 1/loop_hz s)."""
        self.observers.append(observer)

    def stop(self) -> None:
        self._stop = True

    def tick(self) -> None:
        self.endpoint.poll()
        self.commander.update()
        if self.commander.teleport_mode:
            self.sim.advance_clock(self.steps_per_tick)
        else:
            self.sim.step(self.steps_per_tick)
        for ob in self.observers:
            ob.on_step(self.sim, self.commander)
        self.endpoint.send_due()

    def run(self, duration_s: float | None = None,
            until: Callable[[], bool] | None = None) -> None:
        """Run until ``duration_s`` of sim time pass, ``until()`` is true, or :meth:`stop`."""
        o = self.options
        speed = o.speed_factor
        sim = self.sim
        end_us = None if duration_s is None else sim.time_us + int(duration_s * 1e6)
        socks = [link.sock for link in self.endpoint.links]
        wall0 = time.perf_counter()
        sim0 = sim.time_s
        busy = 0.0
        last_load = wall0
        while not self._stop:
            if end_us is not None and sim.time_us >= end_us:
                break
            if until is not None and until():
                break
            t0 = time.perf_counter()
            self.tick()
            t1 = time.perf_counter()
            busy += t1 - t0
            if speed > 0:
                ahead = wall0 + (sim.time_s - sim0) / speed - t1
                if ahead > 0:
                    # sleep on the sockets, so commands are answered as they arrive
                    r, _, _ = select.select(socks, [], [], ahead)
                    if r:
                        self.endpoint.poll()
                        rest = wall0 + (sim.time_s - sim0) / speed - time.perf_counter()
                        if rest > 0:
                            time.sleep(rest)
                elif ahead < -1.0:
                    wall0 -= ahead  # fell behind by over 1 s: do not try to catch up
            if t1 - last_load >= 1.0:
                self.endpoint.ctx.load_permille = min(1000, int(1000 * busy / (t1 - last_load)))
                busy, last_load = 0.0, t1

    def close(self) -> None:
        self.endpoint.close()


# ------------------------------------------------------------------ CLI


def _speed_factor(text: str) -> float:
    if text.strip().lower() in ("max", "inf", "afap"):
        return 0.0
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or 'max': {text!r}") from None


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("--instance", type=int, default=0,
                        help="vehicle instance I: sysid 1+I, ports 14540+I / 14580+I / 18570+I")
    parser.add_argument("--speed-factor", type=_speed_factor, default=1.0,
                        help="sim time per wall time (0 or 'max': as fast as possible)")
    parser.add_argument("--headless", action="store_true",
                        help="no GUI windows (the default until the world has a viewer)")
    parser.add_argument("--teleport", action="store_true",
                        help="do not fly: position setpoints and DO_REPOSITION place the vehicle")
    parser.add_argument("--signing-key", type=Path, default=None,
                        help="MAVLink 2 signing key file (64 hex digits, 32 bytes, or passphrase)")
    parser.add_argument("--tlog", type=Path, default=None, help="log every message to this .tlog")
    parser.add_argument("--vehicle", default="f450", help="configs/vehicles/NAME.yaml")
    parser.add_argument("--duration", type=float, default=None, help="stop after N sim seconds")
    parser.add_argument("--api-port", type=int, default=None, help="local port of the API link")
    parser.add_argument("--gcs-port", type=int, default=None, help="local port of the GCS link")
    parser.add_argument("--api-target", type=int, default=None,
                        help="port the API link sends to (default 14540+I; 0: none)")
    parser.add_argument("--gcs-target", type=int, default=None,
                        help="port the GCS link sends to (default 14550; 0: none)")
    parser.add_argument("--world", default=None,
                        help="attach a world (configs/worlds/NAME.yaml or a .yaml path): camera "
                             "stream, collisions, CAMERA_INFORMATION")
    parser.add_argument("--world-seed", type=int, default=0, help="layout seed of --world")
    parser.add_argument("--camera-pitch", type=float, default=None,
                        help="gimbal pitch in deg (negative down) until one is commanded")
    parser.add_argument("--video-port", type=int, default=5600,
                        help="UDP port the camera frames are sent to on --video-host")
    parser.add_argument("--video-host", default="127.0.0.1", help="host the frames go to")
    parser.add_argument("--render-worker", action="store_true",
                        help="render the camera in a second process (the loop keeps stepping)")
    parser.add_argument("--camera-fps", type=float, default=None,
                        help="camera frames per second of sim time (default the world's, 30); "
                             "fewer frames leave more CPU for the loop at a high speed factor")
    parser.add_argument("--wind", type=float, nargs=3, default=None, metavar=("N", "E", "D"),
                        help="steady wind, m/s NED (where the air blows to; default the "
                             "vehicle file's)")
    parser.add_argument("--turbulence", choices=["none", "light", "moderate", "severe"],
                        default=None, help="Dryden turbulence (default the vehicle file's)")
    return run_cli


def vehicle_config(name: str, wind_ned_m_s=None, turbulence: str | None = None) -> VehicleConfig:
    """``configs/vehicles/NAME.yaml`` with the command line's wind over its own."""
    config = VehicleConfig.named(name)
    if wind_ned_m_s is None and turbulence is None:
        return config
    from pydantic import ValidationError

    from flightsim.vehicle.config import WindConfig

    wind = config.wind.model_dump()
    if wind_ned_m_s is not None:
        wind["velocity_ned_m_s"] = tuple(wind_ned_m_s)
    if turbulence is not None:
        wind["turbulence"] = turbulence
    try:
        return config.model_copy(update={"wind": WindConfig(**wind)})
    except ValidationError as err:
        reason = err.errors()[0]["msg"].removeprefix("Value error, ")
        raise ValueError(f"--wind {tuple(wind_ned_m_s)}: {reason}") from None


def run_cli(args: argparse.Namespace) -> int:
    opts = SitlOptions(instance=args.instance, speed_factor=args.speed_factor,
                       headless=args.headless, teleport=args.teleport,
                       signing_key=args.signing_key, tlog=args.tlog, vehicle=args.vehicle,
                       duration_s=args.duration, api_port=args.api_port,
                       gcs_port=args.gcs_port, api_target=args.api_target,
                       gcs_target=args.gcs_target)
    sitl = Sitl(opts, vehicle_config(args.vehicle, args.wind, args.turbulence))
    attached = None
    if args.world is not None:
        from flightsim.sitl_world import attach_world

        try:
            attached = attach_world(sitl, args.world, seed=args.world_seed,
                                    camera_pitch_deg=args.camera_pitch,
                                    camera_fps=args.camera_fps,
                                    video_dests=[(args.video_host, args.video_port)],
                                    render_worker=args.render_worker)
        except BaseException:
            sitl.close()
            raise
        print(f"vantage sim: world {attached.world.config.name} seed {args.world_seed}, "
              f"{len(attached.world.targets)} targets, camera frames to udp "
              f"{args.video_host}:{args.video_port}", flush=True)
    links = ", ".join(f"{lk.name} {lk.sock.getsockname()[1]}->{lk.target[1] if lk.target else '-'}"
                      for lk in sitl.endpoint.links)
    wind = sitl.sim.config.wind
    calm = wind.velocity_ned_m_s == (0.0, 0.0, 0.0) and wind.turbulence == "none"
    blowing = "" if calm else \
        f", wind {wind.velocity_ned_m_s} m/s NED, turbulence {wind.turbulence}"
    print(f"vantage sim: sysid {1 + opts.instance}, udp {links}, speed factor "
          f"{opts.speed_factor or 'max'}{', teleport' if opts.teleport else ''}{blowing}",
          flush=True)

    def _term(signum, frame):
        sitl.stop()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    try:
        sitl.run(opts.duration_s)
    finally:
        c = sitl.endpoint.counters
        print(f"vantage sim: stopped at sim time {sitl.sim.time_s:.2f} s; rx {c.messages} "
              f"messages, dropped bad_crc={c.bad_crc} bad_signature={c.bad_signature} "
              f"malformed={c.malformed} truncated={c.truncated} unknown={c.unknown}", flush=True)
        sitl.close()
        if attached is not None:
            attached.close()
    return 0


