"""Vehicle configuration: typed, validated, loaded from YAML.

Defaults follow PX4's multicopter defaults where PX4 has a parameter for the
same thing (named in each field's description), tuned for the F450.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from vantage_shared.configfile import StrictModel, load_yaml

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "vehicles"


class HomeConfig(StrictModel):
    """Home: the origin of the local NED frame, on the ground."""

    lat_deg: float = Field(40.6301, ge=-90, le=90)
    lon_deg: float = Field(22.9563, ge=-180, le=180)
    alt_m: float = Field(10.0, ge=-500, le=9000, description="ground height (WGS-84), m")


class WindConfig(StrictModel):
    """Steady wind plus JSBSim's MIL-F-8785C (Dryden) turbulence.

    ``velocity_ned_m_s`` is the air's velocity (where it blows *to*), NED.
    """

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: Literal["none", "light", "moderate", "severe"] = "none"

    @field_validator("velocity_ned_m_s")
    @classmethod
    def _finite(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(c) and abs(c) <= 30.0 for c in v):
            raise ValueError("each wind component must be finite and within ±30 m/s")
        return v


class LimitsConfig(StrictModel):
    """Envelope limits (PX4 parameter in brackets)."""

    max_horizontal_speed_m_s: float = Field(12.0, gt=0, le=20, description="MPC_XY_VEL_MAX")
    max_climb_m_s: float = Field(3.0, gt=0, le=8, description="MPC_Z_VEL_MAX_UP")
    max_descent_m_s: float = Field(1.5, gt=0, le=4, description="MPC_Z_VEL_MAX_DN")
    max_tilt_deg: float = Field(35.0, gt=5, le=60, description="MPC_TILTMAX_AIR")
    max_yaw_rate_deg_s: float = Field(200.0, gt=0, le=720, description="MC_YAWRATE_MAX")
    max_roll_pitch_rate_deg_s: float = Field(220.0, gt=0, le=1000, description="MC_ROLLRATE_MAX")
    max_acceleration_m_s2: float = Field(8.0, gt=0, le=20, description="horizontal, m/s^2")


class GainsConfig(StrictModel):
    """Cascade gains. Rate gains are in angular acceleration per rate error
    (1/s), so they stay meaningful if the inertia changes."""

    pos_xy_p: float = Field(0.95, ge=0, description="MPC_XY_P")
    pos_z_p: float = Field(1.0, ge=0, description="MPC_Z_P")
    vel_xy_p: float = Field(2.5, ge=0, description="MPC_XY_VEL_P_ACC (PX4: 1.8; F450 tune)")
    vel_xy_i: float = Field(0.4, ge=0, description="MPC_XY_VEL_I_ACC")
    vel_xy_d: float = Field(0.2, ge=0, description="MPC_XY_VEL_D_ACC")
    vel_z_p: float = Field(4.0, ge=0, description="MPC_Z_VEL_P_ACC")
    vel_z_i: float = Field(2.0, ge=0, description="MPC_Z_VEL_I_ACC")
    vel_z_d: float = Field(0.0, ge=0, description="MPC_Z_VEL_D_ACC")
    att_roll_p: float = Field(6.5, ge=0, description="MC_ROLL_P")
    att_pitch_p: float = Field(6.5, ge=0, description="MC_PITCH_P")
    att_yaw_p: float = Field(2.8, ge=0, description="MC_YAW_P")
    att_yaw_weight: float = Field(0.4, gt=0, le=1, description="MC_YAW_WEIGHT")
    rate_rp_p: float = Field(25.0, ge=0)
    rate_rp_i: float = Field(8.0, ge=0)
    rate_rp_d: float = Field(0.3, ge=0)
    rate_yaw_p: float = Field(8.0, ge=0)
    rate_yaw_i: float = Field(4.0, ge=0)


class VehicleConfig(StrictModel):
    """Everything that makes one simulated F450."""

    physics_hz: int = Field(500, ge=100, le=2000, description="FDM and rate-loop rate")
    attitude_divisor: int = Field(2, ge=1, le=20, description="attitude loop = physics/N")
    position_divisor: int = Field(10, ge=1, le=100, description="position loop = physics/N")
    seed: int = Field(0, ge=0, lt=2**31)
    home: HomeConfig = HomeConfig()
    wind: WindConfig = WindConfig()
    limits: LimitsConfig = LimitsConfig()
    gains: GainsConfig = GainsConfig()
    initial_pos_ned_m: tuple[float, float, float] | None = Field(
        None, description="start in the air here (None: on the ground at home)"
    )
    initial_yaw_deg: float = Field(0.0, ge=-360, le=360)
    idle_throttle: float = Field(0.12, ge=0, le=0.3, description="armed idle ESC (PWM_MAIN_MIN)")

    @field_validator("initial_pos_ned_m")
    @classmethod
    def _finite_pos(cls, v: tuple[float, float, float] | None):
        if v is not None and not all(math.isfinite(c) for c in v):
            raise ValueError("initial position must be finite")
        if v is not None and v[2] > 0.0:
            raise ValueError("initial down position must be <= 0 (above home)")
        return v

    @model_validator(mode="after")
    def _divisors(self):
        if self.position_divisor % self.attitude_divisor:
            raise ValueError("position_divisor must be a multiple of attitude_divisor")
        return self

    @classmethod
    def from_yaml(cls, path: str | Path, **overrides) -> VehicleConfig:
        return load_yaml(cls, path, overrides or None)

    @classmethod
    def named(cls, name: str, **overrides) -> VehicleConfig:
        """Load ``configs/vehicles/<name>.yaml`` shipped with Vantage."""
        path = CONFIG_DIR / f"{name}.yaml"
        if not path.exists():
            known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
            raise ValueError(f"unknown vehicle {name!r}; known: {', '.join(known)}")
        return cls.from_yaml(path, **overrides)
