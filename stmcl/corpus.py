"""A corpus: BVH clips of one skeleton, resampled to one frame rate, with global joint positions.

Frames of all clips are numbered together in clip order ("corpus frame index");
``Corpus.clip_starts`` maps between corpus frames and (clip, frame).
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import os
from dataclasses import dataclass

import numpy as np

from .axes import check_up, oriented, vertical_axis
from .bvh import BvhError, Motion, Skeleton, read_bvh
from .inputs import file_sha256
from .errors import StmclError
from .frames import clip_of_frames
from .skeleton import (axis_matrices, euler_from_matrix, forward_kinematics, matrix_from_quat,
                       quat_from_matrix, quat_slerp, rotation_order)

log = logging.getLogger(__name__)
DEFAULT_FPS = 30.0


class CorpusError(StmclError):
    """Bad corpus input (no files, mismatched skeletons, bad options): a user error."""


@dataclass
class Clip:
    name: str
    path: str
    sha256: str
    native_fps: float
    motion: Motion  # channel values resampled to the corpus rate, on the corpus's skeleton
    positions: np.ndarray  # [F, J, 3] float64, every joint of the skeleton (End Sites included)
    end_sites_replaced: int = 0  # End Site OFFSETs of its file that differed from the corpus skeleton's

    @property
    def frames(self) -> int:
        return self.motion.frames


@dataclass
class Corpus:
    skeleton: Skeleton
    clips: list[Clip]
    fps: float
    position_channels: str
    motion_root: int  # topmost joint whose position changes over the corpus
    cloud_joints: list[int]  # joints kept in the point cloud, by index into skeleton.joints
    up: str = "y"  # the files' vertical axis (turned Y-up on load)
    scale: float = 1.0  # the files' lengths × this on load

    @property
    def frame_counts(self) -> np.ndarray:
        return np.array([c.frames for c in self.clips], dtype=np.int64)

    @property
    def clip_starts(self) -> np.ndarray:
        """Corpus frame index of each clip's first frame, plus the total at the end."""
        return np.concatenate([[0], np.cumsum(self.frame_counts)])

    @property
    def frames(self) -> int:
        return int(self.frame_counts.sum())

    @property
    def positions(self) -> np.ndarray:
        """All clips' global positions concatenated [N, J, 3]."""
        return np.concatenate([c.positions for c in self.clips], axis=0)

    def cloud_positions(self) -> np.ndarray:
        """Positions of the cloud joints [N, Jc, 3] float64."""
        return self.positions[:, self.cloud_joints, :]

    def median_velocity_change(self) -> float:
        """Median over frames of the largest body-joint velocity change between consecutive frames,
        |p(t+1) − 2p(t) + p(t−1)| (the C1 bound of snapped cuts and of hub members' agreement)."""
        changes = [np.linalg.norm(np.diff(c.positions[:, self.cloud_joints], n=2, axis=0), axis=2).max(axis=1)
                   for c in self.clips if c.frames >= 3]
        return float(np.median(np.concatenate(changes))) if changes else float("inf")

    @property
    def cloud_joint_names(self) -> list[str]:
        names = self.skeleton.names
        return [names[j] for j in self.cloud_joints]

    def release_samples(self) -> None:
        """Drop every clip's channel values and joint positions, keeping the frame counts (zero-width arrays): a
        match run that owns its corpus does it once the features and contacts are made (0.46 GB on a
        385,000-frame library), so the matches are merged and written without them."""
        for c in self.clips:
            c.motion = Motion(c.motion.skeleton, c.motion.frame_time, np.empty((c.frames, 0)), c.motion.path)
            c.positions = np.empty((c.frames, 0, 3))

    def locate(self, frame: int) -> tuple[int, int]:
        """(clip index, frame in clip) of a corpus frame index."""
        clip = int(clip_of_frames(self.clip_starts, frame))
        return clip, int(frame - self.clip_starts[clip])


def list_bvh_files(source) -> list[str]:
    """A directory (searched recursively, sorted) or a list of files → BVH paths."""
    if isinstance(source, (str, os.PathLike)):
        source = [source]
    paths: list[str] = []
    for item in source:
        item = os.fspath(item)
        if os.path.isdir(item):
            found = []
            for root, dirs, files in os.walk(item):
                dirs.sort()
                found += [os.path.join(root, f) for f in files if f.lower().endswith(".bvh")]
            if not found:
                raise CorpusError(f"{item}: no .bvh files in this folder")
            paths += sorted(found)
        elif os.path.exists(item):  # a file, or a FIFO or device that read_bvh refuses, saying what it is
            paths.append(item)
        else:
            raise CorpusError(f"{item}: no such file or folder")
    if not paths:
        raise CorpusError("no BVH files given")
    return paths


