"""The seed's frame distance in float64, written to be read, not to be fast: the oracle.

    D(Fi, Fj) = min over θ, x0, z0 of Σ_k w_k |p_ik − T p_jk|²,   Σ_k w_k = 1,
    T p = (cosθ·x + sinθ·z + x0,  y,  −sinθ·x + cosθ·z + z0).

Closed form (bars are weighted means; primes are Fj's cloud):
    θ  = atan2( Σw(x z′ − x′ z) − (x̄ z̄′ − x̄′ z̄),  Σw(x x′ + z z′) − (x̄ x̄′ + z̄ z̄′) )
    x0 = x̄ − x̄′ cosθ − z̄′ sinθ
    z0 = z̄ + x̄′ sinθ − z̄′ cosθ
atan2, not arctan of the ratio: the ratio form lands on the maximum half the time.
D is then evaluated directly as the weighted sum of squared differences after applying T.
"""

from __future__ import annotations

import numpy as np

from .clouds import CloudSpec, window_clouds, window_frames


def align(p: np.ndarray, q: np.ndarray, w: np.ndarray):
    """Best (θ, x0, z0) carrying cloud(s) q onto p, and the distance D.

    p, q: [..., K, 3]; w: [K], sums to 1. Returns D, theta, x0, z0, each [...].
    """
    x, z = p[..., 0], p[..., 2]
    xq, zq = q[..., 0], q[..., 2]
    xbar, zbar = np.sum(w * x, -1), np.sum(w * z, -1)
    xqbar, zqbar = np.sum(w * xq, -1), np.sum(w * zq, -1)
    num = np.sum(w * (x * zq - xq * z), -1) - (xbar * zqbar - xqbar * zbar)
    den = np.sum(w * (x * xq + z * zq), -1) - (xbar * xqbar + zbar * zqbar)
    theta = np.arctan2(num, den)
    c, s = np.cos(theta), np.sin(theta)
    x0 = xbar - xqbar * c - zqbar * s
    z0 = zbar + xqbar * s - zqbar * c
    moved = apply_transform(q, theta, x0, z0)
    d = np.sum(w * np.sum((p - moved) ** 2, axis=-1), axis=-1)
    return d, theta, x0, z0


def apply_transform(q: np.ndarray, theta, x0, z0) -> np.ndarray:
    """T q for points q [..., K, 3] and per-cloud parameters [...]."""
    c = np.cos(theta)[..., None]
    s = np.sin(theta)[..., None]
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    return np.stack([c * x + s * z + np.asarray(x0)[..., None], y,
                     -s * x + c * z + np.asarray(z0)[..., None]], axis=-1)


class Reference:
    """The oracle over one corpus (or two): flat window clouds and weights in float64."""

    def __init__(self, positions, clip_lengths, spec: CloudSpec, positions_b=None, clip_lengths_b=None):
        self.spec = spec
        self.w = spec.weights.reshape(-1)
        self.clouds_a = self._clouds(positions, clip_lengths)
        self.clouds_b = self.clouds_a if positions_b is None else self._clouds(positions_b, clip_lengths_b)

    def _clouds(self, positions, clip_lengths):
        frames = window_frames(clip_lengths, self.spec.window_half)
        c = window_clouds(np.asarray(positions, dtype=np.float64), frames)
        return c.reshape(c.shape[0], -1, 3)  # [N, T·Jc, 3], t-major like spec.weights

    def pairs(self, rows, cols):
        """D, θ, x0, z0 for pairs (rows[n], cols[n])."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        return align(self.clouds_a[rows], self.clouds_b[cols], self.w)

    def row(self, i, cols=None):
        """D(i, ·) over all (or the given) columns."""
        cols = np.arange(len(self.clouds_b)) if cols is None else np.asarray(cols)
        return align(np.broadcast_to(self.clouds_a[i], (len(cols),) + self.clouds_a[i].shape),
                     self.clouds_b[cols], self.w)[0]

    def matrix(self):
        """The full matrix D [Na, Nb]: only for small corpora."""
        return np.stack([self.row(i) for i in range(len(self.clouds_a))])
