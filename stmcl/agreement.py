"""Whether a hub's members move alike: the predicted velocity jump of every cut between them (C1), and the
drop loop's shortcut on one cut matrix (the loops themselves compiled in :mod:`stmcl.agreement_loops`).
Frames are corpus-wide indices."""

from __future__ import annotations

import numpy as np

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
        self.positions = np.ascontiguousarray(positions, dtype=np.float64)  # [N, J, 3] body joints: motion()'s
        self.clip = clip_of_frames(clip_starts).astype(np.int64)
        self.align = align  # (rows, cols) -> θ of each col's frame onto its row's
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None  # (medoid, frames, their turned arrays): _turned
        self.velocity_weight = velocity_weight
        # [N]: a number per frame for which foot joints are planted at it and its clip neighbours (f−1, f, f+1):
        # two frames' feet land and lift alike around them where their numbers are equal
        self.feet: np.ndarray | None = None
        if contacts is not None:
            clip = self.clip
            prev = np.where(clip[np.maximum(np.arange(n) - 1, 0)] == clip, np.roll(contacts, 1), contacts)
            nxt = np.where(clip[np.minimum(np.arange(n) + 1, n - 1)] == clip, np.roll(contacts, -1), contacts)
            around = np.stack([prev, contacts, nxt], axis=1).reshape(n, -1)
            self.feet = np.unique(around, axis=0, return_inverse=True)[1].reshape(n).astype(np.int64)

    def motion(self, frames: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """[4, F, J, 3]: each frame's centred velocity change (f−1, f, f+1), the one just before (f−2, f−1, f)
        and just after (f, f+1, f+2), and its velocity; NaN where its clip lacks those frames; turned about the
        vertical by ``theta`` (per frame) where given. Computed when asked for (compiled: one pass, no
        temporaries): four such arrays for a whole library would be 0.8 GB."""
        from . import agreement_loops as loops

        frames = np.asarray(frames, dtype=np.int64)
        theta = np.zeros(len(frames)) if theta is None else np.asarray(theta, dtype=np.float64)
        return loops.turned_motion(self.positions, self.clip, frames, np.cos(theta), np.sin(theta))

    def pairs(self, members: np.ndarray, medoid: int) -> np.ndarray:
        """[M, M]: predicted velocity jump of the cut from member k (in) to member m (out); NaN
        where a clip end leaves k no frames before or m none after (no such edge)."""
        return self._cut_matrix(self._terms(*self._turned(members, medoid)), np.arange(len(members)))

    @staticmethod
    def _terms(centre, before, after, v) -> tuple:
        """What :meth:`_cut_matrix` takes of members turned into the medoid's frame, each per member (so a subset's
        are the subset of these): centre, ½ before, velocity, ½ after, and whether the member has frames on both
        sides. A member is NaN as a whole or not at all."""
        return (np.ascontiguousarray(centre), np.ascontiguousarray(0.5 * before), np.ascontiguousarray(v),
                np.ascontiguousarray(0.5 * after), ~np.isnan(centre[:, 0, 0]))

    def _cut_matrix(self, terms: tuple, index: np.ndarray) -> np.ndarray:
        """:meth:`pairs` of the members ``index`` (into the terms' members) from their :meth:`_terms`: the
        compiled loop (:func:`stmcl.agreement_loops.cut_matrix`), O(M²·J) with no [M, M, J] temporaries."""
        from . import agreement_loops as loops  # here, not at the top: numba's import is 0.4 s of every command's start

        return loops.cut_matrix(*terms, np.asarray(index, dtype=np.int64), float(self.velocity_weight))

    def most_alike(self, members: np.ndarray) -> int:
        """The most members whose feet land and lift around the hub as one another's: how many a hub of
        them can keep at most (every other member disagrees with its medoid outright)."""
        if self.feet is None or len(members) == 0:
            return len(members)
        return int(np.bincount(self.feet[members]).max())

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
        turned = self.motion(frames, self.align(np.full(len(frames), medoid), frames))  # [4, F, J, 3]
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
        if agreement.feet is not None:
            self.other = agreement.feet[members] != agreement.feet[medoid]
        self.terms: tuple | None = None  # MotionAgreement._terms of every member, once a check needs them

    def cuts(self, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self.other is not None and self.other[alive].any():
            return np.where(self.other[alive], np.inf, 0.0), None
        if self.terms is None:
            self.terms = self.agreement._terms(*self.agreement._turned(self.members, self.medoid))
        d = self.agreement._cut_matrix(self.terms, np.flatnonzero(alive))
        return worst_cuts(d), d

    NO_TERMS = (np.zeros((0, 1, 3)),) * 4 + (np.zeros(0, dtype=bool),)

    def drop_loop(self, square: np.ndarray, medoid: int, keep: np.ndarray, fewest: int, bound: float,
                  peel_from: int, share: float) -> list[int]:
        """The members (indices into ``members``) that the drop loop drops around the medoid, ``members[medoid]``,
        in order (:func:`stmcl.agreement_loops.drop_loop`: compiled; ``square``, the members' distances, decides
        when the medoid moves). The members are turned only once a cut must be measured."""
        from . import agreement_loops as loops

        other = self.other if self.other is not None else np.zeros(0, dtype=bool)
        alive, dropped = np.ones(len(self.members), dtype=bool), []
        square, keep = np.ascontiguousarray(square, dtype=np.float64), np.ascontiguousarray(keep, dtype=bool)
        while True:
            terms = self.terms if self.terms is not None else self.NO_TERMS
            went, needs_terms = loops.drop_loop(*terms, other, keep, square, int(medoid), alive, float(bound),
                                                int(fewest), int(peel_from), float(share),
                                                float(self.agreement.velocity_weight))
            dropped += went.tolist()
            if not needs_terms:
                return dropped
            self.terms = self.agreement._terms(*self.agreement._turned(self.members, self.medoid))


def worst_cuts(d: np.ndarray) -> np.ndarray:
    """Per member of a cut matrix ([M, M], NaN: no such cut), its worst cut in or out (0 where it has none);
    of a pair's two members, the one with more bad cuts comes out worse by a hair (it goes first)."""
    from . import agreement_loops as loops

    return loops.worst_cuts(np.ascontiguousarray(d, dtype=np.float64))


def peeling(cuts: np.ndarray, square: np.ndarray | None, keep: np.ndarray, first: int, fewest: int, share: float,
            bound: float) -> np.ndarray:
    """The drop loop of a large set run on one cut matrix: ``first`` goes, then again and again the member with the
    worst cut (:func:`worst_cuts` of the members still in; a ``keep`` member's, a hand-picked seed's, counts as 0)
    while that is over ``bound``, each drop O(M) instead of a new O(J·M²) motion check. Stops when fewer than
    ``fewest`` are left, ``share`` of the members has gone or (with ``square``, the members' distances) the
    medoid moves. Returns the members that went (indices into ``cuts``), in order.

    The cuts depend on the members' mean motion, which one member moves by only 1/(M − 1) of its difference;
    hub choice (:class:`stmcl.stages.hubs.HubChooser`) checks exactly after a peeling, and keeps a hub only on
    an exact check. (Stopping instead when a drop is not certain to be the exact check's, by a
    triangle-inequality bound on how far the mean moved the cuts, made no drop certain but 46 of 19,071 on a
    tenth of the library: bench/NOTES.md.)"""
    from . import agreement_loops as loops

    empty = np.zeros((0, 0))
    return loops.peel(np.ascontiguousarray(cuts, dtype=np.float64),
                      empty if square is None else np.ascontiguousarray(square, dtype=np.float64),
                      np.ascontiguousarray(keep, dtype=np.bool_), int(first), int(fewest), float(share), float(bound))


__all__ = ["VELOCITY_WEIGHT", "CutsAround", "MotionAgreement", "peeling", "worst_cuts"]
