"""Every stage on a motion library: wall time and peak RSS per stage, and what the graph keeps (issue 22).

    python bench/library.py [--every 10,3,1] [--shared] [--json FILE]

Rows: ``--every K`` unpacks every K-th clip of ../shared/corpus/bandai-namco-2 (tools/library.py) into a
temporary folder outside the repository; ``--shared`` adds the dev corpus (bandai-namco + bandai-namco-varied).
Each stage runs as the CLI runs it, in its own process (its peak RSS is that process's, from wait4):

    match --threshold q0.01 --images none --matches-format parquet · graph · snap · synth --path (a 3 m circle and
    a 90° zigzag, issue 13's shapes) · view

Columns: frames; match wall s, peak GiB, end-to-end pairs/s (N² / wall) and the distances step's pairs/s (the
engine's own, from the manifest's timings); graph, snap and view wall s and GiB (and their share of the match's
wall); the share of the locomotion clips' frames (names with walk, run or turn) and of the other clips' frames that
the snapped graph keeps; snap's checks; each path: reached, mean/max deviation in % of the body height
(bounds: mean ≤ 6 %, max ≤ 25 %); view.html MB. Latest numbers: README ("A whole library") and bench/NOTES.md.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
STMCL = Path(sys.executable).parent / "stmcl"
LOCOMOTION = re.compile(r"walk|run|turn", re.I)


def timed(*args) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall seconds, peak RSS GiB of its process, the finished process) of one stmcl command."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen([str(STMCL), *map(str, args)], stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(p.pid, 0)  # this child's own rusage: ru_maxrss in KiB
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        done = subprocess.CompletedProcess(p.args, p.returncode, out.read(), err.read())
    if done.returncode not in (0, 3):
        raise SystemExit(f"stmcl {' '.join(map(str, args))} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return wall, usage.ru_maxrss / 2**20, done


def kept_shares(run: Path) -> tuple[float, float]:
    """Shares of the locomotion clips' frames and of the other clips' frames on the snapped graph's edges."""
    manifest = json.loads((run / "manifest.json").read_text())
    graph = json.loads((run / "graph.json").read_text())
    names = [c["name"] for c in manifest["clips"]]
    total, kept = [0, 0], [0, 0]
    for c in manifest["clips"]:
        total[0 if LOCOMOTION.search(c["name"]) else 1] += c["frames"]
    for e in graph["edges"]:
        kept[0 if LOCOMOTION.search(names[e["clip"]]) else 1] += e["end"] - e["start"]
    return tuple(k / t if t else float("nan") for k, t in zip(kept, total))


def path_rows(run: Path, tmp: Path) -> dict:
    from stmcl.stages.synth import load_graph, shape_paths

    height = load_graph(run).height
    out = {}
    for name, pts in shape_paths(height).items():
        if name not in ("circle 3 m", "zigzag 90°"):
            continue
        csv = tmp / "path.csv"
        csv.write_text("x,z\n" + "".join(f"{x:.3f},{z:.3f}\n" for x, z in pts))
        wall, rss, p = timed("-q", "synth", run, "--path", csv, "-o", tmp / "path.bvh", "--json")
        m = json.loads(p.stdout)["metrics"]
        out[name] = {"reached": m["reached_end"], "mean_pct": 100 * m["mean_deviation"] / height,
                     "max_pct": 100 * m["max_deviation"] / height, "seconds": wall, "gib": rss}
    return out


