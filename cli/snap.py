"""``stmcl snap RUN``: common poses, C0/C1 displacement maps, foot-plant cleanup; RUN/clips/<id>.bvh."""

import json
import sys

import click

from stmcl.cuts import failed_checks
from stmcl.snap import run_snap

from .options import progress_bar


@click.command("snap")
@click.argument("run", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--strict", is_flag=True, help="Exit with code 3 when a check (C0, C1, foot skate) fails.")
@click.option("--keep-failing-cuts", is_flag=True,
              help="Keep edges whose cuts stay over the C1 bound (by default they are dropped from the graph, and "
                   "the graph pruned again to its strongly connected core).")
@click.pass_context
def command(ctx, run, as_json, strict, keep_failing_cuts):
    """Snap every edge of RUN's graph so any in-edge can be followed by any out-edge with a plain cut."""
    quiet = ctx.obj.get("quiet", False) if ctx.obj else False
    with progress_bar(None, "snapping edges", quiet) as wrap:
        report = run_snap(run, command=" ".join(["stmcl"] + sys.argv[1:]), progress=wrap,
                          keep_failing_cuts=keep_failing_cuts)
    c = report["checks"]
    if as_json:
        click.echo(json.dumps(report, indent=2))
    elif not quiet:
        moved = max((h["max_joint_move_fraction_of_height"] for h in report["hubs"]), default=0)
        click.echo(f"snapped {report['clips']} edge clips into {run}/clips; members moved at most "
                   f"{moved:.1%} of body height", err=True)
        click.echo(f"C0: max {c['c0_max']:.2e} (limit {c['c0_limit']:.2e}) {'ok' if c['c0_ok'] else 'FAILED'}, "
                   f"over {c['pairs']} in/out pairs", err=True)
        click.echo(f"C1: velocity discontinuity max {c['c1_max_discontinuity']:.3g} (limit {c['c1_limit']:.3g}, the "
                   f"corpus's median velocity change per frame; {c['c1_pairs_discontinuity_over_limit']} pairs above) "
                   f"{'ok' if c['c1_ok'] else 'FAILED'}; raw velocity change across the cut median "
                   f"{c['c1_median_jump']:.3g}, max {c['c1_max_jump']:.3g} ({c['c1_pairs_over_limit']} pairs above)",
                   err=True)
        click.echo(f"foot skate (largest step of a planted foot per frame): {c['foot_skate_max_before']:.3g} before "
                   f"cleanup, {c['foot_skate_max_after']:.3g} after, median edge {c['foot_skate_median_after']:.3g}; "
                   f"{c['edges_within_skate_limit']:.0%} of edges within {c['foot_skate_limit']:.3g} "
                   f"{'ok' if c['foot_skate_ok'] else 'FAILED'}", err=True)
        if c["edges_cleanup_fallback"]:
            click.echo(f"foot cleanup: {c['edges_cleanup_fallback']} edges kept as displaced (the cleanup would have "
                       "made their skate worse)", err=True)
    dropped = report["dropped_edges"]
    if dropped:  # the graph changed: on stderr with --json and -q too
        n = c["edges_dropped_for_c1"]
        click.echo(f"stmcl: warning: dropped {n} edge{'s' if n != 1 else ''} whose cuts stay over the C1 bound "
                   f"({dropped[0]['reason']}){' and ' + str(len(dropped) - n) + ' left off the core' if len(dropped) > n else ''}"
                   f"; the graph now has {report['graph']['hubs']} hubs, {report['graph']['edges']} edges, coverage "
                   f"{report['graph']['coverage']:.1%}", err=True)
    failed = failed_checks(c)
    if failed:  # always on stderr, --json and -q too: a failed check is never silent
        click.echo(f"stmcl: warning: snap checks FAILED: {failed}", err=True)
        if strict:
            ctx.exit(3)
