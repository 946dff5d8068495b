"""Tests of ``stmcl snap RUN`` (issue 6): common poses, C0/C1 displacement maps, foot-plant cleanup.

Two module-scoped runs: the shared bandai-namco corpus (match --threshold q0.01, graph, snap) and
the synthetic example corpus (q0.05). The junction checks are recomputed here independently from
the written BVH files (read_bvh + forward kinematics + the closed-form floor alignment), not
taken from the command's own report.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import BANDAI_DIR, MINI_DIR

C0_FRACTION = 1e-4  # the bound: joint positions at a junction agree to 1e-4 × skeleton height


# --- helpers -------------------------------------------------------------------------------

def cli(*args):
    from stmcl.cli import main

    return CliRunner().invoke(main, [str(a) for a in args])


def cli_ok(*args):
    r = cli(*args)
    assert r.exit_code == 0, f"stmcl {' '.join(map(str, args))} -> {r.exit_code}\n{r.output[-3000:]}\n{r.exception!r}"
    return r


def fk(skeleton, values, mode):
    from stmcl.skeleton import forward_kinematics

    return forward_kinematics(skeleton, np.asarray(values, dtype=np.float64), mode)[0]


def align_onto(target, moving):
    """``moving`` [..., K, 3] placed by the closed-form floor alignment of its frame ``ref`` onto target [K, 3]."""
    from stmcl.floor import align_frames
    from stmcl.reference import apply_transform

    th, x0, z0 = align_frames(target, moving[0])
    k = moving.shape[0]
    return apply_transform(moving, np.full(k, th), np.full(k, x0), np.full(k, z0))


class Run:
    """One snapped run, with everything the tests recompute from its files."""

    def __init__(self, name, path: Path, report: dict, stderr: str):
        from stmcl.bvh import read_bvh
        from stmcl.corpus import load_corpus_from_manifest

        self.name, self.path, self.report, self.stderr = name, path, report, stderr
        self.graph = json.loads((path / "graph.json").read_text())
        self.manifest = json.loads((path / "manifest.json").read_text())
        self.corpus = load_corpus_from_manifest(self.manifest)
        self.skeleton = self.corpus.skeleton
        self.mode = self.manifest.get("position_channels", "replace")
        self.fps = float(self.manifest["fps"])
        self.height = float(self.manifest["contacts"]["body_height"])
        names = self.skeleton.names
        self.body = [names.index(j) for j in self.manifest["joints"]]
        self.edges = self.graph["edges"]
        self.hubs = {h["id"]: h for h in self.graph["hubs"]}
        self.motions, self.pos = {}, {}
        for e in self.edges:
            m = read_bvh(path / "clips" / f"{e['id']}.bvh")
            self.motions[e["id"]] = m
            self.pos[e["id"]] = fk(m.skeleton, m.values, self.mode)[:, self.body]

    def original(self, e) -> np.ndarray:
        """Body-joint positions of the unsnapped edge clip, cut from its corpus clip at [start, end]."""
        return self.corpus.clips[e["clip"]].positions[e["start"]:e["end"] + 1][:, self.body]

    def pairs(self):
        by_from = {}
        for e in self.edges:
            by_from.setdefault(e["from"], []).append(e)
        for e in self.edges:
            for o in by_from.get(e["to"], []):
                yield e, o


def make_run(tmp_path_factory, name, source, threshold):
    folder = tmp_path_factory.mktemp(name)
    if source is None:
        source = folder / "corpus"
        cli_ok("example-corpus", source)
    run = folder / "RUN"
    # the float64 numpy engine: these tests are about snapping, not about the OpenCL kernels
    cli_ok("match", source, "--threshold", threshold, "-o", run, "--images", "none", "--engine", "numpy")
    cli_ok("graph", run)
    r = cli_ok("snap", run, "--json")
    report = json.loads(r.stdout)
    return Run(name, run, report, r.stderr)


@pytest.fixture(scope="module")
def bandai(tmp_path_factory):
    if not BANDAI_DIR.is_dir():
        pytest.skip("bandai-namco corpus absent")
    return make_run(tmp_path_factory, "bandai", BANDAI_DIR, "q0.01")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    return make_run(tmp_path_factory, "synthetic", None, "q0.05")


@pytest.fixture(params=["bandai", "synthetic"])
def run(request):
    return request.getfixturevalue(request.param)


def junctions(run: Run, snapped: bool = True):
    """Per (in-edge, out-edge) pair: C0 gap, Δv and the discontinuity Δv − ½(acc_before + acc_after),
    each the max over body joints, with the out-edge floor-aligned to continue from the in-edge."""
    c0, dv, disc = [], [], []
    for e, o in run.pairs():
        p_in = (run.pos[e["id"]] if snapped else run.original(e))[-3:]
        p_out = (run.pos[o["id"]] if snapped else run.original(o))[:3]
        p_out = align_onto(p_in[-1], p_out)
        c0.append(np.linalg.norm(p_out[0] - p_in[-1], axis=1).max())
        jump = (p_out[1] - p_out[0]) - (p_in[2] - p_in[1])
        acc = 0.5 * ((p_in[2] - 2 * p_in[1] + p_in[0]) + (p_out[2] - 2 * p_out[1] + p_out[0]))
        dv.append(np.linalg.norm(jump, axis=1).max())
        disc.append(np.linalg.norm(jump - acc, axis=1).max())
    return np.array(c0), np.array(dv), np.array(disc)


def corpus_velocity_change(run: Run) -> float:
    """Median over corpus frames of the max-over-body-joints |p(t+1) − 2p(t) + p(t−1)|."""
    changes = [np.linalg.norm(np.diff(c.positions[:, run.body], n=2, axis=0), axis=2).max(axis=1)
               for c in run.corpus.clips if c.frames >= 3]
    return float(np.median(np.concatenate(changes)))


# --- 1. outputs ------------------------------------------------------------------------------

def test_outputs(run):
    sk = run.skeleton
    assert run.edges and run.hubs
    files = sorted(p.name for p in (run.path / "clips").iterdir())
    assert files == sorted(f"{e['id']}.bvh" for e in run.edges)
    for e in run.edges:
        m = run.motions[e["id"]]
        assert m.frames == e["end"] - e["start"] + 1
        assert m.fps == pytest.approx(run.fps, rel=1e-6)
        assert m.skeleton.topology() == sk.topology()
        assert [j.channels for j in m.skeleton.joints] == [j.channels for j in sk.joints]
        np.testing.assert_allclose(m.skeleton.offsets, sk.offsets, atol=1e-6)
        assert np.all(np.isfinite(m.values))
    for h in run.graph["hubs"]:
        cp, cv = h["common_pose"], h["common_velocity"]
        assert len(cp["root_position"]) == 3 and len(cp["root_rotation_wxyz"]) == 4
        assert set(cp["local_rotations_wxyz"]) == set(sk.names)
        assert set(cp["local_translations"]) == set(sk.names)
        q = np.array(list(cp["local_rotations_wxyz"].values()))
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        assert len(cv["root_position_per_frame"]) == 3 and len(cv["root_angular_per_frame"]) == 3
        assert set(cv["local_angular_per_frame"]) == set(sk.names)
    snap = run.graph["snap"]
    listed = snap["edges"]  # the clips list (snap["clips"] names the folder)
    assert snap["clips"] == "clips"
    assert {c["id"]: (c["file"], c["frames"]) for c in listed} == \
        {e["id"]: (f"clips/{e['id']}.bvh", e["end"] - e["start"] + 1) for e in run.edges}
    for key in ("c0_max", "c0_ok", "c1_limit", "c1_max_jump", "c1_median_jump", "pairs", "foot_skate_max_after"):
        assert key in snap["checks"], key
    # the --json report
    rep = run.report
    assert rep["clips"] == len(run.edges)
    assert {h["hub"] for h in rep["hubs"]} == set(run.hubs)
    for h in rep["hubs"]:
        assert h["max_joint_move"] >= 0
        assert h["max_joint_move_fraction_of_height"] == pytest.approx(h["max_joint_move"] / run.height, abs=1e-4)
    assert {r["edge"] for r in rep["edges"]} == {e["id"] for e in run.edges}
    for r in rep["edges"]:
        for k in ("foot_skate_original", "foot_skate_before_cleanup", "foot_skate_after_cleanup"):
            assert r[k] >= 0, (k, r)
    assert rep["checks"]["pairs"] == sum(1 for _ in run.pairs())
    # the text report (without --json) on stderr names the checks
    r = cli_ok("snap", run.path)
    for word in ("C0", "C1", "foot skate"):
        assert word in r.stderr, r.stderr


# --- 2. C0 -----------------------------------------------------------------------------------

def test_jobs_write_the_same_clips(synthetic, tmp_path):
    """Edges snapped on one process or on three (forked workers) give the same clip files, report and graph."""
    outs = {}
    for jobs in (1, 3):
        run = tmp_path / f"jobs{jobs}"
        shutil.copytree(synthetic.path, run)
        r = cli_ok("snap", run, "--jobs", jobs, "--json")
        report = json.loads(r.stdout)
        report.pop("seconds")
        graph = json.loads((run / "graph.json").read_text())
        graph["snap"].pop("command")
        outs[jobs] = (report, graph, {f.name: f.read_bytes() for f in sorted((run / "clips").iterdir())})
    assert len(outs[1][2]) > 3 * 8  # more edges than one worker's task: the workers really share them
    assert outs[1] == outs[3]


def test_c0_every_pair(run):
    c0, _, _ = junctions(run)
    limit = C0_FRACTION * run.height
    print(f"\n[{run.name}] C0 over {len(c0)} pairs: max {c0.max():.3g} (limit {limit:.3g})")
    assert len(c0) > 0
    assert c0.max() <= limit, f"C0 max {c0.max()} > {limit} ({int(np.sum(c0 > limit))} pairs over)"


# --- 3. hub frames are the common pose --------------------------------------------------------

def common_pose_positions(run: Run, hub: dict) -> np.ndarray:
    """Body-joint positions of graph.json's common pose (base frame coordinates)."""
    from stmcl.pose import PoseCodec, PoseParts

    sk = run.skeleton
    codec = PoseCodec(sk, run.corpus.motion_root, run.mode)
    cp = hub["common_pose"]
    m = hub["medoid"]
    helper = run.corpus.clips[m["clip"]].motion.values[m["frame"]:m["frame"] + 1]
    parts = PoseParts(np.array([cp["root_position"]]), np.array([cp["root_rotation_wxyz"]]),
                      np.array([[cp["local_rotations_wxyz"][n] for n in sk.names]]),
                      np.array([[cp["local_translations"][n] for n in sk.names]]), helper.copy())
    return fk(sk, codec.encode(parts), run.mode)[0, run.body]


