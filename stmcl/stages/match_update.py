"""``stmcl match … --update``: a finished run brought up to date with its corpus, reusing old distances.

A library grows by a few clips a day; a whole match of it is hours on a laptop. An update reuses every
clip pair whose two clips are unchanged and computes only the pairs of added and changed clips:

- **What is unchanged** is decided by content: each clip's *digest* (manifest ``clips[].digest``) hashes
  everything its distances and matches depend on — its window features and its foot-contact states, both
  after the corpus-wide decisions (End Site OFFSETs, the contact model's floor and limits). A file whose
  bytes are the same but whose features moved with the corpus (say the contact floor shifted a frame's
  state) counts as changed: no stale pair is ever kept.
- **Why reuse is exact**: a pair's D is the same float32 bits wherever its clips lie in the corpus
  (window_slide.cl's strips start at clip starts; tests/test_engine.py holds it), match candidates are
  clip-local, and the contact filter compares the two frames' states only. So the updated matches file
  is the same bytes as a fresh run of the grown corpus at the run's absolute threshold. That holds on the
  OpenCL engine; the numpy engine's BLAS bits follow the tile's shape, so an update there computes every
  pair (and says so), as does one asked for distance images (their pooled cells straddle clips).
- **The threshold** stays the D the run resolved the first time (a quantile such as q0.01 would move
  with every clip added); a different ``--threshold`` computes every pair and says so. The window,
  weights, fps, joints, axes, gap, minima and contact options must be the run's, or the update is refused.
- **Nothing changed** (the same files by SHA-256, the same options): the run is left as it is, untouched,
  without loading the corpus (:func:`unchanged_run`).

The pairs to compute are the *cross* of the changed clips in the upper triangle (:func:`cross_cores`),
as tile cores the engines and the Dask workers compute like any others (and resume like any others).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass, fields

import numpy as np

from ..corpus import list_bvh_files
from ..errors import RunError
from ..frames import clip_of_frames
from ..inputs import file_sha256
from ..run import RunFolder, read_manifest

log = logging.getLogger(__name__)

# MatchOptions fields that say how a run is carried out, not what it computes: never compared
HOW_FIELDS = {"force", "fresh", "update", "workers", "scheduler", "connect_timeout", "seed", "matches_format",
              "threshold"}
ENGINE_FIELDS = {"engine"}  # of EngineOptions: tile, budget and device change no bit on one device


class UpdateRefused(RunError):
    """An update whose settings differ from the run's (exit 2)."""


def given_options(options, corpus_options, engine_options) -> dict:
    """The options as given (manifest ``options``): what :func:`unchanged_run` compares without loading."""
    out = {f.name: getattr(options, f.name) for f in fields(options) if f.name not in HOW_FIELDS}
    out.update(asdict(corpus_options))
    out.update({k: getattr(engine_options, k) for k in ENGINE_FIELDS})
    return json.loads(json.dumps(out, default=str))


def read_previous(run_path) -> dict | None:
    """The finished run's manifest, or None when RUN holds none (an update then makes a whole run)."""
    if not os.path.exists(os.path.join(os.fspath(run_path), RunFolder.MANIFEST)):
        return None
    return read_manifest(run_path)


def threshold_kept(previous: dict, given) -> bool:
    """Whether ``--threshold`` (None: not given) asks for the run's own threshold: its text as first given
    (q0.01 each night from cron) or the D it resolved to."""
    if given is None:
        return True
    th = previous["threshold"]
    if str(given).strip() == str(th["given"]).strip():
        return True
    try:
        return float(given) == float(th["value"])
    except (TypeError, ValueError):
        return False


def unchanged_run(corpus_paths, previous: dict | None, options, corpus_options, engine_options) -> bool:
    """True when an update would change nothing: the same BVH files (paths, order, SHA-256) and the same
    options as given: the run is then left untouched, and the corpus is never parsed."""
    if previous is None or previous.get("options") != given_options(options, corpus_options, engine_options):
        return False
    if not threshold_kept(previous, options.threshold):
        return False
    paths = [os.path.abspath(p) for p in list_bvh_files(list(corpus_paths))]
    clips = previous["clips"]
    if paths != [c["path"] for c in clips]:
        return False
    return all(file_sha256(p) == c["sha256"] for p, c in zip(paths, clips))


