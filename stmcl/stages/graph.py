"""Hubs, edges and pruning: the snap-together graph of a match run.

A hub is a chosen match set (later replaced by one common pose). Along each clip, the hub
frames in time order cut the clip into edges: frame f of hub A to the next hub frame g > f
(of hub B) is the directed edge A→B carrying frames f…g. Pieces before a clip's first hub frame
and after its last are not edges. The graph is pruned to one strongly connected component so
that every walk can go on forever: by default the one whose edges carry the most frames; every
component is listed in graph.json, and one dropped with a large share of the frames is warned about.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from .._version import __version__
from ..agreement import VELOCITY_WEIGHT, MotionAgreement
from ..contacts import contact_states, foot_plants
from ..context import RunContext
from ..frames import clip_of_frames
from ..graph_model import Component, GraphEdges
from ..graph_picture import LABELS_UP_TO, draw_graph
from .hubs import GraphError, Hub, HubChooser, build_edges, parse_hubs_file, suggest
from ..lock import stage_lock
from ..matchsets import MatchSets, PairMemo
from ..option_fields import check_fields, option, positive, whole
from ..run import atomic_write_json, atomic_write_text, later_outputs, remove_later_outputs


log = logging.getLogger("stmcl")

DEFAULT_STEP_SECONDS = 0.5  # a walking step, where the feet say nothing (no feet found, too few strikes)


def step_seconds(contacts: np.ndarray | None, clip_starts: np.ndarray, fps: float) -> tuple[float, str]:
    """The corpus's typical step: the median time between successive foot strikes (a foot planted that
    was not the frame before, either foot) within a clip, from per-frame contact states ('L-', 'LR' …);
    and where that number came from. Fewer than 8 strike intervals: DEFAULT_STEP_SECONDS."""
    if contacts is None:
        return DEFAULT_STEP_SECONDS, "default (no foot contacts)"
    intervals: list = []
    bounds = list(clip_starts) + [len(contacts)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        states = contacts[a:b]
        strikes = [f for f in range(1, len(states)) for side, now, was in zip("LR", states[f], states[f - 1])
                   if now == side and was != side]
        intervals.extend(np.diff(sorted(strikes)))
    gaps = np.asarray(intervals, dtype=np.float64)
    gaps = gaps[gaps > 0]
    if len(gaps) < 8:
        return DEFAULT_STEP_SECONDS, f"default (only {len(gaps)} foot-strike intervals)"
    return float(np.median(gaps)) / fps, "median time between foot strikes"


def clip_family(name: str) -> str:
    """A clip name without its take number and its last word (the style, in names such as
    ``dataset-2_walk_active_001`` → ``dataset-2_walk``); names of one or two words lose only trailing digits."""
    words = [w for w in name.split("_") if w]
    while len(words) > 1 and words[-1].isdigit():
        words.pop()
    if len(words) >= 3:
        return "_".join(words[:-1])
    return "_".join(words).rstrip("0123456789-. ") or name


# --- the stage ------------------------------------------------------------------------------

MAX_EDGE_SECONDS = 2.0  # the paper's clips are short: a character is never locked in one clip for long


@dataclass(frozen=True)
class GraphOptions:
    """The choices of ``stmcl graph``, named as its options."""

    min_members: int = option(3, "A hub needs at least this many members.", "integer", metavar="N",
                              show_default=True, check=whole(1))
    max_hubs: int | None = option(None, "Stop after this many hubs.", "integer", metavar="N", check=whole(1))
    hubs_file: str | None = option(None, 'JSON list of poses that become hubs: {"clip": name, "frame": n} or '
                                   '{"clip": name, "time": seconds}.', "file", flag="--hubs", metavar="FILE.json")
    hubs_only: bool = option(False, "Use only the hand-picked hubs.", "flag")
    keep_outliers: bool = option(False, "Keep members farther than the match threshold from their hub's medoid, "
                                 "and those whose motion disagrees.", "flag")
    max_edge_seconds: float = option(MAX_EDGE_SECONDS, "Responsive graphs: an edge longer than this gets extra hubs "
                                     "inside it (at its best-matching frames), or is dropped and reported; 'inf' "
                                     "for no limit.", "number-or-inf", metavar="SECONDS", show_default=True,
                                     check=positive("must be positive (inf: no limit)"))
    component: int | None = option(None, "Keep only strongly connected component N (0: the one whose edges carry "
                                   "the most frames; graph.json's summary.components lists them). Default: every "
                                   "component with at least 5% of the corpus's frames.", "integer", bounds=(0, None), metavar="N",
                                   check=whole(0))
    join_components: bool = option(True, "Give hubs members inside the edges of other strongly connected "
                                   "components, where their match sets reach there, so that the components join.",
                                   "switch", show_default=True)
    force: bool = option(False, "Replace a graph that was already snapped: RUN/clips and RUN/view.html, made from "
                         "the old graph, are removed (run `stmcl snap` again).", "flag")

    def check(self) -> None:
        """GraphError for options no graph can be built with, naming the option (the CLI says the same)."""
        check_fields(self, GraphError)
        if self.hubs_only and not self.hubs_file:
            raise GraphError("--hubs-only needs --hubs FILE.json")


def _clip_frame(ctx: RunContext, frame: int) -> tuple[int, int]:
    """A corpus-wide frame as (clip index, frame in that clip)."""
    starts = ctx.clip_starts  # cached: a graph of a library asks this for every hub member
    c = int(clip_of_frames(starts, frame))
    return c, int(frame - starts[c])


def suggest_hubs(run, count: int) -> list[dict]:
    """The ``count`` best candidate hubs of RUN (most clips covered, then members), nothing written."""
    ctx = RunContext.of(run)
    sets = MatchSets.from_pairs(*ctx.match_frames(), ctx.corpus.clip_starts)
    out = []
    for f in suggest(sets, count, ctx.min_gap):
        c, fr = _clip_frame(ctx, f)
        clips, members = sets.score(f)
        out.append({"clip": ctx.clip_names[c], "clip_index": c, "frame": fr, "time": round(fr / ctx.fps, 4),
                    "members": members, "clips_covered": clips})
    return out


def _contacts(ctx: RunContext):
    """Per-frame contact states (for the report) and foot plants (for hub members to agree on), or None."""
    model = ctx.contact_model
    if model is None:
        return None, None
    plants = foot_plants(ctx.corpus, model) if ctx.manifest.get("same_contacts", True) else None
    return contact_states(ctx.corpus, model), plants  # matches ignoring contacts (--no-same-contacts): hubs too


def _choose(ctx: RunContext, sets: MatchSets, options: GraphOptions, plants,
            progress=None) -> tuple[list[Hub], int, int, float]:
    """Hubs (hand-picked, greedy, then inside long edges, then members that join components), how many hubs
    were added inside long edges and members to join components, and the motion bound of their cuts."""
    by_hand = []
    if options.hubs_file:
        by_hand = parse_hubs_file(options.hubs_file, ctx.clip_names, ctx.clip_frames, ctx.fps, ctx.corpus.clip_starts)
    if options.hubs_only and not by_hand:
        raise GraphError(f"--hubs-only: {options.hubs_file} lists no poses")
    pairs = PairMemo(ctx.alignments, ctx.alignment_square)
    agreement = MotionAgreement(ctx.corpus.cloud_positions(), ctx.corpus.clip_starts, pairs.rotation,
                                VELOCITY_WEIGHT / ctx.window, plants)
    motion_bound = ctx.corpus.median_velocity_change()
    chooser = HubChooser(sets, pairs.distance, ctx.threshold, ctx.min_gap, options.keep_outliers, agreement,
                         motion_bound, pairs)
    hubs = chooser.choose(options.min_members, options.max_hubs, by_hand, options.hubs_only, progress)
    max_frames = _max_frames(ctx, options)
    split = joined = 0
    if hubs and max_frames is not None and not options.hubs_only:
        split = chooser.split_long_edges(max_frames, options.max_hubs)
    if hubs and options.join_components and not options.hubs_only:
        joined = chooser.join_components(max_frames)
    if not hubs:
        best = int(sets.members.sizes().max(initial=0))
        raise GraphError(f"no hub found at threshold {ctx.threshold:.4g} with --min-members {options.min_members} "
                         f"(the largest match set has {best} members): rerun `stmcl match` with a higher threshold, "
                         "or lower --min-members")
    return hubs, split, joined, motion_bound


def _max_frames(ctx: RunContext, options: GraphOptions) -> int | None:
    frames = options.max_edge_seconds * ctx.fps
    if not np.isfinite(frames) or frames > ctx.corpus.frames:  # no edge is that long: unlimited (1e308 s is inf frames)
        return None
    return int(np.floor(frames + 1e-9))


@dataclass
class _Pruned:
    """The graph's strongly connected core: hubs and edges kept, and what went (with why)."""

    hubs: list[Hub]  # every hub chosen
    edges: GraphEdges  # every edge along the clips (ids 0 … n−1), each ``component`` the one it is inside (or −1)
    too_long: np.ndarray  # per edge: over --max-edge-seconds
    keep: set[int]  # ids of the hubs in the core
    components: list[Component] = field(default_factory=list)  # every component with an edge, default first
    chosen: list[int] = field(default_factory=lambda: [0])  # the indices in ``components`` of those kept
    new_id: dict[int, int] = field(init=False)  # hub id → its id in graph.json (the kept hubs in order)
    kept: np.ndarray = field(init=False)  # per edge: inside a kept component (one into another is on no cycle)

    def __post_init__(self):
        self.new_id = {h.id: n for n, h in enumerate(self.kept_hubs)}
        self.kept = np.isin(self.edges.component, self.chosen)

    @property
    def kept_hubs(self) -> list[Hub]:
        return [h for h in self.hubs if h.id in self.keep]

    @property
    def kept_edges(self) -> GraphEdges:
        return self.edges.take(self.kept)

    @property
    def lost_edges(self) -> GraphEdges:
        return self.edges.take(~self.kept)

    @cached_property
    def written_edges(self) -> GraphEdges:
        """The kept edges as graph.json numbers them: ids 0 … n−1 in order, hubs by their graph.json ids."""
        kept = self.kept_edges
        hub = np.full(1 + max((h.id for h in self.hubs), default=-1), -1, dtype=np.int64)
        hub[list(self.new_id)] = list(self.new_id.values())
        return replace(kept, ids=np.arange(len(kept)), source=hub[kept.source], target=hub[kept.target])

    def inside(self, n: int) -> GraphEdges:
        """The edges inside component n, in order."""
        return self.edges.take(self.edges.component == n)


