"""Distance benchmark: OpenCL engine vs numpy engine vs the direct reference, in one run.

Each measurement runs in its own child process (so peak RSS is that measurement's alone),
after a warm-up, as the median of ``--repeat`` full sweeps. A sweep streams every tile of the
upper triangle through a consumer that keeps per-row minima only (as the match stage would).
The direct reference is timed on a sample of rows and extrapolated.

Pairs are the N(N+1)/2 distinct pairs a sweep computes. "Useful GFLOP/s" counts the brute-force
formulation's work for every engine, so the numbers compare: per pair and cloud point,
4 products and 4 sums for θ's terms, 4 for the centroids, 3 for the vertical term and ~5 for
the final sum: 20·K flops, K = (2h+1)·J points.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from .bvh import write_bvh
from .clouds import make_features, make_spec
from .corpus import load_corpus
from .engine import get_engine
from .reference import Reference
from .synthetic import synthetic_motions

FLOPS_PER_POINT = 20
# the shared corpus beside the checkout (../shared/corpus/bandai-namco)
SHARED_CORPUS = os.path.normpath(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared",
                                             "corpus", "bandai-namco"))



def json_safe(obj):
    """obj with NaN and infinities as null: JSON has no such numbers (an error not measured is null)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj

def _corpus(kind: str, frames: int | None):
    if kind == "shared":
        corpus = load_corpus(SHARED_CORPUS, fps=30)
    else:
        folder = tempfile.mkdtemp(prefix="stmcl-bench-")
        assert frames is not None  # run_benchmark gives every synthetic corpus its size
        for name, motion in synthetic_motions(frames, seed=0):
            write_bvh(os.path.join(folder, name + ".bvh"), motion)
        corpus = load_corpus(folder, fps=30)
    spec = make_spec(corpus.cloud_joint_names, corpus.fps, window_half=5)
    return corpus, spec, make_features(corpus.cloud_positions(), corpus.frame_counts, spec)


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure_one(kind: str, frames: int | None, engine_name: str, repeat: int, sample_rows: int,
                loaded=None, device: str | None = None) -> dict:
    """One (corpus, engine) measurement; run in a child process. ``loaded``: (corpus, spec, features)
    to measure instead of the ``kind`` corpus (bench/match.py's corpora); ``device``: the OpenCL device
    ("P:D"; None: the default choice)."""
    corpus, spec, f = loaded if loaded is not None else _corpus(kind, frames)
    n = f.count
    k = spec.window * len(spec.joint_weights)
    pairs = n * (n + 1) // 2
    rng = np.random.default_rng(42)
    rows = np.sort(rng.choice(n, size=min(sample_rows, n), replace=False))
    ref = Reference(corpus.cloud_positions(), corpus.frame_counts, spec) if len(rows) else None
    if engine_name == "reference":
        t = time.perf_counter()
        for i in rows:
            assert ref is not None  # there are rows
            ref.row(int(i))
        dt = (time.perf_counter() - t) * pairs / (len(rows) * n)
        return {"engine": "reference (float64, direct)", "device": "numpy", "frames": n, "pairs": pairs, "k": k,
                "seconds": dt, "extrapolated": True, "error_q01": 0.0, "peak_rss_mib": _peak_rss_mib()}
    engine = get_engine(engine_name, device=device)
    row_min = np.full(n, np.inf, dtype=np.float32)
    sampled = {int(i): np.full(n, np.nan) for i in rows}

    def sweep(keep_sample=False):
        for tile in engine.tiles(f):
            np.minimum.at(row_min, np.arange(tile.r0, tile.r1), tile.d.min(axis=1))
            if keep_sample:
                for i in rows:
                    if tile.r0 <= i < tile.r1:
                        sampled[int(i)][tile.c0:tile.c1] = tile.d[i - tile.r0]
                    if tile.c0 <= i < tile.c1 and not tile.diagonal:
                        sampled[int(i)][tile.r0:tile.r1] = tile.d[:, i - tile.c0]

    sweep(keep_sample=True)  # warm-up (kernel build, caches) and the accuracy sample
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        sweep()
        times.append(time.perf_counter() - t)
    error = float("nan")
    if len(rows):
        assert ref is not None  # made where there are rows
        exact = np.stack([ref.row(int(i)) for i in rows])
        got = np.stack([sampled[int(i)] for i in rows])
        off = exact[exact > 0]
        q01 = float(np.quantile(off, 0.01)) if len(off) else 1.0
        error = float(np.nanmax(np.abs(got - exact)) / q01)
    return {"engine": engine.name, "device": _device_text(engine), "frames": n, "pairs": pairs, "k": k,
            "seconds": float(np.median(times)), "extrapolated": False,
            "error_q01": error, "peak_rss_mib": _peak_rss_mib()}


