"""The snapped graph ready for planning: clips, floor frames, displacements, junctions; edge selections."""

from __future__ import annotations

import fnmatch
import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ... import floor
from ...bvh import Skeleton, read_bvh
from ...context import RunContext
from ...corpus import find_motion_root
from ...graph_model import GraphEdges
from ...inputs import file_sha256
from ...run import is_inside
from ...pose import PoseCodec
from ...skeleton import forward_kinematics
from .common import _csv_rows, SynthError


@dataclass
class SnappedGraph:
    """A snapped run ready for planning: clips, floor frames, displacements, junctions."""

    run: str
    fps: float
    skeleton: Skeleton
    position_channels: str
    motion_root: int
    body: np.ndarray  # joints at or below the motion root (those a floor transform moves)
    forward_axis: np.ndarray  # root-local facing axis
    height: float  # skeleton height (corpus units): vertical extent of the body over the clips
    hubs: list[int]
    edges: GraphEdges  # [E] graph.json's edges by id: edge index i of every array here is edges' i
    frames: np.ndarray  # [E] frames per clip (both hub frames included)
    values: list[np.ndarray]  # per edge, channel values [F, C] as in the clip file
    first_frame: np.ndarray  # [E, 3] F(e, first) as (θ, x, z)
    local_xz: list[np.ndarray]  # per edge, root floor positions [F, 2] in the edge's start frame
    local_heading: list[np.ndarray]  # per edge, heading [F] relative to the start frame (unwrapped)
    disp: np.ndarray  # [E, 3] D_e as (θ, x, z)
    out_edges: dict[int, np.ndarray]  # hub → edge indices leaving it
    succ: list[np.ndarray]  # edge index → edge indices leaving its target hub
    succ_M: list[np.ndarray]  # edge index → [k, 3] M(e, e') for succ[e]
    succ_A: list[np.ndarray]  # edge index → [k, 3] A(e, e') (native alignment)
    arrive: np.ndarray  # [E, 3] the target hub's common pose onto the edge's last frame (hub_transforms)
    leave: np.ndarray  # [E, 3] the source hub's common pose onto the edge's first frame
    positions: list[np.ndarray] = field(repr=False, default_factory=list)  # native FK positions per edge
    selection: dict | None = None  # how --clips / --labels chose the edges (None: all of them)
    document: dict = field(repr=False, default_factory=dict)  # graph.json as read

    @cached_property
    def seconds(self) -> np.ndarray:
        """[E] each edge's length in seconds."""
        return (self.frames - 1) / self.fps

    @cached_property
    def speed(self) -> np.ndarray:
        """[E] each edge's floor displacement per second (corpus units / s)."""
        return np.hypot(self.disp[:, 1], self.disp[:, 2]) / np.maximum(self.seconds, 1e-9)

    def moving_start_hub(self) -> int:
        """The first hub of the component whose edges carry the character farthest (graph.json's ``component``
        of each edge; components never join, so steering needs to start in one that moves): the first hub
        where the graph is one component."""
        groups = self.edges.component
        if len(np.unique(groups)) < 2:
            return int(self.hubs[0])
        travel = {int(c): float(np.sum((self.speed * self.seconds)[groups == c])) for c in np.unique(groups)}
        best = max(travel, key=lambda c: (travel[c], -c))
        return int(self.edges.source[groups == best].min())

    def __post_init__(self):
        travel = [float(np.max(np.hypot(*xz.T))) for xz in self.local_xz]
        self.max_travel = max(travel) if travel else 0.0
        moving = self.speed[self.speed > 0.05 * self.height]
        self.typical_speed = float(np.median(moving)) if len(moving) else float(np.median(self.speed) + 1e-9)
        self.max_speed = float(self.speed.max()) if len(self.speed) else 0.0


def _not_snapped(run, why):
    return SynthError(f"{run}: not snapped ({why}); run `stmcl snap {run}` first")


def clips_by_pattern(clip_names: list[str], globs: str) -> set[str]:
    """Names of the clips matching one of the comma-separated shell patterns ``globs`` (``--clips``)."""
    patterns = [g.strip() for g in globs.split(",") if g.strip()]
    if not patterns:
        raise SynthError(f"--clips {globs!r}: give one or more patterns, e.g. '*walk*,*run*'")
    return {c for c in clip_names if any(fnmatch.fnmatchcase(c, g) for g in patterns)}


