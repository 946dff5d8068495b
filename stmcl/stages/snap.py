"""Snapping: common poses, C0/C1 displacement maps, foot-plant cleanup (the seed's transitions).

Per hub: the base frame is the medoid; T_k carries member k onto the base (the reference's
closed-form θ, x0, z0); the common pose F_S averages the members brought into the base frame
(motion-root position, joint offsets, orientations as sign-aligned quaternions), and the common
velocity averages their per-frame velocities the same way. Each member is replaced by
T_k⁻¹ × F_S, and its neighbour frame by T_k⁻¹ × (F_S advanced by the common velocity), so any
in-edge continues into any out-edge with matching value and first difference.

Each edge clip gets a displacement map per part (motion-root position, every joint's rotation as
a rotation vector, local translations): a cubic Hermite fade from each end with value and slope
fixed by those two frames, spread over min(1 s, half the edge); edges shorter than two windows
get one cubic through all four end conditions. Foot plants, broken by the maps, are then
enforced by analytic two-bone leg IK (hub frames stay exactly the common pose).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import signal
import time
from dataclasses import dataclass

import numpy as np

from .. import floor
from ..bvh import Motion, as_written, write_bvh
from ..errors import RunError
from ..contacts import ContactModel, find_legs, planted_joints
from ..context import RunContext
from .cuts import edges_failing_c1, junction_cuts, junction_checks
from .footplants import BLEND_FRAMES, clean_feet, foot_skate, plant_shift
from ..graph_model import GraphEdges
from ..inputs import file_sha256
from ..lock import stage_lock
from ..pose import PoseCodec, PoseDelta, PoseParts, apply_floor_transform
from ..run import atomic_write_json, temp_folder
from ..skeleton import forward_kinematics

log = logging.getLogger(__name__)
FADE_SECONDS = 1.0


class SnapError(RunError):
    """A run that cannot be snapped (no graph, a graph.json inconsistent with its run)."""


@dataclass
class CommonPose:
    """A hub's common pose with its common previous and next frames, in the base frame's coordinates.

    prev/next average the members' own neighbour frames (brought into the base frame), so the
    junction of any in-edge and out-edge has the members' mean velocity (next − prev)/2 and their
    mean acceleration — not an extrapolation's, which bends more than real motion does.
    """

    parts: PoseParts  # one frame each
    prev: PoseParts
    next: PoseParts

    @property
    def velocity(self) -> PoseDelta:
        """The members' mean velocity at the hub, per frame: (next − prev) / 2."""
        return self.next.minus(self.prev).times(0.5)

    def placed(self, transform, step: int) -> tuple[PoseParts, PoseParts]:
        """T × F_S and T × its neighbour frame (``step`` +1: next, −1: prev) for transform = (θ, x0, z0)."""
        neighbour = self.next if step > 0 else self.prev
        return apply_floor_transform(self.parts, *transform), apply_floor_transform(neighbour, *transform)

    def to_json(self, names) -> dict:
        p = self.parts
        return {"root_position": p.root_pos[0].round(6).tolist(), "root_rotation_wxyz": p.root_rot[0].round(9).tolist(),
                "local_rotations_wxyz": {n: q.round(9).tolist() for n, q in zip(names, p.local_rot[0])},
                "local_translations": {n: t.round(6).tolist() for n, t in zip(names, p.local_pos[0])}}

    def velocity_json(self, names) -> dict:
        v = self.velocity
        return {"root_position_per_frame": v.root_pos[0].round(6).tolist(),
                "root_angular_per_frame": v.root_rot[0].round(9).tolist(),
                "local_angular_per_frame": {n: w.round(9).tolist() for n, w in zip(names, v.local_rot[0])}}


