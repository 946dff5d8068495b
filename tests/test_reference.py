"""The float64 oracle: closed-form alignment vs brute force, invariances, and the per-frame feature formulation."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import MINI_DIR
from stmcl.clouds import CloudError, make_features, make_spec
from stmcl.corpus import load_corpus
from stmcl.engine.alignment import pairs_from_features
from stmcl.reference import Reference, align, apply_transform

BODY = ["Hips", "Spine", "Chest", "Neck", "Head",
        "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
        "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
        "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
        "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"]
JOINT_WEIGHTS = {"Head": 3.0, "Hand_L": 2.0, "Hand_R": 2.5, "Toes_L": 0.5, "Toes_R": 0.25, "Hips": 0.0,
                 "Spine": 4.0}


def wrap(a):
    """Angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


def rot_y(points, phi, tx=0.0, tz=0.0):
    """R_y(phi) p + (tx, 0, tz), written out: x' = cos x + sin z, z' = -sin x + cos z."""
    c, s = np.cos(phi), np.sin(phi)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.stack([c * x + s * z + tx, y, -s * x + c * z + tz], axis=-1)


def random_weights(rng, k):
    w = rng.uniform(0.1, 1.0, k)
    return w / w.sum()


def brute_force(p, q, w, n=20000):
    """min over a theta grid of sum w |p - (R q + t)|^2, t the optimal (centroid) translation per theta."""
    theta = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    qx = c * q[:, 0] + s * q[:, 2]  # [n, K]
    qz = -s * q[:, 0] + c * q[:, 2]
    tx = w @ p[:, 0] - qx @ w  # [n]
    tz = w @ p[:, 2] - qz @ w
    d = ((p[:, 0] - qx - tx[:, None]) ** 2 + (p[:, 2] - qz - tz[:, None]) ** 2) @ w + w @ (p[:, 1] - q[:, 1]) ** 2
    return theta, d


def centred_terms(p, q, w):
    """num and den of the closed form, from explicitly centred clouds."""
    pc = p - w @ p
    qc = q - w @ q
    num = w @ (pc[:, 0] * qc[:, 2] - qc[:, 0] * pc[:, 2])
    den = w @ (pc[:, 0] * qc[:, 0] + pc[:, 2] * qc[:, 2])
    return num, den


# --------------------------------------------------------------------------------------------
# closed form on seeded random clouds


@pytest.mark.parametrize("trial", range(12))
def test_closed_form_equals_brute_force(trial):
    rng = np.random.default_rng(42 + trial)
    k = 30
    p = rng.normal(0, 30, (k, 3)) + rng.uniform(-500, 500, 3)
    if trial % 3 == 0:  # unrelated clouds
        q = rng.normal(0, 30, (k, 3)) + rng.uniform(-500, 500, 3)
    else:  # a moved, noisy copy
        q = rot_y(p, rng.uniform(-np.pi, np.pi), *rng.uniform(-300, 300, 2)) + rng.normal(0, 3, (k, 3))
    w = random_weights(rng, k) if trial % 2 else np.full(k, 1.0 / k)
    d, theta, x0, z0 = align(p, q, w)
    grid, d_grid = brute_force(p, q, w)
    num, den = centred_terms(p, q, w)
    step = 2 * np.pi / len(grid)
    grid_error = np.hypot(num, den) * step ** 2 / 4  # D(theta) = C - 2H cos(theta - theta*)
    assert d <= d_grid.min() + 1e-9
    assert d >= d_grid.min() - grid_error - 1e-9
    assert abs(wrap(theta - grid[np.argmin(d_grid)])) <= step
    assert d >= 0