def test_hub_frames_are_the_common_pose(run):
    limit = C0_FRACTION * run.height
    worst_members = worst_json = 0.0
    for hid, hub in run.hubs.items():
        ends = [run.pos[e["id"]][0] for e in run.edges if e["from"] == hid]
        ends += [run.pos[e["id"]][-1] for e in run.edges if e["to"] == hid]
        if not ends:
            continue
        ref = ends[0]
        for p in ends[1:]:
            worst_members = max(worst_members, np.linalg.norm(align_onto(ref, p[None])[0] - ref, axis=1).max())
        # graph.json's common pose: rounded to 1e-6 (positions) / 1e-9 (quaternions) there
        target = common_pose_positions(run, hub)
        for p in ends:
            worst_json = max(worst_json, np.linalg.norm(align_onto(target, p[None])[0] - target, axis=1).max())
    print(f"\n[{run.name}] hub frames vs each other: max {worst_members:.3g}; vs graph.json common_pose: "
          f"max {worst_json:.3g} (limit {limit:.3g})")
    assert worst_members <= limit
    assert worst_json <= limit


# --- 4. C1 -----------------------------------------------------------------------------------

def test_c1(run):
    bound = corpus_velocity_change(run)
    _, dv, disc = junctions(run)
    _, dv0, disc0 = junctions(run, snapped=False)
    over, over_disc = int(np.sum(dv > bound)), int(np.sum(disc > bound))
    msg = (f"[{run.name}] C1 bound (corpus median velocity change) {bound:.3g}; {len(dv)} pairs; "
           f"snapped Δv median {np.median(dv):.3g} max {dv.max():.3g} ({over} pairs over the bound); "
           f"discontinuity median {np.median(disc):.3g} max {disc.max():.3g} ({over_disc} over); "
           f"plain cuts of the original edges: Δv median {np.median(dv0):.3g} max {dv0.max():.3g} "
           f"({int(np.sum(dv0 > bound))} over), discontinuity median {np.median(disc0):.3g} max {disc0.max():.3g}")
    print("\n" + msg)
    # NOTE: the issue asks for Δv ≤ bound at EVERY pair; that is not met (see the counts in msg).
    # What snap achieves now is asserted: it improves on plain cuts of the unsnapped edges ...
    assert np.median(dv) < np.median(dv0), msg
    assert dv.max() < dv0.max(), msg
    assert np.median(disc) < np.median(disc0), msg
    if run.name == "bandai":
        # ... and on the shared corpus the typical pair is within the bound
        assert np.median(dv) <= bound, msg
        assert np.mean(disc <= bound) >= 0.97, msg
    # the command's own report agrees with the recomputation
    checks = run.report["checks"]
    assert checks["c1_max_jump"] == pytest.approx(dv.max(), rel=1e-3, abs=1e-6)
    assert checks["c1_median_jump"] == pytest.approx(np.median(dv), rel=1e-3, abs=1e-6)


