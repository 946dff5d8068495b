"""End-to-end benchmark: ``stmcl match`` as a user runs it, beside the engine alone and numpy baselines.

``python bench/match.py [--corpora shared,x8,120fps] [--repeat N] [--json-out FILE.json]``

Rows per corpus, each measured in its own fresh child process (peak RSS is that process's own
maximum resident set, from ``os.wait4``):

* ``plain numpy GEMM``: the same distance with nothing but numpy, written here
  (:func:`gemm_sweep`): every window cloud built once from the global joint positions
  (weighted horizontal centroid and mean height removed per window, scaled by √w, float32),
  then, per 4096² tile of the upper triangle, D = |A_i|² + |A_j|² − 2√(a² + b²) + |Y_i|² +
  |Y_j|² − 2c + (ȳ_i − ȳ_j)² from three GEMMs (a = A_i·A_j, b = A_i·B_j with B = [z̃, −x̃],
  c = Y_i·Y_j). This is the math of the numpy engine (stmcl/engine/numpy_engine.py), but
  self-contained, so the yardstick stays put while the engines are rewritten; the cloud
  building is inside the timed sweep (the numpy engine builds its clouds per tile too). Its
  warm-up is one 512-frame sweep, not a whole one (nothing to compile; it would only double
  the time of the slowest row).
* ``numpy engine`` and ``ENGINE engine`` (``--engine``, default opencl): the engine's tile
  stream over the upper triangle, timed by :func:`stmcl.bench.measure_one` (imported, not
  copied: one warm-up sweep, then the median of ``--repeat`` sweeps; the consumer keeps
  per-row minima). Only the sweep is timed, not loading the corpus or building features.
* ``stmcl match --images none`` and ``--images all``: a fresh ``stmcl -q match CORPUS -t
  q0.01 -o RUN --engine ENGINE --images … --json --force`` per run (the console script
  installed next to this Python), wall time of the whole process (start-up, imports, loading
  the BVH files, every stage, writing RUN), median of ``--repeat`` runs. The stage timings
  (load, features, threshold, distances, matches, images) come from RUN/manifest.json ("rest":
  the wall time outside them: interpreter start-up, imports, engine set-up, writing RUN); RUN is
  deleted after each run. ``--images all`` writes N² × 4 bytes of EXR (before ZIP) and keeps
  as much in RUN/.tiles while running, so it is skipped on corpora above
  ``--all-max-frames`` (default 20,000 frames, where ``--images auto`` stops writing them;
  ``--all-max-frames 0`` runs it everywhere).

The engine rows run first, so a PoCL kernel cache is warm when ``stmcl match`` runs (as it
is for a user's second run).

Corpora (``--corpora``, comma-separated; ``--sizes`` is the same option):

* ``shared``: ../shared/corpus/bandai-namco (34 clips, 5,970 frames at 30 fps).
* ``xK`` (default ``x8``): K copies of it, a temporary folder of K subfolders of symlinks to
  its BVH files (renamed ``cK_…``, since clip names must be unique): K × 5,970 frames. Every
  frame has K − 1 exact twins (D = 0), so the match stage finds ~K² times the shared
  corpus's matches (5.4 M at K = 8): a worst case for the matches stage and matches.csv.
* ``120fps`` (= ``13000@120``) or ``N@FPS``: a synthetic corpus of N frames written at FPS by
  stmcl.synthetic.synthetic_motions(N, seed=0, fps=FPS) and loaded with ``--fps FPS`` (so
  h = round(FPS/6): a 41-frame window at 120 fps). The shared files are natively 30 fps
  (../shared/corpus/README.md), so a real 120 fps corpus cannot be made from them.

Columns: pairs = N(N+1)/2 (the upper triangle with the diagonal, as in ``stmcl bench``);
pairs/s = pairs / seconds; "time ÷ engine" = seconds / the engine row's seconds (how many
times the engine alone the row takes: 1 for the engine, the end-to-end overhead for match);
"× GEMM" = the plain numpy GEMM's seconds / seconds (speed-up over it, like ``× numpy`` in
``stmcl bench``). Temporary corpora and runs live in one tempfile.mkdtemp() folder, deleted
at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from . import bench
from .bench import SHARED_CORPUS as SHARED, json_safe, machine
from .bvh import write_bvh
from .clouds import make_features, make_spec
from .corpus import load_corpus
from .run import atomic_write_json
from .synthetic import synthetic_motions

GEMM_TILE = 4096
STAGES = ("load", "features", "threshold", "distances", "matches", "images")


# --- corpora --------------------------------------------------------------------------------

def parse_corpora(text: str) -> list[dict]:
    out = []
    for tok in [t.strip() for t in text.split(",") if t.strip()]:
        if tok == "shared":
            out.append({"token": tok, "kind": "shared", "fps": 30})
        elif tok[:1] == "x" and tok[1:].isdigit() and int(tok[1:]) >= 1:
            out.append({"token": tok, "kind": "copies", "copies": int(tok[1:]), "fps": 30})
        elif tok == "120fps" or "@" in tok:
            frames, fps = (13000, 120) if tok == "120fps" else tok.split("@", 1)
            try:
                frames, fps = int(frames), int(fps)
            except ValueError:
                raise SystemExit(f"bench match: bad corpus {tok!r}: write N@FPS, e.g. 13000@120") from None
            out.append({"token": tok, "kind": "synthetic", "frames": frames, "fps": fps})
        else:
            raise SystemExit(f"bench match: unknown corpus {tok!r} (shared, xK, 120fps or N@FPS)")
    return out


def make_corpus(c: dict, tmp: str) -> dict:
    """Fill in ``paths`` and ``label`` (writing temporary files under tmp)."""
    if c["kind"] in ("shared", "copies") and not os.path.isdir(SHARED):
        raise FileNotFoundError(f"{SHARED} is not there")
    if c["kind"] == "shared":
        return dict(c, paths=[SHARED], label="bandai-namco")
    if c["kind"] == "copies":
        folder = os.path.join(tmp, f"corpus-{c['token']}")
        files = sorted(n for n in os.listdir(SHARED) if n.lower().endswith(".bvh"))
        for k in range(c["copies"]):
            sub = os.path.join(folder, f"copy{k}")
            os.makedirs(sub)
            for n in files:
                os.symlink(os.path.join(SHARED, n), os.path.join(sub, f"c{k}_{n}"))
        return dict(c, paths=[folder], label=f"bandai-namco ×{c['copies']}")
    folder = os.path.join(tmp, f"corpus-{c['frames']}at{c['fps']}")
    os.makedirs(folder)
    for name, motion in synthetic_motions(c["frames"], seed=0, fps=c["fps"]):
        write_bvh(os.path.join(folder, name + ".bvh"), motion)
    return dict(c, paths=[folder], label=f"synthetic {c['frames']} @ {c['fps']} fps")


def load(paths, fps):
    """(corpus, spec, features) exactly as ``stmcl match`` builds them with default options."""
    corpus = load_corpus(list(paths), fps=str(fps))
    spec = make_spec(corpus.cloud_joint_names, corpus.fps)
    return corpus, spec, make_features(corpus.cloud_positions(), corpus.frame_counts, spec)


# --- the plain numpy GEMM baseline ----------------------------------------------------------

def window_index(clip_lengths, h: int) -> np.ndarray:
    """[N, 2h+1] corpus frame of each window point, clamped at the ends of each frame's clip."""
    parts, start = [], 0
    t = np.arange(-h, h + 1)
    for n in clip_lengths:
        i = np.arange(n)[:, None] + t[None, :]
        parts.append(start + np.clip(i, 0, n - 1))
        start += n
    return np.concatenate(parts)


