"""Typed configuration files: YAML in, pydantic models out, precise errors.

Every config in Vantage (vehicles, worlds, experiments, missions) is a pydantic v2
model loaded here, so that a bad file is rejected with the file, the field path
and the reason, never a bare traceback. This module imports nothing of ours.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

M = TypeVar("M", bound=BaseModel)


class ConfigError(ValueError):
    """A configuration file or mapping failed validation.

    ``str(err)`` is one line per problem: ``file: field.path: reason``.
    """

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        lines = [f"{source}: {field or '<root>'}: {reason}" for field, reason in problems]
        super().__init__("\n".join(lines))


class StrictModel(BaseModel):
    """Base for config models: frozen, unknown fields rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid")


def _field_path(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts)


def validate_mapping(model: type[M], data: Any, source: str = "<mapping>") -> M:
    """Validate a plain mapping against ``model``; raise :class:`ConfigError`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, [("", f"expected a mapping, got {type(data).__name__}")])
    try:
        return model.model_validate(data)
    except ValidationError as err:
        problems = [(_field_path(e["loc"]), e["msg"]) for e in err.errors()]
        raise ConfigError(source, problems) from None


def load_yaml(model: type[M], path: str | Path, overrides: dict[str, Any] | None = None) -> M:
    """Load ``path`` as YAML and validate it against ``model``.

    ``overrides`` (e.g. from CLI flags) are merged over the file's top level,
    nested mappings merged key by key.
    """
    path = Path(path)
    data, _ = read_yaml(path)
    if overrides:
        data = merge(data or {}, overrides)
    return validate_mapping(model, data, str(path))


def read_yaml(path: str | Path, with_node: bool = False) -> tuple[Any, Any]:
    """``(data, node)`` of a YAML file; ``node`` (the composed tree, which knows
    line numbers) only when ``with_node``. Unreadable or invalid files raise
    :class:`ConfigError` naming the file (and line, column)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(str(path), [("", f"cannot read file: {err.strerror}")]) from None
    try:
        node = yaml.compose(text) if with_node else None
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise ConfigError(str(path), [("", f"{where}invalid YAML")]) from None
    return data, node


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge: ``over`` wins; nested dicts merge key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out
