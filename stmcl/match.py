"""Match frames, match sets and contact states, found tile by tile from the engine's stream.

Match frames (the seed's definition): j in clip M_k is a match of i when D(i, j) < T and j is a
local minimum of D(i, ·) over M_k — strictly below its left neighbour, not above its right
one, neighbours inside M_k only — and, inside i's own clip, |i − j| ≥ min gap. ``minima="2d"``
takes Kovar's 2-D local minima of each clip-pair block instead (8-neighbourhood, ties broken in
raster order: strictly below earlier neighbours, not above later ones).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .corpus import Corpus
from .errors import RunError

MINIMA = ("row", "2d")
QUANTILES_REPORTED = (0.001, 0.01, 0.05, 0.1, 0.25, 0.5)


class MatchError(RunError):
    """Bad match parameters (threshold, feet, gap)."""


# --- threshold ------------------------------------------------------------------------------

def parse_threshold(text) -> tuple[str, float]:
    """'q0.01' → ('quantile', 0.01); '12.5' → ('absolute', 12.5). Raise MatchError otherwise."""
    raw = str(text).strip()
    if raw[:1] in ("q", "Q"):
        try:
            q = float(raw[1:])
        except ValueError:
            raise MatchError(f"--threshold {raw!r}: a quantile is written q<fraction>, e.g. q0.01") from None
        if not 0.0 < q < 1.0:
            raise MatchError(f"--threshold {raw!r}: the quantile must lie strictly between 0 and 1")
        return "quantile", q
    try:
        value = float(raw)
    except ValueError:
        raise MatchError(f"--threshold {raw!r} is neither a number (D's units: squared length) "
                         "nor a quantile such as q0.01") from None
    if not np.isfinite(value) or value <= 0:
        raise MatchError(f"--threshold {raw!r} must be a positive finite number")
    return "absolute", value


def sample_distances(engine, features, count: int = 200_000, seed: int = 0) -> np.ndarray:
    """D for a seeded random sample of off-diagonal pairs (i ≠ j), computed on the engine."""
    n = features.count
    if n < 2:
        raise MatchError("the corpus needs at least two frames")
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, n, count)
    cols = (rows + rng.integers(1, n, count)) % n  # never equal to rows
    return np.asarray(engine.pairs(features, None, rows, cols)[0], dtype=np.float64)


def resolve_threshold(given, sample: np.ndarray) -> dict:
    kind, value = parse_threshold(given)
    quantiles = {f"q{q:g}": float(np.quantile(sample, q)) for q in QUANTILES_REPORTED}
    resolved = float(np.quantile(sample, value)) if kind == "quantile" else value
    if kind == "quantile" and resolved <= 0:
        raise MatchError(f"--threshold {given}: that quantile of the sampled distances is 0; choose a larger one")
    return {"given": str(given), "value": resolved, "kind": kind, "quantiles": quantiles,
            "sample_pairs": int(len(sample))}


# --- contacts -------------------------------------------------------------------------------

FOOT_PATTERN = re.compile(r"(foot|toe|ankle)", re.IGNORECASE)


def _side(name: str) -> str | None:
    """'L', 'R' or None from a joint name: Left/Right anywhere, or an L/R word (Foot_L, LFoot, l_toe)."""
    low = name.lower()
    if "left" in low:
        return "L"
    if "right" in low:
        return "R"
    words = [w.lower() for w in re.split(r"[^A-Za-z]+|(?<=[a-z])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", name) if w]
    if "l" in words:
        return "L"
    if "r" in words:
        return "R"
    return None


def find_feet(names: list[str], given: str | None = None) -> dict[str, list[int]]:
    """{'L': [joint indices], 'R': [...]}: by --feet 'L=a,b;R=c,d' / 'a,b,c,d', or by name."""
    index = {n: i for i, n in enumerate(names)}
    feet = {"L": [], "R": []}
    if given:
        for part in [p for p in re.split(r"[;,]", given) if p.strip()]:
            part = part.strip()
            side = None
            if "=" in part:
                side, part = (x.strip() for x in part.split("=", 1))
                side = side.upper()[:1]
            if part not in index:
                raise MatchError(f"--feet: unknown joint {part!r}")
            side = side or _side(part)
            if side not in feet:
                raise MatchError(f"--feet: cannot tell the side of {part!r}; write L=NAME or R=NAME")
            feet[side].append(index[part])
    else:
        for n, name in enumerate(names):
            if FOOT_PATTERN.search(name) and not name.endswith("_End"):
                side = _side(name)
                if side:
                    feet[side].append(n)
    if not feet["L"] or not feet["R"]:
        raise MatchError("cannot find the feet by name (Foot/Toe/Ankle with Left/Right or L/R); "
                         "give them with --feet L=LeftFoot,LeftToe;R=RightFoot,RightToe")
    return feet


@dataclass
class ContactModel:
    feet: dict
    floor: float
    height_limit: float
    speed_limit: float  # length units per second
    body_height: float

    def describe(self, names) -> dict:
        return {"feet": {s: [names[i] for i in v] for s, v in self.feet.items()}, "floor": self.floor,
                "height_limit": self.height_limit, "speed_limit": self.speed_limit,
                "body_height": self.body_height}

    @classmethod
    def from_description(cls, d: dict, names) -> "ContactModel":
        """The model a run recorded with describe() (the manifest's "contacts")."""
        index = {n: i for i, n in enumerate(names)}
        return cls({s: [index[j] for j in v] for s, v in d["feet"].items()}, d["floor"], d["height_limit"],
                   d["speed_limit"], d["body_height"])


def horizontal_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """Per-frame floor-plane speed of points [F, ..., 3]: the slower of the steps on either side of a
    frame (robust at the ends of a plant), one-sided at a clip's ends; zero for a one-frame clip."""
    speed = np.zeros(positions.shape[:-1])
    if positions.shape[0] > 1:
        step = np.linalg.norm(np.diff(positions[..., [0, 2]], axis=0), axis=-1) * fps
        speed[0], speed[-1] = step[0], step[-1]
        speed[1:-1] = np.minimum(step[:-1], step[1:])
    return speed


def contact_model(corpus: Corpus, feet: dict, height_fraction=0.06, speed_fraction=0.15) -> ContactModel:
    """Floor = 1% quantile of foot heights over the corpus (an exporter's vertical offset is harmless);
    thresholds scale with body height (98% quantile of the highest joint above that floor):
    planted = height < 6% of body height (≈10 cm) and horizontal speed < 15% of it per second (≈25 cm/s)."""
    pos = corpus.positions
    foot_joints = feet["L"] + feet["R"]
    floor = float(np.quantile(pos[:, foot_joints, 1], 0.01))
    body = float(np.quantile(pos[:, :, 1].max(axis=1), 0.98) - floor)
    body = body if body > 0 else 1.0
    return ContactModel(feet, floor, height_fraction * body, speed_fraction * body, body)


def contact_states(corpus: Corpus, model: ContactModel) -> np.ndarray:
    """Per corpus frame a string 'LR', 'L-', '-R' or '--' (planted feet)."""
    out = []
    for clip in corpus.clips:
        pos = clip.positions
        vel = horizontal_speed(pos, corpus.fps)
        planted = {}
        for side, joints in model.feet.items():
            low = pos[:, joints, 1] - model.floor < model.height_limit
            slow = vel[:, joints] < model.speed_limit
            planted[side] = np.any(low & slow, axis=1)
        out += [("L" if a else "-") + ("R" if b else "-") for a, b in zip(planted["L"], planted["R"])]
    return np.array(out)


# --- minima ---------------------------------------------------------------------------------

def _shift(m: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """m shifted so out[r, c] = m[r + dr, c + dc] (fill outside)."""
    out = np.full_like(m, fill)
    R, C = m.shape
    rs, re_ = max(0, -dr), min(R, R - dr)
    cs, ce = max(0, -dc), min(C, C - dc)
    if rs < re_ and cs < ce:
        out[rs:re_, cs:ce] = m[rs + dr:re_ + dr, cs + dc:ce + dc]
    return out


def local_minima(d: np.ndarray, row_frames: np.ndarray, col_frames: np.ndarray, clip_of: np.ndarray,
                 threshold: float, min_gap: int, mode: str = "row") -> np.ndarray:
    """Boolean mask of matches in the block d[rows, cols] (global frame indices given).

    Neighbours outside d are unknown: callers pass d with a one-frame halo and keep the core.
    """
    rc, cc = clip_of[row_frames], clip_of[col_frames]
    ok = d < threshold
    same_c_left = np.concatenate([[False], cc[1:] == cc[:-1]])
    same_c_right = np.concatenate([cc[:-1] == cc[1:], [False]])
    if mode == "row":
        ok &= ~same_c_left[None, :] | (d < _shift(d, 0, -1, np.inf))
        ok &= ~same_c_right[None, :] | (d <= _shift(d, 0, 1, np.inf))
    else:
        same_r_up = np.concatenate([[False], rc[1:] == rc[:-1]])
        same_r_down = np.concatenate([rc[:-1] == rc[1:], [False]])
        rowsame = {-1: same_r_up, 0: np.ones_like(same_r_up), 1: same_r_down}
        colsame = {-1: same_c_left, 0: np.ones_like(same_c_left), 1: same_c_right}
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                valid = rowsame[dr][:, None] & colsame[dc][None, :]
                nb = _shift(d, dr, dc, np.inf)
                earlier = dr < 0 or (dr == 0 and dc < 0)
                ok &= ~valid | ((d < nb) if earlier else (d <= nb))
    same_clip = rc[:, None] == cc[None, :]
    ok &= ~same_clip | (np.abs(row_frames[:, None] - col_frames[None, :]) >= max(min_gap, 1))
    return ok


@dataclass
class Matches:
    rows: np.ndarray  # corpus frame i
    cols: np.ndarray  # corpus frame j
    distance: np.ndarray  # float32 D(i, j)


class MinimaCollector:
    """Tile consumer: keeps only the matches (with one-frame halos, so results equal a whole-matrix scan)."""

    def __init__(self, clip_of: np.ndarray, threshold: float, min_gap: int, mode: str = "row"):
        if mode not in MINIMA:
            raise MatchError(f"--minima must be one of {', '.join(MINIMA)}, not {mode!r}")
        self.clip_of, self.threshold, self.min_gap, self.mode = clip_of, threshold, min_gap, mode
        self._rows, self._cols, self._d = [], [], []

    def views(self, tile):
        """(d, row frames, col frames, core slices) for the tile and, off the diagonal, its transpose."""
        r = np.arange(tile.r0, tile.r1)
        c = np.arange(tile.c0, tile.c1)
        cr0, cr1, cc0, cc1 = tile.core
        rs = slice(cr0 - tile.r0, cr1 - tile.r0)
        cs = slice(cc0 - tile.c0, cc1 - tile.c0)
        yield tile.d, r, c, rs, cs
        if not tile.diagonal:
            yield tile.d.T, c, r, cs, rs

    def __call__(self, tile):
        for d, r, c, rs, cs in self.views(tile):
            mask = local_minima(d, r, c, self.clip_of, self.threshold, self.min_gap, self.mode)[rs, cs]
            ii, jj = np.nonzero(mask)
            if len(ii):
                self._rows.append(r[rs][ii])
                self._cols.append(c[cs][jj])
                self._d.append(d[rs, cs][ii, jj].astype(np.float32))

    def result(self) -> Matches:
        if not self._rows:
            return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
        rows, cols, d = (np.concatenate(x) for x in (self._rows, self._cols, self._d))
        order = np.lexsort((cols, rows))
        return Matches(rows[order], cols[order], d[order])


def matches_from_matrix(D: np.ndarray, clip_of: np.ndarray, threshold: float, min_gap: int, mode="row") -> Matches:
    """The same definition on a whole matrix (tests, small corpora)."""
    frames = np.arange(D.shape[0])
    mask = local_minima(D, frames, frames, clip_of, threshold, min_gap, mode)
    rows, cols = np.nonzero(mask)
    return Matches(rows, cols, D[rows, cols].astype(np.float32))


MATCH_HEADER = "clip_a,frame_a,clip_b,frame_b,distance,theta,x0,z0,contacts_a,contacts_b"


def format_matches(corpus: Corpus, m: Matches, theta, x0, z0, contacts) -> str:
    """matches.csv text, sorted by (clip_a, frame_a, clip_b, frame_b); fixed float formats (byte-stable)."""
    starts = corpus.clip_starts
    ca = np.searchsorted(starts, m.rows, side="right") - 1
    cb = np.searchsorted(starts, m.cols, side="right") - 1
    lines = [MATCH_HEADER]
    for n in range(len(m.rows)):
        lines.append(f"{ca[n]},{m.rows[n] - starts[ca[n]]},{cb[n]},{m.cols[n] - starts[cb[n]]},"
                     f"{float(m.distance[n]):.6g},{float(theta[n]):.6f},{float(x0[n]):.4f},{float(z0[n]):.4f},"
                     f"{contacts[m.rows[n]]},{contacts[m.cols[n]]}")
    return "\n".join(lines) + "\n"


# --- the stage ------------------------------------------------------------------------------

def run_match(corpus: Corpus, spec, engine, run_path, threshold, *, min_gap=None, minima="row",
              same_contacts=True, feet=None, images="auto", force=False, seed=0, command="",
              progress=None, timings=None, workers=None, scheduler=None, connect_timeout=10.0, fresh=False,
              engine_settings=None) -> dict:
    """The match stage: tiles → matches, images; write RUN atomically; return the manifest.

    Tiles run on ``engine`` in this process (default), on a LocalCluster of ``workers`` processes,
    or on the Dask cluster at ``scheduler``; each finished tile is kept under ``RUN/.tiles/`` until
    the run succeeds, so a rerun after a crash computes only the missing ones (``fresh``: none
    reused). ``RUN/.lock`` keeps a second run off RUN meanwhile. ``engine_settings``
    (name, device, host_budget) tells workers how to build their engines (default: ``engine``'s
    kind on the default device).
    """
    import contextlib
    import logging
    import os
    import time

    from . import __version__
    from .cluster import (Merger, RunLock, TileJob, TileStore, _import_dask, compute_distributed, open_client, run_key,
                          stream_tiles, tile_result, warm_workers)
    from .clouds import make_features
    from .images import BlockImages, Overview, write_preview_png
    from .run import RunFolder, atomic_write_json, atomic_write_text

    if images not in ("auto", "all", "overview", "none"):
        raise MatchError(f"--images must be all, overview or none, not {images!r}")
    if images == "auto":
        images = "all" if corpus.frames <= 20_000 else "overview"
    gap = spec.window if min_gap is None else int(min_gap)
    if gap < 1:
        raise MatchError(f"--min-gap must be at least 1, not {gap}")
    if minima not in MINIMA:
        raise MatchError(f"--minima must be one of {', '.join(MINIMA)}, not {minima!r}")
    parse_threshold(threshold)  # fail before any work
    log = logging.getLogger("stmcl")
    distributed = workers is not None or bool(scheduler)
    cluster = open_client(workers, scheduler, connect_timeout) if distributed else None  # checks the options
    if distributed:
        _import_dask()
    RunFolder(run_path, force=force)  # a finished run without --force: refuse before taking the lock
    existed = os.path.isdir(run_path)
    lock = RunLock(run_path, command).acquire()
    ok = False
    stack = contextlib.ExitStack()
    try:
        folder = RunFolder(run_path, force=force)  # again, under the lock
        timings = dict(timings or {})
        handle = None
        if distributed:  # first, so an unreachable scheduler fails fast
            t = time.perf_counter()
            handle = stack.enter_context(cluster)
            timings["cluster_start"] = time.perf_counter() - t
        t = time.perf_counter()
        features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
        names = corpus.skeleton.names
        model = contact_model(corpus, find_feet(names, feet))
        contacts = contact_states(corpus, model)
        timings["features"] = time.perf_counter() - t

        t = time.perf_counter()
        resolved = resolve_threshold(threshold, sample_distances(engine, features, seed=seed))
        timings["threshold"] = time.perf_counter() - t

        side = engine.fixed_tile or engine.tile_size(features)
        settings = tuple(engine_settings) if engine_settings else (engine.name, None, engine.host_budget)
        overview = Overview(corpus.frames) if images != "none" else None
        job = TileJob(engine=settings, side=int(side), frames=corpus.frames,
                      clip_starts=tuple(int(x) for x in corpus.clip_starts), threshold=float(resolved["value"]),
                      min_gap=gap, minima=minima, images=images,
                      overview_factor=overview.factor if overview is not None else 1)
        key, key_params = run_key(corpus, features, spec, engine.name, str(getattr(engine, "dtype", "")), job)
        store = TileStore(run_path, key, key_params, fresh=fresh)
        count = len(job.cores())

        partial = folder.begin()
        try:
            dist_dir = os.path.join(partial, "distances")
            os.makedirs(dist_dir)
            provenance = {"stmcl_version": __version__, "fps": f"{corpus.fps:g}",
                          "window_half": str(spec.window_half), "weights": spec.describe(),
                          "units": "squared length units of the corpus"}
            blocks = BlockImages(dist_dir, [c.name for c in corpus.clips], corpus.clip_starts, provenance,
                                 enabled=images == "all")
            merger = Merger(job, blocks, overview)
            t = time.perf_counter()
            missing = []
            for index in range(count):
                res = store.load(index)
                if res is None:
                    missing.append(index)
                else:
                    merger.add(res)
            reused = count - len(missing)
            timings["tiles_reused"] = time.perf_counter() - t
            if reused:
                log.info("%d of %d tiles reused from %s, %d to compute", reused, count, store.folder, len(missing))

            cluster_info = None
            if handle is not None and missing:
                t = time.perf_counter()
                cluster_info = dict(handle.describe(), devices=sorted(set(warm_workers(handle, job).values())))
                timings["cluster_engines"] = time.perf_counter() - t
            t = time.perf_counter()
            if handle is not None:
                results = compute_distributed(handle, job, features, missing)
                for res in (progress(results, len(missing)) if progress else results):
                    store.save(res)
                    merger.add(res)
                stack.close()  # the cluster is done: stop it before the images are written
            else:
                stream = stream_tiles(engine, features, job, missing)
                for index, tile in (progress(stream, len(missing)) if progress else stream):
                    res = tile_result(tile, job, index)
                    store.save(res)
                    merger.add(res)
            timings["distances"] = time.perf_counter() - t
            if merger.count != count:
                raise RuntimeError(f"{count - merger.count} of {count} tiles missing after the distance stage")

            t = time.perf_counter()
            found = merger.matches()
            if same_contacts:
                keep = contacts[found.rows] == contacts[found.cols]
                found = Matches(found.rows[keep], found.cols[keep], found.distance[keep])
            _, theta, x0, z0 = engine.pairs(features, None, found.rows, found.cols)
            atomic_write_text(os.path.join(partial, "matches.csv"),
                              format_matches(corpus, found, theta, x0, z0, contacts))
            timings["matches"] = time.perf_counter() - t

            t = time.perf_counter()
            image_list = blocks.finish() if images == "all" else []
            if overview is not None:
                from .images import write_exr
                write_exr(os.path.join(dist_dir, "overview.exr"), overview.d,
                          dict(provenance, pool_factor=str(overview.factor), pooling="min"))
                image_list.append({"file": "distances/overview.exr", "clip_a": None, "clip_b": None})
                write_preview_png(os.path.join(partial, "overview.png"), overview, corpus.clip_starts,
                                  found.rows, found.cols,
                                  title=f"{corpus.frames} frames, {len(found.rows)} matches, "
                                        f"T = {resolved['value']:.4g}")
            timings["images"] = time.perf_counter() - t

            match_sets = len(np.unique(found.rows))
            manifest = {
                "version": __version__,
                "command": command,
                "clips": [{"name": c.name, "path": c.path, "frames": c.frames, "fps": corpus.fps,
                           "sha256": c.sha256, "native_fps": c.native_fps} for c in corpus.clips],
                "joints": corpus.cloud_joint_names,
                "fps": corpus.fps,
                "window_half": spec.window_half,
                "weights": spec.describe(),
                "threshold": resolved,
                "min_gap": gap,
                "minima": minima,
                "same_contacts": same_contacts,
                "contacts": model.describe(names),
                "position_channels": corpus.position_channels,
                "device": engine.device,
                "engine": engine.name,
                "timings": {k: round(v, 4) for k, v in timings.items()},
                "counts": {"clips": len(corpus.clips), "frames": corpus.frames, "pairs": corpus.frames ** 2,
                           "matches": int(len(found.rows)), "match_sets": int(match_sets),
                           "tiles": int(count), "images": len(image_list)},
                "tiles": {"side": int(side), "count": int(count), "reused": int(reused),
                          "computed": int(len(missing)), "key": key,
                          "where": ("scheduler " + scheduler if scheduler else
                                    f"{workers} local worker processes" if workers is not None else "this process"),
                          "cluster": cluster_info},
                "images": image_list,
                "outputs": {"matches": "matches.csv", "preview": "overview.png" if overview is not None else None},
            }
            atomic_write_json(os.path.join(partial, "manifest.json"), manifest)
            folder.commit(["distances", "matches.csv", "overview.png", "manifest.json"])
        except BaseException:
            folder.abort()
            raise
        store.remove()  # finished: the tiles are in the outputs now
        ok = True
    finally:
        stack.close()
        lock.release()
        if not ok:
            _remove_if_unused(run_path, remove_folder=not existed)
    return manifest


def _remove_if_unused(run_path, remove_folder: bool) -> None:
    """A run that failed before its first tile leaves no tile folder, nor a run folder it created, behind."""
    import os
    import shutil

    tiles = os.path.join(os.fspath(run_path), ".tiles")
    if os.path.isdir(tiles) and not any(n.endswith(".tile") for _, _, fs in os.walk(tiles) for n in fs):
        shutil.rmtree(tiles, ignore_errors=True)
    if remove_folder:
        try:
            os.rmdir(run_path)  # only when empty
        except OSError:
            pass
