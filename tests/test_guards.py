"""Issue 26, outputs and locks: no output replaces a device, a FIFO, a folder, an input or a run's own file; every
output of a command is checked before any is written; every stage that writes into RUN holds the run lock."""

from __future__ import annotations

import json
import os
import shutil
import stat

import pytest

from conftest import stmcl
from stmcl.errors import StmclError
from stmcl.lock import RunLock
from stmcl.run import check_outputs


def refused(p, *needles):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in p.stderr, p.stderr


@pytest.fixture
def snapped(example_run, tmp_path):
    run = tmp_path / "RUN"
    shutil.copytree(example_run, run)
    return run


def test_check_outputs_refuses_what_it_must_not_replace(tmp_path):
    run = tmp_path / "RUN"
    (run / "clips").mkdir(parents=True)
    (run / "manifest.json").write_text("{}")
    (run / "clips" / "e0.bvh").write_text("x")
    clip = tmp_path / "clip.bvh"
    clip.write_text("x")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    link = tmp_path / "link.bvh"
    link.symlink_to(clip)
    cases = [((("-o", "/dev/null"),), "not a regular file"),
             ((("-o", fifo),), "not a regular file"),
             ((("-o", tmp_path),), "is a folder"),
             ((("-o", tmp_path / "no" / "x.bvh"),), "does not exist"),
             ((("-o", clip),), "this command reads"),
             ((("-o", link),), "this command reads"),  # through a link too
             ((("-o", run / "manifest.json"),), "run's own manifest.json"),
             ((("-o", run / "clips" / "e0.bvh"),), "run's own clips"),
             ((("-o", run / ".lock"),), "run's own .lock"),
             ((("-o", tmp_path / "a.bvh"), ("--gif", tmp_path / "a.bvh")), "the same file as -o")]
    for outputs, needle in cases:
        with pytest.raises(StmclError, match=needle):
            check_outputs(outputs, StmclError, run, inputs=[clip])
    # what may be written: a new name, a regular file, the stage's own output in RUN, a file of the user's in RUN
    (tmp_path / "old.bvh").write_text("old")
    check_outputs([("-o", tmp_path / "new.bvh"), ("--preview", tmp_path / "old.bvh"), ("--gif", None)],
                  StmclError, run, inputs=[clip])
    check_outputs([("-o", run / "view.html"), ("--x", run / "mine.bvh")], StmclError, run, own=("view.html",))
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full on this system")
def test_no_output_replaces_a_device_or_the_runs_inputs(snapped, tmp_path):
    manifest = json.loads((snapped / "manifest.json").read_text())
    clip = manifest["clips"][0]["path"]
    before, graph_before = open(clip, "rb").read(), (snapped / "graph.json").read_bytes()
    clip_file = sorted((snapped / "clips").iterdir())[0]
    full = {}
    for ending in (".bvh", ".png", ".html", ".graphml", ".json"):  # the device under names of the right kind
        full[ending] = tmp_path / f"full{ending}"
        full[ending].symlink_to("/dev/full")
    for args, needle in [(("synth", snapped, "--walk", "2", "-o", full[".bvh"]), "not a regular file"),
                         (("synth", snapped, "--walk", "2", "-o", clip), "this command reads"),
                         (("synth", snapped, "--walk", "2", "-o", clip_file), "run's own clips"),
                         (("synth", snapped, "--walk", "2", "-o", tmp_path / "w.bvh", "--preview", full[".png"]),
                          "not a regular file"),
                         (("view", snapped, "-o", "/dev/full"), "not a regular file"),
                         (("view", snapped, "-o", full[".html"]), "not a regular file"),
                         (("graph", snapped, "--force", "--export", full[".graphml"]), "not a regular file"),
                         (("graph", snapped, "--force", "--export", snapped / "manifest.json"),
                          "run's own manifest.json"),
                         (("bench", "--json-out", full[".json"]), "not a regular file")]:
        refused(stmcl(*args), needle)
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
    assert open(clip, "rb").read() == before
    assert not (tmp_path / "w.bvh").exists()  # the BVH is not written when the preview's name is refused
    assert (snapped / "clips").is_dir() and (snapped / "graph.json").read_bytes() == graph_before  # refused first


def test_graph_export_to_a_missing_folder_writes_nothing(snapped, tmp_path):
    graph_before = (snapped / "graph.json").read_bytes()
    refused(stmcl("graph", snapped, "--force", "--export", tmp_path / "no" / "g.graphml"), "does not exist")
    assert (snapped / "graph.json").read_bytes() == graph_before and (snapped / "clips").is_dir()


def test_every_stage_that_writes_run_waits_for_its_lock(snapped, tmp_path):
    """A run held by another live process (here: this test's): graph, snap, view and a synth writing inside RUN
    refuse with exit 2 and change nothing; a synth writing elsewhere only reads, and runs."""
    graph_before = (snapped / "graph.json").read_bytes()
    with RunLock(snapped, "a test holding the run"):
        for args in [("graph", snapped, "--force"), ("snap", snapped), ("view", snapped),
                     ("synth", snapped, "--walk", "2", "-o", snapped / "walk.bvh")]:
            refused(stmcl(*args), "is in use by", "a test holding the run")
        p = stmcl("synth", snapped, "--walk", "2", "-o", tmp_path / "walk.bvh")
        assert p.returncode == 0, p.stderr
    assert (snapped / "graph.json").read_bytes() == graph_before
    assert not (snapped / "walk.bvh").exists() and not (snapped / ".lock").exists()
    p = stmcl("view", snapped)  # the lock released: the stage runs and releases it again
    assert p.returncode == 0, p.stderr
    assert not (snapped / ".lock").exists()


def test_every_input_that_is_not_a_regular_file_is_refused_at_once(snapped, tmp_path):
    """FIFOs and /dev/zero as every kind of input (option files and the run's own files): exit 2 naming the
    file within seconds, never a hang or a read until the memory runs out."""
    fifo, zero = tmp_path / "fifo.csv", tmp_path / "zero.json"
    os.mkfifo(fifo)
    zero.symlink_to("/dev/zero")
    corpus = os.path.dirname(json.loads((snapped / "manifest.json").read_text())["clips"][0]["path"])
    for bad, kind in ((fifo, "a FIFO"), (zero, "a device")):
        for args in [("synth", snapped, "--path", bad), ("synth", snapped, "--commands", bad),
                     ("synth", snapped, "--walk", "2", "--labels", bad), ("graph", snapped, "--force", "--hubs", bad),
                     ("match", corpus, "-t", "q0.05", "-o", tmp_path / "R", "--joint-weights", bad)]:
            refused(stmcl(*args, timeout=60), str(bad), kind, "not a regular file")
    for name in ("manifest.json", "graph.json"):
        run = tmp_path / f"run-{name}"
        shutil.copytree(snapped, run)
        (run / name).unlink()
        os.mkfifo(run / name)
        refused(stmcl("synth", run, "--walk", "2", timeout=60), name, "a FIFO")
    run = tmp_path / "run-matches"
    shutil.copytree(snapped, run)
    for name in ("matches.parquet", "matches.csv"):
        if (run / name).exists():
            (run / name).unlink()
            os.mkfifo(run / name)
    refused(stmcl("graph", run, "--force", timeout=60), "a FIFO")


def test_json_nested_too_deep_is_a_clear_error(snapped, tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    refused(stmcl("graph", snapped, "--force", "--hubs", deep), "nested too deep")
