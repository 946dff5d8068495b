"""The synthetic corpus: deterministic, readable back, and shaped like real locomotion."""

import numpy as np
import pytest

from stmcl.bvh import read_bvh
from stmcl.corpus import load_corpus
from stmcl.contacts import contact_model, contact_states, find_feet
from stmcl.skeleton import forward_kinematics
from stmcl.synthetic import (FOOT_JOINTS, example_clips, gait_frequency, humanoid_skeleton,
                             make_example_corpus, synthetic_motions)

FPS = 30.0
WALKS = ("walk_straight", "walk_turn_left", "walk_turn_right", "walk_stop")
RUNS = ("run_slow", "run_fast")


@pytest.fixture(scope="module")
def clips():
    return dict(example_clips())


@pytest.fixture(scope="module")
def contacts(tmp_path_factory):
    """The example corpus as the match stage sees it: {clip: (positions, per-frame contact states)}, model."""
    folder = tmp_path_factory.mktemp("example")
    make_example_corpus(folder)
    corpus = load_corpus(folder)
    model = contact_model(corpus, find_feet(corpus.skeleton.names))
    states = contact_states(corpus, model)
    out = {c.name: (c.positions, states[a:a + c.frames]) for c, a in zip(corpus.clips, corpus.clip_starts)}
    return out, model, corpus.fps


def runs(mask):
    """Index arrays of the maximal runs of equal values."""
    mask = np.asarray(mask)
    return np.split(np.arange(len(mask)), np.flatnonzero(mask[1:] != mask[:-1]) + 1)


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
    # the knee's quick extension at heel strike (a sharp minimum) costs a few degrees under linear
    # interpolation at fractional lags; on average the pose recurs to a fraction of a degree
    assert error(best).max() < 5.0 and error(best).mean() < 0.15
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


def test_planted_feet_stay_put(contacts):
    """While the match stage says a foot is planted, some joint of it (the one carrying the weight:
    the ankle in the heel rocker and flat foot, the Toe joint while the heel rises) does not move.

    The first and last frame of a contact straddle touch-down and lift-off and are left out.
    walk_stop is left out too: its last tiny shuffling steps (speed < ~0.15 m/s) stay low and
    slower than the speed threshold, so the rule calls the swinging foot planted.
    """
    per_clip, model, fps = contacts
    for name, (pos, states) in per_clip.items():
        step = np.linalg.norm(np.diff(pos[:, :, [0, 2]], axis=0), axis=2) * fps  # cm/s between frames
        for k, side in enumerate("LR"):
            on = np.array([s[k] == side for s in states])
            joints = model.feet[side]
            inner = [r[1:-1] for r in runs(on) if on[r[0]] and len(r) > 3]
            assert inner or name == "stand_idle", (name, side)
            if not inner or name == "walk_stop":
                continue
            pairs = np.concatenate([r[:-1] for r in inner])
            speed = step[pairs][:, joints].min(axis=1)
            assert speed.max() < 5.0, (name, side, speed.max())
            low = pos[np.concatenate(inner)][:, joints, 1].min(axis=1)
            assert low.max() < 3.0, (name, side)  # on the floor (the toes are still dropping after heel strike)
        if name != "stand_idle":
            for k in range(2):
                planted = np.mean([s[k] != "-" for s in states])
                assert 0.2 < planted < 0.85, name  # and feet do leave the floor


def test_stance_feet_barely_slide(clips):
    """Old model: planted feet slid 20-80 cm/s. Now the Toe joint of a flat or rolling foot stays put
    (walk_stop's last shuffling steps aside, see test_planted_feet_stay_put)."""
    for name in ("walk_straight", "walk_turn_left", "walk_turn_right", "walk_to_run") + RUNS:
        m = clips[name]
        names = m.skeleton.names
        pos = positions(m)
        for side in ("Left", "Right"):
            toe = pos[:, names.index(side + "Toe")]
            down = toe[:, 1] < 0.01  # on the floor (flat foot or heel rising)
            both = down[1:] & down[:-1]
            speed = np.linalg.norm(np.diff(toe[:, [0, 2]], axis=0), axis=1)[both] * FPS
            assert both.mean() > 0.15, (name, side)
            assert speed.max() < 3.0, (name, side, speed.max())


def test_contacts_do_not_flicker(contacts):
    per_clip, _, _ = contacts
    for name in ("walk_straight", "walk_turn_left", "walk_turn_right", "run_slow", "run_fast"):
        states = per_clip[name][1]
        inner = runs(states)[1:-1]  # runs cut by the clip ends may be short
        assert min(len(r) for r in inner) >= 3, name  # no single-frame (or two-frame) states
        for k, side in enumerate("LR"):
            on = np.array([s[k] == side for s in states])
            assert min(len(r) for r in runs(on)[1:-1]) >= 5, (name, side)
    walk = per_clip["walk_straight"][1]
    order = [str(walk[r[0]]) for r in runs(walk)]
    assert set(order) <= {"LR", "L-", "-R"}  # walking: never both feet up
    # double support between single supports, the feet alternating
    singles = [s for s in order if s != "LR"]
    assert all(a != b for a, b in zip(singles, singles[1:]))
    run = per_clip["run_fast"][1]
    assert "--" in set(run.tolist()) and "LR" not in set(run.tolist())  # running: flight, no double support
