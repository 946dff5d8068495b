"""Alignments for pair lists from the per-frame features (the formulas in clouds.py)."""

from __future__ import annotations

import numpy as np

from ..clouds import Features


def pair_terms(a: Features, b: Features, rows, cols, dtype=np.float64):
    """a (den), b (num), c (vertical) cross terms for pairs, looping over the window (2h+1)."""
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    wt, wj = a.spec.time_weights, a.spec.joint_weights
    den = np.zeros(len(rows), dtype)
    num = np.zeros(len(rows), dtype)
    ver = np.zeros(len(rows), dtype)
    for t in range(len(wt)):
        f, g = a.frames[rows, t], b.frames[cols, t]
        uxf, uzf, vf = a.ux[f], a.uz[f], a.v[f]
        uxg, uzg, vg = b.ux[g], b.uz[g], b.v[g]
        dxi, dzi, dxj, dzj = a.dx[rows, t], a.dz[rows, t], b.dx[cols, t], b.dz[cols, t]
        den += wt[t] * (((uxf * uxg + uzf * uzg) @ wj) + dxi * dxj + dzi * dzj)
        num += wt[t] * (((uxf * uzg - uzf * uxg) @ wj) + dxi * dzj - dzi * dxj)
        ver += wt[t] * (((vf * vg) @ wj) - 0.5 * (a.my[rows, t] - b.my[cols, t]) ** 2)
    return den, num, ver


def square_from_features(a: Features, frames) -> tuple[np.ndarray, np.ndarray]:
    """D and θ between every two of ``frames`` ([n, n] each; D symmetric, θ antisymmetric), as
    :func:`pairs_from_features` gives them for each pair, float64: per window frame, the joint sums of
    :func:`pair_terms` for all pairs at once are one matrix product of the frames' features ([n, 2J + 2] each),
    so a set of a thousand frames takes BLAS a fraction of a second instead of half a million window loops."""
    frames = np.asarray(frames, dtype=np.int64)
    wt, wj = a.spec.time_weights, a.spec.joint_weights
    n = len(frames)
    den, num, ver = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for t in range(len(wt)):
        f = a.frames[frames, t]
        ux, uz, v = a.ux[f], a.uz[f], a.v[f]
        dx, dz = a.dx[frames, t][:, None], a.dz[frames, t][:, None]
        my = a.my[frames, t]
        left = np.concatenate([ux * wj, uz * wj, dx, dz], axis=1)
        den += wt[t] * (left @ np.concatenate([ux, uz, dx, dz], axis=1).T)
        num += wt[t] * (left @ np.concatenate([uz, -ux, dz, -dx], axis=1).T)
        ver += wt[t] * ((v * wj) @ v.T - 0.5 * (my[:, None] - my[None, :]) ** 2)
    self_term = a.self_term[frames]
    d = np.maximum(self_term[:, None] + self_term[None, :] - 2 * ver - 2 * np.hypot(num, den), 0.0)
    theta = np.arctan2(num, den)
    upper = np.triu(np.ones((n, n), dtype=bool))  # one value per pair, whichever order it is asked in
    d = np.where(upper, d, d.T)
    theta = np.where(upper, theta, -theta.T)
    return d, theta


def pairs_from_features(a: Features, b: Features, rows, cols):
    """D, θ, x0, z0 for pairs (rows[n] of a, cols[n] of b), float64."""
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    den, num, ver = pair_terms(a, b, rows, cols)
    d = np.maximum(a.self_term[rows] + b.self_term[cols] - 2 * ver - 2 * np.hypot(num, den), 0.0)
    theta = np.arctan2(num, den)
    c, s = np.cos(theta), np.sin(theta)
    xb, zb = b.xbar[cols], b.zbar[cols]
    x0 = a.xbar[rows] - xb * c - zb * s
    z0 = a.zbar[rows] + xb * s - zb * c
    return d, theta, x0, z0