def gemm_clouds(positions, clip_lengths, weights, block: int = 2048):
    """A = √w·[x̃, z̃], B = √w·[z̃, −x̃], Y = √w·ỹ (float32), ȳ and |A|² + |Y|² of every window."""
    positions = np.asarray(positions, dtype=np.float64)
    h = (weights.shape[0] - 1) // 2
    idx = window_index(clip_lengths, h)
    n, k = len(idx), weights.size
    sw = np.sqrt(weights).reshape(-1)
    A = np.empty((n, 2 * k), np.float32)
    B = np.empty((n, 2 * k), np.float32)
    Y = np.empty((n, k), np.float32)
    ybar = np.empty(n, np.float64)
    for r0 in range(0, n, block):
        p = positions[idx[r0:r0 + block]]  # [b, T, J, 3]
        m = np.einsum("btjc,tj->bc", p, weights)  # weighted window means
        c = (p - m[:, None, None, :]).reshape(len(p), k, 3) * sw[None, :, None]
        A[r0:r0 + block, :k], A[r0:r0 + block, k:] = c[..., 0], c[..., 2]
        B[r0:r0 + block, :k], B[r0:r0 + block, k:] = c[..., 2], -c[..., 0]
        Y[r0:r0 + block] = c[..., 1]
        ybar[r0:r0 + block] = m[:, 1]
    s = np.einsum("ij,ij->i", A, A) + np.einsum("ij,ij->i", Y, Y)
    return A, B, Y, ybar.astype(np.float32), s