def one_row(label: str, corpus: list[Path], tmp: Path) -> dict:
    run = tmp / "RUN"
    row = {"corpus": label}
    wall, rss, p = timed("-q", "match", *corpus, "-o", run, "--threshold", "q0.01", "--images", "none",
                         "--matches-format", "parquet", "--json")
    s = json.loads(p.stdout)
    pairs = s["counts"]["frames"] ** 2
    row.update(frames=s["counts"]["frames"], clips=s["counts"]["clips"], matches=s["counts"]["matches"],
               match_s=wall, match_gib=rss, pairs_per_s=pairs / wall,
               engine_pairs_per_s=pairs / max(s["timings"]["distances"], 1e-9))
    print(f"  {label}: match {wall:.1f} s, {rss:.2f} GiB, {s['counts']['matches']} matches", file=sys.stderr,
          flush=True)
    for stage in ("graph", "snap", "view"):
        args = ("-q", stage, run, "--json") if stage != "view" else ("-q", stage, run)
        wall, rss, p = timed(*args)
        print(f"  {label}: {stage} {wall:.1f} s, {rss:.2f} GiB", file=sys.stderr, flush=True)
        row[f"{stage}_s"], row[f"{stage}_gib"] = wall, rss
        if stage == "snap":
            row["snap_ok"] = json.loads(p.stdout)["checks"]["ok"]
            row["snap_warnings"] = [line for line in p.stderr.splitlines() if "warning" in line.lower()]
    row["locomotion_kept"], row["gestures_kept"] = kept_shares(run)
    row["view_mb"] = (run / "view.html").stat().st_size / 1e6
    row["paths"] = path_rows(run, tmp)
    return row


def print_table(rows: list[dict]) -> None:
    print(f"{'corpus':<22} {'frames':>7} {'match s':>8} {'GiB':>5} {'Mpairs/s':>8} {'engine':>7} {'graph s':>8} "
          f"{'GiB':>5} {'snap s':>7} {'GiB':>5} {'view s':>7} {'MB':>5} {'loco %':>6} {'gest %':>6} {'snap':>5} "
          f"{'circle':>14} {'zigzag':>14}")
    for r in rows:
        paths = [r["paths"].get(k) for k in ("circle 3 m", "zigzag 90°")]
        shown = [f"{'yes' if p['reached'] else 'NO'} {p['mean_pct']:.1f}/{p['max_pct']:.0f}" if p else "-"
                 for p in paths]
        print(f"{r['corpus']:<22} {r['frames']:>7} {r['match_s']:>8.1f} {r['match_gib']:>5.2f} "
              f"{r['pairs_per_s'] / 1e6:>8.1f} {r['engine_pairs_per_s'] / 1e6:>7.1f} {r['graph_s']:>8.1f} "
              f"{r['graph_gib']:>5.2f} {r['snap_s']:>7.1f} {r['snap_gib']:>5.2f} {r['view_s']:>7.1f} "
              f"{r['view_mb']:>5.1f} {100 * r['locomotion_kept']:>6.1f} {100 * r['gestures_kept']:>6.1f} "
              f"{'ok' if r['snap_ok'] else 'FAIL':>5} {shown[0]:>14} {shown[1]:>14}")


def main(argv: list[str]) -> None:
    every, shared, out = [10], False, None
    args = list(argv)
    while args:
        a = args.pop(0)
        if a == "--every":
            every = [int(k) for k in args.pop(0).split(",")]
        elif a == "--shared":
            shared = True
        elif a == "--json":
            out = Path(args.pop(0))
        else:
            raise SystemExit(__doc__)
    if not (SHARED / "corpus").is_dir():
        raise SystemExit(f"{SHARED / 'corpus'} is absent: this bench needs the shared corpora")
    rows = []
    with tempfile.TemporaryDirectory(prefix="stmcl-library-") as tmp:
        tmp = Path(tmp)
        dev = [SHARED / "corpus" / "bandai-namco", SHARED / "corpus" / "bandai-namco-varied"]
        jobs = [("bandai-namco + varied", dev)] if shared else []
        for k in every:
            lib = tmp / f"every-{k}"
            subprocess.run([sys.executable, str(SHARED / "tools" / "library.py"), str(lib), "--every", str(k)],
                           check=True, capture_output=True)
            jobs.append((f"bandai-namco-2 1/{k}", [lib]))
        for label, corpus in jobs:
            work = tmp / re.sub(r"\W+", "-", label)
            work.mkdir()
            rows.append(one_row(label, corpus, work))
            print_table(rows[-1:]) if len(rows) == 1 else print_table(rows)
            sys.stdout.flush()
    if out:
        out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