def _prune(ctx: RunContext, sets: MatchSets, hubs: list[Hub], options: GraphOptions) -> _Pruned:
    edges = build_edges(hubs, sets.clip_of, ctx.corpus.clip_starts)
    max_frames = _max_frames(ctx, options)
    too_long = edges.frames > max_frames if max_frames is not None else np.zeros(len(edges), dtype=bool)
    components = edges.take(~too_long).strong_components(len(hubs))
    if not components:
        raise GraphError(f"the graph of {len(hubs)} hubs and {len(edges)} edges has no cycle, so it prunes to nothing:"
                         " use a higher match threshold or fewer --min-members so that hubs recur within clips")
    component = np.full(len(edges), -1, dtype=np.int64)
    for n, c in enumerate(components):
        component[[edges.index_of(i) for i in c.edges]] = n
    edges = replace(edges, component=component)
    if options.component is None:
        chosen = default_components(ctx, edges, components)
    elif options.component < len(components):
        chosen = [options.component]
    else:
        raise GraphError(f"--component {options.component}: the graph has {len(components)} strongly connected "
                         f"components (0 … {len(components) - 1}, most frames first)")
    keep = set().union(*(components[n].hubs for n in chosen))
    return _Pruned(hubs, edges, too_long, keep, components, chosen)


