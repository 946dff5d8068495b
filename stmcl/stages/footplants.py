"""Foot-plant cleanup: the displacement maps of snapping move planted feet; analytic two-bone leg IK
puts them back where the original clip had them (hub frames stay exactly the common pose), and
foot skate measures what is left.
"""

from __future__ import annotations

import numpy as np

from ..contacts import Leg, plant_intervals
from ..pose import PoseCodec, PoseParts, quat_exp
from ..skeleton import forward_kinematics, matrix_from_quat, quat_from_matrix

BLEND_FRAMES = 3
HUB_EASE_FRAMES = 3  # foot corrections ease in over this many frames from a hub frame


def _min_rotation(u, v):
    """Rotation matrices [..., 3, 3] turning directions u into v by the smallest angle."""
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(s, np.sum(u * v, axis=-1, keepdims=True))
    rv = np.where(s > 1e-12, axis / np.maximum(s, 1e-300) * angle, 0.0)
    return matrix_from_quat(quat_exp(rv))


def contact_anchors(side_planted: np.ndarray, blend: int = BLEND_FRAMES):
    """Per frame: where its foot contact is pinned, as (frame a, frame b, u) — the pin is the
    blend (1 − u)·pos[a] + u·pos[b] — the pin weight, and for eased frames their run's boundary.

    A contact is a run of frames where any joint of the foot is planted. A run reaching a hub frame
    (0 or n, fixed to the hub's common pose) is pinned where that frame has the foot, and one that
    starts (ends) within ``blend`` frames of a hub frame where it lands (lifts), so the correction is
    small next to the hub; a run reaching (towards) both ends glides smoothly from one anchor to the
    other (two common poses need not put the foot in one place); otherwise it is pinned at its
    middle frame. Each foot joint takes the anchor frames clipped to its own run of planted frames
    (see clean_feet). The weight is 1 over the run. Outside a run, over ``blend`` frames on either
    side, the correction the pin made at the run's boundary frame fades out (weight easing to 0;
    ``edge`` names that boundary frame, −1 inside runs), so a foot leaving the floor keeps its own
    swing instead of being dragged back to the pin. Every weight eases to 0 over HUB_EASE_FRAMES
    towards the hub frames, one frame sooner outside runs, so that next to a hub frame a foot not
    yet (or no longer) down is not pulled at all: the cut keeps the common velocity.
    """
    n = len(side_planted) - 1
    first, last = 0, n
    fa = np.full(n + 1, -1)
    fb = np.full(n + 1, -1)
    edge = np.full(n + 1, -1)
    u = np.zeros(n + 1)
    weight = np.zeros(n + 1)
    for a, b in plant_intervals(side_planted):
        t = np.arange(a, b + 1)
        # a contact reaching a hub frame is pinned where that frame has the foot; one starting (ending)
        # within ``blend`` frames of a hub frame where it lands (lifts), so the correction is small
        # next to the hub, where the cut needs the common velocity; one reaching towards both glides
        lo = first if a <= first else (a if a - first <= blend else None)
        hi = last if b >= last else (b if last - b <= blend else None)
        if lo is not None and hi is not None and hi > lo:
            fa[t], fb[t] = lo, hi
            x = np.clip((t - lo) / (hi - lo), 0.0, 1.0)
            u[t] = x * x * (3 - 2 * x)
        else:
            at = lo if lo is not None else (hi if hi is not None else (a + b) // 2)
            fa[t], fb[t] = at, at
        weight[t] = 1.0
        for k in range(1, blend + 1):
            w = 0.5 * (1 + np.cos(np.pi * k / (blend + 1)))
            for tt, src in ((a - k, a), (b + k, b)):
                if 0 <= tt <= n and weight[tt] < w:
                    weight[tt], fa[tt], fb[tt], u[tt], edge[tt] = w, fa[src], fb[src], u[src], src
    # corrections ease out towards the hub frames, which stay the common pose; a foot that is not
    # down yet (or any more) next to a hub frame is not pulled there at all: the edge has the common
    # velocity there
    if last > first:
        dist = np.minimum(np.arange(n + 1) - first, last - np.arange(n + 1)) - (edge >= 0)
        x = np.clip(dist / HUB_EASE_FRAMES, 0.0, 1.0)
        weight *= 0.5 * (1 - np.cos(np.pi * x))
    return fa, fb, u, weight, edge


def _solve_leg(leg: Leg, pos, rot, frames, ankle_goal, toe_goal, toe_pinned):
    """Two-bone IK (hip and knee about the current bend plane), then the ankle turned to the toe goal.

    Returns new global rotations of hip, knee, ankle for the frames; the goal is clamped to reach.
    """
    H, K, A = pos[frames, leg.hip], pos[frames, leg.knee], pos[frames, leg.ankle]
    l1 = np.linalg.norm(K - H, axis=1)
    l2 = np.linalg.norm(A - K, axis=1)
    d_vec = ankle_goal - H
    d = np.clip(np.linalg.norm(d_vec, axis=1), np.abs(l1 - l2) * 1.001 + 1e-9, 0.9999 * (l1 + l2))
    a_dir = d_vec / np.maximum(np.linalg.norm(d_vec, axis=1, keepdims=True), 1e-12)
    x = (l1 ** 2 - l2 ** 2 + d ** 2) / (2 * d)
    h = np.sqrt(np.maximum(l1 ** 2 - x ** 2, 0.0))
    bend = (K - H) - np.sum((K - H) * a_dir, axis=1, keepdims=True) * a_dir
    bend /= np.maximum(np.linalg.norm(bend, axis=1, keepdims=True), 1e-12)
    K_new = H + x[:, None] * a_dir + h[:, None] * bend
    A_new = H + d[:, None] * a_dir
    D1 = _min_rotation(K - H, K_new - H)
    A1 = H + np.einsum("fab,fb->fa", D1, A - H)
    D2 = _min_rotation(A1 - K_new, A_new - K_new)
    R_hip = D1 @ rot[frames, leg.hip]
    R_knee = D2 @ D1 @ rot[frames, leg.knee]
    R_ankle = rot[frames, leg.ankle]  # the foot keeps its global orientation ...
    if leg.toe is not None:  # ... unless its toe is pinned too: then turn it onto the toe goal
        T = pos[frames, leg.toe]
        D3 = _min_rotation(T - A, toe_goal - A_new)
        R_ankle = np.where(toe_pinned[:, None, None], D3 @ R_ankle, R_ankle)
    return R_hip, R_knee, R_ankle


def _run_bounds(mask: np.ndarray):
    """For every frame, the first and last frame of the run of True it lies in (itself when False)."""
    n = len(mask)
    lo, hi = np.arange(n), np.arange(n)
    for a, b in plant_intervals(mask):
        lo[a:b + 1], hi[a:b + 1] = a, b
    return lo, hi


def _plan_leg(leg: Leg, joints: dict, anchor, pos: np.ndarray, free: np.ndarray):
    """Where one leg's ankle and toe go on the frames its anchor pins (and not protected): (frames,
    ankle goal, toe goal, whether the toe is pinned); None when nothing is pinned."""
    fa, fb, u, weight, edge = anchor
    frames = np.nonzero((weight > 0) & free)[0]
    if not len(frames):
        return None
    w = weight[frames, None]
    uu = u[frames, None]
    inside = edge[frames] < 0
    src = np.where(inside, frames, edge[frames])

    def goal(j):
        """Inside a run: the pin (eased near the hub frames). Outside: own position plus the
        boundary's correction, fading. A joint is pinned where it stands at the anchor frames
        clipped to its own run of planted frames (a toe down longer than its heel glides from
        where it first stood to where it last stood)."""
        pin = pinned(j, j)
        return np.where(inside[:, None], pos[frames, j] + w * (pin - pos[frames, j]),
                        pos[frames, j] + w * (pin - pos[src, j]))

    def pinned(j, where):
        """Position of joint ``where`` at joint j's anchor frames (clipped to j's planted run)."""
        lo, hi = _run_bounds(joints[j])
        a = np.clip(fa[frames], lo[src], hi[src])
        b = np.clip(fb[frames], lo[src], hi[src])
        return (1 - uu) * pos[a, where] + uu * pos[b, where]

    A, T = pos[frames, leg.ankle], pos[frames, leg.toe] if leg.toe is not None else pos[frames, leg.ankle]
    ankle_pin = joints[leg.ankle][frames] | ~inside
    toe_pin = (joints[leg.toe][frames] | ~inside) if leg.toe is not None else np.zeros(len(frames), bool)
    toe_goal = goal(leg.toe) if leg.toe is not None else T
    # a toe that is down carries the foot: the ankle goes where the toe's pin puts it — with the
    # foot as it stood at the toe's anchor while the heel is down too (a flat foot stays rigid),
    # with its own orientation once the heel rises; else a planted ankle (heel strike) is pinned
    if leg.toe is not None:
        # 1 while the whole foot is down, easing to 0 over the frames after the heel rises
        flat = joints[leg.toe] & joints[leg.ankle]
        rigid = flat.astype(float)
        for k in range(1, BLEND_FRAMES + 1):
            after = np.zeros_like(flat)
            after[k:] = flat[:-k] & joints[leg.toe][k:]
            rigid = np.maximum(rigid, after * (1 - k / (BLEND_FRAMES + 1)))
        r = (rigid[frames] * inside)[:, None] * w  # eased like the pins, towards the hub frames
        foot = r * (pinned(leg.ankle, leg.toe) - pinned(leg.ankle, leg.ankle)) + (1 - r) * (T - A)
    else:
        foot = T - A
    ankle_goal = np.where(toe_pin[:, None], toe_goal - foot,
                          np.where(ankle_pin[:, None], goal(leg.ankle), A))
    return frames, ankle_goal, toe_goal, toe_pin


def clean_feet(codec: PoseCodec, parts: PoseParts, legs: dict, planted: dict, protect=(0,),
               anchors: dict | None = None, fk: tuple | None = None) -> PoseParts:
    """Planted ankles and toes stay where they were planted (two-bone IK; hips moved if out of reach).

    ``planted`` is {side: {joint: bool[F]}} from the unsnapped clip; protected frames (the hub
    frames) are left exactly as they are. ``anchors`` ({side: (fa, fb, u, weight)}) overrides
    where each side is pinned (default: contact_anchors of its contacts). ``fk``: the positions and rotations of
    ``codec.encode(parts)`` where the caller has them already.
    """
    out = parts.copy()
    sk = codec.skeleton
    n = parts.root_pos.shape[0]
    pos, rot = fk if fk is not None else forward_kinematics(sk, codec.encode(out), codec.mode)
    free = np.ones(n, dtype=bool)
    free[list(protect)] = False
    plans = {}
    for side, leg in legs.items():
        joints = planted[side]
        if anchors is not None:
            if side not in anchors:
                continue
            fa, fb, u, weight, edge = anchors[side]
        else:
            fa, fb, u, weight, edge = contact_anchors(np.any(np.stack(list(joints.values())), axis=0))
        plan = _plan_leg(leg, joints, (fa, fb, u, weight, edge), pos, free)
        if plan is not None:
            plans[side] = plan
    if not plans:
        return out
    # hips first: one shift serving every leg that cannot reach its goal, then each leg's IK
    shift = np.zeros((n, 3))
    for side, (frames, ankle_goal, _, _) in plans.items():
        leg = legs[side]
        H = pos[frames, leg.hip]
        reach = 0.999 * (np.linalg.norm(pos[frames, leg.knee] - H, axis=1)
                         + np.linalg.norm(pos[frames, leg.ankle] - pos[frames, leg.knee], axis=1))
        d_vec = ankle_goal - H
        d = np.linalg.norm(d_vec, axis=1)
        shift[frames] += d_vec * (np.maximum(d - reach, 0.0) / np.maximum(d, 1e-12))[:, None]
    if np.any(shift):
        out.root_pos += shift
        pos, rot = forward_kinematics(sk, codec.encode(out), codec.mode)
    for side, (frames, ankle_goal, toe_goal, toe_pin) in plans.items():
        leg = legs[side]
        R_hip, R_knee, R_ankle = _solve_leg(leg, pos, rot, frames, ankle_goal, toe_goal, toe_pin)
        R_parent = rot[frames, sk.joints[leg.hip].parent]
        out.local_rot[frames, leg.hip] = quat_from_matrix(np.einsum("fba,fbc->fac", R_parent, R_hip))
        out.local_rot[frames, leg.knee] = quat_from_matrix(np.einsum("fba,fbc->fac", R_hip, R_knee))
        out.local_rot[frames, leg.ankle] = quat_from_matrix(np.einsum("fba,fbc->fac", R_knee, R_ankle))
    return out


def plant_shift(placed_positions: np.ndarray, original_positions: np.ndarray, planted_now: dict):
    """Floor shift (x, z) that puts the placed common pose's planted foot joints (its positions [J, 3]) where
    the clip had them.

    The placement of a common pose in an edge is free up to a floor transform (cuts are aligned
    rigidly anyway); sliding it so a planted foot stays put moves the change into the root path,
    where it shows far less than a skating foot.
    """
    joints = [j for side in planted_now.values() for j, down in side.items() if down]
    if not joints:
        return np.zeros(2)
    d = np.mean(original_positions[joints] - placed_positions[joints], axis=0)
    return np.array([d[0], d[2]])


def foot_skate(positions: np.ndarray, planted: dict) -> float:
    """Largest horizontal step (length units per frame) of a joint across two planted frames."""
    worst = 0.0
    for joints in planted.values():
        for j, mask in joints.items():
            both = mask[1:] & mask[:-1]
            if np.any(both):
                step = np.linalg.norm(np.diff(positions[:, j][:, [0, 2]], axis=0), axis=1)
                worst = max(worst, float(step[both].max()))
    return worst
