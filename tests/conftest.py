"""Shared test helpers: where the real motion-capture corpus lives, and how to skip without it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

# PoCL caches compiled kernels; keep that cache inside the workspace (CI's home may be read-only or shared)
os.environ.setdefault("POCL_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".pocl-cache"))
os.environ.setdefault("PYOPENCL_COMPILER_OUTPUT", "0")
# stmcl's verdicts on which OpenCL devices build its kernels: one fresh cache per test session (subprocesses too)
os.environ.setdefault("STMCL_CACHE_DIR", tempfile.mkdtemp(prefix="stmcl-test-cache-"))

# tests/conftest.py -> parents[0] = tests, [1] = the checkout, [2] = the folder holding shared/
# STMCL_TEST_CORPUS points elsewhere (a folder that does not exist: the suite as on a machine without the data)
CORPUS_DIR = Path(os.environ.get("STMCL_TEST_CORPUS", Path(__file__).resolve().parents[2] / "shared" / "corpus"))
MINI_DIR = CORPUS_DIR / "mini"
BANDAI_DIR = CORPUS_DIR / "bandai-namco"
VARIED_DIR = CORPUS_DIR / "bandai-namco-varied"  # not locomotion: a dance, sword slashes, calls, bows

_MISSING = (f"real BVH corpus not found at {CORPUS_DIR} "
            "(expected ../shared/corpus/{mini,bandai-namco} next to the checkout)")

requires_corpus = pytest.mark.skipif(not (MINI_DIR.is_dir() and BANDAI_DIR.is_dir()), reason=_MISSING)


def corpus_files(*folders: str) -> list[Path]:
    """Sorted BVH files of the named corpus folders (all folders if none named); [] when absent."""
    folders = folders or ("mini", "bandai-namco")
    out: list[Path] = []
    for name in folders:
        folder = CORPUS_DIR / name
        if folder.is_dir():
            out += sorted(folder.glob("*.bvh"))
    return out


def corpus_params(*folders: str) -> list:
    """pytest.param per corpus file (id = folder/name), or one skipped param when the corpus is absent."""
    files = corpus_files(*folders)
    if not files:
        return [pytest.param(None, marks=pytest.mark.skip(reason=_MISSING), id="no-corpus")]
    return [pytest.param(f, id=f"{f.parent.name}/{f.stem}") for f in files]


def _need(path: Path) -> Path:
    if not path.is_dir():
        pytest.skip(_MISSING)
    return path


@pytest.fixture(scope="session")
def corpus_dir() -> Path:
    return _need(CORPUS_DIR)


@pytest.fixture(scope="session")
def mini_dir() -> Path:
    return _need(MINI_DIR)


@pytest.fixture(scope="session")
def bandai_dir() -> Path:
    return _need(BANDAI_DIR)


_BUILDING: list[str] | None = None


def opencl_devices_that_build() -> list[str]:
    """The OpenCL devices the kernel tests run on: PYOPENCL_CTX's device when it is set, else every device
    ("P:D") whose compiler builds stmcl's kernels (each built once per session; PyPI's PoCL on a CPU newer
    than its LLVM does not, Debian's PoCL then does). [] without pyopencl or a platform."""
    global _BUILDING
    if _BUILDING is None:
        from stmcl.engine import opencl_devices

        if not opencl_devices.available():
            _BUILDING = []
        elif os.environ.get("PYOPENCL_CTX"):
            _BUILDING = ["PYOPENCL_CTX"]
        else:
            from stmcl.engine.opencl import building_devices

            _BUILDING = building_devices()
    return _BUILDING


def opencl_device(param: str) -> str | None:
    """An OpenCLEngine's ``device`` for a param of :func:`opencl_device_params`."""
    return None if param == "PYOPENCL_CTX" else param


def opencl_device_params() -> list:
    """pytest.param per OpenCL device that builds (id cl0:0 …), or one skipped param saying why there is none."""
    devices = opencl_devices_that_build()
    if not devices:
        return [pytest.param(None, id="no-opencl", marks=pytest.mark.skip(
            reason="no OpenCL device here builds stmcl's kernels (see `stmcl devices`; Debian: apt-get install "
                   "pocl-opencl-icd)"))]
    return [pytest.param(d, id=f"cl{d}") for d in devices]


@pytest.fixture(scope="session", params=opencl_device_params())
def opencl_engine(request):
    """One OpenCL engine (context, queue, built kernels) per device that builds and test session, poisoning
    its outputs with NaN: the kernel-against-oracle tests run on each of those devices."""
    from stmcl.engine.opencl import OpenCLEngine

    return OpenCLEngine(device=opencl_device(request.param), poison=True)


STMCL = Path(sys.executable).parent / "stmcl"  # the console script of the installed package


