"""Tiles on Dask, resumable runs and the run lock (issue 8): loopback only, every test bounded in time.

The mini corpus with 64-frame tiles gives 10 tiles; ``slow_tiles_env(delay)`` (seconds per tile, conftest)
slows a run down enough to kill it, or one of its workers, in the middle of its distance stage.
Tests that need Dask skip (with the reason) where the ``cluster`` extra is not installed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import MINI_DIR, slow_tiles_env

STMCL = Path(sys.executable).parent / "stmcl"
HAVE_DASK = all(importlib.util.find_spec(m) is not None for m in ("dask", "distributed"))
needs_dask = pytest.mark.skipif(not HAVE_DASK, reason="Dask distributed is not installed "
                                                      "(pip install -e '.[cluster]' to run these tests)")
TILES = 10  # mini corpus (236 frames), 64-frame tiles: 4 × 5 / 2
ARGS = ["--threshold", "q0.05", "--tile", "64"]
TEST_TIMEOUT = 150  # seconds, per test


@pytest.fixture(autouse=True)
def _bounded():
    """Every test ends within TEST_TIMEOUT seconds (SIGALRM in the main thread)."""
    def expire(signum, frame):
        raise TimeoutError(f"test took longer than {TEST_TIMEOUT} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(TEST_TIMEOUT)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _need_mini():
    if not MINI_DIR.is_dir():
        pytest.skip("mini corpus absent (../shared/corpus/mini)")
    if not STMCL.exists():
        pytest.skip(f"console script {STMCL} not installed")


def _env(delay: float = 0.0) -> dict:
    return slow_tiles_env(delay)


def stmcl(*args, timeout=120, delay=0.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(STMCL), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, env=_env(delay))


def match(run, *extra, timeout=120, delay=0.0, ok=True) -> subprocess.CompletedProcess:
    p = stmcl("match", MINI_DIR, *ARGS, "-o", run, "--json", *extra, timeout=timeout, delay=delay)
    if ok:
        assert p.returncode == 0, f"stmcl match {extra} failed ({p.returncode}):\n{p.stderr[-3000:]}"
    return p


def start(run, *extra, delay=0.0) -> subprocess.Popen:
    return subprocess.Popen([str(STMCL), "match", str(MINI_DIR), *ARGS, "-o", str(run), *map(str, extra)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env=_env(delay))


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)
    proc.stderr.close()


def tile_files(run: Path) -> list[Path]:
    return sorted((run / ".tiles").glob("*/*.tile"))


def wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def assert_same_outputs(run: Path, ref: Path) -> None:
    """The same matches.csv bytes and the same EXR pixels (bitwise, NaN-aware)."""
    from stmcl.images import read_exr

    assert (run / "matches.csv").read_bytes() == (ref / "matches.csv").read_bytes()
    names = sorted(os.listdir(ref / "distances"))
    assert names and sorted(os.listdir(run / "distances")) == names
    for name in names:
        a, _ = read_exr(run / "distances" / name)
        b, _ = read_exr(ref / "distances" / name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32)), name
    assert not (run / ".tiles").exists(), "a finished run keeps no tiles"
    assert not (run / ".lock").exists(), "a finished run leaves no lock"
    assert not [n for n in os.listdir(run) if n.startswith(".partial-")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The single-process run every other run must equal."""
    _need_mini()
    run = tmp_path_factory.mktemp("ref") / "RUN"
    summary = json.loads(match(run).stdout)
    assert summary["counts"]["tiles"] == TILES and summary["counts"]["matches"] > 0
    assert summary["tiles"] == {**summary["tiles"], "count": TILES, "reused": 0, "computed": TILES,
                                "where": "this process"}
    assert len(os.listdir(run / "distances")) == 11  # 4 clips: 10 pairs + overview
    return run


# --- Dask ---------------------------------------------------------------------------------------

@needs_dask
def test_two_workers_equal_single_process(reference, tmp_path):
    run = tmp_path / "RUN"
    summary = json.loads(match(run, "--workers", 2).stdout)
    t = summary["tiles"]
    assert (t["count"], t["reused"], t["computed"]) == (TILES, 0, TILES)
    assert t["where"] == "2 local worker processes" and t["cluster"]["workers_at_start"] == 2
    assert_same_outputs(run, reference)


@needs_dask
def test_worker_killed_mid_run_equal(reference, tmp_path):
    import psutil

    run = tmp_path / "RUN"
    proc = start(run, "--workers", 2, "--json", delay=0.4)  # 10 tiles × 0.4 s on 2 workers: ~2 s of tiles
    try:
        wait_for(lambda: len(tile_files(run)) >= 1 or proc.poll() is not None, 90, "the first finished tile")
        assert proc.poll() is None, f"the run ended early:\n{proc.stderr.read()[-2000:]}"
        workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                   if "spawn_main" in " ".join(c.cmdline())]
        assert len(workers) == 2, [c.cmdline() for c in workers]
        os.kill(workers[0].pid, signal.SIGKILL)
        done_at_kill = len(tile_files(run))
        proc.wait(timeout=120)
        err = proc.stderr.read()
    finally:
        stop(proc)
    assert proc.returncode == 0, err[-3000:]
    assert done_at_kill < TILES, "the run finished before the worker was killed"
    assert_same_outputs(run, reference)
    assert manifest(run)["tiles"]["computed"] == TILES


