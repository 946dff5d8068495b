"""The benchmark harness runs end to end (speed itself is measured in bench/, not asserted here)."""

import json

from stmcl.bench import main


def test_harness_smoke(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--no-shared", "--sizes", "300", "--repeat", "1", "--sample-rows", "2",
                 "--engines", "opencl,numpy,reference", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    engines = {r["engine"].split()[0]: r for r in report["results"]}
    assert set(engines) == {"opencl", "numpy", "reference"}, report
    for r in report["results"]:
        assert "error" not in r, r
        assert r["frames"] == 300 and r["seconds"] > 0
    assert engines["opencl"]["error_q01"] <= 1e-3 and engines["numpy"]["error_q01"] <= 1e-3
    assert "| synthetic 300 |" in capsys.readouterr().out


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
    assert match_main(["--corpora", "400@30", "--what", "gemm,engine,none", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    assert [r["what"].split()[0] for r in rows] == ["plain", "opencl", "stmcl"], rows
    assert all("error" not in r and r["seconds"] > 0 for r in rows), rows
    assert "| synthetic 400 @ 30 fps |" in capsys.readouterr().out
