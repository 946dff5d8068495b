"""The OpenCL engine: per-frame products, then windowed sums, tile by tile, on any OpenCL device.

Kernels live in ``kernels/*.cl`` (package ``stmcl.kernels``), are built once per context and
kept as ``cl.Kernel`` objects (one small class each, named like its file). Every kernel is
float32 only (f-suffixed literals), so devices without fp64 work.

Device choice follows pyopencl: ``PYOPENCL_CTX`` (e.g. ``0:1``) when set, else ``--device``
(``P:D`` indices or a case-insensitive substring of the device or platform name), else the
first GPU of any platform, else the first CPU device (PoCL's ``pthread`` in tests and CI).
"""

from __future__ import annotations

import logging
import os
from importlib import resources

import numpy as np

from ..clouds import Features
from .base import DEFAULT_HOST_BUDGET, Engine, EngineError, Tile, _mirror_lower, check_features, tile_side

log = logging.getLogger(__name__)

try:  # the engine is optional: no OpenCL at all means the numpy engine
    import pyopencl as cl
except Exception as exc:  # pragma: no cover - depends on the machine
    cl = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None


def available() -> bool:
    if cl is None:
        return False
    try:
        return any(p.get_devices() for p in cl.get_platforms())
    except Exception:
        return False


def list_devices() -> list[dict]:
    """Every platform's devices with memory and compute units (``stmcl devices``)."""
    if cl is None:
        return []
    out = []
    for pi, platform in enumerate(cl.get_platforms()):
        for di, dev in enumerate(platform.get_devices()):
            out.append({"id": f"{pi}:{di}", "platform": platform.name.strip(), "device": dev.name.strip(),
                        "type": cl.device_type.to_string(dev.type), "compute_units": dev.max_compute_units,
                        "global_memory_mib": dev.global_mem_size >> 20,
                        "max_alloc_mib": dev.max_mem_alloc_size >> 20,
                        "fp64": bool(dev.double_fp_config) if hasattr(dev, "double_fp_config") else False,
                        "version": dev.version.strip()})
    return out


def select_device(choice: str | None = None):
    """An OpenCL device by pyopencl's rules; raise EngineError for an unknown name."""
    if cl is None:
        raise EngineError(f"pyopencl is not usable here ({_IMPORT_ERROR})")
    platforms = cl.get_platforms()
    devices = [(pi, di, d) for pi, p in enumerate(platforms) for di, d in enumerate(p.get_devices())]
    if not devices:
        raise EngineError("no OpenCL device found")
    if choice is None and os.environ.get("PYOPENCL_CTX"):
        ctx = cl.create_some_context(interactive=False)
        return ctx.devices[0]
    if choice:
        text = choice.strip()
        if ":" in text or text.isdigit():
            parts = text.split(":")
            try:
                pi = int(parts[0])
                di = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                return platforms[pi].get_devices()[di]
            except (ValueError, IndexError):
                pass
        low = text.lower()
        for _, _, d in devices:
            if low in d.name.lower() or low in d.platform.name.lower():
                return d
        known = ", ".join(f"{pi}:{di} {d.name.strip()}" for pi, di, d in devices)
        raise EngineError(f"unknown OpenCL device {choice!r}; devices here: {known}")
    for _, _, d in devices:
        if d.type & cl.device_type.GPU:
            return d
    return devices[0][2]


def kernel_source(name: str) -> str:
    return resources.files("stmcl.kernels").joinpath(name).read_text(encoding="utf-8")


def _kernel_dir() -> str:
    return str(resources.files("stmcl.kernels"))


class _Kernel:
    """Build one kernel file once, keep the cl.Kernel, know its work-group size."""

    file = ""
    entry = ""

    def __init__(self, ctx, device, defines: dict | None = None):
        opts = ["-I", _kernel_dir(), "-cl-mad-enable"] + [f"-D{k}={v}" for k, v in (defines or {}).items()]
        program = cl.Program(ctx, kernel_source(self.file)).build(options=opts)
        self.kernel = getattr(program, self.entry)
        self.max_group = self.kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, device)

    def local_2d(self, preferred0: int) -> tuple[int, int]:
        return (max(1, min(preferred0, self.max_group)), 1)


def _round_up(n: int, m: int) -> int:
    return (n + m - 1) // m * m


