"""``stmcl bench``: the distance benchmark harness (bench/distance.py) as a subcommand."""

import click


@click.command("bench", context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.pass_context
def command(ctx):
    """Time the OpenCL engine, the numpy engine and the reference (options as bench/distance.py)."""
    from stmcl.bench import main as bench_main

    raise SystemExit(bench_main(ctx.args))
