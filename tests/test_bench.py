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
