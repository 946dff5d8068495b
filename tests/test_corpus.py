"""Corpus loading on the real BVH data: FK by hand, floor contact, resampling, skeleton checks, errors."""

from __future__ import annotations

import logging
import math
import shutil

import numpy as np
import pytest

from conftest import BANDAI_DIR, MINI_DIR, corpus_files, requires_corpus
from stmcl.bvh import Joint, Motion, Skeleton, read_bvh
from stmcl.corpus import CorpusError, load_corpus, resample
from stmcl.skeleton import forward_kinematics, quat_from_matrix

BODY = ["Hips", "Spine", "Chest", "Neck", "Head",
        "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
        "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
        "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
        "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"]

# mini/dataset-1_run_normal_001.bvh carries its world trajectory in joint_Root's Zposition (0 -> 200 cm),
# not in Hips as ../shared/corpus/README.md says of every file. Alone, joint_Root is that file's motion
# root (the topmost joint that moves); in a corpus with other clips, Hips is (the topmost joint moving in
# every clip), so joint_Root stays out of the cloud.
ROOT_MOVES = "dataset-1_run_normal_001"


def _file_params(marks_for_root_mover=()):
    files = corpus_files()
    if not files:
        return [pytest.param(None, marks=pytest.mark.skip(reason="real BVH corpus not found"), id="no-corpus")]
    return [pytest.param(f, id=f"{f.parent.name}/{f.stem}",
                         marks=marks_for_root_mover if (f.parent.name == "mini" and f.stem == ROOT_MOVES) else ())
            for f in files]


@pytest.fixture(scope="module")
def bandai_corpus():
    if not BANDAI_DIR.is_dir():
        pytest.skip(f"real BVH corpus not found at {BANDAI_DIR}")
    return load_corpus(BANDAI_DIR)


@pytest.fixture(scope="module")
def mini_corpus():
    if not MINI_DIR.is_dir():
        pytest.skip(f"real BVH corpus not found at {MINI_DIR}")
    return load_corpus(MINI_DIR)


# --------------------------------------------------------------------------------------------
# every file loads


@pytest.mark.parametrize("path", _file_params())
def test_each_file_loads(path):
    corpus = load_corpus(path)
    assert len(corpus.clips) == 1
    clip = corpus.clips[0]
    raw = read_bvh(path)
    assert clip.frames == raw.frames  # 30 fps files at the default 30 fps keep every frame
    assert clip.positions.shape == (raw.frames, 27, 3)
    assert np.all(np.isfinite(clip.positions))
    assert len(corpus.skeleton.joints) == 27 and sum(j.end_site for j in corpus.skeleton.joints) == 5
    assert corpus.skeleton.channel_count == 132
    assert clip.native_fps == pytest.approx(30.0, rel=1e-5)
    assert len(clip.sha256) == 64


@pytest.mark.parametrize("path", _file_params())
def test_each_file_motion_root_is_hips(path):
    corpus = load_corpus(path)
    if path.stem == ROOT_MOVES:
        assert corpus.skeleton.names[corpus.motion_root] == "joint_Root"
        assert corpus.cloud_joint_names == ["joint_Root"] + BODY
    else:
        assert corpus.skeleton.names[corpus.motion_root] == "Hips"
        assert corpus.cloud_joint_names == BODY


def _check_folder(corpus, n_files):
    assert len(corpus.clips) == n_files
    assert corpus.frames == sum(c.frames for c in corpus.clips)
    assert np.all(np.isfinite(corpus.positions))
    assert corpus.clip_starts[-1] == corpus.frames
    assert corpus.cloud_positions().shape == (corpus.frames, len(corpus.cloud_joints), 3)
    # clip order is the sorted file order and locate() inverts clip_starts
    assert [c.name for c in corpus.clips] == sorted(c.name for c in corpus.clips)
    for k, start in enumerate(corpus.clip_starts[:-1]):
        assert corpus.locate(int(start)) == (k, 0)
        assert corpus.locate(int(start) + corpus.clips[k].frames - 1) == (k, corpus.clips[k].frames - 1)


@requires_corpus
def test_bandai_folder_loads(bandai_corpus):
    _check_folder(bandai_corpus, 34)
    assert bandai_corpus.frames == 5970
    assert bandai_corpus.skeleton.names[bandai_corpus.motion_root] == "Hips"
    assert bandai_corpus.cloud_joint_names == BODY
    assert len(bandai_corpus.cloud_joints) == 21


