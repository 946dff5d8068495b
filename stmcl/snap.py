"""Snapping: common poses, C0/C1 displacement maps, foot-plant cleanup (the seed's transitions).

Per hub: the base frame is the medoid; T_k carries member k onto the base (the reference's
closed-form θ, x0, z0); the common pose F_S averages the members brought into the base frame
(motion-root position, joint offsets, orientations as sign-aligned quaternions), and the common
velocity averages their per-frame velocities the same way. Each member is replaced by
T_k⁻¹ × F_S, and its neighbour frame by T_k⁻¹ × (F_S advanced by the common velocity), so any
in-edge continues into any out-edge with matching value and first difference.

Each edge clip gets a displacement map per part (motion-root position, every joint's rotation as
a rotation vector, local translations): a cubic Hermite fade from each end with value and slope
fixed by those two frames, spread over min(1 s, half the edge); edges shorter than two windows
get one cubic through all four end conditions. Foot plants, broken by the maps, are then
enforced by analytic two-bone leg IK (hub frames stay exactly the common pose).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

from . import floor
from .errors import RunError
from .contacts import ContactModel, Leg, find_legs, plant_intervals, planted_joints
from .pose import (PoseCodec, PoseParts, apply_floor_transform, quat_average, quat_conj,
                   quat_exp, quat_log, quat_mul)
from .skeleton import forward_kinematics, matrix_from_quat, quat_from_matrix

log = logging.getLogger(__name__)
FADE_SECONDS = 1.0
BLEND_FRAMES = 3
HUB_EASE_FRAMES = 3  # foot corrections ease in over this many frames from a hub frame


class SnapError(RunError):
    """A run that cannot be snapped (no graph, a graph.json inconsistent with its run)."""


# --- per-frame parts and their velocities -------------------------------------------------

def _central_velocity(parts: PoseParts, t: int) -> dict:
    """Per-frame velocity at frame t (central difference; one-sided at clip ends)."""
    n = parts.root_pos.shape[0]
    a, b = max(t - 1, 0), min(t + 1, n - 1)
    span = max(b - a, 1)
    return {
        "root_pos": (parts.root_pos[b] - parts.root_pos[a]) / span,
        "root_rot": quat_log(quat_mul(parts.root_rot[b], quat_conj(parts.root_rot[a]))) / span,
        "local_rot": quat_log(quat_mul(parts.local_rot[b], quat_conj(parts.local_rot[a]))) / span,
        "local_pos": (parts.local_pos[b] - parts.local_pos[a]) / span,
    }


def advance(parts: PoseParts, velocity: dict, steps: float) -> PoseParts:
    """One frame moved by ``steps`` frames of velocity (rotations: exp(ω·steps) · q)."""
    out = parts.copy()
    out.root_pos = parts.root_pos + steps * velocity["root_pos"]
    out.root_rot = quat_mul(quat_exp(steps * velocity["root_rot"]), parts.root_rot)
    out.local_rot = quat_mul(quat_exp(steps * velocity["local_rot"]), parts.local_rot)
    out.local_pos = parts.local_pos + steps * velocity["local_pos"]
    return out


def _neighbour(parts: PoseParts, t: int, step: int) -> PoseParts:
    """Frame t + step of a clip; past a clip end, extrapolated with the one-sided velocity at t."""
    n = parts.root_pos.shape[0]
    if 0 <= t + step < n:
        return parts.frames(slice(t + step, t + step + 1))
    one = parts.frames(slice(t, t + 1))
    if n < 2:
        return one
    return advance(one, _central_velocity(parts, t), step)


def _average(frames: list[PoseParts]) -> PoseParts:
    return PoseParts(np.mean([p.root_pos for p in frames], axis=0),
                     quat_average(np.stack([p.root_rot for p in frames])),
                     quat_average(np.stack([p.local_rot for p in frames])),
                     np.mean([p.local_pos for p in frames], axis=0),
                     frames[0].helper_values)


@dataclass
class CommonPose:
    """A hub's common pose with its common previous and next frames, in the base frame's coordinates.

    prev/next average the members' own neighbour frames (brought into the base frame), so the
    junction of any in-edge and out-edge has the members' mean velocity (next − prev)/2 and their
    mean acceleration — not an extrapolation's, which bends more than real motion does.
    """

    parts: PoseParts  # one frame each
    prev: PoseParts
    next: PoseParts

    @property
    def velocity(self) -> dict:
        return {"root_pos": (self.next.root_pos[0] - self.prev.root_pos[0]) / 2,
                "root_rot": quat_log(quat_mul(self.next.root_rot[0], quat_conj(self.prev.root_rot[0]))) / 2,
                "local_rot": quat_log(quat_mul(self.next.local_rot[0], quat_conj(self.prev.local_rot[0]))) / 2}

    def placed(self, transform) -> tuple[PoseParts, PoseParts, PoseParts]:
        """T × (prev, F_S, next) for transform = (θ, x0, z0)."""
        return tuple(apply_floor_transform(p, *transform) for p in (self.prev, self.parts, self.next))

    def to_json(self, names) -> dict:
        p = self.parts
        return {"root_position": p.root_pos[0].round(6).tolist(), "root_rotation_wxyz": p.root_rot[0].round(9).tolist(),
                "local_rotations_wxyz": {n: q.round(9).tolist() for n, q in zip(names, p.local_rot[0])},
                "local_translations": {n: t.round(6).tolist() for n, t in zip(names, p.local_pos[0])}}

    def velocity_json(self, names) -> dict:
        v = self.velocity
        return {"root_position_per_frame": v["root_pos"].round(6).tolist(),
                "root_angular_per_frame": v["root_rot"].round(9).tolist(),
                "local_angular_per_frame": {n: w.round(9).tolist() for n, w in zip(names, v["local_rot"])}}


def common_pose(member_parts: list[PoseParts], member_frames: list[int], transforms) -> CommonPose:
    """Average of the members (each a frame of its clip's parts) and of their neighbours, in the base frame."""
    out = []
    for step in (-1, 0, 1):
        out.append(_average([apply_floor_transform(_neighbour(p, t, step), *tr)
                             for p, t, tr in zip(member_parts, member_frames, transforms)]))
    return CommonPose(out[1], out[0], out[2])


# --- displacement maps ---------------------------------------------------------------------

def _difference(target: PoseParts, orig: PoseParts) -> dict:
    return {"root_pos": target.root_pos - orig.root_pos,
            "root_rot": quat_log(quat_mul(target.root_rot, quat_conj(orig.root_rot))),
            "local_rot": quat_log(quat_mul(target.local_rot, quat_conj(orig.local_rot))),
            "local_pos": target.local_pos - orig.local_pos}


def displacement_weights(n: int, fps: float, window: int):
    """Weights [n+1, 4] of the four end conditions (d(0), d(1), d(n−1), d(n)) for every frame 0..n."""
    t = np.arange(n + 1, dtype=np.float64)
    w = np.zeros((n + 1, 4))
    if n < 3:  # one or two steps: both ends fixed, straight line between
        u = t / max(n, 1)
        w[:, 0], w[:, 3] = 1 - u, u
        return w
    if n < 2 * window:  # short edge: one cubic through the four conditions (Lagrange on nodes 0, 1, n−1, n)
        nodes = np.array([0.0, 1.0, n - 1.0, float(n)])
        for k in range(4):
            others = np.delete(nodes, k)
            w[:, k] = np.prod([(t - o) / (nodes[k] - o) for o in others], axis=0)
        return w
    length = min(n / 2.0, max(FADE_SECONDS * fps, 2.0))

    def hermite(u):  # value 1 at 0 (H0) and unit slope (H1, per unit of u), both fading to 0 at u = 1
        u = np.clip(u, 0.0, 1.0)
        return 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u

    for side, u in ((0, t / length), (1, (n - t) / length)):
        h0, h1 = hermite(u)
        h0_1, h1_1 = hermite(np.array(1.0 / length))
        # d = δ0·H0 + m·H1 with m chosen so that d(1) = δ1: m = (δ1 − δ0·H0(1/L)) / H1(1/L)
        w_value = h0 - h1 * h0_1 / h1_1
        w_next = h1 / h1_1
        if side == 0:
            w[:, 0], w[:, 1] = w_value, w_next
        else:
            w[:, 3], w[:, 2] = w_value, w_next
    return w


def snap_edge(parts: PoseParts, start_targets, end_targets, fps: float, window: int) -> PoseParts:
    """parts over an edge's frames 0..n, displaced so frames 0, 1, n−1, n hit the targets exactly."""
    n = parts.root_pos.shape[0] - 1
    conditions = [_difference(start_targets[0], parts.frames(slice(0, 1))),
                  _difference(start_targets[1], parts.frames(slice(1, 2))),
                  _difference(end_targets[1], parts.frames(slice(n - 1, n))),
                  _difference(end_targets[0], parts.frames(slice(n, n + 1)))]
    w = displacement_weights(n, fps, window)

    def blend(key):
        stack = np.stack([c[key][0] for c in conditions])  # [4, ...]
        return np.tensordot(w, stack, axes=(1, 0))

    out = parts.copy()
    out.root_pos = parts.root_pos + blend("root_pos")
    out.root_rot = quat_mul(quat_exp(blend("root_rot")), parts.root_rot)
    out.local_rot = quat_mul(quat_exp(blend("local_rot")), parts.local_rot)
    out.local_pos = parts.local_pos + blend("local_pos")
    # the end frames exactly (no round-off from the weights)
    for idx, target in ((0, start_targets[0]), (n, end_targets[0])):
        out.root_pos[idx], out.root_rot[idx] = target.root_pos[0], target.root_rot[0]
        out.local_rot[idx], out.local_pos[idx] = target.local_rot[0], target.local_pos[0]
    return out


# --- foot plants ---------------------------------------------------------------------------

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


def clean_feet(codec: PoseCodec, parts: PoseParts, legs: dict, planted: dict, protect=(0,),
               anchors: dict | None = None) -> PoseParts:
    """Planted ankles and toes stay where they were planted (two-bone IK; hips moved if out of reach).

    ``planted`` is {side: {joint: bool[F]}} from the unsnapped clip; protected frames (the hub
    frames) are left exactly as they are. ``anchors`` ({side: (fa, fb, u, weight)}) overrides
    where each side is pinned (default: contact_anchors of its contacts).
    """
    out = parts.copy()
    sk = codec.skeleton
    n = parts.root_pos.shape[0]
    pos, rot = forward_kinematics(sk, codec.encode(out), codec.mode)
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
        frames = np.nonzero((weight > 0) & free)[0]
        if not len(frames):
            continue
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
        plans[side] = (frames, ankle_goal, toe_goal, toe_pin)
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


def plant_shift(codec: PoseCodec, placed: PoseParts, original_positions: np.ndarray, planted_now: dict):
    """Floor shift (x, z) that puts the placed common pose's planted foot joints where the clip had them.

    The placement of a common pose in an edge is free up to a floor transform (cuts are aligned
    rigidly anyway); sliding it so a planted foot stays put moves the change into the root path,
    where it shows far less than a skating foot.
    """
    joints = [j for side in planted_now.values() for j, down in side.items() if down]
    if not joints:
        return np.zeros(2)
    pos = forward_kinematics(codec.skeleton, codec.encode(placed), codec.mode)[0][0]
    d = np.mean(original_positions[joints] - pos[joints], axis=0)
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


# --- the stage -----------------------------------------------------------------------------

def _is_index(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def check_graph(graph: dict, clip_frames: list[int]):
    """A graph.json edited by hand into inconsistency gets a clear error, not a crash later."""
    for h in graph.get("hubs", []) if isinstance(graph, dict) else []:
        values = [h.get("id")] + [v for m in h.get("members", []) if isinstance(m, dict)
                                  for v in (m.get("clip"), m.get("frame"))]
        medoid = h.get("medoid")
        values += [medoid.get("clip"), medoid.get("frame")] if isinstance(medoid, dict) else [None]
        if not all(_is_index(v) for v in values):
            raise SnapError(f"graph.json hub {h.get('id')!r}: malformed: ids, clips and frames must be integers ≥ 0")
    for e in graph.get("edges", []) if isinstance(graph, dict) else []:
        if not isinstance(e, dict) or not all(_is_index(e.get(k)) for k in ("id", "from", "to", "clip", "start", "end")):
            which = e.get("id") if isinstance(e, dict) else e
            raise SnapError(f"graph.json edge {which!r}: malformed: id, from, to, clip, start and end must be "
                            "integers ≥ 0")
    try:
        hubs = {h["id"]: h for h in graph["hubs"]}
        edges = graph["edges"]
    except (KeyError, TypeError) as exc:
        raise SnapError(f"graph.json lacks hubs/edges ({exc}); rerun stmcl graph") from None
    if not hubs or not edges:
        raise SnapError("graph.json has no hubs or no edges; rerun stmcl graph")
    for h in hubs.values():
        try:
            frames = {(m["clip"], m["frame"]) for m in h["members"]}
            medoid = (h["medoid"]["clip"], h["medoid"]["frame"])
        except (KeyError, TypeError) as exc:
            raise SnapError(f"graph.json hub {h.get('id')}: malformed ({exc})") from None
        if medoid not in frames:
            raise SnapError(f"graph.json hub {h['id']}: its medoid {medoid} is not one of its members")
        for c, f in frames:
            if not (0 <= c < len(clip_frames) and 0 <= f < clip_frames[c]):
                raise SnapError(f"graph.json hub {h['id']}: member (clip {c}, frame {f}) is not in the corpus")
    ids = set()
    for e in edges:
        try:
            eid, a, b, c, s, t = e["id"], e["from"], e["to"], e["clip"], e["start"], e["end"]
        except (KeyError, TypeError) as exc:
            raise SnapError(f"graph.json edge: malformed ({exc})") from None
        if eid in ids:
            raise SnapError(f"graph.json: edge id {eid} repeated")
        ids.add(eid)
        if a not in hubs or b not in hubs:
            raise SnapError(f"graph.json edge {eid}: hub {a if a not in hubs else b} does not exist")
        if not (0 <= c < len(clip_frames) and 0 <= s < t < clip_frames[c]):
            raise SnapError(f"graph.json edge {eid}: frames {s}..{t} are not a piece of clip {c}")
        if (c, s) not in {(m["clip"], m["frame"]) for m in hubs[a]["members"]}:
            raise SnapError(f"graph.json edge {eid}: it starts at (clip {c}, frame {s}), not a member of hub {a}")
        if (c, t) not in {(m["clip"], m["frame"]) for m in hubs[b]["members"]}:
            raise SnapError(f"graph.json edge {eid}: it ends at (clip {c}, frame {t}), not a member of hub {b}")


def junction_cuts(clips: dict, edges: list) -> list[dict]:
    """Every hub's (in-edge, out-edge) cut, on body joints: C0 (the out-edge, rigidly aligned to continue
    from the in-edge, starts where it ended), the velocity change across it Δv = (p₁ − p₀) − (pₙ − pₙ₋₁),
    and its discontinuity: Δv minus the mean of the accelerations on either side (a sampled smooth motion
    changes velocity by its acceleration every frame). Max over joints. ``clips[id]`` holds an edge
    clip's first three and last three frames of joint positions."""

    by_from = {}
    for e in edges:
        by_from.setdefault(e["from"], []).append(e["id"])
    cuts = []
    for e in edges:
        p_in = clips[e["id"]][3:]  # frames n−2, n−1, n
        for o in by_from.get(e["to"], []):
            th, x0, z0 = floor.align_frames(p_in[-1], clips[o][0])
            p_out = floor.apply_points((np.full(3, th), np.full(3, x0), np.full(3, z0)), clips[o][:3])
            dv = (p_out[1] - p_out[0]) - (p_in[2] - p_in[1])
            acc_before = p_in[2] - 2 * p_in[1] + p_in[0]
            acc_after = p_out[2] - 2 * p_out[1] + p_out[0]
            cuts.append({"hub": e["to"], "in_edge": e["id"], "out_edge": o,
                         "c0": float(np.linalg.norm(p_out[0] - p_in[-1], axis=1).max()),
                         "jump": float(np.linalg.norm(dv, axis=1).max()),
                         "discontinuity": float(np.linalg.norm(dv - 0.5 * (acc_before + acc_after), axis=1).max())})
    return cuts


def junction_checks(cuts: list[dict], height: float, corpus_change: float) -> dict:
    """C0 and C1 over the cuts (junction_cuts), both against bounds: C0 within 1e-4 of the body height,
    C1 (the discontinuity) within the median frame-to-frame velocity change inside the corpus clips."""
    jumps = np.array([c["jump"] for c in cuts])
    discs = np.array([c["discontinuity"] for c in cuts])
    worst_c0 = max((c["c0"] for c in cuts), default=0.0)
    worst = max(cuts, key=lambda c: c["discontinuity"], default=None)
    worst_disc = worst["discontinuity"] if worst else 0.0
    limit = corpus_change
    return {"pairs": len(cuts), "c0_max": worst_c0, "c0_limit": 1e-4 * height, "c0_ok": worst_c0 <= 1e-4 * height,
            "c1_limit": limit, "c1_max_jump": float(jumps.max()) if len(cuts) else 0.0,
            "c1_median_jump": float(np.median(jumps)) if len(cuts) else 0.0,
            "c1_pairs_over_limit": int(np.sum(jumps > limit)),
            "c1_pairs_discontinuity_over_limit": int(np.sum(discs > limit)),
            "c1_max_discontinuity": worst_disc, "c1_ok": worst_disc <= limit,
            "c1_worst_cut": None if worst is None else {"hub": worst["hub"], "in_edge": worst["in_edge"],
                                                        "out_edge": worst["out_edge"],
                                                        "discontinuity": round(worst_disc, 4)}}


def edges_failing_c1(cuts: list[dict], edges: list, limit: float) -> dict[int, str]:
    """Edges to drop so that every remaining cut is C1 within ``limit``, and why: greedily the edge in
    the most failing cuts (then the largest excess), until none fails; then those no longer on a cycle
    (the graph is pruned again to its largest strongly connected part). A hub's every in-edge meets its
    every out-edge, so a member whose end cannot be cut C1 into the others goes with its edge."""
    from .graph import core_edges

    failing = [c for c in cuts if c["discontinuity"] > limit]
    dropped: dict[int, str] = {}
    while failing:
        count, excess = {}, {}
        for c in failing:
            for eid in {c["in_edge"], c["out_edge"]}:
                count[eid] = count.get(eid, 0) + 1
                excess[eid] = excess.get(eid, 0.0) + c["discontinuity"] - limit
        worst = max(count, key=lambda eid: (count[eid], excess[eid], -eid))
        w = max((c for c in failing if worst in (c["in_edge"], c["out_edge"])), key=lambda c: c["discontinuity"])
        dropped[worst] = (f"C1: cut edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}, "
                          f"{w['discontinuity']:.3g} against {limit:.3g}")
        failing = [c for c in failing if worst not in (c["in_edge"], c["out_edge"])]
    if dropped:
        left = [e for e in edges if e["id"] not in dropped]
        core = {e["id"] for e in core_edges(left)}
        for e in left:
            if e["id"] not in core:
                dropped[e["id"]] = "not in the strongly connected core once the edges failing C1 were dropped"
    return dropped


def run_snap(run_path, command="", progress=None, keep_failing_cuts=False) -> dict:
    """Snap every kept edge of RUN's graph; write RUN/clips/<id>.bvh and extend graph.json atomically.

    Edges in cuts that stay over the C1 bound are dropped from the graph (edges_failing_c1), unless
    ``keep_failing_cuts``: then the check fails, loudly."""
    import shutil
    import tempfile
    import time

    from .bvh import Motion, read_bvh, write_bvh
    from .clouds import make_features, spec_from_description
    from .corpus import load_corpus_from_manifest
    from .engine.alignment import pairs_from_features
    from .run import atomic_write_json, read_graph, read_manifest

    t0 = time.perf_counter()
    manifest = read_manifest(run_path)
    graph = read_graph(run_path)
    corpus = load_corpus_from_manifest(manifest)
    check_graph(graph, [c.frames for c in corpus.clips])
    spec = spec_from_description(manifest["weights"])
    features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
    starts = corpus.clip_starts
    fps = float(manifest["fps"])
    sk = corpus.skeleton
    codec = PoseCodec(sk, corpus.motion_root, corpus.position_channels)
    parts = {}

    def clip_parts(c):
        if c not in parts:
            parts[c] = codec.decode(corpus.clips[c].motion.values)
        return parts[c]

    model = ContactModel.from_description(manifest["contacts"], sk.names)
    legs = find_legs(sk, model.feet)
    height = model.body_height

    # common poses, and where each member sits relative to its hub's base frame
    common, transform_of = {}, {}
    hub_report = []
    for hub in graph["hubs"]:
        members = [(m["clip"], m["frame"]) for m in hub["members"]]
        base = starts[hub["medoid"]["clip"]] + hub["medoid"]["frame"]
        frames = np.array([starts[c] + f for c, f in members])
        _, th, x0, z0 = pairs_from_features(features, features, np.full(len(frames), base), frames)
        trs = [(0.0, 0.0, 0.0) if fr == base else (th[k], x0[k], z0[k]) for k, fr in enumerate(frames)]
        cp = common_pose([clip_parts(c) for c, _ in members], [f for _, f in members], trs)
        common[hub["id"]] = cp
        for (c, f), tr in zip(members, trs):
            transform_of[(hub["id"], c, f)] = floor.invert(tr)  # T_k⁻¹: base frame → member's place
        moved = 0.0
        for (c, f), tr in zip(members, trs):
            placed = cp.placed(floor.invert(tr))[1]
            target = forward_kinematics(sk, codec.encode(_with_helpers(placed, clip_parts(c), f)), codec.mode)[0][0]
            moved = max(moved, float(np.linalg.norm(target - corpus.clips[c].positions[f], axis=1).max()))
        hub_report.append({"hub": hub["id"], "members": len(members), "max_joint_move": round(moved, 4),
                           "max_joint_move_fraction_of_height": round(moved / height, 5)})

    window = spec.window
    tmp_dir = tempfile.mkdtemp(prefix=".clips-partial-", dir=run_path)
    try:
        edge_report, written, junction_positions = [], [], {}
        edges = graph["edges"]
        for e in (progress(edges, len(edges)) if progress else edges):
            c, s, t = e["clip"], e["start"], e["end"]
            original = clip_parts(c).frames(slice(s, t + 1))
            raw_pos = forward_kinematics(sk, codec.encode(original), codec.mode)[0]
            planted = planted_joints(raw_pos, legs, model, fps)
            ends = []
            for hub_id, frame, direction in ((e["from"], s, +1), (e["to"], t, -1)):
                prev, here, nxt = common[hub_id].placed(transform_of[(hub_id, c, frame)])
                neighbour = _with_helpers(nxt if direction > 0 else prev, clip_parts(c), frame + direction)
                here = _with_helpers(here, clip_parts(c), frame)
                k = 0 if direction > 0 else t - s
                near = slice(0, 3) if direction > 0 else slice(max(t - s - 2, 0), t - s + 1)  # planted by the hub
                shift = plant_shift(codec, here, raw_pos[k], {side: {j: bool(m[near].any()) for j, m in joints.items()}
                                                              for side, joints in planted.items()})
                ends.append(tuple(apply_floor_transform(p, 0.0, shift[0], shift[1]) for p in (here, neighbour)))
            snapped = snap_edge(original, ends[0], ends[1], fps, window)
            before = forward_kinematics(sk, codec.encode(snapped), codec.mode)[0]
            # the hub frames are the common pose exactly: the cleanup leaves them alone
            cleaned = clean_feet(codec, snapped, legs, planted, protect=(0, t - s))
            values = codec.encode(cleaned)
            after = forward_kinematics(sk, values, codec.mode)[0]
            skate_before, skate_after = foot_skate(before, planted), foot_skate(after, planted)
            fallback = skate_after > skate_before  # the cleanup never makes a clip worse: keep it as displaced
            if fallback:
                values, skate_after = codec.encode(snapped), skate_before
            name = f"{e['id']}.bvh"
            write_bvh(os.path.join(tmp_dir, name), Motion(sk, 1.0 / fps, values))
            written.append({"id": e["id"], "file": f"clips/{name}", "frames": int(t - s + 1)})
            edge_report.append({"edge": e["id"], "frames": int(t - s + 1),
                                "foot_skate_original": round(foot_skate(raw_pos, planted), 4),
                                "foot_skate_before_cleanup": round(skate_before, 4),
                                "foot_skate_after_cleanup": round(skate_after, 4),
                                "cleanup": "fallback: as displaced" if fallback else "applied"})
        # checks on what was written: read the files back
        for e in edges:
            m = read_bvh(os.path.join(tmp_dir, f"{e['id']}.bvh"))
            # body joints only: static helpers above the motion root do not move with the body
            junction_positions[e["id"]] = forward_kinematics(sk, m.values, codec.mode)[0][
                [0, 1, 2, -3, -2, -1]][:, corpus.cloud_joints]
        limit = corpus.median_velocity_change()
        cuts = junction_cuts(junction_positions, edges)
        dropped = {} if keep_failing_cuts else edges_failing_c1(cuts, edges, limit)
        if dropped and len(dropped) == len(edges):
            raise SnapError(f"no edge of {run_path}/graph.json can be cut C1 into the others (the first: "
                            f"{next(iter(dropped.values()))}); rerun with --keep-failing-cuts to keep them")
        if dropped:  # the graph loses those edges (and hubs left without any): listed among the pruned
            edges = [e for e in edges if e["id"] not in dropped]
            cuts = [c for c in cuts if c["in_edge"] not in dropped and c["out_edge"] not in dropped]
            written = [w for w in written if w["id"] not in dropped]
            edge_report = [r for r in edge_report if r["edge"] not in dropped]
            for eid in dropped:
                os.remove(os.path.join(tmp_dir, f"{eid}.bvh"))
        checks = junction_checks(cuts, height, limit)
        checks["edges_dropped_for_c1"] = sum(1 for why in dropped.values() if why.startswith("C1"))
        checks["edges_dropped_off_the_core"] = len(dropped) - checks["edges_dropped_for_c1"]
        skate_limit = 0.5 * (height / 170.0) * (30.0 / fps)  # 0.5 cm/frame at 30 fps for a 1.7 m body
        after = max((r["foot_skate_after_cleanup"] for r in edge_report), default=0.0)
        before = max((r["foot_skate_before_cleanup"] for r in edge_report), default=0.0)
        per_edge = np.array([r["foot_skate_after_cleanup"] for r in edge_report])
        checks.update({"foot_skate_max_after": after, "foot_skate_max_before": before,
                       "foot_skate_median_after": round(float(np.median(per_edge)), 4) if len(per_edge) else 0.0,
                       "edges_within_skate_limit": round(float(np.mean(per_edge <= skate_limit)), 4)
                       if len(per_edge) else 1.0,
                       "foot_skate_limit": round(skate_limit, 4), "foot_skate_ok": after <= skate_limit,
                       "foot_skate_improved": after <= before,
                       "edges_over_skate_limit": int(np.sum(per_edge > skate_limit)),
                       "foot_skate_worst_edge": max(({"edge": r["edge"], "after": r["foot_skate_after_cleanup"],
                                                      "before": r["foot_skate_before_cleanup"]} for r in edge_report),
                                                    key=lambda r: r["after"], default=None),
                       "edges_cleanup_fallback": sum(r["cleanup"] != "applied" for r in edge_report)})
        checks["ok"] = bool(checks["c0_ok"] and checks["c1_ok"] and checks["foot_skate_ok"]
                            and checks["foot_skate_improved"])
        final = os.path.join(run_path, "clips")
        if os.path.isdir(final):
            shutil.rmtree(final)
        os.replace(tmp_dir, final)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    if dropped:
        kept_hubs = {e["from"] for e in edges} | {e["to"] for e in edges}
        lost = [e for e in graph["edges"] if e["id"] in dropped]
        graph["pruned"].setdefault("edges", []).extend(
            {"from_original": e["from"], "to_original": e["to"], "clip": e["clip"], "start": e["start"],
             "end": e["end"], "reason": dropped[e["id"]], "by": "snap"} for e in lost)
        graph["pruned"]["frames_lost"] = graph["pruned"].get("frames_lost", 0) + sum(e["end"] - e["start"] for e in lost)
        graph["hubs"] = [h for h in graph["hubs"] if h["id"] in kept_hubs]
        graph["edges"] = edges
        summary = graph.setdefault("summary", {})
        summary.update({"hubs": len(graph["hubs"]), "edges": len(edges),
                        "coverage": round(sum(e["end"] - e["start"] for e in edges) / corpus.frames, 6),
                        "self_loops": sum(1 for e in edges if e["from"] == e["to"]),
                        "edges_dropped_by_snap": len(dropped)})
    names = sk.names
    for hub in graph["hubs"]:
        hub["common_pose"] = common[hub["id"]].to_json(names)
        hub["common_velocity"] = common[hub["id"]].velocity_json(names)
    graph["snap"] = {"clips": "clips", "edges": written, "command": command, "checks": checks,
                     "dropped_edges": [{"edge": eid, "reason": why} for eid, why in dropped.items()],
                     "fade_seconds": FADE_SECONDS, "blend_frames": BLEND_FRAMES}
    atomic_write_json(os.path.join(run_path, "graph.json"), graph)
    return {"hubs": [h for h in hub_report if h["hub"] in {g["id"] for g in graph["hubs"]}], "edges": edge_report,
            "checks": checks, "clips": len(written),
            "dropped_edges": [{"edge": eid, "reason": why} for eid, why in dropped.items()],
            "graph": {"hubs": len(graph["hubs"]), "edges": len(graph["edges"]),
                      "coverage": graph.get("summary", {}).get("coverage")},
            "seconds": round(time.perf_counter() - t0, 3)}


def failed_checks(checks: dict) -> str | None:
    """One line naming every failed check, its count and worst place; None when all pass."""
    parts = []
    if not checks["c0_ok"]:
        parts.append(f"C0 off by up to {checks['c0_max']:.3g} (limit {checks['c0_limit']:.3g})")
    if not checks["c1_ok"]:
        w = checks["c1_worst_cut"]
        parts.append(f"C1 over its limit at {checks['c1_pairs_discontinuity_over_limit']} of {checks['pairs']} cuts "
                     f"(worst: edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}, "
                     f"{w['discontinuity']:.3g} against {checks['c1_limit']:.3g})")
    if not checks["foot_skate_ok"] or not checks["foot_skate_improved"]:
        w = checks["foot_skate_worst_edge"]
        parts.append(f"foot skate over {checks['foot_skate_limit']:.3g} per frame on {checks['edges_over_skate_limit']} "
                     f"edges (worst: edge {w['edge']}, {w['after']:.3g} after cleanup, {w['before']:.3g} before)")
    return "; ".join(parts) or None


def _with_helpers(one: PoseParts, clip: PoseParts, frame: int) -> PoseParts:
    """A one-frame pose that keeps the helper channels of the given frame of its clip."""
    out = one.copy()
    out.helper_values = clip.helper_values[frame:frame + 1].copy()
    return out
