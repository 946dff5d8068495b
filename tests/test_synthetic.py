"""The synthetic corpus: deterministic, readable back, and shaped like real locomotion."""

import numpy as np
import pytest

from stmcl.bvh import read_bvh
from stmcl.skeleton import forward_kinematics
from stmcl.synthetic import (FOOT_JOINTS, example_clips, gait_frequency, humanoid_skeleton,
                             make_example_corpus, synthetic_motions)

FPS = 30.0
WALKS = ("walk_straight", "walk_turn_left", "walk_turn_right", "walk_stop")
RUNS = ("run_slow", "run_fast")


@pytest.fixture(scope="module")
def clips():
    return dict(example_clips())


def positions(motion):
    return forward_kinematics(motion.skeleton, motion.values)[0]


def lowest_foot(motion):
    """Per frame, the height of the lowest foot/toe joint of either foot."""
    names = motion.skeleton.names
    return positions(motion)[:, [names.index(n) for n in FOOT_JOINTS], 1].min(axis=1)


def travel_heading(motion, window=30):
    """Heading of travel in degrees, atan2(dx, dz) over one-second windows, unwrapped.

    Same convention as the Hips Yrotation channel: it *increases* turning left, so the
    turn (+ = right, - = left) is minus its change.
    """
    xz = motion.values[:, [0, 2]]
    d = xz[window:] - xz[:-window]
    return np.degrees(np.unwrap(np.arctan2(d[:, 0], d[:, 1])))


def test_skeleton_shape():
    sk = humanoid_skeleton()
    names = sk.names
    for n in ("Hips", "Head", "LeftHand", "RightHand", *FOOT_JOINTS):
        assert n in names
    assert sk.joints[0].channels == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert all(j.channels == ["Zrotation", "Xrotation", "Yrotation"] for j in sk.joints[1:] if not j.end_site)
    assert all(j.parent < i for i, j in enumerate(sk.joints))
    feet = [n for n in names if ("Foot" in n or "Toe" in n) and ("Left" in n or "Right" in n)]
    assert len(feet) == 6
    pose = forward_kinematics(sk, np.zeros((1, sk.channel_count)))[0][0]
    height = pose[names.index("Head_End"), 1] - pose[names.index("LeftToe"), 1]
    assert 165 < height < 185
    assert pose[names.index("LeftHand"), 0] > 50 > -50 > pose[names.index("RightHand"), 0]  # arms out along ±X


def test_example_corpus_deterministic_and_reads_back(tmp_path, clips):
    a = make_example_corpus(tmp_path / "a")
    b = make_example_corpus(tmp_path / "b", seed=0)
    assert [p.split("/")[-1] for p in a] == sorted(f"{n}.bvh" for n in clips)
    for pa, pb in zip(a, b):
        assert open(pa, "rb").read() == open(pb, "rb").read()
    for path in a:
        name = path.split("/")[-1][:-4]
        motion = read_bvh(path)
        assert motion.frames == clips[name].frames
        assert motion.frame_time == pytest.approx(1 / FPS)
        assert motion.skeleton.topology() == clips[name].skeleton.topology()
        np.testing.assert_allclose(motion.values, clips[name].values, rtol=1e-8, atol=1e-6)
    assert make_example_corpus(tmp_path / "a") == a  # overwriting is fine
    other = make_example_corpus(tmp_path / "c", seed=1)
    assert open(other[0], "rb").read() != open(a[0], "rb").read()


def test_corpus_target_must_be_a_directory(tmp_path):
    target = tmp_path / "file.bvh"
    target.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        make_example_corpus(target)


def test_clip_set(clips):
    total = sum(m.frames for m in clips.values())
    assert 1500 <= total <= 2500
    for name, m in clips.items():
        assert 3 * FPS <= m.frames <= 8 * FPS, name
        assert np.all(np.isfinite(m.values))
    starts = {tuple(np.round(m.values[0, [0, 2, 5]], 3)) for m in clips.values()}
    assert len(starts) == len(clips)  # start positions and headings differ


