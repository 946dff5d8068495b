"""The Python API: the stages of the command line as functions, with its options by the same names.

``stmcl.match(CORPUS, RUN, threshold=...)``, ``stmcl.graph(RUN)``, ``stmcl.snap(RUN)``,
``stmcl.synth(RUN, seconds=10)`` and ``stmcl.view(RUN)`` do what ``stmcl match``, ``graph``, ``snap``,
``synth`` and ``view`` do, write the same files into the run folder and return what the command's
``--json`` prints (or more: the manifest, graph.json). An option ``--foo-bar`` is the keyword ``foo_bar``,
and the options dataclasses (:class:`MatchOptions`, :class:`CorpusOptions`, :class:`EngineOptions`,
:class:`GraphOptions`, :class:`SynthOptions`) hold them with the command line's defaults. Bad input raises
a :class:`StmclError` (the command line's exit code 2); a path's end or a target not reached is
``summary["ok"] is False`` (its exit code 3), as is a failed snap check in ``report["checks"]["ok"]``.

Units: lengths in corpus units (those of the BVH files, e.g. cm), times in seconds (frames where a name
says so), the distance D and the threshold T in squared corpus units; angles are radians in the files
(θ in matches.csv) and degrees where the command line takes degrees (headings of ``target``, steering
commands, ``heading_tolerance``; heading 0 faces +Z, 90 faces +X).

The stage modules live in :mod:`stmcl.stages` (``stmcl.match`` is this function, ``stmcl.stages.match``
its module, which nothing shadows). What is slow to import (pyopencl, matplotlib, scipy, dask) loads only
when a stage needs it.
"""

from __future__ import annotations

import os

from .context import RunContext
from .corpus import Corpus, load_corpus
from .option_fields import options_with
from .stages.graph import GraphError, GraphOptions, run_graph, suggest_hubs as _suggest_hubs
from .stages.match import CorpusOptions, EngineOptions, MatchOptions, match_corpus, match_settings
from .stages.snap import run_snap
from .stages.synth import SynthError, SynthMotion, SynthOptions, synth_motion
from .stages.export import run_export
from .stages.view import write_view
from .synthetic import make_example_corpus

__all__ = ["Corpus", "CorpusOptions", "EngineOptions", "GraphOptions", "MatchOptions", "RunContext", "SynthMotion",
           "SynthOptions", "example_corpus", "export", "graph", "load_corpus", "match", "open_run", "snap",
           "suggest_hubs", "synth", "view"]


def _call(name: str, *args, **kwargs) -> str:
    """A call as the run records it (the manifest's and graph.json's ``command``)."""
    shown = [repr(os.fspath(a) if isinstance(a, os.PathLike) else a) for a in args]
    shown += [f"{k}={v!r}" for k, v in kwargs.items()]
    return f"stmcl.{name}({', '.join(shown)})"


def _path(run):
    return run.path if isinstance(run, RunContext) else run


def example_corpus(directory, seed: int = 0) -> list[str]:
    """``stmcl example-corpus DIR``: write the synthetic example corpus (8 humanoid clips of walks, turns,
    stops and runs, 30 fps, 1,620 frames, lengths in cm) into ``directory`` as BVH files; return their
    paths, sorted. The same seed writes the same files."""
    return make_example_corpus(directory, seed=seed)


def match(corpus, run, threshold=None, *, progress=None, **settings) -> dict:
    """``stmcl match CORPUS... --threshold T -o RUN``: find the match frames of every frame of ``corpus``
    (a BVH folder, searched recursively, or file, or a list of them: one skeleton) and write the run
    folder ``run``; return its manifest (manifest.json's content).

    ``threshold``: an absolute D (squared corpus units) or a quantile of the sampled distances, "q0.01"; None only
    with ``update=True`` (a finished run brought up to date, its own threshold kept: the manifest's ``update``).
    ``settings``: every other option of ``stmcl match`` by name, e.g. ``fps=30`` (frames per second, or
    "native"), ``window_half=5`` (frames), ``joints="Hips,Head"``, ``images="none"``, ``engine="numpy"``,
    ``memory_budget=512`` (MiB), ``force=True``: the fields of :class:`MatchOptions`, :class:`CorpusOptions`
    and :class:`EngineOptions`. ``progress`` wraps an iterable (with its length) to show progress, e.g.
    ``lambda items, length=None: tqdm.tqdm(items, total=length)``: the files as they load, the tiles as
    they arrive.
    """
    options, corpus_settings, engine_settings = match_settings(threshold=threshold, **settings)
    return match_corpus(corpus, run, options, corpus_settings, engine_settings,
                        command=_call("match", corpus, run, threshold=threshold, **settings),
                        progress=progress, load_progress=progress)


