"""End-to-end tests of ``stmcl match``: outputs, the float64 oracle, images, atomicity, bad input.

One bandai-namco run per mode (row, 2d) is shared by the whole module; the oracle D64 is built
once with the float64 numpy engine. Differences between the run's matches and the oracle's are
allowed only for pairs whose distance lies within the engine's accuracy bound of the threshold
or of a neighbour's value (a float32 engine cannot decide those).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import (BANDAI_DIR, MINI_DIR, STMCL, opencl_device, opencl_device_params, opencl_devices_that_build,
                      requires_corpus, run_ok, slow_tiles_env, stmcl)

MANIFEST_KEYS = ("version", "command", "clips", "joints", "fps", "window_half", "weights", "threshold",
                 "device", "timings", "counts", "images")
CSV_HEADER = "clip_a,frame_a,clip_b,frame_b,distance,theta,x0,z0,contacts_a,contacts_b"
BORDERLINE_MAX_FRACTION = 0.005




def read_csv_rows(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def key_set(rows) -> set:
    return {(int(r["clip_a"]), int(r["frame_a"]), int(r["clip_b"]), int(r["frame_b"])) for r in rows}


# --- shared runs and the oracle ---------------------------------------------------------------

@pytest.fixture(scope="module")
def bandai_run(tmp_path_factory):
    if not BANDAI_DIR.is_dir():
        pytest.skip("bandai-namco corpus absent")
    run = tmp_path_factory.mktemp("bandai") / "RUN"
    p = run_ok("match", BANDAI_DIR, "--threshold", "q0.01", "-o", run)
    return run, p


@pytest.fixture(scope="module")
def bandai_run_2d(tmp_path_factory):
    if not BANDAI_DIR.is_dir():
        pytest.skip("bandai-namco corpus absent")
    run = tmp_path_factory.mktemp("bandai2d") / "RUN"
    run_ok("match", BANDAI_DIR, "--threshold", "q0.01", "-o", run, "--minima", "2d", "--images", "none")
    return run


@pytest.fixture(scope="module")
def oracle():
    if not BANDAI_DIR.is_dir():
        pytest.skip("bandai-namco corpus absent")
    from stmcl.clouds import make_features, make_spec
    from stmcl.corpus import load_corpus
    from stmcl.engine import NumpyEngine
    from stmcl.contacts import contact_model, contact_states, find_feet

    corpus = load_corpus(str(BANDAI_DIR), fps=30)
    spec = make_spec(corpus.cloud_joint_names, 30)
    features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
    D = NumpyEngine(np.float64).matrix(features)
    assert not np.isnan(D).any()
    n = len(D)
    clip_of = np.repeat(np.arange(len(corpus.clips)), corpus.frame_counts)
    contacts = contact_states(corpus, contact_model(corpus, find_feet(corpus.skeleton.names)))
    rng = np.random.default_rng(0)
    r = rng.integers(0, n, 2_000_000)
    c = (r + rng.integers(1, n, len(r))) % n
    q01 = float(np.quantile(D[r, c], 0.01))
    return {"corpus": corpus, "spec": spec, "features": features, "D": D, "clip_of": clip_of,
            "contacts": contacts, "q01": q01, "bound": 1e-3 * q01, "starts": np.asarray(corpus.clip_starts)}


def oracle_keys(o, T, mode):
    from stmcl.stages.match import matches_from_matrix

    m = matches_from_matrix(o["D"], o["clip_of"], T, o["spec"].window, mode)
    keep = o["contacts"][m.rows] == o["contacts"][m.cols]
    rows, cols = m.rows[keep], m.cols[keep]
    starts, clip_of = o["starts"], o["clip_of"]
    return {(int(clip_of[i]), int(i - starts[clip_of[i]]), int(clip_of[j]), int(j - starts[clip_of[j]]))
            for i, j in zip(rows, cols)}


def is_borderline(o, key, T, mode) -> bool:
    """D(i, j) within the bound of T, or of a neighbour that the minimum test compares it with."""
    D, starts, clip_of, bound = o["D"], o["starts"], o["clip_of"], o["bound"]
    a, fa, b, fb = key
    i, j = starts[a] + fa, starts[b] + fb
    d = D[i, j]
    if abs(d - T) <= bound:
        return True
    offsets = [(0, -1), (0, 1)] if mode == "row" else [(p, q) for p in (-1, 0, 1) for q in (-1, 0, 1) if p or q]
    for p, q in offsets:
        ii, jj = i + p, j + q
        if 0 <= ii < len(D) and 0 <= jj < len(D) and clip_of[ii] == a and clip_of[jj] == b:
            if abs(D[ii, jj] - d) <= bound:
                return True
    return False


def compare_with_oracle(o, run, mode):
    manifest = json.loads((run / "manifest.json").read_text())
    T = manifest["threshold"]["value"]
    rows = read_csv_rows(run / "matches.csv")
    got = key_set(rows)
    assert len(got) == len(rows), "duplicate rows in matches.csv"
    want = oracle_keys(o, T, mode)
    diff = got ^ want
    borderline = [k for k in diff if is_borderline(o, k, T, mode)]
    hard = sorted(diff - set(borderline))
    print(f"\n[{mode}] T={T:.6g} bound={o['bound']:.4g}: run {len(got)} matches, oracle {len(want)}, "
          f"only-run {len(got - want)}, only-oracle {len(want - got)}, borderline {len(borderline)}, "
          f"unexplained {len(hard)}")
    assert not hard, f"{len(hard)} differences not explained by float32 accuracy, e.g. {hard[:5]}"
    assert len(borderline) < BORDERLINE_MAX_FRACTION * max(len(want), 1)
    assert manifest["counts"]["matches"] == len(rows)
    return manifest, rows


# --- 1. CLI outputs and the manifest ----------------------------------------------------------

@requires_corpus
def test_cli_outputs_and_manifest(bandai_run):
    run, p = bandai_run
    assert "Traceback" not in p.stderr
    for name in ("manifest.json", "matches.csv", "overview.png", "distances/overview.exr"):
        assert (run / name).is_file(), name
    assert not [n for n in os.listdir(run) if n.startswith(".partial-")]
    m = json.loads((run / "manifest.json").read_text())
    for key in MANIFEST_KEYS:
        assert key in m, key
    files = sorted(BANDAI_DIR.glob("*.bvh"))
    assert len(m["clips"]) == len(files) == 34
    for clip, path in zip(m["clips"], files):
        for key in ("name", "path", "frames", "fps", "sha256"):
            assert key in clip, key
        assert clip["name"] == path.stem
        assert Path(clip["path"]).resolve() == path.resolve()
        assert clip["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert clip["fps"] == 30 and clip["frames"] > 0
    assert m["fps"] == 30
    from stmcl.clouds import default_window_half

    assert m["window_half"] == default_window_half(30) == 5
    assert isinstance(m["joints"], list) and m["joints"]
    assert m["threshold"]["given"] == "q0.01"
    assert np.isfinite(m["threshold"]["value"]) and m["threshold"]["value"] > 0
    assert m["device"]
    assert m["counts"]["frames"] == sum(c["frames"] for c in m["clips"])
    assert m["counts"]["matches"] > 0
    n_clips = len(m["clips"])
    pair_images = [e for e in m["images"] if e["clip_a"] is not None]
    overview = [e for e in m["images"] if e["clip_a"] is None]
    assert len(pair_images) == n_clips * (n_clips + 1) // 2 == 595
    assert len(overview) == 1 and overview[0] == {"file": "distances/overview.exr", "clip_a": None, "clip_b": None}
    assert {(e["clip_a"], e["clip_b"]) for e in pair_images} == {(a, b) for a in range(n_clips)
                                                                  for b in range(a, n_clips)}
    for e in m["images"]:
        assert set(e) >= {"file", "clip_a", "clip_b"}
        assert (run / e["file"]).is_file(), e["file"]
    exrs = sorted(os.listdir(run / "distances"))
    assert len(exrs) == 596 and all(n.endswith(".exr") for n in exrs)
    assert m["counts"]["images"] == 596
    assert (run / "matches.csv").read_text().splitlines()[0] == CSV_HEADER


# --- 2. matches equal the float64 oracle --------------------------------------------------------

@requires_corpus
def test_matches_equal_oracle_row(bandai_run, oracle):
    run, _ = bandai_run
    manifest, rows = compare_with_oracle(oracle, run, "row")
    # contacts columns: the oracle's states, equal on both sides (same-contacts filter)
    starts, states = oracle["starts"], oracle["contacts"]
    for r in rows[::97]:
        i = starts[int(r["clip_a"])] + int(r["frame_a"])
        j = starts[int(r["clip_b"])] + int(r["frame_b"])
        assert r["contacts_a"] == states[i] and r["contacts_b"] == states[j]
        assert r["contacts_a"] == r["contacts_b"]
        assert float(r["distance"]) < manifest["threshold"]["value"]
        assert abs(float(r["distance"]) - oracle["D"][i, j]) <= oracle["bound"] + 1e-5 * oracle["D"][i, j]
        if r["clip_a"] == r["clip_b"]:
            assert abs(int(r["frame_a"]) - int(r["frame_b"])) >= oracle["spec"].window


@requires_corpus
def test_threshold_is_oracle_quantile(bandai_run, oracle):
    """The resolved q0.01 equals the same seeded sample's quantile under the float64 engine."""
    from stmcl.engine import NumpyEngine
    from stmcl.stages.match import sample_distances

    run, _ = bandai_run
    T = json.loads((run / "manifest.json").read_text())["threshold"]["value"]
    sample = sample_distances(NumpyEngine(np.float64), oracle["features"], seed=0)
    assert abs(T - np.quantile(sample, 0.01)) <= oracle["bound"]


