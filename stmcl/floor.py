"""Floor transforms T = (θ, x0, z0): a rotation about the vertical y and a shift in the floor plane.

    T p = (cosθ·x + sinθ·z + x0,  y,  −sinθ·x + cosθ·z + z0)

Every stage places motion with these (hub members onto their medoid, edges after edges, a walk on the
floor); each of θ, x0, z0 is a number or an array, and the functions broadcast over them. θ is in
radians. The float64 oracle of the distance (reference.py) keeps its own copy of the formula on purpose:
tests compare this production code with it.
"""

from __future__ import annotations

import numpy as np


def identity(n: int | None = None):
    """The identity transform, or n of them as arrays."""
    if n is None:
        return 0.0, 0.0, 0.0
    z = np.zeros(n)
    return z, z.copy(), z.copy()


def compose(t1, t2):
    """T1 · T2 (apply T2 first), as (θ, x0, z0)."""
    th1, a1, b1 = t1
    th2, a2, b2 = t2
    c, s = np.cos(th1), np.sin(th1)
    return th1 + th2, c * a2 + s * b2 + a1, -s * a2 + c * b2 + b1


def invert(t):
    """T⁻¹, as (θ, x0, z0)."""
    th, x0, z0 = t
    c, s = np.cos(th), np.sin(th)
    return -th, -(c * x0 - s * z0), -(s * x0 + c * z0)


def apply_points(t, q: np.ndarray) -> np.ndarray:
    """T q for 3-D points q [..., K, 3] and per-cloud parameters, each [...]."""
    theta, x0, z0 = t
    c = np.cos(theta)[..., None]
    s = np.sin(theta)[..., None]
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    return np.stack([c * x + s * z + np.asarray(x0)[..., None], y,
                     -s * x + c * z + np.asarray(z0)[..., None]], axis=-1)


def apply_xz(t, xz: np.ndarray) -> np.ndarray:
    """T applied to floor points xz [..., S, 2]; θ, x0, z0 each [...] (broadcast over S)."""
    th, x0, z0 = (np.asarray(v, dtype=np.float64) for v in t)
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    x, z = xz[..., 0], xz[..., 1]
    return np.stack([c * x + s * z + x0[..., None], -s * x + c * z + z0[..., None]], -1)


def align(p: np.ndarray, q: np.ndarray, w: np.ndarray):
    """The T carrying cloud(s) q onto p with least weighted squared distance, in closed form.

    p, q: [..., K, 3]; w: [K], summing to 1. Returns (D, θ, x0, z0), each [...]; atan2 of the two sums,
    not arctan of their ratio, which lands on the worst rotation half the time."""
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
    moved = apply_points((theta, x0, z0), q)
    d = np.sum(w * np.sum((p - moved) ** 2, axis=-1), axis=-1)
    return d, theta, x0, z0


def align_frames(target: np.ndarray, moving: np.ndarray, weights=None) -> tuple[float, float, float]:
    """The T carrying the points ``moving`` [K, 3] onto ``target`` [K, 3]; equal weights by default."""
    k = target.shape[0]
    w = np.full(k, 1.0 / k) if weights is None else np.asarray(weights) / np.sum(weights)
    _, theta, x0, z0 = align(target, moving, w)
    return float(theta), float(x0), float(z0)


__all__ = ["align", "align_frames", "apply_points", "apply_xz", "compose", "identity", "invert"]