def clip_digests(corpus, features, contacts) -> list[str]:
    """Per clip, a SHA-256 of all its distances and matches depend on: its frames' window features (float64,
    frame indices made clip-relative) and foot-contact states."""
    out = []
    starts = corpus.clip_starts
    for k in range(len(corpus.clips)):
        lo, hi = int(starts[k]), int(starts[k + 1])
        h = hashlib.sha256()
        for name in ("ux", "uz", "v", "centroid", "dx", "dz", "my", "self_term", "xbar", "zbar"):
            h.update(np.ascontiguousarray(getattr(features, name)[lo:hi]).tobytes())
        h.update(np.ascontiguousarray(features.frames[lo:hi] - lo, dtype=np.int64).tobytes())
        h.update(np.asarray(contacts[lo:hi]).astype("S2").tobytes())
        out.append(h.hexdigest())
    return out


@dataclass
class UpdatePlan:
    """Which clips of the grown corpus keep their old pairs, and what the manifest reports."""

    previous: dict
    old_index: np.ndarray  # per clip of the new corpus: its index in the old run, or -1 (added or changed)
    added: list
    changed: list  # files whose bytes changed
    moved: list  # files unchanged whose features or contact states moved with the corpus (its contact floor)
    removed: list
    reason: str | None = None  # why no pair is reused (then every pair is computed)

    @property
    def reusing(self) -> bool:
        return self.reason is None and bool(np.any(self.old_index >= 0))

    @property
    def changed_mask(self) -> np.ndarray:
        return self.old_index < 0

    def report(self, computed_pairs: int, total_pairs: int) -> dict:
        return {"from": self.previous.get("tiles", {}).get("key"), "added": self.added, "changed": self.changed,
                "moved": self.moved, "removed": self.removed, "reused_clips": int(np.count_nonzero(self.old_index >= 0)),
                "pairs_computed": int(computed_pairs), "pairs_reused": int(total_pairs - computed_pairs),
                "all_computed_because": self.reason}


def refuse_differences(previous: dict, corpus, spec, gap: int, options, feet: dict | None) -> None:
    """UpdateRefused naming each setting that differs from the run's: its distances could not be reused, and a
    silently different run under the old name is worse than a refusal."""
    theirs = {"fps": previous["fps"], "window half-width": previous["window_half"], "weights": previous["weights"],
              "joints": previous["joints"], "position channels": previous.get("position_channels", "replace"),
              "up axis": previous.get("up", "y"), "scale": previous.get("scale", 1.0),
              "min gap": previous["min_gap"], "minima": previous.get("minima", "row"),
              "same contacts": previous["same_contacts"], "feet": previous["contacts"].get("feet")}
    ours = {"fps": corpus.fps, "window half-width": spec.window_half, "weights": spec.describe(),
            "joints": corpus.cloud_joint_names, "position channels": corpus.position_channels, "up axis": corpus.up,
            "scale": corpus.scale, "min gap": gap, "minima": options.minima, "same contacts": options.same_contacts,
            "feet": feet}
    ours = json.loads(json.dumps(ours))

    def shown(value) -> str:
        return repr(value) if len(repr(value)) <= 60 else "other values"

    differ = [f"{k}: the run's {shown(theirs[k])}, now {shown(ours[k])}" for k in theirs if theirs[k] != ours[k]]
    if differ:
        raise UpdateRefused("--update refused, these settings differ from the run's (its distances would not fit): "
                         + "; ".join(differ) + ". Give the run's settings, or --force for a new run")