# a component with at least this share of the corpus's frames is kept (without --component), and warned
# about when --component drops it: motion a user has, such as a library's walks beside its gestures
COMPONENT_KEEP_SHARE = 0.05
COMPONENT_VARIETY_SHARE = 0.01  # ... and one with this share that holds clip families no larger kept one holds


def default_components(ctx: RunContext, edges: GraphEdges, components: list[Component]) -> list[int]:
    """The components kept without --component, most frames first: the first; every one with at least
    COMPONENT_KEEP_SHARE of the corpus's frames; and, for variety, every one with at least
    COMPONENT_VARIETY_SHARE that holds a clip family (:func:`clip_family`) no component kept before it holds
    (a library's runs beside its walks). Components never join: a motion stays inside the one it starts in.
    ``edges``: each with the index of its component in ``components`` (−1: none)."""
    chosen: list[int] = []
    families: set[str] = set()
    for n, c in enumerate(components):
        share = c.frames / ctx.corpus.frames
        held = {clip_family(ctx.clip_names[clip]) for clip in edges.clip[edges.component == n].tolist()}
        if n == 0 or share >= COMPONENT_KEEP_SHARE or (share >= COMPONENT_VARIETY_SHARE and held - families):
            chosen.append(n)
            families |= held
    return chosen


