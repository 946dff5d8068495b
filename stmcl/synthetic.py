"""A deterministic synthetic motion-capture corpus: a procedural humanoid and a gait model.

Why: tests and benchmarks need BVH data with the structure real locomotion has (poses that
recur, feet on the floor, turns, speed changes) without shipping mocap files.

Model. A gait phase φ (one cycle = two steps; the left heel strikes at φ = 0, the right leg
runs half a cycle behind) advances at :func:`gait_frequency` (cadence rises with speed s in
m/s). The root travels along its heading at s; the heading turns at a turn rate in degrees
per second, **positive = right turn** (clockwise seen from above). The Hips ``Yrotation``
channel is the heading ψ (plus a small pelvis twist); the forward direction is
(sin ψ, 0, cos ψ), so a right turn *decreases* ψ. Upper body and pelvis sway/roll/twist are
smooth periodic functions of φ, blended walk→run by speed and scaled by an amplitude that
goes to 0 as s → 0, so standing is a neutral pose plus a tiny breathing/weight-shift idle.

Legs are planned, not keyed: each foot is down for a stance fraction of its cycle (0.6
walking, 0.25-0.4 running, so running has a flight phase) and gets one foothold per cycle,
beside the root path where the body will be at mid-stance, turned with the heading (plus a
little toe-out). In stance the foot strikes toes-up, rolls down about the ankle, lies flat,
then the heel rises about the Toe joint (toe segment flat on the floor) until toe-off, so
the joint carrying the weight does not move at all; in swing the foot travels (smoothstep
plus a lift bump) from the toe-off Toe joint to the next heel-strike ankle, its pitch
continuing the roll. The pelvis height follows the gait (walking: high at mid-stance, low in
double support; running: low at mid-stance, high in flight) under a smooth lower envelope
of what the legs reach; hips and knees come from two-bone IK to the planned ankle, the foot
joint from the planned foot orientation. At a constant gait the same phase gives the same
local pose; steps are planned ``PAD_SECONDS`` beyond both clip ends, so clip edges are not
special. Nothing here is physically exact.

Units: centimetres, Y up, the character faces +Z at heading 0, its left is +X.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from .bvh import Joint, Motion, Skeleton, write_bvh
from .errors import StmclError
from .run import atomic_write_text
from .skeleton import axis_matrices, euler_from_matrix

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


_THIGH, _SHIN = 42.0, 42.0
_REACH = 83.85  # the longest hip-to-ankle distance the pelvis height allows (knee bent ≥ ~5°)
_TOE = np.array([0.0, -6.0, 13.0])  # Toe joint from the ankle in the foot's frame (the leg's last offset)
_HIP = (9.0, -5.0)  # UpLeg offset from the Hips: sideways, down
_UP = np.array([0.0, 1.0, 0.0])


def _smooth(x):
    """Smoothstep on [0, 1], clamped: 0 → 0 and 1 → 1 with zero slope at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _lerp(a, b, w):
    return a + (b - a) * w


def _interp_rows(f, table):
    """Rows of ``table`` [N, ...] linearly interpolated at fractional indices ``f`` (clamped)."""
    f = np.clip(f, 0, len(table) - 1)
    i = np.minimum(np.floor(f).astype(int), len(table) - 2) if len(table) > 1 else np.zeros(len(f), int)
    w = (f - i).reshape((-1,) + (1,) * (table.ndim - 1))
    j = np.minimum(i + 1, len(table) - 1)
    return table[i] * (1 - w) + table[j] * w


def _yaw_pitch(yaw, pitch):
    """Global foot rotations Ry(yaw) · Rx(pitch) [F, 3, 3] (degrees; + pitch = toes down)."""
    return axis_matrices("Y", yaw) @ axis_matrices("X", pitch)


