"""The Python API (``import stmcl``), ``python -m stmcl``, shell completion and the package's files."""

from __future__ import annotations

import configparser
import importlib
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stmcl

ROOT = Path(__file__).resolve().parents[1]
PUBLIC_MODULES = ["bvh", "corpus", "clouds", "stages.match", "context", "stages.hubs", "stages.graph", "stages.snap",
                  "stages.synth", "stages.view", "floor", "errors", "run", "api"]
STAGES = ["example_corpus", "load_corpus", "match", "graph", "suggest_hubs", "snap", "synth", "view", "open_run"]


def _python(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def test_python_m_stmcl_help_and_version():
    help_ = _python("-m", "stmcl", "--help")
    assert help_.returncode == 0, help_.stderr
    assert help_.stdout.startswith("Usage: stmcl [OPTIONS] COMMAND [ARGS]...")
    for command in ("match", "graph", "snap", "synth", "view", "example-corpus"):
        assert re.search(rf"^\s+{command}\b", help_.stdout, re.M), command
    version = _python("-m", "stmcl", "--version")
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == f"stmcl, version {stmcl.__version__}"
    sub = _python("-m", "stmcl", "match", "--help")
    assert sub.stdout.startswith("Usage: stmcl match [OPTIONS] CORPUS...")
    bad = _python("-m", "stmcl", "no-such-command")
    assert bad.returncode == 2 and "Usage: stmcl " in bad.stderr


@pytest.mark.parametrize("what", ["stmcl", "stmcl.cli"])
def test_import_stmcl_loads_no_heavy_module(what):
    """Neither the package nor the command line (every `stmcl …` starts with it) loads what only a stage needs."""
    heavy = ("pyopencl", "matplotlib", "scipy", "dask", "distributed", "pyarrow", "pygltflib", "PIL", "OpenEXR",
             "numba")
    out = _python("-c", f"import {what}, sys; print(*(m in sys.modules for m in {heavy!r}))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False"] * len(heavy), dict(zip(heavy, out.stdout.split()))


def test_no_function_of_the_package_face_shadows_a_module():
    """Issue 23: the stages live in stmcl.stages, so `import stmcl.stages.match` then `stmcl.stages.match.MatchOptions`
    works for every stage module, the face's stage names stay functions after every module is imported, and no
    attribute of the face has the name of one of its submodules unless it is that submodule."""
    code = ("import importlib, pkgutil, types, stmcl, stmcl.stages\n"
            "import stmcl.stages.match, stmcl.stages.graph, stmcl.stages.hubs, stmcl.stages.snap, stmcl.stages.cuts\n"
            "import stmcl.stages.footplants, stmcl.stages.synth, stmcl.stages.view, stmcl.cli\n"
            "reached = [stmcl.stages.match.MatchOptions, stmcl.stages.graph.GraphOptions,\n"
            "           stmcl.stages.hubs.HubChooser, stmcl.stages.snap.run_snap, stmcl.stages.cuts.junction_cuts,\n"
            "           stmcl.stages.footplants.clean_feet, stmcl.stages.synth.SynthOptions,\n"
            "           stmcl.stages.view.write_view]\n"
            "for package in (stmcl, stmcl.stages):\n"
            "    for info in pkgutil.iter_modules(package.__path__):\n"
            "        module = importlib.import_module(f'{package.__name__}.{info.name}')\n"
            "        assert getattr(package, info.name) is module, (package.__name__, info.name)\n"
            "print(all(isinstance(getattr(stmcl, n), types.FunctionType)\n"
            "          for n in ('match', 'graph', 'snap', 'synth', 'view')), stmcl.MatchOptions.__module__)")
    out = _python("-c", code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "stmcl.stages.match"]


def test_public_names_exist_and_are_documented():
    assert len(set(stmcl.__all__)) == len(stmcl.__all__)
    for name in stmcl.__all__:
        assert hasattr(stmcl, name), name
    for name in STAGES:
        fn = getattr(stmcl, name)
        assert inspect.isfunction(fn), name
        assert fn.__doc__ and len(fn.__doc__) > 80, name
    for error in ("BvhError", "CorpusError", "MatchError", "GraphError", "SnapError", "SynthError", "ViewError",
                  "RunError"):
        assert issubclass(getattr(stmcl, error), stmcl.StmclError), error
    for name in PUBLIC_MODULES:
        module = importlib.import_module(f"stmcl.{name}")
        assert isinstance(module.__all__, list), name
        missing = [n for n in module.__all__ if not hasattr(module, n)]
        assert not missing, (name, missing)
        assert len(set(module.__all__)) == len(module.__all__), name


def test_match_takes_the_command_lines_options_by_name():
    from stmcl.stages.match import match_settings

    options, corpus, engine = match_settings(threshold="q0.05", fps="native", joints="Hips,Head", min_gap=4,
                                             engine="numpy", memory_budget=64)
    assert (options.threshold, options.min_gap, options.images) == ("q0.05", 4, "auto")
    assert (corpus.fps, corpus.joints, corpus.window_half) == ("native", "Hips,Head", None)
    assert (engine.engine, engine.memory_budget, engine.tile) == ("numpy", 64, None)
    with pytest.raises(stmcl.MatchError, match="no_such_option"):
        stmcl.match("corpus", "run", threshold="q0.05", no_such_option=1)
    with pytest.raises(stmcl.StmclError, match="--tile must be at least 32"):
        stmcl.EngineOptions(engine="numpy", tile=0).make()


def test_bad_input_raises_stmcl_errors(tmp_path):
    with pytest.raises(stmcl.CorpusError, match="no such file or folder"):
        stmcl.match(tmp_path / "missing", tmp_path / "run", threshold="q0.05", engine="numpy")
    with pytest.raises(stmcl.StmclError, match="not a directory|exists and is not a directory"):
        (tmp_path / "file").write_text("x")
        stmcl.example_corpus(tmp_path / "file")
    with pytest.raises(stmcl.RunError):
        stmcl.open_run(tmp_path)


def _readme_python_api_block() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = re.search(r"^## Python API\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "README.md has no '## Python API' section"
    blocks = re.findall(r"^```python\n(.*?)^```", section.group(1), re.S | re.M)
    assert len(blocks) == 1, "the Python API section should hold one python code block"
    return blocks[0]


def test_readme_python_api_example_runs_as_written(tmp_path, monkeypatch, capsys):
    code = _readme_python_api_block()
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md (Python API)", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out
    assert "19 hubs, 101 edges, coverage 87%" in printed
    assert "C0, C1 and foot skate within their bounds: True" in printed
    assert re.search(r"^10\.0 s walk, \d+ edges, .*ok: True$", printed, re.M)
    assert (tmp_path / "example" / "walk.bvh").is_file()
    for name in ("manifest.json", "matches.csv", "graph.json", "graph.png", "clips"):
        assert (tmp_path / "example" / "run" / name).exists(), name
    manifest = (tmp_path / "example" / "run" / "manifest.json").read_text()
    assert '"command": "stmcl.match(\'example/corpus\', \'example/run\', threshold=\'q0.05\', force=True)"' in manifest


def test_shell_completion_scripts():
    env = dict(os.environ, _STMCL_COMPLETE="bash_source")
    out = _python("-m", "stmcl", env=env)
    assert out.returncode == 0, out.stderr
    assert "_stmcl_completion()" in out.stdout and "complete -o nosort -F _stmcl_completion stmcl" in out.stdout
    for shell in ("zsh", "fish"):
        out = _python("-m", "stmcl", env=dict(os.environ, _STMCL_COMPLETE=f"{shell}_source"))
        assert out.returncode == 0 and "_stmcl_completion" in out.stdout, shell
    words = _python("-m", "stmcl", env=dict(os.environ, _STMCL_COMPLETE="bash_complete", COMP_WORDS="stmcl ma",
                                            COMP_CWORD="1"))
    assert words.stdout.split() == ["plain,match"]


def test_package_files():
    assert (ROOT / "stmcl" / "py.typed").is_file()
    assert (ROOT / "stmcl" / "__main__.py").is_file()
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert "py.typed" in [p.strip() for p in cfg["options.package_data"]["stmcl"].split(",")]
    assert cfg["metadata"]["license"] == "MIT"
    license_text = (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License") and "Copyright (c) 2026 the stmcl authors" in license_text
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in changelog


def test_a_wrong_name_or_type_is_a_stmcl_error_naming_the_field(example_run):
    """The option dataclasses are the API's parameters: a value of the wrong type is told by name before any work,
    never a TypeError from deep inside."""
    cases = [(stmcl.graph, {"max_edge_seconds": "2"}, stmcl.GraphError, "GraphOptions.max_edge_seconds"),
             (stmcl.graph, {"min_memberz": 3}, stmcl.GraphError, "no option min_memberz"),
             (stmcl.synth, {"seconds": "2"}, stmcl.SynthError, "SynthOptions.seconds (--walk) must be a number"),
             (stmcl.synth, {"output": 3}, stmcl.SynthError, "SynthOptions.output (--output) must be a path"),
             (stmcl.synth, {"mode": "target", "target": (1, "a")}, stmcl.SynthError, "target must be"),
             (stmcl.synth, {"mode": "path", "path_file": [(0, 0)]}, stmcl.SynthError, "at least two points")]
    for call, changes, error, says in cases:
        with pytest.raises(error, match=re.escape(says)):
            call(example_run, **changes)
    with pytest.raises(stmcl.MatchError, match=re.escape("CorpusOptions.window_half (--window-half) must be a whole")):
        stmcl.match("corpus", "run", threshold="q0.05", window_half="5")
    with pytest.raises(stmcl.GraphError, match="options must be a GraphOptions"):
        stmcl.graph(example_run, stmcl.SynthOptions())


def test_synth_takes_points_and_tuples_and_returns_the_motion(example_run, tmp_path):
    from stmcl.bvh import read_bvh
    from stmcl.skeleton import forward_kinematics

    points = np.array([(0.0, 0.0), (0.0, 300.0), (200.0, 400.0)])
    (tmp_path / "path.csv").write_text("x,z\n" + "".join(f"{x},{z}\n" for x, z in points))
    by_file = stmcl.synth(example_run, mode="path", path_file=tmp_path / "path.csv", output=str(tmp_path / "a.bvh"))
    by_array = stmcl.synth(example_run, mode="path", path_file=points)
    by_list = stmcl.synth(example_run, mode="path", path_file=[tuple(p) for p in points])
    assert by_file["edges"] == by_array["edges"] == by_list["edges"]
    motion = by_file["motion"]
    assert isinstance(motion, stmcl.SynthMotion) and motion.frames == by_file["frames"] and motion.fps == 30
    written = read_bvh(tmp_path / "a.bvh")
    positions, rotations = forward_kinematics(written.skeleton, written.values)
    assert np.abs(motion.positions - positions).max() < 1e-6  # the file holds 9 significant digits
    assert motion.positions.shape == (motion.frames, len(motion.joint_names), 3)
    assert motion.rotations.shape == (motion.frames, len(motion.joint_names), 4)
    np.testing.assert_allclose(np.linalg.norm(motion.rotations, axis=-1), 1.0, atol=1e-12)
    by_text = stmcl.synth(example_run, mode="target", target="100,200,90")
    by_tuple = stmcl.synth(example_run, mode="target", target=(100, 200, 90))
    assert by_text["edges"] == by_tuple["edges"] and by_text["metrics"] == by_tuple["metrics"]


def test_the_wheel_holds_the_kernels_the_commands_and_the_page(tmp_path):
    """stmcl/kernels and stmcl/cli are links to kernels/ and cli/: the wheel must hold their files, not links."""
    import zipfile

    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=600)  # as pip builds it: pyproject's setuptools
    assert p.returncode == 0, p.stderr[-3000:]
    assert "absent from the `packages` configuration" not in p.stderr, p.stderr[-3000:]
    (wheel,) = tmp_path.glob("stmcl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for want in ("stmcl/py.typed", "stmcl/kernels/common.h", "stmcl/kernels/window_slide.cl", "stmcl/cli/__init__.py",
                 "stmcl/cli/export.py", "stmcl/viewer/viewer.html", "stmcl/viewer/viewer.js", "stmcl/gltf.py",
                 "stmcl/schemas/graph.schema.json"):
        assert want in names, want
    assert not any(n.startswith(("cli/", "kernels/", "tests/", "bench/")) for n in names)