def test_c1_discontinuity_every_pair(run):
    """The velocity jump at every cut, as the difference of the one-sided (second-order) velocities
    on either side, is within the corpus median velocity change: graph keeps only hub members whose
    motion agrees (see stmcl.stages.graph.MotionAgreement), and snap gives each edge the common velocity."""
    bound = corpus_velocity_change(run)
    _, _, disc = junctions(run)
    print(f"\n[{run.name}] discontinuity over {len(disc)} pairs: max {disc.max():.3g} (bound {bound:.3g})")
    assert disc.max() <= bound, f"{int(np.sum(disc > bound))} of {len(disc)} pairs over"
    assert run.report["checks"]["c1_ok"] is True


def test_c1_original_clips_fail_the_first_difference_reading(run):
    """Why C1 is judged by the discontinuity: read as a plain first difference (p₁ − p₀) − (pₙ − pₙ₋₁),
    the bound also fails inside the unedited corpus clips — at every frame whose acceleration exceeds
    the median, i.e. about half of them — so that reading cannot tell a smooth cut from a jump."""
    bound = corpus_velocity_change(run)
    acc = np.concatenate([np.linalg.norm(np.diff(c.positions[:, run.body], n=2, axis=0), axis=2).max(axis=1)
                          for c in run.corpus.clips])
    assert 0.4 <= np.mean(acc > bound) <= 0.6


@pytest.mark.xfail(strict=True, reason="the first-difference reading of issue 6's C1 bound (Δv ≤ median at every "
                                       "pair) fails wherever a hub's members accelerate faster than the median: "
                                       "Δv is then the hub's own mean acceleration")
def test_c1_every_pair_strict(run):
    bound = corpus_velocity_change(run)
    _, dv, _ = junctions(run)
    assert dv.max() <= bound


# --- 5. foot skate ---------------------------------------------------------------------------

def test_foot_skate(run):
    rows = run.report["edges"]
    before = np.array([r["foot_skate_before_cleanup"] for r in rows])
    after = np.array([r["foot_skate_after_cleanup"] for r in rows])
    orig = np.array([r["foot_skate_original"] for r in rows])
    limit = 0.5 * (30.0 / run.fps)  # 0.5 cm per frame at 30 fps (both corpora are in cm)
    msg = (f"[{run.name}] foot skate per edge (length/frame): original max {orig.max():.3g} median "
           f"{np.median(orig):.3g}; before cleanup max {before.max():.3g} median {np.median(before):.3g}; after "
           f"cleanup max {after.max():.3g} median {np.median(after):.3g}; after ≤ before on "
           f"{np.mean(after <= before):.0%} of {len(rows)} edges; within {limit} on {np.mean(after <= limit):.0%}")
    print("\n" + msg)
    assert after.sum() < before.sum(), msg
    assert np.median(after) < np.median(orig) + 0.05, msg  # cleanup leaves feet at least as still as captured


def test_foot_skate_recomputed_from_files(run):
    """The report's after-cleanup skate equals the skate of the written files (original plant masks)."""
    from stmcl.contacts import ContactModel, find_legs, planted_joints
    from stmcl.stages.footplants import foot_skate

    sk = run.skeleton
    model = ContactModel.from_description(run.manifest["contacts"], sk.names)
    legs = find_legs(sk, model.feet)
    assert legs, "no legs found"
    rows = {r["edge"]: r for r in run.report["edges"]}
    for e in run.edges:
        raw = run.corpus.clips[e["clip"]].positions[e["start"]:e["end"] + 1]
        planted = planted_joints(raw, legs, model, run.fps)
        m = run.motions[e["id"]]
        after = foot_skate(fk(sk, m.values, run.mode), planted)
        assert after == pytest.approx(rows[e["id"]]["foot_skate_after_cleanup"], abs=2e-4)
        assert foot_skate(raw, planted) == pytest.approx(rows[e["id"]]["foot_skate_original"], abs=2e-4)


