"""The match stage: match frames, match sets and contact states of a corpus, and its distance images.

Match frames are the engine's tile candidates (the definition, per row or 2-D, is in
:mod:`stmcl.engine.minima`; on the OpenCL device only the candidates come back, never a whole
tile, unless every clip pair's image is asked for) whose feet agree (``same_contacts``). The host
handles O(matches) work only, vectorized: the contacts filter, the alignments (on the engine), and
the matches files written a row group at a time (:mod:`stmcl.matches_files`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from .._version import __version__
from ..axes import UNITS_IN_CM, UP_AXES, length_scale
from ..clouds import TAPERS, make_features, make_spec
from ..cluster import open_client
from ..contacts import ContactModel, contact_model, contact_states, find_feet
from ..corpus import Corpus, load_corpus
from ..engine import ENGINES, EngineError, get_engine
from ..engine.base import DEFAULT_MEMORY_BUDGET_MIB, MIN_TILE
from ..engine.minima import MINIMA, Matches, local_minima, matches_from_matrix  # noqa: F401 - the stage's API
from ..errors import RunError
from ..images import BlockImages, MatchMarks, Overview, preload_matplotlib, write_exr, write_preview_png
from ..inputs import file_sha256
from ..lock import RunLock
from ..matches_files import write_matches_files
from ..option_fields import check_types, option
from ..run import RunFolder, atomic_write_json
from ..skeleton import POSITION_MODES
from ..tiles import TILES_DIR, Merger, TileJob, TileStore, compute_tiles, run_key
from .match_update import (ReusedAlignment, clip_digests, cross_cores, given_options, plan_update, read_previous,
                           refuse_differences, reused_matches, threshold_kept, unchanged_run)

if TYPE_CHECKING:
    from .match_update import UpdatePlan

log = logging.getLogger(__name__)
QUANTILES_REPORTED = (0.001, 0.01, 0.05, 0.1, 0.25, 0.5)


class MatchError(RunError):
    """Bad match parameters (threshold, feet, gap)."""


# --- threshold ------------------------------------------------------------------------------

def parse_threshold(text) -> tuple[str, float]:
    """'q0.01' → ('quantile', 0.01); '12.5' → ('absolute', 12.5). Raise MatchError otherwise."""
    raw = str(text).strip()
    if raw[:1] in ("q", "Q"):
        try:
            q = float(raw[1:])
        except ValueError:
            raise MatchError(f"--threshold {raw!r}: a quantile is written q<fraction>, e.g. q0.01") from None
        if not 0.0 < q < 1.0:
            raise MatchError(f"--threshold {raw!r}: the quantile must lie strictly between 0 and 1")
        return "quantile", q
    try:
        value = float(raw)
    except ValueError:
        raise MatchError(f"--threshold {raw!r} is neither a number (D's units: squared length) "
                         "nor a quantile such as q0.01") from None
    if not np.isfinite(value) or value <= 0:
        raise MatchError(f"--threshold {raw!r} must be a positive finite number")
    return "absolute", value


def sample_distances(engine, features, count: int = 200_000, seed: int = 0) -> np.ndarray:
    """D for a seeded random sample of off-diagonal pairs (i ≠ j), computed on the engine."""
    n = features.count
    if n < 2:
        raise MatchError("the corpus needs at least two frames")
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, n, count)
    cols = (rows + rng.integers(1, n, count)) % n  # never equal to rows
    return np.asarray(engine.pairs(features, None, rows, cols)[0], dtype=np.float64)


def resolve_threshold(given, sample: np.ndarray) -> dict:
    kind, value = parse_threshold(given)
    qs = list(QUANTILES_REPORTED) + ([value] if kind == "quantile" else [])
    values = np.quantile(sample, qs)  # one partition for all of them
    quantiles = {f"q{q:g}": float(v) for q, v in zip(QUANTILES_REPORTED, values)}
    resolved = float(values[-1]) if kind == "quantile" else value
    if kind == "quantile" and resolved <= 0:
        raise MatchError(f"--threshold {given}: that quantile of the sampled distances is 0; choose a larger one")
    return {"given": str(given), "value": resolved, "kind": kind, "quantiles": quantiles,
            "sample_pairs": int(len(sample))}


# --- the matches files: stmcl/matches_files.py -------------------------------------------------

MATCHES_FORMATS = ("auto", "both", "parquet")
CSV_AUTO_MAX_ROWS = 10_000_000  # --matches-format auto: matches.csv too up to this many matches (~0.5 GB of text)


# --- the stage ------------------------------------------------------------------------------

IMAGES = ("auto", "all", "overview", "none")
IMAGES_ALL_UP_TO = 20_000  # --images auto: every clip pair's EXR up to this many frames, then the overview only


def resolve_images(images: str, frames: int) -> str:
    if images not in IMAGES:
        raise MatchError(f"--images must be one of {', '.join(IMAGES)}, not {images!r}")
    if images == "auto":
        return "all" if frames <= IMAGES_ALL_UP_TO else "overview"
    return images


@dataclass(frozen=True)
class MatchOptions:
    """What a match run is asked for, one field per option of ``stmcl match`` (same names, same defaults);
    the corpus, its cloud weights and the engine come apart, loaded as the other stages load them."""

    threshold: str | float | None = option(None, "Match threshold: an absolute D (squared corpus units, e.g. cm²) or a "
                                           "quantile of the distances such as q0.01. Needed, except with --update "
                                           "(the run's own D is kept).", "text", short="-t", metavar="D|qQUANTILE")
    min_gap: int | None = option(None, "Inside a frame's own clip, matches lie at least this many frames away "
                                 "(default: the window length 2h+1).", "integer", metavar="FRAMES")
    minima: str = option("row", "row: the seed's per-row local minima; 2d: Kovar's 2-D minima of each clip-pair "
                         "block.", "choice", choices=MINIMA, show_default=True)
    same_contacts: bool = option(True, "Keep only matches whose foot-contact states agree.", "switch",
                                 show_default=True)
    feet: str | None = option(None, "Foot joints, e.g. 'L=LeftFoot,LeftToe;R=RightFoot,RightToe' (default: found by "
                              "name).", "text", metavar="L=JOINT,…;R=JOINT,…")
    images: str = option("auto", "Distance EXRs: all clip pairs (auto: up to 20,000 frames), overview only, none.",
                         "choice", choices=IMAGES, show_default=True)
    matches_format: str = option("auto", "matches.parquet (what graph reads) always; matches.csv too: both, or auto "
                                 f"(up to {CSV_AUTO_MAX_ROWS:,} matches, ~0.5 GB of text).", "choice",
                                 choices=MATCHES_FORMATS, show_default=True)
    seed: int = option(0, "Seed of the pair sample for quantiles.", "integer", bounds=(0, None), metavar="N",
                       show_default=True)
    force: bool = option(False, "Replace a finished run in RUN.", "flag")
    update: bool = option(False, "Bring the finished run in RUN up to date with CORPUS: pairs of unchanged clips (by "
                          "content) are kept, those of added and changed clips computed, removed clips dropped; the "
                          "run's threshold D is kept. Makes a new run when RUN has none; changes nothing when nothing "
                          "changed.", "flag")
    workers: int | None = option(None, "Compute the tiles on a Dask LocalCluster of N worker processes on this machine "
                                 "(needs the cluster extra: pip install 'stmcl[cluster]').", "integer", metavar="N")
    scheduler: str | None = option(None, "Compute the tiles on the running Dask cluster with this scheduler.", "text",
                                   metavar="tcp://HOST:PORT")
    connect_timeout: float = option(10.0, "Seconds to reach --scheduler and for its first worker to appear; then exit "
                                    "2.", "number", metavar="SECONDS", show_default=True)
    fresh: bool = option(False, "Ignore (and delete) the finished tiles an interrupted run left in RUN/.tiles instead "
                         "of reusing them.", "flag")

    @property
    def distributed(self) -> bool:
        return self.workers is not None or bool(self.scheduler)

    def check(self) -> None:
        """MatchError for an option no run can have: checked before the corpus loads."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise MatchError(f"--seed must be a whole number ≥ 0, not {self.seed!r}")
        if self.min_gap is not None and int(self.min_gap) < 1:
            raise MatchError(f"--min-gap must be at least 1, not {int(self.min_gap)}")
        if self.minima not in MINIMA:
            raise MatchError(f"--minima must be one of {', '.join(MINIMA)}, not {self.minima!r}")
        if self.images not in IMAGES:
            raise MatchError(f"--images must be one of {', '.join(IMAGES)}, not {self.images!r}")
        if self.matches_format not in MATCHES_FORMATS:
            raise MatchError(f"--matches-format must be one of {', '.join(MATCHES_FORMATS)}, "
                             f"not {self.matches_format!r}")
        if self.update and self.force:
            raise MatchError("--update keeps what it can of the run in RUN, --force replaces it: give one of them")
        if self.threshold is None:
            if not self.update:
                raise MatchError("--threshold is needed (it may be left out with --update: the run's own is kept)")
        else:
            parse_threshold(self.threshold)