def _footholds(cycles, frame_of, stance, mid, ground, psi, lateral, toe_out, sign):
    """Planned footholds of one leg: first cycle index, floor points [K, 3] under the flat ankle, yaws [K].

    ``cycles`` is the leg's gait-cycle count per padded frame (increasing; heel strike at integers).
    Cycle k's foot is placed at the mid-stance frame (a fraction ``mid`` of the stance) beside the
    root path, ``lateral`` cm to the leg's side of it, turned out by ``toe_out`` degrees.
    """
    k0 = int(np.floor(cycles[0]))
    ks = np.arange(k0, int(np.floor(cycles[-1])) + 2, dtype=np.float64)
    at_strike = np.interp(ks, cycles, frame_of)
    f = np.interp(ks + _interp_rows(at_strike, mid) * _interp_rows(at_strike, stance), cycles, frame_of)
    p = _interp_rows(f, psi)
    left = np.stack([np.cos(p), np.zeros_like(p), -np.sin(p)], -1)
    points = _interp_rows(f, ground) + (sign * _interp_rows(f, lateral))[:, None] * left
    return k0, points, np.degrees(p) + sign * _interp_rows(f, toe_out)


def _foot_track(cycles, k0, points, yaws, stance, g):
    """Ankle positions [F, 3], global foot rotations [F, 3, 3] and toe angles [F] of one leg.

    Stance (leg phase u < ``stance``): heel strike with the toes up, rolling down about the
    ankle (which stays put) to a flat foot, then the heel rises about the Toe joint (which stays
    put, the toe segment flat on the floor) until toe-off. Swing: the foot's reference point
    moves from the Toe joint (toe-off) to the ankle (next heel strike), smoothstep on the floor
    plane plus a lift bump, the pitch a Hermite curve continuing the stance roll.
    ``g`` holds the per-frame gait parameters (see :func:`_gait`).
    """
    k = np.floor(cycles)
    u = cycles - k
    idx = (k - k0).astype(int)
    beta = stance
    on = u < beta
    hs, to, v1, v2, lift = g["heel"], g["toe_off"], g["rocker"], g["heel_off"], g["lift"]

    # stance
    v = np.clip(u / beta, 0.0, 1.0)
    rise = np.clip((v - v2) / (1 - v2), 0.0, 1.0)
    heel_up = to * rise * rise * (2 - rise)  # slope 0 at heel-off, to / (1 - v2) per stance at toe-off
    p_st = np.where(v < v1, -hs * (1 - _smooth(v / v1)), heel_up)
    ref_st = (v > 0.5 * (v1 + v2)).astype(np.float64)  # 0: ankle pivot, 1: Toe joint pivot
    toe_st = -heel_up
    # swing
    w = np.clip((u - beta) / (1 - beta), 0.0, 1.0)
    s = _smooth(w)  # the foot's progress from foothold to foothold
    m0 = to / (1 - v2) * (1 - beta) / beta  # d pitch / d w at toe-off, continuing the heel rise
    w2, w3 = w * w, w * w * w
    p_sw = (2 * w3 - 3 * w2 + 1) * to + (w3 - 2 * w2 + w) * m0 - (3 * w2 - 2 * w3) * hs
    toe_sw = -p_sw * (1 - _smooth(w / 0.7))

    pitch = np.where(on, p_st, p_sw)
    y0, y1 = yaws[idx], yaws[np.minimum(idx + 1, len(yaws) - 1)]
    yaw = np.where(on, y0, y0 + (y1 - y0) * s)
    rot = _yaw_pitch(yaw, pitch)
    flat0 = points[idx] + 6.0 * _UP
    toe0 = flat0 + (axis_matrices("Y", y0) @ _TOE)
    flat1 = points[np.minimum(idx + 1, len(points) - 1)] + 6.0 * _UP
    ref = np.where(on, ref_st, 1 - s)
    anchor_st = np.where(ref_st[:, None] > 0, toe0, flat0)
    b = g["lift_shape"]  # the lift bump w² (1 - w)^b, scaled to peak 1 at w = 2 / (2 + b): early for b > 2
    peak = 2 / (2 + b)
    bump = w2 * (1 - w) ** b / (peak * peak * (1 - peak) ** b)
    anchor_sw = toe0 + (flat1 - toe0) * s[:, None] + (lift * bump)[:, None] * _UP
    anchor = np.where(on[:, None], anchor_st, anchor_sw)
    ankle = anchor - ref[:, None] * (rot @ _TOE)
    free = np.where(on, 0.0, 16 * w2 * (1 - w) ** 2)  # 0 on the floor (and flat there), 1 mid-swing
    return ankle, rot, np.where(on, toe_st, toe_sw), free, yaw