def test_foot_skate_every_edge(run):
    """Every edge: planted feet slide at most 0.5 cm per frame at 30 fps (scaled by body height, as
    the command does), and less than before cleanup."""
    rows = run.report["edges"]
    limit = run.report["checks"]["foot_skate_limit"]
    assert limit == pytest.approx(0.5 * run.height / 170.0 * 30.0 / run.fps, abs=1e-4)
    worst = max(rows, key=lambda r: r["foot_skate_after_cleanup"])
    assert worst["foot_skate_after_cleanup"] <= limit, worst
    assert all(r["foot_skate_after_cleanup"] <= r["foot_skate_before_cleanup"] for r in rows)
    assert run.report["checks"]["foot_skate_ok"] is True


# --- 6. units --------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [5, 15, 21, 40, 90])
def test_displacement_weights(n):
    from stmcl.stages.snap import displacement_weights

    fps, window = 30.0, 11
    w = displacement_weights(n, fps, window)
    assert w.shape == (n + 1, 4)
    eye = np.eye(4)
    for frame, row in ((0, 0), (1, 1), (n - 1, 2), (n, 3)):
        np.testing.assert_allclose(w[frame], eye[row], rtol=0, atol=1e-12, err_msg=f"n={n} frame {frame}")
    # frames 0 and n exactly
    assert w[0].tolist() == [1.0, 0.0, 0.0, 0.0] and w[n].tolist() == [0.0, 0.0, 0.0, 1.0]
    # smooth: the map of an offset (δ0 = δ1: weights w0 + w1) and of a slope (δ1 − δ0: weight w1, which
    # scales with the fade length L) have second and third differences of a cubic over L frames; a cut
    # or a kink would give a third difference of the order of the second (or of the map itself)
    length = min(n / 2.0, fps)
    for col, scale in ((w[:, 0] + w[:, 1], 1.0), (w[:, 1], length), (w[:, 2] + w[:, 3], 1.0), (w[:, 2], length)):
        d2 = np.abs(np.diff(col, n=2)).max()
        d3 = np.abs(np.diff(col, n=3)).max()
        assert d2 <= 8.0 * scale / length ** 2, (n, d2)
        assert d3 <= 4.0 * scale / length ** 2, (n, d3)
    if n >= 2 * window:
        # the start's maps are 0 from min(n/2, 1 s) on, the end's before n − that
        L = int(np.ceil(length))
        assert np.all(w[L:, :2] == 0.0), n
        assert np.all(w[:n - L + 1, 2:] == 0.0), n
    else:
        # one cubic: the third difference is constant
        for k in range(4):
            d3 = np.diff(w[:, k], n=3)
            np.testing.assert_allclose(d3, d3[0], atol=1e-9)


def random_parts(rng, frames, joints=6, channels=10):
    from stmcl.pose import PoseParts

    def quats(*shape):
        q = rng.normal(size=shape + (4,))
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    return PoseParts(rng.normal(size=(frames, 3)) * 10, quats(frames), quats(frames, joints),
                     rng.normal(size=(frames, joints, 3)), np.zeros((frames, channels)))


def perturbed(rng, one, scale=0.3):
    from stmcl.pose import quat_exp, quat_mul

    out = one.copy()
    out.root_pos = one.root_pos + rng.normal(size=one.root_pos.shape)
    out.root_rot = quat_mul(quat_exp(rng.normal(size=one.root_rot.shape[:-1] + (3,)) * scale), one.root_rot)
    out.local_rot = quat_mul(quat_exp(rng.normal(size=one.local_rot.shape[:-1] + (3,)) * scale), one.local_rot)
    out.local_pos = one.local_pos + rng.normal(size=one.local_pos.shape) * 0.1
    return out


def same_rotation(a, b, atol):
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert d.max() <= atol, d.max()


@pytest.mark.parametrize("n", [6, 15, 40, 90])
def test_snap_edge_hits_targets(n):
    from stmcl.stages.snap import snap_edge

    rng = np.random.default_rng(n)
    parts = random_parts(rng, n + 1)
    t0, t1 = perturbed(rng, parts.frames(slice(0, 1))), perturbed(rng, parts.frames(slice(1, 2)))
    tn, tn1 = perturbed(rng, parts.frames(slice(n, n + 1))), perturbed(rng, parts.frames(slice(n - 1, n)))
    out = snap_edge(parts, (t0, t1), (tn, tn1), 30.0, 11)
    for frame, target, exact in ((0, t0, True), (1, t1, False), (n - 1, tn1, False), (n, tn, True)):
        if exact:
            assert np.array_equal(out.root_pos[frame], target.root_pos[0])
            assert np.array_equal(out.root_rot[frame], target.root_rot[0])
            assert np.array_equal(out.local_rot[frame], target.local_rot[0])
            assert np.array_equal(out.local_pos[frame], target.local_pos[0])
        else:
            np.testing.assert_allclose(out.root_pos[frame], target.root_pos[0], atol=1e-9)
            np.testing.assert_allclose(out.local_pos[frame], target.local_pos[0], atol=1e-9)
            same_rotation(out.root_rot[frame], target.root_rot[0], 1e-9)
            same_rotation(out.local_rot[frame], target.local_rot[0], 1e-9)
    assert np.all(np.isfinite(out.root_pos)) and np.all(np.isfinite(out.local_rot))
    np.testing.assert_allclose(np.linalg.norm(out.local_rot, axis=-1), 1.0, atol=1e-9)


def test_quat_helpers():
    from stmcl.pose import quat_average, quat_exp, quat_log

    rng = np.random.default_rng(0)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rv = axis * rng.uniform(0, np.pi * 0.999, size=(200, 1))
    rv[0] = 0.0
    np.testing.assert_allclose(quat_log(quat_exp(rv)), rv, atol=1e-9)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    same_rotation(quat_exp(quat_log(q)), q, 1e-9)
    for k in range(20):
        stack = np.stack([q[k], -q[k], q[k], -q[k], -q[k]])
        same_rotation(quat_average(stack), q[k], 1e-12)
    # a symmetric spread about q averages to q
    d = quat_exp(np.array([[0.2, 0, 0], [-0.2, 0, 0]]))
    from stmcl.pose import quat_mul

    same_rotation(quat_average(np.stack([quat_mul(d[0], q[0]), -quat_mul(d[1], q[0])])), q[0], 1e-9)