def graph(run, options: GraphOptions | None = None, **changes) -> dict:
    """``stmcl graph RUN``: choose hubs, build the graph of clip pieces between them, prune it to one
    strongly connected component; write RUN/graph.json and RUN/graph.png; return graph.json's content
    (``["summary"]``: hubs, edges, coverage as a fraction of the corpus's frames, edge lengths in seconds).

    ``options`` (default :class:`GraphOptions`) and ``changes``, its fields by name: ``min_members``,
    ``max_hubs``, ``hubs_file`` (JSON list of {"clip", "frame"} or {"clip", "time" in seconds}),
    ``hubs_only``, ``keep_outliers``, ``max_edge_seconds`` (seconds; ``math.inf``: no limit), ``component``
    (which strongly connected component to keep, an index into ``["summary"]["components"]``; 0: most frames).
    ``run``: a finished match run's folder, or an :func:`open_run` context (the corpus loaded once).
    """
    options = options_with(GraphOptions, options, changes, GraphError)
    return run_graph(run, options, command=_call("graph", _path(run), options))


def suggest_hubs(run, count: int = 10) -> list[dict]:
    """``stmcl graph RUN --suggest N``: the ``count`` best candidate hubs of a match run (most clips
    covered, then most members), nothing written; each a dict with ``clip`` (name), ``clip_index``,
    ``frame`` (in that clip), ``time`` (seconds into the clip), ``members`` and ``clips_covered``: what a
    ``hubs_file`` for :func:`graph` lists."""
    return _suggest_hubs(run, count)


def snap(run, *, keep_failing_cuts: bool = False, progress=None, jobs: int | None = None) -> dict:
    """``stmcl snap RUN``: common poses at the hubs, every edge displaced to meet them (C0/C1) and its feet
    cleaned; write RUN/clips/<edge id>.bvh and extend graph.json; return the report ``--json`` prints.

    ``report["checks"]``: C0 and C1 at every cut, foot skate on every edge (lengths in corpus units per
    frame), and ``ok`` (false is what ``--strict`` exits 3 on). Edges whose cuts stay over the C1 bound are
    dropped from the graph unless ``keep_failing_cuts``. ``progress`` wraps the edges as they are snapped;
    ``jobs`` processes snap them (default: every CPU this process may use; the files are the same for any).
    """
    return run_snap(run, command=_call("snap", _path(run), keep_failing_cuts=keep_failing_cuts), progress=progress,
                    keep_failing_cuts=keep_failing_cuts, jobs=jobs)


def synth(run, options: SynthOptions | None = None, **changes) -> dict:
    """``stmcl synth RUN``: plan a motion on the snapped graph, write it (``output``: a .bvh or .glb file, if
    given) and return the summary ``--json`` prints (``duration`` in seconds, ``frames``, ``edges``,
    ``metrics``, ``ok``) with the motion itself under ``["motion"]``: a :class:`SynthMotion` (``fps``,
    ``frames``, ``joint_names``, ``values`` [F, C] as the BVH holds them, ``positions`` [F, J, 3] and
    ``rotations`` [F, J, 4] global, quaternions w, x, y, z; corpus units, Y up).

    ``options`` (default :class:`SynthOptions`: a random walk) and ``changes``, its fields by name: ``mode``
    ("walk", "path", "target", "commands"), ``seconds`` (walk length), ``seed``, ``path_file`` (a CSV of x,z
    rows, or the points: an array or sequence [N, 2], corpus units), ``target`` ("x,z[,heading°]" or a tuple
    (x, z) / (x, z, heading°)), ``commands_file``, ``duration`` (seconds), ``start`` (hub), ``tolerance``
    (corpus units), ``heading_tolerance`` (degrees), ``clips``, ``labels``, ``label``, ``beam``, ``output``,
    ``preview`` (PNG/JPEG), ``gif``. A field that does not exist or a value of the wrong type is a
    :class:`SynthError` naming it. ``summary["ok"]`` is false when a path's end or a target was not reached
    (the command's exit code 3); the motion is written and returned all the same.
    """
    summary, motion = synth_motion(run, options_with(SynthOptions, options, changes, SynthError))
    return dict(summary, motion=motion)


def view(run, output=None, motions=()) -> dict:
    """``stmcl view RUN``: write one self-contained HTML page (default RUN/view.html) that plays and steers
    RUN's snapped graph, with the BVH files ``motions`` to play beside it; return the summary ``--json``
    prints (``output``, ``bytes``, ``hubs``, ``edges``, ``frames``, ``motions``)."""
    return write_view(run, output, motions)


def export(run, outputs, clips: str | None = None) -> dict:
    """``stmcl export RUN -o FILE…``: write each of ``outputs`` (a path or a list; the format by the ending:
    .glb, .runtime.json, .graphml, .json) from RUN, which stays as it is; return what each holds."""
    return run_export(run, [outputs] if isinstance(outputs, (str, os.PathLike)) else list(outputs), clips)


def open_run(run) -> RunContext:
    """A finished match run, opened once: its manifest (checked), and on first use its corpus, cloud features
    and contact model, for stages called one after another (``graph(ctx)``, ``snap(ctx)``, ``synth(ctx, …)``
    load the corpus once between them). ``ctx.threshold`` is T in squared corpus units, ``ctx.fps`` frames
    per second; ``ctx.matches()`` and ``ctx.graph()`` read matches.csv and graph.json, checked."""
    return RunContext(run)