@requires_corpus
def test_mini_folder_loads(mini_corpus):
    _check_folder(mini_corpus, 4)
    assert mini_corpus.frames == 24 + 37 + 70 + 105


@requires_corpus
def test_mini_folder_motion_root_is_hips(mini_corpus):
    assert mini_corpus.skeleton.names[mini_corpus.motion_root] == "Hips"
    assert mini_corpus.cloud_joint_names == BODY


@requires_corpus
def test_mini_without_root_mover_has_hips_root(tmp_path):
    for f in corpus_files("mini"):
        if f.stem != ROOT_MOVES:
            shutil.copy(f, tmp_path / f.name)
    corpus = load_corpus(tmp_path)
    assert len(corpus.clips) == 3
    assert corpus.skeleton.names[corpus.motion_root] == "Hips"
    assert corpus.cloud_joint_names == BODY


# --------------------------------------------------------------------------------------------
# forward kinematics by hand


def _rx(deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _ry(deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _rz(deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _translate(x, y, z):
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


@requires_corpus
@pytest.mark.parametrize("name, frame", [("dataset-2_run_normal_002.bvh", 37),
                                         ("dataset-1_run_normal_001.bvh", 11),
                                         ("dataset-2_walk-turn-left_normal_002.bvh", 90)])
def test_forward_kinematics_by_hand(name, frame):
    path = MINI_DIR / name
    motion = read_bvh(path)
    # the frame line straight from the text: 22 joints x 6 channels in file order, End Sites have none
    lines = path.read_text().splitlines()
    motion_at = lines.index("MOTION")
    fields = [float(x) for x in lines[motion_at + 3 + frame].split()]
    assert len(fields) == 132
    names = [j.name for j in motion.skeleton.joints if not j.end_site]
    chan = {n: fields[6 * k: 6 * k + 6] for k, n in enumerate(names)}  # Xp Yp Zp Zr Xr Yr

    def local(n):
        xp, yp, zp, zr, xr, yr = chan[n]
        # position channels replace OFFSET; rotation R = Rz . Rx . Ry (ZXY, degrees)
        return _translate(xp, yp, zp) @ _rz(zr) @ _rx(xr) @ _ry(yr)

    m_root = local("joint_Root")
    m_hips = m_root @ local("Hips")
    m_upper = m_hips @ local("UpperLeg_L")
    m_lower = m_upper @ local("LowerLeg_L")
    m_foot = m_lower @ local("Foot_L")

    pos, rot = forward_kinematics(motion.skeleton, motion.values)
    sk = motion.skeleton.names
    for joint, m in [("Hips", m_hips), ("UpperLeg_L", m_upper), ("LowerLeg_L", m_lower), ("Foot_L", m_foot)]:
        np.testing.assert_allclose(pos[frame, sk.index(joint)], m[:3, 3], rtol=0, atol=1e-9, err_msg=joint)
        np.testing.assert_allclose(rot[frame, sk.index(joint)], m[:3, :3], rtol=0, atol=1e-12, err_msg=joint)
    # End Site: its OFFSET in the parent's frame (no channels)
    end = sk.index("Toes_L_End")
    m_toes = m_foot @ local("Toes_L")
    expect = (m_toes @ np.r_[motion.skeleton.joints[end].offset, 1.0])[:3]
    np.testing.assert_allclose(pos[frame, end], expect, rtol=0, atol=1e-9)


@requires_corpus
def test_position_channels_add_doubles_bones():
    motion = read_bvh(MINI_DIR / "dataset-2_run_normal_002.bvh")
    head = motion.skeleton.names.index("Head")
    replace, _ = forward_kinematics(motion.skeleton, motion.values, "replace")
    add, _ = forward_kinematics(motion.skeleton, motion.values, "add")
    assert np.all(np.isfinite(add))
    assert 120 < np.median(replace[:, head, 1]) < 190
    assert np.median(add[:, head, 1]) > 250  # "about 2.8 m"
    assert np.all(add[:, head, 1] - replace[:, head, 1] > 80)
    corpus = load_corpus(MINI_DIR / "dataset-2_run_normal_002.bvh", position_channels="add")
    assert corpus.position_channels == "add"
    np.testing.assert_array_equal(corpus.clips[0].positions, add)
    with pytest.raises(ValueError):
        forward_kinematics(motion.skeleton, motion.values, "sum")


@requires_corpus
def test_walk_feet_near_floor():
    corpus = load_corpus(BANDAI_DIR / "dataset-2_walk_normal_001.bvh")
    names = corpus.skeleton.names
    pos = corpus.clips[0].positions
    toes = pos[:, [names.index("Toes_L"), names.index("Toes_R")], 1]
    floor = toes.min()
    assert toes.min(axis=0).max() < 10.0  # both feet come within 10 cm of the floor
    assert floor > -5.0
    head = pos[:, names.index("Head"), 1] - floor
    # The Head joint is at the base of the skull (Head_End OFFSET is 0): Hips (~93 cm) plus the upright
    # spine chain Spine+Chest+Neck+Head OFFSETs (~47 cm) is ~140 cm, so a walking clip measures 131-137 cm.
    assert 125.0 < head.min() and head.max() < 190.0
    hips = pos[:, names.index("Hips"), 1] - floor
    assert 75.0 < hips.min() and hips.max() < 110.0
    # a walk moves about 10 m horizontally
    root = pos[:, names.index("Hips")]
    assert np.linalg.norm(root[-1, [0, 2]] - root[0, [0, 2]]) > 800


# --------------------------------------------------------------------------------------------
# resampling


@requires_corpus
def test_resample_30_to_15_takes_every_second_frame():
    path = MINI_DIR / "dataset-2_walk-turn-left_normal_002.bvh"
    raw = read_bvh(path)
    corpus = load_corpus(path, fps=15)
    clip = corpus.clips[0]
    assert corpus.fps == 15
    assert clip.frames == math.ceil(raw.frames / 2)
    np.testing.assert_array_equal(clip.motion.values, raw.values[::2])
    full, _ = forward_kinematics(raw.skeleton, raw.values)
    np.testing.assert_allclose(clip.positions, full[::2], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(clip.positions, forward_kinematics(raw.skeleton, raw.values[::2])[0])


@requires_corpus
def test_resample_integer_ratio_three():
    raw = read_bvh(MINI_DIR / "dataset-2_run_normal_002.bvh")
    np.testing.assert_array_equal(resample(raw, 10.0).values, raw.values[::3])


def _rotation_channels(skeleton):
    cols = []
    for joint, sl in zip(skeleton.joints, skeleton.channel_slices()):
        cols += [c for ch, c in zip(joint.channels, range(sl.start, sl.stop)) if ch.endswith("rotation")]
    return np.array(cols)


def _angle_between(r0, r1):
    """Rotation angle (degrees) of r0^T r1, elementwise over [..., 3, 3]."""
    rel = np.swapaxes(r0, -1, -2) @ r1
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    return np.degrees(np.arccos(cos))


@requires_corpus
def test_resample_30_to_24_no_euler_wrap_artefacts():
    path = BANDAI_DIR / "dataset-1_kick_normal_001.bvh"
    raw = read_bvh(path)
    rot = _rotation_channels(raw.skeleton)
    jumps = np.abs(np.diff(raw.values[:, rot], axis=0))
    assert jumps.max() > 180, "expected a +-180 degree wrap in this clip"
    wrap_frames = np.unique(np.nonzero(jumps > 180)[0])

    corpus = load_corpus(path, fps=24)
    clip = corpus.clips[0]
    ratio = raw.fps / 24.0
    assert clip.frames == int(np.floor((raw.frames - 1) / ratio + 1e-9)) + 1
    src = np.arange(clip.frames) * ratio
    i0 = np.minimum(np.floor(src).astype(int), raw.frames - 1)
    i1 = np.minimum(i0 + 1, raw.frames - 1)
    # some resampled frames interpolate across a wrap
    assert np.isin(i0, wrap_frames).sum() >= 5

    p_src, r_src = forward_kinematics(raw.skeleton, raw.values)
    p_new, r_new = forward_kinematics(raw.skeleton, clip.motion.values)
    np.testing.assert_array_equal(p_new, clip.positions)

    # positions inside the box of the two neighbouring source frames, expanded by a small tolerance
    # (slerped rotations move distal joints on arcs, not chords)
    lo = np.minimum(p_src[i0], p_src[i1])
    hi = np.maximum(p_src[i0], p_src[i1])
    chord = np.linalg.norm(p_src[i1] - p_src[i0], axis=-1)
    outside = np.linalg.norm(np.maximum(lo - p_new, 0) + np.maximum(p_new - hi, 0), axis=-1)
    tol = 0.5 + 0.1 * chord  # cm
    worst = np.unravel_index(np.argmax(outside - tol), outside.shape)
    assert np.all(outside <= tol), (f"resampled frame {worst[0]}, joint {raw.skeleton.names[worst[1]]}: "
                                    f"{outside[worst]:.2f} cm outside the neighbours' box")

    # no jump larger than the source's largest frame-to-frame jump x 1.5
    src_jump = np.linalg.norm(np.diff(p_src, axis=0), axis=-1).max()
    new_jump = np.linalg.norm(np.diff(p_new, axis=0), axis=-1).max()
    assert new_jump <= 1.5 * src_jump

    # global rotations lie between the neighbours: neither is farther than their own distance (+1 degree)
    between = _angle_between(r_src[i0], r_src[i1])
    assert np.all(_angle_between(r_src[i0], r_new) <= between + 1.0)
    assert np.all(_angle_between(r_src[i1], r_new) <= between + 1.0)

    # frames that land on source frames reproduce them; Frame Time 0.0333333 makes the ratio 1.2500013,
    # so those frames sit at u < 4e-4 past the source frame (a fast kick moves < 0.05 cm in that time)
    on = np.abs(src - np.round(src)) < 1e-3
    assert on.sum() >= clip.frames // 4 - 1
    np.testing.assert_allclose(p_new[on], p_src[np.round(src[on]).astype(int)], rtol=0, atol=0.05)


def _one_joint(channels, rows, fps=30.0):
    sk = Skeleton([Joint("A", -1, np.zeros(3), list(channels)),
                   Joint("A_End", 0, np.array([10.0, 0.0, 0.0]), [], True)])
    return Motion(sk, 1.0 / fps, np.array(rows, dtype=np.float64))


def test_resample_wrap_single_channel():
    m = _one_joint(["Zrotation"], [[179.0], [-179.0]])
    r = resample(m, 60.0)  # u = 0.5 between the two frames
    assert r.frames == 3
    mid = r.values[1, 0]
    assert abs(abs(mid) - 180.0) < 1e-9, mid
    assert abs(r.values[0, 0] - 179.0) < 1e-9


def test_resample_wrap_three_channels():
    m = _one_joint(["Zrotation", "Xrotation", "Yrotation"], [[179.0, 10.0, 20.0], [-179.0, 10.0, 20.0]])
    r = resample(m, 60.0)
    assert r.frames == 3
    z, x, y = r.values[1]
    assert abs(abs(z) - 180.0) < 1e-9, r.values[1]
    assert x == pytest.approx(10.0, abs=1e-9) and y == pytest.approx(20.0, abs=1e-9)
    # the End Site (10 cm along x) swings 1 degree (0.17 cm), not 179 degrees through 0 (~20 cm)
    pos, _ = forward_kinematics(m.skeleton, r.values)
    src, _ = forward_kinematics(m.skeleton, m.values)
    assert np.linalg.norm(pos[1, 1] - src[0, 1]) < 0.5
    assert np.linalg.norm(pos[1, 1] - src[1, 1]) < 0.5


def test_resample_position_channels_linear():
    m = _one_joint(["Xposition", "Zrotation", "Xrotation", "Yrotation"], [[0.0, 0, 0, 0], [30.0, 0, 0, 0]])
    r = resample(m, 90.0)
    assert r.frames == 4
    np.testing.assert_allclose(r.values[:, 0], [0, 10, 20, 30], atol=1e-3)
    q = quat_from_matrix(forward_kinematics(m.skeleton, r.values)[1][:, 0])
    np.testing.assert_allclose(q, [[1, 0, 0, 0]] * 4, atol=1e-12)


# --------------------------------------------------------------------------------------------
# options and errors


@requires_corpus
@pytest.mark.parametrize("fps", ["native", "NATIVE ", None])
def test_fps_native_keeps_frames(fps):
    path = MINI_DIR / "dataset-1_run_normal_001.bvh"
    raw = read_bvh(path)
    corpus = load_corpus(path, fps=fps)
    assert corpus.fps == pytest.approx(raw.fps, rel=1e-12)
    np.testing.assert_array_equal(corpus.clips[0].motion.values, raw.values)
    assert corpus.clips[0].frames == 24


@pytest.mark.parametrize("fps", [0, -30, "fast", float("nan"), float("inf")])
def test_bad_fps(fps):
    with pytest.raises(CorpusError):
        load_corpus(MINI_DIR if MINI_DIR.is_dir() else ".", fps=fps)


def _renamed_copy(tmp_path):
    src = MINI_DIR / "dataset-2_run_normal_002.bvh"
    good = tmp_path / "a_good.bvh"
    bad = tmp_path / "b_renamed.bvh"
    shutil.copy(src, good)
    text = src.read_text()
    assert text.count("JOINT LowerLeg_L") == 1
    bad.write_text(text.replace("JOINT LowerLeg_L", "JOINT Knee_L"))
    return good, bad


@requires_corpus
def test_mismatched_skeleton_raises(tmp_path):
    good, bad = _renamed_copy(tmp_path)
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path)
    msg = str(info.value)
    assert str(bad) in msg and "Knee_L" in msg and "LowerLeg_L" in msg
    assert str(good) in msg  # the file it was compared with


@requires_corpus
def test_mismatched_skeleton_skipped_with_warning(tmp_path, caplog):
    good, bad = _renamed_copy(tmp_path)
    with caplog.at_level(logging.WARNING, logger="stmcl.corpus"):
        corpus = load_corpus(tmp_path, skip_mismatched=True)
    assert [c.name for c in corpus.clips] == ["a_good"]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(bad) in r.getMessage() and "Knee_L" in r.getMessage() for r in warnings), caplog.text


@requires_corpus
def test_skip_mismatched_keeps_the_skeleton_most_files_share(tmp_path, caplog):
    """One odd file first must not make the good ones 'mismatched' (issue 16): the most common skeleton wins."""
    good, bad = _renamed_copy(tmp_path)
    odd = tmp_path / "0_odd.bvh"  # sorts first
    bad.rename(odd)
    shutil.copy(good, tmp_path / "c_good.bvh")
    with caplog.at_level(logging.WARNING, logger="stmcl.corpus"):
        corpus = load_corpus(tmp_path, skip_mismatched=True)
    assert [c.name for c in corpus.clips] == ["a_good", "c_good"]
    assert any(str(odd) in r.getMessage() for r in caplog.records if r.levelno == logging.WARNING), caplog.text


@requires_corpus
def test_extra_joint_is_a_mismatch(tmp_path):
    src = MINI_DIR / "dataset-2_run_normal_002.bvh"
    shutil.copy(src, tmp_path / "a.bvh")
    m = read_bvh(src)
    # drop the last End Site: 26 joints instead of 27
    text = src.read_text()
    lines = text.splitlines()
    at = max(n for n, line in enumerate(lines) if line.strip() == "End Site")
    lines = lines[:at] + lines[at + 4:]
    (tmp_path / "b.bvh").write_text("\n".join(lines) + "\n")
    assert len(read_bvh(tmp_path / "b.bvh").skeleton.joints) == len(m.skeleton.joints) - 1
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path)
    assert str(tmp_path / "b.bvh") in str(info.value) and "Toes_R_End" in str(info.value)


def test_empty_folder(tmp_path):
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path)
    assert str(tmp_path) in str(info.value)
    (tmp_path / "notes.txt").write_text("not a clip")
    with pytest.raises(CorpusError):
        load_corpus(tmp_path)


