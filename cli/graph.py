"""``stmcl graph RUN``: hubs (automatic or by hand), edges, pruned to a strongly connected core."""

import json
import logging
import sys

import click

from stmcl.stages.graph import (GraphError, GraphOptions, component_families, export_format, export_graph,
                                run_graph, suggest_hubs)
from stmcl.run import check_outputs

from .fields import field_options
from .numbers import integer
from .options import progress_bar
from .verbosity import format_number, is_quiet

log = logging.getLogger("stmcl")


@click.command("graph")
@click.argument("run", type=click.Path())
@field_options(GraphOptions, ["min_members", "max_hubs", "hubs_file", "hubs_only", "keep_outliers",
                               "max_edge_seconds", "join_components", "component"])
@click.option("--suggest", "suggest_count", type=integer(), default=None, metavar="N",
              help="Print the N best candidate hubs and exit without building.")
@field_options(GraphOptions, ["force"])
@click.option("--export", "export", type=click.Path(dir_okay=False), default=None, metavar="FILE.graphml|FILE.json",
              help="Also write the graph for other tools: GraphML, or node-link JSON (networkx reads both as a "
                   "MultiDiGraph: one node per hub, one edge per graph edge).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary (or suggestions) as JSON on stdout.")
@click.pass_context
def command(ctx, run, suggest_count, export, as_json, **fields):
    """Build the snap-together graph of the match run RUN: RUN/graph.json and RUN/graph.png."""
    options = GraphOptions(**fields)  # its fields are the options above: declared once, on GraphOptions
    options.check()  # the one place graph's options are checked (GraphError: exit 2, naming the option)
    if suggest_count is not None and suggest_count < 1:
        raise click.BadParameter("must be at least 1", param_hint="--suggest")
    if suggest_count is not None:
        suggestions = suggest_hubs(run, suggest_count)
        if as_json:
            click.echo(json.dumps({"suggestions": suggestions}, indent=2))
        else:
            click.echo(f"{'clip':<44} {'frame':>6} {'time s':>7} {'members':>8} {'clips':>6}")
            for s in suggestions:
                click.echo(f"{s['clip']:<44} {s['frame']:>6} {s['time']:>7.2f} {s['members']:>8} "
                           f"{s['clips_covered']:>6}")
        return
    if export:
        export_format(export)  # a bad name or place is refused before the graph is built
        check_outputs([("--export", export)], GraphError, run)
    with progress_bar(None, "choosing hubs", is_quiet(ctx)) as wrap:
        result = run_graph(run, options, command=" ".join(["stmcl"] + sys.argv[1:]), progress=wrap)
    if export:
        export_graph(result, export)
    s = result["summary"]
    _log_details(result)
    if as_json:
        click.echo(json.dumps(dict(s, graph=f"{run}/graph.json", picture=f"{run}/graph.png",
                                   pruned={"hubs": len(result["pruned"]["hubs"]),
                                           "edges": len(result["pruned"]["edges"]),
                                           "frames_lost": result["pruned"]["frames_lost"]}), indent=2))
    elif not is_quiet():
        _print_summary(result, run)


def _print_summary(result: dict, run) -> None:
    s, pruned = result["summary"], result["pruned"]
    e, c = s["edge_seconds"], s["choices_per_hub"]
    click.echo(f"{s['hubs']} hubs, {s['edges']} edges ({s['self_loops']} self-loops, "
               f"{s['self_loops_shorter_than_a_step']} shorter than a step of {s['step_seconds']:.2f} s, not counted "
               f"as choices; choices per hub {c['min']}/{c['median']:g}/{c['max']} (min/median/max)), coverage "
               f"{s['coverage']:.1%} of the corpus frames; edges {e['min']:.2f}/{e['median']:.2f}/{e['max']:.2f} s "
               f"(min/median/max); {s['hubs_added_for_long_edges']} hubs added inside long edges, "
               f"{s['members_added_to_join_components']} members added to join components, "
               f"{s['long_edges_dropped']} long edges dropped; pruned {len(pruned['hubs'])} hubs, "
               f"{len(pruned['edges'])} edges, {pruned['frames_lost']} frames; wrote {run}/graph.json", err=True)
    components = s["components"]
    if len(components) > 1:
        kept = [str(c["index"]) for c in components if c["kept"]]
        how = (f"kept: {', '.join(kept)}, which do not join (a motion stays inside the one it starts in); "
               "--component N keeps one" if len(kept) > 1 else "--component N keeps another")
        click.echo(f"{len(components)} strongly connected components ({how}): "
                   + "; ".join(_component_text(c) for c in components[:6])
                   + (f"; {len(components) - 6} more in graph.json" if len(components) > 6 else ""), err=True)


def _component_text(c: dict) -> str:
    return (f"{c['index']}{' (kept)' if c['kept'] else ''}: {c['hubs']} hubs, {c['edges']} edges, "
            f"{c['share']:.1%} of the frames ({component_families(c, 3)})")


def _log_details(result: dict) -> None:
    """-v: the graph's parameters and what was dropped."""
    s, p = result["summary"], result["parameters"]
    longest = s["longest_edge"]
    log.info("threshold %.6g squared corpus units, min gap %s frames, %s fps, motion bound %.4g corpus units/frame; "
             "max edge %s s", p["threshold"], p["min_gap"], format_number(p["fps"]), p["motion_bound"],
             format_number(p["max_edge_seconds"]) if p["max_edge_seconds"] is not None else "unlimited")
    log.info("outliers dropped: %d (%d for their motion); longest edge %.2f s (clip %d, frames %d-%d)",
             s["outliers_dropped"], s["motion_outliers_dropped"], longest["seconds"], longest["clip"],
             longest["start"], longest["end"])
    log.info("timings: graph %.3g s", s["seconds"])
