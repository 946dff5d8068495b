"""A deterministic synthetic motion-capture corpus: a procedural humanoid and a gait model.

Why: tests and benchmarks need BVH data with the structure real locomotion has (poses that
recur, feet on the floor, turns, speed changes) without shipping mocap files.

Model. Every joint angle is a smooth periodic function of a gait phase φ (one cycle = two
steps; the left heel strikes at φ = 0, the right leg runs half a cycle behind) blended by
speed s in m/s: a walk curve set and a run curve set, mixed by a smooth walk→run weight,
each scaled by an amplitude that goes to 0 as s → 0, so standing is the straight neutral
pose plus a tiny breathing/weight-shift idle that fades out once the character moves.
The phase advances at :func:`gait_frequency` (cadence rises with speed), so at a constant
speed the same phase gives the same local pose. The root travels along its heading at s;
the heading turns at a turn rate in degrees per second, **positive = right turn**
(clockwise seen from above). The Hips ``Yrotation`` channel is the heading ψ (plus a small
pelvis twist); the forward direction is (sin ψ, 0, cos ψ), so a right turn *decreases* ψ.
The knees follow fixed curves; each hip angle is solved so the ankle's fore-aft offset from
the hip follows a smoothed triangle wave (constant backward speed in stance, matching the
body's forward speed), and the hip height is set per frame so the lowest foot/toe joint
touches y = 0 (running adds a flight lift). Walking feet still skate ~20-30 cm/s, running
more; nothing here is physically exact.

Units: centimetres, Y up, the character faces +Z at heading 0, its left is +X.
"""

from __future__ import annotations

import os

import numpy as np

from .bvh import Joint, Motion, Skeleton, write_bvh
from .skeleton import axis_matrices, euler_from_matrix, forward_kinematics

ROOT_CHANNELS = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
JOINT_CHANNELS = ["Zrotation", "Xrotation", "Yrotation"]
FOOT_JOINTS = ("LeftFoot", "LeftToe", "LeftToe_End", "RightFoot", "RightToe", "RightToe_End")
TAU = 2.0 * np.pi

_CENTRE = [  # (name, parent, offset in cm); names ending in _End are End Sites
    ("Hips", None, (0, 0, 0)),
    ("Spine", "Hips", (0, 10, 0)),
    ("Chest", "Spine", (0, 15, 0)),
    ("Neck", "Chest", (0, 23, 0)),
    ("Head", "Neck", (0, 10, 0)),
    ("Head_End", "Head", (0, 20, 0)),
]
_ARM = [("Shoulder", "Chest", (2, 17, 0)), ("Arm", "Shoulder", (14, 0, 0)),
        ("ForeArm", "Arm", (28, 0, 0)), ("Hand", "ForeArm", (26, 0, 0)), ("Hand_End", "Hand", (16, 0, 0))]
_LEG = [("UpLeg", "Hips", (9, -5, 0)), ("Leg", "UpLeg", (0, -42, 0)), ("Foot", "Leg", (0, -42, 0)),
        ("Toe", "Foot", (0, -6, 13)), ("Toe_End", "Toe", (0, 0, 6))]
STANDING_HIP_HEIGHT = 5.0 + 42 + 42 + 6  # hip joint to toe joint with straight legs


def _bones():
    """Depth-first bone list: centre line, then both arms under Chest, then both legs."""
    out = list(_CENTRE)
    for part in (_ARM, _LEG):
        for side, sign in (("Left", 1), ("Right", -1)):
            for name, parent, (x, y, z) in part:
                parent = parent if parent in ("Chest", "Hips") else side + parent
                out.append((side + name, parent, (sign * x, y, z)))
    return out


def humanoid_skeleton() -> Skeleton:
    """The procedural humanoid: ~175 cm tall, hips ~95 cm, T-pose at zero rotation."""
    joints: list[Joint] = []
    index: dict[str, int] = {}
    for name, parent, offset in _bones():
        end = name.endswith("_End")
        channels = [] if end else list(ROOT_CHANNELS if parent is None else JOINT_CHANNELS)
        off = np.array(offset, dtype=np.float64)
        if parent is None:
            off[1] = STANDING_HIP_HEIGHT
        index[name] = len(joints)
        joints.append(Joint(name, index[parent] if parent else -1, off, channels, end))
    return Skeleton(joints)


def gait_frequency(speed):
    """Gait cycles (two steps) per second at ``speed`` m/s: ~0.88 walking at 1.2, ~1.35 running at 3.5."""
    s = np.asarray(speed, dtype=np.float64)
    return 0.55 + 0.3 * s - 0.02 * s * s


