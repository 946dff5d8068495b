"""``stmcl example-corpus DIR``: a small deterministic synthetic corpus, for machines without data."""

import json
import os

import click

from stmcl.errors import StmclError
from stmcl.synthetic import make_example_corpus, write_example_inputs

from .numbers import integer
from .verbosity import is_quiet


@click.command("example-corpus")
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("--seed", type=integer(min=0), default=0, show_default=True, metavar="N", help="Same seed, same files.")
@click.option("--json", "as_json", is_flag=True, help="Print the written files as JSON on stdout.")
def command(directory, seed, as_json):
    """Write a synthetic humanoid corpus (walks, turns, stops, runs) as BVH clips into DIRECTORY, with a sample
    floor path (path.csv) and steering script (steer.csv) for `stmcl synth --path` and `--commands`."""
    try:
        paths = make_example_corpus(directory, seed=seed)
    except StmclError as exc:
        raise click.BadParameter(str(exc), param_hint="DIRECTORY") from None
    inputs = write_example_inputs(directory)
    if as_json:
        click.echo(json.dumps({"directory": directory, "clips": paths, "synth_inputs": inputs}, indent=2))
    elif not is_quiet():
        click.echo(f"wrote {len(paths)} clips to {directory}, and {os.path.basename(inputs['path'])} and "
                   f"{os.path.basename(inputs['commands'])} for stmcl synth --path and --commands", err=True)
