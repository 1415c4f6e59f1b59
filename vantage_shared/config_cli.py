"""Command-line flags generated from a typed config (a pydantic model).

An option is declared once, as a field of its config with its default and its
``description``; :class:`ConfigFlags` adds one argparse flag per field and
builds the config back from the parsed arguments. The flag's name is the
field's with dashes (``batch_size`` -> ``--batch-size``), its ``dest`` the
field's name, its help the field's description followed by the default, and
its form follows the annotation:

======================  =======================================================
annotation              flag
======================  =======================================================
int, float, str, Path   one value of that type
bool                    default False: ``--x`` (store_true); default True:
                        ``--x`` / ``--no-x``
Literal[a, b]           one of the literal values (argparse ``choices``)
tuple[T, ...], list[T]  one or more values (``nargs="+"``)
tuple[T, T, T]          exactly that many values (``nargs=3``)
X | None                as X (a default None is shown as no default)
======================  =======================================================

A field may carry a :class:`Cli` in its annotation
(``Annotated[int | None, Cli(flag="--samples-per-target")] = Field(...)``) for
what only the command line needs: another flag name, aliases, a metavar,
choices narrower than the type, or a text form read by a function of its own
(``"120x210"`` for a ``tuple[int, int]``).

Values are checked by the model when the config is built, so a bad value gives
the config's own error (``command line: epochs: Input should be greater than or
equal to 1``), as a bad YAML file does; argparse refuses only what it cannot
convert (a word for an int, a value outside ``choices``).

With ``overrides`` every flag defaults to None, meaning "not given", and only
the flags given are passed to the model: the flags then override a YAML file's
values (``build(args, file=...)``) or, without a file, the model's defaults.
``overrides`` may name what they override for the help (``"the --config
file's"`` gives "default: the --config file's, else 700").
"""

from __future__ import annotations

import argparse
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, Union

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from vantage_shared.configfile import load_yaml, validate_mapping

M = TypeVar("M", bound=BaseModel)

_SCALARS = (int, float, str, Path)


@dataclass(frozen=True)
class Cli:
    """How a config field appears on the command line, beside its ``Field``.

    ``flag``: the flag's name (default ``--`` and the field's name with
    dashes); ``aliases``: other names for it; ``metavar``: argparse's;
    ``choices``: values the flag accepts, where the type allows more (floats);
    ``parse``: reads the flag's text into the field's value, raising
    ``ValueError`` with a message for the user; ``text``: writes a value in
    that form (the default shown and given to argparse; None for none).
    """

    flag: str | None = None
    aliases: tuple[str, ...] = ()
    metavar: str | tuple[str, ...] | None = None
    choices: tuple[Any, ...] | None = None
    parse: Callable[[str], Any] | None = None
    text: Callable[[Any], str | None] | None = None


@dataclass(frozen=True)
class _Flag:
    name: str  # the field's
    names: tuple[str, ...]  # the flag and its aliases
    kwargs: dict
    help: str
    cli: Cli


def _strip(annotation) -> tuple[Any, bool]:
    """``annotation`` without ``Annotated`` and ``Optional``, and whether it
    was optional."""
    if typing.get_origin(annotation) is Annotated:
        return _strip(typing.get_args(annotation)[0])
    if typing.get_origin(annotation) in (Union, types.UnionType):
        args = typing.get_args(annotation)
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and len(rest) < len(args):
            return _strip(rest[0])[0], True
        raise TypeError(f"a union of {args} has no flag form")
    return annotation, False


def _scalar(annotation, name: str) -> tuple[Callable[[str], Any], tuple | None]:
    """argparse's ``type`` and ``choices`` for one value of ``annotation``."""
    annotation = _strip(annotation)[0]
    if typing.get_origin(annotation) is Literal:
        values = typing.get_args(annotation)
        kinds = {type(v) for v in values}
        if len(kinds) != 1 or not kinds <= set(_SCALARS):
            raise TypeError(f"{name}: Literal{list(values)} mixes types or is not "
                            "int, float or str")
        return kinds.pop(), values
    if annotation in _SCALARS:
        return annotation, None
    raise TypeError(f"{name}: {annotation!r} has no flag form (int, float, str, Path, bool, "
                    "Literal, tuple or list of them, or Optional of one)")


