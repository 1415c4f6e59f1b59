"""Mission files: YAML, validated before flight.

::

    name: demo
    speed_m_s: 4                       # horizontal speed of offboard legs
    geofence: {radius_m: 80, min_alt_m: 3, max_alt_m: 40}   # fc_action: hold, fc_margin_m: 5
    steps:
      - takeoff: {altitude_m: 8}
      - goto: {ned_m: [-2, 0, -8], yaw_deg: 0}
      - gimbal: {pitch_deg: -20}
      - yaw: {deg: 10}
      - hold: {seconds: 2}
      - perceive: {label: car, threshold: 0.9, policy: proposed, rounds: 1}
      - orbit: {centre_ne_m: [20, 0], radius_m: 8, turns: 1, direction: clockwise}
      - search: {label: car, pattern: lawnmower, centre_ne_m: [20, 0], size_m: [30, 30],
                 spacing_m: 12, altitude_m: 12, on_fail: abort}
      - perceive: {label: car}         # no target_ne_m: the car the search found
      - land: {}                       # or rtl: {}

Steps: ``takeoff`` (altitude_m), ``goto`` (ned_m, yaw_deg, tolerance_m, timeout_s),
``yaw`` (deg), ``gimbal`` (pitch_deg), ``hold`` (seconds), ``perceive`` (label,
threshold, policy, rounds, budget_m, budget_s, budget_j, settle_s, initial_frames, seed,
target_ne_m), ``orbit`` (centre_ne_m, radius_m, speed_m_s, turns | seconds,
direction, altitude_m, point_gimbal, timeout_s: MAV_CMD_DO_ORBIT, front to the
centre), ``search`` (label, min_score, confirm_frames, pattern, centre_ne_m,
size_m, spacing_m (default: the camera's footprint less overlap), overlap,
altitude_m, speed_m_s, gimbal_pitch_deg, timeout_s, on_fail: fly a pattern
until the label is seen, localise it), ``land`` (timeout_s),
``rtl`` (timeout_s).

Each step is a mapping with one key, the step's kind. :func:`load_mission`
reports *every* problem as ``file: line N: field.path: reason``
(:class:`vantage_shared.configfile.ConfigError`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from perception import POLICIES
from vantage_shared.configfile import ConfigError, StrictModel, read_yaml


class Takeoff(StrictModel):
    altitude_m: float = Field(ge=1.0, le=120.0)


class Goto(StrictModel):
    ned_m: tuple[float, float, float] = Field(description="local NED from home, m (down < 0)")
    yaw_deg: float | None = Field(None, ge=-360, le=360)
    tolerance_m: float = Field(0.7, gt=0.05, le=10)
    timeout_s: float = Field(60.0, gt=0)

    @field_validator("ned_m")
    @classmethod
    def _finite_and_up(cls, v):
        if not all(math.isfinite(x) for x in v):
            raise ValueError("must be finite")
        if v[2] > -1.0:
            raise ValueError("down must be <= -1 m (at least 1 m above home)")
        return v


class Yaw(StrictModel):
    deg: float = Field(ge=-360, le=360)


class Gimbal(StrictModel):
    pitch_deg: float = Field(ge=-90, le=30)


class Hold(StrictModel):
    seconds: float = Field(gt=0, le=600)


class Perceive(StrictModel):
    label: str = "car"
    threshold: float = Field(0.9, gt=0, le=1)
    policy: Literal[POLICIES] = "proposed"
    rounds: int = Field(1, ge=1, le=10)
    budget_m: float = Field(math.inf, gt=0)
    budget_s: float = Field(math.inf, gt=0)
    budget_j: float = Field(math.inf, gt=0, description="electrical energy the run may draw")
    settle_s: float = Field(1.0, ge=0, le=30)
    initial_frames: int = Field(3, ge=1, le=100)
    seed: int | None = Field(None, ge=0, description="the random policy's seed for this run")
    target_ne_m: tuple[float, float] | None = Field(
        None, description="rough position of the object of interest (local NED, m)")


def _finite(v):
    if v is not None and not all(math.isfinite(x) for x in v):
        raise ValueError("must be finite")
    return v


class Orbit(StrictModel):
    """Circle ``centre_ne_m`` (front and camera to the centre) for ``turns`` or
    ``seconds``, through MAV_CMD_DO_ORBIT; the companion takes back control after."""

    centre_ne_m: tuple[float, float] = Field(description="local NED from home, m")
    radius_m: float = Field(ge=1.0, le=200.0)
    speed_m_s: float | None = Field(
        None, gt=0, le=10, description="tangential; default the mission's speed_m_s "
        "(the vehicle caps it at sqrt(2 m/s^2 * radius))")
    turns: float | None = Field(None, gt=0, le=20)
    seconds: float | None = Field(None, gt=0, le=1200, description="on the circle")
    direction: Literal["clockwise", "counter-clockwise"] = "clockwise"
    altitude_m: float | None = Field(None, ge=1.0, le=120.0,
                                     description="above home; default: the current one")
    point_gimbal: bool = Field(True, description="pitch the camera at the centre's ground")
    timeout_s: float | None = Field(None, gt=0, description="default: twice the expected time "
                                    "plus 30 s")

    @field_validator("centre_ne_m")
    @classmethod
    def _finite_centre(cls, v):
        return _finite(v)

    @model_validator(mode="after")
    def _turns_or_seconds(self):
        if (self.turns is None) == (self.seconds is None):
            raise ValueError("give exactly one of turns or seconds")
        return self


class Search(StrictModel):
    """Fly ``pattern`` over the area, camera pitched down, detecting on every
    frame until ``label`` scores >= ``min_score`` on ``confirm_frames`` frames in a
    row; the target is localised and kept for the next ``perceive`` step."""

    label: str = "car"
    min_score: float = Field(0.5, gt=0, le=1)
    confirm_frames: int = Field(2, ge=1, le=30)
    pattern: Literal["lawnmower", "expanding_square"] = "lawnmower"
    centre_ne_m: tuple[float, float] = Field(description="centre of the area, local NED, m")
    size_m: tuple[float, float] = Field(description="extent north x east, m")
    spacing_m: float | None = Field(
        None, gt=1, le=100, description="between lanes / square legs; default: the "
        "camera's ground swath at altitude_m and gimbal_pitch_deg, less the overlap")
    overlap: float = Field(0.2, ge=0, le=0.8, description="share of the swath that "
                           "neighbouring lanes see twice, when spacing_m is not given")
    altitude_m: float = Field(ge=1.0, le=120.0)
    speed_m_s: float | None = Field(None, gt=0.1, le=12, description="default: the mission's")
    gimbal_pitch_deg: float = Field(-50.0, ge=-90, le=0)
    timeout_s: float = Field(300.0, gt=0, le=3600)
    on_fail: Literal["abort", "continue"] = "abort"

    @field_validator("centre_ne_m")
    @classmethod
    def _finite_centre(cls, v):
        return _finite(v)

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v):
        if not all(math.isfinite(x) and x > 0 for x in v):
            raise ValueError("both sides must be finite and > 0")
        return v

    @model_validator(mode="after")
    def _spacing_fits(self):
        if self.spacing_m is not None and self.spacing_m > max(self.size_m):
            raise ValueError(f"spacing_m {self.spacing_m} is larger than the area "
                             f"{self.size_m[0]} x {self.size_m[1]} m")
        return self


class Land(StrictModel):
    timeout_s: float = Field(90.0, gt=0)


class Rtl(StrictModel):
    timeout_s: float = Field(180.0, gt=0)


STEP_KINDS: dict[str, type[StrictModel]] = {
    "takeoff": Takeoff, "goto": Goto, "yaw": Yaw, "gimbal": Gimbal, "hold": Hold,
    "perceive": Perceive, "orbit": Orbit, "search": Search, "land": Land, "rtl": Rtl,
}


#: the autopilot's GF_ACTION for each ``geofence.fc_action`` (PX4's numbering)
FC_FENCE_ACTIONS = {"warn": 1, "hold": 2, "rtl": 3, "land": 5}


class GeofenceConfig(StrictModel):
    radius_m: float = Field(80.0, gt=0)
    min_alt_m: float = Field(3.0, ge=0)
    max_alt_m: float = Field(40.0, gt=0)
    #: the autopilot's own fence, a backstop to the companion's clipping: set for the
    #: mission (GF_MAX_HOR_DIST = radius_m + fc_margin_m, GF_MAX_VER_DIST = max_alt_m +
    #: fc_margin_m, GF_ACTION) and put back once the vehicle is disarmed after it; a
    #: breach is a mode change the companion did not ask for, so it yields.
    #: ``none`` leaves the autopilot's fence parameters as they are
    fc_action: Literal["none", "warn", "hold", "rtl", "land"] = "hold"
    fc_margin_m: float = Field(5.0, ge=0, le=100)


class MissionHeader(StrictModel):
    name: str = "mission"
    speed_m_s: float = Field(4.0, gt=0.1, le=12)
    geofence: GeofenceConfig = GeofenceConfig()
    #: safe transit altitude above the tallest obstacles, m: a ``goto`` that moves more
    #: than 2 m sideways and starts or ends below it climbs to it first, crosses at
    #: it, and descends at the goal (as PX4's RTL climbs to RTL_RETURN_ALT)
    transit_alt_m: float | None = Field(None, gt=0, le=120)
    steps: list = Field(min_length=1)


class Mission(StrictModel):
    name: str
    speed_m_s: float
    geofence: GeofenceConfig
    steps: tuple[tuple[str, StrictModel], ...]  # (kind, arguments)
    transit_alt_m: float | None = None
    source: str = "<mapping>"


# ------------------------------------------------------------ YAML with lines


def _lines(node, path: str = "", out: dict | None = None) -> dict[str, int]:
    """field path (as ConfigError writes it) -> 1-based line of its YAML node."""
    out = {} if out is None else out
    out[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = str(k.value)
            child = f"{path}.{key}" if path else key
            out[child] = k.start_mark.line + 1
            _lines(v, child, out)
            out[child] = k.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _lines(v, f"{path}[{i}]", out)
    return out


def _where(lines: dict[str, int], field: str) -> str:
    f = field
    while f:
        if f in lines:
            return f"line {lines[f]}: "
        cut = max(f.rfind("."), f.rfind("["))
        f = f[:cut] if cut > 0 else ""
    return ""


def _errors(err: ValidationError, prefix: str) -> list[tuple[str, str]]:
    out = []
    for e in err.errors():
        parts = [prefix] if prefix else []
        for item in e["loc"]:
            if isinstance(item, int):
                parts[-1:] = [f"{parts[-1] if parts else ''}[{item}]"]
            else:
                parts.append(str(item))
        out.append((".".join(parts), e["msg"]))
    return out


def _fence_problems(kind: str, step, g: GeofenceConfig) -> list[tuple[str, str]]:
    """Orbit and search: every point they fly inside the fence (``(.field, why)``)."""
    out = []
    if kind in ("orbit", "search") and step.altitude_m is not None \
            and not g.min_alt_m <= step.altitude_m <= g.max_alt_m:
        out.append((".altitude_m", f"altitude {step.altitude_m} m outside the geofence band "
                    f"[{g.min_alt_m}, {g.max_alt_m}] m"))
    if kind == "orbit":
        far = math.hypot(*step.centre_ne_m) + step.radius_m
        if far > g.radius_m:
            out.append((".radius_m", f"the circle reaches {far:.1f} m from home, outside the "
                        f"geofence radius {g.radius_m} m"))
    elif kind == "search":
        (cn, ce), (sn, se) = step.centre_ne_m, step.size_m
        far = max(math.hypot(cn + a * sn / 2, ce + b * se / 2) for a in (-1, 1) for b in (-1, 1))
        if far > g.radius_m:
            out.append((".size_m", f"the area reaches {far:.1f} m from home, outside the "
                        f"geofence radius {g.radius_m} m"))
    return out


def validate_mission(data, source: str = "<mapping>",
                     lines: dict[str, int] | None = None) -> Mission:
    """A :class:`Mission` from a mapping; :class:`ConfigError` lists every problem."""
    lines = lines or {}
    problems: list[tuple[str, str]] = []
    if not isinstance(data, dict):
        raise ConfigError(source, [("", f"expected a mapping, got {type(data).__name__}")])
    try:
        head = MissionHeader.model_validate(data)
    except ValidationError as err:
        problems += _errors(err, "")
        head = None
    steps = []
    index = []  # each validated step's place in the file's list
    raw_steps = data.get("steps") if isinstance(data.get("steps"), list) else []
    for i, raw in enumerate(raw_steps):
        where = f"steps[{i}]"
        if not (isinstance(raw, dict) and len(raw) == 1):
            problems.append((where, "a step is a mapping with one key, the step kind "
                                    f"({', '.join(STEP_KINDS)})"))
            continue
        (kind, args), = raw.items()
        model = STEP_KINDS.get(kind)
        if model is None:
            problems.append((f"{where}.{kind}", f"unknown step kind; known: "
                                                f"{', '.join(STEP_KINDS)}"))
            continue
        try:
            steps.append((kind, model.model_validate(args or {})))
            index.append(i)
        except ValidationError as err:
            problems += _errors(err, f"{where}.{kind}")
    if head is not None:
        g = head.geofence
        if g.min_alt_m >= g.max_alt_m:
            problems.append(("geofence", "min_alt_m must be below max_alt_m"))
        if head.transit_alt_m is not None and not \
                g.min_alt_m <= head.transit_alt_m <= g.max_alt_m:
            problems.append(("transit_alt_m", f"{head.transit_alt_m} m outside the geofence "
                             f"band [{g.min_alt_m}, {g.max_alt_m}] m"))
        for i, (kind, step) in zip(index, steps, strict=True):
            alt = step.altitude_m if kind == "takeoff" else -step.ned_m[2] \
                if kind == "goto" else None
            if alt is not None and not g.min_alt_m <= alt <= g.max_alt_m:
                problems.append((f"steps[{i}].{kind}", f"altitude {alt} m outside the geofence "
                                 f"band [{g.min_alt_m}, {g.max_alt_m}] m"))
            if kind == "goto" and math.hypot(*step.ned_m[:2]) > g.radius_m:
                problems.append((f"steps[{i}].goto.ned_m", f"outside the geofence radius "
                                 f"{g.radius_m} m"))
            for where, why in _fence_problems(kind, step, g):
                problems.append((f"steps[{i}].{kind}{where}", why))
        kinds = [k for k, _ in steps]
        if kinds and kinds[0] != "takeoff":
            problems.append(("steps[0]", "a mission starts with takeoff"))
    if problems:
        raise ConfigError(source, [(f, f"{_where(lines, f)}{why}" if f else why)
                                   for f, why in problems])
    return Mission(name=head.name, speed_m_s=head.speed_m_s, geofence=head.geofence,
                   steps=tuple(steps), transit_alt_m=head.transit_alt_m, source=source)


def load_mission(path: str | Path) -> Mission:
    path = Path(path)
    data, node = read_yaml(path, with_node=True)
    lines = _lines(node) if node is not None else {}
    return validate_mission(data, str(path), lines)
