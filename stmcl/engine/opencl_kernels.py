"""Host wrappers of the kernels in ``kernels/*.cl``: one small class per file (named like it), built
once per context and kept as ``cl.Kernel`` objects. Every kernel is float32 only (f-suffixed
literals), so devices without fp64 work.

Each class names its entry's parameters in ``ARGS``, in the .cl signature's order ("name" a
buffer, "name:int" / "name:float" a scalar), and launches with keyword arguments by those names:
the order lives in one place per kernel, and pyopencl packs the scalars by the declared types.
"""

from __future__ import annotations

import os
from typing import cast

import numpy as np

from .base import EngineError
from .opencl_devices import build_program, cl

SCALAR_TYPES = {"int": np.int32, "float": np.float32}


def round_up(n: int, m: int) -> int:
    return (n + m - 1) // m * m


class _Kernel:
    """Build one kernel file once, keep the cl.Kernel, and choose its work-group shapes from the
    device and kernel queries (the one place every kernel class takes its local size from).

    CPU (and any non-GPU) device: (16, 1) for the 2-D kernels, 64 for the 1-D one: measured best on
    PoCL (bench/NOTES.md v1, v2: 1, 2, 4 were slower; PoCL runs a group's items as SIMD loops).
    GPU: a 2-D group of up to GPU_ITEMS items, dimension 0 one preferred multiple wide (a warp
    or wavefront of consecutive float8 column blocks), within CL_KERNEL_WORK_GROUP_SIZE and the
    device's per-dimension limits. ``shape`` ("cpu" / "gpu") may be overridden (tests run the
    GPU shapes on PoCL).
    """

    file = ""
    entry = ""
    ARGS = ""  # the entry's parameters (see the module comment)
    CPU_LOCAL = 16  # 2-D kernels' dimension 0 on a CPU (dimension 1: 1)
    CPU_LOCAL_1D = 64
    GPU_ITEMS = 256  # 2-D groups on a GPU
    GPU_ITEMS_1D = 128

    def __init__(self, ctx, device, defines: dict | None = None, program=None):
        """program: this file's program, already built (several entries of one file share one build)."""
        if program is None:
            program = build_program(ctx, self.file, defines)
        self.kernel = getattr(program, self.entry)
        self._declare_args()
        info = cl.kernel_work_group_info
        self.max_group = int(self.kernel.get_work_group_info(info.WORK_GROUP_SIZE, device))
        try:
            self.multiple = int(self.kernel.get_work_group_info(info.PREFERRED_WORK_GROUP_SIZE_MULTIPLE, device))
        except Exception:  # pragma: no cover - OpenCL 1.0 devices
            self.multiple = 1
        self.max_items = tuple(int(x) for x in device.max_work_item_sizes)
        self.shape = "gpu" if device.type & cl.device_type.GPU else "cpu"

    def _declare_args(self):
        """ARGS to pyopencl (scalar types) and to enqueue() (names); a count the kernel does not have
        fails here, at build, not as a wrong launch."""
        params = [p.partition(":") for p in self.ARGS.split()]
        if len(params) != self.kernel.num_args:
            raise EngineError(f"{self.entry}: ARGS names {len(params)} parameters, the kernel has "
                              f"{self.kernel.num_args}")
        self.arg_names = tuple(name for name, _, _ in params)
        self.kernel.set_scalar_arg_dtypes([SCALAR_TYPES[kind] if kind else None for _, _, kind in params])

    def enqueue(self, queue, gsize, local, **args):
        """Launch over gsize with the arguments named as in ARGS (every one, no other)."""
        values = [args.pop(name) for name in self.arg_names]
        if args:
            raise TypeError(f"{self.entry} has no parameter {', '.join(args)}")
        return self.kernel(queue, gsize, local, *values)

    @staticmethod
    def choose_local(shape: str, max_group: int, multiple: int, max_items, dims: int = 2, cpu0: int | None = None,
                     items: int | None = None) -> tuple[int, ...]:
        """The local size for a kernel with these queries (pure: tests call it with made-up devices).

        Always: every dimension ≤ max_items[d] and the product ≤ max_group."""
        max_group, multiple = max(1, int(max_group)), max(1, int(multiple))
        if shape != "gpu":
            width = _Kernel.CPU_LOCAL if dims == 2 else _Kernel.CPU_LOCAL_1D
            x = max(1, min(cpu0 or width, max_group, max_items[0]))
            return (x, 1) if dims == 2 else (x,)
        limit = min(items or (_Kernel.GPU_ITEMS if dims == 2 else _Kernel.GPU_ITEMS_1D), max_group)
        if dims == 1:
            x = limit // multiple * multiple if limit >= multiple else limit
            return (max(1, min(x, max_items[0])),)
        x = min(max(multiple, 16), max_items[0])
        while x > limit:  # a preferred multiple wider than the group limit: largest power of two that fits
            x = 1 << (x.bit_length() - 1) if x & (x - 1) else x // 2
        y = 1
        while x * y * 2 <= limit and y * 2 <= max_items[1]:
            y *= 2
        return (x, y)

    def local_2d(self, preferred0: int | None = None) -> tuple[int, int]:
        """(preferred0 or 16, 1) on a CPU, the device's 2-D shape on a GPU (see the class comment)."""
        local = self.choose_local(self.shape, self.max_group, self.multiple, self.max_items, 2, cpu0=preferred0)
        return cast("tuple[int, int]", local)  # dims 2: two sizes

    def local_1d(self) -> tuple[int]:
        return cast("tuple[int]", self.choose_local(self.shape, self.max_group, self.multiple, self.max_items, 1))


