"""Mission files: YAML, validated before flight.

::

    name: demo
    speed_m_s: 4                       # horizontal speed of offboard legs
    geofence: {radius_m: 80, min_alt_m: 3, max_alt_m: 40}
    steps:
      - takeoff: {altitude_m: 8}
      - goto: {ned_m: [-2, 0, -8], yaw_deg: 0}
      - gimbal: {pitch_deg: -20}
      - yaw: {deg: 10}
      - hold: {seconds: 2}
      - perceive: {label: car, threshold: 0.9, policy: proposed, rounds: 1}
      - land: {}                       # or rtl: {}

Each step is a mapping with one key, the step's kind. :func:`load_mission`
reports *every* problem as ``file: line N: field.path: reason``
(:class:`vantage.configfile.ConfigError`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import Field, ValidationError, field_validator

from vantage.configfile import ConfigError, StrictModel, read_yaml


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
    policy: Literal["proposed", "classification", "random", "static"] = "proposed"
    rounds: int = Field(1, ge=1, le=10)
    budget_m: float = Field(math.inf, gt=0)
    budget_s: float = Field(math.inf, gt=0)
    settle_s: float = Field(1.0, ge=0, le=30)
    initial_frames: int = Field(3, ge=1, le=100)
    target_ne_m: tuple[float, float] | None = Field(
        None, description="rough position of the object of interest (local NED, m)")


class Land(StrictModel):
    timeout_s: float = Field(90.0, gt=0)


class Rtl(StrictModel):
    timeout_s: float = Field(180.0, gt=0)


STEP_KINDS: dict[str, type[StrictModel]] = {
    "takeoff": Takeoff, "goto": Goto, "yaw": Yaw, "gimbal": Gimbal, "hold": Hold,
    "perceive": Perceive, "land": Land, "rtl": Rtl,
}


class GeofenceConfig(StrictModel):
    radius_m: float = Field(80.0, gt=0)
    min_alt_m: float = Field(3.0, ge=0)
    max_alt_m: float = Field(40.0, gt=0)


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
        for i, (kind, step) in enumerate(steps):
            alt = step.altitude_m if kind == "takeoff" else -step.ned_m[2] \
                if kind == "goto" else None
            if alt is not None and not g.min_alt_m <= alt <= g.max_alt_m:
                problems.append((f"steps[{i}].{kind}", f"altitude {alt} m outside the geofence "
                                 f"band [{g.min_alt_m}, {g.max_alt_m}] m"))
            if kind == "goto" and math.hypot(*step.ned_m[:2]) > g.radius_m:
                problems.append((f"steps[{i}].goto.ned_m", f"outside the geofence radius "
                                 f"{g.radius_m} m"))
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
