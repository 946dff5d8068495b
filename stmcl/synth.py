"""Motions planned on the snapped graph: random walks, path following, target reaching, steering.

A motion is a walk e1, e2, … in the snapped graph (``stmcl snap``): the snapped clip of e1, then
the clip of e2 rigidly aligned (rotation about y, floor translation) so that its first frame lands
on the previous clip's last frame, that shared frame written once, and so on.

Floor frames. A pose's *floor frame* is the floor transform T(ψ, x, z) (stmcl.pose's convention)
whose origin is the motion root's floor position and whose heading ψ is the root's facing
direction, ψ = atan2(f_x, f_z) (0 = facing +Z, 90° = facing +X). The facing axis f is the root-local
axis (±x, ±y, ±z) whose floor projection best follows the root's velocity over the snapped clips.
Floor frames are equivariant (frame(T·pose) = T·frame(pose)), so one number triple per clip end
describes where an edge takes the character: planning works on

    D_e      = F(e, first)⁻¹ · F(e, last)               edge displacement in its start frame
    M(e, e') = F(e, first)⁻¹ · A(e, e') · F(e', first)  start frame of e' in e's start frame

(A: the junction's alignment, the same one synthesis applies; M = D_e exactly when the two clips
share the hub pose, as snapped clips do) and on each edge's root trajectory in its start frame.
Planning never touches poses; only :func:`synthesize` does.

Headings are degrees in that convention everywhere in the CLI; lengths are corpus units.
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .bvh import Motion, Skeleton, read_bvh, write_bvh
from .errors import RunError
from .pose import PoseCodec, apply_floor_transform, compose_floor, invert_floor
from .skeleton import forward_kinematics

MODES = ("walk", "path", "target", "commands")


class SynthError(RunError):
    """Bad synth input: a run that is not snapped, a malformed CSV, an impossible option."""


# --- floor transforms on arrays --------------------------------------------------------------

def _apply(T, xz):
    """T (θ, x0, z0), each [...] , applied to floor points xz [..., S, 2] (T broadcast over S)."""
    th, x0, z0 = (np.asarray(v, dtype=np.float64) for v in T)
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    x, z = xz[..., 0], xz[..., 1]
    return np.stack([c * x + s * z + x0[..., None], -s * x + c * z + z0[..., None]], -1)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _ident(n=None):
    if n is None:
        return 0.0, 0.0, 0.0
    z = np.zeros(n)
    return z, z.copy(), z.copy()


# --- the snapped graph ---------------------------------------------------------------------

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
    edge_ids: list[int]  # graph.json edge id of edge index i
    src: np.ndarray  # [E] hub ids
    dst: np.ndarray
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
    positions: list[np.ndarray] = field(repr=False, default_factory=list)  # native FK positions per edge

    @property
    def seconds(self) -> np.ndarray:
        return (self.frames - 1) / self.fps

    @property
    def speed(self) -> np.ndarray:
        return np.hypot(self.disp[:, 1], self.disp[:, 2]) / np.maximum(self.seconds, 1e-9)

    def index_of(self, edge_id: int) -> int:
        return self._index[edge_id]

    def __post_init__(self):
        self._index = {e: n for n, e in enumerate(self.edge_ids)}
        travel = [float(np.max(np.hypot(*xz.T))) for xz in self.local_xz]
        self.max_travel = max(travel) if travel else 0.0
        moving = self.speed[self.speed > 0.05 * self.height]
        self.typical_speed = float(np.median(moving)) if len(moving) else float(np.median(self.speed) + 1e-9)
        self.max_speed = float(self.speed.max()) if len(self.speed) else 0.0


def _not_snapped(run, why):
    return SynthError(f"{run}: not snapped ({why}); run `stmcl snap {run}` first")


def clips_by_pattern(clip_names: list[str], globs: str) -> set[str]:
    """Names of the clips matching one of the comma-separated shell patterns ``globs`` (``--clips``)."""
    import fnmatch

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


def restrict_edges(edges: dict, clip_names: list[str], chosen: set[str], what: str, where: str) -> dict:
    """The edges from the clips named in ``chosen`` (selected by ``what``, for messages), pruned again to
    their largest strongly connected part (hubs stay shared)."""
    from .graph import Edge, largest_strong_component

    picked = {eid: e for eid, e in edges.items() if clip_names[e["clip"]] in chosen}
    if not picked:
        raise SynthError(f"{what}: no edge of {where} comes from those clips")
    hub_count = 1 + max(max(e["from"], e["to"]) for e in edges.values())
    core = largest_strong_component(hub_count, [Edge(eid, e["from"], e["to"], e["clip"], e["start"], e["end"])
                                                for eid, e in picked.items()])
    kept = {eid: e for eid, e in picked.items() if e["from"] in core and e["to"] in core}
    if not kept:
        raise SynthError(f"{what}: the {len(picked)} edges from those clips form no cycle in {where}, so "
                         "a motion on them would get stuck; add clips")
    return kept


def load_graph(run, clips: str | None = None, labels=None, label: str | None = None) -> SnappedGraph:
    """Read RUN/manifest.json, RUN/graph.json and the snapped clips RUN/clips/<id>.bvh. ``clips`` (comma-
    separated shell patterns of clip names) or ``labels`` (a clip,label CSV, with ``label``: the labels to
    keep) keeps only the edges from those clips (see restrict_edges); the graph's ``selection`` says how."""
    from .corpus import find_motion_root
    from .reference import align
    from .run import read_graph, read_manifest

    run = os.fspath(run)
    manifest = read_manifest(run)
    graph = read_graph(run, needs=f"stmcl graph {run} && stmcl snap")
    gfile = os.path.join(run, "graph.json")
    snap = graph.get("snap")
    if not isinstance(snap, dict) or not isinstance(snap.get("edges"), list):
        raise _not_snapped(run, "graph.json has no 'snap' section")
    fps = float(manifest["fps"])
    mode = manifest.get("position_channels", "replace")
    edges = {e["id"]: e for e in graph.get("edges", [])}
    files = {s["id"]: s for s in snap["edges"] if isinstance(s, dict) and "id" in s}
    if not edges:
        raise SynthError(f"{gfile}: the graph has no edges")
    names = [c["name"] for c in manifest["clips"]]
    selection = None
    if clips is not None and labels is not None:
        raise SynthError("give --clips or --labels, not both")
    if label is not None and labels is None:
        raise SynthError("--label goes with --labels FILE.csv")
    if clips is not None:
        chosen = clips_by_pattern(names, clips)
        selection = {"clips": clips, "clips_matched": len(chosen)}
        edges = restrict_edges(edges, names, chosen, f"--clips {clips}", gfile)
    elif labels is not None:
        chosen, selection = clips_by_label(names, labels, label)
        edges = restrict_edges(edges, names, chosen, f"--labels {labels}", gfile)
    skeleton, values, positions, rots = None, [], [], []
    ids = sorted(edges)
    for eid in ids:
        e = edges[eid]
        if eid not in files:
            raise _not_snapped(run, f"edge {eid} has no clip in graph.json's 'snap'")
        path = os.path.join(run, files[eid].get("file", f"clips/{eid}.bvh"))
        if not os.path.isfile(path):
            raise _not_snapped(run, f"clip file {path} of edge {eid} is missing")
        m = read_bvh(path)
        want = e["end"] - e["start"] + 1
        if m.frames != want:
            raise SynthError(f"{path}: {m.frames} frames, but edge {eid} spans frames {e['start']}..{e['end']} "
                             f"({want}); rerun `stmcl snap {run}`")
        if abs(m.frame_time * fps - 1) > 1e-3:
            raise SynthError(f"{path}: frame time {m.frame_time:g} s, but the run is at {fps:g} fps")
        if skeleton is None:
            skeleton = m.skeleton
        elif m.skeleton.topology() != skeleton.topology():
            raise SynthError(f"{path}: skeleton differs from the other snapped clips")
        values.append(m.values)
        p, r = forward_kinematics(m.skeleton, m.values, mode)
        positions.append(p)
        rots.append(r)
    root = snap.get("motion_root")
    if not isinstance(root, int):
        root = find_motion_root(skeleton, positions)
    codec = PoseCodec(skeleton, root, mode)
    body = np.array(sorted(codec._below_root()), dtype=np.int64)
    height = float(np.median([np.ptp(p[:, body, 1], axis=1).max() for p in positions]))
    height = max(height, 1e-9)

    # facing axis: the root-local axis whose floor projection best follows the root velocity
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    score = np.zeros(6)
    for p, r in zip(positions, rots):
        v = np.diff(p[:, root, :], axis=0)[:, [0, 2]]
        f = np.einsum("fab,kb->fka", r[:-1, root], axes)[..., [0, 2]]  # [F-1, 6, 2]
        n = np.linalg.norm(f, axis=-1)
        score += np.sum(np.einsum("fka,fa->fk", f, v) / np.maximum(n, 1e-9), axis=0)
    forward = axes[int(np.argmax(score))]

    E = len(ids)
    first = np.zeros((E, 3))
    last = np.zeros((E, 3))
    local_xz, local_heading = [], []
    for n, (p, r) in enumerate(zip(positions, rots)):
        f = r[:, root] @ forward
        psi = np.unwrap(np.arctan2(f[:, 0], f[:, 2]))
        xz = p[:, root][:, [0, 2]]
        first[n] = psi[0], xz[0, 0], xz[0, 1]
        last[n] = psi[-1], xz[-1, 0], xz[-1, 1]
        inv = invert_floor(tuple(first[n]))
        local_xz.append(_apply(tuple(np.array([v]) for v in inv), xz[None])[0])
        local_heading.append(psi - psi[0])
    inv_first = np.stack(invert_floor(tuple(first.T)), -1)
    disp = np.stack(compose_floor(tuple(inv_first.T), tuple(last.T)), -1)
    src = np.array([edges[i]["from"] for i in ids], dtype=np.int64)
    dst = np.array([edges[i]["to"] for i in ids], dtype=np.int64)
    hubs = sorted({int(h) for h in np.concatenate([src, dst])})
    out_edges = {h: np.nonzero(src == h)[0] for h in hubs}
    for h in hubs:
        if not len(out_edges[h]):
            raise SynthError(f"{gfile}: hub {h} has no edge leaving it; the graph is not strongly connected")
    succ, succ_M, succ_A = [], [], []
    for n in range(E):
        nxt = out_edges[int(dst[n])]
        tgt = np.broadcast_to(positions[n][-1, body], (len(nxt), len(body), 3))
        mov = np.stack([positions[k][0, body] for k in nxt])
        w = np.full(len(body), 1.0 / len(body))
        _, th, x0, z0 = align(tgt, mov, w)
        A = (th, x0, z0)
        M = compose_floor(tuple(np.broadcast_to(v, len(nxt)) for v in inv_first[n]),
                          compose_floor(A, tuple(first[nxt].T)))
        succ.append(nxt)
        succ_A.append(np.stack(A, -1))
        succ_M.append(np.stack(M, -1))
    g = SnappedGraph(run, fps, skeleton, mode, int(root), body, forward, height, hubs, ids, src, dst,
                     np.array([len(v) for v in values]), values, first, local_xz, local_heading, disp, out_edges,
                     succ, succ_M, succ_A, positions)
    g.selection = selection
    return g