@dataclass(frozen=True)
class CorpusOptions:
    """How ``stmcl match`` reads its corpus and makes the clouds, one field per corpus option (same names,
    same defaults)."""

    fps: str | float = option("30", "Resample every clip to FPS frames per second, or keep the files' rate: 'native'.",
                              "text", metavar="FPS|native", show_default=True)
    position_channels: str = option("replace", "Whether position channels replace OFFSET (most exporters) or add to "
                                    "it.", "choice", choices=POSITION_MODES, show_default=True)
    skip_mismatched: bool = option(False, "Skip files whose skeleton differs, with a warning.", "flag")
    up: str = option("y", "The files' vertical axis: z turns every clip Y-up as it is loaded (the roots' rotations and "
                     "translations; what snap and synth write is Y-up).", "choice", choices=UP_AXES, show_default=True)
    units: str | None = option(None, "The files' length unit, converted to centimetres on load (m: lengths × 100).",
                               "choice", choices=tuple(UNITS_IN_CM))
    scale: float | None = option(None, "Multiply every length (OFFSETs, position channels) by FACTOR on load; not with "
                                 "--units.", "number", bounds=(1e-6, 1e6), metavar="FACTOR")
    joints: str | list[str] | None = option(None, "Comma-separated cloud joints (default: all but End Sites and static "
                                            "helpers above the motion root).", "text", metavar="JOINT[,JOINT…]")
    window_half: int | None = option(None, "Window half-width h in frames; the window is 2h+1 frames (default "
                                     "round(fps/6): h = 5, an 11-frame window, at 30 fps).", "integer",
                                     metavar="FRAMES")
    taper: str = option("none", "Time weights over the window.", "choice", choices=TAPERS, show_default=True)
    joint_weights: str | dict | None = option(None, "JSON file {joint name: weight}; unlisted joints weigh 1.", "file",
                                              metavar="FILE.json")

    def load(self, corpus_paths, progress=None):
        """(corpus, cloud spec) of BVH folders or files; ``progress`` wraps the files as they are read."""
        joints = self.joints
        if isinstance(joints, str):
            joints = [j.strip() for j in joints.split(",") if j.strip()]
        corpus = load_corpus(corpus_paths, fps=self.fps, position_channels=self.position_channels,
                             skip_mismatched=self.skip_mismatched, joints=joints or None, progress=progress,
                             up=self.up, scale=length_scale(self.units, self.scale))
        spec = make_spec(corpus.cloud_joint_names, corpus.fps, window_half=self.window_half, taper=self.taper,
                         joint_weights=self.joint_weights, longest_clip=max(c.frames for c in corpus.clips))
        return corpus, spec