def slow_tiles_env(delay: float = 0.0, env: dict | None = None) -> dict:
    """The environment for a stmcl process whose every tile sleeps ``delay`` seconds (none when 0): a run slow
    enough to interrupt. tests/slow_tiles/sitecustomize.py does it, outside the package."""
    env = dict(os.environ if env is None else env)
    env.pop("STMCL_TEST_TILE_DELAY", None)
    if delay:
        env["STMCL_TEST_TILE_DELAY"] = str(delay)
        here = str(Path(__file__).resolve().parent / "slow_tiles")
        env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
    return env


def stmcl(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    """Run the `stmcl` console script as a user would (a separate process, no stdin)."""
    if not STMCL.exists():
        pytest.skip(f"console script {STMCL} not installed")
    return subprocess.run([str(STMCL), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, **kw)


def cli(*args):
    """`stmcl ARGS` in this process, through click's test runner (stdout and stderr apart); exceptions raise."""
    from click.testing import CliRunner

    from stmcl.cli import main

    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def cli_ok(*args):
    r = cli(*args)
    assert r.exit_code == 0, f"stmcl {' '.join(map(str, args))}: exit {r.exit_code}\n{r.output}"
    return r


def run_ok(*args, **kw) -> subprocess.CompletedProcess:
    p = stmcl(*args, **kw)
    assert p.returncode == 0, f"stmcl {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="session")
def varied_snap(tmp_path_factory):
    """match (q0.01), graph (edges ≤ 2 s), snap --strict --json on the shared corpus with its varied folder."""
    import json

    if not (BANDAI_DIR.is_dir() and VARIED_DIR.is_dir()):
        pytest.skip(f"{BANDAI_DIR} or {VARIED_DIR} absent")
    run = tmp_path_factory.mktemp("varied") / "RUN"
    run_ok("match", BANDAI_DIR, VARIED_DIR, "--threshold", "q0.01", "-o", run, "--images", "none")
    run_ok("graph", run)
    p = stmcl("snap", run, "--strict", "--json")
    return run, p, json.loads(p.stdout), json.loads((run / "graph.json").read_text())


def locomotion_match(folder: Path, *args) -> Path:
    """FOLDER/RUN: a match run of the shared locomotion corpus (q0.01), or, where the shared data is absent,
    of the synthetic example corpus (q0.05, as the README runs it), so graph and synth tests run anyway."""
    run = folder / "RUN"
    if BANDAI_DIR.is_dir():
        run_ok("-q", "match", BANDAI_DIR, "--threshold", "q0.01", "-o", run, "--images", "none", *args)
    else:
        run_ok("-q", "example-corpus", folder / "corpus")
        run_ok("-q", "match", folder / "corpus", "--threshold", "q0.05", "-o", run, "--images", "none", *args)
    return run


@pytest.fixture(scope="session")
def example_run(tmp_path_factory):
    """The synthetic example corpus as the README runs it (q0.05), graph and snap."""
    run = tmp_path_factory.mktemp("example") / "RUN"
    corpus = run.parent / "corpus"
    run_ok("-q", "example-corpus", corpus)
    run_ok("-q", "match", corpus, "--threshold", "q0.05", "-o", run)  # with the distance images
    run_ok("-q", "graph", run)
    run_ok("-q", "snap", run)
    return run


@pytest.fixture
def snapped(example_run, tmp_path):
    """A copy of the snapped example run that a test may change."""
    import shutil

    run = tmp_path / "RUN"
    shutil.copytree(example_run, run)
    return run


def fake_snap(run) -> None:
    """Stand-in for `stmcl snap RUN`: RUN/clips/<id>.bvh cut from the corpus (frames start..end), and a
    "snap" section in graph.json. The cuts are plain (C0 only up to the match distance)."""
    from stmcl.bvh import Motion, write_bvh
    from stmcl.corpus import load_corpus_from_manifest
    from stmcl.run import atomic_write_json, read_manifest

    run = Path(run)
    corpus = load_corpus_from_manifest(read_manifest(run))
    graph = json.loads((run / "graph.json").read_text())
    (run / "clips").mkdir(exist_ok=True)
    entries = []
    for e in graph["edges"]:
        clip = corpus.clips[e["clip"]].motion
        values = clip.values[e["start"]:e["end"] + 1]
        write_bvh(run / "clips" / f"{e['id']}.bvh", Motion(clip.skeleton, 1.0 / corpus.fps, values))
        entries.append({"id": e["id"], "file": f"clips/{e['id']}.bvh", "frames": len(values)})
    graph["snap"] = {"clips": "clips", "edges": entries, "fake": True}
    atomic_write_json(run / "graph.json", graph)