def test_align_batched_shapes():
    rng = np.random.default_rng(42)
    p = rng.normal(0, 10, (4, 5, 30, 3))
    q = rng.normal(0, 10, (4, 5, 30, 3))
    w = random_weights(rng, 30)
    d, theta, x0, z0 = align(p, q, w)
    assert d.shape == theta.shape == x0.shape == z0.shape == (4, 5)
    for a, b in [(0, 0), (3, 4), (2, 1)]:
        one = align(p[a, b], q[a, b], w)
        np.testing.assert_allclose([v[a, b] for v in (d, theta, x0, z0)], one, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", [42, 43, 44])
def test_apply_transform_reproduces_d(seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 25, (30, 3)) + [100, 90, -200]
    q = rot_y(p, 2.0, 40, -70) + rng.normal(0, 2, (30, 3))
    w = random_weights(rng, 30)
    d, theta, x0, z0 = align(p, q, w)
    moved = apply_transform(q, theta, x0, z0)
    np.testing.assert_array_equal(moved[:, 1], q[:, 1])  # heights untouched
    assert w @ np.sum((p - moved) ** 2, axis=1) == pytest.approx(d, rel=1e-12)
    # the optimal translation matches the weighted horizontal centroids
    np.testing.assert_allclose((w @ moved)[[0, 2]], (w @ p)[[0, 2]], atol=1e-9)
    # and T is the rotation R_y(theta) plus (x0, 0, z0)
    np.testing.assert_allclose(moved, rot_y(q, theta, x0, z0), atol=1e-12)


def test_atan2_needed_when_den_negative():
    rng = np.random.default_rng(42)
    p = rng.normal(0, 30, (30, 3))
    w = random_weights(rng, 30)
    true = np.radians(150.0)
    # p = R_y(150 deg) q + t: the best theta is 150 degrees, where cos < 0
    q = rot_y(p - [20, 0, 35], -true) + rng.normal(0, 0.5, (30, 3))
    num, den = centred_terms(p, q, w)
    assert den < 0
    d, theta, x0, z0 = align(p, q, w)
    assert abs(wrap(theta - true)) < 0.05
    grid, d_grid = brute_force(p, q, w)
    step = 2 * np.pi / len(grid)
    assert d <= d_grid.min() + 1e-9

    # arctan of the ratio lands half a turn away: on the maximum
    wrong = np.arctan(num / den)
    assert abs(wrap(wrong - theta - np.pi)) < 1e-9
    pb, qb = w @ p, w @ q
    c, s = np.cos(wrong), np.sin(wrong)
    moved = apply_transform(q, wrong, pb[0] - qb[0] * c - qb[2] * s, pb[2] + qb[0] * s - qb[2] * c)
    d_wrong = w @ np.sum((p - moved) ** 2, axis=1)
    assert d_wrong >= d_grid.max() - np.hypot(num, den) * step ** 2 / 4 - 1e-9
    assert d_wrong > 100 * d


def test_identical_clouds():
    rng = np.random.default_rng(42)
    p = rng.normal(0, 30, (30, 3)) + [300, 0, -400]
    w = random_weights(rng, 30)
    d, theta, x0, z0 = align(p, p, w)
    assert d <= 1e-9 * np.sum(w * np.sum((p - w @ p) ** 2, axis=1))
    assert abs(theta) < 1e-12 and abs(x0) < 1e-9 and abs(z0) < 1e-9


# --------------------------------------------------------------------------------------------
# the oracle on real data


@pytest.fixture(scope="module")
def mini():
    if not MINI_DIR.is_dir():
        pytest.skip(f"real BVH corpus not found at {MINI_DIR}")
    corpus = load_corpus(MINI_DIR, joints=BODY)
    return corpus.cloud_positions(), corpus.frame_counts, corpus


@pytest.fixture(scope="module")
def spec5():
    return make_spec(BODY, 30.0, window_half=5)


@pytest.fixture(scope="module")
def random_pairs(mini):
    n = mini[0].shape[0]
    rng = np.random.default_rng(42)
    rows = rng.integers(0, n, 400)
    cols = rng.integers(0, n, 400)
    # plus neighbours, self pairs and clip ends (clamped windows)
    starts = np.asarray(mini[2].clip_starts)
    ends = np.concatenate([starts[:-1], starts[1:] - 1])
    near = rng.integers(0, n - 1, 40)
    rows = np.concatenate([rows, near, near, ends, ends[::-1]])
    cols = np.concatenate([cols, near + 1, near, ends[::-1], ends])
    return rows, cols


def test_reference_self_distance_zero(mini, spec5, random_pairs):
    pos, lengths, _ = mini
    ref = Reference(pos, lengths, spec5)
    rows, cols = random_pairs
    typical = np.median(ref.pairs(rows, cols)[0])
    assert typical > 10.0  # cm^2: sanity, random pairs of frames differ
    idx = np.arange(pos.shape[0])
    d, theta, x0, z0 = ref.pairs(idx, idx)
    assert np.all(np.abs(d) <= 1e-9 * typical)
    assert np.all(np.abs(wrap(theta)) < 1e-9)
    np.testing.assert_allclose(ref.row(17, idx[[17]]), 0.0, atol=1e-9 * typical)


def test_reference_symmetric(mini, spec5, random_pairs):
    pos, lengths, _ = mini
    ref = Reference(pos, lengths, spec5)
    rows, cols = random_pairs
    d_ij, t_ij, _, _ = ref.pairs(rows, cols)
    d_ji, t_ji, _, _ = ref.pairs(cols, rows)
    typical = np.median(d_ij)
    np.testing.assert_allclose(d_ji, d_ij, rtol=1e-9, atol=1e-9 * typical)
    big = d_ij > 1e-6 * typical
    assert np.all(np.abs(wrap(t_ij[big] + t_ji[big])) < 1e-9)


def test_reference_matrix_matches_pairs(mini, spec5):
    pos, lengths, _ = mini
    n = int(lengths[0] + lengths[1])  # the two shortest clips: 61 frames
    ref = Reference(pos[:n], lengths[:2], spec5)
    m = ref.matrix()
    assert m.shape == (n, n)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    np.testing.assert_allclose(m, ref.pairs(i.ravel(), j.ravel())[0].reshape(n, n), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(m, m.T, rtol=1e-9, atol=1e-9 * np.median(m))


@pytest.mark.parametrize("clip", [1, 3])
def test_reference_invariant_to_clip_rigid_motion(mini, spec5, random_pairs, clip):
    pos, lengths, corpus = mini
    starts = corpus.clip_starts
    inside = np.zeros(pos.shape[0], bool)
    inside[starts[clip]:starts[clip + 1]] = True
    phi, tx, tz = 2.3 if clip == 1 else -1.1, 412.0, -275.5
    moved = pos.copy()
    moved[inside] = rot_y(pos[inside], phi, tx, tz)
    ref = Reference(pos, lengths, spec5)
    ref_moved = Reference(moved, lengths, spec5)
    ref_ab = Reference(pos, lengths, spec5, positions_b=moved, clip_lengths_b=lengths)

    rows, cols = random_pairs
    # make sure there are pairs touching the moved clip, across clips and inside it
    rng = np.random.default_rng(42)
    in_idx, out_idx = np.nonzero(inside)[0], np.nonzero(~inside)[0]
    a, b = rng.choice(in_idx, 100), rng.choice(out_idx, 100)
    rows = np.concatenate([rows, a, b, a])
    cols = np.concatenate([cols, b, a, rng.choice(in_idx, 100)])

    d0, t0, _, _ = ref.pairs(rows, cols)
    typical = np.median(d0)
    for other in (ref_moved, ref_ab):
        d1, t1, _, _ = other.pairs(rows, cols)
        np.testing.assert_allclose(d1, d0, rtol=1e-8, atol=1e-8 * typical)
    # the angle moves by -phi when only the second cloud is moved (T_theta' R_phi = T_theta)
    d1, t1, _, _ = ref_ab.pairs(rows, cols)
    sel = inside[cols] & (d0 > 1e-6 * typical)
    assert np.all(np.abs(wrap(t1[sel] - (t0[sel] - phi))) < 1e-8)
    assert np.all(np.abs(wrap(t1[~inside[cols]] - t0[~inside[cols]])) < 1e-12)


# --------------------------------------------------------------------------------------------
# the per-frame feature formulation (what the engines compute) equals the oracle


def _compare(ref_out, feat_out, typical):
    d_r, t_r, x_r, z_r = ref_out
    d_f, t_f, x_f, z_f = feat_out
    np.testing.assert_allclose(d_f, d_r, rtol=1e-8, atol=1e-10 * typical)
    ok = d_r > 1e-6 * typical  # theta is undefined for (near) identical windows
    assert np.max(np.abs(wrap(t_f[ok] - t_r[ok])), initial=0) < 1e-9
    np.testing.assert_allclose(x_f[ok], x_r[ok], rtol=0, atol=1e-9 * max(1.0, np.abs(x_r).max() / 100))
    np.testing.assert_allclose(z_f[ok], z_r[ok], rtol=0, atol=1e-9 * max(1.0, np.abs(z_r).max() / 100))


@pytest.mark.parametrize("kind", ["uniform_h5", "hann_weighted_h3", "linear_h0"])
def test_features_equal_reference(mini, random_pairs, kind):
    pos, lengths, _ = mini
    if kind == "uniform_h5":
        spec = make_spec(BODY, 30.0, window_half=5)
        assert np.allclose(spec.time_weights, 1 / 11) and np.allclose(spec.joint_weights, 1 / 21)
    elif kind == "hann_weighted_h3":
        spec = make_spec(BODY, 30.0, window_half=3, taper="hann", joint_weights=JOINT_WEIGHTS)
        assert spec.joint_weights[BODY.index("Hips")] == 0
        assert spec.joint_weights[BODY.index("Spine")] == pytest.approx(4 * spec.joint_weights[BODY.index("Neck")])
    else:
        spec = make_spec(BODY, 30.0, window_half=0, taper="linear")
    ref = Reference(pos, lengths, spec)
    feats = make_features(pos, lengths, spec)
    rows, cols = random_pairs
    ref_out = ref.pairs(rows, cols)
    typical = np.median(ref_out[0])
    _compare(ref_out, pairs_from_features(feats, feats, rows, cols), typical)


def test_features_equal_reference_two_corpora(mini, random_pairs):
    pos, lengths, corpus = mini
    spec = make_spec(BODY, 30.0, window_half=3, taper="hann", joint_weights=JOINT_WEIGHTS)
    # corpus b: the two longer clips, one of them rotated and moved
    start = int(corpus.clip_starts[2])
    pos_b = pos[start:].copy()
    pos_b[:70] = rot_y(pos_b[:70], 0.7, -150, 80)
    len_b = lengths[2:]
    ref = Reference(pos, lengths, spec, positions_b=pos_b, clip_lengths_b=len_b)
    fa, fb = make_features(pos, lengths, spec), make_features(pos_b, len_b, spec)
    rng = np.random.default_rng(42)
    rows, cols = rng.integers(0, pos.shape[0], 300), rng.integers(0, pos_b.shape[0], 300)
    ref_out = ref.pairs(rows, cols)
    _compare(ref_out, pairs_from_features(fa, fb, rows, cols), np.median(ref_out[0]))


def test_features_self_distance(mini, spec5):
    pos, lengths, _ = mini
    feats = make_features(pos, lengths, spec5)
    idx = np.arange(pos.shape[0])
    d = pairs_from_features(feats, feats, idx, idx)[0]
    typical = np.median(Reference(pos, lengths, spec5).pairs(idx, idx[::-1])[0])
    assert np.all(d >= 0) and np.all(d <= 1e-9 * typical)


# --------------------------------------------------------------------------------------------
# make_spec validation


def test_make_spec_defaults():
    spec = make_spec(BODY, 30.0)
    assert spec.window_half == 5 and spec.window == 11
    assert spec.weights.shape == (11, 21)
    assert spec.weights.sum() == pytest.approx(1.0, abs=1e-15)
    assert make_spec(BODY, 60.0).window_half == 10


def test_make_spec_hann_positive_and_normalized():
    spec = make_spec(BODY, 30.0, window_half=3, taper="hann", joint_weights=JOINT_WEIGHTS)
    assert np.all(spec.time_weights > 0)
    assert spec.time_weights.sum() == pytest.approx(1.0) and spec.joint_weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(spec.time_weights, spec.time_weights[::-1])
    assert np.argmax(spec.time_weights) == 3


@pytest.mark.parametrize("h", [-1, -5])
def test_make_spec_negative_window(h):
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, window_half=h)


@pytest.mark.parametrize("weights", [{n: 0.0 for n in BODY}, {n: 0 for n in BODY}, np.zeros(21)],
                         ids=["dict-float", "dict-int", "array"])
def test_make_spec_all_zero_joint_weights(weights):
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, joint_weights=weights)


def test_make_spec_unknown_joint_name():
    with pytest.raises(CloudError) as info:
        make_spec(BODY, 30.0, joint_weights={"Head": 2.0, "Tail": 1.0})
    assert "'Tail'" in str(info.value)


@pytest.mark.parametrize("weights", [{"Head": -1.0}, {"Head": float("nan")}, {"Head": "heavy"},
                                     np.ones(20), np.r_[np.ones(20), np.inf]],
                         ids=["negative", "nan", "string", "short-array", "inf-array"])
def test_make_spec_bad_joint_weights(weights):
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, joint_weights=weights)


def test_make_spec_unknown_taper():
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, taper="gauss")


def test_make_spec_joint_weights_json(tmp_path):
    path = tmp_path / "w.json"
    path.write_text('{"Head": 3, "Hips": 0.5}')
    spec = make_spec(BODY, 30.0, joint_weights=str(path))
    assert spec.joint_weights[BODY.index("Head")] == pytest.approx(6 * spec.joint_weights[BODY.index("Hips")])
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, joint_weights=str(tmp_path / "bad.json"))
    with pytest.raises(CloudError):
        make_spec(BODY, 30.0, joint_weights=str(tmp_path / "missing.json"))
