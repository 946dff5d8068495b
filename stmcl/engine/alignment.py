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


def square_from_features(a: Features, frames, cols=None) -> tuple[np.ndarray, np.ndarray]:
    """D and θ between every two of ``frames`` ([n, n] each; D symmetric, θ antisymmetric), as
    :func:`pairs_from_features` gives them for each pair to float rounding, float64: :func:`pair_terms`' sums
    over the window and the joints for all pairs at once are three matrix products of the frames' window
    features ([n, T (2J + 2)] each), so a set of a thousand frames takes BLAS a fraction of a second instead of
    half a million window loops, and one frame's row a few operations. With ``cols``: between each of
    ``frames`` and each of cols ([n, len(cols)], no symmetry imposed)."""
    rows = np.asarray(frames, dtype=np.int64)
    cols = rows if cols is None else np.asarray(cols, dtype=np.int64)
    wt, wj = a.spec.time_weights, a.spec.joint_weights
    # heights about one level: the window's −½ Σ wt (my − my')² is expanded below, so keep its terms small
    level = float(np.mean(a.my[rows])) if len(rows) else 0.0

    def window(f):  # [n, T, ·] per window point: ux, uz, dx, dz, v, my − level
        g = a.frames[f]
        return a.ux[g], a.uz[g], a.dx[f][..., None], a.dz[f][..., None], a.v[g], (a.my[f] - level)[..., None]

    ux, uz, dx, dz, v, my = window(rows)
    cux, cuz, cdx, cdz, cv, cmy = window(cols)
    t, j = wt[None, :, None], (wt[:, None] * wj[None, :])[None]
    left = np.concatenate([ux * j, uz * j, dx * t, dz * t], axis=2).reshape(len(rows), -1)
    den = left @ np.concatenate([cux, cuz, cdx, cdz], axis=2).reshape(len(cols), -1).T
    num = left @ np.concatenate([cuz, -cux, cdz, -cdx], axis=2).reshape(len(cols), -1).T
    ver = (np.concatenate([v * j, my * t], axis=2).reshape(len(rows), -1)
           @ np.concatenate([cv, cmy], axis=2).reshape(len(cols), -1).T)
    ver -= 0.5 * ((my[..., 0] ** 2) @ wt)[:, None] + 0.5 * ((cmy[..., 0] ** 2) @ wt)[None, :]
    d = np.maximum(a.self_term[rows][:, None] + a.self_term[cols][None, :] - 2 * ver - 2 * np.hypot(num, den), 0.0)
    theta = np.arctan2(num, den)
    if cols is rows:  # one value per pair, whichever order it is asked in
        upper = np.triu(np.ones(d.shape, dtype=bool))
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
