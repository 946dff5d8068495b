"""What the match stage keeps of each distance tile: match candidates, overview minima, the tile itself.

Match candidates (the seed's definition): j in clip M_k is a candidate of i when D(i, j) < T and j
is a local minimum of D(i, ·) over M_k — strictly below its left neighbour, not above its right
one, neighbours inside M_k only — and, inside i's own clip, |i − j| ≥ min gap. ``minima="2d"``
takes Kovar's 2-D local minima of each clip-pair block instead (8-neighbourhood, ties broken in
raster order: strictly below earlier neighbours, not above later ones).

An engine's ``scan`` applies a :class:`TileScan` to every tile (with a one-frame halo, so the
neighbour tests at a core's edges need no other tile) and yields :class:`TileFindings`: the
OpenCL engine does it on the device (``kernels/tile_minima.cl``) and reads back only these;
:func:`scan_tile` is the same on the host, for the numpy engine and as the kernels' oracle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..frames import clip_of_frames

MINIMA = ("row", "2d")
HALO = 1


@dataclass
class Matches:
    """Pairs (i, j) of corpus frames with their D, sorted by (i, j)."""

    rows: np.ndarray  # int32 corpus frame i
    cols: np.ndarray  # int32 corpus frame j
    distance: np.ndarray  # float32 D(i, j)

    @classmethod
    def empty(cls) -> "Matches":
        return cls(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32))

    @classmethod
    def sorted(cls, rows, cols, distance) -> "Matches":
        rows, cols = np.asarray(rows, np.int32), np.asarray(cols, np.int32)
        order = np.argsort((rows.astype(np.int64) << 32) | cols.astype(np.int64))  # one key: faster than lexsort
        return cls(rows[order], cols[order], np.asarray(distance, np.float32)[order])

    @classmethod
    def concatenate(cls, parts) -> "Matches":
        parts = list(parts)
        if not parts:
            return cls.empty()
        return cls.sorted(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("rows", "cols", "distance")))

    @classmethod
    def joined(cls, parts) -> "Matches":
        """Parts already in order (sorted, each after the one before) as one Matches, without sorting again."""
        parts = list(parts)
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("rows", "cols", "distance")))

    def select(self, keep: np.ndarray) -> "Matches":
        return Matches(self.rows[keep], self.cols[keep], self.distance[keep])

    def __len__(self) -> int:
        return len(self.rows)


@dataclass(frozen=True)
class TileScan:
    """What to keep of each tile. ``pool_factor`` 0: no overview; ``keep_tile``: the whole tile too."""

    clip_starts: tuple  # corpus clip starts, len = clips + 1
    threshold: float
    min_gap: int
    minima: str = "row"
    pool_factor: int = 0
    keep_tile: bool = False

    def __post_init__(self):
        if self.minima not in MINIMA:
            raise ValueError(f"minima must be one of {', '.join(MINIMA)}, not {self.minima!r}")

    def clip_of(self) -> np.ndarray:
        return clip_of_frames(self.clip_starts)


@dataclass
class TileFindings:
    """One tile core's share: its candidates (both views of an off-diagonal tile) and overview minima."""

    core: tuple  # (r0, r1, c0, c1)
    matches: Matches
    pooled: list = field(default_factory=list)  # [(pooled-row indices, pooled-col indices, float32 minima)]
    tile: object = None  # the engine's Tile (halo included) when TileScan.keep_tile

    @property
    def diagonal(self) -> bool:
        return self.core[0] == self.core[2]


