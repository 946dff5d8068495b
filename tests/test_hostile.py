"""Hostile input (issue 16, in part): files that are not files, sizes and numbers that would exhaust the
machine, names that would be confused: exit 2 with a message naming the file, within seconds."""

from __future__ import annotations

import os
import time

import pytest

from conftest import stmcl


def bvh(joints: int = 2, frames: int = 3, frame_time: str = "0.0333333", value: str = "0", names=None,
        channels: bool = True) -> str:
    """A chain of ``joints`` joints (root with 6 channels, the others with 3), ``frames`` frames of ``value``."""
    names = names or [f"j{k}" for k in range(joints)]
    out, width = ["HIERARCHY"], 0
    for k, name in enumerate(names):
        pad = "  " * k
        out.append(f"{pad}{'ROOT' if k == 0 else 'JOINT'} {name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET 0 {0 if k == 0 else 10} 0")
        if channels:
            ch = ("Xposition Yposition Zposition " if k == 0 else "") + "Zrotation Xrotation Yrotation"
            out.append(f"{pad}  CHANNELS {len(ch.split())} {ch}")
            width += len(ch.split())
    out.append("  " * len(names) + "End Site { OFFSET 0 5 0 }")
    out += ["  " * k + "}" for k in reversed(range(len(names)))]
    out += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time}"]
    out += [" ".join([value] + ["0"] * (width - 1)) for _ in range(frames if channels else 0)]
    return "\n".join(out) + "\n"


def match(tmp_path, *entries, extra=()):
    t = time.perf_counter()
    p = stmcl("-q", "match", *entries, "--threshold", "q0.5", "-o", tmp_path / "RUN", "--images", "none", *extra)
    return p, time.perf_counter() - t


def assert_refused(p, seconds, *needles):
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and "internal error" not in p.stderr, p.stderr
    for n in needles:
        assert n in p.stderr, p.stderr
    assert seconds < 30


def _corpus(tmp_path, text, name="a.bvh"):
    folder = tmp_path / "corpus"
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(text)
    (folder / "b.bvh").write_text(bvh(frames=40))
    return folder


def test_a_fifo_is_refused_not_read(tmp_path):
    fifo = tmp_path / "pipe.bvh"
    os.mkfifo(fifo)
    p, s = match(tmp_path, fifo)
    assert_refused(p, s, "pipe.bvh", "a FIFO")


def test_a_link_to_a_device_is_refused(tmp_path):
    link = tmp_path / "zero.bvh"
    link.symlink_to("/dev/zero")
    p, s = match(tmp_path, link)
    assert_refused(p, s, "zero.bvh", "a device")


def test_duplicate_joint_names(tmp_path):
    p, s = match(tmp_path, _corpus(tmp_path, bvh(joints=3, names=["hip", "knee", "hip"])))
    assert_refused(p, s, "a.bvh", "'hip' is used twice")


def test_deep_nesting_is_not_a_recursion_error(tmp_path):
    p, s = match(tmp_path, _corpus(tmp_path, bvh(joints=1500, frames=1)))
    assert_refused(p, s, "a.bvh", "nested deeper than")


def test_a_huge_frame_time_is_refused_before_resampling(tmp_path):
    p, s = match(tmp_path, _corpus(tmp_path, bvh(frames=24, frame_time="1e6")))
    assert_refused(p, s, "a.bvh", "limited to 10,000,000 frames")
    p, s = match(tmp_path, _corpus(tmp_path, bvh(frames=24, frame_time="1e300")))
    assert_refused(p, s, "a.bvh")


def test_a_corpus_over_the_memory_budget_is_refused_before_loading(tmp_path, monkeypatch):
    """Clips whose values, positions and kinematics would pass the budget (STMCL_CORPUS_MEMORY_MIB, default half
    the machine's memory) are refused before the allocation, naming the file, its frames and the budget."""
    folder = tmp_path / "c"
    folder.mkdir()
    for n in ("a", "b", "c"):
        (folder / f"{n}.bvh").write_text(bvh(frames=2000))
    monkeypatch.setenv("STMCL_CORPUS_MEMORY_MIB", "2")
    p, s = match(tmp_path, folder)
    assert_refused(p, s, "a.bvh: 2,000 frames of 3 joints", "the budget is 0.00195 GiB (STMCL_CORPUS_MEMORY_MIB)")
    monkeypatch.setenv("STMCL_CORPUS_MEMORY_MIB", "2.9")  # a and b fit, c does not with what they hold
    p, s = match(tmp_path, folder)
    assert_refused(p, s, "c.bvh: 2,000 frames", "held by the clips before it")
    monkeypatch.setenv("STMCL_CORPUS_MEMORY_MIB", "lots")
    p, s = match(tmp_path, folder)
    assert_refused(p, s, "STMCL_CORPUS_MEMORY_MIB='lots': not a number of MiB")


