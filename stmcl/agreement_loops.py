"""The motion agreement's inner loops, compiled (numba): a whole library's hub choice makes ~360,000 small cut
matrices and ~1.5 million single drops, each a dozen numpy calls on rows of a few hundred members when written
with numpy, which was most of graph's time (bench/NOTES.md). Each loop here is the formula of its caller in
:mod:`stmcl.agreement`, which documents what it means; tests hold them to numpy oracles."""

from __future__ import annotations

import numba
import numpy as np


def _compiled(function):
    """``numba.njit``, its machine code cached beside the module or in the user's cache; compiled once per
    process where neither can be written (a read-only install with no home)."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # numba: "cannot cache function …: no locator available"
        return numba.njit(nogil=True)(function)


@_compiled
def turned_motion(positions, clip, frames, cos, sin):  # pragma: no cover (compiled)
    """[4, F, J, 3]: each of ``frames``' centred velocity change (f−1, f, f+1), the one just before (f−2, f−1,
    f), the one just after (f, f+1, f+2) and its velocity (f−1, f+1), turned about the vertical by the angle
    whose cosine and sine are given per frame; NaN where the frame's clip (``clip`` per corpus frame) lacks
    those frames. Turned as :func:`stmcl.floor.apply_points` turns points, in its arithmetic order (the same bits)."""
    n, n_joints = positions.shape[0], positions.shape[1]
    out = np.full((4, len(frames), n_joints, 3), np.nan)
    steps = np.array([[-1, 0, 1], [-2, -1, 0], [0, 1, 2], [-1, 0, 1]])
    for i in range(len(frames)):
        f, c, s = frames[i], cos[i], sin[i]
        for k in range(4):
            a, b, e = f + steps[k, 0], f + steps[k, 1], f + steps[k, 2]
            if a < 0 or e >= n or clip[a] != clip[f] or clip[e] != clip[f]:
                continue
            for j in range(n_joints):
                if k < 3:
                    x = positions[a, j, 0] - 2.0 * positions[b, j, 0] + positions[e, j, 0]
                    y = positions[a, j, 1] - 2.0 * positions[b, j, 1] + positions[e, j, 1]
                    z = positions[a, j, 2] - 2.0 * positions[b, j, 2] + positions[e, j, 2]
                else:
                    x = (positions[e, j, 0] - positions[a, j, 0]) / 2.0
                    y = (positions[e, j, 1] - positions[a, j, 1]) / 2.0
                    z = (positions[e, j, 2] - positions[a, j, 2]) / 2.0
                out[k, i, j, 0] = c * x + s * z + 0.0
                out[k, i, j, 1] = y
                out[k, i, j, 2] = -s * x + c * z + 0.0
    return out


@_compiled
def cut_matrix(centre, half_before, v, half_after, ok, index, velocity_weight):  # pragma: no cover (compiled)
    """[A, A]: the predicted velocity jump of the cut from member index[i] (in) to member index[k] (out):
    max over joints of |c̄ − ½ before_i − ½ after_k| plus ½ · velocity_weight · |v − v̄| of each (max over
    joints), c̄ and v̄ the means over the members of ``index`` that have frames on both sides (``ok``). NaN
    where i has no frames before or k none after (a member's terms are NaN as a whole or not at all); all NaN
    where no member is ok."""
    n_members, n_joints = len(index), centre.shape[1]
    mean, mean_v, counted = np.zeros((n_joints, 3)), np.zeros((n_joints, 3)), 0
    for i in index:
        if ok[i]:
            counted += 1
            mean += centre[i]
            mean_v += v[i]
    out = np.full((n_members, n_members), np.nan)
    if counted == 0:
        return out
    mean /= counted
    mean_v /= counted
    # each member's terms gathered as [x, y, z][joint] rows (the joint loop below runs over contiguous memory)
    p, q = np.empty((n_members, 3, n_joints)), np.empty((n_members, 3, n_joints))
    off, no_before, no_after = np.empty(n_members), np.zeros(n_members, np.bool_), np.zeros(n_members, np.bool_)
    for a in range(n_members):
        i, worst = index[a], 0.0
        for j in range(n_joints):
            s = 0.0
            for x in range(3):
                p[a, x, j] = mean[j, x] - half_before[i, j, x]
                q[a, x, j] = half_after[i, j, x]
                d = v[i, j, x] - mean_v[j, x]
                s += d * d
            if s > worst:  # NaN (no velocity): counts as 0
                worst = s
        off[a] = 0.5 * velocity_weight * np.sqrt(worst)
        no_before[a], no_after[a] = np.isnan(half_before[i, 0, 0]), np.isnan(half_after[i, 0, 0])
    square = np.empty(n_joints)
    for a in range(n_members):
        if no_before[a]:
            continue  # no such cut: NaN
        for b in range(n_members):
            if no_after[b]:
                continue
            for j in range(n_joints):
                d0, d1, d2 = p[a, 0, j] - q[b, 0, j], p[a, 1, j] - q[b, 1, j], p[a, 2, j] - q[b, 2, j]
                square[j] = d0 * d0 + d1 * d1 + d2 * d2
            worst = 0.0
            for j in range(n_joints):
                if square[j] > worst:
                    worst = square[j]
            out[a, b] = np.sqrt(worst) + off[a] + off[b]
    return out


@_compiled
def worst_cuts(d):  # pragma: no cover (compiled)
    """Per member of a cut matrix ([M, M], NaN: no such cut), its worst cut in or out (0 where it has none),
    plus 1e-9 × the sum of its positive cuts in and out: of a pair's two members, the one with more bad cuts
    comes out worse by a hair (it goes first)."""
    n = len(d)
    worst, bad = np.zeros(n), np.zeros(n)
    for a in range(n):
        for b in range(n):
            c = d[a, b]
            if c > 0.0:  # NaN: no cut
                if c > worst[a]:
                    worst[a] = c
                if c > worst[b]:
                    worst[b] = c
                bad[a] += c
                bad[b] += c
    return worst + 1e-9 * bad


@_compiled
def _argmax(values, alive):  # pragma: no cover (compiled)
    """The first alive index of the largest value (numpy's argmax among the alive), or −1 where none is."""
    best, at = -np.inf, -1
    for i in range(len(values)):
        if alive[i] and (at < 0 or values[i] > best):
            best, at = values[i], i
    return at


@_compiled
def _largest_in_row(p, i, alive):  # pragma: no cover (compiled)
    """Where row i of p has its largest value among the alive columns (the first of equals; −∞ where none)."""
    at, best = -1, -np.inf
    for j in range(p.shape[1]):
        if alive[j] and (at < 0 or p[i, j] > best):
            at, best = j, p[i, j]
    return at, best


@_compiled
def peel(cuts, square, keep, first, fewest, share, bound):  # pragma: no cover (compiled)
    """The members (indices into ``cuts``) that a peeling drops, in order: ``first``, then while the worst
    member's :func:`worst_cuts` on the members still in is over ``bound`` that member (a ``keep`` member's counts
    as 0; the first of equals), until fewer than ``fewest`` are left, ``share`` of them has gone, or (``square``
    [M, M], the members' distances; empty: none) the medoid (least row sum of ``square`` over the members in)
    moved.

    Each member keeps its row's and its column's largest cut and where it lies. A drop leaves the others' values
    as upper bounds where the largest lay with the member that went (the worst member holds many rows' largest
    cut), and only a member whose bound comes out on top is searched again, until the top one is exact: the
    same choice as searching every such row, at O(M) a drop instead of O(M²)."""
    n = len(cuts)
    p = np.where(np.isnan(cuts), -np.inf, cuts)
    bad = np.maximum(p, 0.0)
    alive = np.ones(n, dtype=np.bool_)
    row_at, col_at = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    row, col = np.empty(n), np.empty(n)
    pt = p.T.copy()  # columns as rows: a column's search reads memory in order
    for i in range(n):
        row_at[i], row[i] = _largest_in_row(p, i, alive)
        col_at[i], col[i] = _largest_in_row(pt, i, alive)
    row_bad, col_bad = bad.sum(axis=1), bad.sum(axis=0)
    has_square = square.shape[0] == n and n > 0
    sums = square.sum(axis=1) if has_square else np.zeros(n)
    medoid = _argmax(-sums, alive) if has_square else -1
    dropped, w = np.empty(n, dtype=np.int64), np.empty(n)
    count, worst = 0, first
    while worst >= 0:
        k = worst
        alive[k] = False
        dropped[count] = k
        count += 1
        for i in range(n):
            row_bad[i] -= bad[i, k]
            col_bad[i] -= bad[k, i]
            if has_square:
                sums[i] -= square[i, k]
        left = n - count
        if left < fewest or left <= (1 - share) * n or (has_square and _argmax(-sums, alive) != medoid):
            break
        for i in range(n):  # worst_cuts' formula; a bound where the row's or column's largest cut has gone
            w[i] = 0.0 if keep[i] else max(max(row[i], col[i]), 0.0) + 1e-9 * row_bad[i] + 1e-9 * col_bad[i]
        while True:
            worst = _argmax(w, alive)
            if worst < 0 or keep[worst] or (alive[row_at[worst]] and alive[col_at[worst]]):
                break  # exact, and every other member's bound is below it (or equal, and later)
            if not alive[row_at[worst]]:
                row_at[worst], row[worst] = _largest_in_row(p, worst, alive)
            if not alive[col_at[worst]]:
                col_at[worst], col[worst] = _largest_in_row(pt, worst, alive)
            w[worst] = max(max(row[worst], col[worst]), 0.0) + 1e-9 * row_bad[worst] + 1e-9 * col_bad[worst]
        if worst >= 0 and w[worst] <= bound:
            worst = -1
    return dropped[:count]


@_compiled
def row_sums(square, index):  # pragma: no cover (compiled)
    """Each of ``index``'s row sums of ``square`` over the columns ``index``, added in order: the medoid's
    measure (least sum), the same bits wherever it is asked for (numpy's pairwise sums depend on the layout)."""
    out = np.zeros(len(index))
    for a in range(len(index)):
        i, total = index[a], 0.0
        for k in index:
            total += square[i, k]
        out[a] = total
    return out


@_compiled
def drop_loop(centre, half_before, v, half_after, ok, other, keep, square, medoid, alive, bound, fewest, peel_from,
              share, velocity_weight):  # pragma: no cover (compiled)
    """The members (indices into the terms') that a hub's drop loop drops around ``medoid``, in order: while the
    worst member's worst cut (:func:`worst_cuts` of :func:`cut_matrix` of the members still in; a ``keep``
    member's counts as 0) is over ``bound``, that member, one at a time; a member whose feet land or lift unlike
    the medoid's (``other``; empty: no contacts) goes before any cut is measured. Stops when the members pass,
    when fewer than ``fewest`` are left or when the medoid (least :func:`row_sums` of ``square``) moves: the
    caller then checks again from the top. From ``peel_from`` members on, the rest is a :func:`peel` of one cut
    matrix (stopping after ``share`` of them has gone).

    ``alive`` (the members still in) is updated in place. Without terms (empty arrays: the caller turns the
    members only when a cut must be measured) it returns what went so far and True where it needs them."""
    n = len(keep)
    has_feet = len(other) == n
    dropped = np.empty(n, dtype=np.int64)
    count = 0
    while True:
        index = np.flatnonzero(alive)
        feet = has_feet and other[index].any()
        if feet:
            dev = np.zeros(len(index))
            for a in range(len(index)):
                if other[index[a]]:
                    dev[a] = np.inf
            matrix = np.zeros((0, 0))
        elif len(centre) < n:
            return dropped[:count], True
        else:
            matrix = cut_matrix(centre, half_before, v, half_after, ok, index, velocity_weight)
            dev = worst_cuts(matrix)
        for a in range(len(index)):
            if keep[index[a]]:
                dev[a] = 0.0
        worst = int(np.argmax(dev))
        if dev[worst] <= bound:
            return dropped[:count], False
        if not feet and len(index) >= peel_from:
            sub = np.empty((len(index), len(index)))
            for a in range(len(index)):
                for b in range(len(index)):
                    sub[a, b] = square[index[a], index[b]]
            more = peel(matrix, sub, keep[index], worst, fewest, share, bound)
            for k in more:
                alive[index[k]] = False
                dropped[count] = index[k]
                count += 1
            return dropped[:count], False
        alive[index[worst]] = False
        dropped[count] = index[worst]
        count += 1
        if len(index) - 1 < fewest:
            return dropped[:count], False
        index = np.flatnonzero(alive)
        if index[int(np.argmin(row_sums(square, index)))] != medoid:
            return dropped[:count], False


__all__ = ["turned_motion", "cut_matrix", "drop_loop", "peel", "row_sums", "worst_cuts"]
