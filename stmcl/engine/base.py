"""The engine interface: all-pairs D produced tile by tile, and alignments for pair lists.

Engines never hold an N×N matrix: ``tiles`` yields one :class:`Tile` at a time and the
consumer decides what to keep. Against itself (``b is None``) only tiles on and above the
diagonal are computed; a consumer that needs the lower part mirrors them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..clouds import Features
from ..errors import StmclError
from .minima import HALO, scan_tile

MIN_TILE = 32  # frames a side, at least: 1,620 frames in 1-frame tiles made 1.3 M tile files
DEFAULT_MEMORY_BUDGET_MIB = 512  # MiB the engine may hold for one tile's buffers (match --memory-budget)
DEFAULT_HOST_BUDGET = DEFAULT_MEMORY_BUDGET_MIB << 20  # the same in bytes


class EngineError(StmclError):
    """Bad engine input or configuration (device, budget): a user error."""


@dataclass
class Tile:
    """D over rows r0..r1 × columns c0..c1; ``core`` is the part this tile is responsible for.

    With a halo the tile extends past its core by up to ``halo`` rows and columns on each
    side (clipped to the corpus), so neighbour tests near the core's edges need no other tile.
    """

    r0: int
    r1: int
    c0: int
    c1: int
    d: np.ndarray  # [r1 - r0, c1 - c0], float32 (float64 from the float64 numpy oracle)
    core: tuple[int, int, int, int] | None = None  # (r0, r1, c0, c1) of the core; None: the whole tile

    def __post_init__(self):
        if self.core is None:
            self.core = (self.r0, self.r1, self.c0, self.c1)

    @property
    def diagonal(self) -> bool:
        assert self.core is not None  # __post_init__ set it
        return self.core[0] == self.core[2]


def tile_grid(na: int, nb: int, tile: int, symmetric: bool):
    """(r0, r1, c0, c1) row-major; symmetric keeps only c0 ≥ r0."""
    out = []
    for r0 in range(0, na, tile):
        for c0 in range(r0 if symmetric else 0, nb, tile):
            out.append((r0, min(r0 + tile, na), c0, min(c0 + tile, nb)))
    return out


def tile_side(bytes_per_pair: float, budget: int, bytes_fixed_per_row: float = 0.0, cap: int = 4096) -> int:
    """Largest multiple of 64 (≤ cap) whose square tile fits the budget."""
    if budget <= 0:
        raise EngineError(f"tile memory budget must be positive, not {budget}")
    side = cap
    while side >= 64 and side * side * bytes_per_pair + side * bytes_fixed_per_row > budget:
        side -= 64
    if side < 64:
        raise EngineError(f"tile memory budget of {budget} bytes is too small for one 64×64 tile "
                          f"(needs {int(64 * 64 * bytes_per_pair + 64 * bytes_fixed_per_row)} bytes)")
    return side


def _mirror_lower(d: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> None:
    """Where a tile holds both D(i, j) and D(j, i), keep the one computed with i < j for both.

    float32 kernels give D(i, j) and D(j, i) a few ulps apart; mirroring makes every value a
    consumer sees independent of the tiling (byte-identical outputs for any tile size) wherever the
    engine computes each value independently of the tile's shape, as the OpenCL kernels do. A BLAS
    may not: OpenBLAS's float32 GEMM rounds by matrix shape and thread split on some CPUs.
    """
    lo, hi = max(r0, c0), min(r1, c1)
    if lo + 1 < hi:
        sq = d[lo - r0:hi - r0, lo - c0:hi - c0]
        low = np.tril_indices(hi - lo, -1)
        sq[low] = sq.T[low]


def check_features(a: Features, b: Features | None):
    if b is not None and b.spec is not a.spec and (
            b.spec.window_half != a.spec.window_half
            or not np.allclose(b.spec.weights, a.spec.weights)):
        raise EngineError("both corpora must use one cloud spec (window and weights)")
    if a.count == 0 or (b is not None and b.count == 0):
        raise EngineError("a corpus has no frames")


class Engine:
    """Common driver: subclasses implement _tile(a, b, r0, r1, c0, c1) and pairs(), or override tiles()
    and scan() altogether (the OpenCL engine, which keeps tiles on the device)."""

    name = "engine"
    device = "cpu"

    def __init__(self, host_budget: int = DEFAULT_HOST_BUDGET, tile: int | None = None):
        self.host_budget = host_budget
        self.fixed_tile = tile

    def tile_size(self, a: Features) -> int:
        raise NotImplementedError

    def grid(self, a: Features, b: Features | None = None, tile: int | None = None, only=None, cores=None) -> list:
        """The tile cores ``tiles`` yields: tile_grid, or its entries at the indices ``only``, or ``cores``
        ((r0, r1, c0, c1) each, on or above the diagonal: an update's pairs of changed clips)."""
        if cores is not None:
            return [tuple(int(x) for x in core) for core in cores]
        side = tile or self.fixed_tile or self.tile_size(a)
        cores = tile_grid(a.count, (a if b is None else b).count, side, b is None)
        return cores if only is None else [cores[i] for i in only]

    def tiles(self, a: Features, b: Features | None = None, tile: int | None = None, halo: int = 0, only=None,
              cores=None):
        """Yield Tiles whose cores cover D(a, b) (upper triangle incl. diagonal when b is None);
        ``only`` (indices into the grid) computes just those tiles, in that order (resumed runs)."""
        check_features(a, b)
        symmetric = b is None
        other = a if b is None else b
        cores = self.grid(a, b, tile, only, cores)
        self._prepare(a, other)
        for core in cores:
            r0, r1 = max(core[0] - halo, 0), min(core[1] + halo, a.count)
            c0, c1 = max(core[2] - halo, 0), min(core[3] + halo, other.count)
            d = self._tile(a, other, r0, r1, c0, c1)
            if symmetric:
                _mirror_lower(d, r0, r1, c0, c1)
            yield Tile(r0, r1, c0, c1, d, core)

    def scan(self, a: Features, scan, tile: int | None = None, only=None, cores=None):
        """Yield the TileFindings (minima.TileScan: candidates, pooled overview, the tile if kept) of every
        tile of a's symmetric grid, with a one-frame halo, in grid order (or the order of ``only``).
        Here on the host from tiles(); the OpenCL engine does it on the device."""
        clip_of = scan.clip_of()
        for t in self.tiles(a, None, tile=tile, halo=HALO, only=only, cores=cores):
            yield scan_tile(t, scan, clip_of)

    def tile_count(self, a: Features, b: Features | None = None, tile: int | None = None) -> int:
        return len(self.grid(a, b, tile))

    def matrix(self, a: Features, b: Features | None = None) -> np.ndarray:
        """Whole D for small corpora and tests (mirrors the symmetric case)."""
        nb = a.count if b is None else b.count
        out = None
        for t in self.tiles(a, b):
            if out is None:
                out = np.full((a.count, nb), np.nan, dtype=t.d.dtype)
            out[t.r0:t.r1, t.c0:t.c1] = t.d
            if b is None:
                out[t.c0:t.c1, t.r0:t.r1] = t.d.T
        assert out is not None  # check_features refused an empty corpus: there was a tile
        return out

    def _prepare(self, a: Features, b: Features):
        pass

    def _tile(self, a, b, r0, r1, c0, c1):
        raise NotImplementedError

    def pairs(self, a: Features, b: Features | None, rows, cols):
        raise NotImplementedError
