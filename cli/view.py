"""``stmcl view RUN``: one self-contained HTML page that plays and steers the snapped graph."""

import json
import os

import click

from stmcl.stages.view import write_view

from .verbosity import is_quiet


@click.command("view")
@click.argument("run", type=click.Path())
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, metavar="FILE.html",
              help="Write the page to FILE.html (default RUN/view.html).")
@click.option("--motion", "motions", type=click.Path(dir_okay=False), multiple=True, metavar="FILE.bvh",
              help="Also play this BVH file (e.g. from `stmcl synth`), its root path drawn on the floor; repeatable.")
@click.option("--json", "as_json", is_flag=True, help="Print a summary as JSON on stdout.")
@click.pass_context
def command(ctx, run, output, motions, as_json):
    """Write one HTML page (no network, no server) that plays RUN's snapped graph in 3-D: its hubs and
    edges, the distance overview, the clips, BVH motions, and a character steered with the arrow keys."""
    s = write_view(run, output, motions)
    if as_json:
        click.echo(json.dumps(s, indent=2))
    elif not is_quiet(ctx):
        click.echo(f"wrote {s['output']} ({s['bytes'] / 1e6:.1f} MB: {s['hubs']} hubs, {s['edges']} edges, "
                   f"{len(s['motions'])} motions); open it in a browser: file://{os.path.abspath(s['output'])}",
                   err=True)
