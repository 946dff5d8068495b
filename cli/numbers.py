"""Number options read as a person writes them: ASCII digits, a sign, a point, an exponent.

click's INT and FLOAT take whatever Python's int() and float() take: ``2_4`` (24), full-width digits, ``inf``
and ``nan``, and ``1e400`` becomes infinity. A typo must not become a number, so these types refuse all of
that with click's usual message (exit 2); :func:`integer` and :func:`number` keep click's range types (and
their "[x>=1]" in the help) where a bound is given.
"""

from __future__ import annotations

import math
import re

import click

from stmcl.numfmt import DECIMAL_TEXT as NUMBER, INTEGER_TEXT as INTEGER


class _Written:
    """The check before click's own conversion (and its range check)."""

    pattern = NUMBER
    what = "number"

    def convert(self, value, param, ctx):
        if isinstance(value, str) and not self.pattern.fullmatch(value.strip()):
            self.fail(f"{value!r} is not a {self.what} written in ASCII digits (e.g. "
                      f"{'24' if self.pattern is INTEGER else '2.5 or 1e-3'})", param, ctx)
        out = super().convert(value, param, ctx)
        if isinstance(out, float) and not math.isfinite(out):
            self.fail(f"{value!r} is too large", param, ctx)
        return out


class _Int(_Written, click.types.IntParamType):
    pattern, what = INTEGER, "whole number"


class _IntRange(_Written, click.IntRange):
    pattern, what = INTEGER, "whole number"


class _Float(_Written, click.types.FloatParamType):
    pass


class _FloatRange(_Written, click.FloatRange):
    pass


def integer(min: int | None = None, max: int | None = None) -> click.ParamType:
    """A whole-number option type, within [min, max] where given."""
    return _Int() if min is None and max is None else _IntRange(min, max)


class _Unbounded(_Written, click.types.FloatParamType):
    """A number or ``inf`` (written so) for options where infinity means "no limit"."""

    pattern = re.compile(NUMBER.pattern + "|inf", re.I)

    def convert(self, value, param, ctx):
        if isinstance(value, str) and value.strip().lower() == "inf":
            return float("inf")
        return super().convert(value, param, ctx)


def number(min: float | None = None, max: float | None = None, min_open: bool = False,
           unlimited: bool = False) -> click.ParamType:
    """A finite-number option type, within [min, max] (or (min, max] with ``min_open``) where given; with
    ``unlimited``, "inf" is taken too (and only written so)."""
    if unlimited:
        return _Unbounded()
    return _Float() if min is None and max is None else _FloatRange(min, max, min_open=min_open)


__all__ = ["integer", "number"]