def parse_fps(value) -> float | None:
    """'native' → None (keep the files' rate); else a positive number."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "native"):
        return None
    try:
        fps = float(value)
    except (TypeError, ValueError):
        raise CorpusError(f"--fps must be a positive number or 'native', not {value!r}") from None
    if not (np.isfinite(fps) and fps > 0):
        raise CorpusError(f"--fps must be a positive number or 'native', not {value!r}")
    return fps


MAX_COORDINATE = 1e9  # joint positions beyond this (any unit) are a broken file: their squares leave float32
MAX_CLIP_FRAMES = 10_000_000  # 3.8 days at 30 fps: more is a unit mistake, and would not fit in memory
MEMORY_ENV = "STMCL_CORPUS_MEMORY_MIB"  # the corpus's memory budget, MiB; default: half this machine's memory


def memory_budget() -> tuple[int, str]:
    """Bytes the corpus (channel values, joint positions, forward kinematics) may take, and where that number
    comes from: STMCL_CORPUS_MEMORY_MIB, or half the machine's physical memory."""
    value = os.environ.get(MEMORY_ENV)
    if value:
        try:
            mib = float(value)
        except ValueError:
            raise CorpusError(f"{MEMORY_ENV}={value!r}: not a number of MiB") from None
        if not (math.isfinite(mib) and mib > 0):
            raise CorpusError(f"{MEMORY_ENV}={value!r}: not a positive number of MiB")
        return int(mib * 2**20), MEMORY_ENV
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2, f"half this machine's memory; {MEMORY_ENV}"
    except (ValueError, OSError, AttributeError):
        return 8 << 30, f"a default; {MEMORY_ENV}"


def clip_bytes(frames: float, joints: int, channels: int) -> float:
    """Memory a clip takes while it is loaded: values (read and resampled), positions and the rotation
    matrices of forward kinematics (float64), with numpy's temporaries."""
    return frames * (4 * channels * 8 + joints * (3 + 2 * 9) * 8 * 2)


def resampled_frames(motion: Motion, fps: float | None) -> float:
    """How many frames the motion has at ``fps`` (None: native); CorpusError past MAX_CLIP_FRAMES."""
    if fps is None:
        return motion.frames
    frames = (motion.frames - 1) * (fps / motion.fps) + 1
    if not (math.isfinite(frames) and frames <= MAX_CLIP_FRAMES):
        raise CorpusError(f"{motion.path}: {motion.frames} frames at {motion.fps:.6g} fps would be {frames:.3g} frames "
                          f"at {fps:g} fps; a clip is limited to {MAX_CLIP_FRAMES:,} frames (check 'Frame Time' and "
                          "--fps)")
    return frames


def resample(motion: Motion, fps: float) -> Motion:
    """Resample channel values to ``fps``.

    An integer ratio keeps frames 0, r, 2r, … exactly. Any other ratio interpolates:
    position channels linearly, each joint's rotation by quaternion slerp, written back as
    Euler angles in the joint's own channel order (so ±180° wraps never blend through 0).
    """
    native = motion.fps
    ratio = native / fps
    nearest = round(ratio)
    if nearest >= 1 and abs(ratio - nearest) < 1e-4 * nearest:
        values = motion.values[::nearest].copy()
        return Motion(motion.skeleton, motion.frame_time * nearest, values, motion.path)
    resampled_frames(motion, fps)
    count = int(np.floor((motion.frames - 1) / ratio + 1e-9)) + 1
    src = np.minimum(np.arange(count) * ratio, motion.frames - 1)
    i0 = np.floor(src).astype(np.int64)
    i1 = np.minimum(i0 + 1, motion.frames - 1)
    u = src - i0
    old = motion.values
    new = old[i0] * (1 - u[:, None]) + old[i1] * u[:, None]  # right for positions; rotations below
    for joint, sl in zip(motion.skeleton.joints, motion.skeleton.channel_slices()):
        cols = [c for ch, c in zip(joint.channels, range(sl.start, sl.stop)) if ch.endswith("rotation")]
        if not cols:
            continue
        order = rotation_order(joint.channels)
        if len(order) == 3 and len(set(order)) == 3:
            mats = [axis_matrices(order[n], old[:, cols[n]]) for n in range(3)]
            q = quat_from_matrix(mats[0] @ mats[1] @ mats[2])
            qn = quat_slerp(q[i0], q[i1], u)
            new[:, cols] = euler_from_matrix(matrix_from_quat(qn), order)
        else:  # one or two rotation channels: interpolate unwrapped angles
            ang = np.degrees(np.unwrap(np.radians(old[:, cols]), axis=0))
            new[:, cols] = ang[i0] * (1 - u[:, None]) + ang[i1] * u[:, None]
    return Motion(motion.skeleton, 1.0 / fps, new, motion.path)