def test_channel_less_skeleton_with_a_trillion_frames(tmp_path):
    p, s = match(tmp_path, _corpus(tmp_path, bvh(frames=10 ** 12, channels=False)))
    assert_refused(p, s, "a.bvh", "Frames: 1000000000000")


def test_positions_that_would_overflow(tmp_path):
    p, s = match(tmp_path, _corpus(tmp_path, bvh(frames=5, value="1e200")))
    assert_refused(p, s, "a.bvh", "frame 0", "finite and within")


def test_a_window_longer_than_every_clip(tmp_path):
    folder = tmp_path / "corpus"
    folder.mkdir()
    for n in ("a", "b"):
        (folder / f"{n}.bvh").write_text(bvh(frames=40))
    p, s = match(tmp_path, folder, extra=("--window-half", "10000"))
    assert_refused(p, s, "--window-half 10000", "longer than the longest clip (40 frames)")


# --- damaged run folders: the manifest is checked on reading, one place, naming the file and field ---------

@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from conftest import MINI_DIR, run_ok

    if not MINI_DIR.is_dir():
        pytest.skip(f"{MINI_DIR} absent")
    run = tmp_path_factory.mktemp("small") / "RUN"
    run_ok("-q", "match", MINI_DIR, "--threshold", "q0.05", "-o", run, "--images", "none")
    return run


def _damaged(small_run, tmp_path, change):
    import json
    import shutil

    run = tmp_path / "RUN"
    shutil.copytree(small_run, run)
    m = json.loads((run / "manifest.json").read_text())
    text = change(m)
    (run / "manifest.json").write_bytes(text if isinstance(text, bytes) else json.dumps(text).encode())
    return run


def _set(key, value):
    def change(m):
        if value is KeyError:
            m.pop(key)
        else:
            m[key] = value
        return m
    return change


@pytest.mark.parametrize("change,needle", [
    (lambda m: None, "a JSON object was expected"),
    (lambda m: b"\xff\xfe not utf-8", "not a manifest written by stmcl match"),
    (_set("fps", "thirty"), "'fps' must be a frame rate"),
    (_set("threshold", {"kind": "quantile"}), "'threshold' must be a threshold with a value"),
    (_set("weights", None), "'weights' must be the cloud weights"),
    (_set("version", "999.0"), "stmcl version '999.0'"),
    (_set("version", "banana"), "stmcl version 'banana'"),
    (_set("version", KeyError), "stmcl version None"),
    (_set("window_half", -3), "'window_half' must be a whole number"),
    (_set("joints", ["a", "a"]), "'joints' must be a list of distinct joint names"),
    (_set("clips", "clips.txt"), "'clips' must be a list of clips"),
    (_set("contacts", "XYZ"), "'contacts' must be null or a contact model"),
])
def test_damaged_manifest_is_exit_2(small_run, tmp_path, change, needle):
    run = _damaged(small_run, tmp_path, change)
    t = time.perf_counter()
    p = stmcl("graph", run)
    assert_refused(p, time.perf_counter() - t, "manifest.json", needle)
    assert not (run / "graph.json").exists()


