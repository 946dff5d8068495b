"""The distance stage's tiles: the unit of work, its result, resume, and the order-free merge.

:func:`compute_tiles` is the one call: it reuses the tiles a crashed run left in ``RUN/.tiles``,
computes the missing ones (in this process, or on the cluster of a :class:`stmcl.cluster.open_client`)
and merges everything into a :class:`Merger`. The unit of work is one core tile of the symmetric
grid (with a one-frame halo, so the minimum tests near its edges need no other tile); the
engine's ``scan`` reduces it where it is computed (on the OpenCL device: only the candidates
and the pooled overview come back) and :func:`tile_result` makes it a :class:`TileResult`: the
tile's candidates (both views), its min-pooled overview pieces and, with images "all", its
clip-pair image pieces (core values only, never a whole matrix). Results are merged independently
of the order they finish in (candidates are sorted, image pieces are disjoint, the overview is a
minimum), so outputs are byte-identical however the tiles were scheduled.

Resume: every finished tile is written to ``RUN/.tiles/<key>/`` (:class:`TileStore`), one file
per tile with a SHA-256 of its payload, by an atomic rename; ``key`` hashes the corpus contents
and every parameter that affects a tile's values. A rerun of the same command reuses every valid
tile file and computes only the missing ones; a finished run deletes ``RUN/.tiles``.

Nothing here imports Dask or :mod:`stmcl.cluster`: a cluster comes in as an object with
``describe``, ``warm_workers`` and ``compute`` (an entered ``open_client``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._version import __version__
from .engine.base import tile_grid
from .engine.minima import HALO, Matches, TileScan, tile_views
from .frames import clip_of_frames
from .images import clip_pair_pieces
from .inputs import checked_input
from .run import atomic_write_bytes

log = logging.getLogger("stmcl")

TILE_FORMAT = 2  # 2: int32 frames, raw arrays behind a JSON header
TILE_MAGIC = b"STMCL-TILE\x01\n"
TILES_DIR = ".tiles"


# --- the task unit ----------------------------------------------------------------------------

@dataclass(frozen=True)
class TileJob:
    """Everything a tile needs besides the features: small, pickles cheaply to every task."""

    engine: tuple  # (name, device, host_budget): how a worker builds its engine
    side: int
    frames: int
    clip_starts: tuple  # corpus clip starts, len = clips + 1
    threshold: float
    min_gap: int
    minima: str
    images: str  # "all", "overview" or "none"
    overview_factor: int
    halo: int = HALO
    core_list: tuple | None = None  # explicit cores (an update's pairs of changed clips); None: the whole grid

    def cores(self) -> list[tuple[int, int, int, int]]:
        if self.core_list is not None:
            return list(self.core_list)
        return tile_grid(self.frames, self.frames, self.side, True)

    def pairs(self) -> int:
        """How many distinct frame pairs (i ≤ j) the cores compute."""
        return sum((r1 - r0) * (r1 - r0 + 1) // 2 if r0 == c0 else (r1 - r0) * (c1 - c0)
                   for r0, r1, c0, c1 in self.cores())

    def scan(self) -> TileScan:
        """What each tile keeps: candidates; the pooled overview unless images are off; the whole tile
        (for the clip-pair images) only with images "all"."""
        return TileScan(self.clip_starts, self.threshold, self.min_gap, self.minima,
                        self.overview_factor if self.images != "none" else 0, self.images == "all")


@dataclass
class TileResult:
    """One core tile's share of the outputs."""

    index: int
    rows: np.ndarray  # matches found in the core (both views), sorted by (row, col)
    cols: np.ndarray
    d: np.ndarray  # float32
    overview: list = field(default_factory=list)  # [(pooled-row indices, pooled-col indices, float32 minima)]
    blocks: list = field(default_factory=list)  # [(clip a, clip b, row0, col0 in the block, float32 values)]

    def to_bytes(self) -> bytes:
        """A JSON header (index, block positions, every array's dtype and shape) and the arrays' raw bytes
        (no compression, no per-array CRC: the store's SHA-256 covers them)."""
        arrays = [self.rows.astype(np.int32), self.cols.astype(np.int32), self.d.astype(np.float32)]
        for gr, gc, v in self.overview:
            arrays += [np.asarray(gr, np.int64), np.asarray(gc, np.int64), np.asarray(v, np.float32)]
        arrays += [np.asarray(v, np.float32) for *_, v in self.blocks]
        header = json.dumps({"index": int(self.index), "overview": len(self.overview),
                             "blocks": [[int(x) for x in at] for *at, _ in self.blocks],
                             "arrays": [[a.dtype.str, list(a.shape)] for a in arrays]}).encode()
        return b"".join([len(header).to_bytes(8, "little"), header] + [np.ascontiguousarray(a).tobytes() for a in arrays])

    @classmethod
    def from_bytes(cls, data: bytes) -> "TileResult":
        size = int.from_bytes(data[:8], "little")
        head = json.loads(data[8:8 + size])
        arrays: list[Any] = []  # Any: the first three fill rows, cols and d
        at = 8 + size
        for dtype, shape in head["arrays"]:
            n = int(np.prod(shape)) * np.dtype(dtype).itemsize
            if at + n > len(data):
                raise ValueError("tile data shorter than its header says")
            arrays.append(np.frombuffer(data, dtype=dtype, count=int(np.prod(shape)), offset=at).reshape(shape))
            at += n
        if at != len(data):
            raise ValueError("tile data longer than its header says")
        k = 3 + 3 * head["overview"]
        out = cls(int(head["index"]), *arrays[:3])
        out.overview = [tuple(arrays[3 + 3 * i:6 + 3 * i]) for i in range(head["overview"])]
        out.blocks = [(*at_, v) for at_, v in zip(head["blocks"], arrays[k:])]
        return out