def test_walk_poses_recur_every_gait_period(clips):
    m = clips["walk_straight"]
    local = np.delete(m.values, [0, 1, 2, 5], axis=1)  # drop root position and yaw
    frames = m.frames
    i = np.arange(frames)

    def error(lag):  # max channel difference between frame i and (interpolated) frame i + lag
        j = i[i + lag <= frames - 1]
        t = j + lag
        a = np.floor(t).astype(int)
        b = np.minimum(a + 1, frames - 1)
        w = (t - a)[:, None]
        return np.abs(local[a] * (1 - w) + local[b] * w - local[j])

    lags = np.arange(20.0, 50.0, 0.05)
    errs = [error(lag).max() for lag in lags]
    best = lags[int(np.argmin(errs))]
    speed = np.linalg.norm(m.values[-1, [0, 2]] - m.values[0, [0, 2]]) / 100 / ((frames - 1) / FPS)
    assert 1.1 < speed < 1.35
    assert best == pytest.approx(FPS / gait_frequency(speed), abs=0.5)
    assert error(best).max() < 3.0 and error(best).mean() < 0.3
    assert error(best / 2).max() > 20.0  # half a cycle later the pose really is different


def test_feet_reach_the_floor(clips):
    for name, m in clips.items():
        low = lowest_foot(m)
        assert abs(low.min()) < 5.0, name
        assert low.min() > -0.5, name  # never through the floor
    for name in WALKS + ("stand_idle",):
        assert lowest_foot(clips[name]).max() < 5.0, name  # walking: always a foot on the floor
    for name in RUNS:
        assert lowest_foot(clips[name]).max() > 1.0, name  # running has a flight phase


def test_standing_height(clips):
    m = clips["stand_idle"]
    pos = positions(m)
    names = m.skeleton.names
    head = pos[:, names.index("Head_End"), 1]
    assert 150 < head.min() and head.max() < 190
    assert 85 < pos[:, 0, 1].min() and pos[:, 0, 1].max() < 100
    assert np.ptp(m.values[:, [0, 2]], axis=0).max() < 5  # stays in place
    assert 0.01 < np.ptp(m.values[:, 3:], axis=0).max() < 5  # but is not frozen


def test_turns_have_opposite_signs(clips):
    turn = {n: -(h[-1] - h[0]) for n in ("walk_turn_left", "walk_turn_right")
            for h in [travel_heading(clips[n])]}
    assert turn["walk_turn_left"] < -45
    assert turn["walk_turn_right"] > 45
    straight = travel_heading(clips["walk_straight"])
    assert abs(straight[-1] - straight[0]) < 5
    # the yaw channel follows the travel heading
    for n in ("walk_turn_left", "walk_turn_right"):
        yaw = clips[n].values[:, 5]
        assert -(yaw[-1] - yaw[0]) == pytest.approx(turn[n], abs=15)


def test_speed_changes(clips):
    def speed(m, a, b):
        return np.linalg.norm(m.values[b, [0, 2]] - m.values[a, [0, 2]]) / 100 / ((b - a) / FPS)

    stop = clips["walk_stop"]
    assert speed(stop, 0, 60) > 1.0 and speed(stop, stop.frames - 61, stop.frames - 1) < 0.05
    w2r = clips["walk_to_run"]
    assert speed(w2r, 0, 45) < 1.4 and speed(w2r, w2r.frames - 61, w2r.frames - 1) > 2.8
    assert speed(clips["run_fast"], 0, 120) > speed(clips["run_slow"], 0, 120) > 2.4


def test_synthetic_motions_exact_and_deterministic():
    a = synthetic_motions(5000, seed=3)
    b = synthetic_motions(5000, seed=3)
    assert sum(m.frames for _, m in a) == 5000
    assert [n for n, _ in a] == [n for n, _ in b]
    assert len({n for n, _ in a}) == len(a)
    for (_, ma), (_, mb) in zip(a, b):
        assert np.array_equal(ma.values, mb.values)
        assert ma.frames <= 12 * FPS and np.all(np.isfinite(ma.values))
        assert ma.frame_time == pytest.approx(1 / FPS)
    assert all(4 * FPS - 1 <= m.frames for _, m in a[:-1])
    c = synthetic_motions(5000, seed=4)
    assert not np.array_equal(a[0][1].values, c[0][1].values)
    assert synthetic_motions(0) == []
    assert sum(m.frames for _, m in synthetic_motions(7, fps=60)) == 7
