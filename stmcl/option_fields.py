"""Options declared once: a stage's options dataclass field holds its command-line name, default, help, value kind
and check; the CLI builds its click options from the fields (``cli/fields.py``) and the API checks the same values
with the same words (:func:`check_fields`), so help, defaults and validation cannot drift apart.

No click here: the stages import this leaf, the CLI maps ``kind`` to click types.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields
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


__all__ = ["KINDS", "OptionSpec", "check_fields", "default_of", "flag_of", "option", "option_spec", "positive",
           "whole"]