def _first_difference(ref: Skeleton, other: Skeleton) -> str | None:
    a, b = ref.topology(), other.topology()
    for n, (ja, jb) in enumerate(zip(a, b)):
        if ja != jb:
            return (f"joint {n} is {jb[0]!r} (parent {jb[1]!r}) where it has "
                    f"{ja[0]!r} (parent {ja[1]!r})")
    if len(a) != len(b):
        extra = (b if len(b) > len(a) else a)[min(len(a), len(b))][0]
        return f"{len(b)} joints where it has {len(a)} (first unmatched: {extra!r})"
    for joint_a, joint_b in zip(ref.joints, other.joints):  # the same names in another rotation order: another skeleton
        if joint_a.channels != joint_b.channels:
            return (f"joint {joint_b.name!r} has channels {' '.join(joint_b.channels) or 'none'} where it has "
                    f"{' '.join(joint_a.channels) or 'none'}")
    return None


OFFSET_TOLERANCE = 1e-3  # × the longest bone: OFFSETs closer than this are one skeleton (print rounding)


def placing_offsets(skeleton: Skeleton, position_channels: str) -> np.ndarray:
    """[J, 3]: each joint's OFFSET where it places the joint, NaN where X/Y/Z position channels replace it."""
    offsets = skeleton.offsets
    if position_channels == "replace":
        for n, j in enumerate(skeleton.joints):
            if {"Xposition", "Yposition", "Zposition"} <= set(j.channels):
                offsets[n] = np.nan
    return offsets


def offset_mismatch(ref: Skeleton, other: Skeleton, position_channels: str) -> tuple[str | None, list[int]]:
    """Whether ``other`` (the same joints and channels as ``ref``) is another body: a message naming the joint
    whose placing OFFSET differs most, when one other than an End Site differs by more than OFFSET_TOLERANCE of
    the longest bone; and the End Sites whose OFFSETs differ (no channel moves them: the tips of the last
    bones, which exporters write as they like; the corpus uses ``ref``'s)."""
    a, b = placing_offsets(ref, position_channels), placing_offsets(other, position_channels)
    longest = float(np.nanmax(np.linalg.norm(a, axis=1), initial=0.0))
    gap = np.nan_to_num(np.abs(a - b).max(axis=1), nan=0.0)
    tips = [n for n, j in enumerate(ref.joints) if j.end_site and gap[n] > 0]
    body = np.where([not j.end_site for j in ref.joints], gap, 0.0)
    worst = int(np.argmax(body))
    if body[worst] <= OFFSET_TOLERANCE * longest:
        return None, tips
    name = ref.joints[worst].name
    return (f"joint {name!r} has OFFSET {_xyz(b[worst])} where it has {_xyz(a[worst])} (another body: stmcl "
            "matches and snaps clips of one skeleton; retarget the clips onto one first)"), tips


def _xyz(v: np.ndarray) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _is_ancestor_or_self(skeleton: Skeleton, a: int, b: int) -> bool:
    while b >= 0:
        if b == a:
            return True
        b = skeleton.joints[b].parent
    return False


def find_motion_root(skeleton: Skeleton, positions: list[np.ndarray]) -> int:
    """The topmost joint whose global position changes in every clip (where anything moves).

    Per clip, the topmost moving joint; the corpus's motion root is the deepest of these when
    they lie on one chain. A helper above it that carries the trajectory in a few files only
    (the shared mini corpus has one) is then still a helper, not a body point.
    """
    depth = skeleton.depths
    tops = []
    for p in positions:
        spread = (p.max(axis=0) - p.min(axis=0)).max(axis=1)
        scale = max(float(np.abs(p).max()), 1.0)
        moving = [n for n in range(len(skeleton.joints)) if spread[n] > 1e-9 * scale]
        if moving:
            tops.append(min(moving, key=lambda n: (depth[n], n)))
    if not tops:
        return 0
    deepest = max(tops, key=lambda n: (depth[n], n))
    if all(_is_ancestor_or_self(skeleton, t, deepest) for t in tops):
        return deepest
    return min(tops, key=lambda n: (depth[n], n))


