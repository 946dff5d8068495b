"""The command line's exit codes for the user's environment: a path that cannot be made is exit 2 with a
one-line message naming it, not an internal error (1). And the habits every command shares: -q/-v before or
after the subcommand, help texts with real metavars and units, summary lines with units and no None, the
example corpus's synth inputs."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from conftest import MINI_DIR, cli, cli_ok, stmcl


@pytest.mark.parametrize("where", ["under-a-file", "empty"])
def test_unwritable_output_is_exit_2(tmp_path, where):
    if not MINI_DIR.is_dir():
        pytest.skip(f"{MINI_DIR} absent")
    afile = tmp_path / "afile"
    afile.write_text("")
    out = {"under-a-file": afile / "run", "empty": ""}[where]
    p = stmcl("-q", "match", MINI_DIR, "--threshold", "q0.05", "-o", out, "--images", "none")
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("stmcl: error: ") and "internal error" not in p.stderr, p.stderr
    assert repr(str(out)) in lines[0]
    assert afile.read_text() == "" and sorted(x.name for x in tmp_path.iterdir()) == ["afile"]


def test_sigterm_cleans_up_like_ctrl_c(tmp_path):
    """SIGTERM (a batch scheduler's wall time) mid-match: exit 143, no run lock and no partial folder left
    (saved tiles stay for the rerun to resume)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import BANDAI_DIR

    if not BANDAI_DIR.is_dir():
        pytest.skip(f"{BANDAI_DIR} absent")
    run = tmp_path / "RUN"
    exe = os.path.join(os.path.dirname(sys.executable), "stmcl")
    p = subprocess.Popen([exe, "-q", "match", str(BANDAI_DIR), "--threshold", "q0.01", "-o", str(run), "--engine",
                          "numpy", "--tile", "128", "--images", "all"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    t0 = time.time()
    while time.time() - t0 < 60 and p.poll() is None and not list(run.glob(".partial-*")):
        time.sleep(0.05)
    if p.poll() is not None:
        pytest.skip("the match finished before it could be interrupted")
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err, err
    left = sorted(x.name for x in run.iterdir()) if run.exists() else []
    assert not [n for n in left if n == ".lock" or n.startswith(".partial-")], left


def test_full_disk_is_exit_2_and_leaves_nothing(tmp_path):
    """A full disk (a 200 KiB tmpfs, where this machine lets root mount one): exit 2, 'No space left on
    device', no partial folder and no run lock left."""
    import subprocess

    if not MINI_DIR.is_dir():
        pytest.skip(f"{MINI_DIR} absent")
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(tiny)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (not root, or a container without mounts)")
    try:
        p = stmcl("-q", "match", MINI_DIR, "--threshold", "q0.05", "-o", tiny / "run")
        assert p.returncode == 2 and "No space left on device" in p.stderr, p.stderr
        assert " tiles" in p.stderr and ("need about" in p.stderr or "before the first of" in p.stderr), p.stderr
        assert "Traceback" not in p.stderr and "internal error" not in p.stderr
        assert list(tiny.iterdir()) == [] or [x.name for x in tiny.iterdir()] == ["run"] and \
            not [x for x in (tiny / "run").iterdir() if x.name == ".lock" or x.name.startswith(".partial")]
    finally:
        subprocess.run(["umount", str(tiny)], capture_output=True)


def test_graph_on_a_full_disk_leaves_neither_half(tmp_path):
    """graph.png and graph.json go together: on a disk with room for graph.png but not graph.json, neither is
    left (no graph.png without its graph.json, no temporary file), exit 2."""
    import os
    import shutil
    import subprocess

    if not MINI_DIR.is_dir():
        pytest.skip(f"{MINI_DIR} absent")
    run = tmp_path / "run"
    p = stmcl("-q", "match", MINI_DIR, "--threshold", "q0.05", "-o", run, "--images", "none")
    assert p.returncode == 0, p.stderr
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    size = sum(f.stat().st_size for f in run.rglob("*") if f.is_file())
    probe = tmp_path / "probe"  # how large graph.png and graph.json are for this run
    shutil.copytree(run, probe)
    assert stmcl("-q", "graph", probe).returncode == 0
    png = (probe / "graph.png").stat().st_size
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={2 * size // 1024 + 512}k", "tmpfs", str(tiny)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (not root, or a container without mounts)")
    try:
        shutil.copytree(run, tiny / "run")
        with open(tiny / "filler", "wb", buffering=0) as fh:  # then leave room for graph.png, not for graph.json
            try:
                while True:
                    fh.write(b"\0" * 4096)
            except OSError:
                pass
        pages = -(-png // 4096) + 1  # graph.png's pages and one more: graph.json needs two
        os.truncate(tiny / "filler", max((tiny / "filler").stat().st_size - pages * 4096, 0))
        p = stmcl("-q", "graph", tiny / "run")
        assert p.returncode == 2 and "No space left on device" in p.stderr and "graph.json" in p.stderr, p.stderr
        left = sorted(x.name for x in (tiny / "run").iterdir())
        assert "graph.json" not in left and "graph.png" not in left and not [n for n in left if "tmp" in n], left
    finally:
        subprocess.run(["umount", str(tiny)], capture_output=True)


# --- habits every command shares (issue 17): -q/-v anywhere, help texts, summaries, example inputs --------------

@pytest.fixture
def run_copy(example_run, tmp_path):
    """A copy of the example run before snap (graph and snap rewrite graph.json; the session's run stays as it
    is; without the snapped clips a new graph needs no --force)."""
    run = tmp_path / "RUN"
    shutil.copytree(example_run, run, ignore=shutil.ignore_patterns("clips", "view.html"))
    return run


def test_every_subcommand_takes_q_and_v():
    from stmcl.cli import main

    for name, command in main.commands.items():
        opts = {o for p in command.params for o in p.opts}
        assert {"-q", "--quiet", "-v", "--verbose"} <= opts, (name, sorted(opts))


def test_q_and_v_after_the_subcommand_add_to_the_group_s(run_copy):
    r = cli_ok("graph", run_copy, "-q")
    # -q: warnings only, no summary lines
    assert r.stdout == "" and all(line.startswith("stmcl: warning: ") for line in r.stderr.splitlines()), r.output
    r = cli_ok("graph", run_copy)
    assert " hubs, " in r.stderr and "stmcl: info:" not in r.stderr and "stmcl: debug:" not in r.stderr, r.stderr
    r = cli_ok("graph", run_copy, "-v")  # the stage's details
    assert "stmcl: info: timings: graph " in r.stderr and "stmcl: debug:" not in r.stderr, r.stderr
    r = cli_ok("-q", "graph", run_copy, "-v")  # the counts add up: back to the default
    assert " hubs, " in r.stderr and "stmcl: info:" not in r.stderr, r.stderr
    r = cli_ok("-v", "graph", run_copy, "-v")  # -vv: stmcl's debug lines
    assert "stmcl: debug: graph: run=" in r.stderr, r.stderr


def test_v_shows_the_match_stage_s_device_and_timings(example_run, tmp_path):
    corpus = example_run.parent / "corpus"
    r = cli_ok("match", corpus, "-t", "q0.05", "-o", tmp_path / "RUN", "--images", "none", "-v")
    assert "stmcl: info: device: " in r.stderr and "stmcl: info: timings: load " in r.stderr, r.stderr
    assert "squared corpus units" in r.stderr


def test_vv_is_stmcl_s_debug_only_vvv_lets_other_libraries_through(run_copy):
    """A fresh process, as a user runs it: graph draws graph.png with matplotlib, whose font manager
    logs hundreds of debug lines."""
    p = stmcl("graph", run_copy, "-vv")
    assert p.returncode == 0, p.stderr
    assert "stmcl: debug: graph: run=" in p.stderr and "stmcl: info: " in p.stderr, p.stderr
    assert "matplotlib" not in p.stderr and "PIL" not in p.stderr and "font" not in p.stderr, p.stderr[:3000]
    p = stmcl("-v", "graph", run_copy, "-vv")
    assert p.returncode == 0, p.stderr
    assert "stmcl: debug: matplotlib" in p.stderr, p.stderr[:3000]


def test_help_texts_name_their_values_and_units():
    """No click default metavar (FLOAT, TEXT, INTEGER, PATH) in any --help, no literal %%, the window
    half-width as what it is, and units where a number has one."""
    from stmcl.cli import main

    helps = {name: cli_ok(name, "--help").stdout for name in main.commands}
    helps["stmcl"] = cli_ok("--help").stdout
    for name, text in helps.items():
        assert not re.search(r"\b(FLOAT|TEXT|INTEGER|PATH|FILENAME)\b", text), (name, text)
        assert "%%" not in text, (name, text)
        for option in ("-q, --quiet", "-v, --verbose"):
            assert option in text, (name, option)
    match = " ".join(helps["match"].split())
    assert "--window-half FRAMES" in match and "2h+1" in match and "h = 5, an 11-frame window" in match, match
    assert "--memory-budget MiB" in match and "--connect-timeout SECONDS" in match and "squared corpus units" in match
    synth = " ".join(helps["synth"].split())
    for part in ("--walk SECONDS", "--target X,Z[,DEG]", "--path FILE.csv", "--commands FILE.csv",
                 "--tolerance LENGTH", "(default 6 % of the skeleton's height)", "--heading-tolerance DEG",
                 "-o, --output FILE.bvh", "--beam N", "corpus units"):
        assert part in synth, (part, synth)
    assert "--hubs FILE.json" in helps["graph"] and "--max-edge-seconds SECONDS" in helps["graph"]


def test_summary_lines_give_units_and_never_print_none(run_copy, tmp_path):
    """graph, snap and every synth mode on the example run: each human line on stderr has its units and no
    Python None (a command no clip answered, a settle time past the next command: said in words)."""
    lines = []
    r = cli_ok("graph", run_copy)
    assert " s (min/median/max)" in r.stderr and "% of the corpus frames" in r.stderr, r.stderr
    lines += r.stderr.splitlines()
    r = cli_ok("snap", run_copy)
    assert all(unit in r.stderr for unit in ("corpus units/frame", "corpus units over", "corpus units per frame")), \
        r.stderr
    lines += r.stderr.splitlines()
    inputs = _example_inputs(tmp_path)
    for mode, value, unit in (("--walk", "5", " s, "), ("--path", inputs["path"], "corpus units"),
                              ("--target", "300,200,90", "corpus units, heading error"),
                              ("--commands", inputs["commands"], "corpus units/s")):
        r = cli_ok("synth", run_copy, mode, value, "-o", tmp_path / "m.bvh")
        assert unit in r.stderr and "planning " in r.stderr and " ms" not in r.stderr, r.stderr
        lines += r.stderr.splitlines()
    assert lines and not [line for line in lines if "None" in line], lines


def test_a_steering_row_without_values_is_said_in_words():
    from stmcl.cli.synth import _command_row

    row = _command_row({"time": 6.0, "heading": None, "speed": None, "latency": None, "settle": None})
    assert "None" not in row and "heading free" in row and "speed free" in row and "not settled" in row, row
    row = _command_row({"time": 3.0, "heading": 60.0, "speed": 120.0, "latency": 0.333, "settle": 2.467})
    assert row == "t=   3.00 s  heading 60°  speed 120 corpus units/s  latency 0.33 s  settled in 2.47 s", row


def _example_inputs(folder):
    r = cli_ok("example-corpus", folder / "corpus", "--json")
    return json.loads(r.stdout)["synth_inputs"]


def test_example_corpus_writes_synth_inputs_that_match_skips_and_synth_follows(example_run, tmp_path):
    """path.csv and steer.csv beside the clips: not read by `stmcl match DIR` (.bvh only), accepted by
    `stmcl synth` on the example run, the path's end reached."""
    from stmcl.corpus import list_bvh_files

    corpus = example_run.parent / "corpus"  # written by the example-corpus command, as the README says
    path, steer = corpus / "path.csv", corpus / "steer.csv"
    assert path.is_file() and steer.is_file()
    assert all(f.endswith(".bvh") for f in list_bvh_files(corpus)) and len(list_bvh_files(corpus)) == 8
    r = cli_ok("synth", example_run, "--path", path, "-o", tmp_path / "path.bvh", "--json")
    s = json.loads(r.stdout)
    assert s["ok"] and s["metrics"]["reached_end"] and s["metrics"]["path_length"] > 500, s["metrics"]
    r = cli_ok("synth", example_run, "--commands", steer, "-o", tmp_path / "steer.bvh", "--json")
    commands = json.loads(r.stdout)["metrics"]["commands"]
    assert [c["time"] for c in commands] == [0, 3, 6, 9] and commands[-1]["speed"] == 150, commands
    assert (tmp_path / "path.bvh").is_file() and (tmp_path / "steer.bvh").is_file()
    assert _example_inputs(tmp_path) == {"path": str(tmp_path / "corpus" / "path.csv"),
                                         "commands": str(tmp_path / "corpus" / "steer.csv")}


@pytest.mark.parametrize("args", [["--min-members", "0"], ["--max-hubs", "0"], ["--hubs-only"],
                                  ["--max-edge-seconds", "0"]])
def test_graph_options_are_checked_in_one_place_the_cli_and_the_api_say_the_same(tmp_path, args):
    """cli/graph.py calls GraphOptions.check (issue 23 item 3): the CLI's refusal is the API's GraphError, word for
    word, before any run folder is read."""
    from stmcl.stages.graph import GraphError, GraphOptions

    names = {"--min-members": "min_members", "--max-hubs": "max_hubs", "--max-edge-seconds": "max_edge_seconds"}
    settings = {names[args[0]]: float(args[1]) if "seconds" in args[0] else int(args[1])} if len(args) == 2 \
        else {"hubs_only": True}
    with pytest.raises(GraphError) as api:
        GraphOptions(**settings).check()
    r = cli("graph", tmp_path / "no-run", *args)
    assert r.exit_code == 2 and f"stmcl: error: {api.value}" in r.output, r.output