def component_summaries(ctx: RunContext, pruned: _Pruned) -> list[dict]:
    """graph.json's ``summary.components``: each strongly connected component (default order), what it
    holds (hubs, edges, frames, its share of the corpus's frames, clip families) and whether it was kept."""
    out = []
    for n, c in enumerate(pruned.components):
        clips = pruned.inside(n).clip.tolist()
        families: dict[str, set[int]] = {}
        for clip in clips:
            families.setdefault(clip_family(ctx.clip_names[clip]), set()).add(clip)
        ranked = sorted(families.items(), key=lambda kv: (-len(kv[1]), kv[0]))
        out.append({"index": n, "kept": n in pruned.chosen, "hubs": len(c.hubs), "edges": len(c.edges),
                    "frames": int(c.frames), "share": round(c.frames / ctx.corpus.frames, 6),
                    "clips": len(set(clips)),
                    "families": [{"family": f, "clips": len(clips)} for f, clips in ranked]})
    return out


def warn_dropped_components(components: list[dict]) -> list[dict]:
    """One warning naming every dropped component with ≥ COMPONENT_KEEP_SHARE of the frames (only --component
    drops one); those components."""
    big = [c for c in components if not c["kept"] and c["share"] >= COMPONENT_KEEP_SHARE]
    if big:
        log.warning(
            "graph: dropped by --component, with %.0f%% of the corpus's frames or more each (no edges join them to the "
            "kept one both ways; without --component they are kept beside it): %s", 100 * COMPONENT_KEEP_SHARE,
            "; ".join(f"{c['index']}: {c['hubs']} hubs, {c['edges']} edges, {100 * c['share']:.1f}% of the frames in "
                      f"{c['clips']} clips ({component_families(c)})" for c in big))
    return big


def component_families(c: dict, most: int = 4) -> str:
    """A component's clip families in short (the CLI line and the warning)."""
    return ", ".join(f["family"] for f in c["families"][:most]) + (" …" if len(c["families"]) > most else "")


def _summary(ctx: RunContext, pruned: _Pruned, split: int, joined: int, contacts, options: GraphOptions) -> dict:
    """graph.json's summary: size, coverage, edge lengths, choices per hub, what was dropped."""
    fps, kept_hubs, kept = ctx.fps, pruned.kept_hubs, pruned.kept_edges
    seconds = kept.frames / fps
    step, step_source = step_seconds(contacts, ctx.corpus.clip_starts, fps)
    loops = kept.source == kept.target
    short_loop = loops & (seconds < step)  # repeats the same moment: not a choice a controller can use
    choices = np.bincount(kept.source[~short_loop], minlength=len(pruned.hubs))[[h.id for h in kept_hubs]]
    outliers = [o for h in pruned.hubs for o in h.outliers]
    longest = [round(f / fps, 4) for f in kept.frames.tolist()]
    k = longest.index(max(longest))  # the first of the longest
    return {"hubs": len(kept_hubs), "edges": len(kept),
            "coverage": round(int(kept.frames.sum()) / ctx.corpus.frames, 6),
            "edge_seconds": {"min": round(float(seconds.min()), 4), "median": round(float(np.median(seconds)), 4),
                             "max": round(float(seconds.max()), 4)},
            "self_loops": int(loops.sum()),
            "step_seconds": round(step, 4), "step_seconds_from": step_source,
            "self_loops_shorter_than_a_step": int(sum(short_loop)),
            "choices_per_hub": {"min": int(choices.min()), "median": float(np.median(choices)),
                                "max": int(choices.max()), "hubs_without_choice": int(np.sum(choices <= 1))},
            "outliers_dropped": 0 if options.keep_outliers else len(outliers),
            "motion_outliers_dropped": 0 if options.keep_outliers else sum(1 for o in outliers if o[2] == "motion"),
            "components": component_summaries(ctx, pruned),
            "hubs_added_for_long_edges": split,
            "members_added_to_join_components": joined,
            "long_edges_dropped": int(pruned.too_long.sum()),
            "longest_edge": {"seconds": longest[k], "clip": int(kept.clip[k]), "start": int(kept.start[k]),
                             "end": int(kept.end[k])}}