def _unsummed(run) -> None:
    """A run from before the manifest recorded its files' checksums (which would refuse every damage first): the
    readers' own checks are what these tests test."""
    import json

    m = json.loads((run / "manifest.json").read_text())
    m["outputs"].pop("sha256", None)
    (run / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("edit,needle", [
    (lambda rows: rows[:1] + [b"\xff" + rows[1]] + rows[2:], "not a stmcl matches file"),
    (lambda rows: rows[:1] + [b"99" + rows[1][rows[1].index(b","):]] + rows[2:], "row 2: clip_a is not a clip"),
    (lambda rows: rows[:1] + [rows[1].replace(rows[1].split(b",")[4], b"nan", 1)] + rows[2:], "distance is not a finite"),
    (lambda rows: rows[:1] + [rows[1].rsplit(b",", 1)[0] + b",XYZ"] + rows[2:], "contacts must be"),
])
def test_damaged_matches_is_exit_2(small_run, tmp_path, edit, needle):
    import shutil

    run = tmp_path / "RUN"
    shutil.copytree(small_run, run)
    _unsummed(run)
    (run / "matches.parquet").unlink()  # a run made before the Parquet file: graph reads its CSV
    rows = (run / "matches.csv").read_bytes().split(b"\n")
    (run / "matches.csv").write_bytes(b"\n".join(edit(rows)))
    t = time.perf_counter()
    p = stmcl("graph", run)
    assert_refused(p, time.perf_counter() - t, "matches.csv", needle)


def _rewrite_parquet(run, change):
    import pyarrow.parquet as pq

    table = pq.read_table(run / "matches.parquet")
    pq.write_table(change(table), run / "matches.parquet")


def _set_column(table, name, values):
    import pyarrow as pa

    return table.set_column(table.schema.get_field_index(name), name, pa.array(values))


@pytest.mark.parametrize("damage,needle", [
    (lambda run: (run / "matches.parquet").write_bytes(b"PAR1 not really"), "not a stmcl matches file"),
    (lambda run: (run / "matches.parquet").write_bytes((run / "matches.parquet").read_bytes()[:-100]),
     "not a stmcl matches file"),
    (lambda run: _rewrite_parquet(run, lambda t: t.drop_columns(["frame_b"])), "no column 'frame_b'"),
    (lambda run: _rewrite_parquet(run, lambda t: _set_column(t, "clip_a", [99] * t.num_rows)),
     "row 1: clip_a is not a clip"),
    (lambda run: _rewrite_parquet(run, lambda t: _set_column(t, "frame_a", [str(v) for v in range(t.num_rows)])),
     "column 'frame_a' is string"),
    (lambda run: _rewrite_parquet(run, lambda t: _set_column(t, "frame_b", [None] + [0] * (t.num_rows - 1))),
     "with nulls"),
])
def test_damaged_matches_parquet_is_exit_2(small_run, tmp_path, damage, needle):
    import shutil

    run = tmp_path / "RUN"
    shutil.copytree(small_run, run)
    _unsummed(run)
    damage(run)
    t = time.perf_counter()
    p = stmcl("graph", run)
    assert_refused(p, time.perf_counter() - t, "matches.parquet", needle)


# --- fuzzing with a fixed seed: only the project's own errors come out --------------------------------

def _mutations(src: bytes, rng, n: int):
    """Truncations, byte flips, token soup, line deletions and duplications, odd numbers in place of tokens."""
    tokens = src.split()
    for i in range(n):
        kind = i % 5
        if kind == 0:
            yield src[:rng.randrange(len(src))]
        elif kind == 1:
            b = bytearray(src)
            for _ in range(rng.randrange(1, 20)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            yield bytes(b)
        elif kind == 2:
            yield b" ".join(rng.choice(tokens) for _ in range(rng.randrange(1, 400)))
        elif kind == 3:
            lines = src.split(b"\n")
            for _ in range(rng.randrange(1, 10)):
                k = rng.randrange(len(lines))
                if rng.random() < 0.5:
                    del lines[k]
                else:
                    lines.insert(k, lines[rng.randrange(len(lines))])
            yield b"\n".join(lines)
        else:
            t = list(tokens)
            for _ in range(rng.randrange(1, 10)):
                t[rng.randrange(len(t))] = rng.choice([b"nan", b"inf", b"1e400", b"-0", b"1e-400", b"999999999999",
                                                       b"-5", b"0x10", b"\xc3\xa9", b"{", b"}", b"JOINT"])
            yield b"\n".join(b" ".join(t[k:k + 8]) for k in range(0, len(t), 8))


def test_fuzzed_bvh_raises_only_bvh_errors(tmp_path):
    import random

    from conftest import MINI_DIR
    from stmcl.bvh import BvhError, read_bvh

    if not MINI_DIR.is_dir():
        pytest.skip(f"{MINI_DIR} absent")
    src = sorted(MINI_DIR.glob("*.bvh"))[0].read_bytes()
    path = tmp_path / "f.bvh"
    for data in _mutations(src, random.Random(0), 2000):
        path.write_bytes(data)
        try:
            read_bvh(path)
        except BvhError:
            pass


def test_fuzzed_manifest_raises_only_run_errors(small_run, tmp_path):
    """Every field of a real manifest replaced by values of other types and ranges: RunError or accepted."""
    import copy
    import json
    import random

    from stmcl.errors import RunError
    from stmcl.run import read_manifest

    base = json.loads((small_run / "manifest.json").read_text())
    odd = [None, True, -1, 0, 1e308, float("nan"), "x", "", [], [None], {}, {"value": "x"}, [1.5, -2]]
    rng = random.Random(0)
    run = tmp_path / "RUN"
    run.mkdir()
    for _ in range(600):
        m = json.loads(json.dumps(base))
        for _ in range(rng.randrange(1, 4)):
            key = rng.choice(sorted(m))
            value = copy.deepcopy(rng.choice(odd))  # a copy: one odd list put inside itself is a cycle
            if isinstance(m[key], dict) and m[key] and rng.random() < 0.5:
                m[key][rng.choice(sorted(m[key]))] = value
            elif isinstance(m[key], list) and m[key] and rng.random() < 0.5:
                m[key][rng.randrange(len(m[key]))] = value
            else:
                m[key] = value
        (run / "manifest.json").write_text(json.dumps(m))
        try:
            read_manifest(run)
        except RunError:
            pass


def test_the_fast_schema_check_says_yes_only_where_jsonschema_does(small_run, example_run):
    """stmcl.schemas trusts jsonschema-rs's yes (for speed on a library's graph.json): on real files with fields
    replaced by odd values, anywhere in the tree, its yes must be jsonschema's, or a bad file would pass."""
    import copy
    import json
    import random

    from stmcl.schemas import _fast_validator, _validator

    odd = [None, True, -1, 0, 2.5, 1e308, "x", "", [], [None], {}, {"value": "x"}, [1.5, -2]]
    rng = random.Random(1)
    for name, file in (("manifest", small_run / "manifest.json"), ("graph", example_run / "graph.json")):
        base = json.loads(file.read_text())
        assert _fast_validator(name).is_valid(base) and _validator(name).is_valid(base)
        differ = refused = 0
        for _ in range(400):
            doc = copy.deepcopy(base)
            for _ in range(rng.randrange(1, 3)):
                node, parent, key = doc, None, None
                while True:  # a random walk down the tree, stopping at some depth
                    keys = sorted(node) if isinstance(node, dict) else range(len(node))
                    if not keys:
                        break
                    parent, key = node, rng.choice(list(keys))
                    if not isinstance(node[key], (dict, list)) or rng.random() < 0.3:
                        break
                    node = node[key]
                if parent is not None:
                    parent[key] = copy.deepcopy(rng.choice(odd))
            fast, full = _fast_validator(name).is_valid(doc), _validator(name).is_valid(doc)
            assert not fast or full, (name, json.dumps(doc)[:300])
            differ += fast != full
            refused += not full
        assert refused >= 100, f"{name}: only {refused} of 400 mutated files were bad: the test tests little"
        assert differ <= 4, f"{name}: jsonschema-rs refused {differ} files jsonschema accepts (each a slow path)"


# --- what killed runs leave: the next run on the folder cleans what no live process holds, and says so ------

def test_leftovers_of_killed_runs_are_cleaned_by_the_next_run(small_run, tmp_path):
    """A kill right after the manifest lands leaves the lock and that run's tiles; a --force replace killed
    midway leaves a partial folder and its own tiles. A plain rerun (refused: the run is finished) removes the
    dead partial folder, the stale lock and the finished run's tiles, keeps the interrupted run's tiles for a
    --force resume, and says so on stderr."""
    import json
    import shutil
    import socket
    import subprocess
    import sys

    run = tmp_path / "RUN"
    shutil.copytree(small_run, run)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    (run / ".lock").write_text(json.dumps({"pid": int(dead), "host": socket.gethostname(), "started": 0}))
    (run / f".partial-{dead}-abc" / "distances").mkdir(parents=True)
    key = json.loads((run / "manifest.json").read_text())["tiles"]["key"]
    for k in (key, "0" * 32):
        (run / ".tiles" / k).mkdir(parents=True)
        (run / ".tiles" / k / "00000000.tile").write_bytes(b"x")
    from conftest import MINI_DIR

    p = stmcl("match", MINI_DIR, "--threshold", "q0.05", "-o", run, "--images", "none")
    assert p.returncode == 2 and "holds a finished run" in p.stderr, p.stderr
    assert "stale lock" in p.stderr and f".partial-{dead}-abc, left by a run that was killed" in p.stderr, p.stderr
    assert f".tiles/{key}, left by a run that was killed" in p.stderr, p.stderr
    assert "0" * 32 + ": tiles of an interrupted run" in p.stderr, p.stderr
    left = sorted(str(x.relative_to(run)) for x in run.rglob("*") if x.name.startswith(".") or ".tiles" in str(x))
    assert left == [".tiles", f".tiles/{'0' * 32}", f".tiles/{'0' * 32}/00000000.tile"], left
