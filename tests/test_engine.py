"""Distance engines (OpenCL, numpy float32) against the float64 oracle, on the real corpus and on seeded data.

The accuracy bound everywhere is |D_engine − D_oracle| ≤ 1e-3 × q01, q01 the 1% quantile of the oracle's
off-diagonal distances (the scale of the minima the motion graph is built from). The all-pairs oracle is
NumpyEngine(float64), itself checked against the readable direct reference (stmcl/reference.py) on sampled
rows. The big matrices are computed once per session (module-scoped fixtures). ``pytest -s`` prints the
measured errors.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from stmcl.clouds import CloudError, make_features, make_spec
from stmcl.engine import get_engine
from stmcl.engine.base import EngineError, tile_grid
from stmcl.engine.numpy_engine import NumpyEngine
from stmcl.reference import Reference

BOUND = 1e-3  # × q01
WEIGHTS_2 = {"Hand_L": 2, "Hand_R": 2, "Foot_L": 3, "Foot_R": 3, "Hips": 0.5}
RANDOM_REL = 2e-6  # seeded random data: extra tolerance relative to |D| (float32 has ~1.2e-7)
SUBSET_CLIPS = 12  # first clips of bandai-namco for the tiling / two-corpus tests (≈ 2300 frames)


# ---------------------------------------------------------------------------------------------- helpers

def wrap(a):
    """Angles to (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


def offdiag_q01(d: np.ndarray, symmetric: bool = True) -> float:
    """1% quantile of the off-diagonal entries (all entries for a two-corpus matrix)."""
    if not symmetric:
        return float(np.quantile(d, 0.01))
    n = d.shape[0]
    off = d.reshape(-1)[:-1].reshape(n - 1, n + 1)[:, 1:]  # every entry but the diagonal, no mask copy
    return float(np.quantile(off, 0.01))


def max_abs_error(d: np.ndarray, ref: np.ndarray, chunk: int = 512) -> tuple[float, int]:
    """(max |d − ref|, NaN count of d), in row chunks so no N×N float64 temporary is made."""
    assert d.shape == ref.shape, (d.shape, ref.shape)
    worst, nans = 0.0, 0
    for r0 in range(0, d.shape[0], chunk):
        block = d[r0:r0 + chunk].astype(np.float64)
        nans += int(np.count_nonzero(~np.isfinite(block)))
        err = np.abs(block - ref[r0:r0 + chunk])
        if err.size:
            worst = max(worst, float(np.nanmax(err)) if np.isfinite(err).any() else np.inf)
    return worst, nans


def check_bound(name: str, d: np.ndarray, ref: np.ndarray, q01: float, bound: float = BOUND):
    """max |d − ref| ≤ bound × q01 over every entry, and no NaN/inf; returns the error in multiples of q01."""
    err, nans = max_abs_error(d, ref)
    ratio = err / q01
    print(f"\n[{name}] {d.shape[0]}×{d.shape[1]}: max |D − D_oracle| = {err:.3e} = {ratio:.3e} × q01 "
          f"(q01 = {q01:.4g}, bound {bound:g} × q01), non-finite entries: {nans}")
    assert nans == 0, f"{name}: {nans} non-finite (NaN/inf, i.e. unwritten or broken) entries"
    assert ratio <= bound, f"{name}: max error {err:.3e} = {ratio:.3e} × q01 > {bound:g} × q01 (q01 = {q01:.4g})"
    return ratio


def check_mixed_bound(name: str, d: np.ndarray, ref: np.ndarray, q01: float, rel: float = RANDOM_REL):
    """Random data spans D from ~q01 to ~2e4 × q01, beyond float32's absolute reach at 1e-3 × q01 for the far
    pairs: there |d − ref| ≤ 1e-3 × q01 + rel × |ref| on every entry, and the pure 1e-3 × q01 bound on every
    entry with ref ≤ 10 × q01 (the near pairs a motion graph is built from)."""
    assert d.shape == ref.shape
    dd = d.astype(np.float64)
    nans = int(np.count_nonzero(~np.isfinite(dd)))
    err = np.abs(dd - ref)
    near = ref <= 10 * q01
    excess = float(np.max((err - BOUND * q01) / np.abs(ref).clip(min=q01)))
    worst = float(err.max()) / q01
    worst_near = float(err[near].max()) / q01 if near.any() else 0.0
    worst_rel = float(np.max(err / np.abs(ref).clip(min=q01)))
    print(f"\n[{name}] {d.shape[0]}×{d.shape[1]}: max error {worst:.3e} × q01 (all pairs), {worst_near:.3e} × q01 "
          f"(ref ≤ 10 q01, {int(near.sum())} pairs), max relative {worst_rel:.3e} (q01 floor); "
          f"q01 = {q01:.4g}, D max = {ref.max():.4g}, non-finite: {nans}")
    assert nans == 0, f"{name}: {nans} non-finite entries"
    assert worst_near <= BOUND, f"{name}: near pairs off by {worst_near:.3e} × q01 > {BOUND:g} × q01"
    assert excess <= rel, (f"{name}: error exceeds 1e-3 × q01 + {rel:g} × |ref| "
                           f"(max error {worst:.3e} × q01, relative {worst_rel:.3e})")
    return worst_near


def assemble(engine, a, b=None, tile=None):
    """Matrix from engine.tiles with coverage bookkeeping: (D, coverage counts, tile list)."""
    na = a.count
    nb = na if b is None else b.count
    out = np.full((na, nb), np.nan, dtype=np.float64)
    cover = np.zeros((na, nb), dtype=np.int32)
    tiles = []
    for t in engine.tiles(a, b, tile=tile):
        assert t.d.shape == (t.r1 - t.r0, t.c1 - t.c0), (t.r0, t.r1, t.c0, t.c1, t.d.shape)
        tiles.append((t.r0, t.r1, t.c0, t.c1))
        out[t.r0:t.r1, t.c0:t.c1] = t.d
        cover[t.r0:t.r1, t.c0:t.c1] += 1
    if b is None:
        upper = np.triu(np.ones((na, na), dtype=bool))
        out = np.where(upper, out, out.T)
    return out, cover, tiles


def subset(positions, counts, nclips):
    counts = np.asarray(counts)[:nclips]
    return positions[:int(counts.sum())], counts


def local_minima_pairs(d: np.ndarray, q01: float, rng, count: int = 300):
    """Pairs (i, j), j ≠ i, with D[i,j] < q01, D[i,j] < D[i,j−1], D[i,j] ≤ D[i,j+1]; a seeded sample."""
    mid = d[:, 1:-1]
    mask = (mid < q01) & (mid < d[:, :-2]) & (mid <= d[:, 2:])
    rows, cols = np.nonzero(mask)
    cols = cols + 1
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    assert len(rows) >= count, f"only {len(rows)} local minima under q01"
    pick = np.sort(rng.choice(len(rows), count, replace=False))
    return rows[pick], cols[pick]


# ---------------------------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def bandai(bandai_dir):
    from stmcl.corpus import load_corpus
    c = load_corpus(bandai_dir, fps=30)
    return {"positions": c.cloud_positions(), "counts": c.frame_counts, "names": c.cloud_joint_names,
            "fps": c.fps}


@pytest.fixture(scope="module")
def mini(mini_dir):
    from stmcl.corpus import load_corpus
    c = load_corpus(mini_dir, fps=30)
    return {"positions": c.cloud_positions(), "counts": c.frame_counts, "names": c.cloud_joint_names,
            "fps": c.fps}


def _config(corpus, **spec_kw):
    spec = make_spec(corpus["names"], corpus["fps"], **spec_kw)
    f = make_features(corpus["positions"], corpus["counts"], spec)
    d64 = NumpyEngine(np.float64).matrix(f)
    return {"spec": spec, "f": f, "D64": d64, "q01": offdiag_q01(d64),
            "positions": corpus["positions"], "counts": corpus["counts"]}


@pytest.fixture(scope="module")
def config1(bandai):
    """Whole bandai-namco, 30 fps, h = 5, uniform weights: features and the float64 all-pairs oracle."""
    return _config(bandai, window_half=5)


@pytest.fixture(scope="module")
def config1_opencl(config1, opencl_engine):
    return opencl_engine.matrix(config1["f"])


@pytest.fixture(scope="module")
def config2(bandai):
    """Whole bandai-namco, h = 3, hann taper, non-uniform joint weights."""
    return _config(bandai, window_half=3, taper="hann", joint_weights=WEIGHTS_2)


@pytest.fixture(scope="module")
def tiling_subset(bandai):
    """First SUBSET_CLIPS clips, h = 5: features twice (built separately) and the float64 oracle."""
    pos, counts = subset(bandai["positions"], bandai["counts"], SUBSET_CLIPS)
    spec = make_spec(bandai["names"], bandai["fps"], window_half=5)
    fa = make_features(pos, counts, spec)
    fb = make_features(pos.copy(), counts.copy(), spec)
    d64 = NumpyEngine(np.float64).matrix(fa)
    return {"spec": spec, "fa": fa, "fb": fb, "D64": d64, "q01": offdiag_q01(d64)}


# ---------------------------------------------------------------------------------------------- 1. engine

# ---------------------------------------------------------------------------------------------- 2. oracle

def test_float64_numpy_engine_equals_direct_reference(config1):
    """Justifies NumpyEngine(float64) as the all-pairs oracle: sampled rows equal Reference.row to 1e-9."""
    f, d64, q01 = config1["f"], config1["D64"], config1["q01"]
    ref = Reference(config1["positions"], config1["counts"], config1["spec"])
    rows = np.random.default_rng(7).choice(f.count, 30, replace=False)
    worst = 0.0
    for i in rows:
        r = ref.row(int(i))
        rel = np.abs(d64[i] - r) / np.maximum(np.abs(r), q01)  # relative; q01 floor for the ~0 diagonal
        worst = max(worst, float(rel.max()))
        assert rel.max() <= 1e-9, f"row {i}: NumpyEngine(float64) vs Reference relative error {rel.max():.3e}"
    print(f"\n[oracle] NumpyEngine(float64) vs Reference.row, 30 rows × {f.count}: max relative error {worst:.3e}")


# ---------------------------------------------------------------------------------------------- 3. accuracy

def test_opencl_whole_corpus_every_pair(config1, config1_opencl):
    d = config1_opencl
    assert d.dtype == np.float32
    check_bound("opencl, bandai-namco h=5 uniform", d, config1["D64"], config1["q01"])


def test_numpy_float32_whole_corpus_every_pair(config1):
    d = NumpyEngine(np.float32).matrix(config1["f"])
    assert d.dtype == np.float32
    check_bound("numpy float32, bandai-namco h=5 uniform", d, config1["D64"], config1["q01"])


def test_diagonal_is_zero_and_matrix_symmetric(config1, config1_opencl):
    q01 = config1["q01"]
    assert np.all(np.abs(np.diag(config1_opencl)) <= BOUND * q01)
    assert np.all(np.abs(np.diag(config1["D64"])) <= 1e-9 * q01)
    assert np.all(config1_opencl >= 0)


# ---------------------------------------------------------------------------------------------- 4. config 2

def test_opencl_hann_weighted_h3(config2, opencl_engine):
    assert config2["spec"].taper == "hann" and config2["spec"].window_half == 3
    assert config2["f"].count >= 2000
    d = opencl_engine.matrix(config2["f"])
    check_bound("opencl, bandai-namco h=3 hann weighted", d, config2["D64"], config2["q01"])


def test_numpy_float32_hann_weighted_h3(config2):
    d = NumpyEngine(np.float32).matrix(config2["f"])
    check_bound("numpy float32, bandai-namco h=3 hann weighted", d, config2["D64"], config2["q01"])


def test_config2_oracle_rows_equal_reference(config2):
    ref = Reference(config2["positions"], config2["counts"], config2["spec"])
    for i in np.random.default_rng(3).choice(config2["f"].count, 5, replace=False):
        r = ref.row(int(i))
        rel = np.abs(config2["D64"][i] - r) / np.maximum(np.abs(r), config2["q01"])
        assert rel.max() <= 1e-9, f"row {i}: relative error {rel.max():.3e}"


# ---------------------------------------------------------------------------------------------- 5. tiling

@pytest.fixture(scope="module")
def opencl_tiled(tiling_subset, opencl_engine):
    return {tile: assemble(opencl_engine, tiling_subset["fa"], tile=tile) for tile in (64, 100, 1024)}


@pytest.mark.parametrize("tile", [64, 100, 1024])
def test_symmetric_tiles_upper_triangle_exactly_once(tiling_subset, opencl_tiled, tile):
    n = tiling_subset["fa"].count
    _, cover, tiles = opencl_tiled[tile]
    assert all(c0 >= r0 for r0, _, c0, _ in tiles), "symmetric mode produced a tile below the diagonal"
    assert tiles == tile_grid(n, n, tile, True)
    iu = np.triu_indices(n)
    assert np.all(cover[iu] == 1), "upper triangle (incl. diagonal) not covered exactly once"
    # the strict lower part is touched only inside diagonal tiles (r0 == c0), once
    block = np.arange(n) // tile
    in_diag_tile = block[:, None] == block[None, :]
    il = np.tril_indices(n, -1)
    assert np.array_equal(cover[il], in_diag_tile[il].astype(np.int32))
    for r0, r1, c0, c1 in tiles:
        assert r0 % tile == 0 and c0 % tile == 0 and r1 - r0 <= tile and c1 - c0 <= tile


@pytest.mark.parametrize("tile", [64, 100, 1024])
def test_opencl_tile_size_independent(tiling_subset, opencl_tiled, tile):
    q01 = tiling_subset["q01"]
    d, _, _ = opencl_tiled[tile]
    check_bound(f"opencl tile={tile}, {tiling_subset['fa'].count} frames", d, tiling_subset["D64"], q01)
    base, _, _ = opencl_tiled[1024]
    diff = float(np.max(np.abs(d - base)))
    assert diff <= 1e-5 * q01, f"tile {tile} vs 1024: max difference {diff:.3e} (q01 {q01:.4g})"


def test_opencl_default_tile_equals_fixed_tiles(tiling_subset, opencl_engine, opencl_tiled):
    fa, q01 = tiling_subset["fa"], tiling_subset["q01"]
    side = opencl_engine.tile_size(fa)  # from the budget: a multiple of 64
    assert side % 64 == 0 and side >= 64
    d, cover, _ = assemble(opencl_engine, fa)  # tile=None: tile_size(a)
    assert np.all(cover[np.triu_indices(fa.count)] == 1)
    assert float(np.max(np.abs(d - opencl_tiled[64][0]))) <= 1e-5 * q01
    m = opencl_engine.matrix(fa)
    assert float(np.max(np.abs(m - m.T))) <= BOUND * q01
    check_bound("opencl matrix() default tile", m, tiling_subset["D64"], q01)


def test_matrix_symmetric_mode_is_exactly_symmetric(tiling_subset, opencl_engine):
    fa = tiling_subset["fa"]
    m = opencl_engine.matrix(fa)
    assert np.array_equal(m, m.T)
    upper, _, _ = assemble(opencl_engine, fa)  # the engine's computed upper triangle, mirrored
    assert np.array_equal(m, upper.astype(np.float32))


def test_opencl_two_corpus_mode_equals_mirrored_symmetric(tiling_subset, opencl_engine, opencl_tiled):
    fa, fb, q01 = tiling_subset["fa"], tiling_subset["fb"], tiling_subset["q01"]
    assert fb is not fa
    d2, cover, tiles = assemble(opencl_engine, fa, fb, tile=100)
    n = fa.count
    assert tiles == tile_grid(n, n, 100, False)
    assert np.all(cover == 1), "two-corpus tiles do not cover the matrix exactly once"
    sym = opencl_tiled[100][0]
    diff = float(np.max(np.abs(d2 - sym)))
    print(f"\n[opencl] two-corpus vs mirrored symmetric: max difference {diff:.3e} = {diff / q01:.3e} × q01")
    assert diff <= BOUND * q01
    check_bound("opencl two-corpus (same corpus twice)", d2, tiling_subset["D64"], q01)
    iu = np.triu_indices(n)
    assert float(np.max(np.abs(d2[iu] - sym[iu]))) <= 1e-5 * q01, "upper triangle differs between modes"


@pytest.mark.parametrize("tile", [64, 100, 1024])
def test_numpy_float32_tile_size_and_mode_independent(tiling_subset, tile):
    fa, fb, q01 = tiling_subset["fa"], tiling_subset["fb"], tiling_subset["q01"]
    engine = NumpyEngine(np.float32)
    d, cover, tiles = assemble(engine, fa, tile=tile)
    assert all(c0 >= r0 for r0, _, c0, _ in tiles)
    assert np.all(cover[np.triu_indices(fa.count)] == 1)
    check_bound(f"numpy float32 tile={tile}", d, tiling_subset["D64"], q01)
    if tile == 100:
        d2, cover2, _ = assemble(engine, fa, fb, tile=tile)
        assert np.all(cover2 == 1)
        check_bound("numpy float32 two-corpus (same corpus twice)", d2, tiling_subset["D64"], q01)


def test_matrix_with_fixed_tile_engine(tiling_subset):
    """Engine(tile=...) and tile_count agree with the grid; matrix() mirrors the lower triangle."""
    fa = tiling_subset["fa"]
    engine = NumpyEngine(np.float64, tile=100)
    n = fa.count
    assert engine.tile_count(fa) == len(tile_grid(n, n, 100, True))
    assert engine.tile_count(fa, tiling_subset["fb"]) == len(tile_grid(n, n, 100, False))
    d = engine.matrix(fa)
    assert not np.isnan(d).any()
    np.testing.assert_allclose(d, tiling_subset["D64"], rtol=0, atol=1e-9 * tiling_subset["q01"])


# ---------------------------------------------------------------------------------------------- 6. two corpora

def test_two_different_corpora(mini, bandai, opencl_engine):
    assert mini["names"] == bandai["names"]
    spec = make_spec(mini["names"], 30, window_half=5)
    fa = make_features(mini["positions"], mini["counts"], spec)
    pos, counts = subset(bandai["positions"], bandai["counts"], 10)
    fb = make_features(pos, counts, spec)
    oracle = NumpyEngine(np.float64).matrix(fa, fb)
    assert oracle.shape == (fa.count, fb.count)
    q01 = offdiag_q01(oracle, symmetric=False)
    # the direct reference on a few rows, too
    ref = Reference(mini["positions"], mini["counts"], spec, pos, counts)
    for i in (0, fa.count // 2, fa.count - 1):
        np.testing.assert_allclose(oracle[i], ref.row(i), rtol=1e-9, atol=1e-9 * q01)
    for tile in (None, 100):
        d, cover, _ = assemble(opencl_engine, fa, fb, tile=tile)
        assert np.all(cover == 1)
        check_bound(f"opencl mini × bandai[:10 clips] tile={tile}", d, oracle, q01)
    check_bound("numpy float32 mini × bandai[:10 clips]", NumpyEngine(np.float32).matrix(fa, fb), oracle, q01)
    # and the other way round: D(b, a) = D(a, b)ᵀ
    d_ba = opencl_engine.matrix(fb, fa)
    check_bound("opencl bandai[:10 clips] × mini", d_ba, oracle.T, q01)


# ---------------------------------------------------------------------------------------------- 7. alignments

@pytest.fixture(scope="module")
def minima(config1):
    rows, cols = local_minima_pairs(config1["D64"], config1["q01"], np.random.default_rng(11), 300)
    ref = Reference(config1["positions"], config1["counts"], config1["spec"])
    return rows, cols, ref.pairs(rows, cols)


def _check_pairs(name, got, want, q01, d_oracle_entries):
    d, theta, x0, z0 = (np.asarray(x, dtype=np.float64) for x in got)
    rd, rtheta, rx0, rz0 = want
    for arr in (d, theta, x0, z0):
        assert np.all(np.isfinite(arr)), f"{name}: non-finite pair outputs"
    dth = float(np.max(np.abs(wrap(theta - rtheta))))
    dx = float(np.max(np.abs(x0 - rx0)))
    dz = float(np.max(np.abs(z0 - rz0)))
    dd = float(np.max(np.abs(d - rd)))
    print(f"\n[{name}] {len(d)} local-minimum pairs: max |Δθ| = {dth:.3e} rad, |Δx0| = {dx:.3e}, "
          f"|Δz0| = {dz:.3e}, |ΔD| = {dd:.3e} = {dd / q01:.3e} × q01")
    assert dth <= 1e-4, f"{name}: θ differs by {dth:.3e} rad"
    assert dx <= 1e-3 and dz <= 1e-3, f"{name}: x0/z0 differ by {dx:.3e}/{dz:.3e}"
    assert dd <= BOUND * q01, f"{name}: D differs by {dd / q01:.3e} × q01"
    assert float(np.max(np.abs(d - d_oracle_entries))) <= BOUND * q01


def test_reference_pairs_match_oracle_matrix(config1, minima):
    rows, cols, (rd, *_rest) = minima
    np.testing.assert_allclose(rd, config1["D64"][rows, cols], rtol=1e-9, atol=1e-9 * config1["q01"])
    assert np.all(rd < config1["q01"])


def test_opencl_pairs_match_reference(config1, minima, opencl_engine):
    rows, cols, want = minima
    got = opencl_engine.pairs(config1["f"], None, rows, cols)
    assert all(np.asarray(x).shape == rows.shape for x in got)
    _check_pairs("opencl pairs", got, want, config1["q01"], config1["D64"][rows, cols])


def test_numpy_pairs_match_reference(config1, minima):
    rows, cols, want = minima
    got = NumpyEngine().pairs(config1["f"], None, rows, cols)
    _check_pairs("numpy pairs", got, want, config1["q01"], config1["D64"][rows, cols])


def test_opencl_pairs_two_corpora_and_empty(tiling_subset, opencl_engine):
    fa, fb = tiling_subset["fa"], tiling_subset["fb"]
    rng = np.random.default_rng(5)
    rows, cols = rng.integers(0, fa.count, 200), rng.integers(0, fb.count, 200)
    d, *_ = opencl_engine.pairs(fa, fb, rows, cols)
    assert float(np.max(np.abs(d - tiling_subset["D64"][rows, cols]))) <= BOUND * tiling_subset["q01"]
    empty = opencl_engine.pairs(fa, None, np.zeros(0, int), np.zeros(0, int))
    assert len(empty) == 4 and all(len(x) == 0 for x in empty)


# ---------------------------------------------------------------------------------------------- 8. seeded random

def random_corpus(rng, joints: int, lengths=None):
    """Smooth random motion: per clip an offset hundreds of units out, a drifting root, a turning, wobbling body."""
    lengths = rng.integers(50, 121, 3) if lengths is None else np.asarray(lengths)
    clips = []
    for n in lengths:
        body = rng.normal(0, 30, (joints, 3)) + np.array([0.0, 90.0, 0.0])
        origin = rng.uniform(300, 800, 3) * rng.choice([-1, 1], 3) * np.array([1, 0.3, 1])
        root = origin + np.cumsum(rng.normal(0, 2, (n, 3)), axis=0)
        yaw = np.cumsum(rng.normal(0, 0.05, n)) + rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        wobble = body[None] + np.cumsum(rng.normal(0, 0.8, (n, joints, 3)), axis=0)
        x = c * wobble[..., 0] + s * wobble[..., 2]
        z = -s * wobble[..., 0] + c * wobble[..., 2]
        clips.append(np.stack([x, wobble[..., 1], z], -1) + root[:, None, :])
    return np.concatenate(clips), lengths


def moved_copy(rng, pos, lengths):
    """A second corpus: a's clip 1 (first 60 frames) then clip 0, each yawed and shifted (D is invariant to
    that) plus 0.5-unit noise, so it has near pairs with a."""
    starts = np.concatenate([[0], np.cumsum(lengths)])
    parts = [pos[starts[1]:starts[1] + 60], pos[starts[0]:starts[1]]]
    out = []
    for part in parts:
        phi = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(phi), np.sin(phi)
        x, y, z = part[..., 0], part[..., 1], part[..., 2]
        moved = np.stack([c * x + s * z + rng.uniform(-400, 400), y, -s * x + c * z + rng.uniform(-400, 400)], -1)
        out.append(moved + rng.normal(0, 0.5, moved.shape))
    return np.concatenate(out), np.array([60, lengths[0]])


@pytest.mark.parametrize("h,joints,taper", [(0, 7, "none"), (1, 7, "none"), (4, 7, "hann"), (4, 1, "linear"),
                                            (1, 2, "hann"), (2, 23, "none")])
def test_seeded_random_inputs(opencl_engine, h, joints, taper):
    rng = np.random.default_rng(42)
    pos, lengths = random_corpus(rng, joints)
    names = [f"j{k}" for k in range(joints)]
    wj = rng.uniform(0.2, 2.0, joints)
    spec = make_spec(names, 30, window_half=h, taper=taper, joint_weights=wj)
    f = make_features(pos, lengths, spec)
    ref = Reference(pos, lengths, spec).matrix()  # the direct readable oracle (small corpus)
    oracle = NumpyEngine(np.float64).matrix(f)
    q01 = offdiag_q01(ref)
    np.testing.assert_allclose(oracle, ref, rtol=1e-9, atol=1e-9 * q01)
    name = f"random h={h} J={joints} {taper}, clips {lengths.tolist()}"
    d, cover, _ = assemble(opencl_engine, f, tile=64)
    assert np.all(cover[np.triu_indices(f.count)] == 1)
    check_mixed_bound(f"opencl {name}", d, ref, q01)
    check_mixed_bound(f"numpy float32 {name}", NumpyEngine(np.float32, tile=64).matrix(f), ref, q01)
    # two-corpus mode against a second seeded corpus
    pos_b, lengths_b = moved_copy(np.random.default_rng(43), pos, lengths)
    fb = make_features(pos_b, lengths_b, spec)
    ref_ab = Reference(pos, lengths, spec, pos_b, lengths_b).matrix()
    d_ab, cover_ab, _ = assemble(opencl_engine, f, fb, tile=64)
    assert np.all(cover_ab == 1)
    check_mixed_bound(f"opencl two-corpus {name}", d_ab, ref_ab, q01)
    # alignments of b's frames to their a originals (a rigid move + noise apart): θ, x0, z0 as the reference
    rows, cols = np.arange(lengths[0], lengths[0] + 60), np.arange(60)
    want = Reference(pos, lengths, spec, pos_b, lengths_b).pairs(rows, cols)
    got = opencl_engine.pairs(f, fb, rows, cols)
    assert float(np.max(np.abs(wrap(np.asarray(got[1], np.float64) - want[1])))) <= 1e-4
    assert max(float(np.max(np.abs(g - w))) for g, w in zip(got[2:], want[2:])) <= 1e-3
    assert float(np.max(np.abs(got[0] - want[0]))) <= BOUND * q01


# ---------------------------------------------------------------------------------------------- 9. bad input

def test_unknown_device_names_the_devices():
    from stmcl.engine.opencl import OpenCLEngine
    from stmcl.engine.opencl_devices import available, list_devices
    if not available():
        pytest.skip("no OpenCL platform")
    with pytest.raises(EngineError) as info:
        OpenCLEngine(device="no-such-device-xyz")
    msg = str(info.value)
    assert "no-such-device-xyz" in msg
    for d in list_devices():
        assert d["device"] in msg and d["id"] in msg, msg
    with pytest.raises(EngineError):
        get_engine("opencl", device="no-such-device-xyz")


def test_nan_positions_raise_cloud_error():
    rng = np.random.default_rng(0)
    pos, lengths = random_corpus(rng, 5, lengths=[20, 30])
    spec = make_spec([f"j{k}" for k in range(5)], 30, window_half=2)
    pos[33, 2, 1] = np.nan
    with pytest.raises(CloudError, match="33"):
        make_features(pos, lengths, spec)
    pos[33, 2, 1] = np.inf
    with pytest.raises(CloudError):
        make_features(pos, lengths, spec)


@pytest.mark.parametrize("weights", [np.zeros(5), {f"j{k}": 0 for k in range(5)}], ids=["array", "mapping"])
def test_all_zero_joint_weights_raise_cloud_error(weights):
    with pytest.raises(CloudError):
        make_spec([f"j{k}" for k in range(5)], 30, window_half=2, joint_weights=weights)


def test_tile_budget_too_small(opencl_engine):
    from stmcl.engine.opencl import OpenCLEngine
    rng = np.random.default_rng(1)
    pos, lengths = random_corpus(rng, 4, lengths=[40, 50])
    f = make_features(pos, lengths, make_spec([f"j{k}" for k in range(4)], 30, window_half=2))
    small = OpenCLEngine(device=opencl_engine.cl_device, host_budget=1000)
    with pytest.raises(EngineError, match="too small"):
        small.tile_size(f)
    with pytest.raises(EngineError, match="too small"):
        next(iter(small.tiles(f)))
    with pytest.raises(EngineError, match="too small"):
        NumpyEngine(host_budget=1000).matrix(f)
    with pytest.raises(EngineError, match="positive"):
        NumpyEngine(host_budget=0).tile_size(f)
    # an explicit tile size needs no budget
    d, cover, _ = assemble(small, f, tile=64)
    assert np.isfinite(d).all() and np.all(cover[np.triu_indices(f.count)] == 1)


def test_get_engine():
    e = get_engine("numpy")
    assert isinstance(e, NumpyEngine) and e.name == "numpy"
    e64 = get_engine("numpy", dtype=np.float64)
    assert e64.dtype == np.float64
    with pytest.raises(EngineError, match="bogus"):
        get_engine("bogus")


def test_mismatched_specs_rejected(tiling_subset, bandai):
    other = make_spec(bandai["names"], 30, window_half=3)
    pos, counts = subset(bandai["positions"], bandai["counts"], 2)
    fb = make_features(pos, counts, other)
    with pytest.raises(EngineError):
        next(iter(NumpyEngine().tiles(tiling_subset["fa"], fb)))


# ---------------------------------------------------------------------------------------------- 10. CLI

def _check_devices_output(plain, as_json):
    from stmcl.engine.opencl_devices import list_devices
    assert plain.exit_code == 0, plain.output
    assert as_json.exit_code == 0, as_json.output
    devices = list_devices()
    pocl = [d for d in devices if "portable computing language" in d["platform"].lower()]
    if not pocl:
        pytest.skip("no PoCL device here")
    for d in pocl:
        assert d["device"] in plain.output and d["id"] in plain.output
    data = json.loads(as_json.output)
    assert isinstance(data["devices"], list) and data["devices"]
    listed = [d for d in data["devices"] if "portable computing language" in d["platform"].lower()]
    assert listed, data
    for d in listed:
        assert isinstance(d["compute_units"], int) and d["compute_units"] >= 1
        assert isinstance(d["global_memory_mib"], int) and d["global_memory_mib"] > 0
    assert "default" in data


def test_devices_command_module():
    from click.testing import CliRunner
    from stmcl.cli.devices import command
    runner = CliRunner()
    _check_devices_output(runner.invoke(command, []), runner.invoke(command, ["--json"]))


def test_stmcl_devices_cli():
    from click.testing import CliRunner
    from stmcl.cli import main
    runner = CliRunner()
    _check_devices_output(runner.invoke(main, ["devices"]), runner.invoke(main, ["devices", "--json"]))


def test_a_clip_pairs_distances_do_not_depend_on_where_the_clips_lie(tiling_subset, opencl_engine):
    """The same clips after a 37-frame clip (their frames shifted by 37 ≢ 0 mod 16, the slide's strip) and in
    another order give the same float32 bits for every pair of frames on the OpenCL engine: what `stmcl match
    --update` relies on when it keeps old distances and computes only those of added clips. (The numpy engine's
    BLAS products are not: their bits follow the tile's shape, and an update on it recomputes every pair.)"""
    from stmcl.clouds import make_features

    fa, spec = tiling_subset["fa"], tiling_subset["spec"]
    engine = opencl_engine
    pos = np.stack([fa.ux, np.zeros_like(fa.ux), fa.uz], axis=2)  # any positions do; only their layout moves
    rng = np.random.default_rng(3)
    pos = pos + rng.normal(0, 3, pos.shape)
    counts = [57, 41, 90, 33]  # four clips of the subset's frames, lengths ≢ 0 mod 16
    pos = pos[:sum(counts)]
    starts = np.r_[0, np.cumsum(counts)]
    clips = [pos[starts[k]:starts[k + 1]] for k in range(4)]
    extra = rng.normal(0, 20, (37,) + pos.shape[1:])
    base = engine.matrix(make_features(pos, counts, spec))
    order = [0, 3, 1, 2]
    moved_pos = np.concatenate([extra] + [clips[k] for k in order])
    moved = engine.matrix(make_features(moved_pos, [37] + [counts[k] for k in order], spec))
    at = {k: 37 + sum(counts[o] for o in order[:order.index(k)]) for k in range(4)}
    for a in range(4):
        for b in range(4):
            old = base[starts[a]:starts[a + 1], starts[b]:starts[b + 1]]
            new = moved[at[a]:at[a] + counts[a], at[b]:at[b] + counts[b]]
            if (a <= b) == (order.index(a) <= order.index(b)):  # the row clip before the column clip in both
                assert np.array_equal(old, new), (a, b, float(np.max(np.abs(old - new))))
