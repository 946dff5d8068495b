"""`stmcl match --update` (issue 24): a finished run brought up to date reuses the pairs of its unchanged clips and
writes the bytes of a fresh run of the grown corpus (at the run's absolute threshold); nothing changed rewrites
nothing; other settings are refused; a killed update leaves the run readable and the next one finishes it; Dask
workers give the same bytes; the README's cron line works as written. On a share of the shared library's sample
(real clips, copied so that one can be changed)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CORPUS_DIR, STMCL, run_ok, slow_tiles_env, stmcl

SAMPLE = CORPUS_DIR / "bandai-namco-2" / "sample"
README = Path(__file__).resolve().parents[1] / "README.md"
COMMON = ("--images", "none", "--matches-format", "both")


def need_sample() -> list[Path]:
    files = sorted(SAMPLE.glob("*.bvh"))
    if not files:
        pytest.skip(f"the library's sample is not at {SAMPLE} (../shared beside the checkout)")
    return files


def tenth_of_the_library(folder: Path) -> list[Path]:
    """The library's 10 % sample (every 10th of its 2,902 clips: 291 clips, 38,427 frames), unpacked into FOLDER."""
    tool = CORPUS_DIR.parent / "tools" / "library.py"
    if not tool.exists():
        pytest.skip(f"{tool} is not there (../shared beside the checkout)")
    subprocess.run([sys.executable, str(tool), str(folder), "--every", "10"], check=True, capture_output=True,
                   timeout=120)
    return sorted(folder.glob("*.bvh"))


def library(folder: Path, clips: int = 36, hold_every: int = 6, files=None) -> tuple[Path, list[Path]]:
    """FOLDER/lib with ``clips`` of ``files`` (default: every 2nd of the sample, so both kinds of motion), all but
    every ``hold_every``-th; the held ones are returned, to be added later."""
    files = (need_sample()[::2] if files is None else files)[:clips]
    lib, held = folder / "lib", []
    lib.mkdir()
    for k, f in enumerate(files):
        if k % hold_every == hold_every // 2:
            held.append(f)
        else:
            shutil.copy(f, lib / f.name)
    return lib, held


def change_one_value(path: Path) -> None:
    """bench/update.py's: the first motion line's last value + 0.5 (a changed clip, still valid BVH)."""
    spec = importlib.util.spec_from_file_location("stmcl_bench_update", README.parent / "bench" / "update.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.change_one_value(path)


def grown(tmp_path, clips: int = 36, hold_every: int = 6, files=None) -> tuple[Path, list[Path], Path, dict]:
    """(library, the clips added to it, RUN, the base run's summary): a run of the library without every
    ``hold_every``-th clip, then those clips put back."""
    lib, held = library(tmp_path, clips, hold_every, files)
    run = tmp_path / "run"
    base = match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON)
    for f in held:
        shutil.copy(f, lib / f.name)
    return lib, held, run, base


def match_json(*args, env=None) -> dict:
    return json.loads(run_ok("match", *args, "--json", env=env).stdout)


def same_bytes(a: Path, b: Path, names=("matches.parquet", "matches.csv")) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} of {a} and {b} differ"


def outputs_state(run: Path) -> dict:
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in run.iterdir()}


# --- which pairs an update computes ---------------------------------------------------------------------

def test_the_cross_of_the_changed_clips_covers_each_of_their_pairs_once():
    from stmcl.stages.match_update import cross_cores

    rng = np.random.default_rng(5)
    for _ in range(20):
        lengths = rng.integers(1, 90, rng.integers(2, 9))
        starts = np.r_[0, np.cumsum(lengths)]
        n = int(starts[-1])
        changed = rng.random(len(lengths)) < 0.4
        side = int(rng.choice([8, 16, 33]))
        cover = np.zeros((n, n), dtype=np.int32)
        for r0, r1, c0, c1 in cross_cores(starts, changed, side):
            assert r0 <= c0 and (r1 - r0) * (c1 - c0) <= side * side and r0 < r1 and c0 < c1
            if r0 == c0:  # a diagonal core: its upper triangle
                assert r1 == c1
                cover[r0:r1, c0:c1] += np.triu(np.ones((r1 - r0, r1 - r0), dtype=np.int32))
            else:
                assert c0 >= r1, "an off-diagonal core reaches below the diagonal"
                cover[r0:r1, c0:c1] += 1
        clip = np.repeat(np.arange(len(lengths)), lengths)
        wanted = (changed[clip][:, None] | changed[clip][None, :]) & np.triu(np.ones((n, n), dtype=bool))
        assert np.array_equal(cover, wanted.astype(np.int32)), (lengths, changed, side)


# --- the update against a fresh run ---------------------------------------------------------------------

