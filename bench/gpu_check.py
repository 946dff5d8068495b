"""Prepared GPU check (issue 12 item 7): ``python bench/gpu_check.py [--device NAME] [--frames 16000]``.

In one process, on the first GPU (or ``--device`` / ``PYOPENCL_CTX``): lists the OpenCL devices, then for
every path — frame_products "register" / "local" × window kernel "slide" / "distance" (``use_slide = False``)
— on the shared corpus (bandai-namco, 5,970 frames, when ../shared or ./shared holds it) and a synthetic
corpus (stmcl.bench._corpus, 16,000 frames):

- accuracy: one poisoned sweep (unwritten elements show as NaN) against the float64 numpy engine, max
  |D − D64| / q01 (q01: 1 % quantile of the oracle's off-diagonal D). Shared corpus: every tile (the whole
  upper triangle); synthetic: a seeded sample of tiles (diagonal, first/last, off-diagonal), q01 from those.
  Bound: 1e-3 × q01 (README "The distance").
- time: the full upper-triangle sweep through ``engine.tiles`` with the harness's row-minimum consumer
  (stmcl/bench.py), median of --repeat (3) after the accuracy sweep as warm-up; pairs/s = N(N+1)/2 / s;
- the products kernel alone on one 512 tile (profiling events, best of 10).

Prints each row when it is done and one table at the end; exit status 0 when every path was checked and is
within the bound, 1 when one is not, 2 when paths were skipped for the deadline. Never hangs: paths are skipped when the time left looks too short; at --deadline
(170 s by default; about 1 minute expected on an H100) a watchdog thread prints the table so far and exits
with status 3, and 10 s later (a driver call holding the interpreter) faulthandler dumps every thread's
stack and exits from C.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
T0 = time.perf_counter()


def _import_stmcl():
    """stmcl from the install, else from this checkout (stmcl.kernels is the repo's kernels/ folder)."""
    try:
        import stmcl.kernels  # noqa: F401
        return
    except ImportError:
        pass
    import importlib.util
    sys.path.insert(0, str(ROOT))
    import stmcl  # noqa: F401
    spec = importlib.util.spec_from_file_location("stmcl.kernels", ROOT / "kernels" / "__init__.py",
                                                  submodule_search_locations=[str(ROOT / "kernels")])
    module = importlib.util.module_from_spec(spec)
    sys.modules["stmcl.kernels"] = module
    spec.loader.exec_module(module)


def log(msg: str):
    print(f"[{time.perf_counter() - T0:6.1f} s] {msg}", flush=True)


def shared_corpus_dir() -> Path | None:
    for base in (ROOT.parent / "shared", ROOT / "shared"):
        path = base / "corpus" / "bandai-namco"
        if path.is_dir() and any(path.glob("*.bvh")):
            return path
    return None


def load_shared(path: Path):
    from stmcl.clouds import make_features, make_spec
    from stmcl.corpus import load_corpus
    corpus = load_corpus(path, fps=30)
    spec = make_spec(corpus.cloud_joint_names, corpus.fps, window_half=5)
    return make_features(corpus.cloud_positions(), corpus.frame_counts, spec)


def load_synthetic(frames: int):
    from stmcl.bench import _corpus
    return _corpus("synthetic", frames)[2]


def oracle_tiles(f, side: int, sample: int | None, seed: int = 0):
    """{(r0, r1, c0, c1): float64 D} on the symmetric grid of `side`, all tiles or a seeded sample, and q01."""
    from stmcl.engine.base import tile_grid
    from stmcl.engine.numpy_engine import NumpyEngine
    grid = tile_grid(f.count, f.count, side, True)
    if sample is None or sample >= len(grid):
        idx = list(range(len(grid)))
    else:
        diag = [i for i, (r0, _, c0, _) in enumerate(grid) if r0 == c0]
        rng = np.random.default_rng(seed)
        rest = [i for i in range(len(grid)) if i not in (diag[0], diag[-1], 1, len(grid) - 2)]
        pick = rng.choice(rest, size=max(0, sample - 4), replace=False).tolist()
        idx = sorted({diag[0], diag[-1], 1, len(grid) - 2, *pick})
    out, off = {}, []
    for t in NumpyEngine(np.float64).tiles(f, tile=side, only=idx):
        out[(t.r0, t.r1, t.c0, t.c1)] = t.d
        i = np.arange(t.r0, t.r1)[:, None]
        j = np.arange(t.c0, t.c1)[None, :]
        off.append(t.d[i < j])
    return out, float(np.quantile(np.concatenate(off), 0.01))


def accuracy_sweep(engine, f, side, oracle, q01):
    """One poisoned sweep: (max |D − D64| / q01 over the oracle's tiles, non-finite count over every tile)."""
    engine.poison, worst, bad = True, 0.0, 0
    try:
        for t in engine.tiles(f, tile=side):
            bad += int(np.count_nonzero(~np.isfinite(t.d)))
            ref = oracle.get((t.r0, t.r1, t.c0, t.c1))
            if ref is not None:
                err = np.abs(t.d.astype(np.float64) - ref)
                worst = max(worst, float(np.nanmax(err)) if np.isfinite(err).any() else np.inf)
    finally:
        engine.poison = False
    return worst / q01, bad


def timed_sweep(engine, f, side):
    row_min = np.full(f.count, np.inf, dtype=np.float32)
    t = time.perf_counter()
    for tile in engine.tiles(f, tile=side):
        np.minimum.at(row_min, np.arange(tile.r0, tile.r1), tile.d.min(axis=1))
    return time.perf_counter() - t


def products_tile_ms(engine, f, reps=10):
    """The products kernel alone on one 512 × 512 window tile (rows 0…511, columns 512…1023), profiled."""
    import pyopencl as cl
    from stmcl.engine import opencl
    n = f.count
    if n < 1024:
        return float("nan")
    queue = cl.CommandQueue(engine.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
    da = opencl._DeviceFeatures(engine.ctx, f)
    T, J = f.spec.window, len(f.spec.joint_weights)
    F0, F1 = int(da.ext_start[0]), int(da.ext_start[511]) + T
    G0, G1 = int(da.ext_start[512]), int(da.ext_start[1023]) + T
    nf, ng = F1 - F0, G1 - G0
    pitch = -(-ng // 16) * 16
    buf = cl.Buffer(engine.ctx, cl.mem_flags.READ_WRITE, 4 * (3 * nf * pitch + 128))
    best = float("inf")
    for _ in range(reps + 1):
        ev = engine.products(queue, da.row_frames, da.col_frames, J, F0, nf, G0, ng, da.col_stride, pitch, buf, 64)
        ev.wait()
        best = min(best, (ev.profile.end - ev.profile.start) * 1e-6)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default=None, help="OpenCL device (P:D or a name substring); default: first GPU")
    ap.add_argument("--frames", type=int, default=16000, help="synthetic corpus size (0: none)")
    ap.add_argument("--no-shared", action="store_true", help="skip the shared corpus")
    ap.add_argument("--repeat", type=int, default=3, help="timed sweeps per path (median)")
    ap.add_argument("--sample-tiles", type=int, default=24, help="oracle tiles checked on the synthetic corpus")
    ap.add_argument("--deadline", type=float, default=170.0, help="seconds before the watchdog exits")
    args = ap.parse_args(argv)
    rows = []
    watchdog = threading.Timer(args.deadline, _deadline_exit, (rows, args))
    watchdog.daemon = True
    watchdog.start()
    faulthandler.dump_traceback_later(args.deadline + 10, exit=True)  # C-level: fires inside a hung driver call
    deadline = T0 + args.deadline - 5
    _import_stmcl()
    from stmcl.engine import opencl, opencl_devices, opencl_kernels

    log("OpenCL devices:")
    for d in opencl_devices.list_devices():
        print(f"    {d['id']:5s} {d['type']:12s} {d['platform']} / {d['device']}: {d['compute_units']} CUs, "
              f"{d['global_memory_mib']} MiB, max alloc {d['max_alloc_mib']} MiB, {d['version']}", flush=True)
    engines = {}
    for path in ("register", "local"):
        t = time.perf_counter()
        engines[path] = opencl.OpenCLEngine(device=args.device, products=path)
        e = engines[path]
        log(f"engine products={path}: {e.device}, built in {time.perf_counter() - t:.1f} s; local sizes: products "
            f"{e.products.local_2d()} (max {e.products.max_group}, multiple {e.products.multiple}), window "
            f"{e.window.local_2d()}, slide {e.slide.local_2d()}, pair {e.pair.local_1d()}")
    auto = opencl_kernels.FrameProductsKernel.for_device(engines["register"].ctx, engines["register"].cl_device, "auto")
    log(f"auto picks products={auto.path} on this device")

    corpora = []
    shared = None if args.no_shared else shared_corpus_dir()
    if shared is not None:
        corpora.append(("bandai-namco", lambda: load_shared(shared), None))
    elif not args.no_shared:
        log("shared corpus not found (../shared/corpus/bandai-namco or ./shared/corpus/bandai-namco): skipped")
    if args.frames > 0:
        corpora.append((f"synthetic {args.frames}", lambda: load_synthetic(args.frames), args.sample_tiles))

    failed, skipped = False, 0
    for name, load, sample in corpora:
        t = time.perf_counter()
        f = load()
        side = engines["register"].tile_size(f)
        oracle, q01 = oracle_tiles(f, side, sample)
        n = f.count
        pairs = n * (n + 1) // 2
        log(f"{name}: {n} frames, tile {side}, float64 oracle on {len(oracle)} tiles, q01 = {q01:.4g} "
            f"({time.perf_counter() - t:.1f} s)")
        for path, e in engines.items():
            prod_ms = products_tile_ms(e, f)
            for window in ("slide", "distance"):
                if time.perf_counter() > deadline - 10:
                    skipped += 1
                    log(f"{name} {path}/{window}: skipped (deadline)")
                    continue
                e.use_slide = window == "slide"
                t = time.perf_counter()
                err, bad = accuracy_sweep(e, f, side, oracle, q01)
                first = time.perf_counter() - t
                times = []
                for _ in range(args.repeat):
                    if time.perf_counter() + 1.5 * first > deadline:
                        break
                    times.append(timed_sweep(e, f, side))
                med = float(np.median(times)) if times else float("nan")
                ok = bad == 0 and err <= 1e-3
                failed |= not ok
                row = (name, n, path, window, err, bad, prod_ms, med, pairs / med if times else float("nan"),
                       len(times), "ok" if ok else "FAIL")
                rows.append(row)
                log(f"{name} products={path} window={window}: err {err:.3e} × q01, non-finite {bad}, "
                    f"products tile {prod_ms:.3f} ms, sweep median {med:.4f} s of {len(times)} "
                    f"({row[8]:.3g} pairs/s), {row[-1]}")
            e.use_slide = True

    watchdog.cancel()
    faulthandler.cancel_dump_traceback_later()
    print(f"\nDevice: {engines['register'].device}")
    print_table(rows, args)
    if skipped:
        print(f"{skipped} path(s) skipped for the deadline")
    print(f"total {time.perf_counter() - T0:.1f} s", flush=True)
    return 1 if failed else 2 if skipped else 0


def _deadline_exit(rows, args):
    print(f"\nDEADLINE: {args.deadline:.0f} s passed; the rows done so far:", flush=True)
    print_table(list(rows), args)
    sys.stdout.flush()
    os._exit(3)


def print_table(rows, args):
    print(f"bound 1e-3 × q01; sweep = median of {args.repeat} full upper-triangle sweeps "
          f"(engine.tiles + row minima), after one poisoned accuracy sweep")
    head = (f"{'corpus':18s} {'frames':>6s} {'products':9s} {'window':9s} {'err/q01':>9s} {'NaN':>4s} "
            f"{'prod 512 ms':>11s} {'sweep s':>8s} {'pairs/s':>9s} {'runs':>4s}  status")
    print(head)
    print("-" * len(head))
    for name, n, path, window, err, bad, prod_ms, med, rate, runs, status in rows:
        print(f"{name:18s} {n:6d} {path:9s} {window:9s} {err:9.2e} {bad:4d} {prod_ms:11.3f} {med:8.4f} "
              f"{rate:9.3g} {runs:4d}  {status}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
