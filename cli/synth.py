"""``stmcl synth RUN``: motions planned on the snapped graph, written as one BVH."""

import json

import click

from stmcl.synth import SynthError, SynthOptions, synth


@click.command("synth")
@click.argument("run", type=click.Path())
@click.option("--walk", "walk_seconds", type=float, default=None, help="Random walk of this many seconds.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --walk: same seed, same file.")
@click.option("--path", "path_file", type=click.Path(dir_okay=False), default=None,
              help="Follow the floor polyline in FILE.csv (x,z rows, corpus units; header 'x,z' optional).")
@click.option("--target", default=None, help="Reach X,Z[,HEADING_DEG] (heading 0 = facing +Z, 90 = +X) from the "
                                             "origin, facing +Z, as soon as the graph allows.")
@click.option("--commands", "commands_file", type=click.Path(dir_okay=False), default=None,
              help="Steering script FILE.csv: time,heading / time,speed / time,heading,speed rows.")
@click.option("--duration", type=float, default=None, help="Length of a --commands motion (default: last "
                                                           "command + 3 s).")
@click.option("--start", type=int, default=None, help="Start hub (default: chosen by the planner / the seed).")
@click.option("--tolerance", type=float, default=None, help="--target: arrival tolerance in corpus units "
                                                            "(default 6 %% of the skeleton's height).")
@click.option("--heading-tolerance", type=float, default=15.0, show_default=True,
              help="--target: arrival heading tolerance in degrees.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, help="Write the motion to FILE.bvh.")
@click.option("--preview", type=click.Path(dir_okay=False), default=None,
              help="PNG: top-down root trajectory and a filmstrip of poses.")
@click.option("--gif", type=click.Path(dir_okay=False), default=None, help="Animated stick figure (needs pillow).")
@click.option("--clips", default=None, metavar="GLOB[,GLOB]",
              help="Only edges from clips whose names match, e.g. '*walk*,*run*' (hubs stay shared; the graph is "
                   "pruned again to a strongly connected core).")
@click.option("--beam", type=click.IntRange(1, 100_000), default=192, show_default=True,
              help="--path: states the search keeps per step (wider: closer to the path, slower).")
@click.option("--labels", type=click.Path(dir_okay=False), default=None, metavar="FILE.csv",
              help="Only edges from the clips this clip,label CSV lists (clip names as in the run's manifest).")
@click.option("--label", default=None, metavar="NAME[,NAME]",
              help="With --labels: only the clips with these labels, e.g. 'locomotion'.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.pass_context
def command(ctx, run, walk_seconds, seed, path_file, target, commands_file, duration, start, tolerance,
            heading_tolerance, output, preview, gif, clips, beam, labels, label, as_json):
    """Plan a motion on the snapped graph of RUN (`stmcl snap RUN` first) and write it as one BVH."""
    chosen = [m for m, v in (("walk", walk_seconds), ("path", path_file), ("target", target),
                             ("commands", commands_file)) if v is not None]
    if len(chosen) != 1:
        raise click.UsageError("give exactly one of --walk SECONDS, --path FILE.csv, --target X,Z[,H], "
                               "--commands FILE.csv")
    mode = chosen[0]
    if duration is not None and mode != "commands":
        raise click.UsageError("--duration goes with --commands")
    if mode == "walk" and not walk_seconds > 0:  # also NaN
        raise SynthError(f"--walk: duration must be a positive number of seconds, not {walk_seconds}")
    s = synth(run, SynthOptions(mode, seconds=walk_seconds, seed=seed, path_file=path_file, target=target,
                                commands_file=commands_file, duration=duration, start=start, output=output,
                                preview=preview, gif=gif, tolerance=tolerance, heading_tolerance=heading_tolerance,
                                clips=clips, labels=labels, label=label, beam=beam))
    m = s["metrics"]
    unknown = (s.get("selection") or {}).get("unknown_clips")
    if unknown:  # a labels file for a larger library is normal, but a typo must not pass unseen
        click.echo(f"stmcl: warning: {len(unknown)} clip{'s' if len(unknown) != 1 else ''} of {labels} not in {run}: "
                   f"{', '.join(unknown[:5])}{' …' if len(unknown) > 5 else ''}", err=True)
    if as_json:
        click.echo(json.dumps(s, indent=2))
    else:
        _print_summary(s, mode, output)
    if not s["ok"]:  # never silent: on stderr with --json too, and exit 3
        what = (f"the motion ends {m['distance_left']:.1f} units of path short of the end ({m['path_length']:.1f} long; "
                f"end error {m['end_error']:.1f})" if mode == "path" else
                f"the target was not reached (final error {m['final_error']:.1f}, tolerance {m['tolerance']:.1f})")
        click.echo(f"stmcl: error: {what}{'; wrote ' + output + ' anyway' if output else ''}", err=True)
        ctx.exit(3)


def _print_summary(s: dict, mode: str, output) -> None:
    m = s["metrics"]
    line = (f"{mode}: {s['duration']:.2f} s, {s['frames']} frames, {s['edge_count']} edges from hub {s['start_hub']}; "
            f"planning {s['timings']['planning'] * 1000:.1f} ms")
    if mode == "path":
        line += (f"; deviation mean {m['mean_deviation']:.1f} max {m['max_deviation']:.1f}, end error "
                 f"{m['end_error']:.1f}{'' if m['reached_end'] else ' (end not reached)'}")
    elif mode == "target":
        line += f"; {'reached' if m['reached'] else 'NOT reached'} in {m['time']:.2f} s, final error {m['final_error']:.1f}"
        if "final_heading_error_deg" in m:
            line += f", heading error {m['final_heading_error_deg']:.1f}°"
    elif mode == "commands":
        lat = [c["latency"] for c in m["commands"] if c["latency"] is not None]
        line += f"; command latency max {max(lat):.2f} s" if lat else ""
    click.echo(line + (f"; wrote {output}" if output else ""), err=True)
    if mode == "commands":
        for c in m["commands"]:
            click.echo(f"  t={c['time']:>7.2f}  heading {c['heading']}  speed {c['speed']}  latency {c['latency']}  "
                       f"settle {c['settle']}", err=True)