class _ProductsKernel(_Kernel):
    """What the two frame_products paths share: their signature and host call; each path gives its
    global and local range (``ranges(nf, ng, local0)``)."""

    ARGS = ("rux ruz rv ry cux cuz cv cy joints:int F0:int nf:int G0:int ng:int cstride:int pitch:int upper:int "
            "P poff:int")

    def __call__(self, queue, rows, cols, joints, F0, nf, G0, ng, cstride, pitch, out, poff, local0=None,
                 upper=False):
        """rows/cols: (ux, uz, v, centroid height) per extended frame; cstride: the column arrays' joint stride
        (≥ G0 + ng + 8); pitch: P's row pitch (≥ ng rounded up to 8); P starts at out + poff.

        upper: leave blocks with every frame f > g unwritten (symmetric tile, lower part mirrored)."""
        gsize, local = self.ranges(nf, ng, local0)
        rux, ruz, rv, ry = rows
        cux, cuz, cv, cy = cols
        return self.enqueue(queue, gsize, local, rux=rux, ruz=ruz, rv=rv, ry=ry, cux=cux, cuz=cuz, cv=cv, cy=cy,
                            joints=joints, F0=F0, nf=nf, G0=G0, ng=ng, cstride=cstride, pitch=pitch,
                            upper=int(upper), P=out, poff=poff)


