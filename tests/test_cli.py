"""The command line's exit codes for the user's environment: a path that cannot be made is exit 2 with a
one-line message naming it, not an internal error (1)."""

from __future__ import annotations

import pytest

from conftest import MINI_DIR, stmcl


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
