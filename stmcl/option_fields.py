"""Options declared once: a stage's options dataclass field holds its command-line name, default, help, value kind
and check; the CLI builds its click options from the fields (``cli/fields.py``) and the API checks the same values
with the same words (:func:`check_fields`), so help, defaults and validation cannot drift apart.

No click here: the stages import this leaf, the CLI maps ``kind`` to click types.
"""

from __future__ import annotations

import numbers
import os
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, Callable

KINDS = ("integer", "number", "number-or-inf", "text", "choice", "file", "flag", "switch")


@dataclass(frozen=True)
class OptionSpec:
    """How one field is given on the command line."""

    help: str
    kind: str  # one of KINDS: "switch" is a --name/--no-name pair, "flag" a bare --name
    flag: str | None = None  # the long option; default: --field-name
    short: str | None = None  # a one-letter option too, e.g. "-o"
    metavar: str | None = None
    bounds: tuple | None = None  # integer or number: (min, max), None for no bound on a side
    min_open: bool = False  # number: min itself excluded
    choices: tuple | None = None  # choice: the values taken
    show_default: bool = False
    check: tuple[Callable[[Any], bool], str] | None = None  # (holds for a good value, what a bad one is told)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"option kind must be one of {', '.join(KINDS)}, not {self.kind!r}")


def option(default, help: str, kind: str, **spec) -> Any:
    """A dataclass field with its command-line option (see OptionSpec)."""
    return field(default=default, metadata={"option": OptionSpec(help, kind, **spec)})


def option_spec(f) -> OptionSpec | None:
    return f.metadata.get("option")


def flag_of(f) -> str:
    spec = option_spec(f)
    return (spec.flag if spec and spec.flag else "--" + f.name.replace("_", "-"))


def default_of(f):
    return None if f.default is MISSING else f.default


def _is_a(value, hint, kind: str | None) -> bool:
    """Whether ``value`` is of the annotated type ``hint``: a number is any real (a whole number any integral,
    numpy's too) but never a bool; a path may be any os.PathLike where the option is a file."""
    if hint is Any:
        return True
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is_a(value, h, kind) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str) or (kind == "file" and isinstance(value, os.PathLike))
    origin = typing.get_origin(hint)
    if origin is not None:  # list[str], dict[...]: the container's type, and a list's items
        args = typing.get_args(hint)
        return isinstance(value, origin) and (origin is not list or not args
                                              or all(_is_a(v, args[0], None) for v in value))
    return isinstance(value, hint) if isinstance(hint, type) else True


def _words(hint, kind: str | None) -> str:
    """What a value of ``hint`` is, for a message: 'a number or None'."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(dict.fromkeys(_words(h, kind) for h in typing.get_args(hint)))
    names = {bool: "True or False", float: "a number", int: "a whole number", type(None): "None",
             str: "a path" if kind == "file" else "text"}
    if hint in names:
        return names[hint]
    origin = typing.get_origin(hint) or hint
    return f"a {getattr(origin, '__name__', str(origin))}"


def check_types(options, error: type[Exception]) -> None:
    """``error`` naming the first field (and its option) whose value is not of the field's annotated type, as
    the API gets it from a caller: ``graph(run, max_edge_seconds="2")`` is told so, not a TypeError deep inside."""
    hints = typing.get_type_hints(type(options))
    for f in fields(options):
        spec, value = option_spec(f), getattr(options, f.name)
        kind = spec.kind if spec is not None else None
        if not _is_a(value, hints[f.name], kind):
            where = f"{f.name} ({flag_of(f)})" if spec is not None else f.name
            raise error(f"{type(options).__name__}.{where} must be {_words(hints[f.name], kind)}, "
                        f"not {value!r}")


def options_with(cls, options, changes: dict, error: type[Exception]):
    """``options`` (default ``cls()``) with the fields named in ``changes`` replaced, their types checked:
    ``error`` naming an unknown name or a value of the wrong type."""
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(changes) - set(names))
    if unknown:
        raise error(f"{cls.__name__} has no option {', '.join(unknown)}; its options are {', '.join(names)}")
    if options is not None and not isinstance(options, cls):
        raise error(f"options must be a {cls.__name__}, not {type(options).__name__}")
    result = replace(options if options is not None else cls(), **changes)
    check_types(result, error)
    return result


def check_fields(options, error: type[Exception]) -> None:
    """``error`` naming the option of the first field whose value fails its check (None passes where the
    default is None: the option left out)."""
    for f in fields(options):
        spec = option_spec(f)
        value = getattr(options, f.name)
        if spec is None or spec.check is None or (value is None and default_of(f) is None):
            continue
        ok, words = spec.check
        try:
            good = bool(ok(value))
        except TypeError:
            good = False
        if not good:
            raise error(f"{flag_of(f)} {words}, not {value!r}")


def whole(at_least: int) -> tuple[Callable[[Any], bool], str]:
    """A check: a whole number ≥ at_least (a bool is not one)."""
    words = "must be at least 1" if at_least == 1 else f"must be {at_least} or more"
    return (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= at_least), words


def positive(words: str = "must be positive") -> tuple[Callable[[Any], bool], str]:
    """A check: a number > 0 (not a string that looks like one)."""
    return (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0), words


__all__ = ["KINDS", "OptionSpec", "check_fields", "check_types", "default_of", "flag_of", "option", "option_spec",
           "options_with", "positive", "whole"]
