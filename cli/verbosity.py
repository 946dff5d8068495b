"""``-q``/``-v``: on the group and on every subcommand (``stmcl -q match …`` and ``stmcl match … -q`` alike),
the counts of both added up, and the logging they set.

Verbosity = v − q: below 0 warnings only (no progress bars, no summary lines); 0 the summary lines and
warnings; 1 (``-v``) the stages' details (device, timings, settings: INFO); 2 (``-vv``) stmcl's own debug
lines; 3 (``-vvv``) other libraries' debug lines too (matplotlib, pyopencl, distributed, PIL: WARNING until then).
"""

from __future__ import annotations

import functools
import logging
import sys

import click

log = logging.getLogger("stmcl")

OTHERS_DEBUG = 3  # the verbosity from which other libraries' loggers go down to DEBUG too


class _Stderr(logging.StreamHandler):
    """A handler that writes to whatever sys.stderr is when a record comes (click's test runner swaps it)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler sets it; the property always answers the current stderr
        pass


class _Format(logging.Formatter):
    """``stmcl: LEVEL: message``; another library's records also name their logger."""

    OURS = logging.Formatter("stmcl: %(level)s: %(message)s")
    OTHERS = logging.Formatter("stmcl: %(level)s: %(name)s: %(message)s")

    def format(self, record):
        record.level = record.levelname.lower()  # "stmcl: warning: …", as the commands' own lines and errors say
        ours = record.name == "stmcl" or record.name.startswith("stmcl.")
        return (self.OURS if ours else self.OTHERS).format(record)


_HANDLER = _Stderr()
_HANDLER.setFormatter(_Format())


def verbosity(ctx: click.Context | None = None) -> int:
    """The effective verbosity (v − q over the group and the subcommand); 0 outside a command."""
    ctx = ctx or click.get_current_context(silent=True)
    obj = ctx.obj if ctx is not None and isinstance(ctx.obj, dict) else {}
    return obj.get("verbose", 0) - obj.get("quiet", 0)


def is_quiet(ctx: click.Context | None = None) -> bool:
    """-q (more of them than -v): no progress bars, no summary lines, warnings only."""
    return verbosity(ctx) < 0


def configure_logging(level: int) -> None:
    """stmcl's loggers at ``level``'s threshold, other libraries' at WARNING unless ``level`` ≥ 3; one
    handler on the root logger, writing to the current stderr."""
    root = logging.getLogger()
    if _HANDLER not in root.handlers:
        root.addHandler(_HANDLER)
    root.setLevel(logging.DEBUG if level >= OTHERS_DEBUG else logging.WARNING)
    log.setLevel(logging.DEBUG if level >= 2 else logging.INFO if level == 1 else logging.WARNING)


def _add_count(ctx: click.Context, param: click.Parameter, value: int) -> None:
    """A subcommand's -v or -q: its count added to the group's, the level set again."""
    obj = ctx.ensure_object(dict)
    obj[param.name] = obj.get(param.name, 0) + (value or 0)
    configure_logging(verbosity(ctx))


VERBOSE_HELP = ("More on stderr, repeatable: -v the stages' details (device, timings), -vv stmcl's debug lines, "
                "-vvv other libraries' too.")
QUIET_HELP = "Less on stderr: no progress bars and no summary lines, warnings and errors only."


def count_options(f):
    """-q/--quiet and -v/--verbose, counted into ctx.obj (on the group, and again on each subcommand)."""
    options = [click.option("-v", "--verbose", count=True, expose_value=False, callback=_add_count, help=VERBOSE_HELP),
               click.option("-q", "--quiet", count=True, expose_value=False, callback=_add_count, help=QUIET_HELP)]
    # on a Command each option is appended, on a function the last applied comes first: -v, -q in both
    for option in options if isinstance(f, click.Command) else reversed(options):
        f = option(f)
    return f


def verbosity_options(command: click.Command) -> click.Command:
    """A subcommand's -q/-v (added to the group's counts), and a debug line with its parameters when it starts."""
    command = count_options(command)
    inner = command.callback
    assert inner is not None  # every subcommand is a @click.command function

    @functools.wraps(inner)
    def callback(*args, **params):
        log.debug("%s: %s", command.name, ", ".join(f"{k}={v!r}" for k, v in params.items()))
        return inner(*args, **params)

    command.callback = callback
    return command


def format_number(x) -> str:
    """A number for a summary line: ``-`` for a missing one (JSON null), never Python's None."""
    return "-" if x is None else f"{x:g}"


def format_percent(x) -> str:
    """A fraction as a percentage, ``-`` for a missing one."""
    return "-" if x is None else f"{x:.1%}"


def format_timings(timings: dict) -> str:
    """``load 0.11 s, threshold 0.31 s, …`` from a stage's timings (seconds)."""
    return ", ".join(f"{k.replace('_', ' ')} {v:.3g} s" for k, v in timings.items() if v is not None) or "none"