def _hub_json(ctx: RunContext, h: Hub, hid, contacts, keep_outliers: bool) -> dict:
    def at(f):
        c, fr = _clip_frame(ctx, int(f))
        return {"clip": c, "clip_name": ctx.clip_names[c], "frame": fr}

    members = [dict(at(f), distance_to_medoid=round(float(d), 6),
                    contacts=str(contacts[f]) if contacts is not None else None)
               for f, d in zip(h.members, h.distance_to_medoid)]
    return {"id": hid, "medoid": at(h.medoid), "seed": at(h.seed), "by_hand": h.by_hand,
            "splits_long_edge": h.splits_long_edge, "joins_components": h.joins_components, "members": members,
            "outliers": [dict(at(f), distance_to_medoid=round(d, 6), reason=why, kept=keep_outliers)
                         for f, d, why in h.outliers]}


def edge_seconds(frames: int, fps: float) -> float:
    """An edge's length as graph.json's ``seconds`` holds it."""
    return round(frames / fps, 6)


def _graph_json(ctx: RunContext, pruned: _Pruned, summary: dict, contacts, options: GraphOptions,
                motion_bound: float, command: str) -> dict:
    new_id, fps, names = pruned.new_id, ctx.fps, ctx.clip_names
    written, lost = pruned.written_edges, pruned.lost_edges
    hub_component = {h: n for n, c in enumerate(pruned.components) for h in c.hubs}
    return {
        "version": __version__,
        "command": command,
        "parameters": {"min_members": options.min_members, "max_hubs": options.max_hubs,
                       "hubs_file": options.hubs_file, "hubs_only": options.hubs_only,
                       "keep_outliers": options.keep_outliers, "component": options.component,
                       "components_kept": pruned.chosen,
                       "threshold": ctx.threshold, "min_gap": ctx.min_gap,
                       "fps": fps, "motion_bound": round(motion_bound, 6),
                       "max_edge_seconds": options.max_edge_seconds if np.isfinite(options.max_edge_seconds)
                       else None},
        "summary": summary,
        "hubs": [dict(_hub_json(ctx, h, new_id[h.id], contacts, options.keep_outliers), component=hub_component[h.id])
                 for h in pruned.kept_hubs],
        # graph.json's edge rows: the model's fields with the clip's name and seconds beside them
        "edges": [{"id": i, "from": a, "to": b, "clip": c, "clip_name": names[c], "start": s, "end": t,
                   "seconds": edge_seconds(t - s, fps), "component": component}
                  for i, a, b, c, s, t, component in zip(*written.as_lists())],
        "pruned": {"hubs": [dict(_hub_json(ctx, h, None, contacts, options.keep_outliers), id=None, original_id=h.id)
                            for h in pruned.hubs if h.id not in pruned.keep],
                   "edges": [{"from_original": a, "to_original": b, "clip": c, "clip_name": names[c], "start": s,
                              "end": t, "reason": "too long" if long else
                              "between components" if a in pruned.keep and b in pruned.keep else "not in the core",
                              "component": component if component >= 0 else None}
                             for _, a, b, c, s, t, component, long in zip(*lost.as_lists(),
                                                                          pruned.too_long[~pruned.kept].tolist())],
                   "frames_lost": int(lost.frames.sum())},
    }