def _shift(m: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """m shifted so out[r, c] = m[r + dr, c + dc] (fill outside)."""
    out = np.full_like(m, fill)
    R, C = m.shape
    rs, re_ = max(0, -dr), min(R, R - dr)
    cs, ce = max(0, -dc), min(C, C - dc)
    if rs < re_ and cs < ce:
        out[rs:re_, cs:ce] = m[rs + dr:re_ + dr, cs + dc:ce + dc]
    return out


def local_minima(d: np.ndarray, row_frames: np.ndarray, col_frames: np.ndarray, clip_of: np.ndarray,
                 threshold: float, min_gap: int, mode: str = "row") -> np.ndarray:
    """Boolean mask of candidates in the block d[rows, cols] (global frame indices given).

    Neighbours outside d are unknown: callers pass d with a one-frame halo and keep the core.
    """
    rc, cc = clip_of[row_frames], clip_of[col_frames]
    ok = d < threshold
    same_c_left = np.concatenate([[False], cc[1:] == cc[:-1]])
    same_c_right = np.concatenate([cc[:-1] == cc[1:], [False]])
    if mode == "row":
        ok &= ~same_c_left[None, :] | (d < _shift(d, 0, -1, np.inf))
        ok &= ~same_c_right[None, :] | (d <= _shift(d, 0, 1, np.inf))
    else:
        same_r_up = np.concatenate([[False], rc[1:] == rc[:-1]])
        same_r_down = np.concatenate([rc[:-1] == rc[1:], [False]])
        rowsame = {-1: same_r_up, 0: np.ones_like(same_r_up), 1: same_r_down}
        colsame = {-1: same_c_left, 0: np.ones_like(same_c_left), 1: same_c_right}
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                valid = rowsame[dr][:, None] & colsame[dc][None, :]
                nb = _shift(d, dr, dc, np.inf)
                earlier = dr < 0 or (dr == 0 and dc < 0)
                ok &= ~valid | ((d < nb) if earlier else (d <= nb))
    same_clip = rc[:, None] == cc[None, :]
    ok &= ~same_clip | (np.abs(row_frames[:, None] - col_frames[None, :]) >= max(min_gap, 1))
    return ok


def tile_views(tile):
    """(d, row frames, col frames, core row slice, core col slice) of a Tile and, off the diagonal, of
    its transpose (the lower triangle's rows, from the upper tile)."""
    r = np.arange(tile.r0, tile.r1)
    c = np.arange(tile.c0, tile.c1)
    cr0, cr1, cc0, cc1 = tile.core
    rs = slice(cr0 - tile.r0, cr1 - tile.r0)
    cs = slice(cc0 - tile.c0, cc1 - tile.c0)
    yield tile.d, r, c, rs, cs
    if not tile.diagonal:
        yield tile.d.T, c, r, cs, rs


def pool_view(d, rows, cols, factor: int):
    """Min-pool a view d[rows × cols] by ``factor``: (pooled row indices, pooled column indices, minima)."""
    gr, gc = rows // factor, cols // factor
    rstart = np.concatenate([[0], np.nonzero(np.diff(gr))[0] + 1])
    cstart = np.concatenate([[0], np.nonzero(np.diff(gc))[0] + 1])
    pooled = np.minimum.reduceat(np.minimum.reduceat(d, rstart, axis=0), cstart, axis=1)
    return gr[rstart].astype(np.int64), gc[cstart].astype(np.int64), pooled.astype(np.float32)


def scan_tile(tile, scan: TileScan, clip_of: np.ndarray | None = None) -> TileFindings:
    """The host version of the device scan: candidates and pooled minima of one Tile's core."""
    clip_of = scan.clip_of() if clip_of is None else clip_of
    found, pooled = [], []
    for d, r, c, rs, cs in tile_views(tile):
        mask = local_minima(d, r, c, clip_of, scan.threshold, scan.min_gap, scan.minima)[rs, cs]
        ii, jj = np.nonzero(mask)
        found.append(Matches(r[rs][ii], c[cs][jj], d[rs, cs][ii, jj]))
        if scan.pool_factor:
            pooled.append(pool_view(d[rs, cs], r[rs], c[cs], scan.pool_factor))
    return TileFindings(tuple(tile.core), Matches.concatenate(found), pooled,
                        tile if scan.keep_tile else None)


def matches_from_matrix(D: np.ndarray, clip_of: np.ndarray, threshold: float, min_gap: int, mode="row") -> Matches:
    """The same definition on a whole matrix (tests, small corpora)."""
    frames = np.arange(D.shape[0])
    rows, cols = np.nonzero(local_minima(D, frames, frames, clip_of, threshold, min_gap, mode))
    return Matches(rows.astype(np.int32), cols.astype(np.int32), D[rows, cols].astype(np.float32))
