"""Tiles per second of ``stmcl match``: this process, and Dask LocalClusters of 1 and 2 workers.

``python bench/cluster.py [CORPUS] [--tile 256] [--workers 1,2] [--images none] [--repeat 1] [--copies 1]``

CORPUS defaults to ../shared/corpus/bandai-namco (else the mini corpus). Each row is one whole
``run_match`` into a fresh temporary run folder (tiles persisted to RUN/.tiles as in real runs);
"distances s" is the distance stage alone (cluster start-up is its own column; the threshold
sample, the match alignments and the images are not counted; "engines s" is the workers building
their OpenCL contexts and kernels); tiles/s = tiles / distances s;
Mpairs/s counts the upper triangle (N²/2). Every row's matches.csv must equal the first row's.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT = [HERE.parents[1] / "shared" / "corpus" / "bandai-namco", HERE.parents[1] / "shared" / "corpus" / "mini"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("corpus", nargs="?", default=None)
    ap.add_argument("--tile", type=int, default=256)
    ap.add_argument("--workers", default="1,2", help="comma-separated LocalCluster sizes")
    ap.add_argument("--images", default="none", choices=["none", "overview", "all"])
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--repeat", type=int, default=1, help="runs per row; the best is shown")
    ap.add_argument("--copies", type=int, default=1, help="use K copies of every clip (a K× longer corpus)")
    args = ap.parse_args(argv)

    from stmcl.clouds import make_spec
    from stmcl.corpus import load_corpus
    from stmcl.engine import get_engine
    from stmcl.stages.match import MatchOptions, run_match

    corpus_dir = args.corpus or next((str(p) for p in DEFAULT if p.is_dir()), None)
    if corpus_dir is None:
        print("no corpus: give a BVH folder", file=sys.stderr)
        return 2
    paths = [corpus_dir]
    if args.copies > 1:
        src = sorted(Path(corpus_dir).glob("*.bvh")) if Path(corpus_dir).is_dir() else [Path(corpus_dir)]
        with tempfile.TemporaryDirectory(prefix="stmcl-bench-copies-") as links:
            for k in range(args.copies):
                for f in src:
                    Path(links, f"c{k}_{f.name}").symlink_to(f.resolve())
            corpus = load_corpus(links, fps=30)
    else:
        corpus = load_corpus(paths[0], fps=30)
    spec = make_spec(corpus.cloud_joint_names, 30)
    engine = get_engine(args.engine, tile=args.tile)
    rows, reference = [], None
    modes = [None] + [int(w) for w in args.workers.split(",") if w.strip()]
    with tempfile.TemporaryDirectory(prefix="stmcl-bench-cluster-") as tmp:
        for workers in modes:
            best = None
            for k in range(args.repeat):
                run = os.path.join(tmp, f"run-{workers}-{k}")
                t = time.perf_counter()
                m = run_match(corpus, spec, engine, run, MatchOptions("q0.01", images=args.images, workers=workers))
                total = time.perf_counter() - t
                text = Path(run, "matches.csv").read_bytes()
                reference = reference or text
                assert text == reference, f"workers={workers}: matches.csv differs from the single-process run"
                if best is None or m["timings"]["distances"] < best[0]["timings"]["distances"]:
                    best = (m, total)
            m, total = best
            rows.append((workers, m, total))
    n = corpus.frames
    print(f"corpus {corpus_dir} ×{args.copies}: {n} frames, {len(corpus.clips)} clips; tile {args.tile}; engine {engine.name} "
          f"({engine.device}); images {args.images}; {os.cpu_count()} CPUs; best of {args.repeat}")
    print(f"{'where':<22}{'tiles':>7}{'distances s':>13}{'tiles/s':>10}{'Mpairs/s':>10}{'cluster start s':>17}"
          f"{'engines s':>11}{'whole run s':>13}")
    for workers, m, total in rows:
        where = "this process" if workers is None else f"{workers} worker" + ("s" if workers > 1 else "")
        d = m["timings"]["distances"]
        tiles = m["tiles"]["computed"]
        print(f"{where:<22}{tiles:>7}{d:>13.3f}{tiles / d:>10.1f}{n * n / 2 / d / 1e6:>10.1f}"
              f"{m['timings'].get('cluster_start', 0.0):>17.2f}{m['timings'].get('cluster_engines', 0.0):>11.2f}"
              f"{total:>13.2f}")
    print("matches.csv identical in every row")
    return 0


if __name__ == "__main__":
    sys.exit(main())
