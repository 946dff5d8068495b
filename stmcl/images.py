"""Distance fields as images: one EXR per clip pair, a min-pooled overview EXR, a PNG preview.

EXR: single channel ``D``, float32, no compression (``EXR_COMPRESSION``: float32 distances hardly
compress losslessly, ZIP saved 2 % at 7× the write time; bench/images.py, bench/NOTES.md), row r =
frame r of clip_a, column c = frame c of clip_b; provenance as string header attributes (JSON for
structured values). Arrays are made C-contiguous before writing: OpenEXR's Python binding scrambles
strided ones. :class:`BlockImages` writes on one background thread, so the writing overlaps the
distance computation.
"""

from __future__ import annotations

import collections
import errno
import functools
import json
import os
import threading
import weakref

import numpy as np

from .run import atomic_path, atomic_save_figure

OVERVIEW_MAX = 4096
EXR_COMPRESSION = "NO_COMPRESSION"  # the OpenEXR constant every EXR is written with (lossless)
EXR_THREADS = 0  # OpenEXR's global thread count: 0 = encode in the calling thread (threads only cost here)
WRITER_QUEUE_BYTES = 256 * 2**20  # completed blocks waiting for (or in) the writer thread, at most

_OPENEXR_CONFIGURED = False
_STRERROR = sorted(((os.strerror(code), code) for code in errno.errorcode), key=lambda t: -len(t[0]))


def _openexr():
    """The OpenEXR module, its global thread count set to EXR_THREADS on first use."""
    global _OPENEXR_CONFIGURED
    import OpenEXR  # OpenEXR: only for .exr files (~5 ms to import)

    if not _OPENEXR_CONFIGURED:
        OpenEXR.set_global_thread_count(EXR_THREADS)
        _OPENEXR_CONFIGURED = True
    return OpenEXR


def _as_os_error(exc: BaseException, path: str):
    """OpenEXR reports failed opens and writes as RuntimeError("… <strerror>."): the OSError it means,
    or None when the message names no errno."""
    if not isinstance(exc, RuntimeError):
        return None
    message = str(exc).rstrip(". ")
    for text, code in _STRERROR:  # longest first
        if message == text or message.endswith(". " + text):
            return OSError(code, text, path)
    return None


def write_exr(path, d: np.ndarray, attributes: dict, *, compression=None) -> None:
    """Write D as an EXR (channel ``D``, float32) atomically (run.atomic_path).
    ``compression``: an OpenEXR compression constant (default ``EXR_COMPRESSION``). I/O failures
    raise OSError (the temporary file is removed)."""
    OpenEXR = _openexr()

    if compression is None:
        compression = getattr(OpenEXR, EXR_COMPRESSION)
    header = {"compression": compression, "type": OpenEXR.scanlineimage}
    for key, value in attributes.items():
        header[key] = value if isinstance(value, str) else json.dumps(value)
    pixels = np.ascontiguousarray(d, dtype=np.float32)
    try:
        with atomic_path(path) as tmp, OpenEXR.File(header, {"D": pixels}) as f:
            f.write(tmp)
    except BaseException as exc:
        error = _as_os_error(exc, os.fspath(path))
        if error is not None:
            raise error from exc
        raise


def read_exr(path) -> tuple[np.ndarray, dict]:
    import OpenEXR  # OpenEXR: only for .exr files (~5 ms to import)

    with OpenEXR.File(os.fspath(path)) as f:
        return np.array(f.channels()["D"].pixels), dict(f.header())


def _write_block(folder, names, attributes, written: list, key, d) -> None:
    a, b = key
    name = f"{a:04d}_{b:04d}.exr"
    write_exr(os.path.join(folder, name), d, dict(attributes, clip_a=names[a], clip_b=names[b]))
    written.append({"file": f"distances/{name}", "clip_a": a, "clip_b": b})


class _Writer:
    """One background thread that calls ``write(key, d)`` for queued blocks, in order.

    The queue holds at most ``limit`` bytes (the block being written included; one block larger
    than that still passes alone): ``put`` waits while it is full. After a failed write the thread
    keeps taking blocks without writing them (so ``put`` never waits forever) and keeps the first
    error in ``error``. Holds no reference to its owner, so an abandoned owner can be collected.
    """

    def __init__(self, write, limit: int):
        self.write, self.limit = write, int(limit)
        self.cond = threading.Condition()
        self.queue: collections.deque = collections.deque()
        self.queued = 0
        self.error: BaseException | None = None
        self.draining = False  # finish: write what is queued, then end
        self.dropped = False  # close: end after the write in progress, write nothing more
        self.thread = threading.Thread(target=self._run, name="stmcl-exr-writer", daemon=True)
        self.thread.start()

    def put(self, key, d: np.ndarray) -> None:
        with self.cond:
            while (self.queue and self.queued + d.nbytes > self.limit
                   and self.error is None and not self.dropped):
                if not self.cond.wait(timeout=1.0) and not self.thread.is_alive():
                    raise RuntimeError("the EXR writer thread ended unexpectedly")
            if self.dropped:
                return
            self.queue.append((key, d))
            self.queued += d.nbytes
            self.cond.notify_all()

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.queue and not self.draining and not self.dropped:
                    self.cond.wait()
                if self.dropped or not self.queue:
                    return
                key, d = self.queue[0]  # stays queued (and counted) while it is written
                skip = self.error is not None
            if not skip:
                try:
                    self.write(key, d)
                except BaseException as exc:  # noqa: BLE001 - handed to the owner's thread
                    with self.cond:
                        self.error = exc
            with self.cond:
                self.queue.popleft()
                self.queued -= d.nbytes
                self.cond.notify_all()

    def _stop(self, drop: bool) -> None:
        with self.cond:
            if drop:
                self.dropped = True
            self.draining = True
            self.cond.notify_all()
        if threading.current_thread() is not self.thread:
            self.thread.join()
            if drop:
                self.queue.clear()
                self.queued = 0

    def finish(self) -> None:
        """Write everything queued, then end the thread."""
        self._stop(drop=False)

    def close(self) -> None:
        """End the thread after the write in progress; queued blocks are not written."""
        self._stop(drop=True)