# --- walks and their synthesis -------------------------------------------------------------

@dataclass
class Walk:
    """Edge indices, the world floor frame of the first edge's start, and frames to keep (None: all)."""

    edges: list[int]
    start: tuple  # W for the first edge: where its first frame's floor frame is placed
    frames: int | None = None


def walk_frames(g: SnappedGraph, edges) -> int:
    return int(1 + sum(g.frames[e] - 1 for e in edges)) if len(edges) else 0


def placements(g: SnappedGraph, walk: Walk) -> list[tuple]:
    """Floor transform applied to each edge's native clip: P1 = W·F(e1)⁻¹, P_{k+1} = P_k·A(e_k, e_{k+1})."""
    P = compose_floor(walk.start, invert_floor(tuple(g.first_frame[walk.edges[0]])))
    out = [P]
    for a, b in zip(walk.edges[:-1], walk.edges[1:]):
        k = int(np.nonzero(g.succ[a] == b)[0][0]) if np.any(g.succ[a] == b) else None
        if k is None:
            raise SynthError(f"edge {g.edge_ids[b]} does not start where edge {g.edge_ids[a]} ends")
        P = compose_floor(P, tuple(g.succ_A[a][k]))
        out.append(P)
    return out


def synthesize(g: SnappedGraph, walk: Walk) -> Motion:
    """One Motion: the walk's clips aligned end to start, the shared hub frame written once."""
    if not walk.edges:
        raise SynthError("empty walk")
    P = placements(g, walk)
    vals, th, x0, z0 = [], [], [], []
    for k, (e, T) in enumerate(zip(walk.edges, P)):
        v = g.values[e] if k == 0 else g.values[e][1:]
        vals.append(v)
        for arr, x in zip((th, x0, z0), T):
            arr.append(np.full(len(v), float(x)))
    values = np.concatenate(vals)
    th, x0, z0 = (np.concatenate(a) for a in (th, x0, z0))
    if walk.frames is not None:
        n = max(1, min(walk.frames, len(values)))
        values, th, x0, z0 = values[:n], th[:n], x0[:n], z0[:n]
    codec = PoseCodec(g.skeleton, g.motion_root, g.position_channels)
    parts = apply_floor_transform(codec.decode(values), th, x0, z0)
    return Motion(g.skeleton, 1.0 / g.fps, codec.encode(parts))


def root_track(g: SnappedGraph, motion: Motion):
    """Root floor positions [F, 2] and headings [F] (radians, unwrapped) of a motion."""
    p, r = forward_kinematics(motion.skeleton, motion.values, g.position_channels)
    f = r[:, g.motion_root] @ g.forward_axis
    return p[:, g.motion_root][:, [0, 2]], np.unwrap(np.arctan2(f[:, 0], f[:, 2])), p


def junction_frames(g: SnappedGraph, walk: Walk) -> list[int]:
    """Output frame index of each hub visit (the frame shared by consecutive clips), start and end included."""
    out, n = [0], 0
    for e in walk.edges:
        n += int(g.frames[e]) - 1
        out.append(n)
    if walk.frames is not None:
        out = [f for f in out if f < walk.frames]
    return out


# --- mode 1: random walk -------------------------------------------------------------------