def default_cloud_joints(skeleton: Skeleton, motion_root: int) -> list[int]:
    """Every ROOT/JOINT except End Sites and the static helpers above the motion root."""
    ancestors = set()
    p = skeleton.joints[motion_root].parent
    while p >= 0:
        ancestors.add(p)
        p = skeleton.joints[p].parent
    return [n for n, j in enumerate(skeleton.joints) if not j.end_site and n not in ancestors]


def _read_files(paths: list[str], progress, skip_mismatched: bool):
    """The reference skeleton's file and skeleton, and (path, Motion) of every file in order, read one at a
    time as they are taken: the first file's skeleton, or with ``skip_mismatched`` the one most files share
    (so one odd file first does not make every good one "mismatched"; every file is then read first, and
    each let go once taken)."""
    files = iter(progress(paths) if progress else paths)
    if not skip_mismatched:
        first = next(files)
        motion = read_bvh(first)
        return first, motion.skeleton, itertools.chain([(first, motion)], ((p, read_bvh(p)) for p in files))
    motions = [read_bvh(path) for path in files]
    shapes = [tuple(m.skeleton.topology()) for m in motions]
    counts = collections.Counter(shapes)
    ref = max(range(len(motions)), key=lambda k: (counts[shapes[k]], -k))

    def taken():
        for k, path in enumerate(paths):
            motion, motions[k] = motions[k], None
            yield path, motion

    return paths[ref], motions[ref].skeleton, taken()


def load_corpus(source, fps=DEFAULT_FPS, position_channels: str = "replace", skip_mismatched: bool = False,
                joints: list[str] | None = None, progress=None, up: str = "y", scale: float = 1.0) -> Corpus:
    """Load BVH clips of one skeleton; raise CorpusError/BvhError on bad input.

    ``source``: a folder (searched recursively, sorted), a BVH file, or a list of them. ``fps``: frames per
    second every clip is resampled to (integer ratios keep every r-th frame, others slerp), or "native".
    ``position_channels``: "replace" (position channels replace the OFFSET) or "add". ``joints``: names of
    the point-cloud joints (default: all but End Sites and static helpers above the motion root).
    ``progress`` wraps the list of files as they are read. ``up``: the files' vertical axis, "y" or "z" (turned
    Y-up), and ``scale``: what their lengths are multiplied by (see :mod:`stmcl.axes`). Joint positions are in
    the files' units × scale.
    """
    check_up(up)
    target = parse_fps(fps)
    paths = list_bvh_files(source)
    clips: list[Clip] = []
    rates = set()
    ref_path, skeleton, motions = _read_files(paths, progress, skip_mismatched)
    (budget, budget_from), held = memory_budget(), 0.0
    body, body_path = None, ref_path  # the first clip's skeleton: its OFFSETs are the corpus's
    for path, motion in motions:
        motion = oriented(motion, up, scale)
        diff, against = _first_difference(skeleton, motion.skeleton), ref_path
        tips: list[int] = []
        if not diff and body is not None:
            (diff, tips), against = offset_mismatch(body, motion.skeleton, position_channels), body_path
        if diff:
            msg = f"{path}: skeleton differs from {against}: {diff}"
            if skip_mismatched:
                log.warning("skipping %s", msg)
                continue
            raise CorpusError(msg + " (use --skip-mismatched to skip such files)")
        if body is None:
            body, body_path = motion.skeleton, path
        elif motion.skeleton is not body:  # converted, not merged: FK, snap and synth see one body
            motion = Motion(body, motion.frame_time, motion.values, motion.path)
        native = motion.fps
        rates.add(round(native, 4))
        frames = resampled_frames(motion, target)
        need = clip_bytes(frames, len(motion.skeleton.joints), motion.skeleton.channel_count)
        if held + need > budget:  # checked before the allocation, not found by MemoryError minutes later
            raise CorpusError(f"{path}: {frames:,.0f} frames of {len(motion.skeleton.joints)} joints need about "
                              f"{need / 2**30:.3g} GiB in memory while loading, with {held / 2**30:.3g} GiB held by the "
                              f"clips before it; the budget is {budget / 2**30:.3g} GiB ({budget_from}); check "
                              "'Frame Time' and --fps, or load fewer clips")
        held += frames * (motion.skeleton.channel_count + 3 * len(motion.skeleton.joints)) * 8  # what stays
        resampled = resample(motion, target) if target else motion
        positions, _ = forward_kinematics(motion.skeleton, resampled.values, position_channels)
        bad = ~np.all(np.isfinite(positions) & (np.abs(positions) <= MAX_COORDINATE), axis=(1, 2))
        if np.any(bad):  # squared in every distance: float32 would overflow silently
            f = int(np.argmax(bad))
            raise CorpusError(f"{path}: frame {f} puts a joint at {np.abs(positions[f]).max():.3g} units from the "
                              f"origin; joint positions must be finite and within {MAX_COORDINATE:.0e}")
        name = os.path.splitext(os.path.basename(path))[0]
        clips.append(Clip(name, os.path.abspath(path), file_sha256(path), native, resampled, positions, len(tips)))
    if target is None and len(rates) > 1:
        raise CorpusError(f"--fps native needs one frame rate, but the files have {sorted(rates)}; "
                          "choose one with --fps N")
    corpus_fps = target if target else clips[0].native_fps
    names = [c.name for c in clips]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise CorpusError(f"two clips are named {dup!r}; clip names (file names without .bvh) must be unique")
    converted = [c for c in clips if c.end_sites_replaced]
    if converted:
        log.info("%d of %d clips have other End Site OFFSETs than %s: the corpus uses its (End Sites carry no motion)",
                 len(converted), len(clips), clips[0].path)
    skeleton = body if body is not None else skeleton
    root = find_motion_root(skeleton, [c.positions for c in clips])
    _warn_if_not_y_up([c.positions for c in clips], skeleton, root, up)
    if joints:
        index = {n: i for i, n in enumerate(skeleton.names)}
        unknown = [n for n in joints if n not in index]
        if unknown:
            raise CorpusError(f"--joints: unknown joint {unknown[0]!r}; the skeleton has {', '.join(skeleton.names)}")
        cloud = [index[n] for n in joints]
    else:
        cloud = default_cloud_joints(skeleton, root)
    return Corpus(skeleton, clips, corpus_fps, position_channels, root, cloud, up, scale)