@requires_corpus
def test_matches_equal_oracle_2d(bandai_run_2d, oracle):
    manifest, _ = compare_with_oracle(oracle, bandai_run_2d, "2d")
    assert manifest["minima"] == "2d"


# --- 3. alignments agree with the reference ----------------------------------------------------

@requires_corpus
def test_alignments_match_reference(bandai_run, oracle):
    from stmcl.reference import Reference

    run, _ = bandai_run
    rows = read_csv_rows(run / "matches.csv")
    rng = np.random.default_rng(1)
    sample = [rows[k] for k in rng.choice(len(rows), size=min(300, len(rows)), replace=False)]
    starts = oracle["starts"]
    i = np.array([starts[int(r["clip_a"])] + int(r["frame_a"]) for r in sample])
    j = np.array([starts[int(r["clip_b"])] + int(r["frame_b"]) for r in sample])
    corpus = oracle["corpus"]
    ref = Reference(corpus.cloud_positions(), corpus.frame_counts, oracle["spec"])
    d, theta, x0, z0 = ref.pairs(i, j)
    got_t = np.array([float(r["theta"]) for r in sample])
    got_x = np.array([float(r["x0"]) for r in sample])
    got_z = np.array([float(r["z0"]) for r in sample])
    dt = np.abs((got_t - theta + np.pi) % (2 * np.pi) - np.pi)
    print(f"\nalignment: max |Δθ| {dt.max():.3g}, max |Δx0| {np.abs(got_x - x0).max():.3g}, "
          f"max |Δz0| {np.abs(got_z - z0).max():.3g}")
    assert dt.max() <= 1e-4 + 2e-6
    assert np.abs(got_x - x0).max() <= 1e-3 + 5e-5
    assert np.abs(got_z - z0).max() <= 1e-3 + 5e-5
    assert np.abs(d - oracle["D"][i, j]).max() <= 1e-6 * max(1.0, float(d.max()))