class FrameProductsKernel(_ProductsKernel):
    """The register path (CPU default): each work-item 8 consecutive columns (one float8) × ROWS rows.

    ``FrameProductsKernel.for_device`` picks this or LocalFrameProductsKernel (the GPU default)."""

    file, entry = "frame_products.cl", "frame_products"
    path = "register"
    PATHS = ("auto", "register", "local")
    ROWS = 4
    COLS = 8

    def __init__(self, ctx, device):
        super().__init__(ctx, device, {"ROWS": self.ROWS})

    @staticmethod
    def for_device(ctx, device, products: str | None = None):
        """products: "register", "local" or "auto" (local on a GPU device, register otherwise: on a CPU
        the register path is faster, bench/NOTES.md); None: $STMCL_PRODUCTS, else "auto"."""
        choice = (products if products is not None else os.environ.get("STMCL_PRODUCTS") or "auto").strip().lower()
        if choice not in FrameProductsKernel.PATHS:
            raise EngineError(f"unknown frame_products path {choice!r} (products= or STMCL_PRODUCTS): "
                              f"one of {', '.join(FrameProductsKernel.PATHS)}")
        if choice == "auto":
            choice = "local" if device.type & cl.device_type.GPU else "register"
        return LocalFrameProductsKernel(ctx, device) if choice == "local" else FrameProductsKernel(ctx, device)

    def ranges(self, nf, ng, local0):
        local = self.local_2d(local0)
        gsize = (round_up((ng + self.COLS - 1) // self.COLS, local[0]),
                 round_up((nf + self.ROWS - 1) // self.ROWS, local[1]))
        return gsize, local


class LocalFrameProductsKernel(_ProductsKernel):
    """The local-memory tiled path (GPU default; frame_products_local.cl): a TX × TY work-group stages
    KC joints of a BM × BN block's row and column features in __local memory per chunk, each item
    accumulates RM × RN elements of P in registers. Same arguments and outputs as FrameProductsKernel
    (local0 is ignored: the group shape is compiled in).

    The group shape is compiled in (reqd_work_group_size): the first of SHAPES that the device and
    the built kernel allow (CL_KERNEL_WORK_GROUP_SIZE, max work-item sizes, local memory)."""

    file, entry = "frame_products_local.cl", "frame_products_local"
    path = "local"
    KC = 8
    SHAPES = ((16, 16, 4, 4), (16, 8, 4, 4), (8, 8, 4, 4), (4, 4, 4, 4), (1, 1, 4, 4))  # TX, TY, RM, RN

    def __init__(self, ctx, device):
        errors = []
        for tx, ty, rm, rn in self.SHAPES:
            items = device.max_work_item_sizes
            local_bytes = 4 * 3 * self.KC * ((ty * rm + 4) + tx * rn)
            if tx * ty > device.max_work_group_size or tx > items[0] or ty > items[1] \
                    or local_bytes > device.local_mem_size:
                continue
            try:
                super().__init__(ctx, device, {"TX": tx, "TY": ty, "RM": rm, "RN": rn, "KC": self.KC})
            except cl.Error as exc:  # pragma: no cover - a device that rejects this shape
                errors.append(f"{tx}x{ty}: {exc}")
                continue
            if tx * ty <= self.max_group:
                self.group, self.block = (tx, ty), (ty * rm, tx * rn)  # block: (rows, columns) of P per group
                return
            errors.append(f"{tx}x{ty}: kernel work-group size {self.max_group}")
        raise EngineError(f"frame_products_local: no work-group shape fits {device.name.strip()}: {errors}")

    def local_2d(self, preferred0: int | None = None) -> tuple[int, int]:
        return self.group

    def ranges(self, nf, ng, local0):
        (tx, ty), (bm, bn) = self.group, self.block
        return (tx * ((round_up(ng, 8) + bn - 1) // bn), ty * ((nf + bm - 1) // bm)), self.group


class WindowDistanceKernel(_Kernel):
    """Each work-item: 4 row windows × 8 consecutive column windows (one float8 each)."""

    file, entry = "window_distance.cl", "window_distance"
    ARGS = ("P poff:int nf:int pitch:int re rdx rdz rself ce cdx cdz cself wt T:int "
            "r0:int nr:int F0:int c0:int nc:int G0:int cstride:int D dpitch:int upper:int")
    ROWS, COLS = 4, 8

    def __call__(self, queue, P, poff, nf, pitch, rwin, cwin, wt, T, r0, nr, F0, c0, nc, G0, ncols_total, out,
                 dpitch, local0=16, upper=False):
        """rwin/cwin: (extended start, dx, dz, self); ncols_total: the column arrays' stride (≥ c0 + nc + 7).

        upper: leave 4×8 blocks with every pair i > j unwritten (the host mirrors them)."""
        local = self.local_2d(local0)
        gsize = (round_up((nc + self.COLS - 1) // self.COLS, local[0]),
                 round_up((nr + self.ROWS - 1) // self.ROWS, local[1]))
        re, rdx, rdz, rself = rwin
        ce, cdx, cdz, cself = cwin
        return self.enqueue(queue, gsize, local, P=P, poff=poff, nf=nf, pitch=pitch,
                            re=re, rdx=rdx, rdz=rdz, rself=rself, ce=ce, cdx=cdx, cdz=cdz, cself=cself, wt=wt, T=T,
                            r0=r0, nr=nr, F0=F0, c0=c0, nc=nc, G0=G0, cstride=ncols_total, D=out, dpitch=dpitch,
                            upper=int(upper))


class WindowSlideKernel(_Kernel):
    """Uniform time weights: each work-item slides along R diagonal steps × 8 lanes (window_slide.cl)."""

    file, entry = "window_slide.cl", "window_slide"
    ARGS = ("P poff:int nf:int pitch:int re rdx rdz rw ce cw cstride:int T:int w:float "
            "r0:int nr:int strips s0:int F0:int c0:int nc:int ca:int G0:int D dpitch:int upper:int")
    R, COLS, OFF = 16, 8, 32

    def __init__(self, ctx, device):
        super().__init__(ctx, device, {"R": self.R, "OFF": self.OFF})
        self.left = (self.R + 6) // 8  # extra lane blocks left of the tile (a < 0)

    PAD = 1024  # sentinel entries after the strip table: work-items of a rounded-up grid read one and stop

    @classmethod
    def strip_starts(cls, ext_start: np.ndarray) -> np.ndarray:
        """Every strip's first row: each clip's (a clip starts where the extended starts jump) and every
        R rows after it in that clip; then the row count, PAD + 1 times (window_slide.cl's ``strips``)."""
        n = len(ext_start)
        first = np.ones(n, dtype=bool)
        first[1:] = np.diff(ext_start) != 1
        clip_start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
        starts = np.nonzero((np.arange(n) - clip_start) % cls.R == 0)[0]
        return np.concatenate([starts, np.full(cls.PAD + 1, n)]).astype(np.int32)

    def anchors(self, strips: np.ndarray, r0: int, r1: int, c0: int) -> tuple[int, int, int]:
        """(s0, s1, ca) for a tile of rows r0 … r1 − 1 from column c0: its strips are strips[s0:s1]; P must
        hold rows from strips[s0] and columns from ca (the pairs' anchors)."""
        s0 = int(np.searchsorted(strips, r0, side="right")) - 1
        s1 = int(np.searchsorted(strips, r1, side="left"))
        return s0, s1, max(0, c0 - (self.R - 1))

    def __call__(self, queue, P, poff, nf, pitch, rs, cs, T, w, r0, nr, strips, s0, s1, F0, c0, nc, ca, G0, out,
                 dpitch, local0=16, upper=False):
        """rs: (extended starts, dx, dz, rw); cs: (extended starts, cw, cw stride), both from
        _DeviceFeatures.slide_data; strips: its strip table (buffer) and the tile's strips s0 … s1 − 1;
        P holds rows from the first strip's start and columns from ca (anchors())."""
        local = self.local_2d(local0)
        gsize = (round_up(self.left + (nc + self.COLS - 1) // self.COLS, local[0]), round_up(s1 - s0, local[1]))
        if gsize[1] - (s1 - s0) > self.PAD:
            raise ValueError("window_slide: a local size beyond the strip table's padding")
        re, rdx, rdz, rw = rs
        ce, cw, cstride = cs
        return self.enqueue(queue, gsize, local, P=P, poff=poff, nf=nf, pitch=pitch, re=re, rdx=rdx, rdz=rdz, rw=rw,
                            ce=ce, cw=cw, cstride=cstride, T=T, w=w, r0=r0, nr=nr, strips=strips, s0=s0, F0=F0,
                            c0=c0, nc=nc, ca=ca, G0=G0, D=out, dpitch=dpitch, upper=int(upper))


class PairAlignmentKernel(_Kernel):
    """D, θ, x0, z0 for a list of pairs (pair_alignment.cl). On a CPU each work-item takes 8 pairs, one
    per float8 lane (1.7× faster on PoCL, bench/NOTES.md), with every lane's operations those of the
    one-pair kernel (the GPU's), so both give the same bits. ``lanes`` (or $STMCL_PAIR_LANES) forces one."""

    file = "pair_alignment.cl"
    ENTRIES = {1: "pair_alignment", 8: "pair_alignment8"}
    SIDE = ("q", "frame", "dx", "dz", "my", "self", "xbar", "zbar")  # one corpus's arrays, "a" or "b" in front
    ARGS = ("aq aframe adx adz amy aself axbar azbar bq bframe bdx bdz bmy bself bxbar bzbar "
            "wt T:int wj J:int rows cols npairs:int out")

    def __init__(self, ctx, device, lanes: int | None = None):
        lanes = lanes or int(os.environ.get("STMCL_PAIR_LANES") or (1 if device.type & cl.device_type.GPU else 8))
        if lanes not in self.ENTRIES:
            raise EngineError(f"pair kernel lanes must be one of {sorted(self.ENTRIES)}, not {lanes}")
        self.lanes, self.entry = lanes, self.ENTRIES[lanes]
        super().__init__(ctx, device)

    def __call__(self, queue, fa, fb, wt, T, wj, J, rows, cols, npairs, out):
        """fa, fb: each corpus's arrays in SIDE's order (_DeviceFeatures.pair_frames + pair_windows)."""
        local = self.local_1d()
        items = -(-max(npairs, 1) // self.lanes)
        sides = {side + name: buf for side, data in (("a", fa), ("b", fb)) for name, buf in zip(self.SIDE, data)}
        return self.enqueue(queue, (round_up(items, local[0]),), local, **sides, wt=wt, T=T, wj=wj, J=J,
                            rows=rows, cols=cols, npairs=npairs, out=out)


class TileScanKernels:
    """tile_minima.cl: mirror a symmetric tile's lower pairs, find a core's match candidates, pool it
    (one build, three kernels, each with its work-group shape from _Kernel). A tile_minima work-item
    scans ROWS rows × 8 columns: 16 rows on a CPU (few items, each a float8 compare per row), 1 on a
    GPU (many items)."""

    file = "tile_minima.cl"
    CORE = "D dpitch:int r0:int c0:int cr0:int cr1:int cc0:int cc1:int"  # a tile and its core, as each entry takes it
    ARGS = {"mirror_lower": "D dpitch:int ro:int co:int n:int",
            "tile_minima": f"{CORE} both:int clip frames:int threshold:float min_gap:int mode2d:int out capacity:int "
                           "count",
            "tile_pool": f"{CORE} p:int out opitch:int"}

    def __init__(self, ctx, device, rows: int | None = None):
        """rows: tile_minima's rows per work-item (default by device type; tests force the GPU's on PoCL)."""
        self.rows = rows or (1 if device.type & cl.device_type.GPU else 16)
        program = build_program(ctx, self.file, {"ROWS": self.rows})
        self._mirror, self._minima, self._pool = (_Entry(ctx, device, program, name, self.ARGS[name])
                                                 for name in ("mirror_lower", "tile_minima", "tile_pool"))

    def mirror(self, queue, D, dpitch, ro, co, n):
        return self._mirror.launch(queue, (n, n), D=D, dpitch=dpitch, ro=ro, co=co, n=n)

    def minima(self, queue, D, dpitch, r0, c0, core, clip, frames, threshold, min_gap, mode2d, out, capacity,
               count):
        """Candidates of the core (cr0, cr1, cc0, cc1), in D and, off the diagonal, in Dᵀ."""
        cr0, cr1, cc0, cc1 = core
        size = (-(-(cc1 - cc0) // 8), -(-(cr1 - cr0) // self.rows))
        return self._minima.launch(queue, size, D=D, dpitch=dpitch, r0=r0, c0=c0, cr0=cr0, cr1=cr1, cc0=cc0,
                                   cc1=cc1, both=int(cr0 != cc0), clip=clip, frames=frames, threshold=threshold,
                                   min_gap=max(1, min_gap), mode2d=int(mode2d), out=out, capacity=capacity,
                                   count=count)

    def pool(self, queue, D, dpitch, r0, c0, core, p, out, shape):
        cr0, cr1, cc0, cc1 = core
        return self._pool.launch(queue, (shape[1], shape[0]), D=D, dpitch=dpitch, r0=r0, c0=c0, cr0=cr0, cr1=cr1,
                                 cc0=cc0, cc1=cc1, p=p, out=out, opitch=shape[1])


class _Entry(_Kernel):
    """One entry of a shared program, launched over a 2-D range rounded up to its work-group shape
    (the kernels return early outside the range)."""

    def __init__(self, ctx, device, program, entry, args):
        self.entry, self.ARGS = entry, args
        super().__init__(ctx, device, program=program)

    def launch(self, queue, size, **args):
        local = self.local_2d()
        return self.enqueue(queue, (round_up(size[0], local[0]), round_up(size[1], local[1])), local, **args)
