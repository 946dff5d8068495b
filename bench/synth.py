"""Planning speed of `stmcl synth`: a 60-second path on the shared corpus's graph, one core.

    python bench/synth.py [RUN]

Without RUN: matches ../shared/corpus/bandai-namco (q0.01), builds its graph into a temporary run and,
when `stmcl snap` is not available, fakes the snap stage by cutting each edge's frames from the
corpus (``fake_snap``). Prints a table: mode, planned seconds, edges, planning time (cold: the first
call, which also builds the graph's sequence bank and the path's distance field; warm: best of 3 with
the bank kept on the graph), mean/max deviation of the synthesized root track from the path.

Measured on /tmp/run_synth (a real `stmcl snap` of the shared corpus, 13 hubs, 171 edges), one core:

    case                   planned s  edges  cold s  warm s  mean dev  max dev
    path straight               54.5     98   0.089   0.072       3.5     13.0
    path L-shape                54.4     98   0.143   0.084       4.1     30.1
    path s-curves               57.0    103   0.112   0.093       4.4     14.9
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
BANDAI = ROOT.parent / "shared" / "corpus" / "bandai-namco"
STMCL = Path(sys.executable).parent / "stmcl"


def fake_snap(run) -> None:
    """Stand-in for `stmcl snap RUN`: RUN/clips/<id>.bvh cut from the corpus (frames start..end), and a
    "snap" section in graph.json. The cuts are plain (C0 only up to the match distance)."""
    from stmcl.bvh import Motion, write_bvh
    from stmcl.corpus import load_corpus_from_manifest
    from stmcl.run import atomic_write_json, read_manifest

    run = Path(run)
    corpus = load_corpus_from_manifest(read_manifest(run))
    graph = json.loads((run / "graph.json").read_text())
    (run / "clips").mkdir(exist_ok=True)
    entries = []
    for e in graph["edges"]:
        clip = corpus.clips[e["clip"]].motion
        values = clip.values[e["start"]:e["end"] + 1]
        write_bvh(run / "clips" / f"{e['id']}.bvh", Motion(clip.skeleton, 1.0 / corpus.fps, values))
        entries.append({"id": e["id"], "file": f"clips/{e['id']}.bvh", "frames": len(values)})
    graph["snap"] = {"clips": "clips", "edges": entries, "fake": True}
    atomic_write_json(run / "graph.json", graph)


def snap_available() -> bool:
    from stmcl.cli import main

    return "snap" in main.commands


def make_run(folder: Path) -> Path:
    run = folder / "RUN"
    for args in (["match", str(BANDAI), "--threshold", "q0.01", "-o", str(run), "--images", "none"],
                 ["graph", str(run)]):
        subprocess.run([str(STMCL), "-q", *args], check=True, capture_output=True)
    if snap_available():
        subprocess.run([str(STMCL), "-q", "snap", str(run)], check=True, capture_output=True)
    else:
        fake_snap(run)
    return run


def paths(speed: float, seconds: float) -> dict:
    """Floor polylines that take about ``seconds`` at ``speed``."""
    L = speed * seconds
    t = np.linspace(0, 1, 200)
    wave = np.stack([0.15 * L / (2 * np.pi) * np.sin(2 * np.pi * 3 * t), L * t], -1)  # gentle S-curves
    return {"straight": np.array([[0.0, 0.0], [0.0, L]]),
            "L-shape": np.array([[0.0, 0.0], [0.0, L / 2], [L / 2, L / 2]]),
            "s-curves": wave}


def _cut_at_end(g, walk, fp):
    """Frames to keep: up to the last clip's frame nearest the path's end, as `stmcl synth --path` does."""
    from stmcl.synth import root_track, synthesize

    xz = root_track(g, synthesize(g, walk))[0]
    tail = np.arange(max(0, len(xz) - int(g.frames[walk.edges[-1]])), len(xz))
    return int(tail[int(np.argmin(np.hypot(*(xz[tail] - fp.points[-1]).T)))]) + 1


def main(argv):
    from stmcl.synth import FloorPath, plan_path, load_graph, plan_random_walk, plan_target, synthesize, \
        root_track

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(argv[0]) if argv else make_run(Path(tmp))
        t = time.perf_counter()
        g = load_graph(run)
        load = time.perf_counter() - t
        print(f"graph: {len(g.hubs)} hubs, {len(g.edge_ids)} edges; typical speed {g.typical_speed:.1f} units/s; "
              f"load {load:.2f} s")
        import scipy.ndimage  # noqa: F401  (an import, not planning)

        print(f"{'case':<22} {'planned s':>9} {'edges':>6} {'cold s':>7} {'warm s':>7} {'mean dev':>9} {'max dev':>8}")
        for name, pts in paths(g.typical_speed, 60.0).items():
            g.__dict__.pop("_banks", None)  # cold: the sequence bank is built inside the first call
            best, cold = math.inf, None
            for _ in range(4):
                fp = FloorPath(pts, 0.04 * g.height)
                t = time.perf_counter()
                walk, _info = plan_path(g, fp)
                dt = time.perf_counter() - t
                if cold is None:
                    cold = dt
                else:
                    best = min(best, dt)
            walk.frames = _cut_at_end(g, walk, fp)
            xz = root_track(g, synthesize(g, walk))[0]
            dev = fp.distance(xz)
            print(f"{'path ' + name:<22} {(len(xz) - 1) / g.fps:>9.1f} {len(walk.edges):>6} {cold:>7.3f} {best:>7.3f} "
                  f"{dev.mean():>9.1f} {dev.max():>8.1f}")
        t = time.perf_counter()
        walk = plan_random_walk(g, 60.0, seed=0)
        print(f"{'walk 60 s':<22} {60.0:>9.1f} {len(walk.edges):>6} {time.perf_counter() - t:>7.4f}")
        t = time.perf_counter()
        walk, info = plan_target(g, (300.0, 400.0))
        print(f"{'target 5 m':<22} {'':>9} {len(walk.edges):>6} {time.perf_counter() - t:>7.3f}  reached "
              f"{info['reached']}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main(sys.argv[1:])
