"""Every OpenCL kernel path, forced on the device under test (PoCL here), against the float64 numpy engine.

Paths: frame_products "register" (frame_products.cl, the CPU default) and "local" (frame_products_local.cl,
__local-memory tiled, the GPU default) × window_slide (uniform taper) and window_distance (forced with
``engine.use_slide = False``, and every tapered spec). Outputs are poisoned (NaN) so unwritten elements show;
tiles 64 and 100 do not divide the frame counts, clips have odd lengths. Bound as in tests/test_engine.py:
max |D − D64| ≤ 1e-3 × q01 (the seeded random corpus: test_engine.check_mixed_bound, its far pairs lie beyond
float32's absolute reach). Also: work-group shapes (device queries, CPU stays 16 × 1; GPU shapes run on PoCL).
"""

from __future__ import annotations

import numpy as np
import pytest

from stmcl.clouds import make_features, make_spec
from stmcl.engine.base import EngineError
from stmcl.engine.numpy_engine import NumpyEngine
from conftest import opencl_device, opencl_device_params
from test_engine import assemble, check_bound, check_mixed_bound, offdiag_q01, random_corpus

from stmcl.engine import opencl, opencl_kernels
from stmcl.engine.opencl_devices import available, cl, kernel_source

if not available():
    pytest.skip("no OpenCL platform available (pyopencl or an ICD is missing)", allow_module_level=True)

PATHS = ("register", "local")
WINDOWS = [("none", "slide"), ("none", "distance"), ("hann", "distance")]  # (taper, window kernel)
TILES = (64, 100)
SYNTH_LENGTHS = (57, 91, 33, 129)  # odd clip lengths, 310 frames
SYNTH_JOINTS = 23  # 8 + 8 + 7: the local path's last joint chunk is partial


@pytest.fixture(scope="module", params=opencl_device_params())
def engines(request):
    """One poisoned engine per frame_products path, on each OpenCL device that builds the kernels."""
    return {p: opencl.OpenCLEngine(device=opencl_device(request.param), poison=True, products=p) for p in PATHS}


class _Counting:
    """Wraps a kernel object and counts its launches (which window kernel really ran)."""

    def __init__(self, kernel):
        self.inner, self.calls = kernel, 0

    def __call__(self, *args, **kw):
        self.calls += 1
        return self.inner(*args, **kw)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def run_path(engine, window, f, fb=None, tile=None):
    """engine.tiles through test_engine.assemble with the window kernel forced; asserts it was the one used."""
    slide, dist = _Counting(engine.slide), _Counting(engine.window)
    saved = engine.slide, engine.window, engine.use_slide
    engine.slide, engine.window, engine.use_slide = slide, dist, window == "slide"
    try:
        d, cover, _ = assemble(engine, f, fb, tile=tile)
    finally:
        engine.slide, engine.window, engine.use_slide = saved
    used = slide if window == "slide" else dist
    other = dist if window == "slide" else slide
    assert used.calls > 0 and other.calls == 0, f"window kernel {window!r} was not the one used"
    want = np.ones_like(cover[np.triu_indices(f.count)]) if fb is None else np.ones_like(cover)
    assert np.array_equal(cover[np.triu_indices(f.count)] if fb is None else cover, want)
    return d


def _spec_features(positions, counts, names, taper, h, weights=None):
    spec = make_spec(names, 30, window_half=h, taper=taper, joint_weights=weights)
    return make_features(positions, counts, spec)


@pytest.fixture(scope="module")
def mini_data(mini_dir):
    from stmcl.corpus import load_corpus
    c = load_corpus(mini_dir, fps=30)
    out = {}
    for taper in ("none", "hann"):
        f = _spec_features(c.cloud_positions(), c.frame_counts, c.cloud_joint_names, taper, 5 if taper == "none" else 3)
        d64 = NumpyEngine(np.float64).matrix(f)
        out[taper] = (f, d64, offdiag_q01(d64))
    return out


@pytest.fixture(scope="module")
def synth_data():
    rng = np.random.default_rng(2024)
    pos, lengths = random_corpus(rng, SYNTH_JOINTS, lengths=SYNTH_LENGTHS)
    names = [f"j{k}" for k in range(SYNTH_JOINTS)]
    wj = rng.uniform(0.2, 2.0, SYNTH_JOINTS)
    out = {"positions": pos}
    for taper in ("none", "hann"):
        f = _spec_features(pos, lengths, names, taper, 2, wj)
        d64 = NumpyEngine(np.float64).matrix(f)
        out[taper] = (f, d64, offdiag_q01(d64))
    return out