def _bump(phi, centre, kappa):
    """A smooth periodic bump (von Mises shape) peaking at ``centre`` (fraction of a cycle)."""
    return np.exp(kappa * (np.cos(phi - TAU * centre) - 1.0))


def _keyed(t, keys):
    """Piecewise smoothstep through (time s, value) keys; constant outside them."""
    kt = np.array([k[0] for k in keys], dtype=np.float64)
    kv = np.array([k[1] for k in keys], dtype=np.float64)
    if len(kt) == 1:
        return np.full_like(t, kv[0])
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    u = np.clip((t - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
    return kv[i] + (kv[i + 1] - kv[i]) * u * u * (3 - 2 * u)


def _prefix_integral(rate, dt):
    """Value at each frame of ∫ rate dt starting from 0 at frame 0 (rectangle rule)."""
    return np.concatenate([np.zeros((1,) + rate.shape[1:]), np.cumsum(rate[:-1], axis=0) * dt])


def _sweep_series(stance, harmonics=8, n=1024):
    """Fourier coefficients of the foot's fore-aft travel over one cycle, in units of half a step.

    Planted feet move backwards at constant speed under a body moving forwards, so the
    travel is a triangle wave: linear from +1 to -1 during ``stance`` (fraction of a cycle),
    back to +1 in swing. Keeping a few harmonics (Lanczos-damped) makes it smooth.
    """
    u = np.arange(n) / n
    g = np.where(u < stance, 1 - 2 * u / stance, -np.cos(np.pi * (u - stance) / (1 - stance)))
    k = np.arange(harmonics + 1)
    c = np.fft.rfft(g)[: harmonics + 1] / n * np.where(k == 0, 1.0, 2.0) * np.sinc(k / (harmonics + 1))
    return c


_SWEEP = {"walk": (0.6, _sweep_series(0.6)), "run": (0.36, _sweep_series(0.36))}
_THIGH, _SHIN = 42.0, 42.0


def _sweep(phi, series):
    k = np.arange(len(series))
    return np.real(np.exp(1j * phi[:, None] * k) @ series)


def _leg(phi, speed, freq, walk, wa, ra):
    """Hip flexion, knee flexion, global foot pitch, toe angle (degrees) of one leg.

    ``wa``/``ra`` are the walk and run weights (blend × amplitude); ``walk`` is the
    blend alone. Hip flexion and foot pitch are relative to the vertical/horizontal,
    positive = thigh forward / toes down. The knee follows fixed curves; the hip angle is
    solved so that the ankle's fore-aft offset from the hip follows the stance sweep, which
    keeps planted feet roughly still (a two-bone leg of straight length 84 cm).
    """
    knee = (wa * (4 + 14 * _bump(phi, 0.12, 12) + 55 * _bump(phi, 0.70, 4))
            + ra * (10 + 35 * _bump(phi, 0.12, 10) + 95 * _bump(phi, 0.65, 4)))
    stance = walk * _SWEEP["walk"][0] + (1 - walk) * _SWEEP["run"][0]
    half_step = 100.0 * speed * stance / (2 * np.maximum(freq, 1e-9))  # cm the foot travels either side
    x = half_step * (walk * _sweep(phi, _SWEEP["walk"][1]) + (1 - walk) * _sweep(phi, _SWEEP["run"][1]))
    half_knee = np.radians(knee) / 2
    reach = (_THIGH + _SHIN) * np.cos(half_knee)
    hip = np.degrees(np.arcsin(np.clip(x / reach, -0.95, 0.95)) + half_knee)
    foot = (wa * (-14 * _bump(phi, 0.02, 12) + 28 * _bump(phi, 0.60, 16))
            + ra * (-8 * _bump(phi, 0.0, 10) + 35 * _bump(phi, 0.36, 12)))
    toe = -wa * 25 * _bump(phi, 0.58, 16) - ra * 25 * _bump(phi, 0.34, 14)
    return hip, knee, foot, toe


def _synthesize(skeleton, fps, speed, turn, start, heading0, phase0, amp=1.0):
    """Channel values [F, C] for per-frame speed (m/s) and turn rate (deg/s, + = right).

    Vectorized over frames: the only loops are over joints (inside forward kinematics).
    """
    frames, dt = len(speed), 1.0 / fps
    t = np.arange(frames) * dt
    s = np.maximum(speed, 0.0)
    freq = gait_frequency(s)
    phi = phase0 + TAU * _prefix_integral(freq, dt)
    run = _keyed(s, [(1.8, 0.0), (2.6, 1.0)])  # walk→run blend
    move = amp * np.tanh(s / 0.7) / np.tanh(1.2 / 0.7)  # 0 standing, 1 at 1.2 m/s
    wa = (1 - run) * move
    ra = run * amp * np.clip(s / 3.5, 0.75, 1.2)
    idle = np.exp(-((s / 0.3) ** 2))

    ang = {j.name: np.zeros((frames, 3)) for j in skeleton.joints if j.channels}  # (Z, X, Y)
    roll = (3 * wa + 4 * ra) * np.sin(phi) + idle * 0.8 * np.sin(TAU * 0.11 * t)
    twist = -(5 * wa + 7 * ra) * np.cos(phi)
    pitch = wa * (2 + np.cos(2 * phi)) + ra * (6 + 2 * np.cos(2 * phi))
    lean = 2 * wa + 6 * ra
    for name, k in (("Spine", 0.6), ("Chest", 0.8)):
        ang[name][:, 0] = -k * roll * 0.5
        ang[name][:, 1] = lean
        ang[name][:, 2] = -k * twist
    ang["Chest"][:, 1] += idle * 1.0 * np.sin(TAU * 0.25 * t)  # breathing
    for name in ("Neck", "Head"):
        ang[name][:, 0] = 0.35 * roll
        ang[name][:, 1] = -(pitch + 2 * lean) / 2
        ang[name][:, 2] = 0.2 * twist
    ang["Head"][:, 2] += idle * 3 * np.sin(TAU * 0.07 * t)

    swing = 18 * wa + 30 * ra
    for side, sign, leg_phi in (("Left", 1, phi), ("Right", -1, phi + np.pi)):
        hip, knee, foot, toe = _leg(leg_phi, s, freq, 1 - run, wa, ra)
        ang[side + "UpLeg"][:] = np.stack([-roll, -hip - pitch, -twist], -1)
        ang[side + "Leg"][:, 1] = knee
        ang[side + "Foot"][:, 1] = foot + hip - knee
        ang[side + "Toe"][:, 1] = toe
        # the arm swings forward as the same-side leg goes back; +Y swings the right arm forward
        forward = -swing * np.cos(leg_phi)
        elbow = 8 + 10 * wa + 75 * ra + (6 * wa + 10 * ra) * np.maximum(forward, 0) / np.maximum(swing, 1e-9)
        ang[side + "Arm"][:, 0] = -sign * (82 - 12 * run)
        ang[side + "Arm"][:, 2] = -sign * forward
        ang[side + "ForeArm"][:, 2] = -sign * elbow
        ang[side + "Shoulder"][:, 0] = sign * (2 * wa + 4 * ra) * np.cos(2 * phi)

    heading = heading0 - _prefix_integral(np.asarray(turn, dtype=np.float64), dt)  # + turn = right
    psi = np.radians(heading)
    fwd = np.stack([np.sin(psi), np.zeros(frames), np.cos(psi)], -1)
    left = np.stack([np.cos(psi), np.zeros(frames), -np.sin(psi)], -1)
    sway = (2.5 * wa + 1.0 * ra) * np.sin(phi) + idle * 1.0 * np.sin(TAU * 0.11 * t)
    pos = np.asarray(start, dtype=np.float64) + _prefix_integral(100.0 * s[:, None] * fwd, dt)
    pos += sway[:, None] * left

    yaw = heading + twist
    m = axis_matrices("Y", yaw) @ axis_matrices("X", pitch) @ axis_matrices("Z", roll)
    zxy = euler_from_matrix(m, "ZXY")
    zxy[:, 2] += 360.0 * np.round((yaw - zxy[:, 2]) / 360.0)  # keep the Y channel continuous

    values = np.zeros((frames, skeleton.channel_count))
    for joint, sl in zip(skeleton.joints, skeleton.channel_slices()):
        if joint.parent < 0:
            values[:, sl] = np.concatenate([pos, zxy], axis=1)
        elif joint.channels:
            values[:, sl] = ang[joint.name]
    values[:, 1] = 0.0
    positions, _ = forward_kinematics(skeleton, values)
    feet = [skeleton.names.index(n) for n in FOOT_JOINTS]
    flight = ra * 5 * _bump(2 * phi, 0.9, 20)  # both feet up between running steps
    values[:, 1] = -positions[:, feet, 1].min(axis=1) + flight
    return values


def _motion(skeleton, fps, frames, speed_keys, turn_keys, rng):
    """One clip from speed/turn keys, placed at a random start position, heading and phase."""
    t = np.arange(frames) / fps
    start = (rng.uniform(-300, 300), 0.0, rng.uniform(-300, 300))
    heading0, phase0 = rng.uniform(-180, 180), rng.uniform(0, TAU)
    amp = 1.0 + float(np.clip(rng.normal(0, 0.04), -0.1, 0.1))
    speed = _keyed(t, speed_keys) * (1.0 + rng.uniform(-0.04, 0.04))
    values = _synthesize(skeleton, fps, speed, _keyed(t, turn_keys), start, heading0, phase0, amp)
    return Motion(skeleton, 1.0 / fps, values)


EXAMPLE_FPS = 30.0
# (name, seconds, speed keys (s, m/s), turn keys (s, deg/s, + = right))
EXAMPLE_CLIPS = [
    ("walk_straight", 8, [(0, 1.2)], [(0, 0)]),
    ("walk_turn_left", 7, [(0, 1.1)], [(0, 0), (1, -35), (6, -35), (7, 0)]),
    ("walk_turn_right", 7, [(0, 1.1)], [(0, 0), (1, 35), (6, 35), (7, 0)]),
    ("walk_stop", 8, [(0, 1.2), (3, 1.2), (5, 0)], [(0, 0)]),
    ("run_slow", 5, [(0, 2.7)], [(0, 0)]),
    ("run_fast", 5, [(0, 3.8)], [(0, 0), (2, 0), (4, 10)]),
    ("walk_to_run", 8, [(0, 1.2), (2, 1.2), (5, 3.2)], [(0, 0)]),
    ("stand_idle", 6, [(0, 0.0)], [(0, 0)]),
]


def example_clips(seed: int = 0) -> list[tuple[str, Motion]]:
    """The small fixed example corpus (30 fps, 8 clips, ~1600 frames); same seed, same values."""
    rng = np.random.default_rng(seed)
    skeleton = humanoid_skeleton()
    return [(name, _motion(skeleton, EXAMPLE_FPS, int(sec * EXAMPLE_FPS), speed, turn, rng))
            for name, sec, speed, turn in EXAMPLE_CLIPS]


def make_example_corpus(directory, seed: int = 0) -> list[str]:
    """Write ``<directory>/<name>.bvh`` for every example clip (overwriting); return the paths sorted."""
    directory = os.fspath(directory)
    if os.path.exists(directory) and not os.path.isdir(directory):
        raise ValueError(f"{directory!r} exists and is not a directory; cannot write the example corpus there")
    os.makedirs(directory, exist_ok=True)
    paths = []
    for name, motion in example_clips(seed):
        path = os.path.join(directory, f"{name}.bvh")
        write_bvh(path, motion)
        paths.append(path)
    return sorted(paths)


def synthetic_motions(total_frames: int, seed: int = 0, fps: float = 30) -> list[tuple[str, Motion]]:
    """Random walk/run/stand clips of 4–12 s, exactly ``total_frames`` frames in all (last clip cut).

    For benchmarks: each clip has 2–4 speed keys (standing, walking or running) and turn keys.
    """
    if total_frames < 0:
        raise ValueError(f"total_frames must be >= 0, not {total_frames}")
    rng = np.random.default_rng(seed)
    skeleton = humanoid_skeleton()
    out: list[tuple[str, Motion]] = []
    remaining = int(total_frames)
    while remaining > 0:
        seconds = rng.uniform(4, 12)
        n = int(rng.integers(2, 5))
        times = np.linspace(0.0, seconds, n)  # keys spread out (jittered) so changes take time
        times[1:-1] += rng.uniform(-0.2, 0.2, n - 2) * seconds / (n - 1)
        kinds = rng.choice(3, size=n, p=[0.15, 0.5, 0.35])
        walk, run = rng.uniform(0.6, 1.7, n), rng.uniform(2.2, 4.0, n)
        speeds = np.where(kinds == 0, 0.0, np.where(kinds == 1, walk, run))
        turns = np.where(rng.random(n) < 0.4, 0.0, rng.uniform(-60, 60, n))
        frames = min(int(round(seconds * fps)), remaining)
        motion = _motion(skeleton, fps, frames, list(zip(times, speeds)), list(zip(times, turns)), rng)
        out.append((f"synthetic_{len(out):04d}", motion))
        remaining -= motion.frames
    return out