def test_missing_source(tmp_path):
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path / "nope")
    assert "nope" in str(info.value)
    with pytest.raises(CorpusError):
        load_corpus([])


@requires_corpus
def test_unknown_joint_name():
    with pytest.raises(CorpusError) as info:
        load_corpus(MINI_DIR / "dataset-2_run_normal_002.bvh", joints=["Hips", "Tail"])
    assert "'Tail'" in str(info.value)


@requires_corpus
def test_explicit_joints():
    corpus = load_corpus(MINI_DIR / "dataset-2_run_normal_002.bvh", joints=["Head", "Hips", "Toes_L"])
    assert corpus.cloud_joint_names == ["Head", "Hips", "Toes_L"]
    assert corpus.cloud_positions().shape == (70, 3, 3)


@requires_corpus
def test_duplicate_clip_names(tmp_path):
    src = MINI_DIR / "dataset-2_run_normal_002.bvh"
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    shutil.copy(src, tmp_path / "x" / src.name)
    shutil.copy(src, tmp_path / "y" / src.name)
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path)
    assert src.stem in str(info.value)


@requires_corpus
def test_global_quaternions_match_rotation_matrices():
    from stmcl.bvh import read_bvh
    from stmcl.skeleton import forward_kinematics, global_quaternions, matrix_from_quat

    motion = read_bvh(corpus_files("mini")[0])
    q = global_quaternions(motion.skeleton, motion.values)
    assert q.shape == (motion.frames, len(motion.skeleton.joints), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert np.all(q[..., 0] >= 0)  # w ≥ 0: one hemisphere
    np.testing.assert_allclose(matrix_from_quat(q), forward_kinematics(motion.skeleton, motion.values)[1], atol=1e-12)


@requires_corpus
def test_z_up_metre_copies_load_as_the_originals(tmp_path, caplog):
    """Issue 25 item 2: copies of real clips turned Z-up and written in metres load, with --up z --units m, as
    the same bodies (every joint within 1e-3 cm: the BVH text's rounding); read as Y-up they are warned about."""
    from stmcl.axes import Z_UP_TO_Y_UP, turned
    from stmcl.bvh import write_bvh

    originals = sorted(MINI_DIR.glob("*.bvh"))[:2]
    for path in originals:
        write_bvh(tmp_path / path.name, turned(read_bvh(path), Z_UP_TO_Y_UP.T, 0.01))
    plain = load_corpus(originals)
    with caplog.at_level(logging.WARNING, logger="stmcl.corpus"):
        load_corpus(tmp_path)
    assert "look Z-up" in caplog.text and "--up z" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="stmcl.corpus"):
        copies = load_corpus(tmp_path, up="z", scale=100.0)
    assert "look" not in caplog.text
    assert (copies.up, copies.scale, copies.motion_root) == ("z", 100.0, plain.motion_root)
    for a, b in zip(plain.clips, copies.clips):
        np.testing.assert_allclose(b.positions, a.positions, atol=1e-3)