def _default_text(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return " ".join(_default_text(v) for v in value)
    return str(value)


def _flag(name: str, field: FieldInfo, overrides: bool | str) -> _Flag:
    cli = next((m for m in field.metadata if isinstance(m, Cli)), Cli())
    names = (cli.flag or "--" + name.replace("_", "-"), *cli.aliases)
    annotation, _ = _strip(field.annotation)
    required = field.is_required()
    default = None if required else field.get_default(call_default_factory=True)
    kwargs: dict = {"dest": name}
    if annotation is bool:
        if overrides or default is True:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif default is False:
            kwargs["action"] = "store_true"
        else:
            raise TypeError(f"{name}: a bool flag needs a default of True or False")
    elif cli.parse is not None:
        kwargs["type"] = str
    else:
        origin = typing.get_origin(annotation)
        if origin in (tuple, list):
            args = typing.get_args(annotation)
            if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                kwargs["nargs"] = "+"
                element = args[0]
            else:
                if len({_strip(a)[0] for a in args}) != 1:
                    raise TypeError(f"{name}: a tuple of mixed types {args} has no flag form")
                kwargs["nargs"] = len(args)
                element = args[0]
            kwargs["type"], choices = _scalar(element, name)
        else:
            kwargs["type"], choices = _scalar(annotation, name)
        if choices is not None:
            kwargs["choices"] = list(choices)
    if cli.choices is not None:
        kwargs["choices"] = list(cli.choices)
    if cli.metavar is not None:
        kwargs["metavar"] = cli.metavar
    elif "type" in kwargs and "choices" not in kwargs:  # argparse's would be the dest's
        kwargs["metavar"] = names[0].lstrip("-").replace("-", "_").upper()
    shown = cli.text(default) if cli.text is not None else default
    if required:
        kwargs["required"] = True
        tail = ""
    else:
        kwargs["default"] = None if overrides else shown
        tail = "" if shown is None or kwargs.get("action") == "store_true" else \
            f"default {_default_text(shown)}"
        if isinstance(overrides, str):
            tail = f"default: {overrides}" + (f", else {_default_text(shown)}" if tail else "")
    text = (field.description or "").replace("%", "%%")
    if tail:
        text = f"{text} ({tail})" if text else f"({tail})"
    return _Flag(name, names, kwargs, text, cli)


class ConfigFlags:
    """The flags of ``model``'s fields (``only`` those, or all but ``exclude``).

    ``add_to(parser)`` adds them; ``build(args)`` makes the config from the
    parsed arguments. An annotation with no flag form (a dict, a nested model)
    raises ``TypeError`` here, naming the field: leave it out with ``exclude``.
    """

    def __init__(self, model: type[M], *, only: Iterable[str] | None = None,
                 exclude: Iterable[str] = (), overrides: bool | str = False):
        fields = model.model_fields
        names = list(fields) if only is None else list(only)
        exclude = set(exclude)
        unknown = sorted((set(names) | exclude) - set(fields))
        if unknown:
            raise ValueError(f"{model.__name__} has no fields {unknown}")
        self.model = model
        self.overrides = overrides
        self.flags = [_flag(n, fields[n], overrides) for n in names if n not in exclude]

    @property
    def names(self) -> list[str]:
        """The fields that have a flag, in the order the flags are added."""
        return [f.name for f in self.flags]

    def add_to(self, parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
        for f in self.flags:
            action = parser.add_argument(*f.names, **f.kwargs)
            action.help = f.help  # set after: BooleanOptionalAction would append its own default

    def values(self, args: argparse.Namespace) -> dict[str, Any]:
        """The config's mapping from ``args``: every flag's value, or with
        ``overrides`` the flags given; a :class:`Cli` ``parse`` reads its text
        (its ``ValueError`` goes to the caller)."""
        out: dict[str, Any] = {}
        for f in self.flags:
            value = getattr(args, f.name)
            if self.overrides and value is None:
                continue
            if f.cli.parse is not None and isinstance(value, str):
                value = f.cli.parse(value)
            out[f.name] = value
        return out

    def build(self, args: argparse.Namespace, *, file: str | Path | None = None,
              source: str = "command line", **extra: Any) -> M:
        """The config of ``args`` (and ``extra`` fields, which win): validated
        from the flags alone, or from YAML ``file`` with the flags over it.
        A bad value raises :class:`~vantage_shared.configfile.ConfigError`."""
        data = {**self.values(args), **extra}
        if file is not None:
            return load_yaml(self.model, file, data)
        return validate_mapping(self.model, data, source)
