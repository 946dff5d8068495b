"""Poses as editable parts, and the rigid floor transforms that place them.

A clip's channel values are split into parts that can be averaged, displaced and moved:
  root_pos  [F, 3]     global position of the motion root (the topmost joint that moves)
  root_rot  [F, 4]     its global rotation, quaternion (w, x, y, z)
  local_rot [F, J, 4]  local rotation of every joint (the motion root's entry is unused)
  local_pos [F, J, 3]  local translation of every joint (OFFSET or position channels)
Joints above the motion root (static helpers such as the shared corpus's ``joint_Root``) keep
their own channels; the motion root's local transform is recomputed under them.

A floor transform T(θ, x0, z0) rotates about the vertical y axis by θ and translates in the
floor plane: T p = (cosθ·x + sinθ·z + x0, y, −sinθ·x + cosθ·z + z0) — the reference's T.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bvh import Skeleton
from .errors import StmclError
from .skeleton import (ancestors, axis_matrices, euler_from_matrix, forward_kinematics, local_rotations,
                       local_translations, matrix_from_quat, quat_from_matrix, rotation_groups)


class PoseError(StmclError):
    """A skeleton whose channels cannot carry an edit (e.g. a modified joint with < 3 rotation channels)."""


def floor_matrix(theta) -> np.ndarray:
    """The 3×3 part of T: rotation about y such that x′ = cosθ x + sinθ z, z′ = −sinθ x + cosθ z."""
    theta = np.asarray(theta, dtype=np.float64)
    return axis_matrices("Y", np.degrees(theta))


def floor_quat(theta) -> np.ndarray:
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    return np.stack([np.cos(half), np.zeros_like(half), np.sin(half), np.zeros_like(half)], -1)


def quat_mul(a, b):
    a, b = np.asarray(a), np.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))  # in place: snap's hot path
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conj(q):
    q = np.asarray(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_log(q) -> np.ndarray:
    """Rotation vector (axis × angle, radians) of unit quaternions, shortest arc."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return v * scale


def quat_exp(r) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    k = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-300), 0.5)
    return np.concatenate([np.cos(half), r * k], -1)