def _two_bone(hip, ankle, pole):
    """Thigh rotations [F, 3, 3] and knee flexion (degrees) putting the ankle at ``ankle`` (or
    as near as the leg reaches), the knee bending towards ``pole`` (a horizontal direction)."""
    d_vec = ankle - hip
    d = np.linalg.norm(d_vec, axis=-1)
    e = d_vec / np.maximum(d, 1e-9)[:, None]
    # beyond _REACH (only swinging feet get there) the reach saturates smoothly below the leg's length
    room = _THIGH + _SHIN - 0.05 - _REACH
    d = np.where(d > _REACH, _REACH + room * np.tanh((d - _REACH) / room), np.maximum(d, 1.0))
    cos_knee = (_THIGH ** 2 + _SHIN ** 2 - d * d) / (2 * _THIGH * _SHIN)
    knee = np.pi - np.arccos(np.clip(cos_knee, -1.0, 1.0))
    alpha = np.arccos(np.clip((_THIGH ** 2 + d * d - _SHIN ** 2) / (2 * _THIGH * d), -1.0, 1.0))
    q = pole - np.sum(pole * e, -1, keepdims=True) * e
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    thigh = ca * e + sa * q  # hip → knee
    z = -sa * e + ca * q  # the knee's forward axis
    y = -thigh
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1), np.degrees(knee)


def _stance_fraction(speed, freq, run):
    """Fraction of a gait cycle each foot is down: 0.6 walking, 0.3-0.4 running (so a flight
    phase), shorter at high speed so the body travels at most ~0.9 m (walk) / 0.8 m (run) over a planted foot."""
    reach = _lerp(0.9, 0.7, run) * freq / np.maximum(speed, 1e-6)
    return np.clip(reach, 0.25, _lerp(0.6, 0.4, run))


def _gait(wa, ra, run):
    """Per-frame foot-roll parameters: heel-strike and toe-off pitch (degrees), where in the stance
    the heel rocker ends and the heel rises (fractions), swing lift (cm), foothold lateral offset
    (cm), toe-out (degrees), and where in the stance the flat ankle is under the root path."""
    return {"heel": 12 * wa + 6 * ra, "toe_off": 50 * wa + 38 * ra,
            "lift_shape": _lerp(2.0, 3.0, run),
            "rocker": _lerp(0.16, 0.14, run), "heel_off": _lerp(0.5, 0.42, run),
            "lift": 8 * wa + 22 * ra, "lateral": 9 - 2 * np.minimum(wa, 1) - 4 * np.minimum(ra, 1) * run,
            "toe_out": _lerp(6.0, 3.0, run), "mid": _lerp(0.38, 0.35, run)}


def _erode_blur(x, r):
    """A smooth lower envelope of ``x``: a min filter of radius ``r`` frames, then a Hann blur of
    the same radius, so the result never exceeds ``x`` (edges are padded with the end values)."""
    if r < 1 or len(x) < 2:
        return x.copy()
    padded = np.concatenate([np.full(r, x[0]), x, np.full(r, x[-1])])
    low = np.lib.stride_tricks.sliding_window_view(padded, 2 * r + 1).min(axis=1)
    kernel = np.hanning(2 * r + 3)[1:-1]
    padded = np.concatenate([np.full(r, low[0]), low, np.full(r, low[-1])])
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