def gemm_tiles(A, B, Y, ybar, s, tile: int = GEMM_TILE):
    """(r0, c0, D) over the upper triangle, tile by tile."""
    n = len(A)
    for r0 in range(0, n, tile):
        r1 = min(r0 + tile, n)
        for c0 in range(r0, n, tile):
            c1 = min(c0 + tile, n)
            d = np.hypot(A[r0:r1] @ B[c0:c1].T, A[r0:r1] @ A[c0:c1].T)
            d *= -2
            d -= 2 * (Y[r0:r1] @ Y[c0:c1].T)
            d += s[r0:r1, None]
            d += s[None, c0:c1]
            d += np.square(ybar[r0:r1, None] - ybar[None, c0:c1])
            np.maximum(d, 0, out=d)
            yield r0, c0, d


def gemm_sweep(positions, clip_lengths, weights, row_min, tile: int = GEMM_TILE):
    """One timed sweep: clouds, then every tile, keeping per-row minima (measure_one's consumer)."""
    A, B, Y, ybar, s = gemm_clouds(positions, clip_lengths, weights)
    for r0, _, d in gemm_tiles(A, B, Y, ybar, s, tile):
        np.minimum.at(row_min, np.arange(r0, r0 + len(d)), d.min(axis=1))


# --- child measurements ---------------------------------------------------------------------

def measure_child(args: dict) -> dict:
    """Run in a child process: the engine alone (via stmcl.bench.measure_one) or the GEMM baseline."""
    corpus, spec, features = load(args["paths"], args["fps"])
    if args["what"] == "gemm":
        positions, lengths, weights = corpus.cloud_positions(), corpus.frame_counts, spec.weights
        n = features.count
        del features
        row_min = np.full(n, np.inf, np.float32)
        warm = min(n, 512)  # a short warm-up (BLAS threads, allocator); a full one would only double the time
        gemm_sweep(positions[:warm], [warm], weights, row_min[:warm])
        times = []
        for _ in range(args["repeat"]):
            t = time.perf_counter()
            gemm_sweep(positions, lengths, weights, row_min)
            times.append(time.perf_counter() - t)
        return {"what": "plain numpy GEMM", "device": f"numpy {np.__version__} (float32)", "frames": n,
                "seconds": float(np.median(times)), "window_half": spec.window_half}
    r = bench.measure_one("given", None, args["what"], args["repeat"], 0, loaded=(corpus, spec, features))
    return {"what": f"{r['engine']} engine", "device": r["device"], "frames": r["frames"],
            "seconds": r["seconds"], "window_half": spec.window_half}


