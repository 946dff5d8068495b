"""The OpenCL engine: per-frame products, then windowed sums, tile by tile, on any OpenCL device.

The device and the kernel sources: opencl_devices.py; the kernels' host wrappers: opencl_kernels.py.
Here: each corpus's features in the layouts the kernels read, and the engine's tile pipeline.
"""

from __future__ import annotations

import numpy as np

from ..clouds import Features
from .base import DEFAULT_HOST_BUDGET, Engine, Tile, check_features, tile_side
from .minima import HALO, Matches, TileFindings, TileScan
from .opencl_devices import (DeviceBuildError, cached_failure, cl, default_order, device_label, record_verdict,
                             select_device)
from .opencl_kernels import (FrameProductsKernel, PairAlignmentKernel, TileScanKernels, WindowDistanceKernel,
                             WindowSlideKernel, round_up)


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
        quad = np.zeros(f.ux.shape + (4,), dtype=np.float32)  # (ux, uz, v, 0) per frame and joint: one load
        quad[..., 0], quad[..., 1], quad[..., 2] = f.ux, f.uz, f.v
        self.pair_frames = (buf(quad),)
        # joint-major, extended (columns of frame_products), each joint padded so float8 loads stay inside
        self.col_stride = round_up(len(ext), 8) + 8
        self.col_frames = (tuple(buf(_pad_cols(x[ext].T, self.col_stride)) for x in (f.ux, f.uz, f.v))
                           + (buf(_pad_cols(height[ext][None, :], self.col_stride)),))
        # window-major (rows, pairs) and time-major, padded (columns of window_distance)
        self.row_windows = (buf(f.frames, np.int32), buf(f.dx), buf(f.dz), buf(f.my), buf(f.self_term))
        self.win_rows = (buf(self.ext_start, np.int32), self.row_windows[1], self.row_windows[2], self.row_windows[4])
        self.win_stride = round_up(f.count, 8) + 8
        pad = lambda a: _pad_cols(np.asarray(a, dtype=np.float32).reshape(-1, f.count), self.win_stride)
        self.win_cols = (buf(_pad_cols(self.ext_start[None, :], self.win_stride, np.int32), np.int32),
                         buf(pad(f.dx.T)), buf(pad(f.dz.T)), buf(pad(f.self_term)))
        self.pair_windows = self.row_windows + (buf(f.xbar), buf(f.zbar))
        self.frame_index = f.frames
        self._ctx, self._f = ctx, f
        self.slide: tuple | None = None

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
            stride = off + round_up(n, 8) + off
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
            strips = WindowSlideKernel.strip_starts(self.ext_start)
            self.slide = (rs, (buf(ce), buf(cw), stride), (strips, buf(strips)))
        return self.slide


def first_building_engine(**kw) -> tuple[OpenCLEngine | None, list[DeviceBuildError]]:
    """The engine on the first device of ``default_order`` that builds the kernels, and the devices
    passed over on the way (each build tried once: a failure is kept in the verdict cache and later
    runs skip that device without trying)."""
    failures = []
    for _, dev in default_order():
        reason = cached_failure(dev)
        if reason is not None:
            failures.append(DeviceBuildError(device_label(dev), reason, cached=True))
            continue
        engine, failure = _built(dev, **kw)
        if engine is not None:
            return engine, failures
        assert failure is not None  # _built gives an engine or the reason there is none
        failures.append(failure)
    return None, failures


def probe_build(device) -> str | None:
    """Build every kernel on ``device`` now (``stmcl devices``): None when they build, else the reason."""
    _, failure = _built(device)
    return None if failure is None else failure.reason


def building_devices() -> list[str]:
    """The "P:D" of every device whose kernels build, in the default choice's order (each built now)."""
    return [ident for ident, dev in default_order() if probe_build(dev) is None]


def _built(device, **kw) -> tuple[OpenCLEngine | None, DeviceBuildError | None]:
    """The engine on ``device``, or the reason it cannot be built; the verdict cache brought up to date
    either way (a device that builds again is used again)."""
    try:
        engine = OpenCLEngine(device=device, **kw)
    except DeviceBuildError as exc:
        record_verdict(device, False, exc.reason)
        return None, exc
    record_verdict(device, True)
    return engine, None