def plan_random_walk(g: SnappedGraph, seconds: float, seed: int = 0, start: int | None = None) -> Walk:
    """Uniformly among the least-used out-edges at each hub, until the walk lasts ``seconds``."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise SynthError(f"--walk: duration must be a positive number of seconds, not {seconds!r}")
    rng = np.random.default_rng(seed)
    hub = _start_hub(g, start) if start is not None else g.hubs[int(rng.integers(len(g.hubs)))]
    want = int(round(seconds * g.fps)) + 1
    used = np.zeros(len(g.edge_ids), dtype=np.int64)
    edges, frames = [], 1
    while frames < want:
        cand = g.out_edges[hub]
        low = cand[used[cand] == used[cand].min()]
        e = int(low[int(rng.integers(len(low)))])
        used[e] += 1
        edges.append(e)
        frames += int(g.frames[e]) - 1
        hub = int(g.dst[e])
    return Walk(edges, _ident(), want)


def _start_hub(g, start):
    if start not in g.out_edges:
        raise SynthError(f"--start {start}: no such hub; the graph's hubs are {', '.join(map(str, g.hubs))}")
    return int(start)


# --- paths -----------------------------------------------------------------------------------

class FloorPath:
    """A polyline on the floor, resampled densely for planning."""

    def __init__(self, points: np.ndarray, spacing: float):
        pts = np.asarray(points, dtype=np.float64)
        keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 0])
        self.points = pts[keep]
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])
        n = max(2, int(math.ceil(self.length / spacing)) + 1)
        self.s = np.linspace(0.0, self.length, n)
        self.q = np.stack([np.interp(self.s, self.cum, self.points[:, 0]),
                           np.interp(self.s, self.cum, self.points[:, 1])], -1)
        self.spacing = self.length / (n - 1)
        seg_heading = np.arctan2(seg[:, 0], seg[:, 1])
        idx = np.clip(np.searchsorted(self.cum, self.s, side="right") - 1, 0, len(seg) - 1)
        self.tangent = seg_heading[idx]

    def distance(self, xz: np.ndarray) -> np.ndarray:
        """Exact distance of points [N, 2] to the polyline."""
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        out = np.full(len(xz), np.inf)
        for lo in range(0, len(a), 256):
            sl = slice(lo, lo + 256)
            ap = xz[:, None, :] - a[None, sl]
            u = np.clip(np.sum(ap * ab[None, sl], -1) / np.maximum(np.sum(ab[sl] ** 2, -1), 1e-300), 0, 1)
            d = np.hypot(*(ap - u[..., None] * ab[None, sl]).transpose(2, 0, 1))
            out = np.minimum(out, d.min(axis=1))
        return out


def _csv_rows(path, what: str) -> list[list[str]]:
    """The rows of a UTF-8 CSV file given with option ``what``; SynthError when it cannot be read."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as fh:
            return list(csv.reader(fh))
    except OSError as exc:
        raise SynthError(f"{what} {path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise SynthError(f"{what} {path}: not a UTF-8 text CSV file") from None


def read_points_csv(path, columns: int, what: str):
    """Rows of ``columns`` finite numbers; an optional header line of names; SynthError otherwise."""
    rows = _csv_rows(path, what)
    out, header = [], None
    for n, row in enumerate(rows, 1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if header is None and not out and not _numeric(cells[0]):
            header = [c.lower() for c in cells]
            continue
        if len(cells) != columns:
            raise SynthError(f"{what} {path}, line {n}: {len(cells)} values; expected {columns}")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _numeric(c))
            raise SynthError(f"{what} {path}, line {n}: {bad!r} is not a number") from None
        if not all(math.isfinite(v) for v in vals):
            raise SynthError(f"{what} {path}, line {n}: values must be finite numbers (found {', '.join(cells)})")
        out.append(vals)
    if not out:
        raise SynthError(f"{what} {path}: no data rows")
    return np.array(out, dtype=np.float64), header


def _numeric(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_path_csv(path) -> np.ndarray:
    pts, header = read_points_csv(path, 2, "--path")
    if header is not None and header != ["x", "z"]:
        raise SynthError(f"--path {path}: header must be 'x,z', not {','.join(header)!r}")
    if len(pts) < 2:
        raise SynthError(f"--path {path}: a path needs at least two points (x,z rows)")
    if np.sum(np.hypot(*np.diff(pts, axis=0).T)) <= 0:
        raise SynthError(f"--path {path}: all points are the same; the path has no length")
    return pts


# --- mode 2: follow a path -------------------------------------------------------------------

@dataclass
class PathSearch:
    """Beam search over edge sequences for a floor path (Kovar et al.'s path synthesis, searched
    level by level instead of greedily). A state is (last edge, its start frame W, progress: an index
    into the path resampled every ``spacing`` heights, time, cost). Each level expands every state by
    every edge leaving its hub, places each child's root track (sampled every ``sample_seconds``) and
    keeps the ``beam`` best children by

        rank = cost + time_weight · (t + remaining path length / typical speed)
        cost = Σ deviation² dt + Σ over path points passed over (distance to the track)² · spacing / speed

    (lengths in body heights), one per (hub, floor cell, heading, stretch of progress), at most
    ``per_bin`` per stretch ahead of the others (so a beam stuck at a corner does not crowd out those
    past it, and those past it do not drop it). Progress is contiguous and means walked: see
    :meth:`_progress`, the same rule as :func:`path_progress`'s (every path point within half a body
    height of the motion). A child whose progress reaches the end with a sample within ``end_tol``
    heights of it is a goal; the search goes on while a live child ranks below the best goal, then
    returns the best goal, or, without one, the walk that got furthest. Time is bounded
    (``max_seconds``, by default twice the path at typical speed plus 10 s)."""

    g: SnappedGraph
    beam: int = 192
    sample_seconds: float = 1 / 6
    window: float = 0.5  # heights of path behind the progress compared with (four times that ahead)
    spacing: float = 0.1  # heights between the path points the search compares with
    time_weight: float = 0.01
    end_tol: float = 0.25
    per_bin: int | None = None  # states kept per quarter height of progress (default beam / 12)
    max_seconds: float | None = None

    def __post_init__(self):
        g = self.g
        if not (isinstance(self.beam, int) and self.beam >= 1):
            raise SynthError(f"--beam must be a positive whole number, not {self.beam!r}")
        self.per_bin = self.per_bin or max(2, self.beam // 12)
        st = max(1, int(round(self.sample_seconds * g.fps)))  # frames between samples
        Fmax = int(g.frames.max())
        K = (Fmax - 1 + st - 1) // st + 1
        fk = np.minimum(np.arange(K)[None] * st, g.frames[:, None] - 1)  # [E, K] sample frames
        self.valid = np.concatenate([np.zeros((len(fk), 1), bool), fk[:, 1:] > fk[:, :-1]], 1)
        self.dt = np.diff(fk, axis=1, prepend=0) / g.fps
        self.xz = np.stack([g.local_xz[e][fk[e]] for e in range(len(fk))])  # [E, K, 2]
        self.sample_t = fk / g.fps

    def _progress(self, xz, e, s0, cost0, q, offs):
        """Progress index and cost so far [N, K] at each sample of the children's edges ``e`` placed at
        ``xz`` [N, K, 2] (sample 0: the previous edge's end), from progress ``s0`` and cost ``cost0``.

        A sample is compared with the path points from a window behind the progress to four windows
        ahead of it. It moves the progress on to the nearest of them when that lies within half a body
        height and so does every path point passed over, measured to the segment from the previous
        sample (the path counts as walked there). Those points' squared distances
        are paid as deviation too, at typical speed: a corner cut costs what it skips. Progress cannot
        jump to another winding, another branch of a crossing or a closed path's end."""
        hgt, nq = self.g.height, len(q)
        N, K = xz.shape[:2]
        valid, dt = self.valid[e], self.dt[e]
        prog, cost = s0.copy(), cost0.copy()
        prog_k, cost_k = np.empty((N, K), dtype=np.int64), np.empty((N, K))
        prog_k[:, 0], cost_k[:, 0] = prog, cost
        near = (0.5 * hgt) ** 2
        per_point = self.step / max(self.g.typical_speed, 1e-9) / hgt ** 2  # seconds per path point
        qx, qz = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
        cols = np.arange(len(offs))
        for k in range(1, K):
            act = np.nonzero(valid[:, k])[0]  # the children whose edge still runs at sample k
            if len(act) < N:
                if not len(act):
                    prog_k[:, k:], cost_k[:, k:] = prog[:, None], cost[:, None]
                    break
            (x, z), (ax, az) = xz[act, k].T, xz[act, k - 1].T
            p0 = prog[act]
            J = np.clip(p0[:, None] + offs, 0, nq - 1)
            Qx, Qz = qx[J], qz[J]
            dx, dz = Qx - x[:, None], Qz - z[:, None]
            d2 = dx * dx + dz * dz
            bx, bz = (x - ax)[:, None], (z - az)[:, None]
            px, pz = Qx - ax[:, None], Qz - az[:, None]
            u = np.clip((px * bx + pz * bz) / np.maximum(bx * bx + bz * bz, 1e-12), 0.0, 1.0)
            ex, ez = px - u * bx, pz - u * bz
            c2 = ex * ex + ez * ez  # to the segment from the previous sample
            ahead = J > p0[:, None]
            bad = ahead & (c2 > near)
            first = np.where(bad.any(1), np.argmax(bad, 1), len(offs))  # no progress past a point not covered
            i = np.argmin(np.where(cols[None] >= first[:, None], np.inf, d2), -1)
            rows = np.arange(len(act))
            dk2, jk = d2[rows, i], J[rows, i]
            on = (dk2 <= near) & (jk > p0)
            passed = ahead & (J < jk[:, None]) & on[:, None]
            cost[act] += np.minimum(dk2, 4 * near) / hgt ** 2 * dt[act, k] \
                + np.sum(np.where(passed, c2, 0.0), 1) * per_point
            prog[act] = np.where(on, jk, p0)
            prog_k[:, k], cost_k[:, k] = prog, cost
        return prog_k, cost_k

    def plan(self, path: FloorPath, start: int | None = None) -> tuple[Walk, dict]:
        g, hgt = self.g, self.g.height
        path = FloorPath(path.points, self.spacing * hgt)  # the search's own resampling of the path
        q, sp, nq = path.q, path.spacing, len(path.q)
        L = path.length
        half = max(1, int(round(self.window * hgt / sp)))
        offs = np.arange(-half, 4 * half + 1)
        self.step = sp
        v = max(g.typical_speed, 1e-9)
        max_t = self.max_seconds or (2.0 * L / v + 10.0)
        W0 = np.array([float(path.tangent[0]), float(q[0, 0]), float(q[0, 1])])
        hubs = [_start_hub(g, start)] if start is not None else list(g.hubs)
        n0 = len(hubs)
        frontier = {"last": np.full(n0, -1), "W": np.tile(W0, (n0, 1)), "t": np.zeros(n0), "hub": np.array(hubs),
                    "parent": np.full(n0, -1), "sidx": np.zeros(n0, dtype=np.int64), "cost": np.zeros(n0)}
        frontiers = [frontier]
        goal, far = None, None  # (cost, edges); (progress, -cost, edges)
        cq, ca = 0.1 * hgt, math.radians(10)
        sbin = max(1, int(round(0.25 * hgt / sp)))
        levels = 0
        while len(frontier["t"]):
            levels += 1
            p, e, M = _expand_all(g, frontier)
            W = np.stack(compose_floor(tuple(frontier["W"][p].T), tuple(M.T)), -1)
            xz = _apply(tuple(W.T), self.xz[e])  # [N, K, 2]
            prog, run_cost = self._progress(xz, e, frontier["sidx"][p], frontier["cost"][p], q, offs)
            ok = self.valid[e]
            t_s = frontier["t"][p][:, None] + self.sample_t[e]
            dend = np.hypot(*(xz - q[-1]).transpose(2, 0, 1)) / hgt
            at_end = ok & (prog >= nq - 1 - half) & (dend <= self.end_tol) & (t_s <= max_t)
            if np.any(at_end):
                gc = np.where(at_end, run_cost + self.time_weight * t_s, np.inf)
                r, c = np.unravel_index(int(np.argmin(gc)), gc.shape)
                if goal is None or gc[r, c] < goal[0]:
                    goal = (float(gc[r, c]), _backtrack(frontiers, int(p[r]), int(e[r]))[0])
            sidx, cost = prog[:, -1], run_cost[:, -1]
            t = frontier["t"][p] + g.seconds[e]
            r = int(np.lexsort((cost, -sidx))[0])
            if far is None or (sidx[r], -cost[r]) > far[:2]:
                far = (int(sidx[r]), -float(cost[r]), _backtrack(frontiers, int(p[r]), int(e[r]))[0])
            rank = cost + self.time_weight * (t + (L - path.s[sidx]) / v)
            live = np.nonzero((t < max_t) & (sidx < nq - 1) & (rank < (np.inf if goal is None else goal[0])))[0]
            if not len(live):
                break
            Wend = np.stack(compose_floor(tuple(W[live].T), tuple(g.disp[e[live]].T)), -1)
            key = np.stack([g.dst[e[live]], np.round(Wend[:, 1] / cq), np.round(Wend[:, 2] / cq),
                            np.round(_wrap(Wend[:, 0]) / ca), sidx[live] // sbin], -1)
            live = live[_dedup(key, rank[live], len(live))]  # best first, one per key
            crowd = _nth_in_group(sidx[live] // sbin) >= self.per_bin  # a stretch of the path already has its share
            live = live[np.argsort(crowd, kind="stable")]  # those first, then the best of the rest
            keep = live[:self.beam]
            frontier = {"last": e[keep], "W": W[keep], "t": t[keep], "hub": g.dst[e[keep]], "parent": p[keep],
                        "sidx": sidx[keep], "cost": cost[keep]}
            frontiers.append(frontier)
        edges = goal[1] if goal is not None else (far[2] if far is not None else [])
        return Walk(edges, tuple(W0)), {"levels": levels, "reached_in_search": goal is not None,
                                        "start_hub": int(g.src[edges[0]]) if edges else None,
                                        "time_cap": round(max_t, 3), "beam": self.beam}


def predicted_track(g: SnappedGraph, walk: Walk) -> np.ndarray:
    """Root floor positions of a walk from the planning data alone (no poses)."""
    W, out, last = tuple(walk.start), [], -1
    for e in walk.edges:
        if last >= 0:
            W = compose_floor(W, tuple(g.succ_M[last][np.searchsorted(g.succ[last], e)]))
        p = _apply(tuple(np.array([v]) for v in W), g.local_xz[e][None])[0]
        out.append(p if last < 0 else p[1:])
        last = e
    return np.concatenate(out)


def path_progress(xz: np.ndarray, path: FloorPath, height: float) -> dict:
    """How much of ``path`` a root track ``xz`` walked: each path point's distance to the track (``cover``),
    the length left from the first point the track did not pass within half a body height, the end
    error, and ``reached`` (end within half a body height, nothing left)."""
    from scipy.spatial import cKDTree

    cover = cKDTree(xz).query(path.q)[0]
    near = 0.5 * height
    missed = np.nonzero(cover > near)[0]
    left = float(path.length - path.s[missed[0]]) if len(missed) else 0.0
    end_error = float(np.hypot(*(xz[-1] - path.points[-1])))
    return {"cover": cover, "left": left, "end_error": end_error, "reached": end_error <= near and left == 0.0}


def plan_path(g: SnappedGraph, path: FloorPath, start: int | None = None, beam: int = 192) -> tuple[Walk, dict]:
    """The walk :class:`PathSearch` finds for ``path`` (from hub ``start``, or from any hub) with a beam of
    ``beam`` states (wider: closer to the path, slower; planning time grows about linearly)."""
    return PathSearch(g, beam=beam).plan(path, start)


def _backtrack(frontiers, parent, edge):
    """Edge sequence ending with ``edge`` whose parent is row ``parent`` of the last frontier."""
    seq = [edge]
    for level in range(len(frontiers) - 1, 0, -1):
        f = frontiers[level]
        seq.append(int(f["last"][parent]))
        parent = int(f["parent"][parent])
    return seq[::-1], parent


# --- mode 3: reach a target ------------------------------------------------------------------

def _expand_all(g, frontier):
    """(parent rows, edges, M) for every out-edge of every frontier state."""
    pp, ee, mm = [], [], []
    for i in range(len(frontier["t"])):
        l = int(frontier["last"][i])
        if l >= 0:
            cand, M = g.succ[l], g.succ_M[l]
        else:
            cand = g.out_edges[int(frontier["hub"][i])]
            M = np.zeros((len(cand), 3))
        pp.append(np.full(len(cand), i))
        ee.append(cand)
        mm.append(M)
    return np.concatenate(pp), np.concatenate(ee), np.concatenate(mm)


def _nth_in_group(groups):
    """For each element, how many earlier elements share its group (0 for the first)."""
    order = np.argsort(groups, kind="stable")
    g = groups[order]
    start = np.concatenate([[0], np.nonzero(g[1:] != g[:-1])[0] + 1]) if len(g) else np.zeros(0, np.int64)
    first = np.repeat(start, np.diff(np.concatenate([start, [len(g)]])))
    out = np.empty(len(g), dtype=np.int64)
    out[order] = np.arange(len(g)) - first
    return out


def _dedup(key, score, limit):
    """Rows (best score first) keeping one per distinct key row, at most ``limit``."""
    order = np.argsort(score, kind="stable")
    _, first = np.unique(key[order], axis=0, return_index=True)
    return order[np.sort(first)][:limit]


def plan_target(g: SnappedGraph, target, heading_deg=None, start: int | None = None, tolerance=None,
                heading_tolerance_deg: float = 15.0, beam: int = 256, max_seconds: float | None = None):
    """Earliest frame (over walks from the origin, facing +Z) within ``tolerance`` of the target.

    Level-by-level beam search over (hub, position, heading) with branch and bound: a state whose
    time plus its straight-line distance at the graph's top speed cannot beat the best arrival is
    dropped. Without an arrival within tolerance, the walk whose frame came nearest is returned.
    The walk ends at that frame (mid-clip if need be).
    """
    tx, tz = float(target[0]), float(target[1])
    want_h = None if heading_deg is None else math.radians(float(heading_deg))
    tol = 0.06 * g.height if tolerance is None else float(tolerance)
    htol = math.radians(heading_tolerance_deg)
    dist0 = math.hypot(tx, tz)
    max_t = max_seconds or (3.0 * dist0 / max(g.typical_speed, 1e-9) + 10.0)
    Fmax = int(g.frames.max())
    E = len(g.edge_ids)
    lxz = np.zeros((E, Fmax, 2))
    lh = np.zeros((E, Fmax))
    lok = np.zeros((E, Fmax), dtype=bool)
    for e in range(E):
        f = g.frames[e]
        lxz[e, :f], lxz[e, f:] = g.local_xz[e], g.local_xz[e][-1]
        lh[e, :f], lh[e, f:] = g.local_heading[e], g.local_heading[e][-1]
        lok[e, :f] = True
    frame_t = np.arange(Fmax) / g.fps
    hubs = [_start_hub(g, start)] if start is not None else list(g.hubs)
    n0 = len(hubs)
    frontier = {"last": np.full(n0, -1), "W": np.zeros((n0, 3)), "t": np.zeros(n0), "hub": np.array(hubs),
                "parent": np.full(n0, -1)}
    frontiers = [frontier]
    best_goal, goal_walk = np.inf, None
    best_err, err_walk = np.inf, None
    vmax = max(g.max_speed, 1e-9)
    q = g.height * 0.08
    levels = 0
    while len(frontier["t"]) and levels < 10_000:
        levels += 1
        p, e, M = _expand_all(g, frontier)
        W = np.stack(compose_floor(tuple(frontier["W"][p].T), tuple(M.T)), -1)
        xz = _apply(tuple(W.T), lxz[e])  # [N, Fmax, 2]
        d = np.hypot(xz[..., 0] - tx, xz[..., 1] - tz)
        herr = np.abs(_wrap(W[:, :1] + lh[e] - want_h)) if want_h is not None else np.zeros_like(d)
        t_frame = frontier["t"][p][:, None] + frame_t[None]
        ok = lok[e] & (t_frame <= max_t)
        ok[:, 0] &= frontier["last"][p] < 0  # a later clip's first frame is written as the previous clip's last
        goal = ok & (d <= tol) & (herr <= htol)
        if np.any(goal):
            tt = np.where(goal, t_frame, np.inf)
            r, c = np.unravel_index(int(np.argmin(tt)), tt.shape)
            if tt[r, c] < best_goal:
                best_goal, goal_walk = float(tt[r, c]), (_backtrack(frontiers, int(p[r]), int(e[r]))[0], int(c))
        err = np.where(ok, d / g.height + (herr / np.pi if want_h is not None else 0), np.inf)
        r, c = np.unravel_index(int(np.argmin(err)), err.shape)
        if err[r, c] < best_err:
            best_err, err_walk = float(err[r, c]), (_backtrack(frontiers, int(p[r]), int(e[r]))[0], int(c))
        t = frontier["t"][p] + g.seconds[e]
        Wend = np.stack(compose_floor(tuple(W.T), tuple(g.disp[e].T)), -1)
        dend = np.hypot(Wend[:, 1] - tx, Wend[:, 2] - tz)
        bound = t + np.maximum(dend - tol - g.max_travel, 0) / vmax
        live = np.nonzero((t < max_t) & (bound < best_goal))[0]
        if not len(live):
            break
        bearing = np.arctan2(tx - Wend[live, 1], tz - Wend[live, 2])
        hnow = Wend[live, 0]
        f = t[live] + dend[live] / g.typical_speed \
            + 0.3 * np.abs(_wrap(hnow - bearing)) * np.minimum(1, dend[live] / g.height)
        if want_h is not None:
            f = f + 0.3 * np.abs(_wrap(hnow - want_h)) * np.maximum(0, 1 - dend[live] / (2 * g.height))
        key = np.stack([g.dst[e[live]], np.round(W[live, 1] / q), np.round(W[live, 2] / q),
                        np.round(_wrap(W[live, 0]) / np.radians(8))], -1)
        keep = live[_dedup(key, f, beam)]
        frontier = {"last": e[keep], "W": W[keep], "t": t[keep], "hub": g.dst[e[keep]], "parent": p[keep]}
        frontiers.append(frontier)
    found = goal_walk is not None
    seq, col = goal_walk if found else err_walk
    frames = walk_frames(g, seq[:-1]) + col if len(seq) > 1 else col + 1
    return Walk(seq, _ident(), max(int(frames), 1)), {
        "reached": found, "tolerance": tol, "heading_tolerance_deg": heading_tolerance_deg,
        "start_hub": int(g.src[seq[0]]), "time_cap": round(max_t, 3), "levels": levels}

# --- mode 4: scripted steering commands ------------------------------------------------------

def read_commands_csv(path) -> dict:
    """time, heading (degrees) and/or speed per row: header ``time,heading[,speed]`` or ``time,speed``;
    without a header two columns are time,heading. An empty cell keeps the previous value."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as fh:
            rows = [[c.strip() for c in r] for r in csv.reader(fh)]
    except OSError as exc:
        raise SynthError(f"--commands {path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise SynthError(f"--commands {path}: not a UTF-8 text CSV file") from None
    rows = [(n, r) for n, r in enumerate(rows, 1) if any(r) and not r[0].startswith("#")]
    if not rows:
        raise SynthError(f"--commands {path}: no data rows")
    header = ["time", "heading"]
    if not _numeric(rows[0][1][0]):
        header = [c.lower() for c in rows[0][1]]
        rows = rows[1:]
        if header[:1] != ["time"] or not set(header[1:]) <= {"heading", "speed"} or len(header) < 2 \
                or len(set(header)) != len(header):
            raise SynthError(f"--commands {path}: header must be time,heading / time,speed / time,heading,speed, "
                             f"not {','.join(header)!r}")
    cols = {k: [] for k in header}
    for n, r in rows:
        if len(r) != len(header):
            raise SynthError(f"--commands {path}, line {n}: {len(r)} values; expected {len(header)} "
                             f"({','.join(header)})")
        for k, c in zip(header, r):
            if c == "" and k != "time":
                cols[k].append(np.nan)
                continue
            try:
                v = float(c)
            except ValueError:
                raise SynthError(f"--commands {path}, line {n}: {k} {c!r} is not a number") from None
            if not math.isfinite(v):
                raise SynthError(f"--commands {path}, line {n}: {k} must be a finite number, not {c!r}")
            if k in ("time", "speed") and v < 0:
                raise SynthError(f"--commands {path}, line {n}: {k} must not be negative ({c})")
            cols[k].append(v)
    if not rows:
        raise SynthError(f"--commands {path}: no data rows")
    t = np.array(cols["time"])
    if np.any(np.diff(t) < 0):
        raise SynthError(f"--commands {path}: times must not decrease")
    return {k: np.array(v) for k, v in cols.items()}


def plan_commands(g: SnappedGraph, commands: dict, duration: float | None = None, start: int | None = None,
                  lookahead: int = 2):
    """At each hub, the out-edge (with the best follow-up within ``lookahead`` edges) that best serves
    the command active at that moment: heading error after the edge, speed error of the edge."""
    times = commands["time"]
    n = len(times)
    heading = commands.get("heading", np.full(n, np.nan))
    speed = commands.get("speed", np.full(n, np.nan))
    # empty cells keep the previous value
    for arr in (heading, speed):
        for i in range(1, n):
            if np.isnan(arr[i]):
                arr[i] = arr[i - 1]
    end = float(times[-1] + 3.0) if duration is None else float(duration)
    if not (math.isfinite(end) and end > 0):
        raise SynthError(f"--duration must be a positive number of seconds, not {duration!r}")
    hub = _start_hub(g, start) if start is not None else g.hubs[0]
    W = np.zeros(3)
    last, t, edges, choice_times, choice_cmd = -1, 0.0, [], [], []
    spd = g.speed
    vscale = max(g.typical_speed, 1e-9)

    def err(Wend, e, c):
        h = heading[c]
        eh = np.abs(_wrap(Wend[..., 0] - math.radians(h))) / np.pi if not np.isnan(h) else 0.0
        es = np.abs(spd[e] - speed[c]) / vscale if not np.isnan(speed[c]) else 0.0
        return eh + es

    while t < end - 1e-9:
        c = int(np.searchsorted(times, t + 1e-9, side="right") - 1)
        cand = g.succ[last] if last >= 0 else g.out_edges[hub]
        Ms = g.succ_M[last] if last >= 0 else np.zeros((len(cand), 3))
        if c < 0:  # before the first command: keep going the cheapest way (longest edge, lowest id)
            k = int(np.argmax(g.seconds[cand]))
        else:
            Ws = np.stack(compose_floor(tuple(np.broadcast_to(W, (len(cand), 3)).T), tuple(Ms.T)), -1)
            Wend = np.stack(compose_floor(tuple(Ws.T), tuple(g.disp[cand].T)), -1)
            score = err(Wend, cand, c)
            if lookahead > 1:
                follow = np.zeros(len(cand))
                for i, e in enumerate(cand):
                    nxt = g.succ[e]
                    W2 = np.stack(compose_floor(tuple(np.broadcast_to(Ws[i], (len(nxt), 3)).T),
                                                tuple(g.succ_M[e].T)), -1)
                    W2e = np.stack(compose_floor(tuple(W2.T), tuple(g.disp[nxt].T)), -1)
                    follow[i] = err(W2e, nxt, c).min()
                score = score + 0.5 * follow
            k = int(np.argmin(score))
        e = int(cand[k])
        W = compose_floor(tuple(W), tuple(Ms[k])) if last >= 0 else W
        W = np.array(W, dtype=np.float64)
        edges.append(e)
        choice_times.append(t)
        choice_cmd.append(c)
        t += float(g.seconds[e])
        last = e
    frames = int(round(end * g.fps)) + 1
    return Walk(edges, _ident(), frames), {"choice_times": choice_times, "choice_command": choice_cmd,
                                           "heading": heading, "speed": speed, "duration": end,
                                           "command_times": times,
                                           "start_hub": int(g.src[edges[0]])}


# --- metrics and the stage -------------------------------------------------------------------

def _round(x, n=4):
    return None if x is None else round(float(x), n)


def synth(run, mode: str, *, seconds=None, seed=0, path_file=None, target=None, commands_file=None,
          duration=None, start=None, output=None, preview=None, gif=None, tolerance=None,
          heading_tolerance=15.0, clips=None, labels=None, label=None, beam=192) -> dict:
    """Plan a walk in the snapped graph of RUN, write it as one BVH, return the summary. ``clips``: only
    edges from clips matching these comma-separated patterns (e.g. '*walk*,*run*': locomotion only);
    ``labels``: only edges from the clips a clip,label CSV lists (with ``label``: those with these labels).
    The summary's ``ok`` is false when a path's end or a target was not reached."""
    if mode not in MODES:
        raise SynthError(f"unknown mode {mode!r}")
    if preview:
        image_format(preview, "--preview")
    if gif:
        if os.path.splitext(os.fspath(gif))[1].lower() != ".gif":
            raise SynthError(f"--gif {gif}: write a .gif file")
        try:
            import PIL  # noqa: F401
        except ImportError:
            raise SynthError("--gif needs pillow (pip install pillow); use --preview for a PNG") from None
    inputs = {}
    if mode == "walk":
        if seconds is None or not (math.isfinite(seconds) and seconds > 0):
            raise SynthError(f"--walk: duration must be a positive number of seconds, not {seconds!r}")
    elif mode == "path":
        inputs["path"] = read_path_csv(path_file)
    elif mode == "target":
        target = parse_target(target)
    elif mode == "commands":
        inputs["commands"] = read_commands_csv(commands_file)
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise SynthError(f"--duration must be a positive number of seconds, not {duration!r}")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise SynthError(f"--tolerance must be a positive length, not {tolerance!r}")

    t_load = time.perf_counter()
    g = load_graph(run, clips, labels, label)
    t_load = time.perf_counter() - t_load
    t_plan = time.perf_counter()
    info: dict = {}
    fpath = None
    if mode == "walk":
        walk = plan_random_walk(g, seconds, seed, start)
        info["start_hub"] = int(g.src[walk.edges[0]])
    elif mode == "path":
        fpath = FloorPath(inputs["path"], 0.04 * g.height)
        walk, info = plan_path(g, fpath, start, beam)
        if not walk.edges:
            raise SynthError("the planner found no walk")
    elif mode == "target":
        walk, info = plan_target(g, target[:2], target[2], start, tolerance, heading_tolerance)
    else:
        walk, info = plan_commands(g, inputs["commands"], duration, start)
    t_plan = time.perf_counter() - t_plan

    t_syn = time.perf_counter()
    if mode == "path":  # end at the frame nearest the path's end once the walk got there
        full = synthesize(g, walk)
        xz, _, _ = root_track(g, full)
        lastn = int(g.frames[walk.edges[-1]])
        tail = np.arange(max(0, len(xz) - lastn), len(xz))
        dend = np.hypot(*(xz[tail] - fpath.points[-1]).T)
        walk.frames = int(tail[int(np.argmin(dend))]) + 1
    motion = synthesize(g, walk)
    xz, psi, positions = root_track(g, motion)
    t_syn = time.perf_counter() - t_syn
    metrics: dict = {}
    if mode == "path":
        dev = fpath.distance(xz)
        # the whole path: how far each of its points is from the motion (a part not walked counts in full)
        walked = path_progress(xz, fpath, g.height)
        cover, left, end_error = walked["cover"], walked["left"], walked["end_error"]
        metrics = {"mean_deviation": _round(dev.mean()), "max_deviation": _round(dev.max()),
                   "path_mean_deviation": _round(cover.mean()), "path_max_deviation": _round(cover.max()),
                   "path_length": _round(fpath.length), "end_error": _round(end_error),
                   "reached_end": bool(walked["reached"]),
                   "distance_left": _round(left),
                   "search_levels": info["levels"], "search_beam": info["beam"],
                   "search_reached_end": info["reached_in_search"]}
    elif mode == "target":
        err = float(np.hypot(xz[-1, 0] - target[0], xz[-1, 1] - target[1]))
        metrics = {"target": [target[0], target[1]] + ([target[2]] if target[2] is not None else []),
                   "reached": info["reached"], "time": _round((len(xz) - 1) / g.fps),
                   "final_error": _round(err), "tolerance": _round(info["tolerance"])}
        if target[2] is not None:
            metrics["final_heading_error_deg"] = _round(abs(math.degrees(float(_wrap(psi[-1] - math.radians(
                target[2]))))), 2)
    elif mode == "commands":
        metrics = {"commands": command_report(g, walk, info, psi)}
    elif mode == "walk":
        metrics = {"seed": seed, "distinct_edges": len(set(walk.edges)),
                   "repeated_edges": len(walk.edges) - len(set(walk.edges))}
    junctions = junction_frames(g, walk)
    summary = {
        "mode": mode, "run": os.fspath(run), "duration": _round((motion.frames - 1) / g.fps), "frames": motion.frames,
        "fps": g.fps, "edges": [g.edge_ids[e] for e in walk.edges], "edge_count": len(walk.edges),
        "hubs_visited": [int(g.src[walk.edges[0]])] + [int(g.dst[e]) for e in walk.edges],
        "start_hub": info.get("start_hub"), "metrics": metrics,
        "ok": bool(metrics.get("reached_end", True) and metrics.get("reached", True)),
        "clips": clips, "selection": g.selection, "graph_edges_used": len(g.edge_ids),
        "timings": {"load": _round(t_load), "planning": _round(t_plan, 5), "synthesis": _round(t_syn)},
        "output": os.fspath(output) if output else None,
    }
    if output:
        write_bvh(output, motion)
    if preview:
        draw_preview(preview, g, positions, xz, junctions, fpath, target, summary)
        summary["preview"] = os.fspath(preview)
    if gif:
        summary["gif"] = dict(draw_gif(gif, g, positions, xz), file=os.fspath(gif))
    return summary


def parse_target(text):
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise SynthError(f"--target must be X,Z or X,Z,HEADING_DEG, not {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise SynthError(f"--target must be numbers X,Z[,HEADING_DEG], not {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise SynthError(f"--target values must be finite, not {text!r}")
    return vals[0], vals[1], (vals[2] if len(vals) == 3 else None)


def command_report(g: SnappedGraph, walk: Walk, info: dict, psi: np.ndarray) -> list[dict]:
    """Per command: latency (command time → start of the first clip chosen while it is active; None if
    a later command came first) and settle time (until the facing heading is within 20° and the chosen
    edges' speed within 25 % of the command; None if not before the next command)."""
    heading, speed, ct = info["heading"], info["speed"], info["command_times"]
    choice_t = np.asarray(info["choice_times"])
    choice_c = np.asarray(info["choice_command"])
    frame_t = np.arange(len(psi)) / g.fps
    sp = g.speed[np.asarray(walk.edges)]
    rows = []
    for c in range(len(ct)):
        nxt = ct[c + 1] if c + 1 < len(ct) else np.inf
        row = {"time": _round(ct[c], 3), "heading": None if np.isnan(heading[c]) else _round(heading[c], 2),
               "speed": None if np.isnan(speed[c]) else _round(speed[c], 3)}
        mine = np.nonzero(choice_c == c)[0]
        row["latency"] = _round(choice_t[mine[0]] - ct[c], 3) if len(mine) else None
        settle = 0.0
        if not np.isnan(heading[c]):
            ok = (frame_t >= ct[c]) & (frame_t < nxt) & (np.abs(np.degrees(_wrap(psi - math.radians(heading[c]))))
                                                         <= 20)
            settle = frame_t[np.argmax(ok)] - ct[c] if np.any(ok) else None
        if settle is not None and not np.isnan(speed[c]):
            ok = (choice_t >= ct[c]) & (choice_t < nxt) & (np.abs(sp - speed[c]) <= 0.25 * max(speed[c], 1e-9))
            settle = max(settle, choice_t[np.argmax(ok)] - ct[c]) if np.any(ok) else None
        row["settle"] = _round(settle, 3)
        rows.append(row)
    return rows


# --- previews ------------------------------------------------------------------------------

def _bones(skeleton: Skeleton, body: np.ndarray):
    inside = set(body.tolist())
    return [(j.parent, n) for n, j in enumerate(skeleton.joints) if j.parent >= 0 and n in inside
            and j.parent in inside]


def draw_preview(path, g: SnappedGraph, positions, xz, junctions, fpath=None, target=None, summary=None,
                 strip: int = 8):
    """Top-down root trajectory (over the path or target, hub visits marked) and a filmstrip of poses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 9), dpi=100)
    grid = fig.add_gridspec(2, strip, height_ratios=[3, 1])
    ax = fig.add_subplot(grid[0, :])
    if fpath is not None:
        ax.plot(fpath.points[:, 0], fpath.points[:, 1], "-", color="0.6", lw=6, alpha=0.5, label="path")
    if target is not None:
        ax.plot([target[0]], [target[1]], "r*", ms=18, label="target")
        if target[2] is not None:
            h = math.radians(target[2])
            ax.annotate("", xy=(target[0] + 0.3 * g.height * math.sin(h), target[1] + 0.3 * g.height * math.cos(h)),
                        xytext=(target[0], target[1]), arrowprops={"arrowstyle": "->", "color": "r"})
    ax.plot(xz[:, 0], xz[:, 1], "-", color="C0", lw=1.5, label="root")
    j = np.asarray(junctions, dtype=np.int64)
    ax.plot(xz[j, 0], xz[j, 1], "o", color="C1", ms=4, label="hub visits")
    ax.plot(xz[:1, 0], xz[:1, 1], "g^", ms=10, label="start")
    ax.plot(xz[-1:, 0], xz[-1:, 1], "ks", ms=8, label="end")
    shown = np.linspace(0, len(xz) - 1, strip).round().astype(int)
    ax.plot(xz[shown, 0], xz[shown, 1], "x", color="C3", ms=8, label="filmstrip poses")
    for n, f in enumerate(shown):
        ax.annotate(str(n + 1), (xz[f, 0], xz[f, 1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("x (corpus units)")
    ax.set_ylabel("z (corpus units)")
    if summary:
        ax.set_title(preview_title(summary), fontsize=10)
    bones = _bones(g.skeleton, g.body)
    lo = positions[:, g.body, 1].min()
    hi = positions[:, g.body, 1].max()
    half = max(2, int(round(0.25 * g.fps)))
    for n, f in enumerate(shown):
        a = fig.add_subplot(grid[1, n])
        step = xz[min(f + half, len(xz) - 1)] - xz[max(f - half, 0)]  # the way it travels here
        ang = math.atan2(step[0], step[1]) if np.hypot(*step) > 0.02 * g.height else 0.0
        d = np.array([math.sin(ang), math.cos(ang)])  # travel direction on the floor
        p = positions[f]
        across = (p[:, 0] - xz[f, 0]) * d[0] + (p[:, 2] - xz[f, 1]) * d[1]  # seen from its left side
        a.axhline(lo, color="0.5", lw=0.8)  # the floor
        for u, v in bones:
            a.plot([across[u], across[v]], [p[u, 1], p[v, 1]], "-", color="k", lw=1)
        a.set_xlim(-0.5 * (hi - lo), 0.5 * (hi - lo))
        a.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        a.set_aspect("equal")
        a.tick_params(labelsize=6)
        if n:
            a.set_yticklabels([])
        else:
            a.set_ylabel("height (corpus units)", fontsize=7)
        a.set_xlabel("along travel", fontsize=7)
        a.set_title(f"{n + 1}: {f / g.fps:.1f} s", fontsize=8)
    fig.tight_layout()
    from .run import atomic_write_bytes
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format=image_format(path, "--preview"))
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


IMAGE_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}


def image_format(path, option: str) -> str:
    """The picture format a file name asks for (PNG or JPEG); SynthError for any other."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in IMAGE_FORMATS:
        raise SynthError(f"{option} {path}: write a .png, .jpg or .jpeg file (not {ext or 'no extension'!r})")
    return IMAGE_FORMATS[ext]


def preview_title(summary: dict) -> str:
    """The preview's title as a sentence with units."""
    m = summary.get("metrics", {})
    head = {"walk": "Random walk", "path": "Path following", "target": "Reaching a target",
            "commands": "Steering by commands"}[summary["mode"]]
    text = f"{head}: {summary['duration']:.1f} s of motion on {summary['edge_count']} edges"
    if summary["mode"] == "path":
        text += (f"; the root stays {m['mean_deviation']:.1f} units from the path on average "
                 f"({m['max_deviation']:.1f} at most); " +
                 ("the end was reached." if m["reached_end"] else f"{m['distance_left']:.0f} units of path were left."))
    elif summary["mode"] == "target":
        text += ("; the target was reached" if m["reached"] else "; the target was not reached") + \
            f", {m['final_error']:.1f} units away at the end."
    elif summary["mode"] == "walk":
        text += f", {m['distinct_edges']} of them distinct (seed {m['seed']})."
    else:
        text += "."
    return text


def gif_timing(frames: int, fps: float, want_fps: float = 15.0, max_frames: int = 600):
    """Which motion frames a GIF shows and for how long: the whole motion, at ``want_fps`` or slower so
    that it stays within ``max_frames``; GIF delays are whole centiseconds, so each delay is rounded
    from the cumulative time (no drift: the GIF ends when the motion does). (indices, delays in ms, fps)."""
    duration = (frames - 1) / fps
    rate = max(1.0, min(want_fps, (max_frames - 1) / duration)) if duration > 0 else want_fps
    times = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    if times[-1] < duration - 1e-9:
        times = np.append(times, duration)  # the last frame too: the GIF ends where the motion does
    idx = np.minimum(np.rint(times * fps).astype(int), frames - 1)
    ends = np.append(times[1:], times[-1] + 1.0 / rate)
    stamps = np.rint(np.concatenate([[0.0], ends]) * 100).astype(int)  # centiseconds
    return idx, np.maximum(np.diff(stamps), 1) * 10, rate


def draw_gif(path, g: SnappedGraph, positions, xz) -> dict:
    """An animated stick figure (oblique view following the root) of the whole motion, drawn with
    matplotlib and written with Pillow; returns the frames shown and their rate."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    idx, delays, rate = gif_timing(len(positions), g.fps)
    bones = _bones(g.skeleton, g.body)
    az, el = math.radians(35), math.radians(20)

    def project(p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        u = math.cos(az) * x - math.sin(az) * z
        w = math.sin(az) * x + math.cos(az) * z
        return np.stack([u, y * math.cos(el) + w * math.sin(el)], -1)

    scr = project(positions)
    trail = project(np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], -1))
    h = g.height
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    lines = [ax.plot([], [], "k-", lw=1.5)[0] for _ in bones]
    tr, = ax.plot([], [], "-", color="C0", lw=1, alpha=0.6)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    label = ax.set_title("")
    images = []
    total = (len(positions) - 1) / g.fps
    for f in idx:
        c = scr[f, g.motion_root]
        for ln, (a, b) in zip(lines, bones):
            ln.set_data([scr[f, a, 0], scr[f, b, 0]], [scr[f, a, 1], scr[f, b, 1]])
        tr.set_data(trail[: f + 1, 0], trail[: f + 1, 1])
        ax.set_xlim(c[0] - 0.9 * h, c[0] + 0.9 * h)
        ax.set_ylim(c[1] - 1.0 * h, c[1] + 0.8 * h)
        label.set_text(f"{f / g.fps:.2f} s of {total:.2f} s")
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        images.append(Image.open(buf).convert("RGB").quantize(16))
    plt.close(fig)
    out = io.BytesIO()
    images[0].save(out, format="GIF", save_all=True, append_images=images[1:], duration=[int(d) for d in delays],
                   loop=0)
    from .run import atomic_write_bytes

    atomic_write_bytes(path, out.getvalue())
    return {"frames": len(idx), "fps": round(rate, 4), "seconds": round(float(np.sum(delays)) / 1000, 3)}