@dataclass(frozen=True)
class EngineOptions:
    """Which engine computes the distances, one field per engine option of ``stmcl match``."""

    engine: str = option("auto", "Distance engine: auto is OpenCL on the first device whose compiler builds the "
                         "kernels (GPUs first; `stmcl devices`), else numpy with a warning; opencl never falls back.",
                         "choice", choices=ENGINES, show_default=True)
    device: str | None = option(None, "OpenCL device: P:D indices (see `stmcl devices`) or a name substring; "
                                "PYOPENCL_CTX is honoured.", "text", metavar="P:D|NAME")
    tile: int | None = option(None, "Tile side in frames (default: from --memory-budget).", "integer",
                              bounds=(MIN_TILE, None), metavar="FRAMES")
    memory_budget: int = option(DEFAULT_MEMORY_BUDGET_MIB, "Memory the engine may use for one tile's buffers, in MiB.",
                                "integer", metavar="MiB", show_default=True)

    def check(self) -> None:
        """EngineError for a tile side no engine can use: checked before the corpus loads."""
        if self.tile is not None and self.tile < MIN_TILE:
            raise EngineError(f"--tile must be at least {MIN_TILE} frames (smaller tiles cost more than they save), "
                              f"not {self.tile}")

    def make(self):
        """The engine (OpenCL imported only here); EngineError for a bad choice."""
        self.check()
        return get_engine(self.engine, device=self.device, host_budget=int(self.memory_budget) << 20, tile=self.tile)

    def settings(self, engine) -> tuple:
        """What workers build their engines from (run_match's ``engine_settings``): the kind ``engine`` is."""
        return engine.name, self.device, int(self.memory_budget) << 20


