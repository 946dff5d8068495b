"""Distance fields as images: one EXR per clip pair, a min-pooled overview EXR, a PNG preview.

EXR: single channel ``D``, float32, ZIP compression, row r = frame r of clip_a, column c =
frame c of clip_b; provenance as string header attributes (JSON for structured values).
Arrays are made C-contiguous before writing: OpenEXR's Python binding scrambles strided ones.
"""

from __future__ import annotations

import json
import os

import numpy as np

OVERVIEW_MAX = 4096


def write_exr(path, d: np.ndarray, attributes: dict) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in attributes.items():
        header[key] = value if isinstance(value, str) else json.dumps(value)
    pixels = np.ascontiguousarray(d, dtype=np.float32)
    tmp = os.fspath(path) + ".tmp.exr"
    with OpenEXR.File(header, {"D": pixels}) as f:
        f.write(tmp)
    os.replace(tmp, path)


def read_exr(path) -> tuple[np.ndarray, dict]:
    import OpenEXR

    with OpenEXR.File(os.fspath(path)) as f:
        return np.array(f.channels()["D"].pixels), dict(f.header())


class BlockImages:
    """Assembles each clip pair's block (clip_a ≤ clip_b) from tile views; writes it when complete."""

    def __init__(self, folder, clip_names, clip_starts, attributes: dict, enabled: bool = True):
        self.folder, self.names, self.starts = folder, clip_names, np.asarray(clip_starts)
        self.attributes, self.enabled = attributes, enabled
        self.pending: dict[tuple[int, int], list] = {}
        self.written: list[dict] = []

    def add_piece(self, a: int, b: int, r: int, c: int, piece: np.ndarray):
        """Rows r… of clip a × columns c… of clip b; the block is written once it is complete."""
        if not self.enabled:
            return
        key = (int(a), int(b))
        if key not in self.pending:
            shape = (self.starts[a + 1] - self.starts[a], self.starts[b + 1] - self.starts[b])
            self.pending[key] = [np.full(shape, np.nan, dtype=np.float32), 0]
        block = self.pending[key]
        block[0][r:r + piece.shape[0], c:c + piece.shape[1]] = piece
        block[1] += piece.size
        if block[1] == block[0].size:
            self._write(key, block[0])
            del self.pending[key]

    def _write(self, key, d):
        a, b = key
        name = f"{a:04d}_{b:04d}.exr"
        attrs = dict(self.attributes, clip_a=self.names[a], clip_b=self.names[b])
        write_exr(os.path.join(self.folder, name), d, attrs)
        self.written.append({"file": f"distances/{name}", "clip_a": a, "clip_b": b})

    def finish(self):
        if self.pending:
            raise RuntimeError(f"{len(self.pending)} clip-pair images incomplete: tiles missing")
        return sorted(self.written, key=lambda e: (e["clip_a"], e["clip_b"]))


class Overview:
    """The whole matrix min-pooled by an integer factor to at most OVERVIEW_MAX per side."""

    def __init__(self, n: int, limit: int = OVERVIEW_MAX):
        self.factor = max(1, -(-n // limit))
        side = -(-n // self.factor)
        self.d = np.full((side, side), np.inf, dtype=np.float32)

    def add_pooled(self, gr, gc, pooled):
        ix = np.ix_(gr, gc)
        self.d[ix] = np.minimum(self.d[ix], pooled)


def pool_view(d, rows, cols, factor: int):
    """Min-pool a view d[rows × cols] by ``factor``: (pooled row indices, pooled column indices, minima)."""
    gr, gc = rows // factor, cols // factor
    rstart = np.concatenate([[0], np.nonzero(np.diff(gr))[0] + 1])
    cstart = np.concatenate([[0], np.nonzero(np.diff(gc))[0] + 1])
    pooled = np.minimum.reduceat(np.minimum.reduceat(d, rstart, axis=0), cstart, axis=1)
    return gr[rstart].astype(np.int64), gc[cstart].astype(np.int64), pooled.astype(np.float32)


def clip_pair_pieces(d, rows, cols, clip_of, starts):
    """A view d[rows × cols] split into clip-pair pieces (clip_a ≤ clip_b): (a, b, row in a, column in b, piece)."""
    out = []
    rc, cc = clip_of[rows], clip_of[cols]
    for a in np.unique(rc):
        rsel = np.nonzero(rc == a)[0]
        for b in np.unique(cc[cc >= a]):
            csel = np.nonzero(cc == b)[0]
            piece = np.array(d[rsel[0]:rsel[-1] + 1, csel[0]:csel[-1] + 1], dtype=np.float32)
            out.append((int(a), int(b), int(rows[rsel[0]] - starts[a]), int(cols[csel[0]] - starts[b]), piece))
    return out


def write_preview_png(path, overview: Overview, clip_starts, match_rows=None, match_cols=None, title=""):
    """A picture of the overview (√D, so the small distances show) with clip borders and match frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = np.sqrt(np.where(np.isfinite(overview.d), overview.d, np.nan))
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    im = ax.imshow(img, cmap="magma", interpolation="nearest", origin="upper")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="√D (length units)")
    p = overview.factor
    for s in np.asarray(clip_starts)[1:-1]:
        ax.axhline(s / p - 0.5, color="white", lw=0.3, alpha=0.5)
        ax.axvline(s / p - 0.5, color="white", lw=0.3, alpha=0.5)
    if match_rows is not None and len(match_rows):
        ax.scatter(np.asarray(match_cols) / p, np.asarray(match_rows) / p, s=1.5, c="cyan", marker=".",
                   linewidths=0, label=f"{len(match_rows)} matches")
        ax.legend(loc="upper right", fontsize=7, markerscale=6)
    ax.set_title(title or "frame distances", fontsize=9)
    ax.set_xlabel(f"frame (÷{p})" if p > 1 else "frame")
    ax.set_ylabel(f"frame (÷{p})" if p > 1 else "frame")
    tmp = os.fspath(path) + ".tmp.png"
    fig.savefig(tmp, format="png")
    plt.close(fig)
    os.replace(tmp, path)
