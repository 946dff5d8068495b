"""Planning speed and path deviation of `stmcl synth`, one core.

    python bench/synth.py [RUN]                                   # 60-second paths, a walk, a target
    python bench/synth.py --shapes RUN [RUN …] [--clips GLOBS]    # the circle, zigzag, spiral, eight, U-turn

Without RUN: matches ../shared/corpus/bandai-namco (q0.01), builds and snaps its graph in a temporary
run. Prints a table: mode, planned seconds, edges, planning time (cold: the first call; warm: best of 3),
mean/max deviation of the synthesized root track from the path. Latest numbers: README (synth section)
and bench/NOTES.md ("Path following as a search").
"""

from __future__ import annotations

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




def make_run(folder: Path) -> Path:
    run = folder / "RUN"
    for args in (["match", str(BANDAI), "--threshold", "q0.01", "-o", str(run), "--images", "none"],
                 ["graph", str(run)]):
        subprocess.run([str(STMCL), "-q", *args], check=True, capture_output=True)
    subprocess.run([str(STMCL), "-q", "snap", str(run)], check=True, capture_output=True)
    return run


def paths(speed: float, seconds: float) -> dict:
    """Floor polylines that take about ``seconds`` at ``speed``."""
    L = speed * seconds
    t = np.linspace(0, 1, 200)
    wave = np.stack([0.15 * L / (2 * np.pi) * np.sin(2 * np.pi * 3 * t), L * t], -1)  # gentle S-curves
    return {"straight": np.array([[0.0, 0.0], [0.0, L]]),
            "L-shape": np.array([[0.0, 0.0], [0.0, L / 2], [L / 2, L / 2]]),
            "s-curves": wave}



def shape_table(run, clips=None) -> None:
    """Every shape through `synth()` as the CLI runs it: reached, distance left, deviations in % of the body
    height (issue 13's bounds: mean ≤ 6 %, max ≤ 25 %), planning seconds per 10 s of motion."""
    from stmcl.stages.synth import SynthOptions, load_graph, shape_paths, synth

    g = load_graph(run, clips)
    print(f"\n{run}{' --clips ' + clips if clips else ''}: {len(g.hubs)} hubs, {len(g.edges)} edges, body "
          f"height {g.height:.1f}")
    print(f"{'path':<14} {'length':>7} {'reached':>8} {'left':>6} {'mean %':>7} {'max %':>6} {'path max %':>10} "
          f"{'motion s':>8} {'plan s/10 s':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, pts in shape_paths(g.height).items():
            csv = Path(tmp) / "p.csv"
            csv.write_text("x,z\n" + "".join(f"{x:.3f},{z:.3f}\n" for x, z in pts))
            s = synth(run, SynthOptions("path", path_file=csv, clips=clips))
            m = s["metrics"]
            print(f"{name:<14} {m['path_length']:>7.0f} {str(m['reached_end']):>8} {m['distance_left']:>6.0f} "
                  f"{100 * m['mean_deviation'] / g.height:>7.1f} {100 * m['max_deviation'] / g.height:>6.1f} "
                  f"{100 * m['path_max_deviation'] / g.height:>10.1f} {s['duration']:>8.1f} "
                  f"{10 * s['timings']['planning'] / max(s['duration'], 1e-9):>11.3f}")


def main(argv):
    from stmcl.stages.synth import FloorPath, frames_to_path_end, plan_path, load_graph, plan_random_walk, \
        plan_target, root_track, synthesize

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(argv[0]) if argv else make_run(Path(tmp))
        t = time.perf_counter()
        g = load_graph(run)
        load = time.perf_counter() - t
        print(f"graph: {len(g.hubs)} hubs, {len(g.edges)} edges; typical speed {g.typical_speed:.1f} units/s; "
              f"load {load:.2f} s")
        import scipy.spatial  # noqa: F401  (an import, not planning: path_progress uses its KD-tree)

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
            xz = root_track(g, synthesize(g, walk))[0]
            xz = xz[:frames_to_path_end(g, walk, xz, fp.points[-1])]  # as `stmcl synth --path` ends it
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
    args = sys.argv[1:]
    if args and args[0] == "--shapes":  # python bench/synth.py --shapes RUN [RUN …] [--clips GLOBS]
        runs, clips = args[1:], None
        if "--clips" in runs:
            k = runs.index("--clips")
            runs, clips = runs[:k] + runs[k + 2:], runs[k + 1]
        for run in runs:
            shape_table(run, clips)
    else:
        main(args)