def common_pose(member_parts: list[PoseParts], member_frames: list[int], transforms) -> CommonPose:
    """Average of the members (each a frame of its clip's parts) and of their neighbours, in the base frame."""
    theta, x0, z0 = (np.array(v, dtype=np.float64) for v in zip(*transforms))
    out = []
    for step in (-1, 0, 1):  # all members placed in one call (each frame's bits as alone), then averaged
        frames = PoseParts.stacked([p.neighbour(t, step) for p, t in zip(member_parts, member_frames)])
        placed = apply_floor_transform(frames, theta, x0, z0)
        out.append(PoseParts.mean([placed.frames(slice(k, k + 1)) for k in range(len(member_parts))]))
    return CommonPose(out[1], out[0], out[2])


# --- displacement maps ---------------------------------------------------------------------

def displacement_weights(n: int, fps: float, window: int):
    """Weights [n+1, 4] of the four end conditions (d(0), d(1), d(n−1), d(n)) for every frame 0..n."""
    t = np.arange(n + 1, dtype=np.float64)
    w = np.zeros((n + 1, 4))
    if n < 3:  # one or two steps: both ends fixed, straight line between
        u = t / max(n, 1)
        w[:, 0], w[:, 3] = 1 - u, u
        return w
    if n < 2 * window:  # short edge: one cubic through the four conditions (Lagrange on nodes 0, 1, n−1, n)
        nodes = np.array([0.0, 1.0, n - 1.0, float(n)])
        for k in range(4):
            others = np.delete(nodes, k)
            w[:, k] = np.prod([(t - o) / (nodes[k] - o) for o in others], axis=0)
        return w
    length = min(n / 2.0, max(FADE_SECONDS * fps, 2.0))

    def hermite(u):  # value 1 at 0 (H0) and unit slope (H1, per unit of u), both fading to 0 at u = 1
        u = np.clip(u, 0.0, 1.0)
        return 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u

    for side, u in ((0, t / length), (1, (n - t) / length)):
        h0, h1 = hermite(u)
        h0_1, h1_1 = hermite(np.array(1.0 / length))
        # d = δ0·H0 + m·H1 with m chosen so that d(1) = δ1: m = (δ1 − δ0·H0(1/L)) / H1(1/L)
        w_value = h0 - h1 * h0_1 / h1_1
        w_next = h1 / h1_1
        if side == 0:
            w[:, 0], w[:, 1] = w_value, w_next
        else:
            w[:, 3], w[:, 2] = w_value, w_next
    return w


def snap_edge(parts: PoseParts, start_targets, end_targets, fps: float, window: int) -> PoseParts:
    """parts over an edge's frames 0..n, displaced so frames 0, 1, n−1, n hit the targets exactly."""
    n = parts.root_pos.shape[0] - 1
    conditions = [start_targets[0].minus(parts.frames(slice(0, 1))),
                  start_targets[1].minus(parts.frames(slice(1, 2))),
                  end_targets[1].minus(parts.frames(slice(n - 1, n))),
                  end_targets[0].minus(parts.frames(slice(n, n + 1)))]
    out = parts.plus(PoseDelta.weighted(displacement_weights(n, fps, window), conditions))
    # the end frames exactly (no round-off from the weights)
    for idx, target in ((0, start_targets[0]), (n, end_targets[0])):
        out.root_pos[idx], out.root_rot[idx] = target.root_pos[0], target.root_rot[0]
        out.local_rot[idx], out.local_pos[idx] = target.local_rot[0], target.local_pos[0]
    return out


# --- the stage -----------------------------------------------------------------------------

