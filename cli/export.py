"""``stmcl export RUN -o FILE…``: the graph for engines and other tools; RUN is only read."""

import json

import click

from stmcl.stages.export import run_export

from .options import progress_bar
from .verbosity import is_quiet


@click.command("export")
@click.argument("run", type=click.Path())
@click.option("-o", "--output", "outputs", type=click.Path(dir_okay=False), multiple=True, required=True,
              metavar="FILE", help="Write FILE, its format by its ending (repeatable): .glb (glTF 2.0 binary: the "
                                   "snapped clips, one animation per edge), .runtime.json (with .runtime.bin beside "
                                   "it: the runtime graph a game loop plays), .graphml or .json (node-link: hubs and "
                                   "edges, for networkx).")
@click.option("--clips", default=None, metavar="GLOB[,GLOB]",
              help=".glb and .runtime.json: only the edges from clips matching these patterns (pruned again to a "
                   "strongly connected core, as synth's --clips).")
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON on stdout.")
@click.pass_context
def command(ctx, run, outputs, clips, as_json):
    """Export the graph of RUN (after `stmcl graph`; .glb and .runtime.json after `stmcl snap`) without
    changing RUN: what snap dropped is not exported."""
    with progress_bar(None, "animations", is_quiet(ctx)) as wrap:
        s = run_export(run, list(outputs), clips, progress=wrap)
    if as_json:
        click.echo(json.dumps(s, indent=2))
    elif not is_quiet(ctx):
        for o in s["outputs"]:
            click.echo(f"wrote {o['file']}: {_what(o)}", err=True)


def _what(o: dict) -> str:
    if o["format"] == "glb":
        return f"glTF 2.0 binary, {o['animations']} animations (one per edge) on {o['joints']} joints, " \
               f"{o['bytes'] / 1e6:.1f} MB"
    if o["format"] == "runtime":
        return f"runtime graph, {o['edges']} edges and {o['junctions']} junctions; poses in {o['binary']} " \
               f"({o['bytes'] / 1e6:.1f} MB)"
    return f"{o['format']}, {o['hubs']} hubs and {o['edges']} edges"