def match_settings(**settings) -> tuple[MatchOptions, CorpusOptions, EngineOptions]:
    """``stmcl match``'s options by name (its long option names with '_' for '-') sorted into their three
    groups; MatchError naming an option that none of them has, or a value not of its field's type."""
    groups = (MatchOptions, CorpusOptions, EngineOptions)
    names = [{f.name for f in fields(cls)} for cls in groups]
    unknown = sorted(set(settings) - set().union(*names))
    if unknown:
        raise MatchError(f"match() got unknown options {', '.join(unknown)}; it takes "
                         f"{', '.join(sorted(set().union(*names)))}")
    made = tuple(cls(**{k: v for k, v in settings.items() if k in n}) for cls, n in zip(groups, names))
    for options in made:
        check_types(options, MatchError)
    return made  # type: ignore[return-value]  # one of each group, in order


def match_corpus(corpus_paths, run_path, options: MatchOptions, corpus_options: CorpusOptions = CorpusOptions(),
                 engine_options: EngineOptions = EngineOptions(), *, command: str = "", progress=None,
                 load_progress=None) -> dict:
    """``stmcl match`` from BVH paths: load the corpus, make the engine, :func:`run_match`; return the manifest.
    ``load_progress`` wraps the files as they load, ``progress`` the tiles as they arrive."""
    options.check()  # a typo in an option costs no loading
    engine_options.check()
    given, previous = given_options(options, corpus_options, engine_options), None
    if options.update:
        clean_leftovers(run_path)  # finishes an update killed while it moved its outputs in
        previous = read_previous(run_path)
        if previous is None and options.threshold is None:
            raise MatchError(f"{run_path}: no finished run to update, and no --threshold for a new one")
        t = time.perf_counter()
        if unchanged_run(corpus_paths, previous, options, corpus_options, engine_options):
            assert previous is not None  # unchanged_run said so
            log.info("%s is up to date: the same files and options; nothing was rewritten", run_path)
            return dict(previous, update={"up_to_date": True, "checked_seconds": round(time.perf_counter() - t, 3)})
    t = time.perf_counter()
    corpus, spec = corpus_options.load(corpus_paths, load_progress)
    timings = {"load": time.perf_counter() - t}
    engine = engine_options.make()
    return run_match(corpus, spec, engine, run_path, options, command=command, progress=progress, timings=timings,
                     engine_settings=engine_options.settings(engine), release_corpus=True, previous=previous,
                     given_options=given)


@dataclass(frozen=True)
class _Prepared:
    """What the tiles depend on and the outputs report, made once the run lock is held."""

    features: object  # clouds.Features of the whole corpus
    model: ContactModel
    contacts: np.ndarray  # every frame's contact state
    threshold: dict  # resolve_threshold's report: given, value, quantiles
    job: TileJob
    overview: Overview | None  # None with images "none"
    key: str  # which saved tiles fit this run (tiles.run_key)
    key_params: dict  # what the key covers, saved beside the tiles
    digests: list  # per clip, what its distances and matches depend on (match_update.clip_digests)
    plan: UpdatePlan | None = None  # an update's match_update.UpdatePlan; None for a whole run


