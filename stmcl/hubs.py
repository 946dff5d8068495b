"""Hubs: which match sets become hubs of the graph, and which of their members they keep.

Greedy, as the paper: hand-picked poses first, then the remaining match set that covers the most
distinct clips (then members); a member goes when it is farther than T from its set's medoid or when
its motion disagrees with the others' (the cut through it would jump). Frames are corpus-wide indices.
"""

from __future__ import annotations

import heapq
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import floor
from .errors import RunError
from .run import read_json


class GraphError(RunError):
    """Bad graph input or a graph that cannot be built (no hubs, nothing left after pruning)."""


class MemberLists(Sequence):
    """Every frame's match set (itself included, sorted) as slices of one array: a library's hundreds of
    millions of matches as two int32 arrays, not a Python list of arrays."""

    def __init__(self, frames: np.ndarray, bounds: np.ndarray):
        self.frames, self.bounds = frames, bounds

    @classmethod
    def of(cls, lists) -> "MemberLists":
        lists = [np.asarray(m, dtype=np.int64) for m in lists]
        return cls(np.concatenate(lists) if lists else np.zeros(0, np.int64),
                   np.concatenate([[0], np.cumsum([len(m) for m in lists], dtype=np.int64)]))

    def __len__(self) -> int:
        return len(self.bounds) - 1

    def __getitem__(self, frame):
        return self.frames[self.bounds[frame]:self.bounds[frame + 1]]

    def sizes(self) -> np.ndarray:
        return np.diff(self.bounds)