def tile_result(found, job: TileJob, index: int) -> TileResult:
    """A TileResult from one tile's TileFindings: its candidates, overview minima and clip-pair pieces."""
    m = found.matches
    res = TileResult(index, m.rows, m.cols, m.distance, list(found.pooled))
    if found.tile is not None:
        starts = np.asarray(job.clip_starts, dtype=np.int64)
        clip_of = clip_of_frames(job.clip_starts)
        for d, r, c, rs, cs in tile_views(found.tile):
            res.blocks += clip_pair_pieces(d[rs, cs], r[rs], c[cs], clip_of, starts)
    return res


def compute_tiles(engine, features, job: TileJob, store: "TileStore", merger: "Merger", cluster=None,
                  progress=None, timings: dict | None = None) -> dict:
    """Every tile of ``job`` into ``merger``: the valid ones saved in ``store`` reused, the others computed
    on ``engine`` (this process) or on ``cluster`` (an entered :class:`stmcl.cluster.open_client`), each
    saved as it comes.
    Return {"reused", "computed", "cluster"} (the cluster's description, None here); ``timings`` gains
    tiles_reused, cluster_engines and distances (seconds)."""
    timings = {} if timings is None else timings
    count = len(job.cores())
    t = time.perf_counter()
    missing = []
    for index in range(count):
        res = store.load(index)
        if res is None:
            missing.append(index)
        else:
            merger.add(res)
    timings["tiles_reused"] = time.perf_counter() - t
    if count - len(missing):
        log.info("%d of %d tiles reused from %s, %d to compute", count - len(missing), count, store.folder,
                 len(missing))
    info = None
    if cluster is not None and missing:
        t = time.perf_counter()
        info = dict(cluster.describe(), devices=sorted(set(cluster.warm_workers(job).values())))
        timings["cluster_engines"] = time.perf_counter() - t
    t = time.perf_counter()
    if cluster is not None:
        results = cluster.compute(job, features, missing)
    else:
        results = (tile_result(found, job, index) for index, found in stream_tiles(engine, features, job, missing))
    for res in (progress(results, len(missing)) if progress else results):
        store.save(res)
        merger.add(res)
    timings["distances"] = time.perf_counter() - t
    if merger.count != count:
        raise RuntimeError(f"{count - merger.count} of {count} tiles missing after the distance stage")
    return {"reused": count - len(missing), "computed": len(missing), "cluster": info}


def stream_tiles(engine, features, job: TileJob, indices):
    """(index, TileFindings) for the listed core indices of the grid, in the order given (all of them,
    or the missing ones of a resumed run), from the engine's own scan."""
    indices = list(indices)
    cores = job.cores()
    found = engine.scan(features, job.scan(), tile=job.side, cores=[cores[i] for i in indices])
    yield from zip(indices, found)


# --- merging ---------------------------------------------------------------------------------