# --- 4. EXR images and the preview -------------------------------------------------------------

@requires_corpus
def test_exr_blocks_equal_oracle(bandai_run, oracle):
    from stmcl.images import read_exr

    run, _ = bandai_run
    m = json.loads((run / "manifest.json").read_text())
    D, starts, bound = oracle["D"], oracle["starts"], oracle["bound"]
    names = [c["name"] for c in m["clips"]]
    worst = 0.0
    for e in m["images"]:
        if e["clip_a"] is None:
            continue
        a, b = e["clip_a"], e["clip_b"]
        d, header = read_exr(run / e["file"])
        assert d.dtype == np.float32
        want = D[starts[a]:starts[a + 1], starts[b]:starts[b + 1]]
        assert d.shape == want.shape, e["file"]
        assert np.isfinite(d).all(), e["file"]
        err = float(np.abs(d - want).max())
        worst = max(worst, err)
        assert err <= bound, f"{e['file']}: max error {err} > {bound}"
        assert header["clip_a"] == names[a] and header["clip_b"] == names[b]
        if a == b:
            assert np.abs(d - d.T).max() <= bound, e["file"]
    print(f"\nEXR blocks: max |D_exr − D64| = {worst:.3g} (bound {bound:.3g})")


@requires_corpus
def test_exr_readable_by_openimageio(bandai_run, oracle):
    """Another reader than our own (OpenImageIO, what compositing tools read EXR with; imageio's wheels here have
    no EXR backend, nor has OpenCV 5's): the same values, and the clip names as attributes."""
    oiio = pytest.importorskip("OpenImageIO", reason="pip install oiio-python (in the test extras)")
    from stmcl.images import read_exr

    run, _ = bandai_run
    for path in sorted((run / "distances").glob("*.exr"))[:3] + [run / "distances" / "overview.exr"]:
        inp = oiio.ImageInput.open(str(path))
        assert inp is not None, oiio.geterror()
        spec, got = inp.spec(), np.squeeze(inp.read_image(oiio.FLOAT))
        inp.close()
        d, header = read_exr(path)
        assert got.shape == d.shape and spec.nchannels == 1
        assert np.abs(got.astype(np.float64) - d).max() == 0, path  # float32 in, float32 out
        attributes = {a.name: a.value for a in spec.extra_attribs}
        for key in ("clip_a", "clip_b", "fps"):
            if key in header:
                assert str(attributes[key]) == str(header[key]).strip("b'\""), (path, key)