@dataclass
class MatchSets:
    """Match sets of every frame of a run, in corpus frame indices."""

    members: Sequence  # members[i]: sorted corpus frames of i's match set (i included); a MemberLists
    clip_of: np.ndarray  # [N]
    clip_starts: np.ndarray  # [C + 1]

    def __post_init__(self):
        if not isinstance(self.members, MemberLists):
            self.members = MemberLists.of(self.members)

    @classmethod
    def from_matches(cls, matches: dict, clip_starts) -> "MatchSets":
        starts = np.asarray(clip_starts, dtype=np.int64)
        return cls.from_pairs(starts[matches["clip_a"]] + matches["frame_a"],
                              starts[matches["clip_b"]] + matches["frame_b"], starts)

    CHUNK = 1 << 24  # pairs checked at a time: a library's temporaries stay small beside its two arrays

    @classmethod
    def from_pairs(cls, rows: np.ndarray, cols: np.ndarray, clip_starts) -> "MatchSets":
        """From matched corpus-frame pairs (row's set holds col), as :func:`stmcl.run.read_match_frames` reads
        them: already in (row, col) order when stmcl wrote them, so sorted only when they are not. Beside the
        two arrays (read, not copied, when in order) it takes the sets' one array and chunk-sized temporaries."""
        starts = np.asarray(clip_starts, dtype=np.int64)
        n = int(starts[-1])
        rows, cols = np.asarray(rows), np.asarray(cols)
        if not cls._in_order(rows, cols):  # sort; drop repeats and a frame's pair with itself
            order = np.lexsort((cols, rows))
            rows, cols = rows[order], cols[order]
            keep = np.ones(len(rows), dtype=bool)
            keep[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
            keep &= rows != cols
            rows, cols = rows[keep], cols[keep]
        bounds = np.searchsorted(rows, np.arange(n + 1))
        before_self = np.zeros(n, dtype=np.int64)  # per row, its members before itself: where it goes in
        for lo in range(0, len(rows), cls.CHUNK):
            r, c = rows[lo:lo + cls.CHUNK], cols[lo:lo + cls.CHUNK]
            before_self += np.bincount(r[c < r], minlength=n)
        frames = np.insert(cols, bounds[:-1] + before_self, np.arange(n, dtype=cols.dtype))
        clip_of = np.repeat(np.arange(len(starts) - 1, dtype=np.int32), np.diff(starts))
        return cls(MemberLists(frames, bounds + np.arange(n + 1)), clip_of, starts)

    @classmethod
    def _in_order(cls, rows: np.ndarray, cols: np.ndarray) -> bool:
        """Whether the pairs are strictly increasing in (row, col) with no frame paired with itself."""
        for lo in range(0, len(rows), cls.CHUNK):
            hi = min(lo + cls.CHUNK + 1, len(rows))  # one pair of overlap with the next chunk
            r, c = rows[lo:hi], cols[lo:hi]
            step_row, step_col = np.diff(r), np.diff(c)
            if np.any(r == c) or not np.all((step_row > 0) | ((step_row == 0) & (step_col > 0))):
                return False
        return True

    def score(self, frame: int, available: np.ndarray | None = None) -> tuple[int, int]:
        """(distinct clips, members) of a frame's set, counting only available members."""
        m = self.members[frame]
        if available is not None:
            m = m[available[m]]
        return len(np.unique(self.clip_of[m])), len(m)

    def scores(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`score` of every frame at once, every member counted: (distinct clips [N], members [N])."""
        members = self.members
        sizes = members.sizes()
        clips = self.clip_of[members.frames]  # ascending within each set (its frames are sorted)
        change = np.ones(len(clips), dtype=bool)
        np.not_equal(clips[1:], clips[:-1], out=change[1:])
        change[members.bounds[:-1][sizes > 0]] = True  # each set's first member starts a clip
        del clips
        total = np.zeros(len(change) + 1, dtype=np.int32 if len(change) < 2**31 else np.int64)
        np.cumsum(change, out=total[1:])
        return total[members.bounds[1:]] - total[members.bounds[:-1]], sizes


@dataclass
class Hub:
    id: int
    seed: int  # the frame whose match set it is
    members: np.ndarray  # corpus frames
    medoid: int
    distance_to_medoid: np.ndarray
    outliers: list = field(default_factory=list)  # [(frame, distance to the medoid, reason)] dropped
    by_hand: bool = False
    splits_long_edge: bool = False  # added inside an edge that was too long (two members suffice)
    joins_components: int = 0  # members added to join strongly connected components (HubChooser.join_components)


class PairMemo:
    """D and θ of every pair of one frame set, from one ``square_of(frames)`` call (matrix products) or else a
    few large calls of ``alignments(rows, cols)``.

    Choosing a hub asks for pairs of the same candidate set again and again (the seed's closeness, the
    medoid after each dropped member, the motion check's rotations), a few hundred at a time; each small
    call pays the window loop's fixed cost, which made those calls most of graph's time on a library.
    :meth:`prepare` computes the whole set once; a call whose frames all lie in it is a lookup (D is
    symmetric and θ antisymmetric in the pair), any other is computed. Lookups equal direct calls to float
    rounding (~1e-15 relative), as direct calls of different batch sizes equal each other (BLAS's dot
    products); graph.json came out byte-identical on the shared corpora and a tenth of the library.
    """

    CHUNK = 1 << 17  # pairs per alignments call: its temporaries are [pairs, joints] float64

    def __init__(self, alignments, square_of=None):
        self.alignments = alignments
        self.square_of = square_of  # frames → (D, θ) of every two of them, [n, n] each, when there is a faster way
        self.frames = np.zeros(0, dtype=np.int64)
        self.d = self.theta = np.zeros((0, 0))

    def prepare(self, frames) -> None:
        f = np.unique(np.asarray(frames, dtype=np.int64))
        if self.square_of is not None:
            self.frames, (self.d, self.theta) = f, self.square_of(f)
            np.fill_diagonal(self.d, 0.0)  # a frame's distance to itself, which rounding leaves at ~1e-16
            return
        n = len(f)
        ii, jj = np.triu_indices(n)  # the diagonal too: a frame's pair with itself is asked for
        d, theta = np.zeros(len(ii)), np.zeros(len(ii))
        for lo in range(0, len(ii), self.CHUNK):
            part = slice(lo, lo + self.CHUNK)
            d[part], theta[part] = self.alignments(f[ii[part]], f[jj[part]])[:2]
        self.frames, self.d, self.theta = f, np.zeros((n, n)), np.zeros((n, n))
        self.d[ii, jj] = self.d[jj, ii] = d
        self.theta[ii, jj], self.theta[jj, ii] = theta, -theta
        np.fill_diagonal(self.d, 0.0)

    def __call__(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """(D, θ) of the pairs (rows[k], cols[k]), corpus frames."""
        rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
        found = self._lookup(rows, cols)
        return found if found is not None else tuple(self.alignments(rows, cols)[:2])

    def _lookup(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        n = len(self.frames)
        if n:
            i = np.minimum(np.searchsorted(self.frames, rows), n - 1)
            j = np.minimum(np.searchsorted(self.frames, cols), n - 1)
            if np.array_equal(self.frames[i], rows) and np.array_equal(self.frames[j], cols):
                return self.d[i, j], self.theta[i, j]
        return None

    def distance(self, rows, cols) -> np.ndarray:
        return self(rows, cols)[0]

    def distances_from(self, frame: int, frames: np.ndarray) -> np.ndarray:
        """D of ``frame`` with each of ``frames``: a lookup when prepared, else one row of products (``square_of``)."""
        rows, frames = np.full(len(frames), frame, dtype=np.int64), np.asarray(frames, dtype=np.int64)
        found = self._lookup(rows, frames)
        if found is not None:
            return found[0]
        if self.square_of is not None:
            return self.square_of(rows[:1], frames)[0][0]
        return self.alignments(rows, frames)[0]

    def square(self, frames: np.ndarray) -> np.ndarray | None:
        """D between every two of ``frames`` ([n, n], zero diagonal: :func:`medoid_of`'s matrix), or None
        when one is not in the prepared set."""
        n = len(self.frames)
        if n == len(frames) and np.array_equal(self.frames, frames):
            return self.d  # the prepared set itself (its diagonal is zero): read, not copied
        at = np.minimum(np.searchsorted(self.frames, frames), max(n - 1, 0))
        if not n or not np.array_equal(self.frames[at], frames):
            return None
        return self.d[np.ix_(at, at)]

    def rotation(self, rows, cols) -> np.ndarray:
        return self(rows, cols)[1]


def medoid_of(frames: np.ndarray, distance, square: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Index (into frames) of the member with the least total distance to the others, and its row;
    ``square``: their distances, when known (:meth:`PairMemo.square`)."""
    n = len(frames)
    if n == 1:
        return 0, np.zeros(1)
    d = square
    if d is None:
        ii, jj = np.triu_indices(n, 1)
        d = np.zeros((n, n))
        d[ii, jj] = distance(frames[ii], frames[jj])
        d[jj, ii] = d[ii, jj]
    best = int(np.argmin(d.sum(axis=1)))
    return best, d[best].copy()  # a copy: a hub keeps its row, which must not keep the whole square alive


VELOCITY_WEIGHT = 3.0  # × 1 / window: what a member's velocity difference costs a cut (MotionAgreement)


class MotionAgreement:
    """Whether a hub's members can be cut into each other C1: the predicted velocity jump per cut.

    Snapping gives every edge at a hub the members' mean centred velocity change ā (frames
    f−1, f, f+1, brought into the medoid's frame); an in-edge from member k meets it with its own
    velocity change a⁻ₖ just before (f−2, f−1, f), an out-edge from member m with a⁺ₘ just after
    (f, f+1, f+2). The cut's velocity jump (the difference of the one-sided velocities) is then
    about |ā − ½(a⁻ₖ + a⁺ₘ)| — zero for members that move alike, even through a change of
    acceleration, and large where a member's own motion jumps (a foot strike) or moves unlike the
    others. Velocities count too: the displacement map takes a member's velocity to the common one
    within a fraction of an edge, and does so through joint rotations, which bend a fast limb's path;
    each side adds ½ · ``velocity_weight`` · |v − v̄| (velocity_weight = VELOCITY_WEIGHT / window, 3
    by measurement: bench/NOTES.md). Max over body joints.

    With ``contacts`` (per frame, which foot joints are planted, as `stmcl snap` pins them; not for
    runs matched with --no-same-contacts), a member whose feet land or lift at other frames around
    the hub (f−1, f, f+1) than the medoid's disagrees outright: the hub frames are shared by every
    edge, so a foot that one member has down and another still moving cannot be still in both.
    """

    def __init__(self, positions: np.ndarray, clip_starts: np.ndarray, align, velocity_weight: float = 0.0,
                 contacts: np.ndarray | None = None):
        n = len(positions)
        self.positions = positions  # [N, J, 3] body joints; each frame's motion terms come from it when asked for
        self.clip = np.searchsorted(clip_starts, np.arange(n), side="right") - 1
        self.align = align  # (rows, cols) -> θ of each col's frame onto its row's
        self._last = None  # (medoid, frames, their turned arrays): see _turned
        self.velocity_weight = velocity_weight
        self.contacts = None  # [N, 3]: the planted foot joints of each frame's clip neighbours and its own
        if contacts is not None:
            clip = self.clip
            prev = np.where(clip[np.maximum(np.arange(n) - 1, 0)] == clip, np.roll(contacts, 1), contacts)
            nxt = np.where(clip[np.minimum(np.arange(n) + 1, n - 1)] == clip, np.roll(contacts, -1), contacts)
            self.contacts = np.stack([prev, contacts, nxt], axis=1)

    def motion(self, frames: np.ndarray) -> np.ndarray:
        """[4, F, J, 3]: each frame's centred velocity change (f−1, f, f+1), the one just before (f−2, f−1, f)
        and just after (f, f+1, f+2), and its velocity; NaN where its clip lacks those frames. Computed when
        asked for: four such arrays for a whole library would be 0.8 GB."""
        p, clip, n = self.positions, self.clip, len(self.positions)
        frames = np.asarray(frames, dtype=np.int64)
        out = np.full((4, len(frames)) + p.shape[1:], np.nan)
        for k, (a, b, c) in enumerate(((-1, 0, 1), (-2, -1, 0), (0, 1, 2))):
            ok = (frames + a >= 0) & (frames + c < n)
            f = frames[ok]
            ok[ok] = (clip[f + a] == clip[f]) & (clip[f + c] == clip[f])
            f = frames[ok]
            out[k, ok] = p[f + a] - 2 * p[f + b] + p[f + c]
            if k == 0:
                out[3, ok] = (p[f + 1] - p[f - 1]) / 2
        return out

    JOINT_AT_A_TIME = 256  # members from which pairs() takes the joints' products one at a time (memory)

    def pairs(self, members: np.ndarray, medoid: int) -> np.ndarray:
        """[M, M]: predicted velocity jump of the cut from member k (in) to member m (out); NaN
        where a clip end leaves k no frames before or m none after (no such edge)."""

        return self._cut_matrix(*self._terms(*self._turned(members, medoid)))

    @staticmethod
    def _terms(centre, before, after, v) -> tuple:
        """What :meth:`_cut_matrix` takes of members turned into the medoid's frame, each per member (so a subset's
        are the subset of these): centre, ½ before, velocity, the out-side product terms [J, M, 5] (−2q, 1, |q|²)
        with q = ½ after, and whether the member has frames on both sides."""
        q = (0.5 * after).transpose(1, 0, 2)
        rhs = np.concatenate([-2 * q, np.ones(q.shape[:2] + (1,)), (q * q).sum(axis=2, keepdims=True)], axis=2)
        return centre, 0.5 * before, v, rhs, ~np.isnan(centre[:, 0, 0])  # a member is NaN as a whole or not at all

    def _cut_matrix(self, centre, half_before, v, rhs, ok) -> np.ndarray:
        """:meth:`pairs` from the members' :meth:`_terms`."""
        if not ok.any():
            return np.full((len(centre), len(centre)), np.nan)
        mean, mean_v = centre[ok].mean(axis=0), v[ok].mean(axis=0)  # = nanmean to the bit, without its copies
        # |p_k − q_m|² per joint with p = mean − ½ before, q = ½ after, as |p|² + |q|² − 2 p·q: one batched
        # matrix product [J, M, 5] @ [J, 5, M] of (p, |p|², 1) and (−2q, 1, |q|²) instead of an [M, M, J, 3]
        # difference (most of graph's time) or a product plus two [J, M, M] sums (5× slower at M = 100)
        p = (mean - half_before).transpose(1, 0, 2)
        lhs = np.concatenate([p, (p * p).sum(axis=2, keepdims=True), np.ones(p.shape[:2] + (1,))], axis=2)
        if len(centre) < self.JOINT_AT_A_TIME:
            square = (lhs @ rhs.transpose(0, 2, 1)).max(axis=0)
        else:  # the same products a joint at a time: [M, M], not [J, M, M] (1.6 GB at M = 3,000)
            square = lhs[0] @ rhs[0].T
            for j in range(1, len(lhs)):
                np.maximum(square, lhs[j] @ rhs[j].T, out=square)
        jump = np.sqrt(np.maximum(square, 0.0))
        dv = v - mean_v
        off = np.sqrt((dv * dv).sum(axis=2)).max(axis=1)  # = np.linalg.norm's, to the bit, without its checks
        off = 0.5 * self.velocity_weight * np.where(np.isnan(off), 0.0, off)
        return jump + off[:, None] + off[None, :]

    def most_alike(self, members: np.ndarray) -> int:
        """The most members whose feet land and lift around the hub as one another's: how many a hub of
        them can keep at most (every other member disagrees with its medoid outright)."""
        if self.contacts is None or len(members) == 0:
            return len(members)
        return int(np.unique(self.contacts[members].reshape(len(members), -1), axis=0, return_counts=True)[1].max())

    def _turned(self, members: np.ndarray, medoid: int) -> list[np.ndarray]:
        """centre, before, after and velocity of each member, turned into the medoid's frame. The last
        set's are kept: a hub drops its disagreeing members one at a time, mostly around one medoid."""
        last = self._last
        if last is not None and last[0] == medoid:
            frames = last[1]
            at = np.minimum(np.searchsorted(frames, members), len(frames) - 1)
            if np.array_equal(frames[at], members):
                return list(last[2][:, at])
        frames = np.unique(members)
        th, zero = self.align(np.full(len(frames), medoid), frames), np.zeros(len(frames))
        turned = floor.apply_points((th[None], zero[None], zero[None]), self.motion(frames))  # [4, F, J, 3]
        self._last = (medoid, frames, turned)
        return list(turned[:, np.searchsorted(frames, members)])

    def __call__(self, members: np.ndarray, medoid: int) -> np.ndarray:
        """Per member: its worst cut, in or out, with any member (0 where it has none); infinite for a
        member whose feet land or lift at other frames around the hub than the medoid's."""
        return self.cuts(members, medoid)[0]

    def cuts(self, members: np.ndarray, medoid: int) -> tuple[np.ndarray, np.ndarray | None]:
        """What :meth:`__call__` returns, and the cut matrix it comes from (:meth:`pairs`; None where feet
        disagree, which no cut decides)."""
        if self.contacts is not None:
            other = np.any(self.contacts[members] != self.contacts[medoid], axis=1)
            if np.any(other):
                return np.where(other, np.inf, 0.0), None
        d = self.pairs(members, medoid)
        return worst_cuts(d), d

    def around(self, members: np.ndarray, medoid: int) -> "CutsAround":
        """:meth:`cuts` of any subset of ``members`` around one medoid, each from the same turned terms."""
        return CutsAround(self, members, medoid)


class CutsAround:
    """A drop loop's cuts while its medoid stays: the members' motion terms are turned once, and each check of
    the members still in (``alive``) is :meth:`MotionAgreement.cuts` of them, to the bit."""

    def __init__(self, agreement: MotionAgreement, members: np.ndarray, medoid: int):
        self.agreement, self.members, self.medoid = agreement, members, medoid
        self.other = None  # members whose feet land or lift around the hub unlike the medoid's
        if agreement.contacts is not None:
            self.other = np.any(agreement.contacts[members] != agreement.contacts[medoid], axis=1)
        self.terms = None  # MotionAgreement._terms of every member, once a check needs them

    def cuts(self, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self.other is not None and self.other[alive].any():
            return np.where(self.other[alive], np.inf, 0.0), None
        if self.terms is None:
            self.terms = self.agreement._terms(*self.agreement._turned(self.members, self.medoid))
        centre, half_before, v, rhs, ok = self.terms
        d = self.agreement._cut_matrix(centre[alive], half_before[alive], v[alive], rhs[:, alive], ok[alive])
        return worst_cuts(d), d


def worst_cuts(d: np.ndarray) -> np.ndarray:
    """Per member of a cut matrix ([M, M], NaN: no such cut), its worst cut in or out (0 where it has none);
    of a pair's two members, the one with more bad cuts comes out worse by a hair (it goes first)."""
    if np.all(np.isnan(d)):
        return np.zeros(len(d))
    d = np.where(np.isnan(d), -np.inf, d)
    worst = np.maximum(d.max(axis=1), d.max(axis=0))
    bad = np.maximum(d, 0)
    return np.maximum(worst, 0.0) + 1e-9 * bad.sum(axis=1) + 1e-9 * bad.sum(axis=0)


class Peeling:
    """The drop loop of a large set, run on one cut matrix: the member with the worst cut goes, again and again,
    each step O(M) (the rows and columns whose worst cut was with it are searched again) instead of a new
    O(J·M²) motion check. The cuts depend on the members' mean motion, which one member moves by only
    1/(M − 1) of its difference; :meth:`HubChooser.make` stops a peeling (and checks exactly) when the medoid
    changes or a share of the members has gone, and keeps a hub only on an exact check. (Stopping instead when a
    drop is not certain to be the exact check's, by a triangle-inequality bound on how far the mean moved the
    cuts, made no drop certain but 46 of 19,071 on a tenth of the library: bench/NOTES.md.)"""

    def __init__(self, cuts: np.ndarray, square: np.ndarray | None, keep: np.ndarray):
        p = np.where(np.isnan(cuts), -np.inf, cuts)
        self.cuts, self.square = p, square  # square: the members' distances (for the medoid), or None: none kept
        self.bad = np.maximum(p, 0.0)
        self.alive = np.ones(len(p), dtype=bool)
        self.keep = keep  # members never dropped (a hand-picked seed): their worst counts as 0
        self.row_at, self.col_at = p.argmax(axis=1), p.argmax(axis=0)
        self.row, self.col = p[np.arange(len(p)), self.row_at], p[self.col_at, np.arange(len(p))]
        self.row_bad, self.col_bad = self.bad.sum(axis=1), self.bad.sum(axis=0)
        self.sums = square.sum(axis=1) if square is not None else None

    def worst(self) -> np.ndarray:
        """:func:`worst_cuts` of the members still in (−∞ for those gone)."""
        w = np.maximum(np.maximum(self.row, self.col), 0.0) + 1e-9 * self.row_bad + 1e-9 * self.col_bad
        w[self.keep] = 0.0
        return np.where(self.alive, w, -np.inf)

    def medoid(self) -> int | None:
        return int(np.argmin(np.where(self.alive, self.sums, np.inf))) if self.sums is not None else None

    def drop(self, k: int) -> None:
        p = self.cuts
        self.alive[k] = False
        p[k, :] = p[:, k] = -np.inf
        self.row_bad -= self.bad[:, k]
        self.col_bad -= self.bad[k, :]
        if self.sums is not None:
            self.sums -= self.square[:, k]
        rows = np.nonzero(self.alive & (self.row_at == k))[0]
        if len(rows):
            self.row_at[rows] = p[rows].argmax(axis=1)
            self.row[rows] = p[rows, self.row_at[rows]]
        cols = np.nonzero(self.alive & (self.col_at == k))[0]
        if len(cols):
            self.col_at[cols] = p[:, cols].argmax(axis=0)
            self.col[cols] = p[self.col_at[cols], cols]


def block_frames(frames: np.ndarray, clip_of: np.ndarray, clip_starts: np.ndarray, gap: int) -> np.ndarray:
    """Every frame within the min gap of one of ``frames`` in the same clip."""
    out = []
    for f in frames:
        c = clip_of[f]
        lo, hi = max(clip_starts[c], f - gap + 1), min(clip_starts[c + 1], f + gap)
        out.append(np.arange(lo, hi))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def one_per_neighbourhood(members: np.ndarray, closeness: np.ndarray, seed: int, clip_of: np.ndarray,
                          gap: int) -> np.ndarray:
    """The members kept when each goes that lies within the min gap of an earlier one in its clip, in the order
    seed first, then closest to it (then frame): sorted. Only members with a clip neighbour within the gap can
    go, so only those are walked in that order (a set's members are mostly alone in their neighbourhoods)."""
    m = np.asarray(members, dtype=np.int64)
    if len(m) < 2:
        return m
    clip = clip_of[m]  # m is sorted, so each clip's members are neighbours in it
    near = (np.diff(m) < gap) & (clip[1:] == clip[:-1])
    crowded = np.zeros(len(m), dtype=bool)
    crowded[1:] |= near
    crowded[:-1] |= near
    if not crowded.any():
        return m
    keep = ~crowded
    kept: dict = {}  # clip → its crowded members kept so far
    order = np.lexsort((m, closeness, m != seed))
    for k in order[crowded[order]]:
        same_clip = kept.setdefault(int(clip[k]), [])
        if all(abs(int(m[k]) - f) >= gap for f in same_clip):
            same_clip.append(int(m[k]))
            keep[k] = True
    return m[keep]


class HubChooser:
    """Greedy hubs: hand-picked first, then the best remaining match set (distinct clips, then members);
    then, for responsive graphs, extra hubs inside edges that are too long (:meth:`split_long_edges`).

    A member already taken (or within the min gap of a taken member in its clip) is not
    available; members farther than T from the set's medoid are dropped unless keep_outliers, and
    so, one at a time, is the member whose motion disagrees most with the others
    (``disagreement(members, medoid)``, see :class:`MotionAgreement`) while that exceeds ``motion_bound``.
    ``memo``, a :class:`PairMemo` of ``distance``'s alignments when given, computes each candidate set's
    pairs at once.
    """

    def __init__(self, sets: MatchSets, distance, threshold: float, gap: int, keep_outliers: bool = False,
                 disagreement=None, motion_bound: float = float("inf"), memo: PairMemo | None = None):
        self.sets, self.distance, self.threshold, self.gap = sets, distance, threshold, gap
        self.keep_outliers, self.disagreement, self.motion_bound = keep_outliers, disagreement, motion_bound
        self.memo = memo
        self.available = np.ones(len(sets.members), dtype=bool)
        self.hubs: list[Hub] = []

    # Sets of at least PEEL_FROM members drop their disagreeing members by a Peeling of one cut matrix, checked
    # again exactly once PEEL_SHARE of them have gone, the medoid moved, or it passes: the one-at-a-time loop
    # costs O(J·M³) for a set that fails, which on a whole library's sets of a thousand members was graph's time.
    # They must first agree around their seed (_agree_around), before their pair table.
    PEEL_FROM = 64
    PEEL_SHARE = 0.25

    def make(self, seed: int, hand: bool, min_members: int) -> Hub | None:
        """The hub of seed's match set (available members only), or None when too few members stay."""
        sets, gap, available, distance = self.sets, self.gap, self.available, self.distance
        m = sets.members[seed]
        m = m[available[m]]
        if not available[seed]:
            return None
        most_alike = getattr(self.disagreement, "most_alike", None)
        feet_decide = (most_alike is not None and not hand and not self.keep_outliers
                       and np.isfinite(self.motion_bound))
        if feet_decide and most_alike(m) < min_members:
            return None  # as below, before the set's pair table: the members only go from here
        closeness = (self.memo.distances_from(seed, m) if self.memo is not None
                     else distance(np.full(len(m), seed), m))
        m = one_per_neighbourhood(m, closeness, seed, sets.clip_of, gap)
        outliers = []
        if feet_decide and most_alike(m) < min_members:
            return None  # every member left must land and lift its feet as the medoid does: too few can
        peels = feet_decide and hasattr(self.disagreement, "cuts")
        if peels and len(m) >= self.PEEL_FROM and not self._agree_around(m, seed, min_members):
            return None
        if self.memo is not None:
            self.memo.prepare(m)

        def motion(m, medoid):  # each member's worst cut, and the cut matrix where the cuts decide
            if self.disagreement is None or len(m) <= 1:
                return np.zeros(len(m)), None
            cuts = getattr(self.disagreement, "cuts", None)
            dev, matrix = cuts(m, medoid) if cuts is not None else (self.disagreement(m, medoid), None)
            dev[hand & (m == seed)] = 0.0
            return dev, matrix

        fewest = 1 if hand else min_members
        while True:  # drop members farther than T from the medoid until none is (a hand-picked seed stays)
            if len(m) < fewest:
                return None  # what remains would be dropped below anyway: stop dropping
            square = self.memo.square(m) if self.memo is not None else None
            mi, row = medoid_of(m, distance, square)
            far = (row > self.threshold) & ~(hand & (m == seed))
            if self.keep_outliers:
                outliers = [(int(f), float(d), "distance") for f, d in zip(m[far], row[far])]
                outliers += [(int(f), float(d), "motion") for f, d, x in zip(m, row, motion(m, m[mi])[0])
                             if x > self.motion_bound]
                break
            if far.any():
                outliers += [(int(f), float(d), "distance") for f, d in zip(m[far], row[far])]
                m = m[~far]
                continue
            if square is not None and hasattr(self.disagreement, "around") and len(m) > 1:
                dropped = self._drop_around(m, mi, square, hand & (m == seed), fewest)
                if not dropped:
                    break
                outliers += [(int(m[k]), float(row[k]), "motion") for k in dropped]
                m = np.delete(m, dropped)
                continue
            dev, matrix = motion(m, m[mi])
            worst = int(np.argmax(dev))
            if dev[worst] <= self.motion_bound:
                break
            if matrix is None or square is None or len(m) < self.PEEL_FROM:
                outliers.append((int(m[worst]), float(row[worst]), "motion"))
                m = np.delete(m, worst)
                continue
            dropped = self._peel(matrix, square, hand & (m == seed), worst, fewest)
            outliers += [(int(m[k]), float(row[k]), "motion") for k in dropped]
            m = np.delete(m, dropped)
        if len(m) < fewest:
            return None
        return Hub(len(self.hubs), int(seed), m, int(m[mi]), row, outliers, hand)

    def _drop_around(self, m: np.ndarray, mi: int, square: np.ndarray, keep: np.ndarray, fewest: int) -> list[int]:
        """The members (indices into m) that the drop loop of :meth:`make` drops, in order, while the medoid m[mi]
        stays: each check from the same turned terms (:class:`CutsAround`), the medoid from the members'
        distances (``square``) after each drop, the same decisions to the bit at a fraction of a full pass's
        cost. Empty when the members pass; it stops where the medoid moves or fewer than ``fewest`` are left
        (the caller then checks again from the top), or after a peeling (a large set: :meth:`_peel`)."""
        around, alive, dropped = self.disagreement.around(m, int(m[mi])), np.ones(len(m), dtype=bool), []
        while True:
            dev, matrix = around.cuts(alive)
            dev[keep[alive]] = 0.0
            worst = int(np.argmax(dev))
            if dev[worst] <= self.motion_bound:
                return dropped
            index = np.flatnonzero(alive)
            if matrix is not None and len(index) >= self.PEEL_FROM:
                sub = square if len(index) == len(m) else square[np.ix_(alive, alive)]
                return dropped + list(index[self._peel(matrix, sub, keep[alive], worst, fewest)])
            alive[index[worst]] = False
            dropped.append(int(index[worst]))
            if len(index) - 1 < fewest:
                return dropped
            if np.flatnonzero(alive)[np.argmin(square[np.ix_(alive, alive)].sum(axis=1))] != mi:
                return dropped  # as medoid_of finds it: argmin of the row sums of the members' square

    def _peel(self, matrix: np.ndarray, square: np.ndarray | None, keep: np.ndarray, worst: int,
              fewest: int) -> list[int]:
        """The members (indices into the cut matrix's) that go, in order: ``worst``, then the worst by the matrix
        (:class:`Peeling`) while it is over the bound, until fewer than ``fewest`` are left, PEEL_SHARE of them
        has gone or (with ``square``, the members' distances) the medoid moves: then the caller checks exactly."""
        peel = Peeling(matrix, square, keep)
        first, dropped, start = peel.medoid(), [], len(matrix)
        while worst is not None:
            peel.drop(worst)
            dropped.append(worst)
            left = len(matrix) - len(dropped)
            if left < fewest or left <= (1 - self.PEEL_SHARE) * start or peel.medoid() != first:
                break
            dev = peel.worst()
            worst = int(np.argmax(dev)) if dev.max() > self.motion_bound else None
        return dropped

    def _agree_around(self, m: np.ndarray, seed: int, min_members: int) -> bool:
        """Whether min_members of a large set can move alike around its seed (the drop loop below, with the seed
        standing in for the medoid and the members that plant their feet as it does): a set that cannot is
        dropped before its pair table, O(n²) alignments, which on a whole library was most of a failing set's
        cost. The seed matched every member, so it is near the medoid, and a medoid turns the members by about
        one rotation more, which moves no member's cuts against the others'."""
        feet = self.disagreement.contacts
        same = m[np.all((feet[m] == feet[seed]).reshape(len(m), -1), axis=1)] if feet is not None else m
        if len(same) < min_members:
            return True  # the seed's feet are not the set's: the exact loop decides
        while len(same) >= min_members:
            dev, matrix = self.disagreement.cuts(same, seed)
            worst = int(np.argmax(dev))
            if dev[worst] <= self.motion_bound:
                return True
            same = np.delete(same, self._peel(matrix, None, np.zeros(len(same), dtype=bool), worst, min_members))
        return False

    def take(self, hub: Hub) -> None:
        self.hubs.append(hub)
        self.available[hub.members] = False
        self.available[block_frames(hub.members, self.sets.clip_of, self.sets.clip_starts, self.gap)] = False

    def choose(self, min_members: int = 3, max_hubs: int | None = None, by_hand: list[int] | None = None,
               hubs_only: bool = False, progress=None) -> list[Hub]:
        """Hand-picked hubs, then (unless hubs_only) greedy ones until no set of min_members is left;
        ``progress(steps, length)`` wraps the greedy steps (one per candidate set taken from the queue)."""
        sets, available = self.sets, self.available
        for seed in by_hand or []:
            if not available[seed]:
                raise GraphError(f"hand-picked hub at corpus frame {seed} lies within the min gap of an earlier "
                                 "hub's member; pick poses farther apart")
            self.take(self.make(seed, True, min_members))
        if hubs_only:
            return self.hubs
        clips, counts = sets.scores()
        heap = [(-int(c), -int(k), int(f)) for f, (c, k) in enumerate(zip(clips, counts)) if k >= min_members]
        heapq.heapify(heap)
        steps = self._greedy(heap, min_members, max_hubs)
        for _ in progress(steps, len(heap)) if progress is not None else steps:
            pass
        return self.hubs

    def _greedy(self, heap: list, min_members: int, max_hubs: int | None):
        """The greedy hubs from the queue of (−clips, −members, frame), best first; yields after each step."""
        sets, available = self.sets, self.available
        while heap and (max_hubs is None or len(self.hubs) < max_hubs):
            neg_clips, neg_count, f = heapq.heappop(heap)
            yield f
            if not available[f]:
                continue
            clips, count = sets.score(f, available)
            if (clips, count) != (-neg_clips, -neg_count):  # stale score: requeue with the current one
                if count >= min_members:
                    heapq.heappush(heap, (-clips, -count, f))
                continue
            hub = self.make(f, False, min_members)
            if hub is None:
                available[f] = False
                continue
            self.take(hub)

    def split_long_edges(self, max_frames: int, max_hubs: int | None = None, min_members: int = 2) -> int:
        """Extra hubs inside edges longer than max_frames, longest edge first: at the frame of the edge whose
        available match set is best (distinct clips, then members; then nearest the middle), at least the
        min gap from the edge's ends. Two members suffice (``--min-members`` is for the greedy hubs): such a
        hub joins its clip to another one, so the character can leave the long clip there. Returns how many."""
        sets, gap = self.sets, max(self.gap, 1)
        added, tried = 0, np.zeros(len(sets.members), dtype=bool)
        while max_hubs is None or len(self.hubs) < max_hubs:
            edges = build_edges(self.hubs, sets.clip_of, sets.clip_starts)
            long = sorted((e for e in edges if e.end - e.start > max_frames), key=lambda e: (e.start - e.end, e.clip))
            hub = None
            for e in long:
                c0 = int(sets.clip_starts[e.clip])
                inside = np.arange(c0 + e.start + gap, c0 + e.end - gap + 1)
                inside = inside[self.available[inside] & ~tried[inside]]
                middle = c0 + (e.start + e.end) / 2
                scored = sorted((*(-x for x in sets.score(int(f), self.available)), abs(f - middle), int(f))
                                for f in inside)
                for neg_clips, neg_count, _, f in scored:
                    if -neg_count < min_members:
                        continue  # sorted by clips first: a later frame may still have members enough
                    tried[f] = True
                    hub = self.make(f, False, min_members)
                    if hub is not None:
                        break
                if hub is not None:
                    break
            if hub is None:
                return added
            hub.splits_long_edge = True
            self.take(hub)
            added += 1
        return added

    JOIN_TRIES = 64  # candidates tried per component and join (each a motion-agreement check)

    def join_components(self, max_frames: int | None = None) -> int:
        """Join strongly connected components: a hub of one gets a member inside an edge of another, at a
        frame that matched one of its members (it is in that member's match set), lies within T of its
        medoid, is available (the min gap from every hub frame) and moves like its members (the rules every
        member meets). That member splits the other component's edge, so each reaches the other and they
        become one. The first component (most frames) is joined with the others, the largest first; edges
        longer than ``max_frames`` count for nothing (pruning drops them). Returns how many members joined."""
        sets, added, rejected = self.sets, 0, set()  # rejected: (hub, frame) pairs whose motion disagreed
        while True:
            edges = [e for e in build_edges(self.hubs, sets.clip_of, sets.clip_starts)
                     if max_frames is None or e.end - e.start <= max_frames]
            components = strong_components(len(self.hubs), edges)
            if len(components) < 2 or not self._join_one(components, edges, rejected):
                return added
            added += 1

    def _join_one(self, components: list, edges: list, rejected: set) -> bool:
        """Add the best joining member to a hub (see join_components); False when no candidate passes."""
        sets, available = self.sets, self.available
        inside = np.full(len(sets.members), -1, dtype=np.int64)  # frame → the component whose edge holds it
        by_id = {e.id: e for e in edges}
        comp_of = np.full(len(self.hubs), -1, dtype=np.int64)
        for n, c in enumerate(components):
            comp_of[list(c.hubs)] = n
            for i in c.edges:
                e = by_id[i]
                c0 = int(sets.clip_starts[e.clip])
                inside[c0 + e.start + 1:c0 + e.end] = n
        hubs, frames = [], []
        for hub in self.hubs:
            k = int(comp_of[hub.id])
            if k < 0:
                continue
            near = np.unique(np.concatenate([sets.members[f] for f in hub.members]))
            near = near[available[near] & (inside[near] >= 0) & (inside[near] != k)]
            near = near[(inside[near] == 0) | (k == 0)]  # every join involves the first component
            hubs += [hub.id] * len(near)
            frames.append(near)
        if not hubs:
            return False
        hubs, frames = np.array(hubs), np.concatenate(frames)
        d = np.asarray(self.distance(np.array([self.hubs[i].medoid for i in hubs]), frames), dtype=np.float64)
        other = np.maximum(comp_of[hubs], inside[frames])  # the component joined to the first
        order = [i for i in np.lexsort((frames, d, other)) if d[i] <= self.threshold
                 and (int(hubs[i]), int(frames[i])) not in rejected]
        tries = Counter()
        for i in order:
            if tries[other[i]] >= self.JOIN_TRIES:
                continue
            tries[other[i]] += 1
            hub, g = self.hubs[int(hubs[i])], int(frames[i])
            members = np.append(hub.members, g)
            if (not self.keep_outliers and self.disagreement is not None
                    and float(np.max(self.disagreement(members, hub.medoid))) > self.motion_bound):
                rejected.add((hub.id, g))
                continue
            keep = np.argsort(members)
            hub.members = members[keep]
            hub.distance_to_medoid = np.append(hub.distance_to_medoid, d[i])[keep]
            hub.joins_components += 1
            available[g] = False
            available[block_frames(np.array([g]), sets.clip_of, sets.clip_starts, self.gap)] = False
            return True
        return False


def choose_hubs(sets: MatchSets, distance, threshold: float, gap: int, min_members: int = 3,
                max_hubs: int | None = None, by_hand: list[int] | None = None, hubs_only: bool = False,
                keep_outliers: bool = False, disagreement=None, motion_bound: float = float("inf")) -> list[Hub]:
    """:meth:`HubChooser.choose` in one call (no long-edge splitting)."""
    chooser = HubChooser(sets, distance, threshold, gap, keep_outliers, disagreement, motion_bound)
    return chooser.choose(min_members, max_hubs, by_hand, hubs_only)


def suggest(sets: MatchSets, count: int, gap: int, min_members: int = 1) -> list[int]:
    """The best candidate frames (distinct clips, then members), none within the min gap of an earlier one's members."""
    clips, sizes = sets.scores()
    scored = np.lexsort((np.arange(len(clips)), -sizes, -clips))
    out, seen = [], np.zeros(len(sets.members), dtype=bool)
    for f in scored:
        if len(out) >= count or sizes[f] < min_members:
            break
        if seen[f]:
            continue
        out.append(int(f))
        seen[block_frames(sets.members[f], sets.clip_of, sets.clip_starts, gap)] = True
    return out


@dataclass
class Edge:
    id: int
    source: int  # hub id
    target: int
    clip: int
    start: int  # frame in clip
    end: int


def build_edges(hubs: list[Hub], clip_of: np.ndarray, clip_starts: np.ndarray) -> list[Edge]:
    """Consecutive hub frames along each clip → directed edges (self-loops included)."""
    hub_of = {}
    for h in hubs:
        for f in h.members:
            hub_of[int(f)] = h.id
    frames = np.array(sorted(hub_of), dtype=np.int64)
    edges = []
    for a, b in zip(frames[:-1], frames[1:]):
        if clip_of[a] != clip_of[b]:
            continue
        c = int(clip_of[a])
        edges.append(Edge(len(edges), hub_of[int(a)], hub_of[int(b)], c, int(a - clip_starts[c]),
                          int(b - clip_starts[c])))
    return edges


@dataclass(frozen=True)
class Component:
    """A strongly connected component of the hub graph with at least one edge inside it."""

    hubs: frozenset  # hub ids
    edges: tuple  # ids of the edges inside it (both ends in hubs)
    frames: int  # frames those edges carry: what a character can play inside it

    @property
    def key(self) -> tuple:
        """The one kept by default comes first: most frames (what the user has), then hubs, edges."""
        return (self.frames, len(self.hubs), len(self.edges), -min(self.hubs))


def strong_components(hub_count: int, edges: list[Edge]) -> list[Component]:
    """Every strongly connected component that has an edge inside, the default one first (``Component.key``)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if not edges:
        return []
    src = np.array([e.source for e in edges])
    dst = np.array([e.target for e in edges])
    g = coo_matrix((np.ones(len(edges)), (src, dst)), shape=(hub_count, hub_count)).tocsr()
    _, labels = connected_components(g, directed=True, connection="strong")
    inner: dict[int, list[Edge]] = {}
    for e in edges:
        if labels[e.source] == labels[e.target]:
            inner.setdefault(int(labels[e.source]), []).append(e)
    found = [Component(frozenset(np.nonzero(labels == lab)[0].tolist()), tuple(e.id for e in inside),
                       sum(e.end - e.start for e in inside)) for lab, inside in inner.items()]
    return sorted(found, key=lambda c: c.key, reverse=True)


def parse_hubs_file(path, clip_names: list[str], clip_frames: list[int], fps: float, clip_starts) -> list[int]:
    """Hand-picked poses → corpus frames. Entries: {"clip": name, "frame": n} or {"clip": name, "time": s}."""
    data = read_json(path, GraphError, f"--hubs {path}")
    if isinstance(data, dict) and "hubs" in data:
        data = data["hubs"]
    if not isinstance(data, list):
        raise GraphError(f"--hubs {path}: expected a list of {{\"clip\": name, \"frame\": n | \"time\": s}}")
    index = {n: i for i, n in enumerate(clip_names)}
    out = []
    for n, entry in enumerate(data):
        if not isinstance(entry, dict) or "clip" not in entry or ("frame" in entry) == ("time" in entry):
            raise GraphError(f"--hubs {path}: entry {n} must be {{\"clip\": name, \"frame\": n}} or "
                             f"{{\"clip\": name, \"time\": seconds}}, not {entry!r}")
        clip = entry["clip"]
        if clip not in index:
            raise GraphError(f"--hubs {path}: entry {n}: no clip named {clip!r} in this run")
        c = index[clip]
        frames = clip_frames[c]
        value = entry.get("frame", entry.get("time"))
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise GraphError(f"--hubs {path}: entry {n}: frame/time must be a finite number, not {value!r}")
        if "frame" in entry:
            if float(value) != int(value):
                raise GraphError(f"--hubs {path}: entry {n}: frame {value!r} is not a whole number")
            frame = int(value)
            ok = 0 <= frame < frames
        else:  # a time picks the nearest frame; the last frame covers half a frame past it
            ok = 0 <= value <= (frames - 0.5) / fps
            frame = min(int(round(value * fps)), frames - 1)
        if not ok:
            what = f"frame {value}" if "frame" in entry else f"time {value} s"
            raise GraphError(f"--hubs {path}: entry {n}: {what} is not in clip {clip!r} "
                             f"(frames 0–{frames - 1}, times 0–{(frames - 1) / fps:.3f} s)")
        out.append(int(clip_starts[c] + frame))
    return out


__all__ = ["Edge", "GraphError", "Hub", "HubChooser", "MatchSets", "MemberLists", "MotionAgreement", "PairMemo",
           "build_edges", "choose_hubs", "medoid_of", "parse_hubs_file", "suggest", "worst_cuts"]