def test_an_update_writes_the_bytes_of_a_fresh_run_of_the_grown_corpus(tmp_path):
    """On the library's 10 % sample: 6 clips added, one changed, one removed."""
    files = tenth_of_the_library(tmp_path / "tenth")
    lib, held, run, base = grown(tmp_path, clips=len(files), hold_every=50, files=files)
    present = sorted(lib.glob("*.bvh"))
    old = [f for f in present if f.name not in {h.name for h in held}]
    changed, removed = old[40], old[200]
    change_one_value(changed)
    removed.unlink()
    up = match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON, "--update")["update"]
    assert sorted(up["added"]) == sorted(f.stem for f in held)
    assert up["changed"] == [changed.stem] and up["removed"] == [removed.stem]
    assert up["all_computed_because"] is None
    assert up["reused_clips"] == len(present) - 1 - len(held) - 1 - len(up["moved"]) > 0
    total = up["pairs_computed"] + up["pairs_reused"]
    assert 0 < up["pairs_computed"] < 0.1 * total, up  # 7 of 291 clips: about 5 % of the pairs
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["threshold"]["given"] == "q0.01"
    assert manifest["threshold"]["value"] == base["threshold"]  # the run's D, not the grown corpus's quantile
    fresh = tmp_path / "fresh"
    match_json(lib, "-o", fresh, "--threshold", repr(base["threshold"]), *COMMON)
    same_bytes(run, fresh)


def test_an_update_with_nothing_changed_rewrites_nothing_and_parses_no_clip(tmp_path):
    lib, _ = library(tmp_path, clips=12)
    run = tmp_path / "run"
    match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON)
    before = outputs_state(run)
    t = time.perf_counter()
    summary = match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON, "--update")
    assert time.perf_counter() - t < 10
    assert summary["update"]["up_to_date"] is True
    assert outputs_state(run) == before
    p = run_ok("match", lib, "-o", run, *COMMON, "--update")  # no --threshold: the run's
    assert "is up to date" in p.stderr and outputs_state(run) == before


def test_an_update_refuses_other_settings_and_leaves_the_run_as_it_was(tmp_path):
    lib, _ = library(tmp_path, clips=12)
    run = tmp_path / "run"
    match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON)
    before = outputs_state(run)
    p = stmcl("match", lib, "-o", run, *COMMON, "--update", "--window-half", "3")
    assert p.returncode == 2 and "window half-width: the run's 5, now 3" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and outputs_state(run) == before
    p = stmcl("match", lib, "-o", run, *COMMON, "--update", "--force")
    assert p.returncode == 2 and "give one of them" in p.stderr


def test_a_new_threshold_or_images_make_an_update_compute_every_pair_and_say_so(tmp_path):
    lib, held = library(tmp_path, clips=12)
    run = tmp_path / "run"
    match_json(lib, "-o", run, "--threshold", "q0.01", *COMMON)
    shutil.copy(held[0], lib / held[0].name)
    p = run_ok("match", lib, "-o", run, "--threshold", "5.5", *COMMON, "--update", "--json")
    up = json.loads(p.stdout)["update"]
    assert "a new threshold" in up["all_computed_because"] and up["pairs_reused"] == 0
    assert "every pair is computed: a new threshold" in p.stderr
    assert json.loads((run / "manifest.json").read_text())["threshold"]["value"] == 5.5
    p = run_ok("match", lib, "-o", run, "--update", "--images", "overview", "--json")
    assert "distance images" in json.loads(p.stdout)["update"]["all_computed_because"]
    assert (run / "distances" / "overview.exr").exists()


def test_an_update_of_an_empty_folder_makes_a_run_and_needs_a_threshold(tmp_path):
    lib, _ = library(tmp_path, clips=6)
    p = stmcl("match", lib, "-o", tmp_path / "run", *COMMON, "--update")
    assert p.returncode == 2 and "no finished run to update" in p.stderr
    summary = match_json(lib, "-o", tmp_path / "run", "--threshold", "q0.01", *COMMON, "--update")
    assert summary["update"]["new_run"] is True and (tmp_path / "run" / "manifest.json").exists()


# --- killed updates, the commit, the cluster -------------------------------------------------------------