# ---------------------------------------------------------------------------------------------- D per path

@pytest.mark.parametrize("tile", TILES)
@pytest.mark.parametrize("taper,window", WINDOWS)
@pytest.mark.parametrize("path", PATHS)
def test_path_mini_corpus(engines, mini_data, path, taper, window, tile):
    f, d64, q01 = mini_data[taper]
    e = engines[path]
    assert e.products.path == path
    d = run_path(e, window, f, tile=tile)
    check_bound(f"{path} products, {window}, mini {taper}, tile {tile}", d, d64, q01)


@pytest.mark.parametrize("tile", TILES)
@pytest.mark.parametrize("taper,window", WINDOWS)
@pytest.mark.parametrize("path", PATHS)
def test_path_seeded_synthetic(engines, synth_data, path, taper, window, tile):
    f, d64, q01 = synth_data[taper]
    d = run_path(engines[path], window, f, tile=tile)
    check_mixed_bound(f"{path} products, {window}, synthetic J={SYNTH_JOINTS} {taper}, tile {tile}", d, d64, q01)


@pytest.mark.parametrize("taper,window", WINDOWS)
def test_local_path_two_corpus_and_paths_agree(engines, synth_data, taper, window):
    """Two-corpus tiles (no upper skipping) on the local path; register and local give the same D."""
    f, d64, q01 = synth_data[taper]
    starts = np.concatenate([[0], np.cumsum(SYNTH_LENGTHS)])
    rows = np.arange(starts[1], starts[3])  # clips 1 and 2 as the second corpus: the oracle's sub-block
    fb = make_features(synth_data["positions"][rows], np.array(SYNTH_LENGTHS[1:3]), f.spec)
    want = d64[:, rows]
    d = {p: run_path(engines[p], window, f, fb, tile=100) for p in PATHS}
    check_mixed_bound(f"local products, {window}, two-corpus {taper}", d["local"], want, q01)
    diff = float(np.max(np.abs(d["local"] - d["register"])))
    assert diff <= 1e-5 * q01, f"local vs register D differ by {diff:.3e} (q01 {q01:.4g})"


# ---------------------------------------------------------------------------------------------- P itself

