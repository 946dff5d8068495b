"""Issue 26, outputs and locks: no output replaces a device, a FIFO, a folder, an input or a run's own file; every
output of a command is checked before any is written; every stage that writes into RUN holds the run lock."""

from __future__ import annotations

import json
import os
import shutil
import stat

import numpy as np
import pytest

from conftest import run_ok, stmcl
from stmcl.errors import StmclError
from stmcl.lock import RunLock
from stmcl.run import check_outputs


def refused(p, *needles):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in p.stderr, p.stderr


def refused_here(*args):
    """``stmcl ARGS`` in this process (click's runner: no interpreter start per case), as a CompletedProcess."""
    import subprocess

    from click.testing import CliRunner

    from stmcl.cli import main

    r = CliRunner().invoke(main, [str(a) for a in args])
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return subprocess.CompletedProcess(args, r.exit_code, r.stdout, r.stderr if r.stderr else r.output)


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
        refused(refused_here(*args), needle)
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


def test_stages_that_only_read_run_take_no_lock(snapped, tmp_path):
    """view -o and synth -o outside RUN only read it: they run while another process holds the lock, and write
    nothing into RUN, so a run on a read-only archive can still be played."""
    before = sorted(p.name for p in snapped.iterdir())
    with RunLock(snapped, "a test holding the run"):
        p = stmcl("view", snapped, "-o", tmp_path / "v.html")
        assert p.returncode == 0 and (tmp_path / "v.html").exists(), p.stderr
        p = stmcl("synth", snapped, "--walk", "2", "-o", tmp_path / "w.bvh")
        assert p.returncode == 0 and (tmp_path / "w.bvh").exists(), p.stderr
    assert sorted(p.name for p in snapped.iterdir()) == before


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


def test_values_that_would_exhaust_the_machine_or_crash_are_refused(snapped, tmp_path):
    """Issue 26's values (items 2 and 7): each is exit 2 with a message within seconds, or a bounded search that
    stops and says so (exit 3)."""
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from test_hostile import bvh

    corpus = os.path.dirname(json.loads((snapped / "manifest.json").read_text())["clips"][0]["path"])
    out = tmp_path / "R"
    (tmp_path / "far.csv").write_text("x,z\n0,0\n1e300,0\n")
    (tmp_path / "many.csv").write_text("x,z\n" + "".join(f"{k},{k % 2}\n" for k in range(10_001)))
    (tmp_path / "typed.csv").write_text("x,z\n0,0\n2_4,0\n")
    (tmp_path / "empty.csv").write_text("time,heading\n0,\n1,30\n")
    (tmp_path / "late.csv").write_text("time,heading\n1e9,30\n")
    (tmp_path / "ft").mkdir()
    (tmp_path / "ft" / "a.bvh").write_text(bvh(frames=40, frame_time="5e-324"))
    (tmp_path / "ft" / "b.bvh").write_text(bvh(frames=40))
    cases = [(("match", corpus, "-t", "q0.05", "-o", out, "--window-half", "1000000000"), "longer than the longest"),
             (("match", corpus, "-t", "q0.05", "-o", out, "--min-gap", "1000000000000"), "more than the corpus"),
             (("match", corpus, "-t", "q0.05", "-o", out, "--seed", "-1"), "--seed"),
             (("match", corpus, "-t", "q0.05", "-o", out, "--tile", "1"), "--tile"),
             (("match", tmp_path / "ft", "-t", "q0.5", "-o", out), "frames per second"),
             (("example-corpus", tmp_path / "ec", "--seed", "-1"), "--seed"),
             (("synth", snapped, "--walk", "5", "--seed", "-1"), "--seed"),
             (("synth", snapped, "--walk", "1e9"), "at most 3600 s"),
             (("synth", snapped, "--walk", "2_4"), "ASCII digits"),
             (("synth", snapped, "--walk", "２４"), "ASCII digits"),
             (("synth", snapped, "--walk", "1e400"), "too large"),
             (("synth", snapped, "--target", "1e7,0"), "at most 3600 s"),
             (("synth", snapped, "--path", tmp_path / "far.csv"), "at most 3600 s"),
             (("synth", snapped, "--path", tmp_path / "many.csv"), "at most 10,000"),
             (("synth", snapped, "--path", tmp_path / "typed.csv"), "'2_4' is not a number"),
             (("synth", snapped, "--commands", tmp_path / "empty.csv"), "the first heading is empty"),
             (("synth", snapped, "--commands", tmp_path / "late.csv"), "at most 3600 s"),
             (("bench", "--sizes", "1000000000"), "1 to 400,000 frames"),
             (("bench", "--sizes", "２４"), "ASCII digits")]
    for args, needle in cases:
        refused(refused_here(*args), needle)
    assert not out.exists()
    p = stmcl("synth", snapped, "--walk", "1e-9")  # the shortest walk is one edge, never an IndexError
    assert p.returncode == 0, p.stderr
    p = stmcl("synth", snapped, "--target", "3000,0", "--plan-limit", "0.05", timeout=60)
    assert p.returncode == 3 and "stopped at --plan-limit 0.05 s" in p.stderr, p.stderr
    for mode in (("--target", "300,0"), ("--path", tmp_path / "line.csv")):  # a limit over before the first step
        (tmp_path / "line.csv").write_text("0,0\n0,300\n")
        p = stmcl("synth", snapped, *mode, "--plan-limit", "1e-9", timeout=60)
        assert p.returncode == 3 and "stopped at --plan-limit 1e-09 s" in p.stderr, p.stderr
    run = tmp_path / "RUN2"
    shutil.copytree(snapped, run)
    p = stmcl("graph", run, "--force", "--max-edge-seconds", "1e308")  # as unlimited, not an OverflowError
    assert p.returncode == 0, p.stderr


