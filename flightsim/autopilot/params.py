"""The autopilot's parameter table: PX4 names, types, defaults and ranges.

Only parameters the simulated vehicle actually uses are listed; each one's
effect is implemented in :mod:`flightsim.autopilot.commander` (or applied to the flight
controller's limits). Setting a value outside ``[min, max]``, a non-finite
value, or an unknown name is refused and the old value kept, as PX4 does.

Values are stored as Python ``float`` (REAL32) or ``int`` (INT32). On the wire
INT32 values are encoded bytewise in PARAM_VALUE's float field (PX4's
convention, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``); see
:func:`vantage_shared.mavlink_units.int32_to_param_float`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    default: float | int
    min: float
    max: float
    is_int: bool = False
    unit: str = ""
    description: str = ""

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.is_int else MAV_PARAM_TYPE_REAL32


def _f(name, default, lo, hi, unit, desc) -> ParamSpec:
    return ParamSpec(name, float(default), lo, hi, False, unit, desc)


def _i(name, default, lo, hi, desc) -> ParamSpec:
    return ParamSpec(name, int(default), lo, hi, True, "", desc)


# PX4 defaults (v1.14 parameter reference) unless noted.
SPECS: tuple[ParamSpec, ...] = (
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", "take-off altitude above home"),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "offboard loss timeout"),
    _i("COM_OBL_RC_ACT", 0, 0, 7,
       "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 RTL, 4 Land, 5 Hold, "
       "6 Terminate, 7 Disarm (0-2 need RC: fall back to Hold here)"),
    _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", "hold before a failsafe action"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "auto-disarm after landing (<=0 off)"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", "auto-disarm if no take-off (<=0 off)"),
    _i("NAV_DLL_ACT", 0, 0, 6,
       "data-link loss action: 0 off, 1 Hold, 2 RTL, 3 Land, 5 Terminate, 6 Disarm"),
    _i("COM_DL_LOSS_T", 10, 5, 300, "data-link loss timeout, s"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.5, 20.0, "m/s", "max horizontal speed"),
    _f("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "auto-mode cruise speed"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "max climb rate"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "max descent rate"),
    _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "m/s", "take-off climb rate"),
    _f("MPC_LAND_SPEED", 0.7, 0.3, 2.0, "m/s", "landing descent rate below MPC_LAND_ALT1"),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "slow down to MPC_LAND_SPEED below"),
    _f("MC_ORBIT_RAD_MAX", 1000.0, 1.0, 10000.0, "m", "max orbit radius"),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "mission waypoint acceptance radius"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", "mission altitude acceptance"),
    _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", "RTL return altitude above home"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "geofence max distance from home (0 off)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "geofence max altitude above home (0 off)"),
    _i("GF_ACTION", 1, 0, 5, "geofence action: 0 none, 1 warning, 2 Hold, 3 RTL, 4 Terminate, "
       "5 Land"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "critical battery: arming refused below"),
    _f("BAT1_CAPACITY", 5000.0, 100.0, 100000.0, "mAh", "battery capacity (3S)"),
)


class ParamError(ValueError):
    """A parameter set that was refused (unknown, out of range, not finite)."""


class ParamTable:
    """Typed parameter values with change listeners.

    ``table["MIS_TAKEOFF_ALT"]`` reads a value; :meth:`set` validates and
    notifies listeners (``callback(name, value)``), so changes take effect.
    Order is stable (``index(name)`` is PARAM_VALUE's ``param_index``).
    """

    def __init__(self, specs: tuple[ParamSpec, ...] = SPECS):
        self.specs = {s.name: s for s in specs}
        self._names = [s.name for s in specs]
        self._values: dict[str, float | int] = {s.name: s.default for s in specs}
        self._listeners: list[Callable[[str, float | int], None]] = []

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._names)

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._names):
            raise ParamError(f"no parameter at index {index}")
        return self._names[index]

    def on_change(self, callback: Callable[[str, float | int], None]) -> None:
        self._listeners.append(callback)

    def set(self, name: str, value: float | int) -> float | int:
        """Validate and store ``value``; raise :class:`ParamError` and keep the old one."""
        spec = self.specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{name}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ParamError(f"{name}: value must be finite, got {v}")
        if spec.is_int:
            if v != int(v):
                raise ParamError(f"{name}: INT32 parameter, got {v}")
            v = int(v)
        if not spec.min <= v <= spec.max:
            raise ParamError(f"{name}: {v} outside [{spec.min:g}, {spec.max:g}]")
        self._values[name] = v
        for cb in self._listeners:
            cb(name, v)
        return v
