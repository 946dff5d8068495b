"""The package is typed: mypy finds it after `pip install -e .` and checks it clean in default mode."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def mypy(*args, cwd) -> subprocess.CompletedProcess:
    pytest.importorskip("mypy", reason="mypy is in the test extra: pip install -e '.[test]'")
    return subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_the_package_is_mypy_clean():
    p = mypy("-p", "stmcl", cwd=ROOT)  # setup.cfg's [mypy]: third-party modules without stubs are not followed
    assert p.returncode == 0 and "Success" in p.stdout, p.stdout[-6000:] + p.stderr[-2000:]


def test_a_users_code_is_checked_against_the_api(tmp_path):
    """From a folder of the user's, with no configuration of ours: mypy finds the installed package (a plain
    path on sys.path, not an import hook it cannot follow) and types the API's calls."""
    (tmp_path / "user.py").write_text(
        "import stmcl\n"
        "summary = stmcl.synth('run', stmcl.SynthOptions('walk', seconds=10))\n"
        "motion: stmcl.SynthMotion = summary['motion']\n"
        "reveal_type(stmcl.graph)\n"
        "stmcl.GraphOptions(min_members='3')\n")
    p = mypy("user.py", cwd=tmp_path)
    assert "import-not-found" not in p.stdout and "Cannot find implementation" not in p.stdout, p.stdout
    assert 'Revealed type is "def (run: Any, options: stmcl.stages.graph.GraphOptions' in p.stdout, p.stdout
    assert 'user.py:5: error: Argument "min_members" to "GraphOptions" has incompatible type "str"' in p.stdout, \
        p.stdout
