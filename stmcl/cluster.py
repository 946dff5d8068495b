"""The distance stage of a run: every tile of the grid, reused, computed here, or on a Dask cluster.

:func:`compute_tiles` is the one call: it reuses the tiles a crashed run left in ``RUN/.tiles``,
computes the missing ones (in this process, or on the cluster of an :class:`open_client`) and
merges everything into a :class:`Merger`. The unit of work is one core tile of the symmetric
grid (with a one-frame halo, so the minimum tests near its edges need no other tile); the
engine's ``scan`` reduces it where it is computed (on the OpenCL device: only the candidates
and the pooled overview come back) and :func:`tile_result` makes it a :class:`TileResult`: the
tile's candidates (both views), its min-pooled overview pieces and, with images "all", its
clip-pair image pieces (core values only, never a whole matrix). A Dask worker
(:func:`tiles_task`) builds its engine once per process (OpenCL contexts do not pickle; workers
spawn, never fork). Results are merged independently of the order they finish in (candidates are
sorted, image pieces are disjoint, the overview is a minimum), so outputs are byte-identical
however the tiles were scheduled.

Resume: every finished tile is written to ``RUN/.tiles/<key>/`` (:class:`TileStore`), one file
per tile with a SHA-256 of its payload, by an atomic rename; ``key`` hashes the corpus contents
and every parameter that affects a tile's values. A rerun of the same command reuses every valid
tile file and computes only the missing ones; a finished run deletes ``RUN/.tiles``.

``RUN/.lock`` (:class:`RunLock`) keeps two runs from writing one run folder at once.

Dask is optional (the ``cluster`` extra) and only imported by :func:`open_client` and
:func:`compute_distributed`; nothing else here needs it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from .engine.base import tile_grid
from .engine.minima import HALO, Matches, TileScan, clip_index, tile_views
from .errors import RunError
from .images import clip_pair_pieces

log = logging.getLogger("stmcl")

TILE_FORMAT = 2  # 2: int32 frames, raw arrays behind a JSON header
TILE_MAGIC = b"STMCL-TILE\x01\n"
TILES_DIR = ".tiles"
LOCK_NAME = ".lock"
TEST_DELAY_ENV = "STMCL_TEST_TILE_DELAY"  # seconds slept per tile (tests: make runs slow enough to interrupt)


class ClusterError(RunError):
    """A Dask cluster that cannot be used (not installed, unreachable, no workers, tasks failing)."""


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

    def cores(self) -> list[tuple[int, int, int, int]]:
        return tile_grid(self.frames, self.frames, self.side, True)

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
        arrays, at = [], 8 + size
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
    delay = float(os.environ.get(TEST_DELAY_ENV) or 0)
    if delay > 0:
        time.sleep(delay)
    m = found.matches
    res = TileResult(index, m.rows, m.cols, m.distance, list(found.pooled))
    if found.tile is not None:
        starts = np.asarray(job.clip_starts, dtype=np.int64)
        clip_of = clip_index(job.clip_starts)
        for d, r, c, rs, cs in tile_views(found.tile):
            res.blocks += clip_pair_pieces(d[rs, cs], r[rs], c[cs], clip_of, starts)
    return res


def compute_tiles(engine, features, job: TileJob, store: "TileStore", merger: "Merger", cluster=None,
                  progress=None, timings: dict | None = None) -> dict:
    """Every tile of ``job`` into ``merger``: the valid ones saved in ``store`` reused, the others computed
    on ``engine`` (this process) or on ``cluster`` (an entered :class:`open_client`), each saved as it comes.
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
        info = dict(cluster.describe(), devices=sorted(set(warm_workers(cluster, job).values())))
        timings["cluster_engines"] = time.perf_counter() - t
    t = time.perf_counter()
    if cluster is not None:
        results = compute_distributed(cluster, job, features, missing)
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
    found = engine.scan(features, job.scan(), tile=job.side,
                        only=None if indices == list(range(len(job.cores()))) else indices)
    yield from zip(indices, found)


# --- workers: one engine per process, built lazily ----------------------------------------------

_ENGINES: dict = {}
_ENGINES_LOCK = threading.Lock()


def worker_engine(settings: tuple):
    """This process's engine for ``settings`` = (name, device, host_budget), built once, with its lock."""
    with _ENGINES_LOCK:
        if settings not in _ENGINES:
            from .engine import get_engine

            name, device, budget = settings
            engine = get_engine(name, device=device, host_budget=int(budget))
            if engine.name != name:
                raise RunError(f"this worker built the {engine.name} engine, not {name}: results would differ")
            _ENGINES[settings] = (engine, threading.Lock())
        return _ENGINES[settings]