def _draw(ctx: RunContext, pruned: _Pruned, summary: dict) -> None:
    new_id = pruned.new_id
    labels = {}
    for h in pruned.kept_hubs:
        c, fr = _clip_frame(ctx, h.medoid)
        labels[new_id[h.id]] = f"{ctx.clip_names[c]}\nat {fr / ctx.fps:.2f} s"
    draw = [Hub(new_id[h.id], h.seed, h.members, h.medoid, h.distance_to_medoid) for h in pruned.kept_hubs]
    groups = {new_id[h]: n for n in pruned.chosen for h in pruned.components[n].hubs}
    about = {c["index"]: c for c in summary["components"]}
    titles = {n: f"{n}: {about[n]['hubs']} hubs, {about[n]['edges']} edges, {100 * about[n]['share']:.0f}% "
                 f"({component_families(about[n], 2)})" for n in pruned.chosen}
    draw_graph(ctx.file("graph.png"), draw, pruned.written_edges, labels, groups=groups, ring_titles=titles,
               title=f"The motion graph: {summary['hubs']} hubs and {summary['edges']} edges, which cover "
                     f"{summary['coverage']:.0%} of the corpus's frames "
                     + ("(each label: the medoid's clip and time)" if len(draw) <= LABELS_UP_TO else
                        "(a ring per component, which do not join; hubs by id, clips and times in graph.json)"))


def run_graph(run, options: GraphOptions = GraphOptions(), command: str = "", progress=None) -> dict:
    """Read a match run (a folder or a RunContext), choose hubs, build and prune the graph; write graph.json
    and graph.png atomically, together. Returns graph.json's content (its summary also has ``seconds``).
    ``progress(items, length)`` wraps the hub choice's steps (a bar on a library's long runs).

    Edges longer than ``options.max_edge_seconds`` get extra hubs inside them (:meth:`HubChooser.split_long_edges`);
    those that stay too long are dropped (listed among the pruned edges, reason "too long")."""
    t0 = time.perf_counter()
    options.check()
    run_path = run.path if isinstance(run, RunContext) else os.fspath(run)
    with stage_lock(run_path, command or "stmcl graph"):  # no other stage writes RUN meanwhile
        ctx = RunContext.of(run)
        later = later_outputs(ctx.path, "graph")
        if later and not options.force:
            made = ", ".join(map(os.path.basename, later))
            raise GraphError(f"{ctx.path} holds what later stages made of its graph ({made}): a new graph would "
                             "drop them; rerun with --force to replace them (then `stmcl snap` again)")
        sets = MatchSets.from_pairs(*ctx.match_frames(), ctx.corpus.clip_starts)
        contacts, plants = _contacts(ctx)
        hubs, split, joined, motion_bound = _choose(ctx, sets, options, plants, progress)
        pruned = _prune(ctx, sets, hubs, options)
        summary = _summary(ctx, pruned, split, joined, contacts, options)
        warn_dropped_components(summary["components"])
        graph = _graph_json(ctx, pruned, summary, contacts, options, motion_bound, command)
        _draw(ctx, pruned, summary)
        try:  # graph.png and graph.json go together: no picture of a graph that was not written
            atomic_write_json(ctx.file("graph.json"), graph)
        except BaseException:
            os.unlink(ctx.file("graph.png"))
            raise
        remove_later_outputs(ctx.path, "graph")  # --force: the old graph's clips and page do not fit this one
        summary["seconds"] = round(time.perf_counter() - t0, 3)  # reported, not stored: graph.json stays reproducible
    return graph


# --- export for other tools ------------------------------------------------------------------

EXPORT_FORMATS = {".graphml": "graphml", ".json": "node-link"}


def export_format(path) -> str:
    """'graphml' or 'node-link' by the file's ending; GraphError for any other."""
    ending = os.path.splitext(os.fspath(path))[1].lower()
    if ending not in EXPORT_FORMATS:
        raise GraphError(f"--export {path}: write a .graphml or a .json (node-link) file")
    return EXPORT_FORMATS[ending]


