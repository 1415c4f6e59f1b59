"""The flight-dynamics model: JSBSim's shipped F450 quadcopter.

This module is the JSBSim edge: it owns every conversion from JSBSim's units
(ft, lbs, slugs, hp) to SI, and from JSBSim's property tree to plain floats.

The F450 model (jsbsim's ``aircraft/F450``) has four DJI E305 brushless-DC
motors driving 9.4-inch propellers, 1.4 kg, its own inertia and three gear
contacts. Its stabiliser is disengaged (``fcs/ScasEngage = 0``) and the four
ESCs are driven directly through the model's external inputs
``fcs/cmd{FR,AL,FL,AR}_ext_nd``: our controller is the flight controller.

Motor order is JSBSim's, which is also PX4's quad-X order:

====  ===========  =========================  ==================
idx   JSBSim name  position (FRD, m)          reaction yaw
====  ===========  =========================  ==================
0     front right  (+0.1651, +0.1651)         + (nose right)
1     aft left     (-0.1651, -0.1651)         +
2     front left   (+0.1651, -0.1651)         -
3     aft right    (-0.1651, +0.1651)         -
====  ===========  =========================  ==================
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass

import jsbsim

from flightsim.vehicle.config import VehicleConfig
from vantage_shared.frames import LocalFrame

FT_TO_M = 0.3048
LBF_TO_N = 4.4482216152605
SLUG_TO_KG = 14.593902937206364
M_S_TO_FPS = 1.0 / FT_TO_M

MOTOR_NAMES = ("FR", "AL", "FL", "AR")
# Motor x (forward) and y (right) arms in the FRD body frame, m.
MOTOR_ARM_M = 0.1651
MOTOR_XY_FRD_M = (
    (MOTOR_ARM_M, MOTOR_ARM_M),
    (-MOTOR_ARM_M, -MOTOR_ARM_M),
    (MOTOR_ARM_M, -MOTOR_ARM_M),
    (-MOTOR_ARM_M, MOTOR_ARM_M),
)
MOTOR_YAW_SIGN = (1.0, 1.0, -1.0, -1.0)
# Height of the CG above the ground when resting on the gear (Gear.xml), m.
GEAR_HEIGHT_M = 0.1524
MOTOR_MAX_VOLTS = 14.63  # engine/DJI_E305.xml <maxvolts>

# MIL-F-8785C probability-of-exceedance index, JSBSim's "severity".
_TURBULENCE_SEVERITY = {"none": 0, "light": 1, "moderate": 3, "severe": 5}


@contextlib.contextmanager
def _quiet_stdout():
    """JSBSim's C++ core prints to fds 1 and 2 while loading (version notices,
    "Failed to tie property" for the sensors the shipped F450 references but
    does not ship); keep our output clean."""
    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:  # no such stream
                continue
        with open(os.devnull, "wb") as null:
            for fd, _ in saved:
                os.dup2(null.fileno(), fd)
            yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


@dataclass(frozen=True, slots=True)
class MotorState:
    """Per-motor readings, JSBSim engine order (FR, AL, FL, AR)."""

    esc: tuple[float, float, float, float]
    rpm: tuple[float, float, float, float]
    thrust_n: tuple[float, float, float, float]
    power_w: tuple[float, float, float, float]  # electrical, V * I


class F450:
    """One JSBSim F450, stepped at a fixed rate, read and written through
    pre-resolved property nodes (a node read costs ~50 ns; a string lookup ~350 ns).
    """

    def __init__(self, config: VehicleConfig):
        self.config = config
        self.dt_s = 1.0 / config.physics_hz
        self.frame = LocalFrame(config.home.lat_deg, config.home.lon_deg, config.home.alt_m)
        root = jsbsim.get_default_root_dir()
        with _quiet_stdout():
            fdm = jsbsim.FGFDMExec(root, None)
            fdm.set_debug_level(0)
            if not fdm.load_model("F450"):
                raise RuntimeError(f"JSBSim could not load the F450 model from {root}")
        self._fdm = fdm
        fdm.set_dt(self.dt_s)
        pm = fdm.get_property_manager()

        def node(name: str):
            n = pm.get_node(name, False)
            if n is None:
                raise RuntimeError(f"JSBSim F450 has no property {name!r}")
            return n

        self._esc_set = tuple(node(f"fcs/cmd{m}_ext_nd").set_double_value for m in MOTOR_NAMES)
        g = lambda name: node(name).get_double_value  # noqa: E731
        # body rates (inertial, as a gyro measures), rad/s
        self.get_p, self.get_q, self.get_r = (
            g("velocities/pi-rad_sec"),
            g("velocities/qi-rad_sec"),
            g("velocities/ri-rad_sec"),
        )
        self.get_phi, self.get_theta, self.get_psi = (
            g("attitude/phi-rad"),
            g("attitude/theta-rad"),
            g("attitude/psi-rad"),
        )
        self._ecef = (g("position/ecef-x-ft"), g("position/ecef-y-ft"), g("position/ecef-z-ft"))
        self._vel = tuple(g(f"velocities/v-{a}-fps") for a in ("north", "east", "down"))
        self._lat = g("position/lat-geod-deg")
        self._lon = g("position/long-gc-deg")
        self._alt = g("position/geod-alt-ft")
        self._forces = tuple(g(f"forces/fb{a}-total-lbs") for a in "xyz")
        self._mass = g("inertia/mass-slugs")
        self._wow = tuple(g(f"gear/unit[{i}]/WOW") for i in range(3))
        eng = ("propulsion/engine",) + tuple(f"propulsion/engine[{i}]" for i in (1, 2, 3))
        self._rpm = tuple(g(f"{e}/propeller-rpm") for e in eng)
        self._thrust = tuple(g(f"{e}/thrust-lbs") for e in eng)
        self.get_current = tuple(g(f"{e}/current-amperes") for e in eng)
        self._time = g("simulation/sim-time-sec")
        self._run = fdm.run
        self.esc = [0.0, 0.0, 0.0, 0.0]
        self.reset()

    # -------------------------------------------------------------- set-up

    def reset(self) -> None:
        """Back to the initial condition of the config (time 0)."""
        c = self.config
        fdm = self._fdm
        fdm["simulation/randomseed"] = c.seed
        fdm["fcs/ScasEngage"] = 0.0
        fdm["fcs/throttle-cmd-norm"] = 0.0
        fdm["ic/terrain-elevation-ft"] = c.home.alt_m * M_S_TO_FPS
        if c.initial_pos_ned_m is None:
            n, e, d = 0.0, 0.0, -GEAR_HEIGHT_M
        else:
            n, e, d = c.initial_pos_ned_m
        self._initial_conditions(n, e, d, math.radians(c.initial_yaw_deg))
        self.set_motors(0.0, 0.0, 0.0, 0.0)

    def place(self, pos_ned_m: tuple[float, float, float], yaw_rad: float) -> None:
        """Put the vehicle at rest at ``pos_ned_m`` with heading ``yaw_rad``, level,
        through JSBSim's initial conditions (the teleport API; time is not reset)."""
        n, e, d = (float(c) for c in pos_ned_m)
        if not all(math.isfinite(c) for c in (n, e, d, yaw_rad)):
            raise ValueError(f"teleport target must be finite, got {pos_ned_m}, {yaw_rad}")
        self._initial_conditions(n, e, min(d, -GEAR_HEIGHT_M), yaw_rad)  # never underground

    def _initial_conditions(self, n: float, e: float, d: float, yaw_rad: float) -> None:
        """At rest and level at local NED ``(n, e, d)``, heading ``yaw_rad``."""
        fdm = self._fdm
        lat, lon, alt = self.frame.to_geodetic(n, e, d)
        fdm["ic/lat-geod-deg"] = lat
        fdm["ic/long-gc-deg"] = lon
        fdm["ic/h-agl-ft"] = (alt - self.config.home.alt_m) * M_S_TO_FPS
        fdm["ic/psi-true-deg"] = math.degrees(yaw_rad) % 360.0
        for key in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec",
                    "ic/r-rad_sec", "ic/phi-deg", "ic/theta-deg"):
            fdm[key] = 0.0
        with _quiet_stdout():
            if not fdm.run_ic():
                raise RuntimeError("JSBSim rejected the initial conditions")
        self._apply_wind()  # after run_ic, which clears the atmosphere's wind

    def _apply_wind(self) -> None:
        fdm = self._fdm
        w = self.config.wind
        fdm["atmosphere/wind-north-fps"] = w.velocity_ned_m_s[0] * M_S_TO_FPS
        fdm["atmosphere/wind-east-fps"] = w.velocity_ned_m_s[1] * M_S_TO_FPS
        fdm["atmosphere/wind-down-fps"] = w.velocity_ned_m_s[2] * M_S_TO_FPS
        severity = _TURBULENCE_SEVERITY[w.turbulence]
        if severity:
            # Low-altitude Dryden intensity scales with the wind at 20 ft (MIL-F-8785C);
            # the severity index sets the high-altitude intensity.
            w20 = max(math.hypot(w.velocity_ned_m_s[0], w.velocity_ned_m_s[1]), 1.0)
            fdm["atmosphere/turb-type"] = 3  # ttMilspec: Dryden, MIL-F-8785C
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20 * M_S_TO_FPS
            fdm["atmosphere/turbulence/milspec/severity"] = severity
            fdm["atmosphere/psiw-rad"] = math.atan2(w.velocity_ned_m_s[1], w.velocity_ned_m_s[0])
        else:
            fdm["atmosphere/turb-type"] = 0

    # -------------------------------------------------------------- hot path

    def set_motors(self, e0: float, e1: float, e2: float, e3: float) -> None:
        """Normalised ESC commands in [0, 1], JSBSim order (FR, AL, FL, AR)."""
        s = self._esc_set
        esc = self.esc
        esc[0] = e0
        esc[1] = e1
        esc[2] = e2
        esc[3] = e3
        s[0](e0)
        s[1](e1)
        s[2](e2)
        s[3](e3)

    def step(self) -> None:
        self._run()

    # -------------------------------------------------------------- reads (SI)

    @property
    def time_s(self) -> float:
        return self._time()

    def pos_ned_m(self) -> tuple[float, float, float]:
        x, y, z = self._ecef
        return self.frame.ecef_to_ned(x() * FT_TO_M, y() * FT_TO_M, z() * FT_TO_M)

    def vel_ned_m_s(self) -> tuple[float, float, float]:
        n, e, d = self._vel
        return (n() * FT_TO_M, e() * FT_TO_M, d() * FT_TO_M)

    def vel_down_fps(self) -> float:
        """Down velocity in ft/s, unconverted (the hot path's crash check)."""
        return self._vel[2]()

    def geodetic(self) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, alt_m)``, WGS-84."""
        return (self._lat(), self._lon(), self._alt() * FT_TO_M)

    def specific_force_frd_m_s2(self) -> tuple[float, float, float]:
        """What an accelerometer at the CG reads: non-gravitational force / mass."""
        m = self._mass() * SLUG_TO_KG
        fx, fy, fz = self._forces
        k = LBF_TO_N / m
        return (fx() * k, fy() * k, fz() * k)

    def mass_kg(self) -> float:
        return self._mass() * SLUG_TO_KG

    def ground_contact(self) -> bool:
        a, b, c = self._wow
        return a() > 0.5 or b() > 0.5 or c() > 0.5

    def electrical_power_w(self) -> float:
        """Total electrical power now: sum of V * I over the motors (V = esc * Vmax)."""
        c = self.get_current
        e = self.esc
        return MOTOR_MAX_VOLTS * (e[0] * c[0]() + e[1] * c[1]() + e[2] * c[2]() + e[3] * c[3]())

    def motors(self) -> MotorState:
        esc = tuple(self.esc)
        return MotorState(
            esc=esc,  # type: ignore[arg-type]
            rpm=tuple(f() for f in self._rpm),  # type: ignore[arg-type]
            thrust_n=tuple(f() * LBF_TO_N for f in self._thrust),  # type: ignore[arg-type]
            power_w=tuple(  # type: ignore[arg-type]
                MOTOR_MAX_VOLTS * e * c() for e, c in zip(esc, self.get_current, strict=True)
            ),
        )

    def __getitem__(self, name: str) -> float:
        """Raw property access (JSBSim units) for diagnostics and tests."""
        return self._fdm[name]

    def __setitem__(self, name: str, value: float) -> None:
        self._fdm[name] = value
