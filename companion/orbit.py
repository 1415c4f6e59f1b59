"""An orbit flown by the autopilot: MAV_CMD_DO_ORBIT, as a real PX4 flies it.

The companion hands the vehicle to the autopilot's ORBIT mode (POSCTL sub-mode,
front to the centre), measures progress as the angle swept around the centre
from LOCAL_POSITION_NED, and at the end switches to Hold and takes back control
(OFFBOARD). The mode change to ORBIT is one the companion asked for, so it is
not a pilot override; leaving ORBIT for anything else while orbiting is one.

The centre goes as COMMAND_INT (lat/lon in degE7: ~1 cm) because COMMAND_LONG's
float32 degrees are ~0.4 m at these latitudes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.link import LinkTimeout, mavlink
from companion.vehicle import HEARTBEAT_CONFIRM_S, PilotOverride, Vehicle
from vantage_shared.frames import LocalFrame

log = logging.getLogger(__name__)


@dataclass
class OrbitResult:
    centre_ned_m: tuple[float, float, float]
    radius_m: float  # asked, > 0
    clockwise: bool
    swept_rad: float = 0.0  # signed + in the asked direction, from entering the circle
    on_circle_s: float = 0.0  # sim seconds on the circle
    radius_samples_m: list[float] = field(default_factory=list, repr=False)

    @property
    def radius_error_m(self) -> float:
        """Largest |measured - asked| radius while on the circle."""
        return max((abs(r - self.radius_m) for r in self.radius_samples_m), default=math.nan)

    def summary(self) -> dict:
        rs = self.radius_samples_m
        return {"centre_ned_m": [round(x, 2) for x in self.centre_ned_m],
                "radius_m": self.radius_m, "clockwise": self.clockwise,
                "swept_deg": round(math.degrees(self.swept_rad), 1),
                "on_circle_s": round(self.on_circle_s, 1),
                "radius_mean_m": round(sum(rs) / len(rs), 2) if rs else None,
                "radius_error_m": round(self.radius_error_m, 2) if rs else None}


def fly_orbit(vehicle: Vehicle, centre_ne_m: tuple[float, float], radius_m: float,
              speed_m_s: float, clockwise: bool = True, turns: float | None = None,
              seconds: float | None = None, altitude_m: float | None = None,
              timeout_s: float = 120.0,
              on_event: Callable[[str, dict], None] | None = None) -> OrbitResult:
    """Orbit ``centre_ne_m`` (local NED, m) at ``radius_m`` for ``turns`` (swept
    angle) or ``seconds`` (on the circle), at ``altitude_m`` above home (None: the
    current altitude). Returns with the vehicle in OFFBOARD, holding where it
    stopped. Raises :class:`PilotOverride` if the vehicle leaves ORBIT on its own."""
    if (turns is None) == (seconds is None):
        raise ValueError("give exactly one of turns or seconds")
    if not radius_m >= 1.0:
        raise ValueError(f"radius_m must be >= 1 m, got {radius_m}")
    v = vehicle
    tm = v.tm
    v.check()
    v.wait_until(lambda: tm.home_alt_amsl_m is not None and tm.pos_ned_m is not None, 5.0,
                 "HOME_POSITION")
    home = LocalFrame(tm.home_lat_deg, tm.home_lon_deg, tm.home_alt_amsl_m)
    cn, ce = (float(x) for x in centre_ne_m)
    d = -altitude_m if altitude_m is not None else tm.pos_ned_m[2]
    lat, lon, _ = home.to_geodetic(cn, ce, 0.0)
    res = OrbitResult((cn, ce, d), float(radius_m), clockwise)

    def event(kind, **data):
        log.info("%s %s", kind, data)
        if on_event is not None:
            on_event(kind, data)

    # hand over: ORBIT is expected while we still stream, so leaving OFFBOARD for it
    # is not an override; if DO_ORBIT is refused we still own OFFBOARD (streaming)
    owned = v._owns_offboard
    v._expected_modes.add("ORBIT")
    try:
        v.link.command_int(mavlink.MAV_CMD_DO_ORBIT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           radius_m if clockwise else -radius_m, speed_m_s,
                           0,  # MAV_ORBIT_YAW_BEHAVIOUR_HOLD_FRONT_TO_CIRCLE_CENTER
                           math.nan, round(lat * 1e7), round(lon * 1e7),
                           altitude_m if altitude_m is not None else math.nan,
                           done=lambda: tm.mode == "ORBIT")
        v.wait_until(lambda: tm.mode == "ORBIT", HEARTBEAT_CONFIRM_S, "mode ORBIT")
    finally:
        v._expected_modes.discard("ORBIT")
    if owned:
        v._owns_offboard = False
        v.streamer.stop()
    event("orbit_start", centre_ned_m=[cn, ce, round(d, 2)], radius_m=radius_m,
          speed_m_s=speed_m_s, clockwise=clockwise, turns=turns, seconds=seconds)
    v.say(f"ORBIT r {radius_m:g} m {'cw' if clockwise else 'ccw'}")

    sign = 1.0 if clockwise else -1.0  # clockwise from above = bearing increasing in NED
    goal = None if turns is None else 2 * math.pi * turns
    state = {"bearing": None, "t0": None}
    tol = max(1.0, 0.15 * radius_m)

    def track() -> None:
        p = tm.pos_ned_m
        dn, de = p[0] - cn, p[1] - ce
        r = math.hypot(dn, de)
        if state["bearing"] is None:
            if abs(r - radius_m) > tol or abs(p[2] - d) > 1.5:
                return  # still flying to the circle
            state["t0"] = tm.time_us
        b = math.atan2(de, dn)
        if state["bearing"] is not None:
            res.swept_rad += sign * math.remainder(b - state["bearing"], 2 * math.pi)
        state["bearing"] = b
        res.radius_samples_m.append(r)
        res.on_circle_s = (tm.time_us - state["t0"]) / 1e6

    def done() -> bool:
        if tm.mode != "ORBIT":
            v.override = f"vehicle left ORBIT for {tm.mode}, not by the companion"
            log.warning("pilot override: %s; companion stopped commanding", v.override)
            event("pilot_override", mode=tm.mode)
            raise PilotOverride(v.override)
        track()
        if state["bearing"] is None:
            return False
        return res.swept_rad >= goal if goal is not None else res.on_circle_s >= seconds

    try:
        v.wait_until(done, timeout_s, "orbit")
    except LinkTimeout:
        if tm.mode == "ORBIT":
            v.set_mode("HOLD")  # do not leave it circling
        raise
    # take back control: Hold stops it now; then OFFBOARD holding where it stopped
    v.set_mode("HOLD")
    v.start_offboard()
    track()
    event("orbit_end", **res.summary())
    v.say(f"ORBIT done {math.degrees(res.swept_rad):.0f} deg")
    return res