def export_tables(graph: dict) -> tuple[list[dict], list[dict]]:
    """graph.json as flat node and edge rows (scalars only): one node per hub, one edge per graph edge."""
    fps = float(graph["parameters"]["fps"])
    nodes = [{"id": h["id"], "clip": h["medoid"]["clip"], "clip_name": h["medoid"].get("clip_name", ""),
              "frame": h["medoid"]["frame"], "time": round(h["medoid"]["frame"] / fps, 6),
              "members": len(h["members"]), "by_hand": bool(h.get("by_hand", False))} for h in graph["hubs"]]
    model = GraphEdges.from_rows(graph["edges"])
    ids, source, target, clip, start, end, _ = model.as_lists()
    names, seconds = model.extra("clip_name", ""), model.extra("seconds")  # a row without seconds: as graph writes it
    edges = [{"id": ids[n], "source": source[n], "target": target[n], "clip": clip[n], "clip_name": names[n],
              "start": start[n], "end": end[n],
              "seconds": edge_seconds(end[n] - start[n], fps) if seconds[n] is None else seconds[n]}
             for n in range(len(ids))]
    return nodes, edges


def _graphml(nodes: list[dict], edges: list[dict]) -> str:
    from xml.sax.saxutils import quoteattr  # it loads urllib.request and http.client: ~0.01 s, for GraphML only

    def kind(v):
        return "boolean" if isinstance(v, bool) else "int" if isinstance(v, int) else \
            "double" if isinstance(v, float) else "string"

    def text(v):
        return ("true" if v else "false") if isinstance(v, bool) else quoteattr(str(v))[1:-1]

    keys = {}
    lines = []
    for where, rows, skip in (("node", nodes, {"id"}), ("edge", edges, {"id", "source", "target"})):
        for name in rows[0] if rows else []:
            if name not in skip:
                keys[(where, name)] = f"{where[0]}_{name}"
                lines.append(f'  <key id="{where[0]}_{name}" for="{where}" attr.name="{name}" '
                             f'attr.type="{kind(rows[0][name])}"/>')
    lines.append('  <graph edgedefault="directed">')
    for n in nodes:
        data = "".join(f'<data key="{keys[("node", k)]}">{text(v)}</data>' for k, v in n.items() if k != "id")
        lines.append(f'    <node id="{n["id"]}">{data}</node>')
    for e in edges:
        data = "".join(f'<data key="{keys[("edge", k)]}">{text(v)}</data>' for k, v in e.items()
                       if k not in ("id", "source", "target"))
        lines.append(f'    <edge id="{e["id"]}" source="{e["source"]}" target="{e["target"]}">{data}</edge>')
    return ("<?xml version='1.0' encoding='utf-8'?>\n"
            '<graphml xmlns="http://graphml.graphdrawing.org/xmlns" '
            'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
            'xsi:schemaLocation="http://graphml.graphdrawing.org/xmlns '
            'http://graphml.graphdrawing.org/xmlns/1.0/graphml.xsd">\n' + "\n".join(lines) + "\n  </graph>\n</graphml>\n")


def export_graph(graph: dict, path) -> str:
    """Write graph.json's hubs and edges for other tools, atomically: GraphML (``networkx.read_graphml(path,
    force_multigraph=True)``) or node-link JSON (``networkx.node_link_graph(data, edges="edges")``), both a
    directed multigraph with one node per hub and one edge per graph edge, attributes as scalars (clip index
    and name, start and end frame, seconds). Returns the format written."""
    fmt = export_format(path)
    nodes, edges = export_tables(graph)
    if fmt == "graphml":
        atomic_write_text(path, _graphml(nodes, edges))
    else:
        links = [dict(e, key=e["id"]) for e in edges]
        atomic_write_text(path, json.dumps({"directed": True, "multigraph": True,
                                            "graph": {"fps": graph["parameters"]["fps"]},
                                            "nodes": nodes, "edges": links}, indent=1) + "\n")
    return fmt


__all__ = ["GraphError", "GraphOptions", "MAX_EDGE_SECONDS", "export_graph",
           "run_graph", "step_seconds", "suggest_hubs"]
