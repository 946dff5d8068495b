"""The benchmark harnesses run end to end (speed itself is measured in bench/, not asserted here)."""

import json
import subprocess
import sys
from pathlib import Path

from conftest import cli, opencl_devices_that_build

ROOT = Path(__file__).resolve().parents[1]


def bench(*args):
    return cli("bench", *args)


def test_harness_smoke(tmp_path):
    """`stmcl bench --json` prints the report on stdout (the table on stderr), --json-out writes the same."""
    out = tmp_path / "bench.json"
    r = bench("--no-shared", "--sizes", "300", "--repeat", "1", "--sample-rows", "2",
              "--engines", "opencl,numpy,reference", "--json", "--json-out", out)
    assert r.exit_code == 0, r.output
    report = json.loads(r.stdout)  # stdout is exactly the JSON document
    assert json.loads(out.read_text()) == report
    engines = {r["engine"].split()[0]: r for r in report["results"]}
    assert set(engines) == {"opencl", "numpy", "reference"}, report
    for res in report["results"]:
        assert "error" not in res, res
        assert res["frames"] == 300 and res["seconds"] > 0
    assert engines["opencl"]["error_q01"] <= 1e-3 and engines["numpy"]["error_q01"] <= 1e-3
    assert "| synthetic 300 |" in r.stderr and "bench: synthetic 300 / numpy" in r.stderr
    # the opencl engine once per device that builds the kernels (default --devices all), side by side
    building = opencl_devices_that_build()
    if building and building != ["PYOPENCL_CTX"]:
        rows = [x for x in report["results"] if x["engine"] == "opencl"]
        assert [x["device"].split()[0] for x in rows] == building, rows
        assert all(x["error_q01"] <= 1e-3 for x in rows)


def test_bench_devices_option():
    r = bench("--no-shared", "--sizes", "200", "--repeat", "1", "--sample-rows", "0", "--engines", "opencl",
              "--devices", "9:9", "--json")
    assert r.exit_code == 0, r.output  # a device that does not exist fails its row, not the run
    [row] = json.loads(r.stdout)["results"]
    assert row["device"] == "9:9" and "9:9" in row["error"], row


def test_bench_is_a_click_command_like_the_others(tmp_path):
    """Its options in --help (also as bench/distance.py), -q silences the progress lines, the table goes to
    stdout without --json, and --json takes no file name (that is --json-out's)."""
    text = bench("--help").stdout
    for part in ("--sizes N[,N…]", "--engines ENGINE[,ENGINE…]", "--no-shared", "--repeat N", "--sample-rows N",
                 "--json ", "--json-out FILE.json", "-q, --quiet"):
        assert part in text, (part, text)
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "distance.py"), "--help"], capture_output=True,
                       text=True, cwd=ROOT)
    assert p.returncode == 0 and "--json-out FILE.json" in p.stdout, p.stderr
    r = bench("--no-shared", "--sizes", "200", "--repeat", "1", "--sample-rows", "0", "--engines", "numpy", "-q")
    assert r.exit_code == 0 and r.stderr == "" and "| synthetic 200 |" in r.stdout, r.output
    r = bench("--no-shared", "--sizes", "200", "--repeat", "1", "--sample-rows", "0", "--engines", "numpy", "--json")

    def strict(text):  # JSON has no NaN: an error not measured is null
        raise ValueError(f"{text} in --json output")

    report = json.loads(r.stdout, parse_constant=strict)
    assert [x["error_q01"] for x in report["results"]] == [None], report["results"]
    r = bench("--no-shared", "--sizes", "200", "--engines", "numpy", "--json", tmp_path / "x.json")
    assert r.exit_code == 2 and "unexpected extra argument" in r.stderr, r.output
    r = bench("--sizes", "4k", "--engines", "numpy")
    assert r.exit_code == 2 and "--sizes" in r.stderr, r.output


def test_gemm_baseline_is_the_same_distance():
    """bench/match.py's plain numpy GEMM computes D (float32) as the float64 engine does, within 1e-3 × q01."""
    import numpy as np

    from stmcl.bench_match import gemm_clouds, gemm_tiles
    from stmcl.clouds import make_features, make_spec
    from stmcl.engine import NumpyEngine

    rng = np.random.default_rng(4)
    lengths = [70, 45, 90]
    pos = np.cumsum(rng.normal(0, 1.0, (sum(lengths), 1, 3)), axis=0) * [1, 0.1, 1] \
        + rng.normal(0, 20.0, (1, 7, 3)) + rng.normal(0, 1.0, (sum(lengths), 7, 3))
    spec = make_spec([f"j{k}" for k in range(7)], 30, window_half=3)
    want = NumpyEngine(np.float64).matrix(make_features(pos, lengths, spec))
    got = np.full_like(want, np.nan)
    for r0, c0, d in gemm_tiles(*gemm_clouds(pos, lengths, spec.weights), tile=64):
        got[r0:r0 + d.shape[0], c0:c0 + d.shape[1]] = d
    upper = np.triu_indices(len(want))
    q01 = float(np.quantile(want[np.triu_indices(len(want), 1)], 0.01))
    assert not np.isnan(got[upper]).any()
    assert np.max(np.abs(got[upper] - want[upper])) <= 1e-3 * q01


def test_match_harness_smoke(tmp_path, capsys):
    """bench/match.py end to end on a small synthetic corpus: the GEMM, the engine and `stmcl match` rows."""
    from stmcl.bench_match import main as match_main

    out = tmp_path / "match.json"
    assert match_main(["--corpora", "400@30", "--what", "gemm,engine,none", "--json-out", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    assert [r["what"].split()[0] for r in rows] == ["plain", "opencl", "stmcl"], rows
    assert all("error" not in r and r["seconds"] > 0 for r in rows), rows
    assert "| synthetic 400 @ 30 fps |" in capsys.readouterr().out