def _body_angles(skeleton, n, t, phi, wa, ra, run, idle) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Euler angles (Z, X, Y) per joint with channels: spine, neck and head roll, lean and twist with the
    gait; arms swing against the legs; idle breathing and glances while standing. Legs are filled later.
    Also the torso's roll, twist and pitch (degrees), which the pelvis shares."""
    ang = {j.name: np.zeros((n, 3)) for j in skeleton.joints if j.channels}  # (Z, X, Y)
    roll = (3 * wa + 4 * ra) * np.sin(phi) + idle * 0.5 * np.sin(TAU * 0.11 * t)
    twist = -(6 * wa + 8 * ra) * np.cos(phi)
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
        # the arm swings forward as the same-side leg goes back; +Y swings the right arm forward
        forward = -swing * np.cos(leg_phi)
        elbow = 8 + 10 * wa + 75 * ra + (6 * wa + 10 * ra) * np.maximum(forward, 0) / np.maximum(swing, 1e-9)
        ang[side + "Arm"][:, 0] = -sign * (82 - 12 * run)
        ang[side + "Arm"][:, 2] = -sign * forward
        ang[side + "ForeArm"][:, 2] = -sign * elbow
        ang[side + "Shoulder"][:, 0] = sign * (2 * wa + 4 * ra) * np.cos(2 * phi)

    return ang, roll, twist, pitch


def _pelvis_height(legs: dict, pos, phi, beta, wa, ra, run, big: int, r: int):
    """The pelvis height per frame."""
    # pelvis height: under what both legs reach (``cap``); walking, highest at mid-stance (knee ~15°)
    # and lowest at the double support (the deepest nearby cap); running, lowest at mid-stance
    # (knee ~40°) and highest in flight
    caps = []
    for ankle, _, _, hip_off, free, _ in legs.values():
        reach = _REACH ** 2 - np.sum((ankle - pos - hip_off)[:, [0, 2]] ** 2, axis=1)
        # a swinging foot need not reach its planned track exactly (the leg stretches towards it)
        caps.append(ankle[:, 1] - hip_off[:, 1] + np.sqrt(np.maximum(reach, 1.0)) + 40.0 * free)
    cap = np.minimum(*caps)
    tip = _erode_blur(cap, big)
    bob = np.cos(2 * phi - TAU * beta)  # 1 at mid-stance (β/2) of either foot
    straight = 6.0 - _HIP[1] + _THIGH + _SHIN  # root height over a flat foot with a straight leg
    top = straight - 84.0 * (1 - np.cos(np.radians(7.5 * np.minimum(wa, 1.2))))
    walk = np.minimum(tip, top) + (top - np.minimum(tip, top)) * (1 + bob) / 2
    bottom = straight - 84.0 * (1 - np.cos(np.radians(20.0 * np.minimum(ra, 1.2))))
    air = np.clip(tip + 1.0, bottom, bottom + 6.0)
    wanted = _lerp(walk, bottom + (air - bottom) * (1 - bob) / 2, run)
    cap = _erode_blur(cap, r)
    low = np.minimum(wanted, cap)
    tau = 0.7
    return low - tau * np.log(np.exp(-(wanted - low) / tau) + np.exp(-(cap - low) / tau))



def _channel_values(skeleton, root_pos, root_zxy, ang: dict) -> np.ndarray:
    """The BVH channel values [F, C]: the root's position and rotation, every other joint's angles."""
    values = np.zeros((len(root_pos), skeleton.channel_count))
    for joint, sl in zip(skeleton.joints, skeleton.channel_slices()):
        if joint.parent < 0:
            values[:, sl] = np.concatenate([root_pos, root_zxy], axis=1)
        elif joint.channels:
            values[:, sl] = ang[joint.name]
    return values


