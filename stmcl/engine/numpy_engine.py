"""The numpy engine: matrix products on window clouds centered per window, tiled.

For a tile it builds the rows' and columns' centered clouds (horizontal centroid removed,
heights centered too, then scaled by √w), and gets every cross term from three GEMMs:
  a = A_i·A_j (Σw(x x′ + z z′)),  b = A_i·B_j with B = [z̃, −x̃] (Σw(x z′ − z x′)),  c = Y_i·Y_j.
D = |A_i|² + |A_j|² − 2√(a² + b²) + |Y_i|² + |Y_j|² − 2c + (ȳ_i − ȳ_j)².
Used as the strong baseline and where no OpenCL platform exists; ``dtype=float64`` makes it
an all-pairs oracle for tests (checked against reference.py on sampled rows).
"""

from __future__ import annotations

import numpy as np

from ..clouds import Features
from .alignment import pairs_from_features
from .base import Engine, tile_side


class NumpyEngine(Engine):
    name = "numpy"

    def __init__(self, dtype=np.float32, **kw):
        super().__init__(**kw)
        self.dtype = np.dtype(dtype)
        self.device = f"numpy {np.__version__} ({self.dtype.name})"

    def tile_size(self, a: Features) -> int:
        k = a.frames.shape[1] * len(a.spec.joint_weights)
        # per pair: a, b, c, D and temporaries (~8 values); per row: 5K cloud values ×2 (rows, cols)
        return tile_side(8 * self.dtype.itemsize, self.host_budget, 10 * k * self.dtype.itemsize)

    def _clouds(self, f: Features, r0: int, r1: int):
        """√w-scaled centered clouds of windows r0..r1: A [n, 2K], B [n, 2K], Y [n, K], ȳ [n]."""
        sw = np.sqrt(f.spec.weights)  # [T, Jc]
        fr = f.frames[r0:r1]
        x = (f.dx[r0:r1, :, None] + f.ux[fr]) * sw
        z = (f.dz[r0:r1, :, None] + f.uz[fr]) * sw
        ybar = f.my[r0:r1] @ f.spec.time_weights
        y = ((f.my[r0:r1] - ybar[:, None])[:, :, None] + f.v[fr]) * sw
        n = r1 - r0
        A = np.concatenate([x.reshape(n, -1), z.reshape(n, -1)], 1).astype(self.dtype)
        B = np.concatenate([z.reshape(n, -1), -x.reshape(n, -1)], 1).astype(self.dtype)
        Y = y.reshape(n, -1).astype(self.dtype)
        return A, B, Y, ybar.astype(self.dtype)

    def _prepare(self, a, b):
        self._cache = {}

    def _block(self, f, r0, r1):
        key = (id(f), r0, r1)
        if key not in self._cache:
            if len(self._cache) > 4:
                self._cache.clear()
            A, B, Y, ybar = self._clouds(f, r0, r1)
            self._cache[key] = (A, B, Y, ybar, np.einsum("ij,ij->i", A, A) + np.einsum("ij,ij->i", Y, Y))
        return self._cache[key]

    def _tile(self, a, b, r0, r1, c0, c1):
        Ai, _, Yi, yi, Si = self._block(a, r0, r1)
        Aj, Bj, Yj, yj, Sj = self._block(b, c0, c1)
        den = Ai @ Aj.T
        num = Ai @ Bj.T
        d = np.hypot(num, den, out=num)
        d *= -2
        d -= 2 * (Yi @ Yj.T)
        d += Si[:, None]
        d += Sj[None, :]
        d += np.square(yi[:, None] - yj[None, :])
        np.maximum(d, 0, out=d)
        return d if self.dtype == np.float64 else d.astype(np.float32, copy=False)

    def pairs(self, a, b, rows, cols):
        """D, θ, x0, z0 for listed pairs (float64 arithmetic on the features)."""
        return pairs_from_features(a, b if b is not None else a, rows, cols)