def read_labels_csv(path) -> dict[str, str]:
    """clip → label from a CSV of (clip, label) rows, header ``clip,label`` optional; clip names as in the
    run's manifest (``stmcl match``'s names: the file name without .bvh). A clip listed twice with
    different labels is an error."""
    rows = _csv_rows(path, "--labels")
    out: dict[str, str] = {}
    for n, row in enumerate(rows, 1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if n == 1 and [c.lower() for c in cells] == ["clip", "label"]:
            continue
        if len(cells) != 2 or not all(cells):
            raise SynthError(f"--labels {path}, line {n}: expected two values, clip,label (found {','.join(cells)!r})")
        clip, label = cells
        if out.get(clip, label) != label:
            raise SynthError(f"--labels {path}, line {n}: clip {clip!r} is labelled both {out[clip]!r} and {label!r}")
        out[clip] = label
    if not out:
        raise SynthError(f"--labels {path}: no clip,label rows")
    return out


def clips_by_label(clip_names: list[str], labels_file, wanted: str | None) -> tuple[set[str], dict]:
    """Names of the run's clips that ``labels_file`` gives one of the comma-separated labels ``wanted``
    (every labelled clip without ``wanted``), and a report: labels, clips kept, names the run lacks."""
    labels = read_labels_csv(labels_file)
    want = None if wanted is None else {w.strip() for w in wanted.split(",") if w.strip()}
    if want is not None:
        if not want:
            raise SynthError(f"--label {wanted!r}: give one or more labels")
        missing = sorted(want - set(labels.values()))
        if missing:
            raise SynthError(f"--label {', '.join(missing)}: no clip in {labels_file} has that label; its labels "
                             f"are {', '.join(sorted(set(labels.values())))}")
    names = set(clip_names)
    unknown = sorted(c for c in labels if c not in names)
    chosen = {c for c, lab in labels.items() if c in names and (want is None or lab in want)}
    if not chosen:
        raise SynthError(f"--labels {labels_file}: none of its clips{' with label ' + wanted if wanted else ''} is "
                         f"in this run (its clips are named like {sorted(names)[0]!r})")
    return chosen, {"file": os.fspath(labels_file), "labels": sorted(want or set(labels.values())),
                    "clips": len(chosen), "unknown_clips": unknown}


def restrict_edges(edges: GraphEdges, clip_names: list[str], chosen: set[str], what: str, where: str) -> GraphEdges:
    """The edges from the clips named in ``chosen`` (selected by ``what``, for messages), pruned again to
    their largest strongly connected part (hubs stay shared)."""
    picked = edges.take(np.array([clip_names[c] in chosen for c in edges.clip.tolist()], dtype=bool))
    if not len(picked):
        raise SynthError(f"{what}: no edge of {where} comes from those clips")
    kept = picked.strong_core()
    if not len(kept):
        raise SynthError(f"{what}: the {len(picked)} edges from those clips form no cycle in {where}, so "
                         "a motion on them would get stuck; add clips")
    return kept


def _select_edges(ctx: RunContext, edges: GraphEdges, clips, labels, label,
                  gfile: str) -> tuple[GraphEdges, dict | None]:
    """The edges of the clips ``clips`` (name patterns) or ``labels`` pick, pruned to their core; and how."""
    if clips is not None and labels is not None:
        raise SynthError("give --clips or --labels, not both")
    if label is not None and labels is None:
        raise SynthError("--label goes with --labels FILE.csv")
    names = ctx.clip_names
    if clips is not None:
        chosen = clips_by_pattern(names, clips)
        return restrict_edges(edges, names, chosen, f"--clips {clips}", gfile), {"clips": clips,
                                                                                 "clips_matched": len(chosen)}
    if labels is not None:
        chosen, selection = clips_by_label(names, labels, label)
        return restrict_edges(edges, names, chosen, f"--labels {labels}", gfile), selection
    return edges, None


def _read_clips(ctx: RunContext, edges: GraphEdges, files: dict):
    """The snapped clip of every edge, checked against its edge: skeleton, channel values, FK positions
    and rotations per edge."""
    skeleton, values, positions, rots = None, [], [], []
    for eid, start, end in zip(edges.ids.tolist(), edges.start.tolist(), edges.end.tolist()):
        if eid not in files:
            raise _not_snapped(ctx.path, f"edge {eid} has no clip in graph.json's 'snap'")
        path = ctx.file(files[eid]["file"])
        if not is_inside(path, ctx.file("clips")):  # graph.json must not make synth read /etc/passwd
            raise SynthError(f"{ctx.file('graph.json')}: the snapped clip of edge {eid} is {files[eid]['file']!r}, "
                             f"outside {ctx.file('clips')}; rerun `stmcl snap {ctx.path}`")
        if not os.path.isfile(path):
            raise _not_snapped(ctx.path, f"clip file {path} of edge {eid} is missing")
        sha = files[eid].get("sha256")  # runs snapped before it was recorded have none
        if sha is not None and file_sha256(path) != sha:
            raise SynthError(f"{path}: not the clip snap wrote for edge {eid} (its SHA-256 differs from graph.json's); "
                             f"rerun `stmcl snap {ctx.path}`")
        m = read_bvh(path)
        want = end - start + 1
        if m.frames != want:
            raise SynthError(f"{path}: {m.frames} frames, but edge {eid} spans frames {start}..{end} "
                             f"({want}); rerun `stmcl snap {ctx.path}`")
        if abs(m.frame_time * ctx.fps - 1) > 1e-3:
            raise SynthError(f"{path}: frame time {m.frame_time:g} s, but the run is at {ctx.fps:g} fps")
        if skeleton is None:
            skeleton = m.skeleton
        elif m.skeleton.topology() != skeleton.topology():
            raise SynthError(f"{path}: skeleton differs from the other snapped clips")
        values.append(m.values)
        p, r = forward_kinematics(m.skeleton, m.values, ctx.position_channels)
        positions.append(p)
        rots.append(r)
    return skeleton, values, positions, rots


def _facing_axis(positions, rots, root: int) -> np.ndarray:
    """The root-local axis whose floor projection best follows the root's velocity over all clips."""
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    score = np.zeros(6)
    for p, r in zip(positions, rots):
        v = np.diff(p[:, root, :], axis=0)[:, [0, 2]]
        f = np.einsum("fab,kb->fka", r[:-1, root], axes)[..., [0, 2]]  # [F-1, 6, 2]
        n = np.linalg.norm(f, axis=-1)
        score += np.sum(np.einsum("fka,fa->fk", f, v) / np.maximum(n, 1e-9), axis=0)
    return axes[int(np.argmax(score))]


def root_floor_track(positions, rotations, root: int, forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The root's floor positions [F, 2] (x, z) and heading [F] (radians, unwrapped: the facing axis
    ``forward`` of the root's rotation, projected on the floor) over a clip's FK positions and rotations."""
    f = rotations[:, root] @ forward
    return positions[:, root][:, [0, 2]], np.unwrap(np.arctan2(f[:, 0], f[:, 2]))


def _floor_frames(positions, rots, root: int, forward: np.ndarray):
    """Per edge its first and last floor frame (θ, x, z), its root track and heading in its first frame's
    coordinates, and its displacement D_e (first frame → last frame)."""
    E = len(positions)
    first, last = np.zeros((E, 3)), np.zeros((E, 3))
    local_xz, local_heading = [], []
    for n, (p, r) in enumerate(zip(positions, rots)):
        xz, psi = root_floor_track(p, r, root, forward)
        first[n] = psi[0], xz[0, 0], xz[0, 1]
        last[n] = psi[-1], xz[-1, 0], xz[-1, 1]
        inv = floor.invert(tuple(first[n]))
        local_xz.append(floor.apply_xz(tuple(np.array([v]) for v in inv), xz[None])[0])
        local_heading.append(psi - psi[0])
    inv_first = np.stack(floor.invert(tuple(first.T)), -1)
    disp = np.stack(floor.compose(tuple(inv_first.T), tuple(last.T)), -1)
    return first, inv_first, local_xz, local_heading, disp


def hub_transforms(positions, body, out_edges: dict, src: np.ndarray, dst: np.ndarray):
    """Per edge, where its ends put its hubs' common poses: ``arrive`` [E, 3] carries the common pose of
    its target hub (as the hub's first out-edge starts) onto the edge's last frame, ``leave`` [E, 3] that of
    its source hub onto its first frame (body joints, least squares). Snapped edges start and end exactly at
    their hubs' common poses, so A(e, e') = arrive[e] · leave[e']⁻¹ (see junction_alignment): one alignment per
    edge instead of one per junction (in × out per hub), the same for synth and the page."""
    w = np.full(len(body), 1.0 / len(body))
    common = {h: positions[int(k[0])][0, body] for h, k in out_edges.items()}
    E = len(positions)
    last = np.stack([positions[n][-1, body] for n in range(E)]) if E else np.zeros((0, len(body), 3))
    first = np.stack([positions[n][0, body] for n in range(E)]) if E else np.zeros((0, len(body), 3))
    arrive = np.stack(floor.align(last, np.stack([common[int(h)] for h in dst]), w)[1:], -1)
    leave = np.stack(floor.align(first, np.stack([common[int(h)] for h in src]), w)[1:], -1)
    return arrive, leave


def junction_alignment(arrive: np.ndarray, leave: np.ndarray) -> tuple:
    """A(e, e'), the rigid alignment of the next edges' first poses onto this edge's last (native
    coordinates), from this edge's ``arrive`` [3] and the next edges' ``leave`` [k, 3]."""
    return floor.compose(tuple(np.broadcast_to(v, len(leave)) for v in arrive), floor.invert(tuple(leave.T)))


def _junctions(positions, body, first, inv_first, out_edges: dict, src: np.ndarray, dst: np.ndarray):
    """Per edge the edges that may follow it, with A (the rigid alignment of the next edge's first pose onto
    this edge's last, native coordinates) and M (the next edge's start frame in this edge's start frame)."""
    arrive, leave = hub_transforms(positions, body, out_edges, src, dst)
    succ, succ_M, succ_A = [], [], []
    for n in range(len(positions)):
        nxt = out_edges[int(dst[n])]
        A = junction_alignment(arrive[n], leave[nxt])
        M = floor.compose(tuple(np.broadcast_to(v, len(nxt)) for v in inv_first[n]),
                          floor.compose(A, tuple(first[nxt].T)))
        succ.append(nxt)
        succ_A.append(np.stack(A, -1))
        succ_M.append(np.stack(M, -1))
    return succ, succ_M, succ_A, arrive, leave


def load_graph(run, clips: str | None = None, labels=None, label: str | None = None) -> SnappedGraph:
    """Read RUN/manifest.json, RUN/graph.json and the snapped clips RUN/clips/<id>.bvh (RUN: a folder or a
    RunContext). ``clips`` (comma-separated shell patterns of clip names) or ``labels`` (a clip,label CSV,
    with ``label``: the labels to keep) keeps only the edges from those clips (see restrict_edges); the
    graph's ``selection`` says how."""
    ctx = RunContext.of(run)
    gfile = ctx.file("graph.json")
    # hubs and edges consistent with each other and the corpus (an edge from hub 999 is an error)
    graph = ctx.graph(needs=f"stmcl graph {ctx.path} && stmcl snap")
    snap = graph.get("snap")  # graph.schema.json: when there, an object with a list of {id, file}
    if snap is None:
        raise _not_snapped(ctx.path, "graph.json has no 'snap' section")
    edges = GraphEdges.from_rows(graph["edges"])
    files = {s["id"]: s for s in snap["edges"]}
    if not len(edges):
        raise SynthError(f"{gfile}: the graph has no edges")
    edges, selection = _select_edges(ctx, edges, clips, labels, label, gfile)
    edges = edges.take(np.argsort(edges.ids, kind="stable"))  # by id
    skeleton, values, positions, rots = _read_clips(ctx, edges, files)
    root = snap.get("motion_root")
    if isinstance(root, bool) or not isinstance(root, int):
        root = find_motion_root(skeleton, positions)
    elif not 0 <= root < len(skeleton.joints):
        raise SynthError(f"{gfile}: snap's motion_root {root} is not a joint of the snapped clips' "
                         f"{len(skeleton.joints)}; rerun `stmcl snap {ctx.path}`")
    mode = ctx.position_channels
    body = np.array(sorted(PoseCodec(skeleton, root, mode).body_joints()), dtype=np.int64)
    height = max(float(np.median([np.ptp(p[:, body, 1], axis=1).max() for p in positions])), 1e-9)
    forward = _facing_axis(positions, rots, root)
    first, inv_first, local_xz, local_heading, disp = _floor_frames(positions, rots, root, forward)
    hubs = sorted(set(edges.source.tolist()) | set(edges.target.tolist()))
    leaving = edges.out_edges()
    for h in hubs:
        if h not in leaving:
            raise SynthError(f"{gfile}: hub {h} has no edge leaving it; the graph is not strongly connected")
    out_edges = {h: leaving[h] for h in hubs}
    succ, succ_M, succ_A, arrive, leave = _junctions(positions, body, first, inv_first, out_edges, edges.source,
                                                     edges.target)
    g = SnappedGraph(ctx.path, ctx.fps, skeleton, mode, int(root), body, forward, height, hubs, edges,
                     np.array([len(v) for v in values]), values, first, local_xz, local_heading, disp, out_edges,
                     succ, succ_M, succ_A, arrive, leave, positions, selection, graph)
    return g