def _synthesize(skeleton, fps, speed, turn, start, heading0, phase0, amp=1.0, pad=0):
    """Channel values [F, C] for per-frame speed (m/s) and turn rate (deg/s, + = right).

    ``speed`` and ``turn`` cover ``pad`` extra frames before and after the clip (footholds of
    steps that began before the clip or end after it are planned there); frame ``pad`` gets
    ``start``, ``heading0`` and ``phase0``. Vectorized over frames.
    """
    total, dt = len(speed), 1.0 / fps
    frames = total - 2 * pad
    r = max(1, int(round(0.04 * fps)))  # pelvis-height smoothing radii
    big = max(1, int(round(0.45 * fps)))
    margin = min(pad, 2 * big)
    ext = slice(pad - margin, pad + frames + margin)  # the clip plus a margin for the smoothing
    n = frames + 2 * margin
    s_all = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    freq_all = gait_frequency(s_all)
    cyc = _prefix_integral(freq_all, dt)
    cyc = cyc - cyc[pad] + phase0 / TAU  # left-leg gait cycles; heel strikes at integers
    turned = _prefix_integral(np.asarray(turn, dtype=np.float64), dt)
    heading_all = heading0 - (turned - turned[pad])  # + turn = right
    psi_all = np.radians(heading_all)
    fwd_all = np.stack([np.sin(psi_all), np.zeros(total), np.cos(psi_all)], -1)
    travel = _prefix_integral(100.0 * s_all[:, None] * fwd_all, dt)
    path_all = np.asarray(start, dtype=np.float64) + travel - travel[pad]
    path_all[:, 1] = 0.0
    run_all = _keyed(s_all, [(1.8, 0.0), (2.6, 1.0)])  # walk→run blend
    move_all = amp * np.tanh(s_all / 0.7) / np.tanh(1.2 / 0.7)  # 0 standing, 1 at 1.2 m/s
    wa_all = (1 - run_all) * move_all
    ra_all = run_all * amp * np.clip(s_all / 3.5, 0.75, 1.2)
    beta_all = _stance_fraction(s_all, freq_all, run_all)
    g_all = _gait(wa_all, ra_all, run_all)

    t = (np.arange(n) - margin) * dt
    s, run, wa, ra = s_all[ext], run_all[ext], wa_all[ext], ra_all[ext]
    phi = TAU * cyc[ext]
    beta = beta_all[ext]
    g = {key: val[ext] for key, val in g_all.items()}
    idle = np.exp(-((s / 0.3) ** 2))

    ang, roll, twist, pitch = _body_angles(skeleton, n, t, phi, wa, ra, run, idle)

    # the pelvis: root path plus a sideways sway over the stance foot, yaw = heading + twist
    psi = psi_all[ext]
    left = np.stack([np.cos(psi), np.zeros(n), -np.sin(psi)], -1)
    sway = (2.5 * wa + 1.0 * ra) * np.sin(phi) + idle * 1.0 * np.sin(TAU * 0.11 * t)
    pos = path_all[ext] + sway[:, None] * left
    yaw = heading_all[ext] + twist
    root_rot = axis_matrices("Y", yaw) @ axis_matrices("X", pitch) @ axis_matrices("Z", roll)

    # the feet: footholds planned along the root path, then each leg's ankle track
    frame_of = np.arange(total, dtype=np.float64)
    legs = {}
    for side, sign, offset in (("Left", 1, 0.0), ("Right", -1, 0.5)):
        leg_cyc = cyc + offset
        k0, points, yaws = _footholds(leg_cyc, frame_of, beta_all, g_all["mid"], path_all, psi_all,
                                      g_all["lateral"], g_all["toe_out"], sign)
        ankle, foot_rot, toe, free, foot_yaw = _foot_track(leg_cyc[ext], k0, points, yaws, beta, g)
        hip_off = root_rot @ np.array([sign * _HIP[0], _HIP[1], 0.0])
        legs[side] = (ankle, foot_rot, toe, hip_off, free, np.radians(foot_yaw))

    pos[:, 1] = _pelvis_height(legs, pos, phi, beta, wa, ra, run, big, r)

    for side, (ankle, foot_rot, toe, hip_off, _, foot_yaw) in legs.items():
        knee_dir = np.stack([np.sin(foot_yaw), np.zeros(n), np.cos(foot_yaw)], -1)  # knee over the toes
        thigh, knee = _two_bone(pos + hip_off, ankle, knee_dir)
        ang[side + "UpLeg"][:] = euler_from_matrix(np.swapaxes(root_rot, 1, 2) @ thigh, "ZXY")
        ang[side + "Leg"][:, 1] = knee
        shin = thigh @ axis_matrices("X", knee)
        ang[side + "Foot"][:] = euler_from_matrix(np.swapaxes(shin, 1, 2) @ foot_rot, "ZXY")
        ang[side + "Toe"][:, 1] = toe

    zxy = euler_from_matrix(root_rot, "ZXY")
    zxy[:, 2] += 360.0 * np.round((yaw - zxy[:, 2]) / 360.0)  # keep the Y channel continuous

    return _channel_values(skeleton, pos, zxy, ang)[margin:margin + frames]


