"""Teleport ("supervisor") vehicle: a pose set directly, no physics.

As Webots' Supervisor in the paper: for ``vantage sim --teleport`` and for
driving the camera streamer and other step observers without the FDM. It
offers the part of :class:`flightsim.vehicle.Simulation` that observers and the
MAVLink endpoint read — ``time_us``, ``time_s``, ``step(n)``, ``run_for(s)``,
``state()`` — so they run unchanged::

    vehicle = TeleportVehicle()
    vehicle.set_pose((10.0, -4.0, -8.0), yaw_rad=0.5)
    vehicle.run_for(1 / 30)
    streamer.on_step(vehicle, commander)

Velocity is the finite difference between the last two poses set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.fdm import MotorState
from flightsim.vehicle.sim import VehicleState
from vantage_shared.frames import (
    GRAVITY_M_S2,
    LocalFrame,
    Quat,
    euler_to_quat,
    quat_rotate_inv,
    quat_to_euler,
)

_ZERO4 = (0.0, 0.0, 0.0, 0.0)


class TeleportVehicle:
    def __init__(self, config: VehicleConfig | None = None):
        self.config = config or VehicleConfig()
        self.dt_s = 1.0 / self.config.physics_hz
        home = self.config.home
        self.frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)
        self._step = 0
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._pose_time_us = 0
        self.armed = False

    @property
    def time_us(self) -> int:
        return (self._step * 1_000_000) // self.config.physics_hz

    @property
    def time_s(self) -> float:
        return self._step * self.dt_s

    def step(self, n: int = 1) -> None:
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        self._step += n

    def run_for(self, seconds: float) -> None:
        if not math.isfinite(seconds) or seconds < 0:
            raise ValueError(f"seconds must be finite and >= 0, got {seconds}")
        self.step(int(round(seconds * self.config.physics_hz)))

    def set_pose(self, pos_ned_m: Sequence[float], yaw_rad: float | None = None,
                 q_ned_frd: Quat | None = None) -> None:
        """Put the vehicle at ``pos_ned_m`` with heading ``yaw_rad`` (level) or
        full attitude ``q_ned_frd``; keeps the attitude when neither is given."""
        pos = tuple(float(x) for x in pos_ned_m)
        if len(pos) != 3 or not all(math.isfinite(x) for x in pos):
            raise ValueError(f"pos_ned_m must be three finite numbers, got {pos_ned_m}")
        dt = (self.time_us - self._pose_time_us) / 1e6
        self._vel = tuple((a - b) / dt for a, b in zip(pos, self._pos, strict=True)) \
            if dt > 0 else (0.0, 0.0, 0.0)
        self._pos, self._pose_time_us = pos, self.time_us
        if q_ned_frd is not None:
            self._q = tuple(float(x) for x in q_ned_frd)
        elif yaw_rad is not None:
            self._q = euler_to_quat(0.0, 0.0, float(yaw_rad))

    def state(self) -> VehicleState:
        lat, lon, alt = self.frame.to_geodetic(*self._pos)
        on_ground = self._pos[2] >= 0.0
        return VehicleState(
            time_us=self.time_us, pos_ned_m=self._pos, vel_ned_m_s=self._vel, q_ned_frd=self._q,
            euler_rad=quat_to_euler(self._q), rates_frd_rad_s=(0.0, 0.0, 0.0),
            specific_force_frd_m_s2=quat_rotate_inv(self._q, (0.0, 0.0, -GRAVITY_M_S2)),
            lat_deg=lat, lon_deg=lon, alt_m=alt,
            motors=MotorState(_ZERO4, _ZERO4, _ZERO4, _ZERO4), energy_j=0.0,
            ground_contact=on_ground, landed=on_ground, armed=self.armed)
