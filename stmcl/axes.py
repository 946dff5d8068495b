"""A file's vertical axis and length unit, converted on load: every stage works Y-up (the floor is X-Z) in one unit.

The conversion is of the motion, not of its reading: the root joints' rotations and translations are turned
(their children follow) and every length is scaled (OFFSETs and position channels), so forward kinematics gives
the same body standing on the X-Z floor, and what snap and synth write is Y-up in those units.
"""

from __future__ import annotations

import copy

import numpy as np

from .bvh import Motion
from .errors import StmclError
from .skeleton import axis_matrices, euler_from_matrix

UP_AXES = ("y", "z")
UNITS_IN_CM = {"cm": 1.0, "m": 100.0, "mm": 0.1, "in": 2.54, "ft": 30.48}  # --units: the files' unit, made cm
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # (x, y, z) → (x, z, −y): −90° about X
TURN_OF = {"y": np.eye(3), "z": Z_UP_TO_Y_UP}


class AxesError(StmclError):
    """A file that cannot be turned (its root lacks the channels a turn needs), or a bad --up/--units/--scale."""


def length_scale(units: str | None, scale: float | None) -> float:
    """What lengths are multiplied by: --units (the files' unit, converted to centimetres) or --scale, not both."""
    if units is not None and scale is not None:
        raise AxesError("give --units or --scale, not both")
    if units is not None:
        if units not in UNITS_IN_CM:
            raise AxesError(f"--units must be one of {', '.join(UNITS_IN_CM)}, not {units!r}")
        return UNITS_IN_CM[units]
    if scale is None:
        return 1.0
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and 1e-6 <= scale <= 1e6):
        raise AxesError(f"--scale must be a number from 1e-06 to 1e+06, not {scale!r}")
    return float(scale)


def check_up(up: str) -> str:
    if up not in UP_AXES:
        raise AxesError(f"--up must be one of {', '.join(UP_AXES)}, not {up!r}")
    return up


def oriented(motion: Motion, up: str = "y", scale: float = 1.0) -> Motion:
    """``motion`` Y-up with its lengths × ``scale`` (the same object when there is nothing to do)."""
    turn = TURN_OF[check_up(up)]
    if up == "y" and scale == 1.0:
        return motion
    return turned(motion, turn, scale)


def turned(motion: Motion, turn: np.ndarray, scale: float) -> Motion:
    """``motion`` with every root turned by the rotation matrix ``turn`` and every length × ``scale``."""
    skeleton, values = copy.deepcopy(motion.skeleton), np.array(motion.values, dtype=np.float64)
    for joint, sl in zip(skeleton.joints, skeleton.channel_slices()):
        column = dict(zip(joint.channels, range(sl.start, sl.stop)))
        joint.offset = np.asarray(joint.offset, dtype=np.float64) * scale
        for ch, c in column.items():
            if ch.endswith("position"):
                values[:, c] *= scale
        if joint.parent < 0 and not np.array_equal(turn, np.eye(3)):
            _turn_root(motion.path, joint, column, values, turn)
    return Motion(skeleton, motion.frame_time, values, motion.path)


def _turn_root(path: str, joint, column: dict, values: np.ndarray, turn: np.ndarray) -> None:
    """A root's rotation R → turn · R (Euler angles in its own order, unwrapped along time) and its translation
    t → turn · t: the OFFSET and the position channels, whether they replace it or add to it."""
    rotations = [ch for ch in joint.channels if ch.endswith("rotation")]
    positions = [ch for ch in joint.channels if ch.endswith("position")]
    if len(rotations) != 3 or len({ch[0] for ch in rotations}) != 3 or len(positions) not in (0, 3):
        raise AxesError(f"{path}: turning the corpus Y-up turns its root joint {joint.name!r}, which needs three "
                        f"rotation channels and none or all three position channels; it has "
                        f"{' '.join(joint.channels) or 'none'}")
    r = np.eye(3)
    for ch in rotations:
        r = r @ axis_matrices(ch[0], values[:, column[ch]])
    angles = euler_from_matrix(turn @ r, "".join(ch[0] for ch in rotations))
    values[:, [column[ch] for ch in rotations]] = np.degrees(np.unwrap(np.radians(angles), axis=0))
    joint.offset = turn @ joint.offset
    if positions:
        xyz = [column[f"{a}position"] for a in "XYZ"]
        values[:, xyz] = values[:, xyz] @ turn.T


def vertical_axis(positions: list[np.ndarray], every: int = 10) -> tuple[str, np.ndarray]:
    """The axis the bodies extend along most (the median over frames of each axis's extent over the joints), and
    those extents: a standing or walking body is taller than it is wide or deep, so a corpus whose long axis is
    not Y is most likely not Y-up."""
    extents = np.concatenate([p[::every].max(axis=1) - p[::every].min(axis=1) for p in positions if len(p)])
    median = np.median(extents, axis=0)
    return "xyz"[int(np.argmax(median))], median


__all__ = ["AxesError", "UNITS_IN_CM", "UP_AXES", "Z_UP_TO_Y_UP", "check_up", "length_scale", "oriented", "turned",
           "vertical_axis"]
