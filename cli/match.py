"""``stmcl match CORPUS --threshold T -o RUN``: match frames, match sets, distance images."""

import json
import logging
import sys

import click

from stmcl.stages.match import CorpusOptions, EngineOptions, MatchOptions, match_corpus, match_settings

from .fields import field_options
from .options import progress_bar
from .verbosity import format_number, format_timings, is_quiet

log = logging.getLogger("stmcl")


@click.command("match")
@click.argument("corpus", nargs=-1, required=True, type=click.Path())
@field_options(MatchOptions, ["threshold"])
@click.option("-o", "--output", "run", required=True, type=click.Path(), metavar="RUN", help="Run folder to write.")
@field_options(CorpusOptions, ["fps", "position_channels", "skip_mismatched", "up", "units", "scale", "joints",
                               "window_half", "taper", "joint_weights"])
@field_options(EngineOptions, ["engine", "device", "tile", "memory_budget"])
@field_options(MatchOptions, ["min_gap", "minima", "same_contacts", "feet", "images", "matches_format", "seed", "force",
                              "update", "workers", "scheduler", "connect_timeout", "fresh"])
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
@click.pass_context
def command(ctx, corpus, run, as_json, **params):
    """Find match frames of every frame in CORPUS (BVH folders or files) and write the run folder RUN.

    Resumable: finished tiles are kept in RUN/.tiles until the run succeeds; the same command
    after a crash computes only the missing ones. RUN/.lock keeps a second run off RUN (exit 2).
    """
    quiet = is_quiet(ctx)
    # the parameters fall into three groups, each named as its options are: the fields of MatchOptions,
    # CorpusOptions and EngineOptions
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
