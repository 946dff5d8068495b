"""Path following: a floor polyline and the beam search over edge sequences that walks it."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ... import floor
from .common import (MAX_PATH_POINTS, _backtrack, _dedup, _expand_all, _nth_in_group, _start_hub, _wrap,
                     read_points_csv, SynthError)
from .graph import SnappedGraph
from .walks import Walk

DEFAULT_BEAM = 192  # path search: states kept per level (synth --beam)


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


def read_path_csv(path) -> np.ndarray:
    pts, header = read_points_csv(path, 2, "--path")
    if header is not None and header != ["x", "z"]:
        raise SynthError(f"--path {path}: header must be 'x,z', not {','.join(header)!r}")
    return check_path(pts, f"--path {path}")


def check_path(pts: np.ndarray, where: str) -> np.ndarray:
    """``pts`` [N, 2] (x, z) if they make a path: two points or more, at most MAX_PATH_POINTS, some length."""
    if len(pts) < 2:
        raise SynthError(f"{where}: a path needs at least two points (x,z rows)")
    if len(pts) > MAX_PATH_POINTS:
        raise SynthError(f"{where}: {len(pts):,} points; a path may have at most {MAX_PATH_POINTS:,}")
    if np.sum(np.hypot(*np.diff(pts, axis=0).T)) <= 0:
        raise SynthError(f"{where}: all points are the same; the path has no length")
    return pts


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
    beam: int = DEFAULT_BEAM
    sample_seconds: float = 1 / 6
    window: float = 0.5  # heights of path behind the progress compared with (four times that ahead)
    spacing: float = 0.1  # heights between the path points the search compares with
    time_weight: float = 0.01
    end_tol: float = 0.25
    per_bin: int | None = None  # states kept per quarter height of progress (default beam / 12)
    max_seconds: float | None = None
    deadline: float | None = None  # time.monotonic() at which the search stops with the best walk so far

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

    def _progress(self, xz, e, s0, cost0, q, sp, offs):
        """Progress index and cost so far [N, K] at each sample of the children's edges ``e`` placed at
        ``xz`` [N, K, 2] (sample 0: the previous edge's end), from progress ``s0`` and cost ``cost0``, along
        the path points ``q``, ``sp`` apart.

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
        per_point = sp / max(self.g.typical_speed, 1e-9) / hgt ** 2  # seconds per path point
        qx, qz = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
        cols = np.arange(len(offs))
        for k in range(1, K):
            act = np.nonzero(valid[:, k])[0]  # the children whose edge still runs at sample k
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
        levels, stopped = 0, False
        while len(frontier["t"]):
            if self.deadline is not None and time.monotonic() > self.deadline:
                stopped = True
                break
            levels += 1
            p, e, M = _expand_all(g, frontier)
            W = np.stack(floor.compose(tuple(frontier["W"][p].T), tuple(M.T)), -1)
            xz = floor.apply_xz(tuple(W.T), self.xz[e])  # [N, K, 2]
            prog, run_cost = self._progress(xz, e, frontier["sidx"][p], frontier["cost"][p], q, sp, offs)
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
            lead = int(np.lexsort((cost, -sidx))[0])
            if far is None or (sidx[lead], -cost[lead]) > far[:2]:
                far = (int(sidx[lead]), -float(cost[lead]), _backtrack(frontiers, int(p[lead]), int(e[lead]))[0])
            rank = cost + self.time_weight * (t + (L - path.s[sidx]) / v)
            live = np.nonzero((t < max_t) & (sidx < nq - 1) & (rank < (np.inf if goal is None else goal[0])))[0]
            if not len(live):
                break
            Wend = np.stack(floor.compose(tuple(W[live].T), tuple(g.disp[e[live]].T)), -1)
            key = np.stack([g.edges.target[e[live]], np.round(Wend[:, 1] / cq), np.round(Wend[:, 2] / cq),
                            np.round(_wrap(Wend[:, 0]) / ca), sidx[live] // sbin], -1)
            live = live[_dedup(key, rank[live], len(live))]  # best first, one per key
            crowd = _nth_in_group(sidx[live] // sbin) >= self.per_bin  # a stretch of the path already has its share
            live = live[np.argsort(crowd, kind="stable")]  # those first, then the best of the rest
            keep = live[:self.beam]
            frontier = {"last": e[keep], "W": W[keep], "t": t[keep], "hub": g.edges.target[e[keep]], "parent": p[keep],
                        "sidx": sidx[keep], "cost": cost[keep]}
            frontiers.append(frontier)
        edges = goal[1] if goal is not None else (far[2] if far is not None else [])
        return Walk(edges, tuple(W0)), {"levels": levels, "reached_in_search": goal is not None,
                                        "stopped_at_plan_limit": stopped,
                                        "start_hub": int(g.edges.source[edges[0]]) if edges else None,
                                        "time_cap": round(max_t, 3), "beam": self.beam}



def path_progress(xz: np.ndarray, path: FloorPath, height: float) -> dict:
    """How much of ``path`` a root track ``xz`` walked: each path point's distance to the track (``cover``),
    the length left from the first point the track did not pass within half a body height, the end
    error, and ``reached`` (end within half a body height, nothing left)."""
    from scipy.spatial import cKDTree  # scipy.spatial: ~0.3 s to import, only for --path

    cover = cKDTree(xz).query(path.q)[0]
    near = 0.5 * height
    missed = np.nonzero(cover > near)[0]
    left = float(path.length - path.s[missed[0]]) if len(missed) else 0.0
    end_error = float(np.hypot(*(xz[-1] - path.points[-1])))
    return {"cover": cover, "left": left, "end_error": end_error, "reached": end_error <= near and left == 0.0}


def plan_path(g: SnappedGraph, path: FloorPath, start: int | None = None, beam: int = DEFAULT_BEAM,
              deadline: float | None = None) -> tuple[Walk, dict]:
    """The walk :class:`PathSearch` finds for ``path`` (from hub ``start``, or from any hub) with a beam of
    ``beam`` states (wider: closer to the path, slower; planning time grows about linearly); at ``deadline``
    (time.monotonic()) the best walk so far."""
    return PathSearch(g, beam=beam, deadline=deadline).plan(path, start)


def shape_paths(height: float) -> dict:
    """Test paths for path following (issue 13's), scaled with the body (a 1.7 m body: a circle of 3 m radius, a zigzag with 90°
    corners every 3 m, a spiral out to 6 m, a figure eight 6 m wide, a U-turn of 1.5 m radius)."""
    u = height / 170.0
    t = np.linspace(0, 2 * np.pi, 121)
    spiral = np.linspace(0, 4 * np.pi, 250)
    arc = np.linspace(0, np.pi, 41)
    return {"circle 3 m": np.stack([300 * np.sin(t), 300 - 300 * np.cos(t)], -1) * u,
            "zigzag 90°": np.array([[0, 0], [0, 300], [300, 300], [300, 600], [0, 600], [0, 900]], float) * u,
            "spiral": np.stack([(100 + 40 * spiral) * np.sin(spiral), (100 + 40 * spiral) * np.cos(spiral)], -1) * u,
            "figure eight": np.stack([300 * np.sin(t), 300 * np.sin(t) * np.cos(t)], -1) * u,
            "U-turn": np.concatenate([[[0, 0], [0, 500]], np.stack([150 - 150 * np.cos(arc), 500 + 150 * np.sin(arc)],
                                                                    -1), [[300, 0]]]) * u}
