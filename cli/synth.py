"""``stmcl synth RUN``: motions planned on the snapped graph, written as one BVH."""

import json
import logging

import click

from stmcl.stages.synth import SynthOptions, synth

from .fields import field_options
from .verbosity import format_timings, is_quiet

log = logging.getLogger("stmcl")


@click.command("synth")
@click.argument("run", type=click.Path())
@field_options(SynthOptions, ["seconds", "seed", "path_file", "target", "commands_file", "duration", "start",
                              "tolerance", "heading_tolerance", "output", "preview", "gif", "clips", "plan_limit", "beam",
                              "labels", "label"])
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.pass_context
def command(ctx, run, as_json, **fields):
    """Plan a motion on the snapped graph of RUN (`stmcl snap RUN` first) and write it as one BVH."""
    chosen = [m for m, v in (("walk", fields["seconds"]), ("path", fields["path_file"]), ("target", fields["target"]),
                             ("commands", fields["commands_file"])) if v is not None]
    if len(chosen) != 1:
        raise click.UsageError("give exactly one of --walk SECONDS, --path FILE.csv, --target X,Z[,H], "
                               "--commands FILE.csv")
    mode = chosen[0]
    if fields["duration"] is not None and mode != "commands":
        raise click.UsageError("--duration goes with --commands")
    s = synth(run, SynthOptions(mode, **fields))  # its fields are the options above: declared once
    labels, output, plan_limit = fields["labels"], fields["output"], fields["plan_limit"]
    m = s["metrics"]
    unknown = (s.get("selection") or {}).get("unknown_clips")
    if unknown:  # a labels file for a larger library is normal, but a typo must not pass unseen
        click.echo(f"stmcl: warning: {len(unknown)} clip{'s' if len(unknown) != 1 else ''} of {labels} not in {run}: "
                   f"{', '.join(unknown[:5])}{' …' if len(unknown) > 5 else ''}", err=True)
    log.info("timings: %s; %d of the graph's edges usable", format_timings(s["timings"]), s["graph_edges_used"])
    if as_json:
        click.echo(json.dumps(s, indent=2))
    elif not is_quiet(ctx):
        _print_summary(s, mode, output)
    if not s["ok"]:  # never silent: on stderr with --json too, and exit 3
        what = (f"the motion ends {m['distance_left']:.1f} corpus units of path short of the end "
                f"({m['path_length']:.1f} long; end error {m['end_error']:.1f})" if mode == "path" else
                f"the target was not reached (final error {m['final_error']:.1f} corpus units, tolerance "
                f"{m['tolerance']:.3g})")
        if m.get("stopped_at_plan_limit"):
            what += f"; the search stopped at --plan-limit {plan_limit:g} s"
        click.echo(f"stmcl: error: {what}{'; wrote ' + output + ' anyway' if output else ''}", err=True)
        ctx.exit(3)


def _print_summary(s: dict, mode: str, output) -> None:
    """One line (lengths in corpus units, times in seconds, angles in degrees), and one per steering command."""
    m = s["metrics"]
    line = (f"{mode}: {s['duration']:.2f} s, {s['frames']} frames, {s['edge_count']} edges from hub {s['start_hub']}; "
            f"planning {s['timings']['planning']:.3f} s")
    if mode == "path":
        line += (f"; deviation mean {m['mean_deviation']:.1f}, max {m['max_deviation']:.1f}, end error "
                 f"{m['end_error']:.1f} corpus units{'' if m['reached_end'] else ' (end not reached)'}")
    elif mode == "target":
        line += (f"; {'reached' if m['reached'] else 'NOT reached'} in {m['time']:.2f} s, final error "
                 f"{m['final_error']:.1f} corpus units")
        if m.get("final_heading_error_deg") is not None:
            line += f", heading error {m['final_heading_error_deg']:.1f}°"
    elif mode == "commands":
        lat = [c["latency"] for c in m["commands"] if c["latency"] is not None]
        line += f"; command latency max {max(lat):.2f} s" if lat else ""
    click.echo(line + (f"; wrote {output}" if output else "; planned only: -o FILE.bvh (or FILE.glb) writes the motion"), err=True)
    if s.get("preview"):
        click.echo(f"wrote {s['preview']} (the motion seen from above)", err=True)
    if s.get("gif"):
        gif = s["gif"]
        click.echo(f"wrote {gif['file']} ({gif['frames']} frames at {gif['fps']:g} fps, {gif['seconds']:g} s)", err=True)
    if mode == "commands":
        for c in m["commands"]:
            click.echo("  " + _command_row(c), err=True)


def _command_row(c: dict) -> str:
    """A steering command and how the motion answered it; a missing value (null in --json) said in words."""
    heading = "heading free" if c["heading"] is None else f"heading {c['heading']:g}°"
    speed = "speed free" if c["speed"] is None else f"speed {c['speed']:g} corpus units/s"
    latency = ("no clip chosen under it (the next command came first)" if c["latency"] is None
               else f"latency {c['latency']:.2f} s")
    settle = ("not settled before the next command or the end" if c["settle"] is None
              else f"settled in {c['settle']:.2f} s")
    return f"t={c['time']:>7.2f} s  {heading}  {speed}  {latency}  {settle}"
