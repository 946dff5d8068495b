"""Every file and folder the stages write honours the umask (0640/0750 under umask 027; 0644/0755 under
022), as files made by any other tool would: colleagues on a shared machine can read the results."""

from __future__ import annotations

import os
import stat
import subprocess

from conftest import STMCL


def _run(*args, cwd):
    p = subprocess.run([str(STMCL), "-q", *map(str, args)], cwd=cwd, capture_output=True, text=True,
                       preexec_fn=lambda: os.umask(0o027), stdin=subprocess.DEVNULL, timeout=600)
    assert p.returncode == 0, f"stmcl {' '.join(map(str, args))}: {p.returncode}\n{p.stderr[-2000:]}"


def test_outputs_honour_the_umask(tmp_path):
    _run("example-corpus", "corpus", cwd=tmp_path)
    _run("match", "corpus", "--threshold", "q0.05", "-o", "run", cwd=tmp_path)
    _run("graph", "run", cwd=tmp_path)
    _run("snap", "run", cwd=tmp_path)
    _run("synth", "run", "--walk", "5", "-o", "walk.bvh", "--preview", "walk.png", cwd=tmp_path)
    _run("view", "run", cwd=tmp_path)
    wrong, seen = [], 0
    for folder, dirs, files in os.walk(tmp_path):
        for name in dirs + files:
            path = os.path.join(folder, name)
            mode = stat.S_IMODE(os.lstat(path).st_mode)
            want = 0o750 if os.path.isdir(path) else 0o640
            seen += 1
            if mode != want:
                wrong.append(f"{os.path.relpath(path, tmp_path)}: {mode:o} (want {want:o})")
    assert seen > 20 and not wrong, wrong