class BlockImages:
    """Assembles each clip pair's block (clip_a ≤ clip_b) from tile views; when a block is complete,
    a background writer thread writes it (started with the first block; at most ``queue_bytes``
    of blocks wait for it, ``add_piece`` waits while that is full).

    ``finish()`` waits for every write and returns the written entries sorted, or raises the first
    write error as it was raised (an OSError stays an OSError). ``close()`` (also on leaving a
    ``with`` block) ends the thread without writing more: for a run that is being aborted, after
    which nothing touches the folder; safe to call twice and after ``finish()``. A write error also
    surfaces from the next ``add_piece``. ``enabled=False``: nothing is kept or written, no thread.
    """

    def __init__(self, folder, clip_names, clip_starts, attributes: dict, enabled: bool = True, *,
                 queue_bytes: int = WRITER_QUEUE_BYTES):
        self.folder, self.names, self.starts = folder, clip_names, np.asarray(clip_starts)
        self.attributes, self.enabled = attributes, enabled
        self.pending: dict[tuple[int, int], list] = {}
        self.written: list[dict] = []
        self.queue_bytes = int(queue_bytes)
        self._writer: _Writer | None = None
        self._closed = self._finished = False

    def add_piece(self, a: int, b: int, r: int, c: int, piece: np.ndarray):
        """Rows r… of clip a × columns c… of clip b; the block is queued for writing once it is complete."""
        if not self.enabled:
            return
        self._check()
        key = (int(a), int(b))
        if key not in self.pending:
            shape = (self.starts[a + 1] - self.starts[a], self.starts[b + 1] - self.starts[b])
            self.pending[key] = [np.full(shape, np.nan, dtype=np.float32), 0]
        block = self.pending[key]
        block[0][r:r + piece.shape[0], c:c + piece.shape[1]] = piece
        block[1] += piece.size
        if block[1] == block[0].size:
            del self.pending[key]
            self._start().put(key, block[0])

    def _start(self) -> _Writer:
        if self._writer is None:
            write = functools.partial(_write_block, self.folder, self.names, self.attributes, self.written)
            self._writer = _Writer(write, self.queue_bytes)
            weakref.finalize(self, self._writer.close)  # an abandoned BlockImages stops its thread
        return self._writer

    def _check(self) -> None:
        if self._closed:
            raise RuntimeError("BlockImages is closed")
        if self._writer is not None and self._writer.error is not None:
            error = self._writer.error
            self.close()
            raise error

    def finish(self):
        """Wait for every write; the written entries sorted by (clip_a, clip_b)."""
        if self._writer is not None:
            if not self._closed:
                self._writer.finish()
            if self._writer.error is not None:
                self.close()
                raise self._writer.error
            if self._writer.queue and not self._closed:
                raise RuntimeError(f"{len(self._writer.queue)} clip-pair images not written: the writer thread ended")
        if self._closed and not self._finished:
            raise RuntimeError("BlockImages was closed before finish(): the images are not all written")
        if self.pending:
            raise RuntimeError(f"{len(self.pending)} clip-pair images incomplete: tiles missing")
        self._finished = True
        return sorted(self.written, key=lambda e: (e["clip_a"], e["clip_b"]))

    def close(self) -> None:
        """Stop the writer thread (after the write in progress) without writing more."""
        self._closed = True
        if self._writer is not None:
            self._writer.close()
        self.pending.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Overview:
    """The whole matrix min-pooled by an integer factor to at most OVERVIEW_MAX per side."""

    def __init__(self, n: int, limit: int = OVERVIEW_MAX):
        self.factor = max(1, -(-n // limit))
        side = -(-n // self.factor)
        self.d = np.full((side, side), np.inf, dtype=np.float32)

    def add_pooled(self, gr, gc, pooled):
        """Pooled minima at pooled rows gr × columns gc (consecutive runs, as tiles give them: a view)."""
        if len(gr) and len(gc) and gr[-1] - gr[0] == len(gr) - 1 and gc[-1] - gc[0] == len(gc) - 1:
            view = self.d[int(gr[0]):int(gr[-1]) + 1, int(gc[0]):int(gc[-1]) + 1]
            np.minimum(view, pooled, out=view)
        else:
            ix = np.ix_(gr, gc)
            self.d[ix] = np.minimum(self.d[ix], pooled)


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


PREVIEW_MAX = 1024  # the preview's image is min-pooled to at most this many pixels a side (the figure shows ~700)


def pyplot():
    """matplotlib's pyplot on the Agg backend (pictures to files, no screen): the one place that picks the backend.
    Imported when a picture is drawn, not at start-up (it takes 0.5 s)."""
    import matplotlib  # matplotlib: ~0.4 s to import, pictures only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: ~0.4 s to import, pictures only

    return plt


def preload_matplotlib() -> threading.Thread:
    """Import matplotlib (Agg) on a background thread, so the preview at the end of a run does not wait
    for it (0.5 s here): started while the tiles run, when the device and not this process is busy."""

    def load():
        pyplot()

    thread = threading.Thread(target=load, name="stmcl-matplotlib-import", daemon=True)
    thread.start()
    return thread


def min_pool(d: np.ndarray, q: int) -> np.ndarray:
    """d min-pooled by q × q blocks (the last ones partial): q strided minima along each axis."""
    if q == 1:
        return d
    rows = d[0::q].copy()
    for i in range(1, q):
        part = d[i::q]
        rows[:len(part)] = np.minimum(rows[:len(part)], part)
    out = rows[:, 0::q]
    for j in range(1, q):
        part = rows[:, j::q]
        out[:, :part.shape[1]] = np.minimum(out[:, :part.shape[1]], part)
    return out


def preview_pooling(overview: Overview) -> int:
    """How many overview cells a side one preview pixel pools."""
    return max(1, -(-overview.d.shape[0] // PREVIEW_MAX))


class MatchMarks:
    """Which preview pixels hold a match, gathered a chunk of matches at a time (a library's 188 M matches
    never need to be in memory at once for their marks): one flag per pixel, at most PREVIEW_MAX² + a row."""

    def __init__(self, overview: Overview, frames: int):
        self.pixel = overview.factor * preview_pooling(overview)  # frames per pixel
        self.width = frames // self.pixel + 1
        self.flags = np.zeros(self.width * self.width, dtype=bool)
        self.count = 0

    def add(self, rows, cols) -> None:
        self.flags[np.asarray(rows, np.int64) // self.pixel * self.width
                   + np.asarray(cols, np.int64) // self.pixel] = True
        self.count += len(rows)


def write_preview_png(path, overview: Overview, clip_starts, marks: MatchMarks | None = None, title="",
                      clip_names=None):
    """A picture of the overview (√D, so the small distances show; min-pooled to PREVIEW_MAX pixels, so
    none is lost) with clip borders, the clips' names along both axes and a mark on every pixel that
    holds a match (``marks``); axes in frames, the pooling said in words."""
    plt = pyplot()
    q = preview_pooling(overview)
    pixel = overview.factor * q  # frames per pixel
    frames = int(np.asarray(clip_starts)[-1])
    d = min_pool(overview.d, q)
    img = np.sqrt(np.where(np.isfinite(d), d, np.nan))
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    im = ax.imshow(img, cmap="magma", interpolation="nearest", origin="upper",
                   extent=(0, d.shape[1] * pixel, d.shape[0] * pixel, 0))
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="√D (length units)")
    for s in np.asarray(clip_starts)[1:-1]:
        ax.axhline(s, color="white", lw=0.3, alpha=0.5)
        ax.axvline(s, color="white", lw=0.3, alpha=0.5)
    if marks is not None and marks.count:
        r, c = np.divmod(np.flatnonzero(marks.flags), marks.width)
        ax.scatter((c + 0.5) * pixel, (r + 0.5) * pixel, s=1.5, c="cyan", marker=".", linewidths=0,
                   label=f"{marks.count} matches")
        ax.legend(loc="upper right", fontsize=7, markerscale=6)
    ax.set_xlim(0, frames)
    ax.set_ylim(frames, 0)
    ax.set_title(title or "Distances between all frames", fontsize=9)
    pooled = (f"each pixel is the smallest distance among {pixel} × {pixel} frame pairs" if pixel > 1
              else "one pixel per frame pair")
    starts = np.asarray(clip_starts)
    if clip_names is not None and len(clip_names) == len(starts) - 1:
        mids = (starts[:-1] + starts[1:]) / 2
        keep = np.arange(len(mids))[::max(1, -(-len(mids) // 60))]  # at most 60 names a side
        size = max(3.0, min(7.0, 420.0 / max(len(keep), 1)))
        ax.set_xticks(mids[keep], [clip_names[k] for k in keep], rotation=90, fontsize=size)
        ax.set_yticks(mids[keep], [clip_names[k] for k in keep], fontsize=size)
        ax.set_xlabel(f"clips in frame order ({pooled})", fontsize=8)
        ax.set_ylabel("clips in frame order", fontsize=8)
    else:
        ax.set_xlabel(f"frame ({pooled})")
        ax.set_ylabel("frame")
    atomic_save_figure(fig, path, format="png", bbox_inches="tight")