def _damage(snapped, tmp_path, name, change):
    run = tmp_path / name
    shutil.copytree(snapped, run)
    change(run)
    return run


def _edit_json(file, change):
    data = json.loads(file.read_text())
    change(data)
    file.write_text(json.dumps(data))


def test_damage_that_passed_silently_is_refused(snapped, tmp_path):
    """Issue 26 item 5: a matches file changed by a byte (its checksum), halved or doubled (its count, in a run
    without checksums), manifest clips reordered or its settings edited (the matches' own metadata), a graph.json
    of another major version, a snapped clip swapped or outside RUN/clips, a negative motion_root: exit 2 naming
    the file."""
    import pyarrow.parquet as pq

    def unsummed(run):  # a run from before the checksums: the reader's own checks are what stands
        _edit_json(run / "manifest.json", lambda m: m["outputs"].pop("sha256"))

    def halve(run):
        unsummed(run)
        table = pq.read_table(run / "matches.parquet")
        pq.write_table(table.slice(0, table.num_rows // 2), run / "matches.parquet")

    def double(run):
        import pyarrow as pa

        unsummed(run)
        table = pq.read_table(run / "matches.parquet")
        pq.write_table(pa.concat_tables([table, table]), run / "matches.parquet")

    def reorder(run):
        _edit_json(run / "manifest.json", lambda m: m["clips"].reverse())

    def csv_row(run, edit):
        (run / "matches.parquet").unlink()  # an older run: matches.csv only, no checksums recorded
        unsummed(run)
        lines = (run / "matches.csv").read_text().splitlines()
        cells = lines[1].split(",")
        edit(cells)
        lines[1] = ",".join(cells)
        (run / "matches.csv").write_text("\n".join(lines) + "\n")

    def flip_a_byte(file):
        data = bytearray(file.read_bytes())
        data[len(data) // 2] ^= 1
        file.write_bytes(bytes(data))

    cases = [(lambda run: flip_a_byte(run / "matches.parquet"), ("graph", "--force"), "not the file the match wrote"),
             (lambda run: csv_row(run, lambda c: c.__setitem__(1, "1" * 30)), ("graph", "--force"),
              "not a stmcl matches file"),
             (lambda run: csv_row(run, lambda c: c.__setitem__(8, "x" * 200_000)), ("graph", "--force"),
              "not a stmcl matches file"),
             (halve, ("graph", "--force"), "but manifest.json counts"),
             (double, ("graph", "--force"), "but manifest.json counts"),
             (reorder, ("graph", "--force"), "other clips (or another order)"),
             (lambda run: _edit_json(run / "graph.json", lambda g: g.update(version="2.0.0")),
              ("synth", "--walk", "2"), "version '2.0.0'"),
             (lambda run: _edit_json(run / "graph.json", lambda g: g["snap"]["edges"][0].update(file="/etc/passwd")),
              ("synth", "--walk", "2"), "outside"),
             (lambda run: _edit_json(run / "graph.json", lambda g: g["snap"]["edges"][0].update(
                 file="clips/../../" + run.name + "/manifest.json")), ("view",), "outside"),
             (lambda run: _edit_json(run / "graph.json", lambda g: g["snap"].update(motion_root=-1)),
              ("synth", "--walk", "2"), "motion_root -1"),
             (lambda run: (run / "clips" / "0.bvh").write_text((run / "clips" / "1.bvh").read_text()),
              ("synth", "--walk", "2"), "not the clip snap wrote"),
             (lambda run: _edit_json(run / "graph.json", lambda g: g["edges"][0].update(clip=0.0)),
              ("synth", "--walk", "2"), "is not a whole number"),
             (lambda run: _edit_json(run / "manifest.json", lambda m: m["clips"][0].pop("sha256")),
              ("graph", "--force"), "no 'sha256'"),
             (lambda run: _edit_json(run / "manifest.json", lambda m: m.update(position_channels="add")),
              ("graph", "--force"), "position_channels replace, but manifest.json says add"),
             (lambda run: _edit_json(run / "manifest.json", lambda m: m["weights"].update(
                 joint_weight_values=[0.0] * len(m["weights"]["joint_weight_values"]))),
              ("graph", "--force"), "other weights"),
             (lambda run: _edit_json(run / "manifest.json", lambda m: m["threshold"].update(value=1e308)),
              ("graph", "--force"), "manifest.json says 1e+308")]
    for k, (change, (command, *args), needle) in enumerate(cases):
        run = _damage(snapped, tmp_path, f"run{k}", change)
        refused(refused_here(command, run, *args), needle)


def test_same_joint_names_in_another_rotation_order_are_another_skeleton(tmp_path):
    """Issue 26 item 6: merged, the clips' Euler angles would be read in the wrong order (snap then failed with a
    misleading C1 message); refused, naming the joint, or skipped with --skip-mismatched."""
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from test_hostile import bvh

    corpus, names = tmp_path / "corpus", ["Hips", "LeftFoot", "RightFoot"]
    corpus.mkdir()
    for k in range(3):
        (corpus / f"a{k}.bvh").write_text(bvh(frames=40, names=names))
    other = bvh(frames=40, names=names).replace("CHANNELS 3 Zrotation Xrotation Yrotation",
                                             "CHANNELS 3 Yrotation Xrotation Zrotation")
    (corpus / "b.bvh").write_text(other)
    refused(stmcl("-q", "match", corpus, "-t", "q0.5", "-o", tmp_path / "R", "--images", "none"),
            "b.bvh", "'LeftFoot' has channels Yrotation Xrotation Zrotation", "--skip-mismatched")
    from stmcl.corpus import load_corpus

    assert [c.name for c in load_corpus(corpus, skip_mismatched=True).clips] == ["a0", "a1", "a2"]


def test_a_bone_of_another_length_is_another_body_and_end_site_tips_are_converted(tmp_path):
    """Issue 26 item 6: a skeleton is its OFFSETs too. A bone of another length is another body: refused, naming
    the joint (or skipped with --skip-mismatched), never merged. An End Site's OFFSET (no channel moves it) is
    converted: the first clip's is used, and the manifest counts it. OFFSETs that position channels replace, or
    that differ by print rounding, are one skeleton."""
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from test_hostile import bvh
    from stmcl.corpus import load_corpus

    def with_offset(joint: str, offset: str) -> str:
        lines = bvh(frames=40, names=["Hips", "LeftFoot", "RightFoot"]).splitlines()
        at = next(n for n, line in enumerate(lines) if line.strip().endswith(joint)) + 2
        assert "OFFSET" in lines[at], lines[at]
        lines[at] = lines[at].split("OFFSET")[0] + f"OFFSET {offset}"
        return "\n".join(lines) + "\n"

    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "a0.bvh").write_text(bvh(frames=40, names=["Hips", "LeftFoot", "RightFoot"]))
    (corpus / "a1.bvh").write_text(bvh(frames=40, names=["Hips", "LeftFoot", "RightFoot"]).replace(
        "End Site { OFFSET 0 5 0 }", "End Site { OFFSET 0 7 0 }"))
    (corpus / "a2.bvh").write_text(with_offset("LeftFoot", "0 10.000001 0"))  # print rounding
    (corpus / "a3.bvh").write_text(with_offset("Hips", "0 50 0"))  # its position channels replace it
    (corpus / "b.bvh").write_text(with_offset("RightFoot", "0 13 0"))
    p = stmcl("-q", "match", corpus, "-t", "q0.5", "-o", tmp_path / "R", "--images", "none")
    refused(p, "b.bvh", "'RightFoot' has OFFSET 0 13 0 where it has 0 10 0", "another body", "--skip-mismatched")
    assert not (tmp_path / "R").exists()
    c = load_corpus(corpus, skip_mismatched=True)
    assert [x.name for x in c.clips] == ["a0", "a1", "a2", "a3"]
    assert [x.end_sites_replaced for x in c.clips] == [0, 1, 0, 0]
    assert all(x.motion.skeleton is c.skeleton for x in c.clips)
    tip = len(c.skeleton.joints) - 1  # the End Site: 5 units from its joint in every clip, a1's too
    assert np.allclose(np.linalg.norm(c.clips[1].positions[:, tip] - c.clips[1].positions[:, tip - 1], axis=1), 5.0)
    corpus_ok = tmp_path / "ok"
    corpus_ok.mkdir()
    for name in ("a0", "a1", "a2", "a3"):
        (corpus_ok / f"{name}.bvh").write_bytes((corpus / f"{name}.bvh").read_bytes())
    run_ok("-q", "match", corpus_ok, "-t", "1", "-o", tmp_path / "OK", "--images", "none")
    clips = json.loads((tmp_path / "OK" / "manifest.json").read_text())["clips"]
    assert [x.get("end_sites_replaced") for x in clips] == [None, 1, None, None]


def test_a_bad_scheduler_address_is_one_line(tmp_path, mini_dir):
    """Issue 26 item 9: a scheduler address Dask cannot parse is refused before a Client exists (a half-made one
    printed its own traceback after the message)."""
    pytest.importorskip("distributed")
    for address, needle in (("notaurl::", "not a Dask scheduler address"), ("nonsense://a:1", "unknown protocol")):
        p = stmcl("-q", "match", mini_dir, "-t", "q0.05", "-o", tmp_path / "R", "--scheduler", address,
                  "--connect-timeout", "2", timeout=60)
        refused(p, needle)
        assert "Exception ignored" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_snap_workers_end_quietly(snapped):
    """snap's forked workers inherited the command's SIGTERM handler, and the pool's close printed a traceback
    from each of them (exit 0)."""
    p = stmcl("snap", snapped, "--jobs", "2")
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "Terminated" not in p.stderr, p.stderr


def test_a_changed_overview_is_said_and_the_page_still_made(snapped):
    """The overview image's checksum is checked too: a changed one is a warning and a note in the page's panel (a
    damaged picture must not cost the page), never shown as the run's distances."""
    exr = snapped / "distances" / "overview.exr"
    if not exr.exists():
        pytest.skip("this run has no overview image")
    data = bytearray(exr.read_bytes())
    data[-10] ^= 1
    exr.write_bytes(bytes(data))
    p = stmcl("view", snapped)
    assert p.returncode == 0, p.stderr
    assert "stmcl: warning:" in p.stderr and "overview.exr: not the file the match wrote" in p.stderr, p.stderr
    assert "not the file the match wrote" in (snapped / "view.html").read_text()