def run_match(corpus: Corpus, spec, engine, run_path, options: MatchOptions, *, command="", progress=None,
              timings=None, engine_settings=None, release_corpus: bool = False, previous: dict | None = None,
              given_options: dict | None = None) -> dict:
    """The match stage: tiles → matches, images; write RUN atomically; return the manifest.

    Tiles run on ``engine`` in this process (default), on a LocalCluster of ``options.workers``
    processes, or on the Dask cluster at ``options.scheduler`` (:func:`tiles.compute_tiles`); each
    finished tile is kept under ``RUN/.tiles/`` until the run succeeds, so a rerun after a crash
    computes only the missing ones (``options.fresh``: none reused). ``RUN/.lock`` keeps a second run
    off RUN meanwhile. ``command`` is recorded in the lock and the manifest, ``progress`` wraps the
    stream of tile results (a progress bar), ``timings`` (seconds, such as the corpus load) open the
    manifest's. ``engine_settings`` (name, device, host_budget) tells workers how to build their
    engines (default: ``engine``'s kind on the default device). ``release_corpus``: the corpus is this run's
    alone, and its samples go once the features are made (:meth:`Corpus.release_samples`). ``previous``: the
    manifest of the finished run an update (``options.update``) brings up to date (:mod:`.match_update`);
    ``given_options``: the options as given, recorded for the next update's check.
    """
    images, gap = _checked_options(options, spec, corpus.frames)
    cluster = (open_client(options.workers, options.scheduler, options.connect_timeout)
               if options.distributed else None)  # checks the cluster options
    replace = options.force or options.update
    if not replace and os.path.exists(os.path.join(run_path, RunFolder.MANIFEST)):
        clean_leftovers(run_path)  # what a killed run left, even when this one is refused
    RunFolder(run_path, force=replace)  # a finished run without --force: refuse before taking the lock
    existed = os.path.isdir(run_path)
    lock = RunLock(run_path, command).acquire()
    ok, store = False, None
    try:
        with contextlib.ExitStack() as stack:
            folder = RunFolder(run_path, force=replace)  # again, under the lock
            timings = dict(timings or {})
            handle = None
            if cluster is not None:  # first, so an unreachable scheduler fails fast
                t = time.perf_counter()
                handle = stack.enter_context(cluster)
                timings["cluster_start"] = time.perf_counter() - t
            prepared = _prepare(corpus, spec, engine, options, images, gap, engine_settings, timings, previous,
                                run_path)
            if release_corpus:
                corpus.release_samples()
            store = TileStore(run_path, prepared.key, prepared.key_params, fresh=options.fresh)

            def tile_stage(merger) -> dict:
                """Every tile into ``merger``; then the cluster stops, before the outputs are written."""
                if prepared.plan is not None and prepared.plan.reusing:
                    t = time.perf_counter()
                    for rows, cols, d in reused_matches(run_path, prepared.plan, corpus.clip_starts):
                        merger.add_found(rows, cols, d)
                    timings["matches_reused"] = time.perf_counter() - t
                tiles = compute_tiles(engine, prepared.features, prepared.job, store, merger, handle, progress,
                                      timings)
                stack.close()
                return tiles

            manifest = _write_run(folder, corpus, spec, engine, options, prepared, tile_stage, command, timings,
                                  given_options)
        store.remove()  # finished: the tiles are in the outputs now
        ok = True
    except OSError as exc:
        if exc.errno == errno.ENOSPC and store is not None:
            log.error("%s", _space_needed(store, len(prepared.job.cores())))
        raise
    finally:
        lock.release()
        if not ok:
            _remove_if_unused(run_path, remove_folder=not existed)
    return manifest


def _checked_options(options: MatchOptions, spec, frames: int) -> tuple[str, int]:
    """(images, min_gap) resolved; MatchError for a bad option before any work is done or RUN is touched."""
    options.check()
    gap = spec.window if options.min_gap is None else int(options.min_gap)
    if gap > frames:  # a gap past every frame pair means nothing, and overflows the kernels' 32-bit ints
        raise MatchError(f"--min-gap {gap}: more than the corpus's {frames} frames; use at most {frames}")
    return resolve_images(options.images, frames), gap