class FrameProductsKernel(_Kernel):
    """Each work-item: 8 consecutive columns (one float8) × ROWS rows."""

    file, entry = "frame_products.cl", "frame_products"
    ROWS = 4
    COLS = 8

    def __init__(self, ctx, device):
        super().__init__(ctx, device, {"ROWS": self.ROWS})

    def __call__(self, queue, rows, cols, joints, F0, nf, G0, ng, cstride, pitch, out, poff, local0=16,
                 upper=False):
        """rows/cols: (ux, uz, v, centroid height) per extended frame; cstride: the column arrays' joint stride
        (≥ G0 + ng + 8); pitch: P's row pitch (≥ ng rounded up to 8); P starts at out + poff.

        upper: leave blocks with every frame f > g unwritten (symmetric tile, lower part mirrored)."""
        local = self.local_2d(local0)
        gsize = (_round_up((ng + self.COLS - 1) // self.COLS, local[0]),
                 _round_up((nf + self.ROWS - 1) // self.ROWS, local[1]))
        return self.kernel(queue, gsize, local, rows[0], rows[1], rows[2], rows[3], cols[0], cols[1], cols[2],
                           cols[3], np.int32(joints), np.int32(F0), np.int32(nf), np.int32(G0), np.int32(ng),
                           np.int32(cstride), np.int32(pitch), np.int32(bool(upper)), out, np.int32(poff))


class WindowDistanceKernel(_Kernel):
    """Each work-item: 4 row windows × 8 consecutive column windows (one float8 each)."""

    file, entry = "window_distance.cl", "window_distance"
    ROWS, COLS = 4, 8

    def __call__(self, queue, P, poff, nf, pitch, rwin, cwin, wt, T, r0, nr, F0, c0, nc, G0, ncols_total, out,
                 dpitch, local0=16, upper=False):
        """rwin/cwin: (extended start, dx, dz, self); ncols_total: the column arrays' stride (≥ c0 + nc + 7).

        upper: leave 4×8 blocks with every pair i > j unwritten (the host mirrors them)."""
        local = self.local_2d(local0)
        gsize = (_round_up((nc + self.COLS - 1) // self.COLS, local[0]),
                 _round_up((nr + self.ROWS - 1) // self.ROWS, local[1]))
        return self.kernel(queue, gsize, local, P, np.int32(poff), np.int32(nf), np.int32(pitch), *rwin, *cwin, wt,
                           np.int32(T),
                           np.int32(r0), np.int32(nr), np.int32(F0), np.int32(c0), np.int32(nc), np.int32(G0),
                           np.int32(ncols_total), out, np.int32(dpitch), np.int32(bool(upper)))


class WindowSlideKernel(_Kernel):
    """Uniform time weights: each work-item slides along R diagonal steps × 8 lanes (window_slide.cl)."""

    file, entry = "window_slide.cl", "window_slide"
    R, COLS, OFF = 16, 8, 32

    def __init__(self, ctx, device):
        super().__init__(ctx, device, {"R": self.R, "OFF": self.OFF})
        self.left = (self.R + 6) // 8  # extra lane blocks left of the tile (a < 0)

    def anchors(self, r0: int, c0: int) -> tuple[int, int]:
        """First row and column whose frames P must hold for a tile at (r0, c0): the pairs' anchors."""
        return r0 - r0 % self.R, max(0, c0 - (self.R - 1))

    def __call__(self, queue, P, poff, nf, pitch, rs, cs, T, w, r0, nr, ra, F0, c0, nc, ca, G0, out, dpitch,
                 local0=16, upper=False):
        """rs: (extended starts, dx, dz, rw); cs: (extended starts, cw, cw stride), both from
        _DeviceFeatures.slide_data; P holds rows from ra and columns from ca (anchors())."""
        local = self.local_2d(local0)
        gsize = (_round_up(self.left + (nc + self.COLS - 1) // self.COLS, local[0]),
                 _round_up((r0 + nr - ra + self.R - 1) // self.R, local[1]))
        return self.kernel(queue, gsize, local, P, np.int32(poff), np.int32(nf), np.int32(pitch), *rs,
                           cs[0], cs[1], np.int32(cs[2]), np.int32(T), np.float32(w),
                           np.int32(r0), np.int32(nr), np.int32(ra), np.int32(F0), np.int32(c0), np.int32(nc),
                           np.int32(ca), np.int32(G0), out, np.int32(dpitch), np.int32(bool(upper)))


class PairAlignmentKernel(_Kernel):
    file, entry = "pair_alignment.cl", "pair_alignment"

    def __call__(self, queue, fa, fb, wt, T, wj, J, rows, cols, npairs, out):
        local = (max(1, min(64, self.max_group)),)
        return self.kernel(queue, (_round_up(max(npairs, 1), local[0]),), local, *fa, *fb, wt, np.int32(T), wj,
                           np.int32(J), rows, cols, np.int32(npairs), out)


def _pad_cols(a: np.ndarray, width: int, dtype=np.float32) -> np.ndarray:
    """[rows, n] → [rows, width], the extra columns repeating the last one."""
    out = np.empty((a.shape[0], width), dtype=dtype)
    out[:, :a.shape[1]] = a
    out[:, a.shape[1]:] = a[:, -1:]
    return out


def extended_frames(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts e [N] and frame list ext with ext[e_i + t] == frames[i, t] for every window i and t.

    A window whose frames are its predecessor's shifted by one (inside a clip) starts one
    after it; any other window (a clip's first) starts a fresh run of T. So ext is each clip
    padded with h copies of its end frames, and one clip's windows have consecutive starts.
    """
    n, T = frames.shape
    step = np.full(n, T, dtype=np.int64)
    if n > 1:
        step[1:] = np.where(np.all(frames[1:, :-1] == frames[:-1, 1:], axis=1), 1, T)
    step[0] = 0
    e = np.cumsum(step)
    ext = np.empty(int(e[-1]) + T, dtype=np.int64)
    ext[e[:, None] + np.arange(T)] = frames
    return e, ext


class _DeviceFeatures:
    """One corpus's features on the device, in the layouts the kernels read."""

    def __init__(self, ctx, f: Features):
        mf = cl.mem_flags
        wj = f.spec.joint_weights

        def buf(a, dtype=np.float32):
            return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=dtype))

        self.count = f.count
        # extended frames: window i's clamped frames are ext[e_i … e_i + T − 1] (see extended_frames)
        self.ext_start, ext = extended_frames(f.frames)
        # frame-major, weighted, extended (rows of frame_products); frame-major unweighted (pair_alignment)
        height = f.centroid[:, 1]
        self.row_frames = tuple(buf((x * wj)[ext]) for x in (f.ux, f.uz, f.v)) + (buf(height[ext]),)
        self.pair_frames = tuple(buf(x) for x in (f.ux, f.uz, f.v))
        # joint-major, extended (columns of frame_products), each joint padded so float8 loads stay inside
        self.col_stride = _round_up(len(ext), 8) + 8
        self.col_frames = (tuple(buf(_pad_cols(x[ext].T, self.col_stride)) for x in (f.ux, f.uz, f.v))
                           + (buf(_pad_cols(height[ext][None, :], self.col_stride)),))
        # window-major (rows, pairs) and time-major, padded (columns of window_distance)
        self.row_windows = (buf(f.frames, np.int32), buf(f.dx), buf(f.dz), buf(f.my), buf(f.self_term))
        self.win_rows = (buf(self.ext_start, np.int32), self.row_windows[1], self.row_windows[2], self.row_windows[4])
        self.win_stride = _round_up(f.count, 8) + 8
        pad = lambda a: _pad_cols(np.asarray(a, dtype=np.float32).reshape(-1, f.count), self.win_stride)
        self.win_cols = (buf(_pad_cols(self.ext_start[None, :], self.win_stride, np.int32), np.int32),
                         buf(pad(f.dx.T)), buf(pad(f.dz.T)), buf(pad(f.self_term)))
        self.pair_windows = self.row_windows + (buf(f.xbar), buf(f.zbar))
        self.frame_index = f.frames
        self._ctx, self._f, self.slide = ctx, f, None

    def slide_data(self, off: int):
        """Row and column arrays of window_slide.cl (built on first use): see the kernel's comment."""
        if self.slide is None:
            f, n, T = self._f, self._f.count, self._f.frames.shape[1]
            nxt = np.minimum(np.arange(n) + 1, n - 1)
            last = f.centroid[f.frames[nxt, T - 1]]
            ex, ez = last[:, 0] - f.xbar, last[:, 2] - f.zbar
            lx, lz = f.dx[:, 0], f.dz[:, 0]
            tx, tz = f.xbar[nxt] - f.xbar, f.zbar[nxt] - f.zbar
            rw = np.stack([f.self_term, ex, ez, lx, lz, T * tx, T * tz, np.zeros(n)], axis=1)
            rows = np.concatenate([np.stack([f.self_term, ex, ez, lx, lz, tx, tz]), f.dx.T, f.dz.T])
            stride = off + _round_up(n, 8) + off
            cw = np.empty((rows.shape[0], stride), dtype=np.float32)
            cw[:, off:off + n] = rows
            cw[:, :off] = rows[:, :1]
            cw[:, off + n:] = rows[:, -1:]
            ce = np.empty(stride, dtype=np.int32)
            ce[off:off + n] = self.ext_start
            ce[:off], ce[off + n:] = self.ext_start[0], self.ext_start[-1]
            mf = cl.mem_flags
            buf = lambda a: cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
            rs = (self.win_rows[0], self.win_rows[1], self.win_rows[2], buf(rw.astype(np.float32)))
            self.slide = (rs, (buf(ce), buf(cw), stride))
        return self.slide


class OpenCLEngine(Engine):
    name = "opencl"

    def __init__(self, device: str | None = None, host_budget: int = DEFAULT_HOST_BUDGET, tile: int | None = None,
                 poison: bool = False):
        """poison=True fills every output buffer with NaN before each kernel (tests: unwritten elements show)."""
        super().__init__(host_budget=host_budget, tile=tile)
        self.poison = poison
        dev = select_device(device)
        self.cl_device = dev
        self.ctx = cl.Context([dev])
        self.queue = cl.CommandQueue(self.ctx)
        self.device = f"{dev.platform.name.strip()} / {dev.name.strip()}"
        self.products = FrameProductsKernel(self.ctx, dev)
        self.window = WindowDistanceKernel(self.ctx, dev)
        self.slide = WindowSlideKernel(self.ctx, dev)
        self.use_slide = True  # uniform time weights: sliding diagonal sums (window_slide.cl)
        self.pair = PairAlignmentKernel(self.ctx, dev)
        self._features = {}

    def tile_size(self, a: Features) -> int:
        h = a.spec.window_half
        # device: P (3 planes of (side+2h)²) + D; host: D copy and the consumer's work on it
        budget = min(self.host_budget, self.cl_device.max_mem_alloc_size, self.cl_device.global_mem_size // 4)
        # cap 512: P of a 512 tile (3 planes, ~3 MB) stays in cache between the two kernels;
        # on the 2-core EPYC (PoCL) 512–640 ran fastest, 2048 2× slower (bench/NOTES.md)
        return tile_side(3 * 4 + 4 + 8, budget, 3 * 4 * 4 * h, cap=512)

    def _on_device(self, f: Features) -> _DeviceFeatures:
        key = id(f)
        if key not in self._features or self._features[key][0] is not f:
            if len(self._features) > 4:
                self._features.clear()
            self._features[key] = (f, _DeviceFeatures(self.ctx, f))
        return self._features[key][1]

    def _prepare(self, a: Features, b: Features):
        self._da, self._db = self._on_device(a), self._on_device(b)
        wt = np.asarray(a.spec.time_weights, dtype=np.float64)
        self._wt = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                             hostbuf=wt.astype(np.float32))
        # one weight for every t (taper "none"), T ≥ 2: window sums slide along diagonals
        self._uniform = (float(wt.mean()) if self.use_slide and len(wt) >= 2
                         and float(np.ptp(wt)) <= 1e-6 * float(np.abs(wt).max()) else None)
        self._P = None
        self._D = [None] * self.DEPTH
        self._cap = [0] * (1 + self.DEPTH)

    P_MARGIN = 64  # floats before and after P's 3 planes (window_slide.cl extrapolates out-of-tile lanes)

    DEPTH = 3  # tiles() keeps up to DEPTH (≥ 2) tiles enqueued, one D buffer each (bench/NOTES.md v12)

    def _buffers(self, nf, pitch, nr, nc, slot=0):
        """P (shared: the in-order queue serializes tiles) and one of DEPTH D buffers (slot 0 … DEPTH − 1)."""
        need_p, need_d = 3 * nf * pitch + 2 * self.P_MARGIN, nr * nc
        if self._P is None or need_p > self._cap[0]:
            self._P = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * need_p)
            # margins (and any unwritten part) read as zeros by window_slide's out-of-tile lanes
            cl.enqueue_fill_buffer(self.queue, self._P, np.float32(0), 0, 4 * need_p)
            self._cap[0] = need_p
        if self._D[slot] is None or need_d > self._cap[1 + slot]:
            self._D[slot] = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, 4 * need_d)
            self._cap[1 + slot] = need_d
        return self._P, self._D[slot]

    def _enqueue(self, a, b, r0, r1, c0, c1, slot=0, upper=False):
        """Enqueue one tile's kernels and a non-blocking copy of D; return (event, host array).

        upper: the tile is symmetric and the host mirrors its strictly-lower pairs (see tiles()),
        so blocks entirely below the diagonal are not computed.
        """
        da, db = self._da, self._db
        J, T = len(a.spec.joint_weights), a.spec.window
        # extended-frame ranges of the tile's windows (starts increase with the window index);
        # window_slide also needs its pairs' anchors, up to R − 1 rows and columns before the tile
        ra, ca = self.slide.anchors(r0, c0) if self._uniform is not None else (r0, c0)
        F0, F1 = int(da.ext_start[ra]), int(da.ext_start[r1 - 1]) + T
        G0, G1 = int(db.ext_start[ca]), int(db.ext_start[c1 - 1]) + T
        nf, ng = F1 - F0, G1 - G0
        pitch = _round_up(ng, 16)
        nr, nc = r1 - r0, c1 - c0
        P, D = self._buffers(nf, pitch, nr, nc, slot)
        if self.poison:
            self._fill_nan(P, 3 * nf * pitch + 2 * self.P_MARGIN)
            self._fill_nan(D, nr * nc)
        poff = self.P_MARGIN
        self.products(self.queue, da.row_frames, db.col_frames, J, F0, nf, G0, ng, db.col_stride, pitch, P, poff,
                      upper=upper)
        if self._uniform is not None:
            rs, _ = da.slide_data(self.slide.OFF)
            _, cs = db.slide_data(self.slide.OFF)
            self.slide(self.queue, P, poff, nf, pitch, rs, cs, T, self._uniform, r0, nr, ra, F0, c0, nc, ca, G0,
                       D, nc, upper=upper)
        else:
            self.window(self.queue, P, poff, nf, pitch, da.win_rows, db.win_cols, self._wt, T,
                        r0, nr, F0, c0, nc, G0, db.win_stride, D, nc, upper=upper)
        out = np.empty((nr, nc), dtype=np.float32)
        event = cl.enqueue_copy(self.queue, out, D, is_blocking=False)
        self.queue.flush()
        return event, out

    def _tile(self, a, b, r0, r1, c0, c1):
        event, out = self._enqueue(a, b, r0, r1, c0, c1)
        event.wait()
        return out

    def tiles(self, a: Features, b: Features | None = None, tile: int | None = None, halo: int = 0, only=None):
        """Engine.tiles, pipelined: tiles k + 1 … k + DEPTH − 1 have their kernels and copies enqueued
        before tile k is yielded (DEPTH D buffers), so the device works while the consumer handles tile k.

        Symmetric tiles whose square [max(r0, c0), min(r1, c1)) holds every strictly-lower pair
        (all of them on tile_grid's symmetric grid, halo or not) skip computing those pairs:
        _mirror_lower overwrites them with the upper values before the tile is yielded.
        """
        check_features(a, b)
        symmetric = b is None
        other = a if symmetric else b
        cores = self.grid(a, b, tile, only)
        self._prepare(a, other)
        pending = []
        for n, core in enumerate(cores):
            r0, r1 = max(core[0] - halo, 0), min(core[1] + halo, a.count)
            c0, c1 = max(core[2] - halo, 0), min(core[3] + halo, other.count)
            upper = symmetric and c0 >= r0 and c1 >= r1 and c0 < r1
            job = self._enqueue(a, other, r0, r1, c0, c1, slot=n % self.DEPTH, upper=upper) + ((r0, r1, c0, c1), core)
            if len(pending) == self.DEPTH - 1:
                yield self._finish(pending.pop(0), symmetric)
            pending.append(job)
        while pending:
            yield self._finish(pending.pop(0), symmetric)

    @staticmethod
    def _finish(job, symmetric):
        event, d, (r0, r1, c0, c1), core = job
        event.wait()
        if symmetric:
            _mirror_lower(d, r0, r1, c0, c1)
        return Tile(r0, r1, c0, c1, d, core)

    def _fill_nan(self, buffer, count):
        cl.enqueue_fill_buffer(self.queue, buffer, np.float32(np.nan), 0, 4 * count)

    def pairs(self, a: Features, b: Features | None, rows, cols):
        """D, θ, x0, z0 for listed pairs, computed on the device (float32)."""
        b = a if b is None else b
        rows = np.ascontiguousarray(rows, dtype=np.int32)
        cols = np.ascontiguousarray(cols, dtype=np.int32)
        n = len(rows)
        if n == 0:
            return tuple(np.zeros(0, np.float32) for _ in range(4))
        da, db = self._on_device(a), self._on_device(b)
        mf = cl.mem_flags
        wt = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a.spec.time_weights.astype(np.float32))
        wj = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a.spec.joint_weights.astype(np.float32))
        rb = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rows)
        cb = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=cols)
        out = cl.Buffer(self.ctx, mf.WRITE_ONLY, 16 * n)
        if self.poison:
            self._fill_nan(out, 4 * n)
        self.pair(self.queue, da.pair_frames + da.pair_windows, db.pair_frames + db.pair_windows, wt,
                  a.spec.window, wj, len(a.spec.joint_weights), rb, cb, n, out)
        host = np.empty((n, 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, host, out)
        return host[:, 0], host[:, 1], host[:, 2], host[:, 3]