class _Band:
    """One band's matches as they arrive, in chunks of at most CHUNK that are filled in turn (the first ones
    smaller, for small runs), rows kept as 16-bit offsets into the band: 10 bytes a match where the tiles'
    arrays took 12 and their heap more (a library's 283,000 tiles' small arrays stayed in the heap when freed),
    and at most one part-filled chunk per band, where arrays grown by doubling held up to twice their
    matches and a third copy while growing (4.9 GiB on the whole library)."""

    CHUNK = 1 << 18

    def __init__(self, first_row: int):
        self.first, self.n = first_row, 0
        self.chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.fill = 0  # entries used in the last chunk

    def append(self, rows, cols, d) -> None:
        at = 0
        while at < len(rows):
            if not self.chunks or self.fill == len(self.chunks[-1][0]):
                size = min(self.CHUNK, 4096 << len(self.chunks))
                self.chunks.append((np.empty(size, np.uint16), np.empty(size, np.int32), np.empty(size, np.float32)))
                self.fill = 0
            r, c, v = self.chunks[-1]
            take = min(len(r) - self.fill, len(rows) - at)
            r[self.fill:self.fill + take] = rows[at:at + take] - self.first
            c[self.fill:self.fill + take], v[self.fill:self.fill + take] = cols[at:at + take], d[at:at + take]
            self.fill, at = self.fill + take, at + take
        self.n += len(rows)

    def matches(self) -> Matches:
        """The band's matches sorted by (row, column)."""
        used = [len(r) for r, _, _ in self.chunks[:-1]] + [self.fill]
        rows = np.concatenate([r[:k] for (r, _, _), k in zip(self.chunks, used)]).astype(np.int32) + self.first
        cols = np.concatenate([c[:k] for (_, c, _), k in zip(self.chunks, used)])
        d = np.concatenate([v[:k] for (_, _, v), k in zip(self.chunks, used)])
        self.chunks = []
        return Matches.sorted(rows, cols, d)


class Merger:
    """Puts tile results into the outputs; independent of the order results arrive in.

    Matches are kept per band of BAND_ROWS rows as tiles arrive (a tile's two views fall into two bands), so
    that :meth:`sorted_bands` sorts one band at a time and lets it go once written: a whole library's 188 M
    matches then take their bands' chunks (:class:`_Band`) and one sorted band more, not the tiles' arrays, a
    concatenated copy, a sort key and its order at once (10 GiB), nor a sorted copy of all of them (2.3 GB)."""

    BAND_ROWS = 1 << 14  # ≤ 65,536: a row's offset in its band fits 16 bits

    def __init__(self, job: TileJob, blocks=None, overview=None, keep=None):
        self.job, self.blocks, self.overview = job, blocks, overview
        self.keep = keep  # (rows, cols) → which of those matches to keep (None: all)
        self._seen: set[int] = set()
        self._bands: dict[int, _Band] = {}

    def add(self, res: TileResult) -> None:
        if res.index in self._seen:
            return  # a tile computed twice (a retried task): identical, keep one
        self._seen.add(res.index)
        self.add_found(res.rows, res.cols, res.d)
        if self.overview is not None:
            for gr, gc, v in res.overview:
                self.overview.add_pooled(gr, gc, v)
        if self.blocks is not None and self.job.images == "all":
            for piece in res.blocks:
                self.blocks.add_piece(*piece)

    def add_found(self, rows, cols, d) -> None:
        """Candidates (both views) into their bands, filtered by ``keep``: a tile's, or an update's reused ones."""
        if self.keep is not None and len(rows):
            kept = self.keep(rows, cols)
            rows, cols, d = rows[kept], cols[kept], d[kept]
        if len(rows) > 1 and np.any(rows[1:] < rows[:-1]):  # a TileResult's are sorted; not trusted blindly
            order = np.argsort(rows, kind="stable")
            rows, cols, d = rows[order], cols[order], d[order]
        if len(rows):  # sorted by row: each band's share is a slice
            first, last = int(rows[0]) // self.BAND_ROWS, int(rows[-1]) // self.BAND_ROWS
            cuts = np.searchsorted(rows, np.arange(first, last + 2) * self.BAND_ROWS)
            for b, lo, hi in zip(range(first, last + 1), cuts[:-1], cuts[1:]):
                if hi > lo:
                    if b not in self._bands:
                        self._bands[b] = _Band(b * self.BAND_ROWS)
                    self._bands[b].append(rows[lo:hi], cols[lo:hi], d[lo:hi])

    @property
    def count(self) -> int:
        return len(self._seen)

    @property
    def total(self) -> int:
        """How many matches the merged tiles kept."""
        return sum(band.n for band in self._bands.values())

    def sorted_bands(self):
        """Every tile's kept candidates, sorted by (row, column), as one Matches per band in row order; once: each
        band's arrays go as it is yielded, so the whole sorted list never exists (the matches files, the preview's
        marks and the manifest's counts are made a band at a time)."""
        for b in sorted(self._bands):
            yield self._bands.pop(b).matches()

    def matches(self) -> Matches:
        """All of :meth:`sorted_bands` in one Matches (tests and small runs)."""
        return Matches.joined(self.sorted_bands())


