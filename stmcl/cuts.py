"""The cuts of a snapped graph: every in-edge of a hub followed by every out-edge, measured on the clips
as written (C0: value, C1: velocity), and the edges to drop when a cut stays over the C1 bound.
"""

from __future__ import annotations

import numpy as np

from . import floor


def junction_cuts(clips: dict, edges: list) -> list[dict]:
    """Every hub's (in-edge, out-edge) cut, on body joints: C0 (the out-edge, rigidly aligned to continue
    from the in-edge, starts where it ended), the velocity change across it Δv = (p₁ − p₀) − (pₙ − pₙ₋₁),
    and its discontinuity: Δv minus the mean of the accelerations on either side (a sampled smooth motion
    changes velocity by its acceleration every frame). Max over joints. ``clips[id]`` holds an edge
    clip's first three and last three frames of joint positions."""

    by_from = {}
    for e in edges:
        by_from.setdefault(e["from"], []).append(e["id"])
    cuts = []
    for e in edges:
        p_in = clips[e["id"]][3:]  # frames n−2, n−1, n
        for o in by_from.get(e["to"], []):
            th, x0, z0 = floor.align_frames(p_in[-1], clips[o][0])
            p_out = floor.apply_points((np.full(3, th), np.full(3, x0), np.full(3, z0)), clips[o][:3])
            dv = (p_out[1] - p_out[0]) - (p_in[2] - p_in[1])
            acc_before = p_in[2] - 2 * p_in[1] + p_in[0]
            acc_after = p_out[2] - 2 * p_out[1] + p_out[0]
            cuts.append({"hub": e["to"], "in_edge": e["id"], "out_edge": o,
                         "c0": float(np.linalg.norm(p_out[0] - p_in[-1], axis=1).max()),
                         "jump": float(np.linalg.norm(dv, axis=1).max()),
                         "discontinuity": float(np.linalg.norm(dv - 0.5 * (acc_before + acc_after), axis=1).max())})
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


def edges_failing_c1(cuts: list[dict], edges: list, limit: float) -> dict[int, str]:
    """Edges to drop so that every remaining cut is C1 within ``limit``, and why: greedily the edge in
    the most failing cuts (then the largest excess), until none fails; then those no longer on a cycle
    (the graph is pruned again to its largest strongly connected part). A hub's every in-edge meets its
    every out-edge, so a member whose end cannot be cut C1 into the others goes with its edge."""
    from .graph import core_edges

    failing = [c for c in cuts if c["discontinuity"] > limit]
    dropped: dict[int, str] = {}
    while failing:
        count, excess = {}, {}
        for c in failing:
            for eid in {c["in_edge"], c["out_edge"]}:
                count[eid] = count.get(eid, 0) + 1
                excess[eid] = excess.get(eid, 0.0) + c["discontinuity"] - limit
        worst = max(count, key=lambda eid: (count[eid], excess[eid], -eid))
        w = max((c for c in failing if worst in (c["in_edge"], c["out_edge"])), key=lambda c: c["discontinuity"])
        dropped[worst] = (f"C1: cut edge {w['in_edge']} into edge {w['out_edge']} at hub {w['hub']}, "
                          f"{w['discontinuity']:.3g} against {limit:.3g}")
        failing = [c for c in failing if worst not in (c["in_edge"], c["out_edge"])]
    if dropped:
        left = [e for e in edges if e["id"] not in dropped]
        core = {e["id"] for e in core_edges(left)}
        for e in left:
            if e["id"] not in core:
                dropped[e["id"]] = "not in the strongly connected core once the edges failing C1 were dropped"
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