def _warn_if_not_y_up(positions: list[np.ndarray], skeleton: Skeleton, root: int, up: str) -> None:
    """A warning when the bodies, as loaded, extend along another axis than Y most (a Z-up file read as Y-up:
    its matches and contacts are wrong without a word otherwise). The body: the motion root and the joints below
    it (a static helper at the origin would stretch the extent along the way the clips travel)."""
    body = sorted(n for n in range(len(skeleton.joints)) if _is_ancestor_or_self(skeleton, root, n))
    axis, extent = vertical_axis([p[:, body] for p in positions])
    if axis != "y" and extent["xyz".index(axis)] > 1.5 * extent[1]:
        hint = "rerun with --up z" if axis == "z" and up == "y" else "check --up"
        log.warning("the clips look %s-up, not Y-up: their bodies extend %.3g units along %s and %.3g along Y "
                    "(the median over frames); %s", axis.upper(), extent["xyz".index(axis)], axis.upper(),
                    extent[1], hint)


def load_corpus_from_manifest(manifest: dict) -> Corpus:
    """The corpus a match run was made from, checked against the recorded sha256 of every file."""
    paths = [c["path"] for c in manifest["clips"]]
    for clip in manifest["clips"]:
        if not os.path.isfile(clip["path"]):
            raise CorpusError(f"{clip['path']}: clip {clip['name']!r} of this run is gone; rerun stmcl match")
        if file_sha256(clip["path"]) != clip["sha256"]:
            raise CorpusError(f"{clip['path']}: clip {clip['name']!r} changed since the match run "
                              "(sha256 differs); rerun stmcl match")
    corpus = load_corpus(paths, fps=manifest["fps"], position_channels=manifest.get("position_channels", "replace"),
                         joints=manifest["joints"], up=manifest.get("up", "y"), scale=manifest.get("scale", 1.0))
    if [c.frames for c in corpus.clips] != [c["frames"] for c in manifest["clips"]]:
        raise CorpusError("the clips' frame counts differ from the run's manifest; rerun stmcl match")
    return corpus


__all__ = ["BvhError", "Clip", "Corpus", "CorpusError", "load_corpus", "list_bvh_files", "resample"]