def _prepare(corpus: Corpus, spec, engine, options: MatchOptions, images: str, gap: int, engine_settings,
             timings: dict, previous: dict | None = None, run_path=None) -> _Prepared:
    """Features, contact model and states, the threshold resolved from a sample (an update's: the run's), the
    TileJob (an update's: the pairs of its changed clips), the Overview and the tiles' key: all a tile's values
    depend on, so the key can tell which saved tiles still fit."""
    t = time.perf_counter()
    features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
    feet = find_feet(corpus.skeleton.names, options.feet)
    model = contact_model(corpus, feet)
    contacts = contact_states(corpus, model)
    digests = clip_digests(corpus, features, contacts)
    timings["features"] = time.perf_counter() - t

    plan, kept = None, False
    t = time.perf_counter()
    if previous is not None:
        refuse_differences(previous, corpus, spec, gap, options, model.describe(corpus.skeleton.names).get("feet"))
        kept = threshold_kept(previous, options.threshold)
        plan = plan_update(previous, corpus, digests, engine, images, kept, run_path)
        if plan.reason is not None:
            log.warning("--update: every pair is computed: %s", plan.reason)
    if kept:
        assert previous is not None  # a threshold is kept only from the run
        resolved = dict(previous["threshold"], kept_from_the_run=True)  # q0.01 would move with every clip added
    else:
        resolved = resolve_threshold(options.threshold, sample_distances(engine, features, seed=options.seed))
    timings["threshold"] = time.perf_counter() - t

    side = engine.fixed_tile or engine.tile_size(features)
    settings = tuple(engine_settings) if engine_settings else (engine.name, None, engine.host_budget)
    overview = Overview(corpus.frames) if images != "none" else None
    cores = tuple(cross_cores(corpus.clip_starts, plan.changed_mask, int(side))) if plan and plan.reusing else None
    job = TileJob(engine=settings, side=int(side), frames=corpus.frames,
                  clip_starts=tuple(int(x) for x in corpus.clip_starts), threshold=float(resolved["value"]),
                  min_gap=gap, minima=options.minima, images=images,
                  overview_factor=overview.factor if overview is not None else 1, core_list=cores)
    key, key_params = run_key(corpus, features, spec, engine.name, str(getattr(engine, "dtype", "")), job)
    return _Prepared(features, model, contacts, resolved, job, overview, key, key_params, digests, plan)


def _write_run(folder, corpus: Corpus, spec, engine, options: MatchOptions, prepared: _Prepared, tile_stage,
               command: str, timings: dict, given_options: dict | None = None) -> dict:
    """Every output into RUN's partial folder, moved into RUN when all are complete (a failure leaves RUN
    as it was); return the manifest. The clip-pair images are opened first: ``tile_stage`` fills them as
    the tiles arrive, so no tile is kept until the end."""
    job, overview = prepared.job, prepared.overview
    partial = folder.begin()
    blocks = None
    try:
        provenance = {"stmcl_version": __version__, "fps": f"{corpus.fps:g}",
                      "window_half": str(spec.window_half), "weights": spec.describe(),
                      "position_channels": corpus.position_channels, "threshold": repr(prepared.threshold["value"]),
                      "units": "squared length units of the corpus"}
        if job.images != "none":
            os.makedirs(os.path.join(partial, "distances"))
        if job.images == "all":
            blocks = BlockImages(os.path.join(partial, "distances"), [c.name for c in corpus.clips],
                                 corpus.clip_starts, provenance)
        if overview is not None:
            preload_matplotlib()  # for the preview, while the tiles run
        keep = None
        if options.same_contacts:  # applied as tiles arrive: the matches of other contacts are never held
            codes = np.unique(prepared.contacts, return_inverse=True)[1].astype(np.uint8)  # 1 byte a frame

            def keep(rows, cols):
                return codes[rows] == codes[cols]
        merger = Merger(job, blocks, overview, keep)
        tiles = tile_stage(merger)

        t = time.perf_counter()
        def alignment(rows, cols):
            return engine.pairs(prepared.features, None, rows, cols)[1:]

        if prepared.plan is not None and prepared.plan.reusing:  # the run's alignments of its kept pairs
            alignment = ReusedAlignment(folder.path, prepared.plan, corpus.clip_starts, alignment)

        with_csv = csv_wanted(options.matches_format, merger.total)
        found = MatchTally(MatchMarks(overview, corpus.frames) if overview is not None else None)
        write_matches_files(partial, corpus, found.counted(merger.sorted_bands()), alignment, prepared.contacts,
                            provenance, with_csv)
        timings["matches"] = time.perf_counter() - t

        t = time.perf_counter()
        image_list = write_images(partial, blocks, overview, corpus, found, prepared.threshold, provenance)
        timings["images"] = time.perf_counter() - t
        t = time.perf_counter()
        checksums = output_checksums(partial, ["matches.parquet", "matches.csv", *(i["file"] for i in image_list)])
        timings["checksums"] = time.perf_counter() - t

        manifest = _manifest(corpus, spec, engine, options, prepared, command, timings, found, tiles, image_list,
                             with_csv, checksums, given_options)
        atomic_write_json(os.path.join(partial, "manifest.json"), manifest)
        folder.commit(["distances", "matches.parquet", "matches.csv", "overview.png", "manifest.json"])
    except BaseException:
        if blocks is not None:
            blocks.close()
        folder.abort()
        raise
    return manifest