def warm_engine(settings: tuple) -> dict:
    """Build this worker's engine now (``client.run`` at the start): errors show before any tile runs."""
    return {"device": worker_engine(settings)[0].device, "malloc_trim": os.environ.get("MALLOC_TRIM_THRESHOLD_")}


def tiles_task(job: TileJob, features, indices: tuple) -> list[TileResult]:
    """The Dask task: a few tiles (one task per tile costs ~ms of scheduling each), each computed and
    reduced by :func:`stream_tiles` and :func:`tile_result` as in the single-process path (pipelined)."""
    engine, lock = worker_engine(job.engine)
    with lock:  # one engine's queue and buffers serve one batch at a time (workers may have threads)
        return [tile_result(found, job, index) for index, found in stream_tiles(engine, features, job, indices)]


def batch_size(tiles: int, threads: int, most: int = 16) -> int:
    """Tiles per task: at least ~8 tasks per worker thread (balance, little lost to a dead worker),
    at most ``most`` tiles per task (bounded memory and retry cost)."""
    return max(1, min(most, tiles // max(1, 8 * threads)))


# --- merging ---------------------------------------------------------------------------------

class Merger:
    """Puts tile results into the outputs; independent of the order results arrive in."""

    def __init__(self, job: TileJob, blocks=None, overview=None):
        self.job, self.blocks, self.overview = job, blocks, overview
        self._matches: dict[int, tuple] = {}

    def add(self, res: TileResult) -> None:
        if res.index in self._matches:
            return  # a tile computed twice (a retried task): identical, keep one
        self._matches[res.index] = (res.rows, res.cols, res.d)
        if self.overview is not None:
            for gr, gc, v in res.overview:
                self.overview.add_pooled(gr, gc, v)
        if self.blocks is not None and self.job.images == "all":
            for piece in res.blocks:
                self.blocks.add_piece(*piece)

    @property
    def count(self) -> int:
        return len(self._matches)

    def matches(self) -> Matches:
        """Every tile's candidates, sorted by (row, column); once (the tiles' own arrays are released)."""
        parts = [Matches(*self._matches[k]) for k in sorted(self._matches)]
        for k in self._matches:  # the merged copy is all that is kept: the tiles' arrays go (count stays)
            self._matches[k] = ()
        return Matches.concatenate(parts)


# --- persistence -------------------------------------------------------------------------------

def run_key(corpus, features, spec, engine_name: str, engine_dtype: str, job: TileJob) -> tuple[str, dict]:
    """(hex key, the parameters it covers): corpus contents and everything that changes a tile."""
    from . import __version__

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
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:32]
    return key, params


class TileStore:
    """``RUN/.tiles/<key>/NNNNNNNN.tile``: one checksummed file per finished tile."""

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
                    log.info("ignoring %s: tiles of other inputs or parameters (removed when this run finishes)",
                             os.path.join(self.root, name))
        os.makedirs(self.folder, exist_ok=True)
        info = os.path.join(self.folder, "key.json")
        if not os.path.exists(info):
            _write_atomic(info, (json.dumps(params, indent=1) + "\n").encode())

    def path(self, index: int) -> str:
        return os.path.join(self.folder, f"{index:08d}.tile")

    def save(self, res: TileResult) -> None:
        payload = res.to_bytes()
        _write_atomic(self.path(res.index), TILE_MAGIC + hashlib.sha256(payload).digest() + payload)

    def load(self, index: int) -> TileResult | None:
        """The stored result of tile ``index``; None when absent, torn or corrupt (then it is recomputed)."""
        path = self.path(index)
        try:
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


def _write_atomic(path: str, data: bytes) -> None:
    """Temporary file + rename, no fsync: the checksum rejects a file a crash left torn."""
    tmp = f"{path}.tmp-{os.getpid()}-{threading.get_ident()}"
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# --- the run lock ------------------------------------------------------------------------------

@contextlib.contextmanager
def _takeover_guard(folder):
    """An exclusive flock on the run folder itself (no extra file), held while a stale lock is checked and
    replaced, so two processes can never both take over the same stale lock. Where the file system has
    no flock, the takeover goes unguarded (and can race, as it did before)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass
        yield
    finally:
        os.close(fd)  # closing releases the flock


class RunLock:
    """``RUN/.lock`` (JSON: pid, host, start time, command) held while a run writes RUN.

    Taken by a hard link of a complete temporary file (atomic, never half-written); a lock of a
    process that no longer exists on this host (or whose pid now belongs to a newer process) is
    stale and taken over with a warning, one process at a time (:func:`_takeover_guard`); a live one,
    or one from another host, makes the run refuse.
    """

    def __init__(self, run_path, command: str = ""):
        self.run = os.fspath(run_path)
        self.path = os.path.join(self.run, LOCK_NAME)
        self.command = command
        self._content = None

    def acquire(self) -> "RunLock":
        os.makedirs(self.run, exist_ok=True)
        now = time.time()
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": now,
                "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(now)), "command": self.command}
        content = (json.dumps(info) + "\n").encode()
        tmp = f"{self.path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            fh.write(content)
        try:
            for _ in range(5):
                if self._try_link(tmp):
                    self._content = content
                    return self
                with _takeover_guard(self.run):  # one takeover at a time: a stale lock cannot be won twice
                    raw, other = self._read()
                    if raw == b"":  # released meanwhile: try again
                        continue
                    why = self._stale(other, raw is None)
                    if why is None:
                        raise RunError(self._held_message(other))
                    log.warning("%s: taking over a stale lock (%s)", self.path, why)
                    # under the guard the lock is still the stale one read above: its holder is gone, and
                    # a new lock can only be linked once it is unlinked
                    try:
                        os.unlink(self.path)
                    except FileNotFoundError:
                        pass
                    if self._try_link(tmp):
                        self._content = content
                        return self
            raise RunError(f"{self.path}: cannot take the run lock (another run keeps taking it)")
        finally:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass

    def _try_link(self, tmp: str) -> bool:
        try:
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return False
        except OSError:  # a file system without hard links: exclusive create instead
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "wb") as fh, open(tmp, "rb") as src:
                fh.write(src.read())
            return True

    def _read(self):
        try:
            with open(self.path, "rb") as fh:
                raw = fh.read()
        except FileNotFoundError:
            return b"", None
        except OSError:
            return None, None
        try:
            return raw, json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            return raw, None

    def _stale(self, other, unreadable: bool) -> str | None:
        """Why the lock is stale, or None when its holder may be alive."""
        if other is None:
            if unreadable:
                return None
            try:
                age = time.time() - os.path.getmtime(self.path)
            except FileNotFoundError:
                return "it was just released"
            return f"unparseable, {age:.0f} s old" if age > 60 else None
        if not isinstance(other, dict) or other.get("host") != socket.gethostname():
            return None
        pid = other.get("pid")
        if not isinstance(pid, int):
            return "no pid in it"
        from .run import _alive

        if not _alive(pid):
            return f"pid {pid} on {other.get('host')} is gone (started {other.get('started_at', '?')})"
        try:
            import psutil

            if psutil.Process(pid).create_time() > float(other.get("started", 0)) + 2:
                return f"pid {pid} now belongs to a newer process"
        except Exception:  # noqa: BLE001 - no psutil or no access: trust the pid
            pass
        return None

    def _held_message(self, other) -> str:
        if isinstance(other, dict):
            who = (f"pid {other.get('pid')} on {other.get('host')} since {other.get('started_at', '?')}"
                   f" ({other.get('command') or 'stmcl'})")
        else:
            who = "another run"
        return (f"{self.run} is in use by {who}: {self.path} is held. Wait for that run to end, or, if it "
                f"is certainly gone (e.g. it ran on another host), delete {self.path}")

    def release(self) -> None:
        if self._content is None:
            return
        raw, _ = self._read()
        if raw == self._content:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
        self._content = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


# --- Dask ------------------------------------------------------------------------------------------

def _import_dask():
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
    except ImportError as exc:
        raise ClusterError(f"--workers and --scheduler need Dask distributed, which is not installed here "
                           f"({exc}); install it with: pip install 'stmcl[cluster]'") from None


class open_client:
    """A Dask Client: a LocalCluster of ``workers`` spawned single-threaded processes, or ``scheduler``.

    Unreachable scheduler, or no worker within ``timeout`` seconds: ClusterError (exit 2).
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, timeout: float = 10.0):
        if workers is not None and scheduler:
            raise ClusterError("give either --workers (a cluster on this machine) or --scheduler, not both")
        if workers is not None and workers < 1:
            raise ClusterError(f"--workers must be at least 1, not {workers}")
        if timeout <= 0:
            raise ClusterError(f"--connect-timeout must be positive, not {timeout}")
        if workers is not None or scheduler:
            _import_dask()  # before any work: a missing extra is a clear error at once
        self.workers, self.scheduler, self.timeout = workers, scheduler, float(timeout)
        self.cluster = self.client = None

    def __enter__(self):
        _import_dask()
        import dask
        from distributed import Client, LocalCluster

        if not log.isEnabledFor(logging.DEBUG):  # Dask's INFO lines would drown stmcl's own (-v shows them)
            for name in ("distributed", "dask"):
                if logging.getLogger(name).level in (logging.NOTSET, logging.INFO):
                    logging.getLogger(name).setLevel(logging.WARNING)

        try:
            if self.scheduler:
                try:
                    self.client = Client(self.scheduler, timeout=self.timeout, set_as_default=False)
                except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (bad address)
                    raise ClusterError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler within "
                                       f"{self.timeout:g} s ({type(exc).__name__}: {exc})") from None
            else:
                # spawn: forking after OpenCL started hangs. No MALLOC_TRIM_THRESHOLD_: setting it turns off
                # glibc's adaptive mmap threshold, and every tile's temporaries then cost page faults (2× slower)
                with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                                      "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                    self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                dashboard_address=None, scheduler_port=0,
                                                host="127.0.0.1", silence_logs=logging.ERROR)
                self.client = Client(self.cluster, set_as_default=False)
            try:
                self.client.wait_for_workers(1, timeout=self.timeout if self.scheduler else 120)
            except Exception as exc:  # noqa: BLE001 - TimeoutError
                raise ClusterError(f"no Dask worker joined {self.address} within {self.timeout:g} s ({exc})") from None
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    @property
    def address(self) -> str:
        return self.scheduler or (self.cluster.scheduler_address if self.cluster else "?")

    def describe(self) -> dict:
        info = self.client.scheduler_info() if self.client else {}
        workers = info.get("workers", {}) if isinstance(info, dict) else {}
        return {"scheduler": self.scheduler, "local_workers": self.workers, "workers_at_start": len(workers),
                "threads_at_start": int(sum(w.get("nthreads", 1) for w in workers.values()))}

    def __exit__(self, *exc):
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # noqa: BLE001 - closing a broken cluster must not hide the real error
                    pass
        self.client = self.cluster = None
        return False


