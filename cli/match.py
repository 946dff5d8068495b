"""``stmcl match CORPUS --threshold T -o RUN``: match frames, match sets, distance images."""

import json
import logging
import sys

import click

from stmcl.stages.match import CSV_AUTO_MAX_ROWS, IMAGES, MATCHES_FORMATS, MINIMA, match_corpus, match_settings

from .numbers import integer, number
from .options import corpus_options, engine_options, progress_bar
from .verbosity import format_number, format_timings, is_quiet

log = logging.getLogger("stmcl")


@click.command("match")
@click.argument("corpus", nargs=-1, required=True, type=click.Path())
@click.option("--threshold", "-t", default=None, metavar="D|qQUANTILE",
              help="Match threshold: an absolute D (squared corpus units, e.g. cm²) or a quantile of the "
                   "distances such as q0.01. Needed, except with --update (the run's own D is kept).")
@click.option("-o", "--output", "run", required=True, type=click.Path(), metavar="RUN", help="Run folder to write.")
@corpus_options
@engine_options
@click.option("--min-gap", type=integer(), default=None, metavar="FRAMES",
              help="Inside a frame's own clip, matches lie at least this many frames away (default: the window "
                   "length 2h+1).")
@click.option("--minima", type=click.Choice(MINIMA), default="row", show_default=True,
              help="row: the seed's per-row local minima; 2d: Kovar's 2-D minima of each clip-pair block.")
@click.option("--same-contacts/--no-same-contacts", default=True, show_default=True,
              help="Keep only matches whose foot-contact states agree.")
@click.option("--feet", default=None, metavar="L=JOINT,…;R=JOINT,…",
              help="Foot joints, e.g. 'L=LeftFoot,LeftToe;R=RightFoot,RightToe' (default: found by name).")
@click.option("--images", type=click.Choice(IMAGES), default="auto",
              show_default=True, help="Distance EXRs: all clip pairs (auto: up to 20,000 frames), overview only, none.")
@click.option("--matches-format", type=click.Choice(MATCHES_FORMATS), default="auto", show_default=True,
              help="matches.parquet (what graph reads) always; matches.csv too: both, or auto (up to "
                   f"{CSV_AUTO_MAX_ROWS:,} matches, ~0.5 GB of text).")
@click.option("--seed", type=integer(min=0), default=0, show_default=True, metavar="N",
              help="Seed of the pair sample for quantiles.")
@click.option("--force", is_flag=True, help="Replace a finished run in RUN.")
@click.option("--update", is_flag=True,
              help="Bring the finished run in RUN up to date with CORPUS: pairs of unchanged clips (by content) are "
                   "kept, those of added and changed clips computed, removed clips dropped; the run's threshold D is "
                   "kept. Makes a new run when RUN has none; changes nothing when nothing changed.")
@click.option("--workers", type=integer(), default=None, metavar="N",
              help="Compute the tiles on a Dask LocalCluster of N worker processes on this machine "
                   "(needs the cluster extra: pip install 'stmcl[cluster]').")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Compute the tiles on the running Dask cluster with this scheduler.")
@click.option("--connect-timeout", type=number(), default=10.0, show_default=True, metavar="SECONDS",
              help="Seconds to reach --scheduler and for its first worker to appear; then exit 2.")
@click.option("--fresh", is_flag=True, help="Ignore (and delete) the finished tiles an interrupted run left "
                                            "in RUN/.tiles instead of reusing them.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
@click.pass_context
def command(ctx, corpus, run, as_json, **params):
    """Find match frames of every frame in CORPUS (BVH folders or files) and write the run folder RUN.

    Resumable: finished tiles are kept in RUN/.tiles until the run succeeds; the same command
    after a crash computes only the missing ones. RUN/.lock keeps a second run off RUN (exit 2).
    """
    quiet = is_quiet(ctx)
    # the parameters fall into three groups, each named as its options are: the match options, the corpus
    # options and the engine options (--engine's is engine_name here)
    params["engine"] = params.pop("engine_name")
    options, corpus_settings, engine_settings = match_settings(**params)
    with progress_bar(None, "loading clips", quiet) as loading, progress_bar(None, "distance tiles", quiet) as wrap:
        manifest = match_corpus(corpus, run, options, corpus_settings, engine_settings,
                                command=" ".join(["stmcl"] + sys.argv[1:]), progress=wrap, load_progress=loading)
    th = manifest["threshold"]
    update = manifest.get("update")
    summary = {"run": run, "threshold": th["value"], "threshold_given": th["given"], "quantiles": th["quantiles"],
               "counts": manifest["counts"], "tiles": manifest["tiles"], "timings": manifest["timings"],
               "device": manifest["device"],
               "paths": {"manifest": f"{run}/manifest.json", "matches": f"{run}/matches.parquet",
                         "matches_csv": f"{run}/matches.csv" if manifest["outputs"]["matches_csv"] else None,
                         "preview": f"{run}/overview.png" if manifest["outputs"]["preview"] else None}}
    if params["update"]:
        summary["update"] = update or {"up_to_date": False, "new_run": True}
    _log_details(manifest)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    elif not quiet:
        if update and update.get("up_to_date"):
            click.echo(f"{run} is up to date: the same {manifest['counts']['clips']} files (SHA-256) and options; "
                       "nothing rewritten", err=True)
            return
        _print_summary(manifest, run)
        if update:
            _print_update(update)


def _print_summary(manifest: dict, run) -> None:
    th, c, tl = manifest["threshold"], manifest["counts"], manifest["tiles"]
    qs = ", ".join(f"{k} {v:.4g}" for k, v in th["quantiles"].items())
    click.echo(f"threshold {th['given']} = {th['value']:.6g} squared corpus units (distance quantiles: {qs})",
               err=True)
    click.echo(f"{c['frames']} frames in {c['clips']} clips: {c['matches']} matches, {c['match_sets']} frames "
               f"with matches; {c['images']} images; wrote {run}", err=True)
    if tl["reused"]:
        click.echo(f"tiles: {tl['reused']} of {tl['count']} reused from an interrupted run, "
                   f"{tl['computed']} computed", err=True)


def _print_update(update: dict) -> None:
    names = lambda key: f"{len(update[key])} {key}" + (f" ({', '.join(update[key][:3])}"
                                                      f"{', …' if len(update[key]) > 3 else ''})" if update[key] else "")
    total = update["pairs_computed"] + update["pairs_reused"]
    click.echo(f"update: {names('added')}, {names('changed')}, {names('removed')}; {update['reused_clips']} clips "
               f"kept their pairs: {update['pairs_computed']:,} of {total:,} frame pairs computed", err=True)
    if update["moved"]:
        click.echo(f"update: {names('moved')} recomputed too: same files, but their window features or foot-contact "
                   "states moved with the corpus (its contact floor and limits are the whole corpus's)", err=True)
    if update["all_computed_because"]:
        click.echo(f"update: every pair was computed: {update['all_computed_because']}", err=True)


def _log_details(manifest: dict) -> None:
    """-v: where and how the work was done."""
    tl = manifest["tiles"]
    log.info("device: %s; tiles of %d frames: %d (%s)", manifest["device"], tl["side"], tl["count"], tl["where"])
    log.info("%s fps, window half-width %d frames; %d frame pairs", format_number(manifest["fps"]),
             manifest["window_half"], manifest["counts"]["pairs"])
    log.info("timings: %s", format_timings(manifest["timings"]))