def plan_update(previous: dict, corpus, digests: list[str], engine, images: str, threshold_is_kept: bool,
                run_path) -> UpdatePlan:
    """Match the grown corpus's clips to the run's by path and digest."""
    old = {c["path"]: (k, c) for k, c in enumerate(previous["clips"])}
    new_paths = {c.path for c in corpus.clips}
    old_index = np.full(len(corpus.clips), -1, dtype=np.int64)
    added, changed, moved = [], [], []
    for k, (clip, digest) in enumerate(zip(corpus.clips, digests)):
        if clip.path not in old:
            added.append(clip.name)
        elif old[clip.path][1]["sha256"] != clip.sha256:
            changed.append(clip.name)
        elif old[clip.path][1].get("digest") != digest:
            moved.append(clip.name)
        else:
            old_index[k] = old[clip.path][0]
    removed = [c["name"] for c in previous["clips"] if c["path"] not in new_paths]
    plan = UpdatePlan(previous, old_index, added, changed, moved, removed)
    if not threshold_is_kept:
        plan.reason = f"a new threshold (the run's was {previous['threshold']['given']})"
    elif any(c.get("digest") is None for c in previous["clips"]):
        plan.reason = "the run was made by an stmcl without clip digests"
    elif engine.name != "opencl" or previous.get("engine") != "opencl":
        plan.reason = (f"the {engine.name if engine.name != 'opencl' else previous.get('engine')} engine's "
                       "distances depend on the tiling, not on the pair alone")
    elif images != "none":
        plan.reason = (f"distance images ({images}) need every pair, their pooled cells straddling clips; "
                       "give --images none to update incrementally")
    elif not _matches_file_intact(run_path, previous):
        plan.reason = "the run's matches.parquet is not the file its manifest recorded"
    if plan.reason is not None:
        plan.old_index[:] = -1
    return plan


def _matches_file_intact(run_path, previous: dict) -> bool:
    recorded = previous.get("outputs", {}).get("sha256", {}).get("matches.parquet")
    path = os.path.join(os.fspath(run_path), "matches.parquet")
    return recorded is not None and os.path.isfile(path) and file_sha256(path) == recorded