@requires_corpus
def test_z_up_metre_copies_match_as_the_originals(tmp_path):
    """The same matches, to the frame, from the originals and from Z-up metre copies matched with --up z --units m;
    the manifest records the conversion, and graph (which reloads the clips through it) builds the same hubs."""
    import json

    from conftest import run_ok
    from stmcl.axes import Z_UP_TO_Y_UP, turned
    from stmcl.bvh import write_bvh

    copies = tmp_path / "copies"
    copies.mkdir()
    for path in sorted(MINI_DIR.glob("*.bvh")):
        write_bvh(copies / path.name, turned(read_bvh(path), Z_UP_TO_Y_UP.T, 0.01))
    runs = {}
    for name, source, extra in (("plain", MINI_DIR, ()), ("copies", copies, ("--up", "z", "--units", "m"))):
        runs[name] = tmp_path / name
        run_ok("-q", "match", source, "-t", "40", "-o", runs[name], "--images", "none", "--matches-format", "both",
               *extra)
        run_ok("-q", "graph", runs[name], "--min-members", "2")
    rows = {n: (r / "matches.csv").read_text().splitlines() for n, r in runs.items()}
    frames = {n: [line.split(",")[:4] for line in v] for n, v in rows.items()}
    assert len(frames["plain"]) > 100 and frames["plain"] == frames["copies"]
    manifest = json.loads((runs["copies"] / "manifest.json").read_text())
    assert (manifest["up"], manifest["scale"]) == ("z", 100.0)
    hubs = {n: [[(m["clip"], m["frame"]) for m in h["members"]] for h in json.loads((r / "graph.json").read_text())["hubs"]]
            for n, r in runs.items()}
    assert hubs["plain"] and hubs["plain"] == hubs["copies"]


def test_units_and_scale_are_one_or_the_other():
    from stmcl.axes import AxesError, check_up, length_scale

    assert (length_scale(None, None), length_scale("m", None), length_scale("in", None), length_scale(None, 0.5)) == \
        (1.0, 100.0, 2.54, 0.5)
    for units, scale, needle in (("m", 2.0, "not both"), ("furlong", None, "--units must be one of"),
                                 (None, 0.0, "--scale must be"), (None, float("nan"), "--scale must be")):
        with pytest.raises(AxesError, match=needle):
            length_scale(units, scale)
    with pytest.raises(AxesError, match="--up must be one of y, z"):
        check_up("x")
