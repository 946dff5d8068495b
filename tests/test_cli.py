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
