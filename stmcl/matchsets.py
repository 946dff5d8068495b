"""Match sets as a hub choice reads them: every frame's set as slices of one array, and the pair distances of
one candidate set at a time. Frames are corpus-wide indices."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .frames import clip_of_frames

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

    members: MemberLists  # members[i]: sorted corpus frames of i's set (i included); a list of arrays is made one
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
        clip_of = clip_of_frames(starts)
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
        clips = self.clip_of[m]  # ascending (the members are sorted): count where it changes
        return (int(np.count_nonzero(clips[1:] != clips[:-1])) + 1 if len(m) else 0), len(m)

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
        self.row: tuple | None = None  # (frame, frames, D, θ): the last distances_from row, which turns the members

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

    def _at(self, frames: np.ndarray) -> np.ndarray | None:
        """Where ``frames`` sit in the prepared set, or None when one is not in it."""
        n = len(self.frames)
        at = np.minimum(np.searchsorted(self.frames, frames), max(n - 1, 0))
        return at if n and np.array_equal(self.frames[at], frames) else None

    def _lookup(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        i, j = self._at(rows), self._at(cols)
        if i is not None and j is not None:
            return self.d[i, j], self.theta[i, j]
        if self.row is not None and len(rows) and np.all(rows == self.row[0]):  # a seed's members, before prepare
            frame, frames, d, theta = self.row
            at = np.minimum(np.searchsorted(frames, cols), max(len(frames) - 1, 0))
            if len(frames) and np.array_equal(frames[at], cols):
                return d[at], theta[at]
        return None

    def distance(self, rows, cols) -> np.ndarray:
        return self(rows, cols)[0]

    def distances_from(self, frame: int, frames: np.ndarray) -> np.ndarray:
        """D of ``frame`` with each of ``frames``: a lookup when prepared, else one row of products (``square_of``)."""
        rows, frames = np.full(len(frames), frame, dtype=np.int64), np.asarray(frames, dtype=np.int64)
        found = self._lookup(rows, frames)
        if found is not None:
            return found[0]
        d, theta = (tuple(x[0] for x in self.square_of(rows[:1], frames)) if self.square_of is not None
                    else tuple(self.alignments(rows, frames)[:2]))
        self.row = (frame, frames, d, theta)
        return d

    def square(self, frames: np.ndarray) -> np.ndarray | None:
        """D between every two of ``frames`` ([n, n], zero diagonal: :func:`medoid_of`'s matrix), or None
        when one is not in the prepared set."""
        if len(self.frames) == len(frames) and np.array_equal(self.frames, frames):
            return self.d  # the prepared set itself (its diagonal is zero): read, not copied
        at = self._at(frames)
        return self.d[np.ix_(at, at)] if at is not None else None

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
    from .agreement_loops import row_sums  # here: numba's import is 0.4 s of every command's start

    best = int(np.argmin(row_sums(np.ascontiguousarray(d, dtype=np.float64), np.arange(n))))  # as the drop loop sums
    return best, d[best].copy()  # a copy: a hub keeps its row, which must not keep the whole square alive


__all__ = ["MatchSets", "MemberLists", "PairMemo", "medoid_of"]