@needs_dask
def test_unreachable_scheduler_exits_2_quickly(tmp_path):
    _need_mini()
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    run = tmp_path / "RUN"
    t = time.monotonic()
    p = match(run, "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", 3, ok=False, timeout=60)
    elapsed = time.monotonic() - t
    assert p.returncode == 2, p.stderr[-2000:]
    assert "cannot reach the Dask scheduler" in p.stderr and "Traceback" not in p.stderr
    assert elapsed < 30, f"took {elapsed:.1f} s"
    assert not run.exists(), "a failed run leaves no run folder behind"


@needs_dask
@pytest.mark.parametrize("extra, message", [(["--workers", 0], "at least 1"),
                                            (["--workers", 2, "--scheduler", "tcp://127.0.0.1:1"], "not both")])
def test_bad_cluster_options(tmp_path, extra, message):
    _need_mini()
    p = match(tmp_path / "RUN", *extra, ok=False, timeout=60)
    assert p.returncode == 2 and message in p.stderr, p.stderr[-2000:]
    assert not (tmp_path / "RUN").exists()


_BLOCK_DASK = """
import sys
sys.modules['dask'] = None  # import dask → ImportError, as where the extra is not installed
sys.modules['distributed'] = None
from stmcl.cli import main
try:
    main(sys.argv[1:], prog_name='stmcl')
finally:
    assert not [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed') and sys.modules[m]]
"""


def test_without_dask(tmp_path):
    """No Dask: the default path works (and imports none of it); --workers says how to install it."""
    _need_mini()
    base = ["match", str(MINI_DIR), *ARGS]
    run = [sys.executable, "-c", _BLOCK_DASK]
    p = subprocess.run(run + base + ["-o", str(tmp_path / "A")], capture_output=True, text=True, timeout=120,
                       env=_env())
    assert p.returncode == 0, p.stderr[-3000:]
    assert (tmp_path / "A" / "manifest.json").is_file()
    p = subprocess.run(run + base + ["-o", str(tmp_path / "B"), "--workers", "2"], capture_output=True, text=True,
                       timeout=120, env=_env())
    assert p.returncode == 2, p.stderr[-3000:]
    assert "stmcl[cluster]" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "B").exists()


# --- resume ---------------------------------------------------------------------------------------

def test_sigkill_then_rerun_reuses_finished_tiles(reference, tmp_path):
    run = tmp_path / "RUN"
    proc = start(run, delay=0.3)
    try:
        wait_for(lambda: len(tile_files(run)) >= 3 or proc.poll() is not None, 90, "three finished tiles")
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        stop(proc)
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "manifest.json").exists() and (run / ".lock").exists()
    done = tile_files(run)
    assert 3 <= len(done) < TILES
    done[0].write_bytes(done[0].read_bytes()[:-10])  # a torn file: its checksum fails, it is recomputed
    p = match(run)
    summary = json.loads(p.stdout)
    t = summary["tiles"]
    assert (t["reused"], t["computed"]) == (len(done) - 1, TILES - len(done) + 1), t
    assert "stale lock" in p.stderr and "checksum" in p.stderr
    assert_same_outputs(run, reference)


def _load_mini():
    from stmcl.clouds import make_spec
    from stmcl.corpus import load_corpus
    from stmcl.engine import get_engine

    corpus = load_corpus(str(MINI_DIR), fps=30)
    spec = make_spec(corpus.cloud_joint_names, 30)
    return corpus, spec, get_engine("auto", tile=64)


class _Crash(Exception):
    pass


def _crash_after(k):
    def progress(items, length):
        for n, item in enumerate(items):
            if n == k:
                raise _Crash()
            yield item
    return progress


def test_changed_parameters_and_fresh_invalidate_tiles(reference, tmp_path):
    """In-process: runs that die after 4 tiles; reruns with other parameters, with fresh, with the same."""
    _need_mini()
    from stmcl.stages.match import MatchOptions, run_match

    corpus, spec, engine = _load_mini()
    run = tmp_path / "RUN"

    def crash(threshold="q0.05", **kw):
        with pytest.raises(_Crash):
            run_match(corpus, spec, engine, run, MatchOptions(threshold, **kw), progress=_crash_after(4))
        assert not (run / ".lock").exists()

    def tiles(**kw):
        m = run_match(corpus, spec, engine, run, MatchOptions(force=True, **{"threshold": "q0.05", **kw}))
        assert m["tiles"]["reused"] + m["tiles"]["computed"] == TILES
        assert not (run / ".tiles").exists(), "a finished run keeps no tiles"
        return m["tiles"]["reused"]

    crash()
    crash("q0.06")  # other parameters: a second key; the first key's tiles are kept, not reused
    assert len(list((run / ".tiles").iterdir())) == 2 and len(tile_files(run)) == 8
    assert tiles() == 4
    crash(force=True)
    assert tiles(min_gap=20) == 0
    crash(force=True)
    assert tiles(fresh=True) == 0
    crash(force=True)
    assert tiles() == 4
    assert_same_outputs(run, reference)


