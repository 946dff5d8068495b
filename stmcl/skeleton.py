"""Forward kinematics and rotations, vectorized over frames.

Glossary (used everywhere in stmcl):
  F frames, J joints (End Sites included unless said otherwise), C channels.
  Rotation matrices act on column vectors: v_parent = R @ v_local.
  A joint's local transform is translation (OFFSET, or its position channels) then rotation;
  rotation channels compose in the order listed: ``Zrotation Xrotation Yrotation`` gives
  R = Rz · Rx · Ry. Angles in the file are degrees.
  Quaternions are stored **(w, x, y, z)**, unit length, as float64 arrays [..., 4].
"""

from __future__ import annotations

import numpy as np

from .bvh import Skeleton

AXES = {"X": 0, "Y": 1, "Z": 2}
POSITION_MODES = ("replace", "add")


def axis_matrices(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] about one principal axis."""
    a = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def rotation_order(channels: list[str]) -> str:
    """The axes of a joint's rotation channels in file order, e.g. 'ZXY'."""
    return "".join(ch[0] for ch in channels if ch.endswith("rotation"))


def _cached(skeleton: Skeleton, key, make):
    """``make()`` once per skeleton and key: its layout (channels, parents) does not change after reading, and
    FK runs thousands of times on short clips in snap, where working the layout out each time costs more
    than the arithmetic."""
    cache = skeleton.__dict__.setdefault("_layout_cache", {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def rotation_groups(skeleton: Skeleton, joints=None) -> dict[tuple[str, ...], tuple[list[int], np.ndarray]]:
    """Joints with rotation channels grouped by their axes in file order: {axes: (joint ids, their columns
    [Jg, channels])}, so each group's matrices are built and multiplied for all its joints at once."""
    def make():
        groups: dict[tuple[str, ...], tuple[list[int], list[list[int]]]] = {}
        for jid, (joint, sl) in enumerate(zip(skeleton.joints, skeleton.channel_slices())):
            if joints is not None and jid not in joints:
                continue
            cols = [c for ch, c in zip(joint.channels, range(sl.start, sl.stop)) if ch.endswith("rotation")]
            if cols:
                axes = tuple(rotation_order(joint.channels))
                ids, columns = groups.setdefault(axes, ([], []))
                ids.append(jid)
                columns.append(cols)
        return {axes: (ids, np.array(columns)) for axes, (ids, columns) in groups.items()}

    return _cached(skeleton, ("rotations", None if joints is None else frozenset(joints)), make)


def local_rotations(skeleton: Skeleton, values: np.ndarray, joints=None) -> np.ndarray:
    """Local rotation matrices [F, J, 3, 3] from the channel values [F, C] (only ``joints`` when given; the
    others identity). Joints with the same rotation channels are done together (a few calls, not one per joint)."""
    frames = values.shape[0]
    out = np.broadcast_to(np.eye(3), (frames, len(skeleton.joints), 3, 3)).copy()
    for axes, (ids, cols) in rotation_groups(skeleton, joints).items():
        r = None
        for k, axis in enumerate(axes):
            m = axis_matrices(axis, values[:, cols[:, k]])  # [F, Jg, 3, 3]
            r = m if r is None else r @ m
        out[:, ids] = r
    return out


def local_translations(skeleton: Skeleton, values: np.ndarray, position_channels: str = "replace") -> np.ndarray:
    """Local translations [F, J, 3]: OFFSET with position channels replacing (or adding to) each axis."""
    if position_channels not in POSITION_MODES:
        raise ValueError(f"position_channels must be one of {POSITION_MODES}, not {position_channels!r}")
    def make():  # (joint, axis, column) of every position channel
        found = [(jid, AXES[ch[0]], col) for jid, (joint, sl) in enumerate(zip(skeleton.joints, skeleton.channel_slices()))
                 for ch, col in zip(joint.channels, range(sl.start, sl.stop)) if ch.endswith("position")]
        return skeleton.offsets, tuple(np.array(v, dtype=np.int64) for v in zip(*found)) if found else None

    offsets, channels = _cached(skeleton, "positions", make)
    out = np.broadcast_to(offsets, (values.shape[0], len(skeleton.joints), 3)).copy()
    if channels is not None:
        jid, axis, col = channels
        if position_channels == "replace":
            out[:, jid, axis] = values[:, col]
        else:
            out[:, jid, axis] += values[:, col]
    return out


def depth_levels(skeleton: Skeleton, joints=None) -> list[np.ndarray]:
    """Joint ids by depth (roots first): every joint's parent is in an earlier level, so a level's global
    transforms come from the one before in one batched step. ``joints``: only those (closed under parents)."""
    def make():
        every = skeleton.depths
        depth = {jid: int(every[jid]) for jid in range(len(every)) if joints is None or jid in joints}
        levels: list[list[int]] = [[] for _ in range(max(depth.values(), default=-1) + 1)]
        for jid, d in depth.items():
            levels[d].append(jid)
        return [np.array(level, dtype=np.int64) for level in levels]

    return _cached(skeleton, ("levels", None if joints is None else frozenset(joints)), make)


def ancestors(skeleton: Skeleton, joint: int) -> set[int]:
    """``joint`` and every joint above it."""
    out = set()
    while joint >= 0:
        out.add(joint)
        joint = skeleton.joints[joint].parent
    return out


def forward_kinematics(skeleton: Skeleton, values: np.ndarray, position_channels: str = "replace", joints=None):
    """Global joint positions [F, J, 3] and global rotation matrices [F, J, 3, 3], float64.

    One batched step per depth level of the tree (about ten), never a loop over frames. ``joints`` (a set
    closed under parents, e.g. :func:`ancestors`): only those are computed; the others are NaN.
    """
    rot = local_rotations(skeleton, values, joints)
    trans = local_translations(skeleton, values, position_channels)
    g_rot = np.full_like(rot, np.nan) if joints is not None else np.empty_like(rot)
    g_pos = np.full_like(trans, np.nan) if joints is not None else np.empty_like(trans)
    parents = _cached(skeleton, "parents", lambda: skeleton.parents)
    for level in depth_levels(skeleton, joints):
        par = parents[level]
        if par[0] < 0:  # the first level: the roots
            g_rot[:, level] = rot[:, level]
            g_pos[:, level] = trans[:, level]
        else:
            g_rot[:, level] = g_rot[:, par] @ rot[:, level]
            g_pos[:, level] = g_pos[:, par] + np.einsum("fjab,fjb->fja", g_rot[:, par], trans[:, level])
    return g_pos, g_rot


def global_quaternions(skeleton: Skeleton, values: np.ndarray, position_channels: str = "replace") -> np.ndarray:
    """Global joint rotations as unit quaternions [F, J, 4], (w, x, y, z)."""
    return quat_from_matrix(forward_kinematics(skeleton, values, position_channels)[1])


# --- quaternions (w, x, y, z) -------------------------------------------------------------

def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions [..., 4] (w, x, y, z) from rotation matrices [..., 3, 3]; w ≥ 0."""
    m = np.asarray(m, dtype=np.float64)
    t = np.trace(m, axis1=-2, axis2=-1)
    # candidate c has 4·q_c² on its diagonal (cand[..., c, c]): pick the largest; filled in place (snap's hot path)
    cand = np.empty(m.shape[:-2] + (4, 4))
    cand[..., 0, 0] = 1 + t
    cand[..., 1, 1] = 1 + 2 * m[..., 0, 0] - t
    cand[..., 2, 2] = 1 + 2 * m[..., 1, 1] - t
    cand[..., 3, 3] = 1 + 2 * m[..., 2, 2] - t
    cand[..., 0, 1] = cand[..., 1, 0] = m[..., 2, 1] - m[..., 1, 2]  # symmetric: differences in w's row
    cand[..., 0, 2] = cand[..., 2, 0] = m[..., 0, 2] - m[..., 2, 0]
    cand[..., 0, 3] = cand[..., 3, 0] = m[..., 1, 0] - m[..., 0, 1]
    cand[..., 1, 2] = cand[..., 2, 1] = m[..., 0, 1] + m[..., 1, 0]  # sums in the others
    cand[..., 1, 3] = cand[..., 3, 1] = m[..., 0, 2] + m[..., 2, 0]
    cand[..., 2, 3] = cand[..., 3, 2] = m[..., 1, 2] + m[..., 2, 1]
    best = np.argmax(np.diagonal(cand, axis1=-2, axis2=-1), axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))  # filled in place: snap calls this tens of thousands of times on short clips
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def quat_slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical interpolation along the shorter arc; u broadcasts against q[..., 0]."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(angle)
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1 - u, np.sin((1 - u) * angle) / safe)
    w1 = np.where(small, u, np.sin(u * angle) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def euler_from_matrix(m: np.ndarray, order: str) -> np.ndarray:
    """Angles in degrees [..., 3] for R = R_order[0] · R_order[1] · R_order[2] (three distinct axes)."""
    if len(order) != 3 or len(set(order)) != 3:
        raise ValueError(f"euler_from_matrix needs three distinct axes, not {order!r}")
    i, j, k = (AXES[a] for a in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for cyclic orders XYZ, YZX, ZXY
    b = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    # gimbal lock (|cos b| ~ 0): put everything in the first angle
    lock = np.abs(np.cos(b)) < 1e-9
    if np.any(lock):
        a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
        a = np.where(lock, a_lock, a)
        c = np.where(lock, 0.0, c)
    return np.degrees(np.stack([a, b, c], -1))
