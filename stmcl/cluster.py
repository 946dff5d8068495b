"""The distance stage's tiles on a Dask cluster: the client, the workers' engines, the task.

A Dask worker (:func:`tiles_task`) builds its engine once per process (OpenCL contexts do not
pickle; workers spawn, never fork) and computes a batch of tiles exactly as the single-process
path of :func:`stmcl.tiles.compute_tiles` does, so results are the same wherever they ran.

Dask is optional (the ``cluster`` extra) and only imported by :class:`open_client` and its
methods; importing this module does not need it.
"""

from __future__ import annotations

import logging
import os
import threading
import uuid
from typing import TYPE_CHECKING

from .engine import get_engine
from .errors import RunError
from .tiles import TileJob, TileResult, stream_tiles, tile_result

if TYPE_CHECKING:
    from distributed import Client, LocalCluster

log = logging.getLogger("stmcl")


class ClusterError(RunError):
    """A Dask cluster that cannot be used (not installed, unreachable, no workers, tasks failing)."""


# --- workers: one engine per process, built lazily ----------------------------------------------

_ENGINES: dict = {}
_ENGINES_LOCK = threading.Lock()


def worker_engine(settings: tuple):
    """This process's engine for ``settings`` = (name, device, host_budget), built once, with its lock."""
    with _ENGINES_LOCK:
        if settings not in _ENGINES:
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


# --- Dask ------------------------------------------------------------------------------------------

def _import_dask():
    try:
        import dask  # noqa: F401 - dask: optional (the cluster extra), ~0.1 s to import
        import distributed  # noqa: F401 - distributed: optional (the cluster extra), ~0.3 s to import
    except ImportError as exc:
        raise ClusterError(f"--workers and --scheduler need Dask distributed, which is not installed here "
                           f"({exc}); install it with: pip install 'stmcl[cluster]'") from None


def _check_address(address: str) -> None:
    """ClusterError for a scheduler address Dask cannot parse (checked before a Client exists)."""
    from distributed.comm import parse_address  # distributed: optional (the cluster extra), ~0.3 s to import
    from distributed.comm.addressing import parse_host_port  # distributed: optional, ~0.3 s to import
    from distributed.comm.registry import backends  # distributed: optional, ~0.3 s to import

    try:
        scheme, location = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown protocol {scheme!r}; Dask knows {', '.join(sorted(backends))}")
        if scheme in ("tcp", "tls"):
            parse_host_port(location, 8786)
    except ValueError as exc:
        raise ClusterError(f"--scheduler {address}: not a Dask scheduler address ({exc}); e.g. "
                           "tcp://HOST:8786") from None


class open_client:
    """A Dask Client: a LocalCluster of ``workers`` spawned single-threaded processes, or ``scheduler``.

    Unreachable scheduler, or no worker within ``timeout`` seconds: ClusterError (exit 2). Entered, it
    is what :func:`stmcl.tiles.compute_tiles` takes as its cluster: :meth:`warm_workers`, then
    :meth:`compute`.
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
        self.cluster: LocalCluster | None = None
        self.client: Client | None = None

    def __enter__(self):
        _import_dask()
        import dask  # dask: optional (the cluster extra), ~0.1 s to import
        from distributed import Client, LocalCluster  # distributed: optional (the cluster extra), ~0.3 s to import

        # Dask's INFO lines would drown stmcl's own: other libraries speak only from -vvv (root logger at DEBUG)
        if not logging.getLogger().isEnabledFor(logging.DEBUG):
            for name in ("distributed", "dask"):
                if logging.getLogger(name).level in (logging.NOTSET, logging.INFO):
                    logging.getLogger(name).setLevel(logging.WARNING)

        try:
            if self.scheduler:
                _check_address(self.scheduler)  # a Client half-made from a bad address prints its own traceback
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
        info: dict = self.client.scheduler_info() if self.client else {}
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

    def warm_workers(self, job: TileJob) -> dict:
        """Every current worker builds its engine now: {worker address: device}; ClusterError if one cannot
        (workers that join later build theirs with their first task)."""
        try:
            assert self.client is not None  # entered
            info = self.client.run(warm_engine, job.engine)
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

    def compute(self, job: TileJob, features, indices, rounds: int = 3):
        """Yield the TileResult of every listed tile, computed on the cluster, as they finish.

        The features are scattered once (broadcast to every worker). Tiles go out in
        small batches (:func:`batch_size`), a few batches per worker thread in flight (results are
        persisted and merged as they come, so memory stays bounded). A worker that dies takes its
        running tasks with it: the scheduler reruns them elsewhere. Tasks that still fail
        (``retries`` spent, data lost) are resubmitted in up to ``rounds`` rounds with the features
        scattered again; then ClusterError.
        """
        from distributed import as_completed  # distributed: optional (the cluster extra), ~0.3 s to import

        client = self.client
        todo = list(indices)
        tag = uuid.uuid4().hex[:12]  # this call's tasks: never confused with another run's on a shared cluster
        last_error = None
        for round_ in range(rounds):
            if not todo:
                return
            assert client is not None  # entered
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
