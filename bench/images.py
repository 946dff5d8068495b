"""EXR compressions and OpenEXR thread counts on real distance blocks: ``python bench/images.py``.

``python bench/images.py [CORPUS] [--repeat 3] [--threads 0,1,2] [--compressions NO,RLE,...] [--dir TMP]``

CORPUS defaults to ../shared/corpus/bandai-namco (else the mini corpus). D is built once with the
numpy engine (``engine.matrix``) and cut into the clip-pair blocks ``stmcl match --images all``
writes (clip_a ≤ clip_b). Every row writes all blocks with ``stmcl.images.write_exr`` (header
attributes, temporary name + os.replace, as in a run) and reads them back with ``read_exr``:
"write s" and "read s" are the best of ``--repeat`` (the machine may be shared), "MB" the total
file size, "ratio" MB / raw float32 bytes, "same" that every read-back block has the input's bits.
"threads" is ``OpenEXR.set_global_thread_count(n)`` (0: everything in the calling thread).
``ZIP@1`` / ``ZIP@9`` pass a ``zipCompressionLevel`` header attribute; the last lines say whether
the binding honours it (different bytes than plain ZIP) or stores it as a plain attribute.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT = [HERE.parents[1] / "shared" / "corpus" / "bandai-namco", HERE.parents[1] / "shared" / "corpus" / "mini"]
COMPRESSIONS = "NO,RLE,ZIPS,ZIP,ZIP@1,ZIP@9,PIZ,ZSTD,HTJ2K32,HTJ2K256"
# what can read the file: ZSTD is new in OpenEXR 3.5, HTJ2K in 3.4; the others in every OpenEXR
NEEDS = {"ZSTD": "≥3.5", "HTJ2K32": "≥3.4", "HTJ2K256": "≥3.4"}


def clip_blocks(d: np.ndarray, starts) -> list[tuple[int, int, np.ndarray]]:
    """The clip-pair blocks (a ≤ b) of a whole D, C-contiguous, as BlockImages gets them."""
    s = np.asarray(starts)
    return [(a, b, np.ascontiguousarray(d[s[a]:s[a + 1], s[b]:s[b + 1]]))
            for a in range(len(s) - 1) for b in range(a, len(s) - 1)]


def parse_compression(name: str):
    """'ZIP@1' → (OpenEXR.ZIP_COMPRESSION, {'zipCompressionLevel': 1})."""
    import OpenEXR

    base, _, level = name.partition("@")
    extra = {"zipCompressionLevel": int(level)} if level else {}
    return getattr(OpenEXR, base + "_COMPRESSION"), extra


def run_row(blocks, folder, compression, extra, repeat: int) -> dict:
    from stmcl.images import read_exr, write_exr

    attrs = {"stmcl_version": "bench", "units": "squared length units of the corpus", **extra}
    best_w = best_r = float("inf")
    same, size = True, 0
    for _ in range(repeat):
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        paths = [os.path.join(folder, f"{a:04d}_{b:04d}.exr") for a, b, _ in blocks]
        t = time.perf_counter()
        for path, (_, _, d) in zip(paths, blocks):
            write_exr(path, d, attrs, compression=compression)
        best_w = min(best_w, time.perf_counter() - t)
        size = sum(os.path.getsize(p) for p in paths)
        t = time.perf_counter()
        back = [read_exr(p)[0] for p in paths]
        best_r = min(best_r, time.perf_counter() - t)
        same = same and all(x.dtype == np.float32 and x.shape == d.shape and
                            np.array_equal(x.view(np.uint32), d.view(np.uint32)) for x, (_, _, d) in zip(back, blocks))
    return {"write": best_w, "read": best_r, "bytes": size, "same": same}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("corpus", nargs="?", default=None)
    ap.add_argument("--repeat", type=int, default=3, help="runs per row; the best is shown")
    ap.add_argument("--threads", default="0,1,2", help="OpenEXR global thread counts to try")
    ap.add_argument("--compressions", default=COMPRESSIONS)
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary folder)")
    args = ap.parse_args(argv)

    from stmcl.clouds import make_features, make_spec
    from stmcl.corpus import load_corpus
    from stmcl.engine import get_engine
    from stmcl.images import _openexr

    OpenEXR = _openexr()  # configured now, so write_exr's first call changes no thread count below
    corpus_dir = args.corpus or next((str(p) for p in DEFAULT if p.is_dir()), None)
    if corpus_dir is None:
        print("no corpus: give a BVH folder", file=sys.stderr)
        return 2
    corpus = load_corpus(corpus_dir, fps=30)
    spec = make_spec(corpus.cloud_joint_names, corpus.fps)
    features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
    t = time.perf_counter()
    d = get_engine("numpy").matrix(features)
    t_matrix = time.perf_counter() - t
    blocks = clip_blocks(d, corpus.clip_starts)
    raw = sum(x.nbytes for _, _, x in blocks)
    print(f"{corpus_dir}: {corpus.frames} frames, {len(corpus.clips)} clips → {len(blocks)} blocks, "
          f"{raw / 1e6:.1f} MB raw float32; numpy D in {t_matrix:.2f} s; OpenEXR {OpenEXR.__version__}, "
          f"{os.cpu_count()} CPUs; best of {args.repeat}")

    threads = [int(x) for x in args.threads.split(",") if x.strip()]
    names = [x.strip() for x in args.compressions.split(",") if x.strip()]
    rows = []
    old = OpenEXR.global_thread_count()
    with tempfile.TemporaryDirectory(prefix="stmcl-bench-images-", dir=args.dir) as tmp:
        try:
            for name in names:
                try:
                    compression, extra = parse_compression(name)
                except AttributeError:
                    print(f"{name}: not in this OpenEXR binding", file=sys.stderr)
                    continue
                for n in threads:
                    OpenEXR.set_global_thread_count(n)
                    try:
                        r = run_row(blocks, os.path.join(tmp, "blocks"), compression, extra, args.repeat)
                    except Exception as exc:  # noqa: BLE001 - a compression this build cannot write
                        print(f"{name} threads={n}: {type(exc).__name__}: {exc}", file=sys.stderr)
                        break
                    rows.append(dict(r, name=name, threads=n))
        finally:
            OpenEXR.set_global_thread_count(old)

    print(f"\n| compression | threads | write s | read s | MB | ratio | same bits | readers |")
    print("|---|---:|---:|---:|---:|---:|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['threads']} | {r['write']:.2f} | {r['read']:.2f} | {r['bytes'] / 1e6:.1f} | "
              f"{r['bytes'] / raw:.3f} | {'yes' if r['same'] else 'NO'} | "
              f"{NEEDS.get(r['name'].partition('@')[0], 'all')} |")
    sizes = {r["name"]: r["bytes"] for r in rows}
    if "ZIP" in sizes:
        for name in [k for k in sizes if k.startswith("ZIP@")]:
            overhead = len(blocks) * (len("zipCompressionLevel") + 1 + len("int") + 1 + 4 + 4)
            verdict = ("ignored (same pixel bytes; only the attribute is added)"
                       if sizes[name] - sizes["ZIP"] == overhead else
                       f"honoured ({sizes[name] - sizes['ZIP']:+d} bytes vs ZIP)")
            print(f"{name}: zipCompressionLevel {verdict}")
    return 0 if all(r["same"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