def _products(engine, kernel, da, r0, r1, c0, c1, T, J, upper):
    """One tile's P from `kernel` (NaN-filled first), as [3, nf, pitch] plus the margins."""
    import pyopencl as cl
    F0, F1 = int(da.ext_start[r0]), int(da.ext_start[r1 - 1]) + T
    G0, G1 = int(da.ext_start[c0]), int(da.ext_start[c1 - 1]) + T
    nf, ng = F1 - F0, G1 - G0
    pitch, margin = -(-ng // 16) * 16, 64
    size = 3 * nf * pitch + 2 * margin
    buf = cl.Buffer(engine.ctx, cl.mem_flags.READ_WRITE, 4 * size)
    cl.enqueue_fill_buffer(engine.queue, buf, np.float32(np.nan), 0, 4 * size)
    kernel(engine.queue, da.row_frames, da.col_frames, J, F0, nf, G0, ng, da.col_stride, pitch, buf, margin,
           upper=upper)
    host = np.empty(size, np.float32)
    cl.enqueue_copy(engine.queue, host, buf)
    return host, margin, nf, ng, pitch


@pytest.mark.parametrize("shape", [None, (8, 4, 2, 8), (4, 8, 3, 2)], ids=["default", "8x4-2x8", "4x8-3x2"])
def test_local_products_equal_register_products(engines, synth_data, shape):
    """P of the local path = P of the register path to float32 rounding, on every element the register
    path writes; nothing outside rows < nf, columns < ng rounded up to 8 is written (margins stay NaN)."""
    e = engines["register"]
    f = synth_data["none"][0]
    reg = e.products
    local = engines["local"].products
    if shape is not None:  # other compiled group shapes / register blocks, on the same context
        cls = type("Shaped", (opencl_kernels.LocalFrameProductsKernel,), {"SHAPES": (shape,)})
        local = cls(e.ctx, e.cl_device)
        assert local.group == shape[:2] and local.block == (shape[1] * shape[2], shape[0] * shape[3])
    else:
        local = opencl_kernels.LocalFrameProductsKernel(e.ctx, e.cl_device)
    da = opencl._DeviceFeatures(e.ctx, f)
    T, J = f.spec.window, len(f.spec.joint_weights)
    n = f.count
    for r0, r1, c0, c1, upper in [(0, n, 0, n, True), (0, 100, 0, 100, True), (37, 201, 0, 211, False),
                                  (100, n, 3, 150, True), (5, 6, 3, 70, False), (150, 250, 180, 300, True)]:
        a, margin, nf, ng, pitch = _products(e, reg, da, r0, r1, c0, c1, T, J, upper)
        b, *_ = _products(e, local, da, r0, r1, c0, c1, T, J, upper)
        assert np.isnan(b[:margin]).all() and np.isnan(b[-margin:]).all(), "local path wrote into a margin"
        a3, b3 = (x[margin:-margin].reshape(3, nf, pitch) for x in (a, b))
        ng8 = -(-ng // 8) * 8
        assert np.isnan(b3[:, :, ng8:]).all(), "local path wrote past the columns the register path writes"
        wrote = np.isfinite(a3)
        assert wrote.any() and np.isfinite(b3[wrote]).all(), "local path left elements unwritten"
        for p in range(3):
            scale = float(np.abs(a3[p][wrote[p]]).max())
            diff = float(np.max(np.abs(a3[p][wrote[p]] - b3[p][wrote[p]])))
            assert diff <= 8 * J * np.finfo(np.float32).eps * scale, \
                f"P{p} tile {(r0, r1, c0, c1, upper)}: local vs register {diff:.3e} (scale {scale:.3g})"


# ---------------------------------------------------------------------------------------------- choosing

def test_auto_and_environment_choose_the_path(engines, monkeypatch):
    e = engines["register"]
    gpu = bool(e.cl_device.type & cl.device_type.GPU)
    pick = opencl_kernels.FrameProductsKernel.for_device
    monkeypatch.delenv("STMCL_PRODUCTS", raising=False)
    assert pick(e.ctx, e.cl_device, "auto").path == ("local" if gpu else "register")
    assert pick(e.ctx, e.cl_device, None).path == ("local" if gpu else "register")
    monkeypatch.setenv("STMCL_PRODUCTS", "local")
    assert pick(e.ctx, e.cl_device, None).path == "local"
    assert pick(e.ctx, e.cl_device, "register").path == "register"  # the argument wins over the environment
    monkeypatch.setenv("STMCL_PRODUCTS", "Register")
    assert pick(e.ctx, e.cl_device, None).path == "register"
    monkeypatch.setenv("STMCL_PRODUCTS", "bogus")
    with pytest.raises(EngineError, match="bogus"):
        pick(e.ctx, e.cl_device, None)
    with pytest.raises(EngineError, match="tiled"):
        pick(e.ctx, e.cl_device, "tiled")


def _kernels(engine):
    return {"products": engine.products, "window": engine.window, "slide": engine.slide, "pair": engine.pair}


def test_cpu_local_size_stays_16(engines):
    e = engines["register"]
    if e.cl_device.type & cl.device_type.GPU:
        pytest.skip("the device under test is a GPU")
    for name, k in _kernels(e).items():
        assert k.shape == "cpu", name
        assert k.local_2d() == (16, 1) and k.local_2d(16) == (16, 1), name
        assert k.local_1d() == (64,), name
    assert engines["local"].products.local_2d() == engines["local"].products.group


def test_chosen_local_sizes_fit(engines):
    """On the real kernels and on made-up device queries: each dimension within the device's limit, the
    product within the kernel's max work-group size; GPU 2-D shapes a multiple of the preferred multiple."""
    for e in engines.values():
        for name, k in _kernels(e).items():
            for local in (k.local_2d(), k.local_1d()):
                assert np.prod(local) <= k.max_group, (name, local, k.max_group)
                assert all(x <= m for x, m in zip(local, k.max_items)), (name, local, k.max_items)
    choose = opencl_kernels._Kernel.choose_local
    for max_group in (1, 3, 16, 64, 100, 128, 192, 256, 512, 1024, 4096):
        for multiple in (1, 4, 8, 16, 32, 64, 128):
            for items in ((1024, 1024, 64), (256, 256, 256), (64, 4, 1), (8, 8, 8)):
                for shape in ("cpu", "gpu"):
                    for dims in (1, 2):
                        local = choose(shape, max_group, multiple, items, dims)
                        assert len(local) == dims and all(x >= 1 for x in local)
                        assert int(np.prod(local)) <= max_group, (shape, max_group, multiple, items, local)
                        assert all(x <= m for x, m in zip(local, items)), (shape, max_group, items, local)
                        if shape == "cpu" and dims == 2 and max_group >= 16 and items[0] >= 16:
                            assert local == (16, 1)
                        if shape == "gpu" and dims == 2 and max_group >= 256 and multiple <= 64 and \
                                items[0] >= max(multiple, 16) and items[1] >= 16:
                            assert 64 <= int(np.prod(local)) <= 256 and int(np.prod(local)) % multiple == 0, \
                                (max_group, multiple, items, local)
    assert choose("gpu", 1024, 32, (1024, 1024, 64)) == (32, 8)  # NVIDIA-like
    assert choose("gpu", 256, 64, (1024, 1024, 1024)) == (64, 4)  # AMD-like


def test_kernel_args_name_the_signatures(engines):
    """Every wrapper's ARGS lists its entry's parameters in the .cl order, buffers as pointers and scalars
    with their types: checked against the argument info of each program built with -cl-kernel-arg-info."""
    e, pair = engines["register"], opencl_kernels.PairAlignmentKernel
    cases = [(k.file, k.entry, k.ARGS) for k in (e.products, engines["local"].products, e.window, e.slide)]
    cases += [(pair.file, entry, pair.ARGS) for entry in pair.ENTRIES.values()]
    cases += [(e.scan_kernels.file, entry, args) for entry, args in e.scan_kernels.ARGS.items()]
    programs, info = {}, cl.kernel_arg_info
    for file, entry, args in cases:
        if file not in programs:
            programs[file] = cl.Program(e.ctx, kernel_source(file)).build(options=["-cl-kernel-arg-info"])
        kernel = getattr(programs[file], entry)
        got = [(kernel.get_arg_info(i, info.NAME), kernel.get_arg_info(i, info.TYPE_NAME))
               for i in range(kernel.num_args)]
        want = [p.partition(":")[::2] for p in args.split()]
        assert [name for name, _ in got] == [name for name, _ in want], entry
        for (name, cl_type), (_, kind) in zip(got, want):
            assert cl_type == kind if kind else cl_type.endswith("*"), (entry, name, cl_type, kind)


@pytest.mark.parametrize("multiple", [8, 32])
def test_gpu_shapes_run_on_this_device(engines, synth_data, multiple):
    """The 2-D GPU work-group shapes (every kernel, both window kernels) give the same D on PoCL."""
    e = engines["register"]
    f, d64, q01 = synth_data["none"]
    saved = {name: (k.shape, k.multiple) for name, k in _kernels(e).items()}
    try:
        for k in _kernels(e).values():
            k.shape, k.multiple = "gpu", multiple
        assert e.window.local_2d()[1] > 1
        got = {w: run_path(e, w, f, tile=100) for w in ("slide", "distance")}
    finally:
        for name, k in _kernels(e).items():
            k.shape, k.multiple = saved[name]
    for w, d in got.items():
        check_mixed_bound(f"gpu shapes (multiple {multiple}), {w}", d, d64, q01)
        base = run_path(e, w, f, tile=100)
        assert float(np.max(np.abs(d - base))) <= 1e-5 * q01


@pytest.mark.parametrize("device", opencl_device_params())
def test_pair_kernel_lanes_give_the_same_bits(device):
    """The 8-lane pair kernel (the CPU default) and the one-pair kernel (the GPU default) give identical
    D, θ, x0, z0 on every pair (poisoned outputs, pair counts that are not multiples of 8), and agree with
    the float64 alignment of the features."""
    from stmcl.engine.alignment import pairs_from_features

    rng = np.random.default_rng(8)
    pos, counts = random_corpus(rng, SYNTH_JOINTS, SYNTH_LENGTHS)
    f = _spec_features(pos, counts, [f"j{k}" for k in range(SYNTH_JOINTS)], "hann", 3)
    engines = {}
    for lanes in (1, 8):
        e = engines[lanes] = opencl.OpenCLEngine(device=opencl_device(device), poison=True)
        e.pair = opencl_kernels.PairAlignmentKernel(e.ctx, e.cl_device, lanes=lanes)
    assert engines[8].pair.entry == "pair_alignment8" and engines[1].pair.entry == "pair_alignment"
    for n in (1, 7, 9, 1001):
        rows, cols = rng.integers(0, f.count, n), rng.integers(0, f.count, n)
        one, eight = (engines[lanes].pairs(f, None, rows, cols) for lanes in (1, 8))
        for a, b in zip(one, eight):
            assert not np.isnan(a).any()
            np.testing.assert_array_equal(a, b)
        d, theta, _, _ = pairs_from_features(f, f, rows, cols)
        assert np.max(np.abs(one[0] - d)) <= 1e-3 * max(float(np.median(d)), 1e-6)
        close = d > 1e-3
        assert np.max(np.abs(np.angle(np.exp(1j * (one[1][close] - theta[close])))), initial=0) < 1e-3