def mini_clips():
    from stmcl.bvh import read_bvh
    from stmcl.corpus import find_motion_root

    if not MINI_DIR.is_dir():
        pytest.skip("mini corpus absent")
    out = []
    for f in sorted(MINI_DIR.glob("*.bvh")):
        m = read_bvh(f)
        pos = fk(m.skeleton, m.values, "replace")
        out.append((f, m, pos, find_motion_root(m.skeleton, [pos])))
    return out


def body_of(skeleton, root):
    from stmcl.corpus import default_cloud_joints

    return default_cloud_joints(skeleton, root)


def test_codec_round_trip_and_floor_transform():
    from stmcl.pose import PoseCodec, apply_floor_transform
    from stmcl.reference import apply_transform

    rng = np.random.default_rng(1)
    for f, m, pos, root in mini_clips():
        codec = PoseCodec(m.skeleton, root, "replace")
        parts = codec.decode(m.values)
        again = fk(m.skeleton, codec.encode(parts), "replace")
        np.testing.assert_allclose(again, pos, atol=1e-9, err_msg=f.name)
        body = body_of(m.skeleton, root)
        th, x0, z0 = rng.uniform(-np.pi, np.pi), rng.normal() * 100, rng.normal() * 100
        moved = fk(m.skeleton, codec.encode(apply_floor_transform(parts, th, x0, z0)), "replace")[:, body]
        F = pos.shape[0]
        expect = apply_transform(pos[:, body], np.full(F, th), np.full(F, x0), np.full(F, z0))
        np.testing.assert_allclose(moved, expect, atol=1e-8, err_msg=f.name)


def walking_clip():
    for f, m, pos, root in mini_clips():
        if "walk" in f.name:
            return f, m, pos, root
    pytest.skip("no walking clip in the mini corpus")