def cross_cores(clip_starts, changed: np.ndarray, side: int) -> list[tuple[int, int, int, int]]:
    """Tile cores (r0, r1, c0, c1) covering, once each, every upper-triangle pair (i ≤ j) with i's or j's clip
    changed: per changed clip, its square on the diagonal, its rows right of it, and the columns above it
    over the unchanged rows (the changed rows' share there is their own rows'). Cores are about side² pairs."""
    starts = np.asarray(clip_starts, dtype=np.int64)
    n = int(starts[-1])
    cores = []
    row_of_changed = np.zeros(n, dtype=bool)
    for k in np.nonzero(changed)[0]:
        row_of_changed[starts[k]:starts[k + 1]] = True
    for k in np.nonzero(changed)[0]:
        lo, hi = int(starts[k]), int(starts[k + 1])
        width = max(side, (side * side) // max(min(hi - lo, side), 1))  # cores of about side² pairs
        for r0 in range(lo, hi, side):
            cores.append((r0, min(r0 + side, hi), r0, min(r0 + side, hi)))  # the diagonal square, in pieces
            for c0 in range(min(r0 + side, hi), hi, side):
                cores.append((r0, min(r0 + side, hi), c0, min(c0 + side, hi)))
        for r0 in range(lo, hi, side):
            for c0 in range(hi, n, width):
                cores.append((r0, min(r0 + side, hi), c0, min(c0 + width, n)))
        # the columns of clip k over the unchanged rows before it, in runs of consecutive unchanged rows
        unchanged = np.nonzero(~row_of_changed[:lo])[0]
        if len(unchanged):
            breaks = np.nonzero(np.diff(unchanged) != 1)[0]
            run_starts = np.r_[unchanged[0], unchanged[breaks + 1]]
            run_ends = np.r_[unchanged[breaks] + 1, unchanged[-1] + 1]
            for a, b in zip(run_starts, run_ends):
                for r0 in range(int(a), int(b), width):
                    for c0 in range(lo, hi, side):
                        cores.append((r0, min(r0 + width, int(b)), c0, min(c0 + side, hi)))
    return cores


def reused_matches(run_path, plan: UpdatePlan, clip_starts, alignment: bool = False):
    """(rows, cols, D) of the run's matches between two unchanged clips, in the grown corpus's frames, a row group
    at a time (each sorted by row: the clips keep their order); ``alignment``: (rows, cols, θ, x0, z0)."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up
    import pyarrow.parquet as pq  # pyarrow.parquet: ~0.05 s to import, not needed at start-up

    columns = ["clip_a", "frame_a", "clip_b", "frame_b"] + (["theta", "x0", "z0"] if alignment else ["distance"])
    old_count = len(plan.previous["clips"])
    old_to_new = np.full(old_count, -1, dtype=np.int64)
    kept = np.nonzero(plan.old_index >= 0)[0]
    old_to_new[plan.old_index[kept]] = kept
    starts = np.asarray(clip_starts, dtype=np.int64)
    path = os.path.join(os.fspath(run_path), "matches.parquet")
    try:
        file = pq.ParquetFile(path)
        for group in range(file.num_row_groups):  # not iter_batches: its pool kept 2.6 GB of a library's file
            batch = file.read_row_group(group, columns=columns, use_threads=False)
            ca, fa, cb, fb, *values = (batch.column(i).to_numpy() for i in range(len(columns)))
            del batch
            pa.default_memory_pool().release_unused()
            na, nb = old_to_new[ca], old_to_new[cb]
            keep = (na >= 0) & (nb >= 0)
            yield ((starts[na[keep]] + fa[keep]).astype(np.int32), (starts[nb[keep]] + fb[keep]).astype(np.int32),
                   *(v[keep].astype(np.float32) for v in values))
    except OSError as exc:
        raise RunError(f"{path}: cannot read the run's matches to reuse them ({exc})") from exc


class ReusedAlignment:
    """``alignment(rows, cols)`` for the matches files of an update: (θ, x0, z0) of the matches between unchanged
    clips read back from the run's matches.parquet (the same bits the engine gives: a pair's alignment depends on
    its two frames alone), the others' from ``compute``. The matches come in sorted order and the reused ones
    keep their order, so one pass over the old file serves them all; each reused pair is checked to be the one
    the old file holds next."""

    def __init__(self, run_path, plan: UpdatePlan, clip_starts, compute):
        self.compute, self.clip_of = compute, clip_of_frames(clip_starts)
        self.kept = plan.old_index >= 0
        self.old = reused_matches(run_path, plan, clip_starts, alignment=True)
        self.buffer: list[np.ndarray] = [np.zeros(0, np.int32)] * 2 + [np.zeros(0, np.float32)] * 3

    def _take(self, k: int) -> list[np.ndarray]:
        while len(self.buffer[0]) < k:
            more = next(self.old, None)
            if more is None:
                raise RuntimeError("the run's matches.parquet holds fewer reused matches than the update kept")
            self.buffer = [np.concatenate([a, b]) for a, b in zip(self.buffer, more)]
        out = [a[:k] for a in self.buffer]
        self.buffer = [a[k:] for a in self.buffer]
        return out

    def __call__(self, rows, cols):
        reused = self.kept[self.clip_of[rows]] & self.kept[self.clip_of[cols]]
        theta, x0, z0 = (np.empty(len(rows), np.float32) for _ in range(3))
        k = int(np.count_nonzero(reused))
        if k:
            old_rows, old_cols, *values = self._take(k)
            if not (np.array_equal(old_rows, rows[reused]) and np.array_equal(old_cols, cols[reused])):
                raise RuntimeError("an update's reused matches are not the run's, in its order")
            theta[reused], x0[reused], z0[reused] = values
        if k < len(rows):
            new = ~reused
            theta[new], x0[new], z0[new] = self.compute(rows[new], cols[new])
        return theta, x0, z0


__all__ = ["ReusedAlignment", "UpdatePlan", "UpdateRefused", "clip_digests", "cross_cores", "given_options", "plan_update", "read_previous",
           "refuse_differences", "reused_matches", "threshold_kept", "unchanged_run"]
