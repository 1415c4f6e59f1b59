"""PX4 flight modes and landed states as MAVLink sees them.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 |
sub_mode << 24`` (``px4_custom_mode.h``). The simulator's commander works with
:class:`FlightMode`; the companion reads and asks for modes by name
(:func:`mode_name`, :func:`main_sub`). This module owns the mapping to and
from the wire for both ends.
"""

from __future__ import annotations

from enum import Enum

from pymavlink.dialects.v20 import common as mavlink

# main modes (px4_custom_mode.h)
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# AUTO sub-modes
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6
# POSCTL sub-modes
SUB_POSCTL_POSCTL = 0
SUB_POSCTL_ORBIT = 1


class FlightMode(Enum):
    """A PX4 navigation state: value is ``(main_mode, sub_mode)``."""

    MANUAL = (MAIN_MANUAL, 0)
    ALTCTL = (MAIN_ALTCTL, 0)
    POSCTL = (MAIN_POSCTL, SUB_POSCTL_POSCTL)
    ORBIT = (MAIN_POSCTL, SUB_POSCTL_ORBIT)
    ACRO = (MAIN_ACRO, 0)
    STABILIZED = (MAIN_STABILIZED, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    MISSION = (MAIN_AUTO, SUB_AUTO_MISSION)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def needs_manual_control(self) -> bool:
        """Modes flown from sticks: refused without RC / MANUAL_CONTROL, as PX4 does."""
        return self in _MANUAL_MODES

    @property
    def is_auto(self) -> bool:
        return self.value[0] == MAIN_AUTO

    @property
    def label(self) -> str:
        """The name QGroundControl and MAVSDK show."""
        return _LABELS[self]


_MANUAL_MODES = frozenset({FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL,
                           FlightMode.ACRO, FlightMode.STABILIZED})

_LABELS = {
    FlightMode.MANUAL: "Manual", FlightMode.ALTCTL: "Altitude", FlightMode.POSCTL: "Position",
    FlightMode.ORBIT: "Orbit", FlightMode.ACRO: "Acro", FlightMode.STABILIZED: "Stabilized",
    FlightMode.OFFBOARD: "Offboard", FlightMode.TAKEOFF: "Takeoff", FlightMode.HOLD: "Hold",
    FlightMode.MISSION: "Mission", FlightMode.RTL: "Return", FlightMode.LAND: "Land",
}

_BY_VALUE = {m.value: m for m in FlightMode}


def mode_from_main_sub(main_mode: int, sub_mode: int) -> FlightMode | None:
    """The mode DO_SET_MODE / SET_MODE asks for, or ``None`` if PX4 has no such mode.

    ``AUTO`` with sub-mode 0 maps to Hold (AUTO.LOITER); POSCTL with sub-mode 0
    is Position; MANUAL, ALTCTL, ACRO, OFFBOARD and STABILIZED ignore the sub-mode.
    """
    main_mode, sub_mode = int(main_mode), int(sub_mode)
    if main_mode == MAIN_AUTO and sub_mode == 0:
        return FlightMode.HOLD
    if main_mode in (MAIN_MANUAL, MAIN_ALTCTL, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED):
        sub_mode = 0
    return _BY_VALUE.get((main_mode, sub_mode))


def mode_from_custom_mode(custom_mode: int) -> FlightMode | None:
    return mode_from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


#: main modes whose sub-mode PX4 leaves at 0 (a stray one is ignored)
_NO_SUB_MODE = (MAIN_MANUAL, MAIN_ALTCTL, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED)


def mode_name(custom_mode: int) -> str:
    """A HEARTBEAT's ``custom_mode`` as the mode's name (:class:`FlightMode`'s
    names; ``READY`` for AUTO.READY, which PX4 reports before a mission starts),
    else ``UNKNOWN(0x...)``."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main in _NO_SUB_MODE:
        sub = 0
    if (main, sub) == (MAIN_AUTO, SUB_AUTO_READY):
        return "READY"
    mode = _BY_VALUE.get((main, sub))
    return mode.name if mode is not None else f"UNKNOWN({custom_mode:#x})"


def main_sub(name: str) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` of the mode named ``name`` (a :class:`FlightMode`
    name), the parameters DO_SET_MODE takes; ``KeyError`` for another name."""
    return FlightMode[name].value


_LANDED_PREFIX = "MAV_LANDED_STATE_"


def landed_state_name(value: int) -> str:
    """EXTENDED_SYS_STATE.landed_state as pymavlink's enum names it, without
    its prefix (``ON_GROUND``, ``IN_AIR``, ...); the number for a value the
    dialect does not know."""
    entry = mavlink.enums["MAV_LANDED_STATE"].get(int(value))
    if entry is None or not entry.name.startswith(_LANDED_PREFIX):
        return str(value)
    return entry.name[len(_LANDED_PREFIX):]