def test_clean_feet_pins_ankle_and_protects_hub_frames():
    from stmcl.pose import PoseCodec
    from stmcl.contacts import find_legs
    from stmcl.stages.footplants import BLEND_FRAMES, clean_feet

    f, m, pos, root = walking_clip()
    sk = m.skeleton
    names = sk.names
    feet = {"L": [names.index(j) for j in names if j in ("Foot_L", "Toes_L", "LeftFoot", "LeftToe")],
            "R": [names.index(j) for j in names if j in ("Foot_R", "Toes_R", "RightFoot", "RightToe")]}
    legs = find_legs(sk, feet)
    assert set(legs) == {"L", "R"}
    codec = PoseCodec(sk, root, "replace")
    s, n = 20, 40
    parts = codec.decode(m.values[s:s + n + 1])
    before = fk(sk, codec.encode(parts), "replace")
    a, b = 10, 20
    planted = {side: {j: np.zeros(n + 1, bool) for j in [leg.ankle] + ([leg.toe] if leg.toe is not None else [])}
               for side, leg in legs.items()}
    planted["L"][legs["L"].ankle][a:b + 1] = True
    out = clean_feet(codec, parts, legs, planted, protect=(0, n))
    after = fk(sk, codec.encode(out), "replace")
    ankle = legs["L"].ankle
    pin = before[(a + b) // 2, ankle]
    drift = np.linalg.norm(after[a:b + 1, ankle] - pin, axis=1).max()
    moved_before = np.linalg.norm(before[a:b + 1, ankle] - pin, axis=1).max()
    print(f"\nclean_feet: pinned ankle drift {drift:.3g} (it moved {moved_before:.3g} before)")
    assert moved_before > 1.0  # the test means something: the walking ankle did move
    assert drift <= 1e-6
    # protected frames and frames beyond the blend are unchanged bit for bit
    untouched = [0, n] + [t for t in range(n + 1) if t < a - BLEND_FRAMES or t > b + BLEND_FRAMES]
    for t in untouched:
        assert np.array_equal(out.root_pos[t], parts.root_pos[t]), t
        assert np.array_equal(out.root_rot[t], parts.root_rot[t]), t
        assert np.array_equal(out.local_rot[t], parts.local_rot[t]), t
        assert np.array_equal(out.local_pos[t], parts.local_pos[t]), t
    # the other foot is not touched at all
    r = legs["R"]
    np.testing.assert_allclose(after[:, r.ankle] - after[:, r.hip], before[:, r.ankle] - before[:, r.hip], atol=1e-9)


def test_clean_feet_protects_planted_hub_frames():
    """A plant reaching a hub frame: the hub frames stay bit for bit, the run is pinned where the hub has it."""
    from stmcl.pose import PoseCodec
    from stmcl.contacts import find_legs
    from stmcl.stages.footplants import clean_feet

    f, m, pos, root = walking_clip()
    sk = m.skeleton
    names = sk.names
    feet = {"L": [names.index(j) for j in names if j in ("Foot_L", "Toes_L", "LeftFoot", "LeftToe")]}
    legs = find_legs(sk, feet)
    codec = PoseCodec(sk, root, "replace")
    n = 30
    parts = codec.decode(m.values[:n + 1])
    leg = legs["L"]
    planted = {"L": {leg.ankle: np.zeros(n + 1, bool), leg.toe: np.zeros(n + 1, bool)}}
    planted["L"][leg.ankle][:12] = True
    out = clean_feet(codec, parts, legs, planted, protect=(0, n))
    for t in (0, n):
        assert np.array_equal(out.local_rot[t], parts.local_rot[t])
        assert np.array_equal(out.root_pos[t], parts.root_pos[t])
    before = fk(sk, codec.encode(parts), "replace")
    after = fk(sk, codec.encode(out), "replace")
    a = legs["L"].ankle
    # pinned at frame 0's place, once the ease-in from the hub frame is over
    assert np.linalg.norm(after[5:12, a] - before[0, a], axis=1).max() <= 1e-6


def test_contact_anchors():
    from stmcl.stages.footplants import BLEND_FRAMES, contact_anchors

    n = 30
    # one run over the whole edge: glides from frame 0's place to frame n's
    fa, fb, u, weight, edge = contact_anchors(np.ones(n + 1, bool))
    assert np.all(fa == 0) and np.all(fb == n)
    assert u[0] == 0.0 and u[n] == 1.0 and np.all(np.diff(u) >= 0)
    assert np.all(edge == -1)
    assert weight[0] == 0.0 and weight[n] == 0.0  # hub frames stay the common pose
    assert np.all(weight[BLEND_FRAMES + 1:n - BLEND_FRAMES] == 1.0)
    # a run in the middle: pinned at its middle frame, weight 1 over it, easing out around it
    mask = np.zeros(n + 1, bool)
    mask[10:19] = True
    fa, fb, u, weight, edge = contact_anchors(mask)
    assert np.all(fa[10:19] == 14) and np.all(fb[10:19] == 14)
    assert np.all(weight[10:19] == 1.0) and np.all(edge[10:19] == -1)
    left = weight[10 - BLEND_FRAMES:10]
    assert np.all(np.diff(left) > 0) and np.all((left > 0) & (left < 1))
    assert np.all(edge[10 - BLEND_FRAMES:10] == 10) and np.all(edge[19:19 + BLEND_FRAMES] == 18)
    assert np.all(weight[:10 - BLEND_FRAMES] == 0) and np.all(weight[19 + BLEND_FRAMES:] == 0)
    # a run touching only the start: pinned at frame 0
    mask = np.zeros(n + 1, bool)
    mask[:8] = True
    fa, fb, u, weight, edge = contact_anchors(mask)
    assert np.all(fa[:8] == 0) and np.all(fb[:8] == 0)
    # a run landing just after the hub frame: pinned where it lands, not at its middle
    mask = np.zeros(n + 1, bool)
    mask[2:12] = True
    fa, fb, u, weight, edge = contact_anchors(mask)
    assert np.all(fa[2:12] == 2) and np.all(fb[2:12] == 2)
    # ... and one landing just after the start and lasting to the end glides from there to frame n
    mask = np.zeros(n + 1, bool)
    mask[2:] = True
    fa, fb, u, weight, edge = contact_anchors(mask)
    assert np.all(fa[2:] == 2) and np.all(fb[2:] == n) and u[2] == 0.0 and u[n] == 1.0
    # next to a hub frame, a foot not yet down is not pulled towards a contact starting later
    mask = np.zeros(n + 1, bool)
    mask[3:12] = True
    fa, fb, u, weight, edge = contact_anchors(mask)
    assert weight[0] == 0.0 and weight[1] == 0.0 and 0.0 < weight[2] < weight[3] <= 1.0


def test_flickering_contact_is_one_contact():
    from stmcl.contacts import _fill_flicker

    p = np.zeros((20, 3))
    down = np.ones(20, bool)
    down[8:10] = False  # drops out for two frames while the joint stays put
    assert _fill_flicker(down, p, step=0.5).all()
    moved = p.copy()
    moved[10:, 0] = 5.0  # ... but it moved 5 units meanwhile: two contacts
    assert not _fill_flicker(down, moved, step=0.5)[8:10].any()
    longer = np.ones(20, bool)
    longer[6:10] = False  # four frames off: two contacts
    assert not _fill_flicker(longer, p, step=0.5)[6:10].any()


# --- 7. bad input ----------------------------------------------------------------------------

def snapshot(path: Path):
    if not path.exists():
        return None
    return sorted((str(p.relative_to(path)), p.read_bytes()) for p in path.rglob("*") if p.is_file())


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("distances", "*.png"))
    return dst


def assert_user_error(run: Path, *words):
    clips = snapshot(run / "clips")
    graph = (run / "graph.json").read_bytes() if (run / "graph.json").exists() else None
    r = cli("snap", run)
    text = r.output
    assert r.exit_code == 2, f"exit {r.exit_code}: {text[-2000:]} {r.exception!r}"
    assert "Traceback" not in text and "internal error" not in text, text
    assert "error" in text.lower(), text
    for w in words:
        assert w.lower() in text.lower(), text
    assert snapshot(run / "clips") == clips, "RUN/clips changed by a failed snap"
    if graph is not None:
        assert (run / "graph.json").read_bytes() == graph, "graph.json changed by a failed snap"
    assert not any(p.name.startswith(".clips-partial") for p in run.iterdir())
    return text


def test_bad_match_only_run(synthetic, tmp_path):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    (run / "graph.json").unlink()
    shutil.rmtree(run / "clips")
    assert_user_error(run, "stmcl graph")
    assert not (run / "clips").exists()


def test_bad_not_a_run(tmp_path):
    (tmp_path / "nothing").mkdir()
    r = cli("snap", tmp_path / "nothing")
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output


def _edit(graph, how):
    edges, hubs = graph["edges"], {h["id"]: h for h in graph["hubs"]}
    e = edges[0]
    members = {(m["clip"], m["frame"]) for m in hubs[e["from"]]["members"]}
    if how == "start-not-member":
        s = next(s for s in range(e["start"] + 1, e["end"]) if (e["clip"], s) not in members)
        e["start"] = s
        return "not a member"
    if how == "end-not-member":
        e["end"] -= 1
        return "not a member"
    if how == "unknown-hub":
        e["to"] = 987654
        return "987654"
    if how == "frame-out-of-range":
        e["end"] = 10 ** 6
        return "frames"
    if how == "member-out-of-range":
        hubs[e["from"]]["members"].append({"clip": 0, "frame": 10 ** 6})
        return "not in the corpus"
    if how == "clip-out-of-range":
        e["clip"] = 999
        return "clip 999"
    if how == "medoid-not-member":
        h = hubs[e["from"]]
        frames = {m["frame"] for m in h["members"] if m["clip"] == h["medoid"]["clip"]}
        h["medoid"]["frame"] = next(f for f in range(10 ** 4) if f not in frames)
        return "medoid"
    if how == "no-edges":
        graph["edges"] = []
        return "no edges"
    if how == "missing-key":
        del e["start"]
        return "malformed"
    if how == "repeated-id":
        edges[1]["id"] = e["id"]
        return "repeated"
    raise AssertionError(how)