def spawn(cmd, env=None) -> dict:
    """Run cmd; wall seconds, exit code, peak RSS (MiB) of that process alone, stdout and stderr."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env)
        try:
            _, status, usage = os.wait4(p.pid, 0)
        except BaseException:
            p.kill()
            p.wait()
            raise
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return {"rc": p.returncode, "wall": wall, "rss_mib": usage.ru_maxrss / 1024.0,
                "stdout": out.read(), "stderr": err.read()}


def run_measurement(c: dict, what: str, repeat: int) -> dict:
    args = {"paths": c["paths"], "fps": c["fps"], "what": what, "repeat": repeat}
    res = spawn([sys.executable, "-m", "stmcl.bench_match", "--one", json.dumps(args)])
    row = {"corpus": c["label"], "kind": "engine" if what != "gemm" else "gemm", "engine": what,
           "peak_rss_mib": res["rss_mib"]}
    if res["rc"] != 0:
        return dict(row, what=what, error=res["stderr"].strip()[-400:] or f"exit code {res['rc']}")
    return dict(row, **json.loads(res["stdout"].strip().splitlines()[-1]))


def stmcl_command() -> list[str]:
    script = os.path.join(os.path.dirname(sys.executable), "stmcl")
    if os.path.isfile(script) and os.access(script, os.X_OK):
        return [script]
    found = shutil.which("stmcl")
    return [found] if found else [sys.executable, "-c", "import sys; from stmcl.cli import main; sys.exit(main())"]


def run_match(c: dict, images: str, engine: str, threshold: str, repeat: int, tmp: str) -> dict:
    run = os.path.join(tmp, "run")
    cmd = stmcl_command() + ["-q", "match", *c["paths"], "--threshold", threshold, "-o", run, "--fps",
                             str(c["fps"]), "--engine", engine, "--images", images, "--json", "--force"]
    row = {"corpus": c["label"], "kind": "match", "what": f"stmcl match --images {images}", "engine": engine,
           "command": " ".join(["stmcl"] + cmd[len(stmcl_command()):])}
    runs = []
    for _ in range(repeat):
        shutil.rmtree(run, ignore_errors=True)
        res = spawn(cmd)
        if res["rc"] != 0:
            shutil.rmtree(run, ignore_errors=True)
            return dict(row, error=f"exit code {res['rc']}: " + res["stderr"].strip()[-400:])
        try:
            with open(os.path.join(run, "manifest.json"), encoding="utf-8") as fh:
                manifest = json.load(fh)
            json.loads(res["stdout"])  # the --json summary must parse
        except (OSError, ValueError) as exc:
            return dict(row, error=f"no readable manifest or --json summary: {exc}")
        size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(run) for f in fs)
        shutil.rmtree(run, ignore_errors=True)
        runs.append({"wall": res["wall"], "rss_mib": res["rss_mib"], "timings": manifest["timings"],
                     "frames": manifest["counts"]["frames"], "matches": manifest["counts"]["matches"],
                     "images": manifest["counts"]["images"], "run_mib": size / 2 ** 20,
                     "device": manifest["device"], "threshold": manifest["threshold"]["value"]})
    mid = sorted(runs, key=lambda r: r["wall"])[(len(runs) - 1) // 2]  # the median run, whole
    return dict(row, frames=mid["frames"], seconds=mid["wall"], peak_rss_mib=max(r["rss_mib"] for r in runs),
                timings=mid["timings"], matches=mid["matches"], images=mid["images"], run_mib=mid["run_mib"],
                device=mid["device"], threshold_value=mid["threshold"], walls=[r["wall"] for r in runs])


# --- report ---------------------------------------------------------------------------------

def _fmt(x, spec=".2f"):
    return "" if x is None else format(x, spec)


def table(results: list[dict], engine: str) -> str:
    head = ("| corpus | frames | what | seconds | pairs/s | time ÷ engine | × GEMM | peak RSS MiB | matches found "
            "| load | features | threshold | distances | matches | images | rest | device |")
    lines = [head, "|" + "---|" * 17]
    for r in results:
        if "error" in r or "skipped" in r:
            note = f"failed: {r['error'][:120]}" if "error" in r else f"skipped: {r['skipped']}"
            lines.append(f"| {r['corpus']} | {r.get('frames', '')} | {r['what']} | {note} |" + " |" * 13)
            continue
        same = [x for x in results if x["corpus"] == r["corpus"] and "seconds" in x]
        eng = next((x for x in same if x["kind"] == "engine" and x["engine"] == engine), None)
        gemm = next((x for x in same if x["kind"] == "gemm"), None)
        n = r["frames"]
        pairs = n * (n + 1) // 2
        t = r.get("timings", {})
        lines.append(
            f"| {r['corpus']} | {n} | {r['what']} | {r['seconds']:.2f} | {pairs / r['seconds']:.3g} | "
            f"{_fmt(r['seconds'] / eng['seconds'] if eng else None, '.1f')} | "
            f"{_fmt(gemm['seconds'] / r['seconds'] if gemm else None, '.2f')} | {r['peak_rss_mib']:.0f} | "
            f"{_fmt(r.get('matches'), ',')} | "
            + " | ".join(_fmt(t.get(s)) for s in STAGES)
            + f" | {_fmt(r['seconds'] - sum(t.values()) if t else None)} | {r.get('device', '')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench/match.py", description=__doc__.splitlines()[0])
    p.add_argument("--corpora", "--sizes", dest="corpora", default="shared,x8,120fps",
                   help="comma-separated: shared, xK (K copies of shared), 120fps (= 13000@120), N@FPS (synthetic)")
    p.add_argument("--repeat", type=int, default=1, help="runs (match) or sweeps (engines) per row; the median")
    p.add_argument("--engine", default="opencl", help="engine of stmcl match and of the 'engine alone' row")
    p.add_argument("--threshold", default="q0.01")
    p.add_argument("--what", default="gemm,numpy,engine,none,all",
                   help="rows: gemm, numpy, engine, none (match --images none), all (match --images all)")
    p.add_argument("--all-max-frames", type=int, default=20_000,
                   help="skip `match --images all` above this many frames (0: never skip)")
    p.add_argument("--json-out", "--json", dest="json_path", default=None, metavar="FILE.json",
                   help="also write the results as JSON to FILE.json (as stmcl bench --json-out; --json: its old name)")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        print(json.dumps(measure_child(json.loads(a.one))))
        return 0
    if a.repeat < 1:
        p.error("--repeat must be at least 1")
    wanted = [w.strip() for w in a.what.split(",") if w.strip()]
    bad = set(wanted) - {"gemm", "numpy", "engine", "none", "all"}
    if bad:
        p.error(f"--what: unknown {', '.join(sorted(bad))}")
    corpora = parse_corpora(a.corpora)
    results = []
    tmp = tempfile.mkdtemp(prefix="stmcl-bench-match-")
    t0 = time.perf_counter()
    try:
        for spec in corpora:
            print(f"bench match: preparing {spec['token']} …", file=sys.stderr, flush=True)
            c = make_corpus(spec, tmp)
            frames = None
            for w in wanted:
                label = {"gemm": "plain numpy GEMM", "numpy": "numpy engine", "engine": f"{a.engine} engine",
                         "none": "stmcl match --images none", "all": "stmcl match --images all"}[w]
                if w == "all" and a.all_max_frames and frames and frames > a.all_max_frames:
                    results.append({"corpus": c["label"], "kind": "match", "what": label, "frames": frames,
                                    "skipped": f"over --all-max-frames {a.all_max_frames}"})
                    continue
                if w == "engine" and a.engine == "numpy" and "numpy" in wanted:
                    continue
                print(f"bench match: {c['label']} / {label} …", file=sys.stderr, flush=True)
                if w in ("none", "all"):
                    r = run_match(c, w, a.engine, a.threshold, a.repeat, tmp)
                else:
                    r = run_measurement(c, {"gemm": "gemm", "numpy": "numpy", "engine": a.engine}[w], a.repeat)
                    r["what"] = r.get("what", label)
                frames = frames or r.get("frames")
                results.append(r)
            for name in os.listdir(tmp):  # this corpus is done: free its files
                shutil.rmtree(os.path.join(tmp, name), ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "engine": a.engine,
              "threshold": a.threshold, "repeat": a.repeat, "seconds_total": time.perf_counter() - t0,
              "results": results}
    print(f"machine: {report['machine']} ({report['date']}); stmcl match -t {a.threshold} --engine {a.engine}; "
          f"median of {a.repeat}; total {report['seconds_total']:.0f} s")
    print(table(results, a.engine))
    if a.json_path:
        atomic_write_json(a.json_path, json_safe(report))
    return 0 if not any("error" in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