# --- the lock -------------------------------------------------------------------------------------

def test_second_concurrent_run_refuses(reference, tmp_path):
    run = tmp_path / "RUN"
    proc = start(run, delay=0.5)
    try:
        wait_for(lambda: (run / ".lock").exists() or proc.poll() is not None, 60, "the first run's lock")
        t = time.monotonic()
        p = match(run, ok=False, timeout=60)
        assert time.monotonic() - t < 30
        assert proc.poll() is None, "the first run ended before the second started"
        assert p.returncode == 2, p.stderr[-2000:]
        assert "is in use by pid" in p.stderr and str(proc.pid) in p.stderr and "Traceback" not in p.stderr
        proc.wait(timeout=90)
        err = proc.stderr.read()
    finally:
        stop(proc)
    assert proc.returncode == 0, err[-2000:]
    assert_same_outputs(run, reference)  # the refused run disturbed nothing


def test_lock_unit(tmp_path):
    from stmcl.errors import RunError
    from stmcl.lock import RunLock

    run = tmp_path / "RUN"
    first = RunLock(run, "first").acquire()
    info = json.loads((run / ".lock").read_text())
    assert info["pid"] == os.getpid() and info["host"] == socket.gethostname() and info["command"] == "first"
    with pytest.raises(RunError, match="in use by pid"):
        RunLock(run).acquire()
    first.release()
    assert not (run / ".lock").exists()

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (run / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": time.time()}))
    with RunLock(run):  # stale: taken over
        assert json.loads((run / ".lock").read_text())["pid"] == os.getpid()
    assert not (run / ".lock").exists()

    (run / ".lock").write_text(json.dumps({"pid": 1, "host": "elsewhere.example", "started": time.time()}))
    with pytest.raises(RunError, match="elsewhere.example"):
        RunLock(run).acquire()
    assert json.loads((run / ".lock").read_text())["host"] == "elsewhere.example"  # left alone


@needs_dask
def test_external_scheduler_equal(reference, tmp_path):
    """A scheduler and a worker started the way a batch job starts them (dask CLI), on loopback."""
    dask_cli = Path(sys.executable).parent / "dask"
    if not dask_cli.exists():
        pytest.skip(f"{dask_cli} not installed")
    info = tmp_path / "scheduler.json"
    env = _env()
    procs = [subprocess.Popen([str(dask_cli), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(info)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env)]
    try:
        wait_for(lambda: info.exists() and info.stat().st_size > 0, 60, "the scheduler file")
        time.sleep(0.2)
        address = json.loads(info.read_text())["address"]
        procs.append(subprocess.Popen([str(dask_cli), "worker", "--scheduler-file", str(info), "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                      stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, env=env))
        run = tmp_path / "RUN"
        summary = json.loads(match(run, "--scheduler", address, "--connect-timeout", 60).stdout)
        assert summary["tiles"]["where"] == f"scheduler {address}"
        assert summary["tiles"]["cluster"]["workers_at_start"] == 1
        assert_same_outputs(run, reference)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _race_for_lock(run, barrier, out):
    import time as _time

    from stmcl.errors import RunError
    from stmcl.lock import RunLock

    barrier.wait()
    try:
        lock = RunLock(run).acquire()
    except RunError:
        out.put(None)
        return
    start = _time.monotonic()
    _time.sleep(0.15)
    out.put((start, _time.monotonic()))
    lock.release()


def test_lock_takeover_race_has_one_winner(tmp_path):
    """Processes racing to take over one stale lock: never two holders at once (issue 16: 79 of 500 trials
    had two before the takeover was guarded)."""
    import json as _json
    import multiprocessing as mp
    import socket
    import subprocess
    import sys

    ctx = mp.get_context("fork")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    doubles, trials, racers = 0, 60, 8
    for n in range(trials):
        run = tmp_path / f"run{n}"
        run.mkdir()
        (run / ".lock").write_text(_json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": 0.0,
                                                "started_at": "long ago", "command": "stmcl match"}))
        barrier, out = ctx.Barrier(racers), ctx.Queue()
        procs = [ctx.Process(target=_race_for_lock, args=(str(run), barrier, out)) for _ in range(racers)]
        for p in procs:
            p.start()
        held = sorted(r for r in (out.get(timeout=30) for _ in procs) if r is not None)
        for p in procs:
            p.join(timeout=30)
        assert held, "nobody took the stale lock"
        doubles += any(b[0] < a[1] for a, b in zip(held, held[1:]))
        assert not (run / ".lock").exists()
    assert doubles == 0, f"two holders at once in {doubles} of {trials} trials"