def _device_text(engine) -> str:
    """The table's device column: for OpenCL its id and platform release too (two PoCLs share a name)."""
    if engine.name != "opencl":
        return engine.device
    from .engine.opencl_devices import device_id, platform_release  # pyopencl: ~0.06 s to import, OpenCL only

    dev = engine.cl_device
    return f"{device_id(dev)} {engine.device} ({platform_release(dev.platform)})"


def opencl_devices_to_bench(choice: str = "all") -> list[str | None]:
    """The OpenCL devices to time: "all" = every device whose kernels build (the build tried here),
    "default" = the default choice, else the listed "P:D" ids (a device that cannot build fails its row)."""
    if choice == "default":
        return [None]
    if choice != "all":
        return [t.strip() for t in choice.split(",") if t.strip()]
    from .engine.opencl_devices import available  # pyopencl: ~0.06 s to import, OpenCL only

    if not available():
        return [None]  # no platform: one row that says so
    from .engine.opencl import building_devices  # pyopencl: ~0.06 s to import, OpenCL only

    ids: list[str | None] = [*building_devices()]
    return ids or [None]


def _child(args) -> dict:
    cmd = [sys.executable, "-m", "stmcl.bench", "--one", json.dumps(args)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return {"engine": args["engine"], "frames": args.get("frames"), "device": args.get("device") or "",
                "error": out.stderr.strip()[-500:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def _error(value) -> str:
    """The error column: not measured (no reference rows) is blank."""
    return "" if value is None or value != value else f"{value:.2g}"


def table(results: list[dict]) -> str:
    head = ("| corpus | frames | pairs | engine | seconds | pairs/s | useful GFLOP/s | × numpy | × reference "
            "| max err / q01 | peak RSS MiB | device |")
    lines = [head, "|" + "---|" * 12]
    for r in results:
        if "error" in r:
            lines.append(f"| {r.get('corpus')} | {r.get('frames')} | | {r['engine']} | failed: {r['error'][-120:]} "
                         f"| | | | | | | {r.get('device', '')} |")
            continue
        rate = r["pairs"] / r["seconds"]
        base = {x["engine"]: x for x in results if x.get("corpus") == r["corpus"] and "error" not in x}
        npy = base.get("numpy")
        ref = next((x for x in base.values() if x["engine"].startswith("reference")), None)
        vs_np = f"{npy['seconds'] / r['seconds']:.1f}" if npy else ""
        vs_ref = f"{ref['seconds'] / r['seconds']:.0f}" if ref else ""
        secs = f"{r['seconds']:.2f}" + (" (extrap.)" if r["extrapolated"] else "")
        lines.append(f"| {r['corpus']} | {r['frames']} | {r['pairs']:.3g} | {r['engine']} | {secs} | {rate:.3g} | "
                     f"{rate * r['k'] * FLOPS_PER_POINT / 1e9:.1f} | {vs_np} | {vs_ref} | {_error(r['error_q01'])} | "
                     f"{r['peak_rss_mib']:.0f} | {r.get('device', '')} |")
    return "\n".join(lines)


def shared_corpus_present() -> bool:
    return os.path.isdir(SHARED_CORPUS)


def run_benchmark(sizes=(4000, 8000, 16000), engines=("opencl", "numpy", "reference"), shared: bool = True,
                  repeat: int = 3, sample_rows: int = 8, progress=None, devices: str = "all") -> dict:
    """Every (corpus, engine) measurement, each in a child process: the shared corpus (when ``shared``
    and ../shared is there), then synthetic corpora of ``sizes`` frames; "opencl" once per device of
    ``devices`` (see :func:`opencl_devices_to_bench`). ``progress(text)`` before each."""
    configs: list[tuple[str, int | None, str]] = (
        [("shared", None, "bandai-namco")] if shared and shared_corpus_present() else [])
    configs += [("synthetic", int(n), f"synthetic {int(n)}") for n in sizes]
    runs = [(e, d) for e in engines for d in (opencl_devices_to_bench(devices) if e == "opencl" else [None])]
    results = []
    for kind, frames, label in configs:
        for engine, device in runs:
            if progress:
                progress(f"bench: {label} / {engine}{' ' + device if device else ''} …")
            r = _child({"kind": kind, "frames": frames, "engine": engine, "repeat": repeat,
                        "sample_rows": sample_rows, "device": device})
            r["corpus"] = label
            results.append(r)
    return {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "results": results}


def _measure_child(arg: str) -> int:
    """``python -m stmcl.bench --one JSON``: one measurement (what _child starts), its JSON on stdout."""
    args = json.loads(arg)
    print(json.dumps(measure_one(args["kind"], args.get("frames"), args["engine"], args["repeat"],
                                 args["sample_rows"], device=args.get("device"))))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--one":
        sys.exit("usage: python -m stmcl.bench --one JSON (one measurement; the harness is `stmcl bench`)")
    sys.exit(_measure_child(sys.argv[2]))
