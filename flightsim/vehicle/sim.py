"""The simulated vehicle: JSBSim F450 + the PX4-style cascade, one clock.

This is the Python API the MAVLink endpoint, the teleport mode and the tests
use::

    sim = Simulation(VehicleConfig())         # on the ground at home
    sim.arm()
    sim.set_setpoint(Setpoint.position(0, 0, -10))
    sim.run_for(8.0)                          # simulated seconds
    s = sim.state()                           # VehicleState, SI, NED/FRD

Loop rates: the rate loop and the FDM run every physics step (default 500 Hz);
the attitude loop every ``attitude_divisor`` steps (250 Hz), the position loop
every ``position_divisor`` steps (50 Hz), as PX4 runs them off its estimator.
The controller sees the true state (an ideal estimator, as in PX4 SITL with a
perfect EKF); :class:`VehicleState` carries the IMU's specific force for
consumers that model sensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.control import (
    AttitudeController,
    ControllerStatus,
    Mixer,
    PositionController,
    RateController,
    Setpoint,
    _AttitudeTarget,
    esc_to_thrust,
    thrust_to_esc,
)
from flightsim.vehicle.fdm import F450, GEAR_HEIGHT_M, MotorState
from vantage_shared.frames import Quat, Vec3, euler_to_quat


@dataclass(frozen=True, slots=True)
class VehicleState:
    """A snapshot of the vehicle, SI units.

    ``pos_ned_m``/``vel_ned_m_s``: local NED from home. ``q_ned_frd``: attitude,
    ``(w, x, y, z)`` body FRD → NED. ``rates_frd_rad_s``: body rates.
    ``specific_force_frd_m_s2``: accelerometer reading (≈ (0, 0, -9.81) in hover).
    ``energy_j``: electrical energy drawn by the motors since start.
    """

    time_us: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    q_ned_frd: Quat
    euler_rad: Vec3  # roll, pitch, yaw
    rates_frd_rad_s: Vec3
    specific_force_frd_m_s2: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float
    motors: MotorState
    energy_j: float
    ground_contact: bool
    landed: bool
    armed: bool

    @property
    def yaw_rad(self) -> float:
        return self.euler_rad[2]


#: a touchdown faster than this (m/s down) wrecks the vehicle: it stays where it hit
#: the ground, at rest (JSBSim's gear springs would otherwise bounce it skywards)
CRASH_SPEED_M_S = 3.0


class Simulation:
    """One vehicle: FDM + flight controller, stepped in lockstep.

    A touchdown faster than :data:`CRASH_SPEED_M_S` (a vehicle disarmed in the
    air after a collision, or flown into the ground) is a wreck: the vehicle is
    placed at rest on the ground there and the FDM is no longer stepped until it
    is armed again (``wrecked`` tells).
    """

    def __init__(self, config: VehicleConfig | None = None):
        self.config = config or VehicleConfig()
        c = self.config
        self.fdm = F450(c)
        self.dt_s = self.fdm.dt_s
        self.mass_kg = self.fdm.mass_kg()
        self.pos_ctl = PositionController(c.gains, c.limits, self.mass_kg)
        self.att_ctl = AttitudeController(c.gains, c.limits)
        self.rate_ctl = RateController(c.gains, self.dt_s)
        self.mixer = Mixer(min_thrust_n=esc_to_thrust(c.idle_throttle))
        self.status = ControllerStatus()
        self._reset_state()

    def _reset_state(self) -> None:
        self._step = 0
        self._armed = False
        self._setpoint: Setpoint | None = None
        self._att_target = _AttitudeTarget()
        self._rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self._landed_ctl = True
        self.wrecked = False
        self._falling = False
        self.energy_j = 0.0
        self.pos_ctl.reset()
        self.rate_ctl.reset()

    def reset(self) -> None:
        """Back to time 0 and the initial condition (disarmed)."""
        self.fdm.reset()
        self._reset_state()

    # -------------------------------------------------------------- commands

    @property
    def armed(self) -> bool:
        return self._armed

    def arm(self) -> None:
        """Spin the motors up to idle; the controller runs once a setpoint is given."""
        if not self._armed:
            self._armed = True
            self.wrecked = False
            self.pos_ctl.reset()
            self.rate_ctl.reset()

    def disarm(self) -> None:
        """Motors off at once (as PX4's disarm: no spin-down ramp)."""
        self._armed = False
        self._setpoint = None
        self.fdm.set_motors(0.0, 0.0, 0.0, 0.0)

    @property
    def setpoint(self) -> Setpoint | None:
        return self._setpoint

    def set_setpoint(self, setpoint: Setpoint | None) -> None:
        """Give the controller a new trajectory setpoint (``None``: idle on the ground).

        Raises ``TypeError`` for anything but a :class:`Setpoint`; a ``Setpoint``
        is validated when built, so a NaN never reaches the vehicle.
        """
        if setpoint is not None and not isinstance(setpoint, Setpoint):
            raise TypeError(f"setpoint must be a Setpoint or None, got {type(setpoint).__name__}")
        if setpoint is not None and self._setpoint is None:
            self.pos_ctl.yaw_sp = None  # adopt the current heading unless told otherwise
        self._setpoint = setpoint

    # -------------------------------------------------------------- stepping

    @property
    def time_s(self) -> float:
        return self._step * self.dt_s

    @property
    def time_us(self) -> int:
        # from the integer step count, so stamps never drift or repeat
        return (self._step * 1_000_000) // self.config.physics_hz

    def run_for(self, seconds: float) -> None:
        if not math.isfinite(seconds) or seconds < 0:
            raise ValueError(f"seconds must be finite and >= 0, got {seconds}")
        self.step(int(round(seconds * self.config.physics_hz)))

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps: controller (when armed), then FDM."""
        fdm = self.fdm
        run = fdm.step
        c = self.config
        pos_div, att_div = c.position_divisor, c.attitude_divisor
        dt = self.dt_s
        get_p, get_q, get_r = fdm.get_p, fdm.get_q, fdm.get_r
        rate = self.rate_ctl
        mixer = self.mixer
        set_motors = fdm.set_motors
        power = fdm.electrical_power_w
        energy = self.energy_j
        to_esc = thrust_to_esc
        k = self._step
        contact, vel_down_fps = fdm.ground_contact, fdm.vel_down_fps
        crash_fps = CRASH_SPEED_M_S / 0.3048
        falling = self._falling
        for _ in range(n):
            if self.wrecked:
                k += 1  # lies where it hit the ground
                continue
            if self._armed:
                sp = self._setpoint
                if sp is None:
                    idle = c.idle_throttle
                    set_motors(idle, idle, idle, idle)
                else:
                    if k % att_div == 0:
                        q = euler_to_quat(fdm.get_phi(), fdm.get_theta(), fdm.get_psi())
                        if k % pos_div == 0:
                            self._position_update(sp, q, dt * pos_div)
                        self._rate_sp = self.att_ctl.update(q, self._att_target)
                    tx, ty, tz = rate.update(get_p(), get_q(), get_r(), self._rate_sp,
                                             mixer.saturated_rp, mixer.saturated_yaw,
                                             not self._landed_ctl)
                    f0, f1, f2, f3 = mixer.mix(self._att_target.thrust_n, tx, ty, tz)
                    set_motors(to_esc(f0), to_esc(f1), to_esc(f2), to_esc(f3))
            run()
            k += 1
            if falling and (contact() or (vel_down_fps() < 0.0 and
                                          fdm.pos_ned_m()[2] > -1.0)):
                # hit the ground fast (this step, or bounced off it within one)
                self._wreck()
                falling = False
            if k % att_div == 0:
                # motor power changes with the rate loop; sample it at the attitude rate
                energy += power() * dt * att_div
                falling = vel_down_fps() > crash_fps
        self._falling = falling
        self._step = k
        self.energy_j = energy

    def _wreck(self) -> None:
        n, e, _ = self.fdm.pos_ned_m()
        self._armed = False
        self._setpoint = None
        self.fdm.set_motors(0.0, 0.0, 0.0, 0.0)
        self.fdm.place((n, e, -GEAR_HEIGHT_M), self.fdm.get_psi())
        self.wrecked = True

    def advance_clock(self, n: int = 1) -> None:
        """Advance the clock ``n`` physics steps without stepping the FDM (teleport mode)."""
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        self._step += n

    def teleport(self, pos_ned_m: Vec3, yaw_rad: float = 0.0) -> None:
        """Place the vehicle at rest at ``pos_ned_m`` (NED, m), level, heading ``yaw_rad``.

        For the dataset tools: the FDM is re-initialised there (JSBSim initial
        conditions) and the controller's memory cleared; the clock keeps running.
        """
        self.fdm.place(pos_ned_m, yaw_rad)
        self.pos_ctl.reset()
        self.rate_ctl.reset()

    def _position_update(self, sp: Setpoint, q: Quat, dt: float) -> None:
        fdm = self.fdm
        pos = fdm.pos_ned_m()
        vel = fdm.vel_ned_m_s()
        contact = fdm.ground_contact()
        # PX4's land detector, simplified: on the gear and not asking to climb away
        wants_up = self._att_target.thrust_n > 0.9 * self.mass_kg * 9.80665
        self._landed_ctl = contact and not wants_up
        self._att_target = self.pos_ctl.update(sp, pos, vel, fdm.get_psi(), dt, q,
                                               self._landed_ctl, self.status)
        self.status.rate_sp = self._rate_sp

    # -------------------------------------------------------------- state

    def state(self) -> VehicleState:
        fdm = self.fdm
        roll, pitch, yaw = fdm.get_phi(), fdm.get_theta(), fdm.get_psi()
        lat, lon, alt = fdm.geodetic()
        vel = fdm.vel_ned_m_s()
        contact = fdm.ground_contact() or self.wrecked  # a wreck lies on the ground
        speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
        motors = fdm.motors()
        return VehicleState(
            time_us=self.time_us,
            pos_ned_m=fdm.pos_ned_m(),
            vel_ned_m_s=vel,
            q_ned_frd=euler_to_quat(roll, pitch, yaw),
            euler_rad=(roll, pitch, yaw),
            rates_frd_rad_s=(fdm.get_p(), fdm.get_q(), fdm.get_r()),
            specific_force_frd_m_s2=fdm.specific_force_frd_m_s2(),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            motors=motors,
            energy_j=self.energy_j,
            ground_contact=contact,
            landed=contact and speed < 0.3 and sum(motors.thrust_n) < 0.9 * self.mass_kg * 9.80665,
            armed=self._armed,
        )
