"""PX4 flight modes as MAVLink sees them: ``custom_mode`` encoding and names.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 |
sub_mode << 24`` (``px4_custom_mode.h``). The commander works with
:class:`FlightMode`; this module owns the mapping to and from the wire.
"""

from __future__ import annotations

from enum import Enum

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