class _Snapper:
    """One run's corpus decoded once, its legs and contact model: what snapping each hub and edge needs."""

    def __init__(self, ctx: RunContext):
        corpus = ctx.corpus
        self.ctx, self.corpus, self.fps, self.sk = ctx, corpus, ctx.fps, corpus.skeleton
        self.codec = PoseCodec(self.sk, corpus.motion_root, corpus.position_channels)
        self.model = ContactModel.from_description(ctx.manifest["contacts"], self.sk.names)
        self.legs = find_legs(self.sk, self.model.feet)
        self.height = self.model.body_height
        self._parts: dict[int, PoseParts] = {}

    def clip_parts(self, c: int) -> PoseParts:
        if c not in self._parts:
            self._parts[c] = self.codec.decode(self.corpus.clips[c].motion.values)
        return self._parts[c]

    def positions(self, parts: PoseParts) -> np.ndarray:
        return forward_kinematics(self.sk, self.codec.encode(parts), self.codec.mode)[0]

    def encoded(self, poses: list[PoseParts], apart: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per pose (several frames: a motion; with ``apart``, frames that are poses of their own) its channel
        values, joint positions and global rotations, all in one encode and one FK call: snap's time is in the
        calls, not the arithmetic, and each frame's bits are the same as alone."""
        bounds = np.cumsum([0] + [len(p.root_pos) for p in poses])
        stacked = PoseParts.stacked(poses)
        values = self.codec.encode(stacked, np.arange(bounds[-1]) if apart else bounds[:-1])
        pos, rot = forward_kinematics(self.sk, values, self.codec.mode)
        return [(values[a:b], pos[a:b], rot[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]

    def common_poses(self, hubs: list[dict]) -> tuple[dict, dict, list[dict]]:
        """Per hub its common pose; per (hub, clip, frame) of a member T_k⁻¹ (base frame → member's place);
        and per hub how far the common pose moves its members' joints."""
        starts = self.corpus.clip_starts
        common, transform_of, report = {}, {}, []
        for hub in hubs:
            members = [(m["clip"], m["frame"]) for m in hub["members"]]
            base = starts[hub["medoid"]["clip"]] + hub["medoid"]["frame"]
            frames = np.array([starts[c] + f for c, f in members])
            _, th, x0, z0 = self.ctx.alignments(np.full(len(frames), base), frames)
            trs = [(0.0, 0.0, 0.0) if fr == base else (th[k], x0[k], z0[k]) for k, fr in enumerate(frames)]
            cp = common_pose([self.clip_parts(c) for c, _ in members], [f for _, f in members], trs)
            common[hub["id"]] = cp
            inverse = [floor.invert(tr) for tr in trs]
            for (c, f), inv in zip(members, inverse):
                transform_of[(hub["id"], c, f)] = inv
            # the common pose at every member's place at once (one FK call, not one per member), with its helpers
            at_members = cp.parts.frames(np.zeros(len(members), dtype=np.int64))
            at_members.helper_values = np.concatenate([self.clip_parts(c).helper_values[f:f + 1] for c, f in members])
            placed = self.positions(apply_floor_transform(at_members, *(np.array(v) for v in zip(*inverse))))
            source = np.stack([self.corpus.clips[c].positions[f] for c, f in members])
            moved = float(np.linalg.norm(placed - source, axis=2).max())
            report.append({"hub": hub["id"], "members": len(members), "max_joint_move": round(moved, 4),
                           "max_joint_move_fraction_of_height": round(moved / self.height, 5)})
        return common, transform_of, report

    def snap(self, edges: GraphEdges, common: dict, transform_of: dict) -> list[tuple[np.ndarray, dict]]:
        """Per edge its channel values, snapped to its hubs' common poses and foot-cleaned, and its report row.
        The edges' encodes and FKs are batched (:meth:`encoded`); the rest is per edge."""
        ids, sources, targets, clips, starts, ends_at, _ = edges.as_lists()
        spans = list(zip(sources, targets, clips, starts, ends_at))
        originals = [self.clip_parts(c).frames(slice(s, t + 1)) for _, _, c, s, t in spans]
        raw_pos = [pos for _, pos, _ in self.encoded(originals)]
        planted = [planted_joints(pos, self.legs, self.model, self.fps) for pos in raw_pos]
        ends = [self._hub_ends(span, common, transform_of) for span in spans]  # per edge: (here, neighbour) at each end
        here_pos = self.encoded([PoseParts.stacked([here for here, _ in two]) for two in ends], apart=True)
        snapped = []
        for original, two, (_, heres, _), pos, feet in zip(originals, ends, here_pos, raw_pos, planted):
            start, end = _shifted_to_plants(two, heres, pos, feet)
            snapped.append(snap_edge(original, start, end, self.fps, self.ctx.window))
        displaced = self.encoded(snapped)
        # the hub frames are the common pose exactly: the cleanup leaves them alone
        cleaned = self.encoded([clean_feet(self.codec, parts, self.legs, feet, protect=(0, len(parts.root_pos) - 1),
                                           fk=(pos, rot))
                                for parts, feet, (_, pos, rot) in zip(snapped, planted, displaced)])
        out = []
        for eid, pos, feet, (snapped_values, before, _), (values, after, _) in zip(ids, raw_pos, planted, displaced,
                                                                                   cleaned):
            skate_before, skate_after = foot_skate(before, feet), foot_skate(after, feet)
            fallback = skate_after > skate_before  # the cleanup never makes a clip worse: keep it as displaced
            if fallback:
                values, skate_after = snapped_values, skate_before
            out.append((values, {"edge": eid, "frames": len(values),
                                 "foot_skate_original": round(foot_skate(pos, feet), 4),
                                 "foot_skate_before_cleanup": round(skate_before, 4),
                                 "foot_skate_after_cleanup": round(skate_after, 4),
                                 "cleanup": "fallback: as displaced" if fallback else "applied"}))
        return out

    def _hub_ends(self, span: tuple, common: dict, transform_of: dict) -> list[tuple[PoseParts, PoseParts]]:
        """An edge's hubs' common poses placed at its first and last frame, each with its neighbour frame inside
        the edge, with the clip's helper channels of those frames. ``span``: (from, to, clip, start, end)."""
        source, target, c, s, t = span
        out = []
        for hub_id, frame, direction in ((source, s, +1), (target, t, -1)):
            here, neighbour = common[hub_id].placed(transform_of[(hub_id, c, frame)], direction)  # inside the edge
            out.append((_with_helpers(here, self.clip_parts(c), frame),
                        _with_helpers(neighbour, self.clip_parts(c), frame + direction)))
        return out

    def cut_ends(self, clips: list[np.ndarray]) -> list[np.ndarray]:
        """Each edge clip's cloud joints' positions in its first and last three frames, from its channel values as
        its file holds them (:func:`as_written`: the same bits as reading the file back, without parsing it)."""
        # body joints only: static helpers above the motion root do not move with the body
        ends = as_written(np.concatenate([v[[0, 1, 2, -3, -2, -1]] for v in clips]))  # each frame's FK is its own
        pos = forward_kinematics(self.sk, ends, self.codec.mode)[0][:, self.corpus.cloud_joints]
        return [pos[6 * k:6 * k + 6] for k in range(len(clips))]


def skate_limit_of(height: float, fps: float) -> float:
    """The foot skate bound: 0.5 cm per frame at 30 fps for a 1.7 m body."""
    return 0.5 * (height / 170.0) * (30.0 / fps)


def edges_skating(edge_report: list[dict], limit: float) -> dict[int, str]:
    """Edges whose planted feet still slide more than ``limit`` per frame after the cleanup, and why."""
    return {r["edge"]: (f"foot skate: {r['foot_skate_after_cleanup']:.3g} per frame after cleanup "
                        f"({r['foot_skate_original']:.3g} in the source clip) against {limit:.3g}")
            for r in edge_report if r["foot_skate_after_cleanup"] > limit}


def skate_checks(edge_report: list[dict], height: float, fps: float) -> dict:
    """Foot skate over all edges against its bound (:func:`skate_limit_of`)."""
    skate_limit = skate_limit_of(height, fps)
    after = max((r["foot_skate_after_cleanup"] for r in edge_report), default=0.0)
    before = max((r["foot_skate_before_cleanup"] for r in edge_report), default=0.0)
    per_edge = np.array([r["foot_skate_after_cleanup"] for r in edge_report])
    return {"foot_skate_max_after": after, "foot_skate_max_before": before,
            "foot_skate_median_after": round(float(np.median(per_edge)), 4) if len(per_edge) else 0.0,
            "edges_within_skate_limit": round(float(np.mean(per_edge <= skate_limit)), 4) if len(per_edge) else 1.0,
            "foot_skate_limit": round(skate_limit, 4), "foot_skate_ok": after <= skate_limit,
            "foot_skate_improved": after <= before,
            "edges_over_skate_limit": int(np.sum(per_edge > skate_limit)),
            "foot_skate_worst_edge": max(({"edge": r["edge"], "after": r["foot_skate_after_cleanup"],
                                           "before": r["foot_skate_before_cleanup"]} for r in edge_report),
                                         key=lambda r: r["after"], default=None),
            "edges_cleanup_fallback": sum(r["cleanup"] != "applied" for r in edge_report)}


def _drop_edges(graph: dict, dropped: dict, edges: GraphEdges, corpus_frames: int) -> None:
    """graph.json without the edges snap dropped (and the hubs left without any): listed among the pruned.
    ``edges``: graph.json's edges as read."""
    lost, kept = edges.take(edges.id_mask(dropped)), edges.without(dropped)
    kept_hubs = set(kept.source.tolist()) | set(kept.target.tolist())
    graph["pruned"].setdefault("edges", []).extend(
        {"from_original": a, "to_original": b, "clip": c, "clip_name": name, "start": s, "end": t,
         "reason": dropped[eid], "by": "snap"}
        for eid, a, b, c, s, t, _, name in zip(*lost.as_lists(), lost.extra("clip_name")))
    graph["pruned"]["frames_lost"] = graph["pruned"].get("frames_lost", 0) + int(lost.frames.sum())
    graph["hubs"] = [h for h in graph["hubs"] if h["id"] in kept_hubs]
    graph["edges"] = kept.to_rows()
    graph.setdefault("summary", {}).update({
        "hubs": len(graph["hubs"]), "edges": len(kept),
        "coverage": round(int(kept.frames.sum()) / corpus_frames, 6),
        "self_loops": int(np.sum(kept.source == kept.target)),
        "edges_dropped_by_snap": len(dropped)})


def _failing_edges(cuts: list[dict], edges: GraphEdges, edge_report: list[dict], c1_limit: float,
                   skate_limit: float) -> dict[int, str]:
    """The edges to drop, and why: those whose feet still skate over the bound, then those whose cuts stay over
    the C1 bound (:func:`edges_failing_c1`), then those no longer on a cycle of their component."""
    dropped = edges_skating(edge_report, skate_limit)
    cuts = [c for c in cuts if c["in_edge"] not in dropped and c["out_edge"] not in dropped]
    dropped.update(edges_failing_c1(cuts, c1_limit))
    left = edges.without(dropped)
    core = set(left.strong_core().ids.tolist())
    for eid in left.ids.tolist():
        if eid not in core:
            dropped[eid] = "not in the strongly connected core once the edges failing a check were dropped"
    return dropped


EDGES_PER_TASK = 8  # edges a worker snaps per task: few enough for the progress bar, many enough to amortize


def default_jobs() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


_WORK: tuple | None = None  # (snapper, common, transform_of, folder): what forked workers inherit


def _snap_some(edges: GraphEdges) -> list[tuple[dict, np.ndarray]]:
    """Snap edges into the folder: per edge its report row and its cut ends, measured on the values as the file
    holds them (:meth:`_Snapper.cut_ends`)."""
    assert _WORK is not None  # _snap_edges set it before the first call
    snapper, common, transform_of, folder = _WORK
    snapped = snapper.snap(edges, common, transform_of)
    for values, row in snapped:
        # not fsynced one by one: the folder is synced once, then renamed into place (_write_clips)
        write_bvh(os.path.join(folder, f"{row['edge']}.bvh"), Motion(snapper.sk, 1.0 / snapper.fps, values),
                  fsync=False)
    return [(row, end) for (_, row), end in zip(snapped, snapper.cut_ends([values for values, _ in snapped]))]


def _snap_edges(snapper: _Snapper, edges: GraphEdges, common: dict, transform_of: dict, folder: str,
                jobs: int | None):
    """Every edge snapped (as _snap_some), in edge order; on ``jobs`` processes (forked: the corpus and common
    poses are shared, not copied) where the platform forks and the graph is large enough to gain from it."""
    global _WORK
    jobs = default_jobs() if jobs is None else max(1, int(jobs))
    tasks = [edges.take(slice(k, k + EDGES_PER_TASK)) for k in range(0, len(edges), EDGES_PER_TASK)]
    _WORK = (snapper, common, transform_of, folder)
    try:
        if jobs == 1 or len(tasks) < 2 or "fork" not in multiprocessing.get_all_start_methods():
            for task in tasks:
                yield from _snap_some(task)
            return
        with multiprocessing.get_context("fork").Pool(min(jobs, len(tasks)), initializer=_quiet_worker) as pool:
            for part in pool.imap(_snap_some, tasks):
                yield from part
    finally:
        _WORK = None


def _quiet_worker() -> None:
    """A forked worker ends on the pool's SIGTERM and leaves Ctrl-C to the parent: the command's own handlers,
    inherited by the fork, printed a traceback from every worker when the pool closed."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _write_clips(snapper: _Snapper, edges: GraphEdges, common: dict, transform_of: dict, keep_failing_cuts: bool,
                 progress, jobs: int | None = None) -> tuple[list, list, dict, dict]:
    """Every edge snapped into RUN/clips/<id>.bvh (all or none: a partial folder renamed when complete),
    measured at its cuts on the files as written; edges whose cuts stay over the C1 bound are dropped."""
    run_path, fps = snapper.ctx.path, snapper.fps
    tmp_dir = temp_folder(".clips-partial-", run_path)
    try:
        edge_report, written, ends = [], [], {}
        done = _snap_edges(snapper, edges, common, transform_of, tmp_dir, jobs)
        for row, end in (progress(done, len(edges)) if progress else done):
            written.append({"id": row["edge"], "file": f"clips/{row['edge']}.bvh", "frames": row["frames"],
                            "sha256": file_sha256(os.path.join(tmp_dir, f"{row['edge']}.bvh"))})
            edge_report.append(row)
            ends[row["edge"]] = end
        limit = snapper.corpus.median_velocity_change()
        cuts = junction_cuts(ends, edges)
        dropped = {} if keep_failing_cuts else _failing_edges(cuts, edges, edge_report, limit,
                                                              skate_limit_of(snapper.height, fps))
        if dropped and len(dropped) == len(edges):
            raise SnapError(f"no edge of {run_path}/graph.json passes the checks (the first: "
                            f"{next(iter(dropped.values()))}); rerun with --keep-failing-cuts to keep them")
        if dropped:
            cuts = [c for c in cuts if c["in_edge"] not in dropped and c["out_edge"] not in dropped]
            written = [w for w in written if w["id"] not in dropped]
            edge_report = [r for r in edge_report if r["edge"] not in dropped]
            for eid in dropped:
                os.remove(os.path.join(tmp_dir, f"{eid}.bvh"))
        checks = junction_checks(cuts, snapper.height, limit)
        checks["edges_dropped_for_c1"] = sum(1 for why in dropped.values() if why.startswith("C1"))
        checks["edges_dropped_for_foot_skate"] = sum(1 for why in dropped.values() if why.startswith("foot skate"))
        checks["edges_dropped_off_the_core"] = (len(dropped) - checks["edges_dropped_for_c1"]
                                                - checks["edges_dropped_for_foot_skate"])
        checks.update(skate_checks(edge_report, snapper.height, fps))
        checks["ok"] = bool(checks["c0_ok"] and checks["c1_ok"] and checks["foot_skate_ok"]
                            and checks["foot_skate_improved"])
        os.sync()  # every clip on disk before the folder appears: one flush, not one fsync per clip
        final = os.path.join(run_path, "clips")
        if os.path.isdir(final):
            shutil.rmtree(final)
        os.replace(tmp_dir, final)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    return written, edge_report, dropped, checks


def run_snap(run, command: str = "", progress=None, keep_failing_cuts: bool = False, jobs: int | None = None) -> dict:
    """Snap every kept edge of RUN's graph (a folder or a RunContext); write RUN/clips/<id>.bvh and extend
    graph.json atomically; ``jobs`` processes snap the edges (default: the CPUs this process may use; the
    files are the same for any number).

    Edges in cuts that stay over the C1 bound are dropped from the graph (edges_failing_c1), unless
    ``keep_failing_cuts``: then the check fails, loudly."""
    t0 = time.perf_counter()
    run_path = run.path if isinstance(run, RunContext) else os.fspath(run)
    with stage_lock(run_path, command or "stmcl snap"):  # no other stage writes RUN meanwhile
        ctx = RunContext.of(run)
        graph = ctx.graph()
        edges = GraphEdges.from_rows(graph["edges"])
        snapper = _Snapper(ctx)
        common, transform_of, hub_report = snapper.common_poses(graph["hubs"])
        written, edge_report, dropped, checks = _write_clips(snapper, edges, common, transform_of, keep_failing_cuts,
                                                             progress, jobs)
        if dropped:
            _drop_edges(graph, dropped, edges, ctx.corpus.frames)
        names = snapper.sk.names
        for hub in graph["hubs"]:
            hub["common_pose"] = common[hub["id"]].to_json(names)
            hub["common_velocity"] = common[hub["id"]].velocity_json(names)
        dropped_list = [{"edge": eid, "reason": why} for eid, why in dropped.items()]
        graph["snap"] = {"clips": "clips", "edges": written, "command": command, "checks": checks,
                         "dropped_edges": dropped_list, "fade_seconds": FADE_SECONDS, "blend_frames": BLEND_FRAMES}
        atomic_write_json(ctx.file("graph.json"), graph)
    kept = {g["id"] for g in graph["hubs"]}
    return {"hubs": [h for h in hub_report if h["hub"] in kept], "edges": edge_report, "checks": checks,
            "clips": len(written), "dropped_edges": dropped_list,
            "graph": {"hubs": len(graph["hubs"]), "edges": len(graph["edges"]),
                      "coverage": graph.get("summary", {}).get("coverage")},
            "seconds": round(time.perf_counter() - t0, 3)}


def _shifted_to_plants(ends: list, here_positions: np.ndarray, positions: np.ndarray, planted: dict) -> list[tuple]:
    """An edge's two ends (here, neighbour), each slid on the floor so that the feet its hub plants (at its frame
    and the two next to it inside the edge) stay where the clip has them (:func:`plant_shift`).
    ``here_positions``: the two common poses' joint positions; ``positions``: the clip's over the edge."""
    n = len(positions) - 1
    out = []
    nearby = (slice(0, 3), slice(max(n - 2, 0), n + 1))
    for (here, neighbour), here_at, k, near in zip(ends, here_positions, (0, n), nearby):
        shift = plant_shift(here_at, positions[k], {side: {j: bool(m[near].any()) for j, m in joints.items()}
                                                    for side, joints in planted.items()})
        out.append(tuple(apply_floor_transform(p, 0.0, shift[0], shift[1]) for p in (here, neighbour)))
    return out


def _with_helpers(one: PoseParts, clip: PoseParts, frame: int) -> PoseParts:
    """A one-frame pose that keeps the helper channels of the given frame of its clip."""
    out = one.copy()
    out.helper_values = clip.helper_values[frame:frame + 1].copy()
    return out


__all__ = ["CommonPose", "FADE_SECONDS", "SnapError", "common_pose", "default_jobs", "displacement_weights", "run_snap",
           "skate_checks", "snap_edge"]