PAD_SECONDS = 2.0  # > one gait cycle at the slowest cadence (0.55 Hz), for footholds planned off the clip


def _motion(skeleton, fps, frames, speed_keys, turn_keys, rng):
    """One clip from speed/turn keys, placed at a random start position, heading and phase."""
    pad = int(np.ceil(PAD_SECONDS * fps))
    t = (np.arange(frames + 2 * pad) - pad) / fps
    start = (rng.uniform(-300, 300), 0.0, rng.uniform(-300, 300))
    heading0, phase0 = rng.uniform(-180, 180), rng.uniform(0, TAU)
    amp = 1.0 + float(np.clip(rng.normal(0, 0.04), -0.1, 0.1))
    speed = _keyed(t, speed_keys) * (1.0 + rng.uniform(-0.04, 0.04))
    values = _synthesize(skeleton, fps, speed, _keyed(t, turn_keys), start, heading0, phase0, amp, pad)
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
        raise StmclError(f"{directory!r} exists and is not a directory; cannot write the example corpus there")
    os.makedirs(directory, exist_ok=True)
    paths = []
    for name, motion in example_clips(seed):
        path = os.path.join(directory, f"{name}.bvh")
        write_bvh(path, motion)
        paths.append(path)
    return sorted(paths)


# Sample inputs of `stmcl synth --path` and `--commands` on the example graph, written beside the clips
# (`stmcl match DIR` reads only the .bvh files of a folder). Lengths in cm, as the clips.
EXAMPLE_PATH: dict[str, Any] = {"forward": 800.0, "aside": 200.0,
                                "points": 33}  # a lane change: 2 m to +X over 8 m along +Z
EXAMPLE_STEERING = [(0, 0, 120), (3, 60, None), (6, -30, None), (9, 30, 150)]  # time s, heading °, speed cm/s


def example_path() -> np.ndarray:
    """x,z points of a gentle S-curve from the origin along +Z (the way `stmcl synth` starts): x rises from
    0 to ``aside`` as (1 − cos(π z / forward)) / 2, flat at both ends."""
    z = np.linspace(0.0, EXAMPLE_PATH["forward"], EXAMPLE_PATH["points"])
    return np.column_stack([EXAMPLE_PATH["aside"] * (1.0 - np.cos(np.pi * z / EXAMPLE_PATH["forward"])) / 2.0, z])


def write_example_inputs(directory) -> dict[str, str]:
    """``<directory>/path.csv`` (x,z rows) and ``steer.csv`` (time,heading,speed rows; an empty cell keeps
    the previous value), as `stmcl synth --path` and `--commands` read them; their paths."""
    directory = os.fspath(directory)
    path, steer = os.path.join(directory, "path.csv"), os.path.join(directory, "steer.csv")
    rows = "".join(f"{x:.1f},{z:.1f}\n" for x, z in example_path())
    atomic_write_text(path, "# stmcl synth RUN --path path.csv: a floor path in cm (the clips' units), from the "
                            "origin along +Z\nx,z\n" + rows)
    atomic_write_text(steer, "# stmcl synth RUN --commands steer.csv: time in s, heading in degrees (0 = +Z, 90 = +X), "
                             "speed in cm/s; an empty cell keeps the previous value\ntime,heading,speed\n"
                      + "".join(",".join("" if v is None else f"{v:g}" for v in row) + "\n" for row in EXAMPLE_STEERING))
    return {"path": path, "commands": steer}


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