def warm_workers(handle: open_client, job: TileJob) -> dict:
    """Every current worker builds its engine now: {worker address: device}; ClusterError if one cannot
    (workers that join later build theirs with their first task)."""
    try:
        info = handle.client.run(warm_engine, job.engine)
    except Exception as exc:  # noqa: BLE001 - a worker without OpenCL, an unknown device
        raise ClusterError(f"a Dask worker cannot build the {job.engine[0]} engine: {type(exc).__name__}: {exc}") \
            from None
    log.info("Dask workers: %s", ", ".join(f"{w} ({i['device']})" for w, i in sorted(info.items())))
    trimmed = [w for w, i in info.items() if i.get("malloc_trim")]
    if trimmed:
        log.warning("%d of %d Dask workers run with MALLOC_TRIM_THRESHOLD_ set (Dask's nanny default), which makes "
                    "every tile's temporaries cost page faults (about 2× slower); set "
                    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_: null in the workers' Dask config",
                    len(trimmed), len(info))
    return {w: i["device"] for w, i in info.items()}


def compute_distributed(handle: open_client, job: TileJob, features, indices, rounds: int = 3):
    """Yield the TileResult of every listed tile, computed on the cluster, as they finish.

    The features are scattered once (broadcast to every worker). Tiles go out in
    small batches (:func:`batch_size`), a few batches per worker thread in flight (results are
    persisted and merged as they come, so memory stays bounded). A worker that dies takes its
    running tasks with it: the scheduler reruns them elsewhere. Tasks that still fail
    (``retries`` spent, data lost) are resubmitted in up to ``rounds`` rounds with the features
    scattered again; then ClusterError.
    """
    from distributed import as_completed

    client = handle.client
    todo = list(indices)
    tag = uuid.uuid4().hex[:12]  # this call's tasks: never confused with another run's on a shared cluster
    last_error = None
    for round_ in range(rounds):
        if not todo:
            return
        remote = client.scatter(features, broadcast=True, hash=False)
        threads = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))
        size = batch_size(len(todo), threads)
        batches = iter([tuple(todo[k:k + size]) for k in range(0, len(todo), size)])
        window = 3 * threads
        batch_of = {}
        failed = []
        ac = as_completed(loop=client.loop)

        def submit():
            batch = next(batches, None)
            if batch is None:
                return
            fut = client.submit(tiles_task, job, remote, batch, key=f"stmcl-tiles-{tag}-r{round_}-{batch[0]}",
                                pure=False, retries=2)
            batch_of[fut.key] = batch
            ac.add(fut)

        for _ in range(window):
            submit()
        for fut in ac:
            batch = batch_of.pop(fut.key)
            try:
                results = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, lost data, a task's own error
                failed += batch
                last_error = exc
                log.warning("tiles %d–%d failed on the cluster (%s: %s); will retry", batch[0], batch[-1],
                            type(exc).__name__, exc)
            else:
                yield from results
            fut.release()
            submit()
        remote = None  # drop this round's scattered features
        todo = failed
    if todo:
        raise ClusterError(f"{len(todo)} tiles failed on the cluster after {rounds} rounds; last error: "
                           f"{type(last_error).__name__}: {last_error}")
