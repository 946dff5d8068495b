"""The nightly update on a growing library: what `stmcl match --update` costs against a whole run (issue 24).

    python bench/update.py [--every 1] [--add-every 100] [--json FILE] [--keep DIR]

Unpacks every K-th clip of ../shared/corpus/bandai-namco-2 (tools/library.py) into a temporary folder outside the
repository, then, each step a separate `stmcl` process (wall time and peak RSS from wait4):

1. **base**: a whole run of the library without every ``--add-every``-th clip (`--threshold q0.01 --images none`);
2. **add**: those clips (1 % with the default) put back, `--update`;
3. **same**: `--update` again, nothing changed (must rewrite nothing: outputs' mtimes compared);
4. **change**: one clip's file changed (one rotation value), `--update`;
5. **fresh**: a whole run of the grown and changed corpus at the run's absolute threshold, for the wall time an
   update saves and the byte identity of matches.parquet.

Bounds (issue 24): add ≤ 5 % of the fresh run's wall, change ≤ 2 %, same ≤ 10 s. Latest numbers: README
("The nightly update") and bench/NOTES.md.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from library import SHARED, timed  # noqa: E402  (bench/library.py: one stmcl command, timed)


def unpack(dest: Path, every: int) -> list[Path]:
    subprocess.run([sys.executable, str(SHARED / "tools" / "library.py"), str(dest), "--every", str(every)],
                   check=True, capture_output=True)
    return sorted(dest.glob("*.bvh"))


def change_one_value(path: Path) -> None:
    """The first motion line's last number + 0.5: a changed clip whose file is still valid BVH."""
    lines = path.read_text().split("\n")
    at = next(i for i, line in enumerate(lines) if line.strip().startswith("Frame Time")) + 1
    words = lines[at].split()
    words[-1] = repr(float(words[-1]) + 0.5)
    lines[at] = " ".join(words)
    path.write_text("\n".join(lines))


def outputs_state(run: Path) -> dict:
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in run.iterdir() if not p.name.startswith(".")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--add-every", type=int, default=100, help="hold back every N-th clip of the sample, then add it")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    ap.add_argument("--fresh-from", type=Path, metavar="DIR",
                    help="skip step 5: compare with DIR/fresh, an earlier run's fresh step on this machine (its wall "
                         "time from DIR's --json report, given as --fresh-report)")
    ap.add_argument("--fresh-report", type=Path, metavar="FILE.json", help="the --json report that holds DIR's fresh row")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="stmcl-update-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        files = unpack(work / "unpacked", args.every)
        lib, held = work / "library", work / "held"
        for folder in (lib, held):
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
        for k, f in enumerate(files):
            shutil.copy2(f, (held if k % args.add_every == args.add_every // 2 else lib) / f.name)
        run, fresh = work / "run", work / "fresh"
        common = ["--images", "none", "--matches-format", "parquet", "--json"]
        rows = {}

        def step(name, *extra, target=run):
            wall, gib, done = timed("match", lib, "-o", target, *common, *extra)
            summary = json.loads(done.stdout)
            rows[name] = {"wall_s": round(wall, 2), "peak_gib": round(gib, 3), "update": summary.get("update"),
                          "matches": summary["counts"]["matches"], "frames": summary["counts"]["frames"],
                          "clips": summary["counts"]["clips"]}
            print(f"{name:7s} {wall:8.1f} s {gib:6.2f} GiB  {summary['counts']['clips']} clips, "
                  f"{summary['counts']['matches']:,} matches", file=sys.stderr, flush=True)
            return summary

        shutil.rmtree(run, ignore_errors=True)
        base = step("base", "--threshold", "q0.01")
        threshold = repr(base["threshold"])
        for f in sorted(held.iterdir()):
            shutil.move(str(f), lib / f.name)
        step("add", "--update", "--threshold", "q0.01")
        before = outputs_state(run)
        step("same", "--update", "--threshold", "q0.01")
        rows["same"]["rewrote"] = sorted(k for k, v in outputs_state(run).items() if before.get(k) != v)
        change_one_value(sorted(lib.iterdir())[len(files) // 2])
        step("change", "--update", "--threshold", "q0.01")
        if args.fresh_from:  # the same grown and changed corpus: the same fresh run
            fresh = args.fresh_from / "fresh"
            rows["fresh"] = dict(json.loads(args.fresh_report.read_text())["rows"]["fresh"], reused_from=str(fresh))
        else:
            shutil.rmtree(fresh, ignore_errors=True)
            step("fresh", "--threshold", threshold, target=fresh)
        same_bytes = filecmp.cmp(run / "matches.parquet", fresh / "matches.parquet", shallow=False)
        full = rows["fresh"]["wall_s"]
        report = {"every": args.every, "add_every": args.add_every, "threshold": base["threshold"],
                  "rows": rows, "matches_parquet_identical": same_bytes,
                  "shares": {k: round(rows[k]["wall_s"] / full, 4) for k in ("add", "same", "change")},
                  "bounds": {"add": 0.05, "change": 0.02, "same_s": 10.0}}
        print(json.dumps(report["shares"]), "identical:", same_bytes, file=sys.stderr)
        if args.json:
            args.json.write_text(json.dumps(report, indent=2) + "\n")
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
