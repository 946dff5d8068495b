"""Whether a hub's members move alike: the predicted velocity jump of every cut between them (C1), and the
drop loop's shortcuts on one cut matrix. Frames are corpus-wide indices."""

from __future__ import annotations

import numpy as np

from . import floor
from .frames import clip_of_frames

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
        self.clip = clip_of_frames(clip_starts)
        self.align = align  # (rows, cols) -> θ of each col's frame onto its row's
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None  # (medoid, frames, their turned arrays): _turned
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
        return CutsAround(self, members, medoid).cuts(np.ones(len(members), dtype=bool))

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
        self.terms: tuple | None = None  # MotionAgreement._terms of every member, once a check needs them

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
    1/(M − 1) of its difference; :meth:`HubChooser._peel` stops a peeling (and checks exactly) when the medoid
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
            assert self.square is not None  # sums come from it
            self.sums -= self.square[:, k]
        rows = np.nonzero(self.alive & (self.row_at == k))[0]
        if len(rows):
            self.row_at[rows] = p[rows].argmax(axis=1)
            self.row[rows] = p[rows, self.row_at[rows]]
        cols = np.nonzero(self.alive & (self.col_at == k))[0]
        if len(cols):
            self.col_at[cols] = p[:, cols].argmax(axis=0)
            self.col[cols] = p[self.col_at[cols], cols]


__all__ = ["VELOCITY_WEIGHT", "CutsAround", "MotionAgreement", "Peeling", "worst_cuts"]