BAD_EDITS = ["start-not-member", "end-not-member", "unknown-hub", "frame-out-of-range", "member-out-of-range",
             "clip-out-of-range", "medoid-not-member", "no-edges", "missing-key", "repeated-id"]


@pytest.mark.parametrize("how", BAD_EDITS)
def test_bad_graph_edits(synthetic, tmp_path, how):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    graph = json.loads((run / "graph.json").read_text())
    word = _edit(graph, how)
    (run / "graph.json").write_text(json.dumps(graph))
    assert_user_error(run, word)


def test_bad_malformed_json(synthetic, tmp_path):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    text = (run / "graph.json").read_text()
    (run / "graph.json").write_text(text[:len(text) // 2])
    assert_user_error(run, "graph.json")


def test_bad_graph_not_an_object(synthetic, tmp_path):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    (run / "graph.json").write_text("[1, 2, 3]")
    assert_user_error(run, "graph.json")


# hand edits that put a value of the wrong type where check_graph expects an int: these reach a
# comparison in stmcl.run.check_graph: they must be refused as bad input (exit 2)
TYPE_EDITS = {
    "member-clip-string": lambda g: g["hubs"][0]["members"][0].__setitem__("clip", str(g["hubs"][0]["members"][0]["clip"])),
    "edge-start-string": lambda g: g["edges"][0].__setitem__("start", str(g["edges"][0]["start"])),
    "edge-end-null": lambda g: g["edges"][0].__setitem__("end", None),
}


@pytest.mark.parametrize("how", sorted(TYPE_EDITS))
def test_bad_graph_wrong_types(synthetic, tmp_path, how):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    graph = json.loads((run / "graph.json").read_text())
    TYPE_EDITS[how](graph)
    (run / "graph.json").write_text(json.dumps(graph))
    assert_user_error(run, "graph.json")


def test_bad_graph_edge_id_path(synthetic, tmp_path):
    run = copy_run(synthetic.path, tmp_path / "RUN")
    graph = json.loads((run / "graph.json").read_text())
    graph["edges"][0]["id"] = "../escape"
    (run / "graph.json").write_text(json.dumps(graph))
    try:
        assert_user_error(run, "graph.json")
    finally:
        assert not (run / "escape.bvh").exists(), "a clip was written outside RUN/clips"


# --- varied motion (bandai-namco + bandai-namco-varied): checks that fail are never silent ----------

def test_varied_cleanup_never_makes_a_clip_worse(varied_snap):
    _, _, report, graph = varied_snap
    rows = report["edges"]
    assert len(rows) == len(graph["edges"]) > 0
    assert all(r["foot_skate_after_cleanup"] <= r["foot_skate_before_cleanup"] for r in rows)
    fallback = [r for r in rows if r["cleanup"] != "applied"]
    assert report["checks"]["edges_cleanup_fallback"] == len(fallback)
    assert all(r["foot_skate_after_cleanup"] == r["foot_skate_before_cleanup"] for r in fallback)
    assert report["checks"]["foot_skate_improved"] is True
    assert max(e["seconds"] for e in graph["edges"]) <= 2.0 + 1e-9


def test_varied_every_cut_is_c1_or_its_edge_is_dropped(varied_snap):
    """Issue 13: C1 within its bound at every cut on bandai-namco + bandai-namco-varied, or the edges whose
    cuts cannot be are dropped from the graph, listed among the pruned (by snap) and said on stderr."""
    run, p, report, graph = varied_snap
    c = report["checks"]
    assert c["c1_ok"] and c["c1_pairs_discontinuity_over_limit"] == 0 and c["c1_max_discontinuity"] <= c["c1_limit"]
    dropped = {d["edge"] for d in report["dropped_edges"]}
    assert (c["edges_dropped_for_c1"] + c["edges_dropped_for_foot_skate"] + c["edges_dropped_off_the_core"]
            == len(dropped))
    # issue 22: the feet of no kept edge skate over the bound (those that did are dropped, with why)
    assert c["foot_skate_ok"] and c["edges_over_skate_limit"] == 0
    assert all(d["reason"].startswith(("C1", "foot skate", "not in the strongly connected core"))
               for d in report["dropped_edges"])
    assert not dropped & {e["id"] for e in graph["edges"]}
    assert graph["summary"]["edges"] == len(graph["edges"]) == report["graph"]["edges"]
    by_snap = [e for e in graph["pruned"]["edges"] if e.get("by") == "snap"]
    assert len(by_snap) == len(dropped) and all(e["reason"] for e in by_snap)
    assert sorted(f.name for f in (run / "clips").iterdir()) == sorted(f"{e['id']}.bvh" for e in graph["edges"])
    if c["edges_dropped_for_c1"]:
        assert f"{c['edges_dropped_for_c1']} edge" in p.stderr and "C1 bound" in p.stderr, p.stderr
    if c["edges_dropped_for_foot_skate"]:
        assert f"dropped {c['edges_dropped_for_foot_skate']} edge" in p.stderr and "skate" in p.stderr, p.stderr
    assert p.returncode == 0, p.stderr


@pytest.fixture(scope="module")
def varied_kept(varied_snap, tmp_path_factory):
    """The same graph snapped with --keep-failing-cuts: nothing dropped, the C1 check as measured."""
    from conftest import run_ok, stmcl

    run = tmp_path_factory.mktemp("kept") / "RUN"
    shutil.copytree(varied_snap[0], run)
    run_ok("graph", run, "--force")  # the graph before snap dropped anything (the clips go with --force)
    p = stmcl("snap", run, "--strict", "--json", "--keep-failing-cuts")
    return run, p, json.loads(p.stdout), json.loads((run / "graph.json").read_text())


def test_varied_failed_checks_are_loud(varied_snap, varied_kept):
    """A failed check (here: cuts over the C1 bound kept with --keep-failing-cuts): one warning line on
    stderr naming its count and worst place, and exit 3 with --strict; all checks passing: exit 0 and no
    warning."""
    _, p, report, _ = varied_kept
    assert report["dropped_edges"] == [] and report["graph"]["edges"] == len(varied_kept[3]["edges"])
    c = report["checks"]
    assert c["ok"] == (c["c0_ok"] and c["c1_ok"] and c["foot_skate_ok"] and c["foot_skate_improved"])
    assert c["c1_ok"] == (varied_snap[2]["checks"]["edges_dropped_for_c1"] == 0)
    if c["ok"]:
        assert p.returncode == 0 and "FAILED" not in p.stderr, p.stderr
        return
    assert p.returncode == 3, p.stderr
    warning = [line for line in p.stderr.splitlines() if "snap checks FAILED" in line]
    assert len(warning) == 1, p.stderr
    if not c["c1_ok"]:
        w = c["c1_worst_cut"]
        assert f"at {c['c1_pairs_discontinuity_over_limit']} of {c['pairs']} cuts" in warning[0]
        assert f"edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}" in warning[0]
    if not c["foot_skate_ok"]:
        assert f"on {c['edges_over_skate_limit']} edges (worst: edge {c['foot_skate_worst_edge']['edge']}" in warning[0]
    print(f"\nvaried corpus: {warning[0]}")


def test_batched_encode_and_fk_give_each_motions_bits_alone():
    """snap encodes and FKs several edges (and both hub ends of one) in one call: each motion's values and
    positions must be the bits it gets alone, Euler unwrapping included (restarting at every motion)."""
    from stmcl.pose import PoseCodec, PoseParts
    from stmcl.skeleton import forward_kinematics

    rng = np.random.default_rng(7)
    for f, m, _, root in mini_clips():
        codec = PoseCodec(m.skeleton, root, "replace")
        values = m.values.copy()
        # every joint below the first turning through 720° over the clip: Euler angles wrap, encode unwraps them
        values[:, 6:] += np.linspace(0.0, 720.0, len(values))[:, None] * rng.choice([-1.0, 1.0], values.shape[1] - 6)
        parts = codec.decode(values)
        pieces = [parts.frames(slice(a, b)) for a, b in ((0, 9), (3, 4), (len(values) // 2 - 5, len(values)), (1, 3))]
        bounds = np.cumsum([0] + [len(p.root_pos) for p in pieces])
        together = codec.encode(PoseParts.stacked(pieces), bounds[:-1])
        pos, rot = forward_kinematics(m.skeleton, together, "replace")
        for p, a, b in zip(pieces, bounds[:-1], bounds[1:]):
            alone = codec.encode(p)
            np.testing.assert_array_equal(together[a:b], alone, err_msg=f.name)
            p_alone, r_alone = forward_kinematics(m.skeleton, alone, "replace")
            np.testing.assert_array_equal(pos[a:b], p_alone, err_msg=f.name)
            np.testing.assert_array_equal(rot[a:b], r_alone, err_msg=f.name)
        apart = codec.encode(pieces[0], np.arange(9))  # frames as poses of their own
        for k in range(9):
            np.testing.assert_array_equal(apart[k:k + 1], codec.encode(pieces[0].frames(slice(k, k + 1))))


def recounted_c1_drops(cuts, limit):
    """The greedy C1 drop as first written: every step recounts the failing cuts (quadratic, the oracle)."""
    failing = [c for c in cuts if c["discontinuity"] > limit]
    dropped = {}
    while failing:
        count, excess = {}, {}
        for c in failing:
            for eid in {c["in_edge"], c["out_edge"]}:
                count[eid] = count.get(eid, 0) + 1
                excess[eid] = excess.get(eid, 0.0) + c["discontinuity"] - limit
        worst = max(count, key=lambda eid: (count[eid], excess[eid], -eid))
        w = max((c for c in failing if worst in (c["in_edge"], c["out_edge"])), key=lambda c: c["discontinuity"])
        dropped[worst] = (w["in_edge"], w["out_edge"], w["hub"], w["discontinuity"])
        failing = [c for c in failing if worst not in (c["in_edge"], c["out_edge"])]
    return dropped


@pytest.mark.parametrize("seed", range(6))
def test_edges_failing_c1_is_the_greedy_recount(seed):
    """The incremental C1 drop (a heap of ranks) drops the same edges in the same order, for the same worst
    cut, as recounting every step; ties in count and excess included (coarse discontinuities)."""
    from stmcl.stages.cuts import edges_failing_c1

    rng = np.random.default_rng(seed)
    for trial in range(40):
        edges, n = int(rng.integers(2, 40)), int(rng.integers(0, 400))
        coarse = trial % 2 == 0
        cuts = [{"hub": int(rng.integers(0, 5)), "in_edge": int(rng.integers(0, edges)),
                 "out_edge": int(rng.integers(0, edges)),
                 "discontinuity": float(rng.choice([0.5, 1.0, 1.5, 2.0]) if coarse else 2 * rng.random())}
                for _ in range(n)]
        expected = recounted_c1_drops(cuts, 1.0)
        got = edges_failing_c1(cuts, 1.0)
        assert list(got) == list(expected)
        for eid, (i, o, hub, disc) in expected.items():
            assert got[eid] == f"C1: cut edge {i} into edge {o} at hub {hub}, {disc:.3g} against {1.0:.3g}"
