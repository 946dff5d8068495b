"""Window point clouds, their weights, and the per-frame features the distance engines use.

The cloud of frame i is the kept joints' global positions over frames i−h … i+h of i's own
clip (indices clamped at the clip's ends), weighted by w(t, k) = w_time(t) · w_joint(k),
normalized so Σ w = 1. Because the weights are separable, every windowed cross term of a
pair (i, j) is Σ_t w_time(t) · c(f_i(t), f_j(t)) over per-frame products c: the engines
compute c once per frame pair instead of once per point pair.

Precision: clips travel metres from the origin while D's minima are a few cm². Every frame
is therefore split into its joint-weighted centroid m_f and body-local offsets u_f,k
(|u| ≈ body size), and every window into its weighted horizontal centroid and the
frames' centroid displacements d_i,t = m_f − x̄_i. Then, exactly (because Σ_k w_k u_f,k = 0):

  a_ij = Σ_t w_t [Σ_k w_k (ux ux' + uz uz')(f, g) + dx dx' + dz dz']   (den of θ)
  b_ij = Σ_t w_t [Σ_k w_k (ux uz' − uz ux')(f, g) + dx dz' − dz dx']   (num of θ)
  c_ij = Σ_t w_t [Σ_k w_k v v'(f, g) − ½ (my_f − my_g)²]              (vertical)
  D_ij = S_i + S_j − 2 c_ij − 2 √(a_ij² + b_ij²)

with f = f_i(t), g = f_j(t), v the vertical offsets from the frame centroid, and
S_i = Σ_t w_t [dx² + dz² + Σ_k w_k (ux² + uz² + v²)]. No term is large, so float32 is enough.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import StmclError
from .run import read_json

TAPERS = ("none", "linear", "hann")


class CloudError(StmclError):
    """Bad cloud parameters (weights, window): a user error."""


@dataclass
class CloudSpec:
    """How clouds are made: window half-width and the two weight factors (each sums to 1)."""

    window_half: int
    time_weights: np.ndarray  # [2h+1]
    joint_weights: np.ndarray  # [Jc]
    taper: str = "none"
    joint_weights_source: str = "uniform"

    @property
    def window(self) -> int:
        return 2 * self.window_half + 1

    @property
    def weights(self) -> np.ndarray:
        """w(t, k) [2h+1, Jc], sums to 1."""
        return np.outer(self.time_weights, self.joint_weights)

    def describe(self) -> dict:
        return {"window_half": self.window_half, "taper": self.taper,
                "joint_weights": self.joint_weights_source,
                "time_weights": [float(x) for x in self.time_weights],
                "joint_weight_values": [float(x) for x in self.joint_weights]}


def spec_from_description(d: dict) -> CloudSpec:
    """The CloudSpec a run recorded with CloudSpec.describe()."""
    return CloudSpec(int(d["window_half"]), np.asarray(d["time_weights"], dtype=np.float64),
                     np.asarray(d["joint_weight_values"], dtype=np.float64), d.get("taper", "none"),
                     str(d.get("joint_weights", "uniform")))


def default_window_half(fps: float) -> int:
    """h = round(fps / 6): an 11-frame window (1/3 s) at 30 fps."""
    return max(0, int(round(fps / 6.0)))


def time_taper(window_half: int, taper: str = "none") -> np.ndarray:
    """Unnormalized time weights over t = −h … h. 'hann' and 'linear' stay positive at the ends."""
    if taper not in TAPERS:
        raise CloudError(f"taper must be one of {', '.join(TAPERS)}, not {taper!r}")
    t = np.arange(-window_half, window_half + 1, dtype=np.float64)
    if taper == "none":
        return np.ones_like(t)
    if taper == "linear":
        return 1.0 - np.abs(t) / (window_half + 1)
    return 0.5 * (1.0 + np.cos(np.pi * t / (window_half + 1)))


def load_joint_weights(source, joint_names: list[str]) -> np.ndarray:
    """Joint weights from a {name: weight} mapping or JSON file; unlisted joints weigh 1."""
    if isinstance(source, dict):
        table = source
    else:
        table = read_json(source, CloudError, f"--joint-weights {source}")
    if not isinstance(table, dict):
        raise CloudError("--joint-weights must be a JSON object mapping joint name to weight")
    weights = np.ones(len(joint_names))
    index = {n: i for i, n in enumerate(joint_names)}
    for name, value in table.items():
        if name not in index:
            raise CloudError(f"--joint-weights: unknown joint {name!r}; cloud joints are {', '.join(joint_names)}")
        if not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
            raise CloudError(f"--joint-weights: weight of {name!r} must be a finite number ≥ 0, not {value!r}")
        weights[index[name]] = float(value)
    return weights


def check_window(window_half: int, longest_clip: int) -> None:
    """CloudError for a window longer than the longest clip: every window would be one clamped clip end (minutes
    for nothing), and a huge one would allocate its weights before any other check."""
    if 2 * window_half + 1 > longest_clip:
        raise CloudError(f"--window-half {window_half}: a window of {2 * window_half + 1} frames is longer than the "
                         f"longest clip ({longest_clip} frames); use at most {(longest_clip - 1) // 2}")


def make_spec(joint_names: list[str], fps: float, window_half: int | None = None, taper: str = "none",
              joint_weights=None, longest_clip: int | None = None) -> CloudSpec:
    """The window and weights; ``longest_clip`` (frames), when known, bounds the window before it is made."""
    h = default_window_half(fps) if window_half is None else int(window_half)
    if h < 0:
        raise CloudError(f"window half-width must be ≥ 0, not {h}")
    if longest_clip is not None:
        check_window(h, longest_clip)
    wt = time_taper(h, taper)
    wj: np.ndarray
    if joint_weights is None:
        wj, source = np.ones(len(joint_names)), "uniform"
    elif isinstance(joint_weights, np.ndarray):
        wj, source = np.asarray(joint_weights, dtype=np.float64), "array"
    else:
        wj = load_joint_weights(joint_weights, joint_names)
        source = joint_weights if isinstance(joint_weights, str) else "mapping"
    if wj.shape != (len(joint_names),):
        raise CloudError(f"{len(joint_names)} joint weights expected, got {wj.shape}")
    if not np.all(np.isfinite(wj)) or np.any(wj < 0) or wj.sum() <= 0:
        raise CloudError("joint weights must be finite, ≥ 0, and not all zero")
    return CloudSpec(h, wt / wt.sum(), wj / wj.sum(), taper, str(source))


def window_frames(clip_lengths, window_half: int) -> np.ndarray:
    """Corpus frame index of every window point [N, 2h+1], clamped to each frame's own clip."""
    lengths = np.asarray(clip_lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    ends = starts + lengths - 1
    clip_of = np.repeat(np.arange(len(lengths)), lengths)
    frame = np.arange(int(lengths.sum()))
    t = np.arange(-window_half, window_half + 1)
    return np.clip(frame[:, None] + t[None, :], starts[clip_of][:, None], ends[clip_of][:, None])


def window_clouds(positions: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Window clouds [N, 2h+1, Jc, 3] from positions [N, Jc, 3] and window_frames."""
    return positions[frames]


@dataclass
class Features:
    """Per-frame and per-window quantities of one corpus, float64 (engines cast them)."""

    spec: CloudSpec
    frames: np.ndarray  # [N, T] corpus frame of each window point (clamped)
    ux: np.ndarray  # [N, Jc] x offset of each joint from its frame's weighted centroid
    uz: np.ndarray  # [N, Jc]
    v: np.ndarray  # [N, Jc] vertical offset from the frame's weighted centroid height
    centroid: np.ndarray  # [N, 3] joint-weighted centroid of each frame
    dx: np.ndarray  # [N, T] centroid of frame f_i(t) minus the window's horizontal centroid
    dz: np.ndarray  # [N, T]
    my: np.ndarray  # [N, T] centroid height of frame f_i(t)
    self_term: np.ndarray  # [N] S_i
    xbar: np.ndarray  # [N] window's weighted mean x
    zbar: np.ndarray  # [N]

    @property
    def count(self) -> int:
        return int(self.frames.shape[0])


def make_features(positions: np.ndarray, clip_lengths, spec: CloudSpec) -> Features:
    """Features of frames with positions [N, Jc, 3] of the cloud joints."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[1] != len(spec.joint_weights):
        raise CloudError(f"positions must be [frames, {len(spec.joint_weights)}, 3], got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        bad = int(np.argmax(~np.all(np.isfinite(positions), axis=(1, 2))))
        raise CloudError(f"joint positions are not finite (NaN or inf) at corpus frame {bad}")
    lengths = np.asarray(clip_lengths, dtype=np.int64)
    if lengths.sum() != positions.shape[0] or np.any(lengths < 1):
        raise CloudError(f"clip lengths {lengths.tolist()} do not cover {positions.shape[0]} frames "
                         "(every clip needs at least one frame)")
    check_window(spec.window_half, int(lengths.max()))
    wj, wt = spec.joint_weights, spec.time_weights
    centroid = np.einsum("k,nkc->nc", wj, positions)
    u = positions - centroid[:, None, :]
    ux, v, uz = u[..., 0], u[..., 1], u[..., 2]
    frames = window_frames(lengths, spec.window_half)
    mx, mz, my = centroid[frames, 0], centroid[frames, 2], centroid[frames, 1]
    xbar = mx @ wt
    zbar = mz @ wt
    dx, dz = mx - xbar[:, None], mz - zbar[:, None]
    frame_spread = np.einsum("k,nk->n", wj, ux * ux + uz * uz + v * v)
    self_term = (dx * dx + dz * dz + frame_spread[frames]) @ wt
    return Features(spec, frames, ux, uz, v, centroid, dx, dz, my, self_term, xbar, zbar)


__all__ = ["CloudError", "CloudSpec", "Features", "TAPERS", "check_window", "default_window_half", "load_joint_weights",
           "make_features", "make_spec", "spec_from_description", "time_taper", "window_clouds", "window_frames"]
