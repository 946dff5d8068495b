"""``stmcl bench``: the distance benchmark harness (also ``python bench/distance.py``)."""

import json

import click

from stmcl.bench import json_safe, run_benchmark, table
from stmcl.errors import StmclError
from stmcl.run import atomic_write_json, check_outputs

from .numbers import INTEGER, integer
from .verbosity import is_quiet


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


MAX_BENCH_FRAMES = 400_000  # a synthetic corpus the size of a whole library (bandai-namco-2: 384,931 frames)


def _sizes(ctx, param, value: str) -> list[int]:
    names = _names(value)
    if not names or not all(INTEGER.fullmatch(t) for t in names):
        raise click.BadParameter(f"frame counts (ASCII digits) separated by commas, not {value!r}")
    sizes = [int(t) for t in names]
    if any(n < 1 or n > MAX_BENCH_FRAMES for n in sizes):
        raise click.BadParameter(f"every size must be 1 to {MAX_BENCH_FRAMES:,} frames")
    return sizes


def _engines(ctx, param, value: str) -> list[str]:
    engines = _names(value)
    unknown = [e for e in engines if e not in ("opencl", "numpy", "reference")]
    if unknown:
        raise click.BadParameter(f"unknown engine {', '.join(unknown)} (opencl, numpy, reference)")
    return engines


@click.command("bench")
@click.option("--sizes", default="4000,8000,16000", show_default=True, metavar="N[,N…]", callback=_sizes,
              help="Frames of each synthetic corpus, comma-separated (empty: none).")
@click.option("--engines", default="opencl,numpy,reference", show_default=True, metavar="ENGINE[,ENGINE…]",
              callback=_engines, help="Engines to time: opencl, numpy, reference (the float64 direct one).")
@click.option("--devices", default="all", show_default=True, metavar="all|default|P:D[,P:D…]",
              help="OpenCL devices to time the opencl engine on: all (every device whose kernels build), "
                   "default (the one --engine auto takes) or ids from `stmcl devices`.")
@click.option("--no-shared", is_flag=True, help="Skip the shared corpus (../shared/corpus/bandai-namco).")
@click.option("--repeat", type=integer(min=1), default=3, show_default=True, metavar="N",
              help="Full sweeps per measurement, after a warm-up; the median is reported.")
@click.option("--sample-rows", type=integer(min=0), default=8, show_default=True, metavar="N",
              help="Rows for the reference's timing and the error (0: no reference, e.g. for a peak-RSS run).")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON on stdout (the table goes to stderr).")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, metavar="FILE.json",
              help="Also write the results as JSON to FILE.json.")
@click.pass_context
def command(ctx, sizes, engines, devices, no_shared, repeat, sample_rows, as_json, json_out):
    """Time the OpenCL engine, the numpy engine and the float64 reference on the shared corpus and on
    synthetic corpora; print a table (seconds, pairs/s, errors against the reference, peak RSS in MiB)."""
    check_outputs([("--json-out", json_out)], StmclError)  # before minutes of timing
    say = None if is_quiet(ctx) else (lambda text: click.echo(text, err=True))
    report = json_safe(run_benchmark(sizes, engines, shared=not no_shared, repeat=repeat, sample_rows=sample_rows,
                                     progress=say, devices=devices))
    if json_out:
        atomic_write_json(json_out, report)
    text = f"machine: {report['machine']} ({report['date']})\n{table(report['results'])}"
    click.echo(text, err=as_json)
    if as_json:
        click.echo(json.dumps(report, indent=2))
