"""``stmcl snap RUN``: common poses, C0/C1 displacement maps, foot-plant cleanup; RUN/clips/<id>.bvh."""

import json
import logging
import sys

import click

from stmcl.stages.cuts import failed_checks
from stmcl.stages.snap import run_snap

from .numbers import integer
from .options import progress_bar
from .verbosity import format_percent, is_quiet

log = logging.getLogger("stmcl")


@click.command("snap")
@click.argument("run", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--strict", is_flag=True, help="Exit with code 3 when a check (C0, C1, foot skate) fails.")
@click.option("--keep-failing-cuts", is_flag=True,
              help="Keep edges whose cuts stay over the C1 bound or whose feet skate over the bound (by default "
                   "they are dropped from the graph, and the graph pruned again to its strongly connected core).")
@click.option("--jobs", "-j", type=integer(min=1), default=None, metavar="N",
              help="Processes that snap the edges (default: every CPU this process may use; the clips are the "
                   "same for any number).")
@click.pass_context
def command(ctx, run, as_json, strict, keep_failing_cuts, jobs):
    """Snap every edge of RUN's graph so any in-edge can be followed by any out-edge with a plain cut."""
    with progress_bar(None, "snapping edges", is_quiet(ctx)) as wrap:
        report = run_snap(run, command=" ".join(["stmcl"] + sys.argv[1:]), progress=wrap,
                          keep_failing_cuts=keep_failing_cuts, jobs=jobs)
    c = report["checks"]
    log.info("timings: snap %.3g s for %d hubs and %d edges", report["seconds"], len(report["hubs"]),
             len(report["edges"]))
    if as_json:
        click.echo(json.dumps(report, indent=2))
    elif not is_quiet(ctx):
        _print_summary(report, run)
    dropped = report["dropped_edges"]
    if dropped:  # the graph changed: on stderr with --json and -q too
        c1, skate = c["edges_dropped_for_c1"], c["edges_dropped_for_foot_skate"]
        g = report["graph"]
        def first(prefix):
            return next(d["reason"] for d in dropped if d["reason"].startswith(prefix))

        parts = [f"{n} edge{'s' if n != 1 else ''} {why} ({first(prefix)})" for n, why, prefix in (
            (skate, "whose feet skate over the bound", "foot skate"), (c1, "whose cuts stay over the C1 bound", "C1"))
            if n]
        off = len(dropped) - c1 - skate
        parts += [f"{off} left off the core"] if off else []
        click.echo(f"stmcl: warning: dropped {', '.join(parts)}; the graph now has {g['hubs']} hubs, {g['edges']} "
                   f"edges, coverage {format_percent(g['coverage'])}", err=True)
    failed = failed_checks(c)
    if failed:  # always on stderr, --json and -q too: a failed check is never silent
        click.echo(f"stmcl: warning: snap checks FAILED: {failed}", err=True)
        if strict:
            ctx.exit(3)


def _print_summary(report: dict, run) -> None:
    """The checks, lengths in corpus units (the BVH's), velocities in corpus units per frame."""
    c = report["checks"]
    moved = max((h["max_joint_move_fraction_of_height"] for h in report["hubs"]), default=0)
    click.echo(f"snapped {report['clips']} edge clips into {run}/clips in {report['seconds']:.1f} s; members moved "
               f"at most {moved:.1%} of body height", err=True)
    verdict = {True: "ok", False: "FAILED"}
    click.echo(f"C0 {verdict[c['c0_ok']]}: max {c['c0_max']:.2e} corpus units over {c['pairs']} in/out pairs "
               f"(limit {c['c0_limit']:.2e}, 1e-4 of body height)", err=True)
    click.echo(f"C1 {verdict[c['c1_ok']]}: velocity discontinuity max {c['c1_max_discontinuity']:.3g} corpus "
               f"units/frame, {c['c1_pairs_discontinuity_over_limit']} pairs over the limit {c['c1_limit']:.3g} (the "
               f"corpus's median velocity change per frame). For comparison, the raw velocity change across a cut: "
               f"median {c['c1_median_jump']:.3g}, max {c['c1_max_jump']:.3g}, {c['c1_pairs_over_limit']} pairs over "
               f"the limit", err=True)
    click.echo(f"foot skate {verdict[c['foot_skate_ok']]}: {c['edges_within_skate_limit']:.0%} of edges within "
               f"{c['foot_skate_limit']:.3g} corpus units per frame (a planted foot's largest step); max "
               f"{c['foot_skate_max_before']:.3g} before cleanup, {c['foot_skate_max_after']:.3g} after, median edge "
               f"{c['foot_skate_median_after']:.3g}", err=True)
    if c["edges_cleanup_fallback"]:
        click.echo(f"foot cleanup: {c['edges_cleanup_fallback']} edges kept as displaced (the cleanup would have "
                   "made their skate worse)", err=True)