# --- persistence -------------------------------------------------------------------------------

def run_key(corpus, features, spec, engine_name: str, engine_dtype: str, job: TileJob) -> tuple[str, dict]:
    """(hex key, the parameters it covers): corpus contents and everything that changes a tile."""
    h = hashlib.sha256()
    for name in ("frames", "ux", "uz", "v", "dx", "dz", "my", "self_term"):
        a = np.ascontiguousarray(getattr(features, name))
        h.update(f"{name}{a.dtype}{a.shape}".encode())
        h.update(a.data)
    params = {
        "format": TILE_FORMAT, "stmcl_version": __version__,
        "clips": [c.sha256 for c in corpus.clips], "frame_counts": [int(x) for x in corpus.frame_counts],
        "fps": float(corpus.fps), "joints": list(corpus.cloud_joint_names),
        "position_channels": str(corpus.position_channels), "weights": spec.describe(),
        "threshold": float(job.threshold).hex(), "min_gap": job.min_gap, "minima": job.minima,
        "images": job.images, "overview_factor": job.overview_factor, "tile": job.side, "halo": job.halo,
        "engine": engine_name, "engine_dtype": engine_dtype, "features_sha256": h.hexdigest(),
    }
    if job.core_list is not None:
        params["cores_sha256"] = hashlib.sha256(np.asarray(job.core_list, dtype=np.int64).tobytes()).hexdigest()
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:32]
    return key, params


class TileStore:
    """``RUN/.tiles/<key>/NNNNNNNN.tile``: one checksummed file per finished tile.

    Its files are written without fsync: a tile file is a cache that :meth:`load` checks against its
    SHA-256, so one a crash left torn is merely recomputed, and an fsync per tile would make every tile
    wait for the disk.
    """

    def __init__(self, run_path, key: str, params: dict, fresh: bool = False):
        self.root = os.path.join(os.fspath(run_path), TILES_DIR)
        self.folder = os.path.join(self.root, key)
        self.key = key
        if os.path.isdir(self.root):
            for name in sorted(os.listdir(self.root)):
                if fresh:
                    log.info("--fresh: removing %s", os.path.join(self.root, name))
                    shutil.rmtree(os.path.join(self.root, name), ignore_errors=True)
                elif name != key:  # never used here; kept (a mistyped rerun must not cost a long run's tiles)
                    log.warning("ignoring %s: tiles of other inputs or parameters (removed when this run finishes)",
                             os.path.join(self.root, name))
        os.makedirs(self.folder, exist_ok=True)
        info = os.path.join(self.folder, "key.json")
        if not os.path.exists(info):
            atomic_write_bytes(info, (json.dumps(params, indent=1) + "\n").encode(), fsync=False)

    def path(self, index: int) -> str:
        return os.path.join(self.folder, f"{index:08d}.tile")

    def save(self, res: TileResult) -> None:
        payload = res.to_bytes()
        atomic_write_bytes(self.path(res.index), TILE_MAGIC + hashlib.sha256(payload).digest() + payload,
                           fsync=False)

    def load(self, index: int) -> TileResult | None:
        """The stored result of tile ``index``; None when absent, torn or corrupt (then it is recomputed)."""
        path = self.path(index)
        if not os.path.lexists(path):
            return None
        try:
            checked_input(path, OSError, limit=None)  # a FIFO or device in the store is not waited on or read
            with open(path, "rb") as fh:
                data = fh.read()
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("%s: unreadable (%s); recomputing that tile", path, exc)
            return None
        head = len(TILE_MAGIC)
        payload = data[head + 32:]
        if data[:head] != TILE_MAGIC or hashlib.sha256(payload).digest() != data[head:head + 32]:
            log.warning("%s: checksum mismatch (a torn or damaged file); recomputing that tile", path)
            return None
        try:
            res = TileResult.from_bytes(payload)
        except Exception as exc:  # noqa: BLE001 - any decoding failure means: recompute
            log.warning("%s: cannot decode (%s); recomputing that tile", path, exc)
            return None
        return res if res.index == index else None

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)

