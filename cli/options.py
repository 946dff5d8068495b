"""Options shared by the commands that load a corpus and compute distances."""

import sys

import click
from .numbers import integer, number

from stmcl.axes import UNITS_IN_CM, UP_AXES
from stmcl.clouds import TAPERS
from stmcl.engine import ENGINES
from stmcl.engine.base import DEFAULT_MEMORY_BUDGET_MIB, MIN_TILE
from stmcl.skeleton import POSITION_MODES


def corpus_options(f):
    """--fps, --position-channels, --skip-mismatched, --up, --units, --scale, --joints, window and weights."""
    decorators = [
        click.option("--fps", default="30", show_default=True, metavar="FPS|native",
                     help="Resample every clip to FPS frames per second, or keep the files' rate: 'native'."),
        click.option("--position-channels", type=click.Choice(POSITION_MODES), default="replace",
                     show_default=True, help="Whether position channels replace OFFSET (most exporters) or add to it."),
        click.option("--skip-mismatched", is_flag=True, help="Skip files whose skeleton differs, with a warning."),
        click.option("--up", type=click.Choice(UP_AXES), default="y", show_default=True,
                     help="The files' vertical axis: z turns every clip Y-up as it is loaded (the roots' rotations "
                          "and translations; what snap and synth write is Y-up)."),
        click.option("--units", type=click.Choice(list(UNITS_IN_CM)), default=None,
                     help="The files' length unit, converted to centimetres on load (m: lengths × 100)."),
        click.option("--scale", type=number(min=1e-6, max=1e6), default=None, metavar="FACTOR",
                     help="Multiply every length (OFFSETs, position channels) by FACTOR on load; not with --units."),
        click.option("--joints", default=None, metavar="JOINT[,JOINT…]",
                     help="Comma-separated cloud joints (default: all but End Sites and static helpers above the "
                          "motion root)."),
        click.option("--window-half", type=integer(), default=None, metavar="FRAMES",
                     help="Window half-width h in frames; the window is 2h+1 frames (default round(fps/6): h = 5, "
                          "an 11-frame window, at 30 fps)."),
        click.option("--taper", type=click.Choice(TAPERS), default="none", show_default=True,
                     help="Time weights over the window."),
        click.option("--joint-weights", type=click.Path(dir_okay=False), default=None, metavar="FILE.json",
                     help="JSON file {joint name: weight}; unlisted joints weigh 1."),
    ]
    for d in reversed(decorators):
        f = d(f)
    return f


def engine_options(f):
    decorators = [
        click.option("--engine", "engine_name", type=click.Choice(ENGINES), default="auto", show_default=True,
                     help="Distance engine: auto is OpenCL on the first device whose compiler builds the kernels "
                          "(GPUs first; `stmcl devices`), else numpy with a warning; opencl never falls back."),
        click.option("--device", default=None, metavar="P:D|NAME",
                     help="OpenCL device: P:D indices (see `stmcl devices`) or a name substring; PYOPENCL_CTX is "
                          "honoured."),
        click.option("--tile", type=integer(min=MIN_TILE), default=None, metavar="FRAMES",
                     help="Tile side in frames (default: from --memory-budget)."),
        click.option("--memory-budget", type=integer(), default=DEFAULT_MEMORY_BUDGET_MIB, show_default=True, metavar="MiB",
                     help="Memory the engine may use for one tile's buffers, in MiB."),
    ]
    for d in reversed(decorators):
        f = d(f)
    return f


class progress_bar:
    """A click progress bar on stderr (never stdout: it would corrupt --json); silent with -q."""

    def __init__(self, length, label, quiet):
        self.length, self.label, self.quiet = length, label, quiet

    def __enter__(self):
        def wrap(items, length=None):
            if self.quiet or not sys.stderr.isatty():  # batch jobs and cron: no bar in their logs
                return items
            self._bar = click.progressbar(items, length=length or self.length, label=self.label, file=sys.stderr)
            return self._iterate(items)
        self._bar = None
        return wrap

    def _iterate(self, items):
        with self._bar as bar:
            yield from bar

    def __exit__(self, *exc):
        return False
