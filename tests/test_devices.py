"""OpenCL devices whose compiler cannot build stmcl's kernels (issue 28).

PyPI's PoCL 3.0 (LLVM 14) lists a CPU newer than its LLVM and then fails every build ("unknown target CPU
'generic'"), while Debian's PoCL builds on the same machine. Here the failure is simulated on chosen
devices by a pyopencl Program whose build raises what PoCL raises there; the paths checked: the default
choice passes such a device over with one warning (the verdict cached, so later runs do not try again) and
takes the next that builds, falls back to numpy (with how to get OpenCL) where none builds; `--engine
opencl`, `--device` or PYOPENCL_CTX naming such a device is exit 2 with the compiler's reason, never a
traceback; `stmcl devices` says per device whether the kernels build and which one the default takes.
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter

import pytest

from conftest import cli, opencl_devices_that_build
from stmcl.engine import get_engine
from stmcl.engine.base import EngineError
from stmcl.engine.numpy_engine import NumpyEngine
from stmcl.engine import opencl_devices
from stmcl.engine.opencl_devices import DeviceBuildError, available, cl, compiler_reason

if not available():
    pytest.skip("no OpenCL platform available (pyopencl or an ICD is missing)", allow_module_level=True)

# what pyopencl raises for PoCL 3.0 on a Zen 5 EPYC (the log, the device's address shortened)
POCL_LOG = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed: BUILD_PROGRAM_FAILURE - "
            "clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\nBuild on <pyopencl.Device 'pthread-AMD EPYC' on "
            "'Portable Computing Language' at 0x55d0>:\n\nerror: unknown target CPU 'generic'\n"
            "Device pthread-AMD EPYC failed to build the program\n\n(options: -I /venv/pyopencl/cl)")
REASON = "error: unknown target CPU 'generic'"


@pytest.fixture
def failing(monkeypatch, tmp_path):
    """Make builds fail on the devices put into the returned set (by "P:D"); a fresh verdict cache; the
    returned counter ``tries`` counts build attempts per device id."""
    monkeypatch.setenv("STMCL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("PYOPENCL_CTX", raising=False)
    fail: set[str] = set()
    tries: Counter = Counter()
    real = cl.Program

    class Program(real):
        def build(self, *args, **kw):
            ident = opencl_devices.device_id(self._context.devices[0])
            tries[ident] += 1
            if ident in fail:
                os.write(2, b"1 error generated.\n")  # what PoCL's clang writes to fd 2 beside the log
                raise cl.RuntimeError(cl._cl._ErrorRecord(msg=POCL_LOG, code=-11, routine="clBuildProgram"))
            return super().build(*args, **kw)

    monkeypatch.setattr(cl, "Program", Program)
    return fail, tries


def _ids() -> list[str]:
    return [i for i, _ in opencl_devices.default_order()]


def _listings() -> Counter:
    """How often each device is listed (two ICD files naming one library list one device twice; device_id
    gives its first id). With the verdict cache a device is tried once however often it is listed."""
    return Counter(opencl_devices.device_id(d) for _, d in opencl_devices.default_order())


def _need_building():
    if not opencl_devices_that_build():
        pytest.skip("no OpenCL device here builds the kernels")


def test_compiler_reason_is_the_compilers_words():
    assert compiler_reason(POCL_LOG) == REASON
    assert compiler_reason("clBuildProgram failed: OUT_OF_HOST_MEMORY") == "clBuildProgram failed: OUT_OF_HOST_MEMORY"
    assert compiler_reason("") == "the build failed and the compiler said nothing"
    assert len(compiler_reason("error: " + "x" * 5000)) <= 300


def test_default_passes_over_a_device_that_cannot_build(failing, caplog):
    fail, tries = failing
    ids = [i for i in _ids() if i in opencl_devices_that_build()]
    if len(ids) < 2:
        pytest.skip("needs two OpenCL devices that build (e.g. PyPI's and Debian's PoCL)")
    fail.add(ids[0])
    with caplog.at_level(logging.INFO, logger="stmcl"):
        engine = get_engine("auto")
    assert opencl_devices.device_id(engine.cl_device) == ids[1]
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and ids[0] in warned[0].getMessage() and REASON in warned[0].getMessage()
    assert tries[ids[0]] == 1
    cached = json.loads(open(opencl_devices.verdicts_file()).read())
    assert [v["reason"] for v in cached.values()] == [f"frame_products.cl: {REASON}"]
    # the next run: the verdict is cached, so no build is tried on that device and no warning repeats
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="stmcl"):
        again = get_engine("opencl")
    assert opencl_devices.device_id(again.cl_device) == ids[1]
    assert tries[ids[0]] == 1
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("found earlier" in r.getMessage() for r in caplog.records)


def test_compiler_output_goes_to_the_debug_log_not_stderr(failing, capfd, caplog):
    fail, _ = failing
    fail.update(_ids())
    with caplog.at_level(logging.DEBUG, logger="stmcl"):
        get_engine("auto")
    # (an earlier test's -vv may have left a debug handler: its "stmcl: debug: … 1 error generated." is fine)
    assert "1 error generated." not in [line.strip() for line in capfd.readouterr().err.splitlines()]
    assert any("1 error generated." in r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG)


def test_no_device_builds_auto_falls_back_to_numpy(failing, caplog):
    fail, tries = failing
    fail.update(_ids())
    with caplog.at_level(logging.WARNING, logger="stmcl"):
        engine = get_engine("auto")
    assert isinstance(engine, NumpyEngine)
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "using the numpy engine" in text and "pocl-opencl-icd" in text and REASON in text
    assert tries == Counter(dict.fromkeys(_listings(), 1))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="stmcl"):
        assert isinstance(get_engine("auto"), NumpyEngine)  # cached: no build tried, the warning stays
    assert tries == Counter(dict.fromkeys(_listings(), 1))
    assert "using the numpy engine" in " ".join(r.getMessage() for r in caplog.records)
    with pytest.raises(EngineError, match="pocl-opencl-icd"):
        get_engine("opencl")


def test_a_named_device_that_cannot_build_is_an_error(failing, monkeypatch):
    fail, _ = failing
    first = _ids()[0]
    fail.add(first)
    with pytest.raises(DeviceBuildError) as info:
        get_engine("auto", device=first)
    assert REASON in str(info.value) and first in str(info.value)
    monkeypatch.setenv("PYOPENCL_CTX", first.split(":")[0])
    with pytest.raises(DeviceBuildError, match="unknown target CPU"):
        get_engine("auto")


@pytest.mark.parametrize("how", [("--engine", "opencl"), ("--device", "0:0"), ("--engine", "auto")],
                         ids=["engine-opencl", "device", "auto"])
def test_match_command_exit_codes(failing, tmp_path, how):
    """`stmcl match` where no device builds: an explicit OpenCL choice is exit 2 with the reason and no
    traceback; auto runs on numpy and says so."""
    fail, _ = failing
    fail.update(_ids())
    corpus = tmp_path / "corpus"
    assert cli("-q", "example-corpus", corpus).exit_code == 0
    r = cli("match", corpus, "-t", "q0.05", "-o", tmp_path / "run", "--images", "none", *how)
    if how[1] == "auto":
        assert r.exit_code == 0, r.output
        assert "using the numpy engine" in r.stderr
        assert json.loads((tmp_path / "run" / "manifest.json").read_text())["device"].startswith("numpy")
    else:
        assert r.exit_code == 2, r.output
        assert "stmcl: error:" in r.stderr and "unknown target CPU" in r.stderr and "Traceback" not in r.output
        assert not (tmp_path / "run").exists()


def test_devices_command_says_what_builds(failing):
    _need_building()
    fail, _ = failing
    ids = _ids()
    fail.add(ids[0])
    plain, as_json = cli("devices"), cli("devices", "--json")
    assert plain.exit_code == 0 and as_json.exit_code == 0, plain.output
    data = json.loads(as_json.stdout)
    by_id = {d["id"]: d for d in data["devices"]}
    assert by_id[ids[0]]["builds"] is False and REASON in by_id[ids[0]]["build_error"]
    assert f"{ids[0]}" in plain.stdout and "DO NOT BUILD" in plain.stdout and REASON in plain.stdout
    others = [i for i in ids[1:] if i in opencl_devices_that_build()]
    if others:
        assert data["default_id"] == others[0] and data["engine"] == "opencl"
        assert f"default: {others[0]} " in plain.stdout
    else:
        assert data["default_id"] is None and data["engine"] == "numpy"
        assert "numpy engine" in plain.stdout
    # `stmcl devices` tries every device again: once it builds, its cached failure is gone
    fail.clear()
    data = json.loads(cli("devices", "--json").stdout)
    assert all(d["builds"] for d in data["devices"] if d["id"] in opencl_devices_that_build())
    left = json.loads(open(opencl_devices.verdicts_file()).read())
    assert all(REASON not in v["reason"] for v in left.values()), left  # only devices that really cannot build


def test_verdict_cache_is_keyed_by_kernels_and_driver_and_survives_damage(failing):
    _need_building()
    dev = dict(opencl_devices.all_devices())[opencl_devices_that_build()[0]]
    opencl_devices.record_verdict(dev, False, "the reason")
    assert opencl_devices.cached_failure(dev) == "the reason"
    with open(opencl_devices.verdicts_file(), "w") as fh:
        fh.write("{not json")
    assert opencl_devices.cached_failure(dev) is None  # a damaged cache is no verdict: the device is tried
    key = opencl_devices.verdict_key(dev)
    assert len(key) == 64 and key == opencl_devices.verdict_key(dev)


def test_unwritable_cache_only_costs_the_cache(failing, monkeypatch, tmp_path):
    fail, tries = failing
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("STMCL_CACHE_DIR", str(blocker / "cache"))  # under a file: cannot be made
    fail.update(_ids())
    assert isinstance(get_engine("auto"), NumpyEngine)
    assert isinstance(get_engine("auto"), NumpyEngine)
    assert tries == Counter({i: 2 * n for i, n in _listings().items()})  # no cache: every listing, each time


def test_ci_has_an_opencl_device_that_builds():
    """CI (CI=true) installs Debian's PoCL (.ci/run): the kernel tests must have a device to run on."""
    if os.environ.get("CI") != "true":
        pytest.skip("only under CI=true")
    assert opencl_devices_that_build(), "no OpenCL device builds the kernels: is pocl-opencl-icd installed?"
