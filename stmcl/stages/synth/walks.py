"""Walks on the snapped graph and their synthesis; random walks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ... import floor
from ...bvh import Motion
from ...pose import PoseCodec, apply_floor_transform
from ...skeleton import forward_kinematics
from .common import _start_hub, SynthError
from .graph import SnappedGraph, root_floor_track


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
    P = floor.compose(walk.start, floor.invert(tuple(g.first_frame[walk.edges[0]])))
    out = [P]
    for a, b in zip(walk.edges[:-1], walk.edges[1:]):
        k = int(np.nonzero(g.succ[a] == b)[0][0]) if np.any(g.succ[a] == b) else None
        if k is None:
            raise SynthError(f"edge {g.edges.ids[b]} does not start where edge {g.edges.ids[a]} ends")
        P = floor.compose(P, tuple(g.succ_A[a][k]))
        out.append(P)
    return out


def synthesize(g: SnappedGraph, walk: Walk) -> Motion:
    """One Motion: the walk's clips aligned end to start, the shared hub frame written once."""
    if not walk.edges:
        raise SynthError("empty walk")
    P = placements(g, walk)
    vals: list[np.ndarray] = []
    th_parts: list[np.ndarray] = []
    x0_parts: list[np.ndarray] = []
    z0_parts: list[np.ndarray] = []
    for k, (e, T) in enumerate(zip(walk.edges, P)):
        v = g.values[e] if k == 0 else g.values[e][1:]
        vals.append(v)
        for arr, x in zip((th_parts, x0_parts, z0_parts), T):
            arr.append(np.full(len(v), float(x)))
    values = np.concatenate(vals)
    th, x0, z0 = (np.concatenate(a) for a in (th_parts, x0_parts, z0_parts))
    if walk.frames is not None:
        n = max(1, min(walk.frames, len(values)))
        values, th, x0, z0 = values[:n], th[:n], x0[:n], z0[:n]
    codec = PoseCodec(g.skeleton, g.motion_root, g.position_channels)
    parts = apply_floor_transform(codec.decode(values), th, x0, z0)
    return Motion(g.skeleton, 1.0 / g.fps, codec.encode(parts))


def root_track(g: SnappedGraph, motion: Motion):
    """Root floor positions [F, 2] and headings [F] (radians, unwrapped) of a motion."""
    p, r = forward_kinematics(motion.skeleton, motion.values, g.position_channels)
    return (*root_floor_track(p, r, g.motion_root, g.forward_axis), p)


def frames_to_path_end(g: SnappedGraph, walk: Walk, xz: np.ndarray, end) -> int:
    """How many frames of the walk's motion (root track ``xz``) to keep so that it ends where its last clip
    comes nearest the path's end point ``end``: a path is followed to its end, not past it."""
    tail = np.arange(max(0, len(xz) - int(g.frames[walk.edges[-1]])), len(xz))
    return int(tail[int(np.argmin(np.hypot(*(xz[tail] - end).T)))]) + 1


def junction_frames(g: SnappedGraph, walk: Walk) -> list[int]:
    """Output frame index of each hub visit (the frame shared by consecutive clips), start and end included."""
    out, n = [0], 0
    for e in walk.edges:
        n += int(g.frames[e]) - 1
        out.append(n)
    if walk.frames is not None:
        out = [f for f in out if f < walk.frames]
    return out


def plan_random_walk(g: SnappedGraph, seconds: float, seed: int = 0, start: int | None = None) -> Walk:
    """Uniformly among the least-used out-edges at each hub, until the walk lasts ``seconds``."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise SynthError(f"--walk: duration must be a positive number of seconds, not {seconds!r}")
    rng = np.random.default_rng(seed)
    hub = _start_hub(g, start) if start is not None else g.hubs[int(rng.integers(len(g.hubs)))]
    want = int(round(seconds * g.fps)) + 1
    used = np.zeros(len(g.edges), dtype=np.int64)
    edges: list[int] = []
    frames = 1
    while frames < want or not edges:  # one edge at least, however short the duration
        cand = g.out_edges[hub]
        low = cand[used[cand] == used[cand].min()]
        e = int(low[int(rng.integers(len(low)))])
        used[e] += 1
        edges.append(e)
        frames += int(g.frames[e]) - 1
        hub = int(g.edges.target[e])
    return Walk(edges, floor.identity(), want)