def output_checksums(folder, names) -> dict:
    """The SHA-256 of each named file that ``folder`` holds, by name: recorded in the manifest, checked by the
    stages that read them (a matches file or an image changed after the match is refused, not read)."""
    return {name: file_sha256(os.path.join(folder, name)) for name in names
            if os.path.exists(os.path.join(folder, name))}


def csv_wanted(matches_format: str, count: int) -> bool:
    """Whether matches.csv is written beside matches.parquet (``--matches-format``)."""
    return matches_format == "both" or (matches_format == "auto" and count <= CSV_AUTO_MAX_ROWS)


class MatchTally:
    """What the manifest and the preview need of the matches, gathered band by band as they are written: the
    whole sorted list is never held."""

    def __init__(self, marks=None):
        self.marks, self.matches, self.match_sets = marks, 0, 0

    def counted(self, bands):
        """``bands`` (sorted Matches, in row order, each band's rows after the last's) passed on, counted."""
        for band in bands:
            self.matches += len(band)
            self.match_sets += int(np.count_nonzero(np.diff(band.rows)) + 1) if len(band) else 0
            if self.marks is not None:
                self.marks.add(band.rows, band.cols)
            yield band


def write_images(partial, blocks, overview, corpus: Corpus, found: MatchTally, resolved: dict,
                 provenance: dict) -> list:
    """Finish the clip-pair EXRs (written as their tiles arrived), write the overview EXR and its PNG;
    return the manifest's image list."""
    image_list = blocks.finish() if blocks is not None else []
    if overview is not None:
        write_exr(os.path.join(partial, "distances", "overview.exr"), overview.d,
                  dict(provenance, pool_factor=str(overview.factor), pooling="min"))
        image_list.append({"file": "distances/overview.exr", "clip_a": None, "clip_b": None})
        write_preview_png(os.path.join(partial, "overview.png"), overview, corpus.clip_starts, found.marks,
                          title=f"Distances between all {corpus.frames} frames of {len(corpus.clips)} clips (√D); "
                                f"{found.matches} matches under the threshold {resolved['value']:.4g}",
                          clip_names=[c.name for c in corpus.clips])
    return image_list


def _manifest(corpus: Corpus, spec, engine, options: MatchOptions, prepared: _Prepared, command: str,
              timings: dict, found: MatchTally, tiles: dict, image_list: list, with_csv: bool,
              checksums: dict, given_options: dict | None = None) -> dict:
    """manifest.json: what later stages read from the run (run.check_manifest) and what the run did."""
    job = prepared.job
    total = corpus.frames * (corpus.frames + 1) // 2
    update = {} if prepared.plan is None else {"update": prepared.plan.report(job.pairs(), total)}
    return {
        "version": __version__,
        "command": command,
        "clips": [dict({"name": c.name, "path": c.path, "frames": c.frames, "fps": corpus.fps,
                        "sha256": c.sha256, "native_fps": c.native_fps, "digest": digest},
                       **({"end_sites_replaced": c.end_sites_replaced} if c.end_sites_replaced else {}))
                  for c, digest in zip(corpus.clips, prepared.digests)],
        "options": given_options,
        "joints": corpus.cloud_joint_names,
        "fps": corpus.fps,
        "window_half": spec.window_half,
        "weights": spec.describe(),
        "threshold": prepared.threshold,
        "min_gap": job.min_gap,
        "minima": options.minima,
        "same_contacts": options.same_contacts,
        "contacts": prepared.model.describe(corpus.skeleton.names),
        "position_channels": corpus.position_channels,
        "up": corpus.up,
        "scale": corpus.scale,
        "device": engine.device,
        "engine": engine.name,
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "counts": {"clips": len(corpus.clips), "frames": corpus.frames, "pairs": corpus.frames ** 2,
                   "matches": found.matches, "match_sets": found.match_sets,
                   "tiles": len(job.cores()), "images": len(image_list)},
        "tiles": {"side": int(job.side), "count": len(job.cores()), "reused": int(tiles["reused"]),
                  "computed": int(tiles["computed"]), "key": prepared.key,
                  "where": ("scheduler " + options.scheduler if options.scheduler else
                            f"{options.workers} local worker processes" if options.workers is not None
                            else "this process"),
                  "cluster": tiles["cluster"]},
        "images": image_list,
        "outputs": {"matches": "matches.parquet", "matches_csv": "matches.csv" if with_csv else None,
                    "preview": "overview.png" if prepared.overview is not None else None,
                    "sha256": checksums},
        **update,
    }