def quat_average(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Mean rotation: quaternions sign-aligned to the first one's hemisphere, summed, normalized."""
    q = np.moveaxis(np.asarray(q, dtype=np.float64), axis, 0)
    ref = q[0]
    sign = np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    m = np.sum(q * sign, axis=0)
    return m / np.linalg.norm(m, axis=-1, keepdims=True)


@dataclass
class PoseParts:
    root_pos: np.ndarray
    root_rot: np.ndarray
    local_rot: np.ndarray
    local_pos: np.ndarray
    helper_values: np.ndarray  # the original channel values (helpers above the motion root keep theirs)

    def copy(self) -> "PoseParts":
        return PoseParts(self.root_pos.copy(), self.root_rot.copy(), self.local_rot.copy(), self.local_pos.copy(),
                         self.helper_values.copy())

    def frames(self, sl) -> "PoseParts":
        return PoseParts(self.root_pos[sl], self.root_rot[sl], self.local_rot[sl], self.local_pos[sl],
                         self.helper_values[sl])

    # --- pose arithmetic: differences and velocities are PoseDeltas (rotations as rotation vectors) ---

    def minus(self, other: "PoseParts") -> "PoseDelta":
        """What takes ``other`` to this pose, frame by frame: self = other.plus(self.minus(other))."""
        return PoseDelta(self.root_pos - other.root_pos, quat_log(quat_mul(self.root_rot, quat_conj(other.root_rot))),
                         quat_log(quat_mul(self.local_rot, quat_conj(other.local_rot))),
                         self.local_pos - other.local_pos)

    def plus(self, delta: "PoseDelta", steps: float | None = None) -> "PoseParts":
        """This pose moved by ``delta`` (``steps`` times it: a velocity over that many frames); rotations
        exp(ω) · q. The helper channels stay."""
        d = delta if steps is None else delta.times(steps)
        out = self.copy()
        out.root_pos = self.root_pos + d.root_pos
        out.root_rot = quat_mul(quat_exp(d.root_rot), self.root_rot)
        out.local_rot = quat_mul(quat_exp(d.local_rot), self.local_rot)
        out.local_pos = self.local_pos + d.local_pos
        return out

    def velocity_at(self, t: int) -> "PoseDelta":
        """Per-frame velocity at frame t (central difference; one-sided at the ends)."""
        n = self.root_pos.shape[0]
        a, b = max(t - 1, 0), min(t + 1, n - 1)
        return self.frames(slice(b, b + 1)).minus(self.frames(slice(a, a + 1))).times(1.0 / max(b - a, 1))

    def neighbour(self, t: int, step: int) -> "PoseParts":
        """Frame t + step, one frame; past an end, extrapolated with the one-sided velocity at t."""
        n = self.root_pos.shape[0]
        if 0 <= t + step < n:
            return self.frames(slice(t + step, t + step + 1))
        one = self.frames(slice(t, t + 1))
        if n < 2:
            return one
        return one.plus(self.velocity_at(t), step)

    @staticmethod
    def stacked(poses: list["PoseParts"]) -> "PoseParts":
        """The poses' frames one after another (to encode or FK several at once)."""
        return PoseParts(*(np.concatenate([getattr(p, name) for p in poses])
                           for name in ("root_pos", "root_rot", "local_rot", "local_pos", "helper_values")))

    @staticmethod
    def mean(poses: list["PoseParts"]) -> "PoseParts":
        """The average pose (quaternions by their dominant eigenvector); the first's helper channels."""
        return PoseParts(np.mean([p.root_pos for p in poses], axis=0), quat_average(np.stack([p.root_rot for p in poses])),
                         quat_average(np.stack([p.local_rot for p in poses])),
                         np.mean([p.local_pos for p in poses], axis=0), poses[0].helper_values)


@dataclass
class PoseDelta:
    """A difference of two poses or a velocity, in the tangent space: positions as offsets, rotations as
    rotation vectors (axis × angle, radians), each shaped as the PoseParts fields it applies to."""

    root_pos: np.ndarray
    root_rot: np.ndarray
    local_rot: np.ndarray
    local_pos: np.ndarray

    def times(self, factor: float) -> "PoseDelta":
        return PoseDelta(factor * self.root_pos, factor * self.root_rot, factor * self.local_rot,
                         factor * self.local_pos)

    @staticmethod
    def weighted(weights: np.ndarray, deltas: list["PoseDelta"]) -> "PoseDelta":
        """Σ_k weights[:, k] · deltas[k] (each delta one frame): [n] frames of blended deltas."""
        def blend(name):
            return np.tensordot(weights, np.stack([getattr(d, name)[0] for d in deltas]), axes=(1, 0))

        return PoseDelta(blend("root_pos"), blend("root_rot"), blend("local_rot"), blend("local_pos"))


class PoseCodec:
    """Channel values ⇄ PoseParts for one skeleton."""

    def __init__(self, skeleton: Skeleton, motion_root: int, position_channels: str = "replace"):
        self.skeleton, self.root, self.mode = skeleton, motion_root, position_channels
        self.parent = skeleton.joints[motion_root].parent
        # what encode writes besides rotations: each body joint's position channels (joint, axis, column, and
        # the OFFSET to take off where position channels add to it), worked out once
        self._below = below = self.body_joints()  # fixed per skeleton and root: encode runs thousands of times
        found = [(jid, "XYZ".index(ch[0]), c, 0.0 if position_channels == "replace" else joint.offset["XYZ".index(ch[0])])
                 for jid, (joint, sl) in enumerate(zip(skeleton.joints, skeleton.channel_slices())) if jid in below
                 for ch, c in zip(joint.channels, range(sl.start, sl.stop)) if ch.endswith("position")]
        self._position_channels: tuple[np.ndarray, ...] = tuple(
            np.array([f[k] for f in found], dtype=np.int64 if k < 3 else np.float64) for k in range(4))
        self._root_lacks = sorted({"Xposition", "Yposition", "Zposition"} - set(skeleton.joints[motion_root].channels))

    def parent_globals(self, values):
        """Global rotation matrices [F,3,3] and positions [F,3] of the motion root's parent."""
        frames = values.shape[0]
        if self.parent < 0:
            return np.broadcast_to(np.eye(3), (frames, 3, 3)), np.zeros((frames, 3))
        pos, rot = forward_kinematics(self.skeleton, values, self.mode, joints=ancestors(self.skeleton, self.parent))
        return rot[:, self.parent], pos[:, self.parent]

    def decode(self, values: np.ndarray) -> PoseParts:
        values = np.asarray(values, dtype=np.float64)
        lrot = local_rotations(self.skeleton, values)
        lpos = local_translations(self.skeleton, values, self.mode)
        prot, ppos = self.parent_globals(values)
        groot = prot @ lrot[:, self.root]
        proot = ppos + np.einsum("fab,fb->fa", prot, lpos[:, self.root])
        return PoseParts(proot, quat_from_matrix(groot), quat_from_matrix(lrot), lpos, values.copy())

    def encode(self, parts: PoseParts, starts=None) -> np.ndarray:
        """Channel values for parts; Euler angles unwrapped along time so curves stay continuous.
        ``starts``: parts holds several motions one after another (:meth:`PoseParts.stacked`), each starting at
        one of these frames and unwrapped on its own: the same bits as encoding each alone, in one call."""
        values = parts.helper_values.copy()
        prot, ppos = self.parent_globals(values)
        lrot = matrix_from_quat(parts.local_rot)
        root_local = np.einsum("fba,fbc->fac", prot, matrix_from_quat(parts.root_rot))  # Pᵀ · G
        lrot[:, self.root] = root_local
        lpos = parts.local_pos.copy()
        lpos[:, self.root] = np.einsum("fba,fb->fa", prot, parts.root_pos - ppos)
        for axes, (ids, columns) in rotation_groups(self.skeleton, self._below).items():
            order = "".join(axes)
            if len(order) != 3 or len(set(order)) != 3:
                raise PoseError(f"joint {self.skeleton.joints[ids[0]].name!r} has rotation channels {order!r}; "
                                "editing needs three distinct rotation axes")
            ang = euler_from_matrix(lrot[:, ids], order)  # [F, Jg, 3], all joints of one order
            values[:, np.array(columns)] = _unwrap_degrees(ang, starts)
        if self._root_lacks:
            raise PoseError(f"motion root {self.skeleton.joints[self.root].name!r} lacks {self._root_lacks}; "
                            "cannot move it")
        jid, axis, col, base = self._position_channels
        values[:, col] = lpos[:, jid, axis] - base
        return values

    def body_joints(self) -> set[int]:
        """The motion root and the joints below it: those a floor transform moves (not static helpers)."""
        out = {self.root}
        for jid, joint in enumerate(self.skeleton.joints):
            if joint.parent in out:
                out.add(jid)
        return out


def _unwrap_degrees(ang: np.ndarray, starts=None) -> np.ndarray:
    """Angles unwrapped along axis 0; from each of ``starts`` on its own (one motion after another)."""
    if starts is None:
        return np.degrees(np.unwrap(np.radians(ang), axis=0))
    out = np.empty_like(ang)
    bounds = [*starts, len(ang)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        out[a:b] = np.degrees(np.unwrap(np.radians(ang[a:b]), axis=0))
    return out


def apply_floor_transform(parts: PoseParts, theta, x0, z0) -> PoseParts:
    """T × pose: the motion root's global position and rotation moved by T (per frame or one T)."""
    out = parts.copy()
    m = floor_matrix(theta)
    shift = np.stack([np.asarray(x0, dtype=np.float64), np.zeros_like(np.asarray(x0, dtype=np.float64)),
                      np.asarray(z0, dtype=np.float64)], -1)
    out.root_pos = np.einsum("...ab,...b->...a", m, parts.root_pos) + shift
    out.root_rot = quat_mul(floor_quat(theta), parts.root_rot)
    return out
