"""The cuts of a snapped graph: every in-edge of a hub followed by every out-edge, measured on the clips
as written (C0: value, C1: velocity), and the edges to drop when a cut stays over the C1 bound.
"""

from __future__ import annotations

import heapq

import numpy as np

from .. import floor
from ..graph_model import GraphEdges


PAIRS_PER_BATCH = 1 << 14  # cuts computed at once: temporaries are [cuts, 3 frames, joints, 3] float64


def junction_cuts(clips: dict, edges: GraphEdges) -> list[dict]:
    """Every hub's (in-edge, out-edge) cut, on body joints: C0 (the out-edge, rigidly aligned to continue
    from the in-edge, starts where it ended), the velocity change across it Δv = (p₁ − p₀) − (pₙ − pₙ₋₁),
    and its discontinuity: Δv minus the mean of the accelerations on either side (a sampled smooth motion
    changes velocity by its acceleration every frame). Max over joints. ``clips[id]`` holds an edge
    clip's first three and last three frames of joint positions. In edge order, then out-edge order; the
    cuts of one hub are computed together (batched alignments), not one at a time."""
    by_from = {hub: edges.ids[k].tolist() for hub, k in edges.out_edges().items()}  # hub → its out-edges' ids
    values: dict = {}  # in-edge id → (c0, jump, discontinuity) arrays over its hub's out-edges
    for hub, into in edges.in_edges().items():
        if hub not in by_from:
            continue
        outs, ins = by_from[hub], edges.ids[into].tolist()
        q = np.stack([clips[o][:3] for o in outs])  # [O, 3, K, 3] out-edges' first three frames
        step = max(1, PAIRS_PER_BATCH // len(outs))
        for lo in range(0, len(ins), step):
            part = ins[lo:lo + step]
            p_in = np.stack([clips[i][3:] for i in part])[:, None]  # [I, 1, 3, K, 3] frames n−2, n−1, n
            k = p_in.shape[-2]
            target = np.broadcast_to(p_in[:, :, -1], (len(part), len(outs), k, 3))
            moving = np.broadcast_to(q[None, :, 0], (len(part), len(outs), k, 3))
            _, th, x0, z0 = floor.align(target, moving, np.full(k, 1.0 / k))
            p_out = floor.apply_points((th[..., None], x0[..., None], z0[..., None]),
                                       np.broadcast_to(q[None], (len(part),) + q.shape))  # [I, O, 3, K, 3]
            dv = (p_out[:, :, 1] - p_out[:, :, 0]) - (p_in[:, :, 2] - p_in[:, :, 1])
            acc_before = p_in[:, :, 2] - 2 * p_in[:, :, 1] + p_in[:, :, 0]
            acc_after = p_out[:, :, 2] - 2 * p_out[:, :, 1] + p_out[:, :, 0]
            c0 = np.linalg.norm(p_out[:, :, 0] - p_in[:, :, -1], axis=-1).max(axis=-1)
            jump = np.linalg.norm(dv, axis=-1).max(axis=-1)
            disc = np.linalg.norm(dv - 0.5 * (acc_before + acc_after), axis=-1).max(axis=-1)
            for n, i in enumerate(part):
                values[i] = (c0[n], jump[n], disc[n])
    cuts: list[dict] = []
    for eid, hub in zip(edges.ids.tolist(), edges.target.tolist()):
        if eid not in values:
            continue
        c0, jump, disc = (a.tolist() for a in values[eid])
        cuts.extend({"hub": hub, "in_edge": eid, "out_edge": o, "c0": c0[n], "jump": jump[n],
                     "discontinuity": disc[n]} for n, o in enumerate(by_from[hub]))
    return cuts


def junction_checks(cuts: list[dict], height: float, corpus_change: float) -> dict:
    """C0 and C1 over the cuts (junction_cuts), both against bounds: C0 within 1e-4 of the body height,
    C1 (the discontinuity) within the median frame-to-frame velocity change inside the corpus clips."""
    jumps = np.array([c["jump"] for c in cuts])
    discs = np.array([c["discontinuity"] for c in cuts])
    worst_c0 = max((c["c0"] for c in cuts), default=0.0)
    worst = max(cuts, key=lambda c: c["discontinuity"], default=None)
    worst_disc = worst["discontinuity"] if worst else 0.0
    limit = corpus_change
    return {"pairs": len(cuts), "c0_max": worst_c0, "c0_limit": 1e-4 * height, "c0_ok": worst_c0 <= 1e-4 * height,
            "c1_limit": limit, "c1_max_jump": float(jumps.max()) if len(cuts) else 0.0,
            "c1_median_jump": float(np.median(jumps)) if len(cuts) else 0.0,
            "c1_pairs_over_limit": int(np.sum(jumps > limit)),
            "c1_pairs_discontinuity_over_limit": int(np.sum(discs > limit)),
            "c1_max_discontinuity": worst_disc, "c1_ok": worst_disc <= limit,
            "c1_worst_cut": None if worst is None else {"hub": worst["hub"], "in_edge": worst["in_edge"],
                                                        "out_edge": worst["out_edge"],
                                                        "discontinuity": round(worst_disc, 4)}}


def edges_failing_c1(cuts: list[dict], limit: float) -> dict[int, str]:
    """Edges to drop so that every remaining cut is C1 within ``limit``, and why: greedily the edge in
    the most failing cuts (then the largest excess), until none fails. A hub's every in-edge meets its
    every out-edge, so a member whose end cannot be cut C1 into the others goes with its edge. (The edges
    left off every cycle by the drops are snap's to prune: ``snap._failing_edges``.)"""
    failing = [c for c in cuts if c["discontinuity"] > limit]
    cuts_of: dict[int, list[int]] = {}  # edge → its failing cuts not yet gone with a dropped edge, in order
    for k, c in enumerate(failing):
        for eid in {c["in_edge"], c["out_edge"]}:
            cuts_of.setdefault(eid, []).append(k)
    gone = np.zeros(len(failing), dtype=bool)

    def rank(eid):  # (count, excess summed in cut order, as a recount over the failing cuts would, −id), negated
        cuts_of[eid] = alive = [k for k in cuts_of[eid] if not gone[k]]
        excess = 0.0
        for k in alive:
            excess = excess + failing[k]["discontinuity"] - limit
        return (-len(alive), -excess, eid)

    current = {eid: rank(eid) for eid in cuts_of}
    heap = list(current.values())
    heapq.heapify(heap)  # a drop changes the ranks of the edges it shared cuts with: stale entries are skipped
    dropped: dict[int, str] = {}
    while heap:
        entry = heapq.heappop(heap)
        worst = entry[2]
        if current.get(worst) != entry or entry[0] == 0:
            continue
        mine = [k for k in cuts_of[worst] if not gone[k]]
        w = failing[max(mine, key=lambda k: (failing[k]["discontinuity"], -k))]
        dropped[worst] = (f"C1: cut edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}, "
                          f"{w['discontinuity']:.3g} against {limit:.3g}")
        gone[mine] = True
        del current[worst]
        for eid in {e for k in mine for e in (failing[k]["in_edge"], failing[k]["out_edge"])} - {worst}:
            current[eid] = rank(eid)
            heapq.heappush(heap, current[eid])
    return dropped


def failed_checks(checks: dict) -> str | None:
    """One line naming every failed check, its count and worst place; None when all pass."""
    parts = []
    if not checks["c0_ok"]:
        parts.append(f"C0 off by up to {checks['c0_max']:.3g} (limit {checks['c0_limit']:.3g})")
    if not checks["c1_ok"]:
        w = checks["c1_worst_cut"]
        parts.append(f"C1 over its limit at {checks['c1_pairs_discontinuity_over_limit']} of {checks['pairs']} cuts "
                     f"(worst: edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}, "
                     f"{w['discontinuity']:.3g} against {checks['c1_limit']:.3g})")
    if not checks["foot_skate_ok"] or not checks["foot_skate_improved"]:
        w = checks["foot_skate_worst_edge"]
        parts.append(f"foot skate over {checks['foot_skate_limit']:.3g} per frame on {checks['edges_over_skate_limit']} "
                     f"edges (worst: edge {w['edge']}, {w['after']:.3g} after cleanup, {w['before']:.3g} before)")
    return "; ".join(parts) or None