class OpenCLEngine(Engine):
    name = "opencl"

    def __init__(self, device: str | None = None, host_budget: int = DEFAULT_HOST_BUDGET, tile: int | None = None,
                 poison: bool = False, products: str | None = None):
        """poison=True fills every output buffer with NaN before each kernel (tests: unwritten elements show)."""
        super().__init__(host_budget=host_budget, tile=tile)
        self.poison = poison
        dev = select_device(device)
        self.cl_device = dev
        self.device = f"{dev.platform.name.strip()} / {dev.name.strip()}"
        try:  # a device that cannot be set up or build a kernel is the machine's problem, not a bug (exit 2)
            self.ctx = cl.Context([dev])
            self.queue = cl.CommandQueue(self.ctx)
            self.products = FrameProductsKernel.for_device(self.ctx, dev, products)  # "auto"/"register"/"local"
            self.window = WindowDistanceKernel(self.ctx, dev)
            self.slide = WindowSlideKernel(self.ctx, dev)
            self.pair = PairAlignmentKernel(self.ctx, dev)
            self.scan_kernels = TileScanKernels(self.ctx, dev)
        except cl.Error as exc:
            raise DeviceBuildError(device_label(dev), f"{type(exc).__name__}: {exc}") from None
        self.use_slide = True  # uniform time weights: sliding diagonal sums (window_slide.cl)
        self._features: dict[int, tuple[Features, _DeviceFeatures]] = {}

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
        self._cand = [None] * self.DEPTH
        self._pool = [None] * self.DEPTH
        self._cand_capacity = self.CANDIDATES

    P_MARGIN = 64  # floats before and after P's 3 planes (window_slide.cl extrapolates out-of-tile lanes)

    DEPTH = 3  # tiles() keeps up to DEPTH (≥ 2) tiles enqueued, one D buffer each (bench/NOTES.md v12)

    CANDIDATES = 16384  # first capacity of a tile's candidate list (grown when a tile has more)

    def _buffers(self, nf, pitch, nr, nc, slot=0):
        """P (shared: the in-order queue serializes tiles) and one of DEPTH D buffers (slot 0 … DEPTH − 1)."""
        need_p, need_d = 3 * nf * pitch + 2 * self.P_MARGIN, nr * nc
        if self._P is None or need_p > self._cap[0]:
            self._P = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * need_p)
            # margins (and any unwritten part) read as zeros by window_slide's out-of-tile lanes
            cl.enqueue_fill_buffer(self.queue, self._P, np.float32(0), 0, 4 * need_p)
            self._cap[0] = need_p
        if self._D[slot] is None or need_d > self._cap[1 + slot]:
            self._D[slot] = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * need_d)
            self._cap[1 + slot] = need_d
        return self._P, self._D[slot]

    def _enqueue(self, a, b, r0, r1, c0, c1, slot=0, symmetric=False):
        """Enqueue one tile's kernels into D buffer ``slot``; return the buffer (the tile stays on the device).

        symmetric: the square [max(r0, c0), min(r1, c1)) holds every strictly-lower pair the tile has
        (all of them on tile_grid's symmetric grid, halo or not); those pairs are not computed but
        mirrored from the upper ones on the device, so every value is independent of the tiling.
        """
        da, db = self._da, self._db
        J, T = len(a.spec.joint_weights), a.spec.window
        upper = symmetric and c0 >= r0 and c1 >= r1 and c0 < r1
        # extended-frame ranges of the tile's windows (starts increase with the window index);
        # window_slide also needs its pairs' anchors, up to R − 1 rows and columns before the tile
        ra, ca = r0, c0
        if self._uniform is not None:
            rs, _, (strips, strips_buf) = da.slide_data(self.slide.OFF)
            _, cs, _ = db.slide_data(self.slide.OFF)
            s0, s1, ca = self.slide.anchors(strips, r0, r1, c0)
            ra = int(strips[s0])
        F0, F1 = int(da.ext_start[ra]), int(da.ext_start[r1 - 1]) + T
        G0, G1 = int(db.ext_start[ca]), int(db.ext_start[c1 - 1]) + T
        nf, ng = F1 - F0, G1 - G0
        pitch = round_up(ng, 16)
        nr, nc = r1 - r0, c1 - c0
        P, D = self._buffers(nf, pitch, nr, nc, slot)
        if self.poison:
            self._fill_nan(P, 3 * nf * pitch + 2 * self.P_MARGIN)
            self._fill_nan(D, nr * nc)
        poff = self.P_MARGIN
        self.products(self.queue, da.row_frames, db.col_frames, J, F0, nf, G0, ng, db.col_stride, pitch, P, poff,
                      upper=upper)
        if self._uniform is not None:
            self.slide(self.queue, P, poff, nf, pitch, rs, cs, T, self._uniform, r0, nr, strips_buf, s0, s1, F0,
                       c0, nc, ca, G0, D, nc, upper=upper)
        else:
            self.window(self.queue, P, poff, nf, pitch, da.win_rows, db.win_cols, self._wt, T,
                        r0, nr, F0, c0, nc, G0, db.win_stride, D, nc, upper=upper)
        if symmetric:
            lo, hi = max(r0, c0), min(r1, c1)
            if lo + 1 < hi:
                self.scan_kernels.mirror(self.queue, D, nc, lo - r0, lo - c0, hi - lo)
        return D

    def _read(self, D, shape):
        """A non-blocking copy of D's first shape[0] × shape[1] floats: (event, host array)."""
        out = np.empty(shape, dtype=np.float32)
        return cl.enqueue_copy(self.queue, out, D, is_blocking=False), out

    def _pipelined(self, cores, halo, na, nb, start, finish):
        """The loop of tiles() and scan(): start(n, extent, core) enqueues tile n's work (slot n mod DEPTH)
        and returns a job; finish(job) waits for it. Tiles k + 1 … k + DEPTH − 1 are enqueued before tile k
        is yielded, so the device works while the consumer handles tile k."""
        pending = []
        for n, core in enumerate(cores):
            extent = (max(core[0] - halo, 0), min(core[1] + halo, na), max(core[2] - halo, 0), min(core[3] + halo, nb))
            job = start(n, extent, core)
            self.queue.flush()
            if len(pending) == self.DEPTH - 1:
                yield finish(pending.pop(0))
            pending.append(job)
        while pending:
            yield finish(pending.pop(0))

    def tiles(self, a: Features, b: Features | None = None, tile: int | None = None, halo: int = 0, only=None,
              cores=None):
        """Engine.tiles, pipelined (DEPTH D buffers); every tile's D comes back to the host."""
        check_features(a, b)
        symmetric = b is None
        other = a if b is None else b
        self._prepare(a, other)

        def start(n, extent, core):
            r0, r1, c0, c1 = extent
            D = self._enqueue(a, other, *extent, slot=n % self.DEPTH, symmetric=symmetric)
            return self._read(D, (r1 - r0, c1 - c0)) + (extent, core)

        def finish(job):
            event, d, extent, core = job
            event.wait()
            return Tile(*extent, d, core)

        yield from self._pipelined(self.grid(a, b, tile, only, cores), halo, a.count, other.count, start, finish)

    def scan(self, a: Features, scan: TileScan, tile: int | None = None, only=None, cores=None):
        """Engine.scan on the device: per tile, the distances, the candidates (compacted at an atomic
        counter), the pooled overview, and only those come back — the whole tile only for keep_tile."""
        check_features(a, None)
        self._prepare(a, a)
        kernels = self.scan_kernels
        clip = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=np.ascontiguousarray(scan.clip_of(), dtype=np.int32))
        # the host compares float32 D with T cast to float32 (numpy's rule); a T beyond float32 is "every D"
        threshold = np.float32(min(scan.threshold, float(np.finfo(np.float32).max)))
        p, n_all = scan.pool_factor, a.count

        def minima(D, extent, core, slot):
            """Enqueue the search for the candidates, then non-blocking reads of the count and the list."""
            r0, _, c0, c1 = extent
            cand, count, capacity = self._candidates(slot)
            cl.enqueue_fill_buffer(self.queue, count, np.int32(0), 0, 4)
            if self.poison:
                self._fill_nan(cand, 3 * capacity)
            kernels.minima(self.queue, D, c1 - c0, r0, c0, core, clip, n_all, threshold, scan.min_gap,
                           scan.minima == "2d", cand, capacity, count)
            host_count = np.zeros(1, np.int32)
            host_cand = np.empty((capacity, 3), np.int32)
            return (cl.enqueue_copy(self.queue, host_count, count, is_blocking=False),
                    cl.enqueue_copy(self.queue, host_cand, cand, is_blocking=False), host_count, host_cand)

        def start(n, extent, core):
            slot = n % self.DEPTH
            r0, r1, c0, c1 = extent
            D = self._enqueue(a, a, *extent, slot=slot, symmetric=True)
            reads = [minima(D, extent, core, slot)]
            if p:
                cr0, cr1, cc0, cc1 = core
                shape = ((cr1 - 1) // p - cr0 // p + 1, (cc1 - 1) // p - cc0 // p + 1)
                pooled = self._pooled(slot, shape[0] * shape[1])
                if self.poison:
                    self._fill_nan(pooled, shape[0] * shape[1])
                kernels.pool(self.queue, D, c1 - c0, r0, c0, core, p, pooled, shape)
                reads.append(self._read(pooled, shape))
            if scan.keep_tile:
                reads.append(self._read(D, (r1 - r0, c1 - c0)))
            return D, extent, core, slot, reads

        def finish(job):
            D, extent, core, slot, reads = job
            count_event, cand_event, count, cand = reads[0]
            count_event.wait()
            if count[0] > len(cand):  # more candidates than room: grow, and find them again (rare)
                cand_event.wait()
                self._grow_candidates(int(count[0]))
                count_event, cand_event, count, cand = minima(D, extent, core, slot)
                count_event.wait()
            cand_event.wait()
            found = cand[:count[0]]
            matches = Matches.sorted(found[:, 0], found[:, 1], found[:, 2].view(np.float32))
            pooled = []
            if p:
                event, values = reads[1]
                event.wait()
                cr0, _, cc0, _ = core
                gr = np.arange(cr0 // p, cr0 // p + values.shape[0], dtype=np.int64)
                gc = np.arange(cc0 // p, cc0 // p + values.shape[1], dtype=np.int64)
                pooled.append((gr, gc, values))
                if cr0 != cc0:
                    pooled.append((gc, gr, np.ascontiguousarray(values.T)))
            tile = None
            if scan.keep_tile:
                event, d = reads[-1]
                event.wait()
                tile = Tile(*extent, d, core)
            return TileFindings(tuple(core), matches, pooled, tile)

        yield from self._pipelined(self.grid(a, None, tile, only, cores), HALO, n_all, n_all, start, finish)

    def _candidates(self, slot):
        """Slot's candidate list buffer (row, column, D bits per entry), its counter and capacity."""
        if self._cand[slot] is None or self._cand[slot][2] < self._cand_capacity:
            capacity = self._cand_capacity
            self._cand[slot] = (cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 12 * capacity),
                                cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4), capacity)
        return self._cand[slot]

    def _grow_candidates(self, need):
        """Room for ``need`` candidates in every slot from now on (a corpus with many matches per tile)."""
        self._cand_capacity = max(self._cand_capacity, round_up(need + need // 4, 1024))

    def _pooled(self, slot, cells):
        if self._pool[slot] is None or self._pool[slot][1] < cells:
            self._pool[slot] = (cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * cells), cells)
        return self._pool[slot][0]

    def _fill_nan(self, buffer, count):
        cl.enqueue_fill_buffer(self.queue, buffer, np.float32(np.nan), 0, 4 * count)

    PAIR_CHUNK = 1 << 20  # pairs per pair-kernel launch: device and host buffers stay bounded (16 B per pair)

    def pairs(self, a: Features, b: Features | None, rows, cols):
        """D, θ, x0, z0 for listed pairs, computed on the device (float32), PAIR_CHUNK pairs at a time."""
        b = a if b is None else b
        rows = np.ascontiguousarray(rows, dtype=np.int32)
        cols = np.ascontiguousarray(cols, dtype=np.int32)
        n = len(rows)
        host = np.empty((n, 4), dtype=np.float32)
        if n == 0:
            return host[:, 0], host[:, 1], host[:, 2], host[:, 3]
        da, db = self._on_device(a), self._on_device(b)
        mf = cl.mem_flags
        wt = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a.spec.time_weights.astype(np.float32))
        wj = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a.spec.joint_weights.astype(np.float32))
        chunk = min(n, self.PAIR_CHUNK)
        rb, cb = (cl.Buffer(self.ctx, mf.READ_ONLY, 4 * chunk) for _ in range(2))
        out = cl.Buffer(self.ctx, mf.WRITE_ONLY, 16 * chunk)
        for k in range(0, n, chunk):
            m = min(chunk, n - k)
            cl.enqueue_copy(self.queue, rb, rows[k:k + m])
            cl.enqueue_copy(self.queue, cb, cols[k:k + m])
            if self.poison:
                self._fill_nan(out, 4 * m)
            self.pair(self.queue, da.pair_frames + da.pair_windows, db.pair_frames + db.pair_windows, wt,
                      a.spec.window, wj, len(a.spec.joint_weights), rb, cb, m, out)
            cl.enqueue_copy(self.queue, host[k:k + m], out)
        return host[:, 0], host[:, 1], host[:, 2], host[:, 3]