def test_a_killed_update_leaves_the_run_readable_and_the_next_one_finishes_it(tmp_path):
    from stmcl.inputs import file_sha256
    from stmcl.run import read_manifest

    lib, held, run, base = grown(tmp_path)
    args = [str(STMCL), "match", str(lib), "-o", str(run), *COMMON, "--update"]
    for sig, after in ((signal.SIGKILL, 2.5), (signal.SIGTERM, 3.5), (signal.SIGKILL, 5.0)):
        p = subprocess.Popen(args, env=slow_tiles_env(0.3), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(after)
        p.send_signal(sig)
        p.wait(timeout=60)
        manifest = read_manifest(run)  # the old run, whole
        assert manifest["counts"]["clips"] == base["counts"]["clips"]
        assert file_sha256(run / "matches.parquet") == manifest["outputs"]["sha256"]["matches.parquet"]
    summary = match_json(*args[2:])
    assert summary["tiles"]["reused"] > 0, "the killed updates' tiles were not reused"
    assert sorted(summary["update"]["added"]) == sorted(f.stem for f in held)
    fresh = tmp_path / "fresh"
    match_json(lib, "-o", fresh, "--threshold", repr(base["threshold"]), *COMMON)
    same_bytes(run, fresh)


def test_a_commit_killed_while_moving_outputs_in_is_finished_by_the_next_run(tmp_path):
    from stmcl.run import RunFolder

    run = tmp_path / "run"
    run.mkdir()
    for name, text in (("manifest.json", "old"), ("matches.parquet", "old"), ("matches.csv", "old"),
                       ("graph.json", "old graph")):
        (run / name).write_text(text)
    partial = run / ".partial-999999999-x"  # a pid no process has
    partial.mkdir()
    for name in ("manifest.json", "matches.parquet"):
        (partial / name).write_text("new")
    (partial / RunFolder.COMMITTING).write_text("made matches.parquet\nnone matches.csv\nmade manifest.json\n")
    os.replace(partial / "matches.parquet", run / "matches.parquet")  # moved in before the kill
    (run / "manifest.json").unlink()
    RunFolder(run, force=True).remove_dead_partials()
    assert sorted(p.name for p in run.iterdir()) == ["manifest.json", "matches.parquet"]
    assert (run / "manifest.json").read_text() == "new" and (run / "matches.parquet").read_text() == "new"


def test_an_update_on_dask_workers_writes_the_same_bytes(tmp_path):
    pytest.importorskip("distributed")
    lib, held, run, base = grown(tmp_path, clips=18)
    summary = match_json(lib, "-o", run, *COMMON, "--update", "--workers", "2")
    assert summary["tiles"]["where"] == "2 local worker processes" and summary["update"]["pairs_computed"] > 0
    fresh = tmp_path / "fresh"
    match_json(lib, "-o", fresh, "--threshold", repr(base["threshold"]), *COMMON)
    same_bytes(run, fresh)


# --- the README's recipe ---------------------------------------------------------------------------------

def readme_cron_command() -> str:
    """The command of the README's nightly crontab line (after its five schedule fields)."""
    text = README.read_text()
    block = re.search(r"<!-- nightly-cron -->\s*```[a-z]*\n(.*?)```", text, re.S)
    assert block, "README lost its nightly cron block"
    line = next(ln for ln in block.group(1).split("\n") if ln.strip() and not ln.startswith("#"))
    return line.split(None, 5)[5]


def test_the_readmes_nightly_cron_line_runs_as_written_twice_with_a_clip_added_between(tmp_path):
    if shutil.which("flock") is None:
        pytest.skip("flock (util-linux) is not installed")
    lib, held = library(tmp_path, clips=12)
    command = readme_cron_command()
    for old, new in (("/data/mocap", lib), ("/data/runs/library", tmp_path / "run"), ("/var/lock", tmp_path),
                     ("/var/log", tmp_path)):
        assert old in command, f"the README's cron line no longer names {old}"
        command = command.replace(old, str(new))
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    for night in range(2):
        if night:
            shutil.copy(held[0], lib / held[0].name)
        p = subprocess.run(["sh", "-c", command], env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, (command, p.stdout, p.stderr, (tmp_path / "stmcl-library.log").read_text())
    text, lines, at = (tmp_path / "stmcl-library.json").read_text(), [], 0
    while text[at:].strip():  # one JSON document a night, back to back (what jq reads)
        doc, at = json.JSONDecoder().raw_decode(text, len(text) - len(text[at:].lstrip()))
        lines.append(doc)
    assert len(lines) == 2, "the cron line's --json summaries did not land in its log"
    assert lines[0]["update"]["new_run"] is True
    assert lines[1]["update"]["added"] == [held[0].stem]


def test_a_commit_interrupted_in_this_process_is_finished_not_undone(tmp_path, monkeypatch):
    """A SIGTERM (an exception here) between two of the commit's renames: abort() finishes the move."""
    from stmcl.run import RunFolder

    run = tmp_path / "run"
    run.mkdir()
    (run / "manifest.json").write_text("old")
    folder = RunFolder(run, force=True)
    partial = Path(folder.begin())
    for name in ("matches.parquet", "manifest.json"):
        (partial / name).write_text("new")
    real, calls = os.replace, []

    def replace_then_stop(src, dst):
        calls.append(os.path.basename(dst))
        real(src, dst)
        if calls[-1] == "matches.parquet":
            raise KeyboardInterrupt  # what the SIGTERM handler raises: matches.parquet moved in, the manifest not

    monkeypatch.setattr(os, "replace", replace_then_stop)
    with pytest.raises(KeyboardInterrupt):
        folder.commit(["matches.parquet", "manifest.json"])
    monkeypatch.setattr(os, "replace", real)
    assert (run / "matches.parquet").read_text() == "new" and not (run / "manifest.json").exists()
    folder.abort()
    assert (run / "manifest.json").read_text() == "new" and (run / "matches.parquet").read_text() == "new"
    assert not partial.exists()
