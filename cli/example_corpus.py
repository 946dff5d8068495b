"""``stmcl example-corpus DIR``: a small deterministic synthetic corpus, for machines without data."""

import json

import click

from stmcl.synthetic import make_example_corpus


@click.command("example-corpus")
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same files.")
@click.option("--json", "as_json", is_flag=True, help="Print the written files as JSON on stdout.")
def command(directory, seed, as_json):
    """Write a synthetic humanoid corpus (walks, turns, stops, runs) as BVH clips into DIRECTORY."""
    try:
        paths = make_example_corpus(directory, seed=seed)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="DIRECTORY") from None
    if as_json:
        click.echo(json.dumps({"directory": directory, "clips": paths}, indent=2))
    else:
        click.echo(f"wrote {len(paths)} clips to {directory}", err=True)