def _space_needed(store, total: int) -> str:
    """On a full disk: how much the saved tiles take and how much all of them would need."""
    sizes = [e.stat().st_size for e in os.scandir(store.folder) if e.name.endswith(".tile")] \
        if os.path.isdir(store.folder) else []
    if not sizes:
        return f"the disk filled before the first of {total} tiles was saved in {store.folder}"
    need = np.mean(sizes) * total
    return (f"{store.folder} holds {len(sizes)} of {total} tiles ({sum(sizes) / 2**20:.1f} MiB, kept for a resume); "
            f"all {total} need about {need / 2**20:.1f} MiB, and the outputs (matches.csv, images) more: free that "
            "much, or give -o on a larger disk")


def clean_leftovers(run_path) -> list[str]:
    """What killed runs left in a finished run folder that no live process holds: partial folders of dead
    processes, a stale lock, and the tiles of the run that wrote the manifest (killed between the manifest and
    its clean-up). Tiles of other inputs (an interrupted --force run) stay for its resume, and a warning says
    so. Nothing is touched while a live process holds the lock. Returns what was removed."""
    try:
        lock = RunLock(run_path, "stmcl match (cleaning up)").acquire()  # takes over a stale lock, and says so
    except RunError:
        return []  # a live run holds the folder: its files are not leftovers
    try:
        removed = RunFolder(run_path, force=True).remove_dead_partials()
        tiles = os.path.join(run_path, TILES_DIR)
        try:
            with open(os.path.join(run_path, RunFolder.MANIFEST), encoding="utf-8") as fh:
                key = json.load(fh).get("tiles", {}).get("key")
        except (OSError, ValueError, AttributeError):
            key = None
        for name in sorted(os.listdir(tiles)) if os.path.isdir(tiles) else []:
            if name == key:
                shutil.rmtree(os.path.join(tiles, name), ignore_errors=True)
                removed.append(os.path.join(tiles, name))
            else:
                log.warning("%s: tiles of an interrupted run with other inputs or parameters, kept (rerun it with "
                            "--force to resume it, or delete them)", os.path.join(tiles, name))
        if os.path.isdir(tiles) and not os.listdir(tiles):
            os.rmdir(tiles)
        for path in removed:
            log.warning("removed %s, left by a run that was killed", path)
        return removed
    finally:
        lock.release()


def _remove_if_unused(run_path, remove_folder: bool) -> None:
    """A run that failed before its first tile leaves no tile folder, nor a run folder it created, behind."""
    tiles = os.path.join(os.fspath(run_path), TILES_DIR)
    if os.path.isdir(tiles) and not any(n.endswith(".tile") for _, _, fs in os.walk(tiles) for n in fs):
        shutil.rmtree(tiles, ignore_errors=True)
    if remove_folder:
        try:
            os.rmdir(run_path)  # only when empty
        except OSError:
            pass


__all__ = ["CorpusOptions", "EngineOptions", "IMAGES", "MINIMA", "MatchError", "MatchOptions", "Matches",
           "clean_leftovers", "match_corpus", "match_settings", "parse_threshold", "resolve_threshold", "run_match",
           "sample_distances"]