@requires_corpus
def test_overview_exr_and_png(bandai_run, oracle):
    import matplotlib.image as mpimg

    from stmcl.images import read_exr

    run, _ = bandai_run
    d, header = read_exr(run / "distances" / "overview.exr")
    D = oracle["D"]
    n = len(D)
    p = int(header["pool_factor"])
    side = -(-n // p)
    assert d.shape == (side, side) and max(d.shape) <= 4096
    assert not np.isnan(d).any() and np.isfinite(d).all()
    assert float(d.std()) > 0
    padded = np.full((side * p, side * p), np.inf)
    padded[:n, :n] = D
    pooled = padded.reshape(side, p, side, p).min(axis=(1, 3))
    assert np.abs(d - pooled).max() <= oracle["bound"]
    png = run / "overview.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert float(img[..., :3].std()) > 0.02


# --- 5. determinism ----------------------------------------------------------------------------

@requires_corpus
def test_rerun_is_byte_identical(bandai_run, tmp_path):
    run, _ = bandai_run
    other = tmp_path / "RUN2"
    run_ok("match", BANDAI_DIR, "--threshold", "q0.01", "-o", other, "--images", "none")
    assert (other / "matches.csv").read_bytes() == (run / "matches.csv").read_bytes()
    assert (other / "matches.parquet").read_bytes() == (run / "matches.parquet").read_bytes()
    # --images none: no empty distances/
    assert sorted(os.listdir(other)) == ["manifest.json", "matches.csv", "matches.parquet"]


@requires_corpus
def test_matches_parquet_holds_the_csv(bandai_run):
    """matches.parquet: the CSV's rows in its order, typed, the alignment within the CSV's rounding; the clip
    names in its metadata; read by pyarrow alone (what pandas, polars and DuckDB read it with)."""
    import pyarrow.parquet as pq

    run, _ = bandai_run
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["outputs"]["matches"] == "matches.parquet"
    assert manifest["outputs"]["matches_csv"] == "matches.csv"
    table = pq.read_table(run / "matches.parquet")
    rows = read_csv_rows(run / "matches.csv")
    assert table.num_rows == len(rows) == manifest["counts"]["matches"] > 1000
    assert [str(t) for t in table.schema.types[:4]] == ["int32"] * 4
    meta = json.loads(table.schema.metadata[b"stmcl"])
    assert meta["clips"] == [c["name"] for c in manifest["clips"]]
    for k in ("clip_a", "frame_a", "clip_b", "frame_b"):
        np.testing.assert_array_equal(table.column(k).to_numpy(), [int(r[k]) for r in rows], err_msg=k)
    for k, places in (("theta", 6), ("x0", 4), ("z0", 4)):
        got, want = table.column(k).to_numpy(), np.array([float(r[k]) for r in rows])
        assert np.max(np.abs(got - want)) <= 0.51 * 10.0 ** -places + 1e-6 * np.abs(want).max(), k
    d = np.array([float(r["distance"]) for r in rows])
    np.testing.assert_allclose(table.column("distance").to_numpy(), d, rtol=1e-5)
    for k in ("contacts_a", "contacts_b"):
        assert table.column(k).to_pylist() == [r[k] for r in rows], k


@requires_corpus
def test_matches_format_parquet_only(tmp_path):
    """--matches-format parquet writes no CSV, and graph makes the same graph from it as from the CSV run."""
    folder = MINI_DIR
    both, only = tmp_path / "BOTH", tmp_path / "ONLY"
    run_ok("match", folder, "--threshold", "q0.05", "-o", both, "--images", "none")
    run_ok("match", folder, "--threshold", "q0.05", "-o", only, "--images", "none", "--matches-format", "parquet")
    assert sorted(os.listdir(only)) == ["manifest.json", "matches.parquet"]
    assert json.loads((only / "manifest.json").read_text())["outputs"]["matches_csv"] is None
    assert (only / "matches.parquet").read_bytes() == (both / "matches.parquet").read_bytes()
    graphs = []
    for run in (both, only):
        run_ok("graph", run)
        g = json.loads((run / "graph.json").read_text())
        g["parameters"].pop("command", None)
        g.pop("command", None)
        graphs.append(g)
    assert graphs[0] == graphs[1]
    # a run without the Parquet file (made before it existed) is read from its CSV: the same graph
    (both / "matches.parquet").unlink()
    run_ok("graph", both, "--force")
    g = json.loads((both / "graph.json").read_text())
    g["parameters"].pop("command", None)
    g.pop("command", None)
    assert g == graphs[1]


# --- 6. SIGKILL leaves nothing that looks finished --------------------------------------------

@requires_corpus
def test_sigkill_then_rerun(bandai_run, tmp_path):
    run_done, _ = bandai_run
    if not STMCL.exists():
        pytest.skip(f"console script {STMCL} not installed")
    run = tmp_path / "RUN"
    slow = slow_tiles_env(0.05)  # 78 tiles: ≥ 4 s in the distance stage on any machine
    proc = subprocess.Popen([str(STMCL), "match", str(BANDAI_DIR), "--threshold", "q0.01", "-o", str(run)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=slow)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if run.is_dir() and any(n.startswith(".partial-") for n in os.listdir(run)):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(1.0)  # well inside the distance stage
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "manifest.json").exists()
    assert not (run / "matches.csv").exists()
    assert not (run / "overview.png").exists()
    run_ok("match", BANDAI_DIR, "--threshold", "q0.01", "-o", run, "--images", "none")
    assert (run / "manifest.json").is_file()
    assert (run / "matches.csv").read_bytes() == (run_done / "matches.csv").read_bytes()
    assert not [n for n in os.listdir(run) if n.startswith(".partial-")], "dead partial folder left behind"


# --- 7. bad input ------------------------------------------------------------------------------

def _snapshot(path: Path):
    if not path.exists():
        return None
    if path.is_file():
        return ("file", path.read_bytes())
    return ("dir", sorted((str(p.relative_to(path)), p.read_bytes() if p.is_file() else None)
                          for p in path.rglob("*")))


def assert_user_error(args, run: Path, expect_in_message: str | None = None):
    before = _snapshot(run)
    p = stmcl(*args)
    assert p.returncode == 2, f"exit {p.returncode} for {args}:\n{p.stderr[-2000:]}"
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout
    assert "error" in p.stderr.lower() and len(p.stderr.strip()) > 10, p.stderr
    if expect_in_message:
        assert expect_in_message.lower() in p.stderr.lower(), p.stderr
    assert _snapshot(run) == before, f"{run} changed by a failed run {args}"
    return p


@pytest.fixture
def two_mini(tmp_path):
    if not MINI_DIR.is_dir():
        pytest.skip("mini corpus absent")
    folder = tmp_path / "two"
    folder.mkdir()
    files = sorted(MINI_DIR.glob("*.bvh"))[:2]
    for f in files:
        shutil.copy(f, folder / f.name)
    return folder, [folder / f.name for f in files]


def test_bad_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    assert_user_error(["match", tmp_path / "empty", "--threshold", "q0.01", "-o", tmp_path / "RUN"],
                      tmp_path / "RUN")


def test_bad_garbage_bvh(tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "garbage.bvh").write_text("this is not a BVH file\n{ 1 2 3\n")
    p = assert_user_error(["match", folder, "--threshold", "q0.01", "-o", tmp_path / "RUN"], tmp_path / "RUN")
    assert "garbage.bvh" in p.stderr


def test_bad_binary_bvh(tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "binary.bvh").write_bytes(bytes(range(256)) * 4)
    assert_user_error(["match", folder, "--threshold", "q0.01", "-o", tmp_path / "RUN"], tmp_path / "RUN")


def test_bad_mismatched_skeletons(two_mini, tmp_path):
    folder, files = two_mini
    text = files[1].read_text()
    assert "JOINT Spine" in text
    files[1].write_text(text.replace("JOINT Spine", "JOINT Spine_renamed", 1))
    p = assert_user_error(["match", folder, "--threshold", "q0.01", "-o", tmp_path / "RUN"], tmp_path / "RUN")
    assert "skeleton" in p.stderr.lower()


@pytest.mark.parametrize("threshold", ["abc", "0", "-1", "q0", "q1.5", "qx", "nan", "inf"])
def test_bad_threshold(two_mini, tmp_path, threshold):
    folder, _ = two_mini
    assert_user_error(["match", folder, "--threshold", threshold, "-o", tmp_path / "RUN"], tmp_path / "RUN",
                      "threshold")


def test_bad_run_is_a_file(two_mini, tmp_path):
    folder, _ = two_mini
    target = tmp_path / "RUN"
    target.write_text("not a folder\n")
    assert_user_error(["match", folder, "--threshold", "q0.01", "-o", target], target)


def test_finished_run_needs_force(two_mini, tmp_path):
    folder, _ = two_mini
    run = tmp_path / "RUN"
    run_ok("match", folder, "--threshold", "q0.05", "-o", run)
    assert (run / "manifest.json").is_file()
    assert_user_error(["match", folder, "--threshold", "q0.01", "-o", run], run, "force")
    old = json.loads((run / "manifest.json").read_text())
    assert old["threshold"]["given"] == "q0.05"
    run_ok("match", folder, "--threshold", "q0.01", "-o", run, "--force")
    new = json.loads((run / "manifest.json").read_text())
    assert new["threshold"]["given"] == "q0.01"
    assert not [n for n in os.listdir(run) if n.startswith(".partial-")]


# --- 8. synthetic corpus and --json ------------------------------------------------------------

def test_synthetic_corpus_json(tmp_path):
    corpus = tmp_path / "corpus"
    run_ok("example-corpus", corpus)
    assert list(corpus.glob("*.bvh"))
    run = tmp_path / "RUN"
    p = run_ok("match", corpus, "--threshold", "q0.05", "-o", run, "--json")
    summary = json.loads(p.stdout)  # stdout is exactly the JSON document
    assert summary["counts"]["matches"] > 0
    assert summary["threshold_given"] == "q0.05"
    assert Path(summary["paths"]["manifest"]).is_file()
    assert Path(summary["paths"]["matches"]).is_file()
    m = json.loads((run / "manifest.json").read_text())
    assert m["counts"] == summary["counts"]
    assert len(read_csv_rows(run / "matches.csv")) == summary["counts"]["matches"]


# --- 9. streaming (small tiles with halos) equals one whole tile -------------------------------

def _tile_runs(tmp_path, minima, *extra):
    if not MINI_DIR.is_dir():
        pytest.skip("mini corpus absent")
    small, big = tmp_path / "small", tmp_path / "big"
    run_ok("match", MINI_DIR, "--threshold", "q0.05", "-o", small, "--tile", "64", "--minima", minima,
           "--images", "none", *extra)
    run_ok("match", MINI_DIR, "--threshold", "q0.05", "-o", big, "--minima", minima, "--images", "none", *extra)
    ms, mb = (json.loads((r / "manifest.json").read_text()) for r in (small, big))
    assert ms["counts"]["tiles"] > mb["counts"]["tiles"] >= 1
    assert ms["counts"]["matches"] > 0
    return small, big, ms


def _opencl_or_skip():
    if not opencl_devices_that_build():
        pytest.skip("no OpenCL device here builds the kernels")


@pytest.mark.parametrize("engine", ["default", "numpy"])
@pytest.mark.parametrize("minima", ["row", "2d"])
def test_small_tiles_equal(tmp_path, minima, engine):
    """The same matches (keys, alignments, contacts) with 64-frame tiles as with one tile; the float32
    distance column may differ within the engine's accuracy bound. (The numpy engine not byte for byte:
    OpenBLAS's float32 GEMM rounds by matrix shape and thread split on some CPUs, seen on a 2-core AMD
    EPYC with OpenBLAS 0.3.31: 72 of 262 distances 2e-5 apart, relative. The OpenCL engine's values do
    not depend on the tile: its test below is byte for byte.)"""
    small, big, ms = _tile_runs(tmp_path, minima, *(() if engine == "default" else ("--engine", engine)))
    rs, rb = read_csv_rows(small / "matches.csv"), read_csv_rows(big / "matches.csv")
    assert len(rs) == len(rb) > 0
    bound = 1e-3 * ms["threshold"]["quantiles"]["q0.01"]
    for a, b in zip(rs, rb):
        assert {k: v for k, v in a.items() if k != "distance"} == {k: v for k, v in b.items() if k != "distance"}
        assert abs(float(a["distance"]) - float(b["distance"])) <= bound


@pytest.mark.parametrize("minima", ["row", "2d"])
def test_small_tiles_byte_identical_opencl(tmp_path, minima):
    _opencl_or_skip()
    small, big, _ = _tile_runs(tmp_path, minima, "--engine", "opencl")
    assert (small / "matches.csv").read_bytes() == (big / "matches.csv").read_bytes()


def _mini_features():
    if not MINI_DIR.is_dir():
        pytest.skip("mini corpus absent (../shared/corpus/mini)")
    from stmcl.clouds import make_features, make_spec
    from stmcl.corpus import load_corpus

    corpus = load_corpus(str(MINI_DIR), fps=30)
    spec = make_spec(corpus.cloud_joint_names, 30)
    return corpus, spec, make_features(corpus.cloud_positions(), corpus.frame_counts, spec)


def test_scan_equals_whole_matrix_numpy():
    """In-process: the host scan over 64-frame tiles (float64 numpy) equals matches_from_matrix."""
    from stmcl.engine import NumpyEngine
    from stmcl.engine.minima import Matches, TileScan
    from stmcl.stages.match import matches_from_matrix

    corpus, spec, f = _mini_features()
    engine = NumpyEngine(np.float64, tile=64)
    D = engine.matrix(f)
    clip_of = np.repeat(np.arange(len(corpus.clips)), corpus.frame_counts)
    T = float(np.quantile(D, 0.05))
    for mode in ("row", "2d"):
        scan = TileScan(tuple(int(x) for x in corpus.clip_starts), T, spec.window, mode)
        got = Matches.concatenate(found.matches for found in engine.scan(f, scan))
        want = matches_from_matrix(D, clip_of, T, spec.window, mode)
        order = np.lexsort((want.cols, want.rows))
        assert len(got.rows) > 0
        np.testing.assert_array_equal(got.rows, want.rows[order])
        np.testing.assert_array_equal(got.cols, want.cols[order])


def _scan_cases():
    """(name, features, clip starts): the mini corpus and a seeded synthetic one with odd clip lengths."""
    from stmcl.clouds import make_features, make_spec

    cases = []
    if MINI_DIR.is_dir():
        corpus, _, f = _mini_features()
        cases.append(("mini", f, tuple(int(x) for x in corpus.clip_starts)))
    rng = np.random.default_rng(5)
    lengths = [37, 1, 90, 53, 2, 61]
    walk = np.cumsum(rng.normal(0, 1.0, (sum(lengths), 1, 3)), axis=0)
    pos = walk + rng.normal(0, 10.0, (1, 9, 3)) + rng.normal(0, 0.8, (sum(lengths), 9, 3))
    spec = make_spec([f"j{k}" for k in range(9)], 30, window_half=3)
    cases.append(("synthetic", make_features(pos, lengths, spec), tuple(int(x) for x in np.cumsum([0] + lengths))))
    return cases


@pytest.mark.parametrize("device", opencl_device_params())
@pytest.mark.parametrize("tile", [64, 100])
def test_device_scan_equals_host_scan(tile, device):
    """OpenCL: the device's candidates (both minima modes), pooled overview (factors 1 and 3) and kept
    tiles equal the host scan of the same tiles, outputs poisoned; and equal the whole-matrix scan."""
    _opencl_or_skip()
    from stmcl.engine.minima import Matches, TileScan, scan_tile
    from stmcl.engine.opencl import OpenCLEngine
    from stmcl.stages.match import matches_from_matrix

    engine = OpenCLEngine(device=opencl_device(device), poison=True)
    for name, f, starts in _scan_cases():
        D = engine.matrix(f)
        clip_of = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
        T = float(np.quantile(D, 0.08))
        for mode in ("row", "2d"):
            for factor in (1, 3):
                scan = TileScan(starts, T, 7, mode, factor, keep_tile=True)
                found = list(engine.scan(f, scan, tile=tile))
                assert len(found) == engine.tile_count(f, tile=tile)
                for dev in found:
                    assert not np.isnan(dev.tile.d).any(), (name, dev.core)
                    host = scan_tile(dev.tile, scan)
                    for k in ("rows", "cols", "distance"):
                        np.testing.assert_array_equal(getattr(dev.matches, k), getattr(host.matches, k))
                    assert len(dev.pooled) == len(host.pooled)
                    for pd, ph in zip(dev.pooled, host.pooled):
                        for u, v in zip(pd, ph):
                            np.testing.assert_array_equal(u, v)
                got = Matches.concatenate(x.matches for x in found)
                want = matches_from_matrix(D, clip_of, T, 7, mode)
                order = np.lexsort((want.cols, want.rows))
                assert len(got) > 0, (name, mode)
                np.testing.assert_array_equal(got.rows, want.rows[order])
                np.testing.assert_array_equal(got.cols, want.cols[order])
                np.testing.assert_array_equal(got.distance, want.distance[order])


@pytest.mark.parametrize("device", opencl_device_params())
def test_device_scan_gpu_shapes_on_this_device(device):
    """The scan kernels as a GPU runs them (one row per tile_minima item, GPU work-group shapes) and the
    one-pair kernel with its GPU shape give, here too, what the host scan and the CPU kernels give."""
    _opencl_or_skip()
    from stmcl.engine.minima import Matches, TileScan
    from stmcl.engine.opencl import OpenCLEngine
    from stmcl.engine.opencl_kernels import PairAlignmentKernel, TileScanKernels

    cpu, gpu = OpenCLEngine(device=opencl_device(device)), OpenCLEngine(device=opencl_device(device), poison=True)
    gpu.scan_kernels = TileScanKernels(gpu.ctx, gpu.cl_device, rows=1)
    for entry in (gpu.scan_kernels._mirror, gpu.scan_kernels._minima, gpu.scan_kernels._pool):
        entry.shape = "gpu"
    gpu.pair = PairAlignmentKernel(gpu.ctx, gpu.cl_device, lanes=1)
    gpu.pair.shape = "gpu"
    for name, f, starts in _scan_cases():
        T = float(np.quantile(cpu.matrix(f), 0.08))
        for mode in ("row", "2d"):
            scan = TileScan(starts, T, 7, mode, 3)
            want = list(cpu.scan(f, scan, tile=64))
            got = list(gpu.scan(f, scan, tile=64))
            for a, b in zip(got, want):
                for k in ("rows", "cols", "distance"):
                    np.testing.assert_array_equal(getattr(a.matches, k), getattr(b.matches, k))
                for pa, pb in zip(a.pooled, b.pooled):
                    np.testing.assert_array_equal(pa[2], pb[2])
            m = Matches.concatenate(x.matches for x in got)
            assert len(m) > 0
            for x, y in zip(gpu.pairs(f, None, m.rows, m.cols), cpu.pairs(f, None, m.rows, m.cols)):
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("device", opencl_device_params())
def test_device_scan_grows_its_candidate_list(device):
    """More candidates in a tile than the list holds: found again with room, none lost."""
    _opencl_or_skip()
    from stmcl.engine.minima import Matches, TileScan
    from stmcl.engine.opencl import OpenCLEngine

    engine = OpenCLEngine(device=opencl_device(device), poison=True)
    engine.CANDIDATES = 4
    name, f, starts = _scan_cases()[-1]
    scan = TileScan(starts, 1e30, 1, "row")  # every row minimum is a candidate
    small = Matches.concatenate(x.matches for x in engine.scan(f, scan, tile=64))
    roomy = OpenCLEngine(device=opencl_device(device))
    want = Matches.concatenate(x.matches for x in roomy.scan(f, scan, tile=64))
    assert len(want) > 4 * 10 and engine._cand_capacity > 4
    for k in ("rows", "cols", "distance"):
        np.testing.assert_array_equal(getattr(small, k), getattr(want, k))


# --- 10. contact states ------------------------------------------------------------------------

@requires_corpus
def test_contact_states_on_walk(oracle):
    corpus, states = oracle["corpus"], oracle["contacts"]
    assert set(np.unique(states)) <= {"LR", "L-", "-R", "--"}
    assert len(states) == corpus.frames
    starts = oracle["starts"]
    walks = [k for k, c in enumerate(corpus.clips) if "_walk_" in c.name or c.name.split("_")[1] == "walk"]
    assert walks, [c.name for c in corpus.clips]
    k = walks[0]
    s = states[starts[k]:starts[k + 1]]
    counts = {v: int((s == v).sum()) for v in ("LR", "L-", "-R", "--")}
    print(f"\ncontacts on {corpus.clips[k].name}: {counts}")
    assert counts["LR"] > 0, counts
    assert counts["L-"] > 0 and counts["-R"] > 0, counts


@pytest.mark.parametrize("chunk", [5, 1 << 18])
def test_merger_sorts_band_by_band_in_any_arrival_order(monkeypatch, chunk):
    """Merger keeps tiles' matches per band of rows (in chunks, tiny ones here too) and sorts a band at a time:
    the result equals one sort of every kept match (tiles in any order, tiles spanning several bands, a
    retried tile, the keep predicate)."""
    from stmcl.engine.minima import Matches
    from stmcl.tiles import Merger, TileJob, TileResult, _Band

    monkeypatch.setattr(Merger, "BAND_ROWS", 64)
    monkeypatch.setattr(_Band, "CHUNK", chunk)
    rng = np.random.default_rng(5)
    job = TileJob(("numpy", None, 0), 128, 1000, (0, 1000), 1.0, 5, "row", "none", 8)
    rows, cols = rng.integers(0, 1000, 12000), rng.integers(0, 1000, 12000)
    key = np.unique((rows << 32) | cols)  # every pair in one tile only, as the grid's cores are
    owner = (key >> 32) // 100 * 4 + rng.integers(0, 4, len(key))  # 40 tiles, each over 100 rows: two bands
    tiles = []
    for index in range(40):
        k = key[owner == index]
        m = Matches.sorted(k >> 32, k & 0xFFFFFFFF, rng.random(len(k)).astype(np.float32))
        tiles.append(TileResult(index, m.rows, m.cols, m.distance))
    keep = lambda rows, cols: (rows + cols) % 3 != 0  # noqa: E731
    merger = Merger(job, keep=keep)
    for k in rng.permutation(len(tiles)):
        merger.add(tiles[k])
    merger.add(tiles[3])  # computed twice: kept once
    got = merger.matches()
    want = Matches.concatenate(Matches(t.rows, t.cols, t.d) for t in tiles)
    want = want.select(keep(want.rows, want.cols))
    assert merger.count == len(tiles) and len(got) == len(want) > 1000
    for k in ("rows", "cols", "distance"):
        np.testing.assert_array_equal(getattr(got, k), getattr(want, k), err_msg=k)


def test_matches_stream_by_band_into_fixed_row_groups_and_preview_marks():
    """The matches files and the preview's marks are made a band at a time: row_groups regroups any chunking
    into the same ROW_GROUP-sized groups as slicing the whole list, MatchTally counts what the manifest says,
    and MatchMarks flags exactly the pixels np.unique of every match's pixel gives."""
    from stmcl.engine.minima import Matches
    from stmcl.images import MatchMarks, Overview
    from stmcl.stages.match import MatchTally
    from stmcl.matches_files import row_groups

    rng = np.random.default_rng(11)
    key = np.unique(rng.integers(0, 5000, 40000) << 32 | rng.integers(0, 5000, 40000))
    whole = Matches(key >> 32, key & 0xFFFFFFFF, rng.random(len(key)).astype(np.float32))
    cuts = np.sort(rng.choice(np.arange(1, len(whole)), 30, replace=False))
    chunks = [whole.select(slice(a, b)) for a, b in zip([0, *cuts], [*cuts, len(whole)])]
    chunks.insert(4, Matches.empty())
    for size in (1, 997, 4096, len(whole), 10 * len(whole)):
        got = list(row_groups(iter(chunks), size))
        want = [whole.select(slice(k, k + size)) for k in range(0, len(whole), size)]
        assert [len(g) for g in got] == [len(w) for w in want], size
        for g, w in zip(got, want):
            for k in ("rows", "cols", "distance"):
                np.testing.assert_array_equal(getattr(g, k), getattr(w, k))
    assert [len(g) for g in row_groups(iter([]), 8)] == [0]  # an empty run still gets its row group

    overview = Overview(5000, limit=300)
    tally = MatchTally(MatchMarks(overview, 5000))
    assert sum(len(c) for c in tally.counted(chunks)) == len(whole)
    bands = [whole.select((whole.rows >= lo) & (whole.rows < lo + 700)) for lo in range(0, 5000, 700)]
    by_band = MatchTally()
    list(by_band.counted(bands))
    assert by_band.match_sets == len(np.unique(whole.rows)) and by_band.matches == len(whole)
    marks = tally.marks
    assert marks.count == len(whole)
    cells = np.unique(whole.rows.astype(np.int64) // marks.pixel * marks.width + whole.cols // marks.pixel)
    np.testing.assert_array_equal(np.flatnonzero(marks.flags), cells)
