"""Reaching a target: the earliest frame within tolerance, by a level-by-level beam search."""

from __future__ import annotations

import math
import time

import numpy as np

from ... import floor
from .common import _backtrack, _dedup, _expand_all, _start_hub, _wrap, check_motion_seconds, SynthError
from .graph import SnappedGraph
from .walks import Walk, walk_frames


def plan_target(g: SnappedGraph, target, heading_deg=None, start: int | None = None, tolerance=None,
                heading_tolerance_deg: float = 15.0, beam: int = 256, max_seconds: float | None = None,
                deadline: float | None = None):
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
    check_motion_seconds(dist0 / max(g.typical_speed, 1e-9),
                         f"--target {dist0:.4g} away at the graph's typical speed {g.typical_speed:.4g}/s")
    max_t = max_seconds or (3.0 * dist0 / max(g.typical_speed, 1e-9) + 10.0)
    lxz, lh, lok = _padded_tracks(g)
    frame_t = np.arange(lxz.shape[1]) / g.fps
    hubs = [_start_hub(g, start)] if start is not None else list(g.hubs)
    n0 = len(hubs)
    frontier = {"last": np.full(n0, -1), "W": np.zeros((n0, 3)), "t": np.zeros(n0), "hub": np.array(hubs),
                "parent": np.full(n0, -1)}
    frontiers = [frontier]
    best_goal, goal_walk = np.inf, None
    best_err, err_walk = np.inf, None
    vmax = max(g.max_speed, 1e-9)
    q = g.height * 0.08
    levels, stopped = 0, False
    while len(frontier["t"]) and levels < 10_000:
        if deadline is not None and time.monotonic() > deadline:
            stopped = True
            break
        levels += 1
        p, e, M = _expand_all(g, frontier)
        W = np.stack(floor.compose(tuple(frontier["W"][p].T), tuple(M.T)), -1)
        xz = floor.apply_xz(tuple(W.T), lxz[e])  # [N, Fmax, 2]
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
        Wend = np.stack(floor.compose(tuple(W.T), tuple(g.disp[e].T)), -1)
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
        key = np.stack([g.edges.target[e[live]], np.round(W[live, 1] / q), np.round(W[live, 2] / q),
                        np.round(_wrap(W[live, 0]) / np.radians(8))], -1)
        keep = live[_dedup(key, f, beam)]
        frontier = {"last": e[keep], "W": W[keep], "t": t[keep], "hub": g.edges.target[e[keep]], "parent": p[keep]}
        frontiers.append(frontier)
    found = goal_walk is not None
    # neither: no level ran (--plan-limit was over before the first), so the start pose, one frame
    seq, col = goal_walk or err_walk or ([int(g.out_edges[hubs[0]][0])], 0)
    frames = walk_frames(g, seq[:-1]) + col if len(seq) > 1 else col + 1
    return Walk(seq, floor.identity(), max(int(frames), 1)), {
        "reached": found, "tolerance": tol, "heading_tolerance_deg": heading_tolerance_deg,
        "start_hub": int(g.edges.source[seq[0]]), "time_cap": round(max_t, 3), "levels": levels,
        "stopped_at_plan_limit": stopped}


def _padded_tracks(g: SnappedGraph):
    """Every edge's root track (x, z and heading in its start frame) padded with its last frame to the longest
    edge's length, and which frames are real: [E, Fmax, 2], [E, Fmax], [E, Fmax] bool."""
    Fmax, E = int(g.frames.max()), len(g.edges)
    lxz, lh, lok = np.zeros((E, Fmax, 2)), np.zeros((E, Fmax)), np.zeros((E, Fmax), dtype=bool)
    for e in range(E):
        f = g.frames[e]
        lxz[e, :f], lxz[e, f:] = g.local_xz[e], g.local_xz[e][-1]
        lh[e, :f], lh[e, f:] = g.local_heading[e], g.local_heading[e][-1]
        lok[e, :f] = True
    return lxz, lh, lok


def parse_target(text):
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise SynthError(f"--target must be X,Z or X,Z,HEADING_DEG, not {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise SynthError(f"--target must be numbers X,Z[,HEADING_DEG], not {text!r}") from None
    return checked_target(vals, repr(text))


def checked_target(vals: list[float], shown: str) -> tuple:
    """(x, z, heading° or None) of 2 or 3 finite numbers; ``shown``: the value as given, for the message."""
    if len(vals) not in (2, 3):
        raise SynthError(f"--target must be X,Z or X,Z,HEADING_DEG, not {shown}")
    if not all(math.isfinite(v) for v in vals):
        raise SynthError(f"--target values must be finite, not {shown}")
    return vals[0], vals[1], (vals[2] if len(vals) == 3 else None)
