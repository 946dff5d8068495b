"""Tests of ``stmcl graph RUN``: hubs, edges, pruning, hand-picked hubs, suggestions, bad input.

One bandai-namco match run (--threshold q0.01) is shared by the module and copied for every test
that writes into it; a tiny synthetic corpus whose recurring poses are known by construction
checks that the hubs are those poses.
"""

from __future__ import annotations

import collections
import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import locomotion_match, run_ok, stmcl





def read_graph(run) -> dict:
    return json.loads((Path(run) / "graph.json").read_text())


def copy_run(src, dst) -> Path:
    """A copy of a match run without any graph outputs (the distance images are not needed)."""
    dst = Path(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("distances", "graph.json", "graph.png", "*.tmp*"))
    return dst


# --- the synthetic corpus -------------------------------------------------------------------
#
# A tiny skeleton: a root with 6 channels and 10 joints with 3 rotation channels. Rotations of
# a joint matter to the point cloud only when it has a child joint (End Sites are not cloud
# points), so the key poses are set on the five joints that carry children: Spine, both arms,
# both upper legs. The feet are named LeftFoot/RightFoot so that `stmcl match` finds them.

ROOT_CHANNELS = ["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"]
ROT_CHANNELS = ["Yrotation", "Xrotation", "Zrotation"]
BONES = [("Hips", None, (0, 0, 0)), ("Spine", "Hips", (0, 20, 0)), ("Head", "Spine", (0, 25, 0)),
         ("LeftArm", "Spine", (15, 20, 0)), ("LeftHand", "LeftArm", (25, 0, 0)),
         ("RightArm", "Spine", (-15, 20, 0)), ("RightHand", "RightArm", (-25, 0, 0)),
         ("LeftUpLeg", "Hips", (8, -5, 0)), ("LeftFoot", "LeftUpLeg", (0, -45, 0)),
         ("RightUpLeg", "Hips", (-8, -5, 0)), ("RightFoot", "RightUpLeg", (0, -45, 0))]
ANIMATED = ["Spine", "LeftArm", "RightArm", "LeftUpLeg", "RightUpLeg"]
HIP_HEIGHT = 50.0  # plus the pose's own offset (the sixth row of a pose), so that the root moves in every clip
FPS = 30

# Key-pose orders per clip. A, B, C and D recur in at least 3 clips each; E occurs twice only
# (two members < --min-members 3), so it must not become a hub. Every clip starts and ends with a
# transition from/to a pose of its own, so that each key pose sits inside its clip (full window).
SEQUENCES = ["ABCA", "BDAB", "CADC", "DBCD", "ACEBD", "BEAC"]
RECURRING = {"A", "B", "C", "D"}


def synthetic_skeleton():
    from stmcl.bvh import Joint, Skeleton

    joints, index = [], {}
    parents = {p for _, p, _ in BONES if p}
    for name, parent, off in BONES:
        index[name] = len(joints)
        joints.append(Joint(name, index[parent] if parent else -1, np.array(off, dtype=np.float64),
                            list(ROOT_CHANNELS if parent is None else ROT_CHANNELS)))
        if name not in parents:
            end = np.array((0.0, -4.0, 8.0) if "Foot" in name else (0.0, 8.0, 0.0) if name == "Head" else
                           (8.0 if "Left" in name else -8.0, 0.0, 0.0))
            joints.append(Joint(name + "_End", index[name], end, [], True))
    return Skeleton(joints)


def synthetic_corpus(folder: Path):
    """Write the clips of SEQUENCES; return {clip name: [(key pose, frame), ...]} by construction.

    Between two poses X → Y the joint angles follow X + (Y - X)·e(s) + sin²(πs)·R with the cosine
    ease e(s) = (1 - cos πs)/2 over s ∈ [0, 1] (20-30 frames) and R a random detour of its own
    per transition: both terms have zero slope at the ends, so the frames next to a key pose stay
    close to it whatever the approach, while the middle of a transition never recurs (without R,
    the mid-frames of X → Y in one clip would match those of X → Y or Y → X in another and make
    hubs of their own). Each key pose is held for exactly one frame.
    """
    from stmcl.bvh import Motion, write_bvh

    rng = np.random.default_rng(7)
    skeleton = synthetic_skeleton()
    dof = (len(ANIMATED) + 1, 3)  # rows: the animated joints' Y X Z angles, then the hip height offset (row 5, col 0)
    keys = {k: rng.uniform(-75, 75, dof) for k in "ABCDE"}
    joint_slot = {j.name: n for n, j in enumerate(skeleton.joints)}
    slices = skeleton.channel_slices()
    truth = {}
    folder.mkdir(parents=True, exist_ok=True)
    for c, seq in enumerate(SEQUENCES):
        poses = [rng.uniform(-75, 75, dof)] + [keys[k] for k in seq] + [rng.uniform(-75, 75, dof)]
        frames, marks = [poses[0][None]], []
        for n, (x, y) in enumerate(zip(poses[:-1], poses[1:])):
            length = int(rng.integers(24, 31))
            s = np.arange(1, length + 1) / length
            detour = rng.uniform(-60, 60, dof)
            ease = (1 - np.cos(np.pi * s)) / 2
            frames.append(x + (y - x) * ease[:, None, None] + (np.sin(np.pi * s) ** 2)[:, None, None] * detour)
            if n < len(seq):
                marks.append((seq[n], sum(len(f) for f in frames) - 1))
        angles = np.concatenate(frames)  # [F, joints, 3] in Y X Z order
        values = np.zeros((len(angles), skeleton.channel_count))
        heading = 360.0 * c / len(SEQUENCES) + 17.0  # a different root position and heading per clip
        values[:, 0:3] = (100.0 * math.cos(c), HIP_HEIGHT, 80.0 * math.sin(1.7 * c))
        values[:, 1] += angles[:, len(ANIMATED), 0] / 10  # ±7.5 length units
        values[:, 3] = heading
        for j, name in enumerate(ANIMATED):
            values[:, slices[joint_slot[name]]] = angles[:, j]
        name = f"clip{c}_{seq}"
        write_bvh(folder / f"{name}.bvh", Motion(skeleton, 1.0 / FPS, values))
        truth[name] = marks
    return truth


# --- shared runs ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bandai_match(tmp_path_factory):
    """One match run of the locomotion corpus (no distance images: the graph stage does not read them)."""
    return locomotion_match(tmp_path_factory.mktemp("bandai"))


@pytest.fixture(scope="module")
def bandai_graph(bandai_match, tmp_path_factory):
    """(run folder, graph.json, --json summary) of the default graph of a copy of the match run."""
    run = copy_run(bandai_match, tmp_path_factory.mktemp("graph") / "RUN")
    p = run_ok("graph", run, "--json")
    graph = read_graph(run)
    print(f"\nbandai graph: {json.dumps(graph['summary'])}; pruned {len(graph['pruned']['hubs'])} hubs, "
          f"{len(graph['pruned']['edges'])} edges, {graph['pruned']['frames_lost']} frames")
    return run, graph, json.loads(p.stdout)


@pytest.fixture(scope="module")
def manifest(bandai_match):
    return json.loads((bandai_match / "manifest.json").read_text())


def all_hubs(graph) -> list[dict]:
    """Kept and pruned hubs, each with its original id (kept hubs keep their order when renumbered)."""
    pruned_ids = {h["original_id"] for h in graph["pruned"]["hubs"]}
    total = len(graph["hubs"]) + len(pruned_ids)
    kept_ids = [i for i in range(total) if i not in pruned_ids]
    assert len(kept_ids) == len(graph["hubs"])
    out = [dict(h, original_id=o) for h, o in zip(graph["hubs"], kept_ids)]
    return out + list(graph["pruned"]["hubs"])


def member_set(hub) -> set:
    return {(m["clip"], m["frame"]) for m in hub["members"]}


# --- 1. the bandai graph --------------------------------------------------------------------

def test_edges_run_from_member_to_member(bandai_graph, manifest):
    run, graph, _ = bandai_graph
    fps = manifest["fps"]
    members = {h["id"]: member_set(h) for h in graph["hubs"]}
    assert graph["edges"], "no edges"
    assert [e["id"] for e in graph["edges"]] == list(range(len(graph["edges"])))
    assert [h["id"] for h in graph["hubs"]] == list(range(len(graph["hubs"])))
    for e in graph["edges"]:
        assert (e["clip"], e["start"]) in members[e["from"]], e
        assert (e["clip"], e["end"]) in members[e["to"]], e
        assert 0 <= e["start"] < e["end"] < manifest["clips"][e["clip"]]["frames"], e
        assert e["seconds"] == pytest.approx((e["end"] - e["start"]) / fps, abs=1e-6), e
    assert (run / "graph.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_edges_are_exactly_consecutive_hub_frames(bandai_graph):
    """All hubs (kept + pruned): consecutive hub frames along a clip are exactly the edges (kept + pruned)."""
    _, graph, _ = bandai_graph
    hubs = all_hubs(graph)
    owner = {}
    for h in hubs:
        for key in member_set(h):
            owner[key] = h["original_id"]
    per_clip = collections.defaultdict(list)
    for clip, frame in owner:
        per_clip[clip].append(frame)
    want = set()
    for clip, frames in per_clip.items():
        frames.sort()
        want |= {(clip, a, b, owner[(clip, a)], owner[(clip, b)]) for a, b in zip(frames, frames[1:])}
    kept_original = {h["id"]: h["original_id"] for h in hubs[:len(graph["hubs"])]}
    got = [(e["clip"], e["start"], e["end"], kept_original[e["from"]], kept_original[e["to"]]) for e in graph["edges"]]
    got += [(e["clip"], e["start"], e["end"], e["from_original"], e["to_original"]) for e in graph["pruned"]["edges"]]
    assert len(got) == len(set(got)), "an edge listed twice"
    assert set(got) == want
    # kept hubs only: no kept-hub frame lies strictly inside a kept edge of its clip
    kept_frames = collections.defaultdict(list)
    for h in graph["hubs"]:
        for clip, frame in member_set(h):
            kept_frames[clip].append(frame)
    for e in graph["edges"]:
        inside = [f for f in kept_frames[e["clip"]] if e["start"] < f < e["end"]]
        assert not inside, (e, inside)
    # pruned edges touch a pruned hub; kept edges join kept hubs
    pruned_ids = {h["original_id"] for h in graph["pruned"]["hubs"]}
    for e in graph["pruned"]["edges"]:
        # or it leads from one kept component into another: on no cycle
        assert (e["from_original"] in pruned_ids or e["to_original"] in pruned_ids
                or e["reason"] in ("between components", "too long")), e


def reachable(start, adjacency) -> set:
    seen, queue = {start}, collections.deque([start])
    while queue:
        for nxt in adjacency[queue.popleft()]:
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return seen


def test_kept_graph_is_strongly_connected(bandai_graph):
    """Each kept component is strongly connected on its own, and no edge joins two of them."""
    _, graph, _ = bandai_graph
    ids = {h["id"] for h in graph["hubs"]}
    component = {h["id"]: h["component"] for h in graph["hubs"]}
    assert set(component.values()) == set(graph["parameters"]["components_kept"])
    for kept in graph["parameters"]["components_kept"]:
        hubs = {h for h, c in component.items() if c == kept}
        forward, backward = collections.defaultdict(set), collections.defaultdict(set)
        for e in graph["edges"]:
            assert e["from"] in ids and e["to"] in ids, e
            assert component[e["from"]] == component[e["to"]] == e["component"], e
            if e["component"] == kept:
                forward[e["from"]].add(e["to"])
                backward[e["to"]].add(e["from"])
        start = min(hubs)
        assert reachable(start, forward) == hubs
        assert reachable(start, backward) == hubs
    assert len(graph["hubs"]) >= 2


def test_hub_frames_are_disjoint_and_respect_the_min_gap(bandai_graph, manifest):
    _, graph, _ = bandai_graph
    gap = graph["parameters"]["min_gap"]
    assert gap == manifest["min_gap"]
    seen = collections.Counter()
    for h in all_hubs(graph):
        frames = [(m["clip"], m["frame"]) for m in h["members"]]
        assert len(frames) == len(set(frames)), h["original_id"]
        seen.update(frames)
        assert {"clip": h["medoid"]["clip"], "frame": h["medoid"]["frame"]} in \
            [{"clip": c, "frame": f} for c, f in frames], "the medoid is not a member"
        per_clip = collections.defaultdict(list)
        for c, f in frames:
            per_clip[c].append(f)
        for c, fs in per_clip.items():
            fs.sort()
            assert all(b - a >= gap for a, b in zip(fs, fs[1:])), (h["original_id"], c, fs)
        # --min-members holds for the greedy hubs; a hub added inside a too-long edge joins two clips
        assert len(frames) >= (2 if h["splits_long_edge"] else graph["parameters"]["min_members"])
        for m in h["members"]:
            assert m["contacts"] in ("LR", "L-", "-R", "--"), m
    twice = [k for k, n in seen.items() if n > 1]
    assert not twice, f"frames in two hubs: {twice[:5]}"
    # every hub frame was taken out of the candidates with its neighbourhood: hub frames of
    # different hubs in one clip lie at least the min gap apart too
    per_clip = collections.defaultdict(list)
    for c, f in seen:
        per_clip[c].append(f)
    for c, fs in per_clip.items():
        fs.sort()
        assert all(b - a >= gap for a, b in zip(fs, fs[1:])), (c, fs)


def test_members_lie_within_T_of_the_medoid_unless_keep_outliers(bandai_graph, bandai_match, tmp_path):
    _, graph, _ = bandai_graph
    T = graph["parameters"]["threshold"]
    hubs = all_hubs(graph)
    assert max(m["distance_to_medoid"] for h in hubs for m in h["members"]) <= T
    for h in hubs:
        medoid = [m for m in h["members"] if (m["clip"], m["frame"]) == (h["medoid"]["clip"], h["medoid"]["frame"])]
        assert medoid and medoid[0]["distance_to_medoid"] == pytest.approx(0, abs=1e-3)
        for o in h["outliers"]:
            assert o["reason"] in ("distance", "motion") and o["kept"] is False
            assert o["reason"] == "motion" or o["distance_to_medoid"] > T
            assert (o["clip"], o["frame"]) not in member_set(h)
    dropped = sum(len(h["outliers"]) for h in hubs)
    assert graph["summary"]["outliers_dropped"] == dropped

    run = copy_run(bandai_match, tmp_path / "RUN")
    run_ok("graph", run, "--keep-outliers")
    kept = read_graph(run)
    assert kept["parameters"]["keep_outliers"] is True
    khubs = all_hubs(kept)
    over = [(h["original_id"], m) for h in khubs for m in h["members"] if m["distance_to_medoid"] > T]
    reported = [(h["original_id"], o) for h in khubs for o in h["outliers"]]
    assert all(o["kept"] is True for _, o in reported)
    if dropped:  # the same corpus keeps its far members now, and says so
        assert reported and over
    for hid, m in over:
        h = next(x for x in khubs if x["original_id"] == hid)
        assert any((o["clip"], o["frame"]) == (m["clip"], m["frame"]) for o in h["outliers"])
    assert kept["summary"]["outliers_dropped"] == 0


def test_summary_and_coverage(bandai_graph, manifest):
    _, graph, printed = bandai_graph
    s = graph["summary"]
    edges = graph["edges"]
    frames = manifest["counts"]["frames"]
    assert s["hubs"] == len(graph["hubs"]) and s["edges"] == len(edges)
    assert s["coverage"] == pytest.approx(sum(e["end"] - e["start"] for e in edges) / frames, abs=1e-6)
    assert 0 < s["coverage"] <= 1
    secs = np.array([e["seconds"] for e in edges])
    assert s["edge_seconds"]["min"] == pytest.approx(secs.min(), abs=1e-4)
    assert s["edge_seconds"]["median"] == pytest.approx(np.median(secs), abs=1e-4)
    assert s["edge_seconds"]["max"] == pytest.approx(secs.max(), abs=1e-4)
    assert s["self_loops"] == sum(1 for e in edges if e["from"] == e["to"])
    # a self-loop shorter than a step is not a choice (issue 13): the step from the feet, 0.4–0.7 s for gaits
    assert 0.4 <= s["step_seconds"] <= 0.7 and s["step_seconds_from"] == "median time between foot strikes", s
    short = [e for e in edges if e["from"] == e["to"] and e["seconds"] < s["step_seconds"]]
    assert s["self_loops_shorter_than_a_step"] == len(short)
    choices = [sum(1 for e in edges if e["from"] == h["id"] and e not in short) for h in graph["hubs"]]
    c = s["choices_per_hub"]
    assert (c["min"], c["median"], c["max"]) == (min(choices), float(np.median(choices)), max(choices))
    assert c["hubs_without_choice"] == sum(1 for n in choices if n <= 1)
    assert graph["pruned"]["frames_lost"] == sum(e["end"] - e["start"] for e in graph["pruned"]["edges"])
    for key in ("hubs", "edges", "coverage", "edge_seconds"):
        assert printed[key] == s[key]
    assert printed["pruned"] == {"hubs": len(graph["pruned"]["hubs"]), "edges": len(graph["pruned"]["edges"]),
                                 "frames_lost": graph["pruned"]["frames_lost"]}
    p = graph["parameters"]
    assert (p["min_members"], p["max_hubs"], p["hubs_file"], p["hubs_only"], p["keep_outliers"]) == \
        (3, None, None, False, False)
    assert p["threshold"] == manifest["threshold"]["value"] and p["fps"] == manifest["fps"]


def _comparable(graph):
    g = json.loads(json.dumps(graph))
    g.pop("command", None)
    g["summary"].pop("seconds", None)
    return g


def test_deterministic(bandai_graph, bandai_match, tmp_path):
    _, graph, _ = bandai_graph
    run = copy_run(bandai_match, tmp_path / "RUN")
    run_ok("graph", run, "--json")
    assert _comparable(read_graph(run)) == _comparable(graph)


def test_max_hubs(bandai_graph, bandai_match, tmp_path):
    """--max-hubs 4: at most 4 hubs before pruning, the same first hubs as without the limit."""
    _, graph, _ = bandai_graph
    run = copy_run(bandai_match, tmp_path / "RUN")
    p = stmcl("graph", run, "--max-hubs", "4")
    if p.returncode == 2:  # four hubs may form no cycle: then the message says so
        assert "prunes to nothing" in p.stderr and "Traceback" not in p.stderr
        return
    assert p.returncode == 0, p.stderr
    g = read_graph(run)
    hubs = all_hubs(g)
    assert len(hubs) <= 4
    full = {h["original_id"]: member_set(h) for h in all_hubs(graph)}
    for h in hubs:
        assert member_set(h) == full[h["original_id"]]


# --- 2. hand-picked hubs, 3. suggestions ----------------------------------------------------

@pytest.fixture(scope="module")
def suggestions(bandai_match):
    return json.loads(run_ok("graph", bandai_match, "--suggest", "6", "--json").stdout)["suggestions"]


def test_suggest_rows_sorted(bandai_match, suggestions, manifest):
    assert len(suggestions) == 6
    keys = [(s["clips_covered"], s["members"]) for s in suggestions]
    assert keys == sorted(keys, reverse=True)
    names = [c["name"] for c in manifest["clips"]]
    for s in suggestions:
        assert names[s["clip_index"]] == s["clip"]
        assert 0 <= s["frame"] < manifest["clips"][s["clip_index"]]["frames"]
        assert s["time"] == pytest.approx(s["frame"] / manifest["fps"], abs=1e-3)
        assert 1 <= s["clips_covered"] <= s["members"]
    assert not (bandai_match / "graph.json").exists(), "--suggest must not build"
    plain = run_ok("graph", bandai_match, "--suggest", "4").stdout.strip().splitlines()
    assert len(plain) == 1 + 4 and "members" in plain[0]
    for line, s in zip(plain[1:], suggestions):
        assert line.split()[0] == s["clip"] and int(line.split()[1]) == s["frame"]


def test_hand_picked_hubs(bandai_match, suggestions, tmp_path):
    a, b = suggestions[1], suggestions[2]  # one by frame, one by time
    hubs_file = tmp_path / "hubs.json"
    hubs_file.write_text(json.dumps([{"clip": a["clip"], "frame": a["frame"]},
                                     {"clip": b["clip"], "time": b["time"]}]))
    picked = [(a["clip_index"], a["frame"]), (b["clip_index"], b["frame"])]

    run = copy_run(bandai_match, tmp_path / "RUN")
    run_ok("graph", run, "--hubs", hubs_file)
    g = read_graph(run)
    hubs = all_hubs(g)
    by_hand = [h for h in hubs if h["by_hand"]]
    assert len(by_hand) == 2
    for pose, h in zip(picked, sorted(by_hand, key=lambda h: h["original_id"])):
        assert (h["seed"]["clip"], h["seed"]["frame"]) == pose
        assert pose in member_set(h) or pose == (h["medoid"]["clip"], h["medoid"]["frame"])
    assert len(hubs) > 2, "automatic hubs should follow the hand-picked ones without --hubs-only"
    assert g["parameters"]["hubs_file"] == str(hubs_file)

    run2 = copy_run(bandai_match, tmp_path / "RUN2")
    p = stmcl("graph", run2, "--hubs", hubs_file, "--hubs-only", "--json")
    if p.returncode == 2:
        assert "prunes to nothing" in p.stderr and "Traceback" not in p.stderr
        assert not (run2 / "graph.json").exists()
        return
    assert p.returncode == 0, p.stderr
    g2 = read_graph(run2)
    hubs2 = all_hubs(g2)
    assert len(hubs2) <= 2 and all(h["by_hand"] for h in hubs2)
    assert {(h["seed"]["clip"], h["seed"]["frame"]) for h in hubs2} == set(picked)
    assert json.loads(p.stdout)["hubs"] == len(g2["hubs"]) <= 2


# --- 4. synthetic corpus with known recurring poses ------------------------------------------

# Measured on this corpus (seed 7, window half 2): two occurrences of one key pose are at most
# D ≈ 4.9 apart, two distinct key poses at least D ≈ 560, and any pair of frames closer than
# D ≈ 7.3 lies within 3 frames of one key pose (≈ 12.6 for 4 frames). T = 6 thus makes every
# occurrence of a key pose a match of every other, and nothing else.
SYN_THRESHOLD = "6"


@pytest.fixture(scope="module")
def synthetic_graph(tmp_path_factory):
    base = tmp_path_factory.mktemp("synthetic")
    truth = synthetic_corpus(base / "clips")
    run = base / "RUN"
    # --no-same-contacts: the key poses put the feet at arbitrary heights; --window-half 2 keeps the
    # window (5 frames) well inside the 24-30 frame transitions; no images needed
    run_ok("match", base / "clips", "--threshold", SYN_THRESHOLD, "-o", run, "--no-same-contacts",
           "--window-half", "2", "--images", "none")
    # the greedy hubs alone (--max-edge-seconds inf); test_long_edges_split_at_key_poses adds the splitting
    run_ok("graph", run, "--min-members", "3", "--max-edge-seconds", "inf")
    return run, truth, read_graph(run), json.loads((run / "manifest.json").read_text())


def test_long_edges_split_at_key_poses(synthetic_graph, tmp_path):
    """--max-edge-seconds 2 (the default): the greedy hubs stay; edges longer than 2 s get hubs inside them at
    key poses (E, with two occurrences, joins its two clips), or are dropped; every kept edge is ≤ 2 s."""
    run, truth, greedy, manifest = synthetic_graph
    names = [c["name"] for c in manifest["clips"]]
    fps = manifest["fps"]
    assert max(e["end"] - e["start"] for e in greedy["edges"] + greedy["pruned"]["edges"]) / fps > 2, \
        "the synthetic corpus should have edges over 2 s to split"
    other = copy_run(run, tmp_path / "RUN")
    run_ok("graph", other, "--min-members", "3")
    g = read_graph(other)
    s = g["summary"]
    assert s["hubs_added_for_long_edges"] > 0
    assert max(e["seconds"] for e in g["edges"]) <= 2.0 + 1e-9
    assert s["longest_edge"]["seconds"] == pytest.approx(max(e["seconds"] for e in g["edges"]), abs=1e-4)
    assert s["long_edges_dropped"] == sum(1 for e in g["pruned"]["edges"] if e["reason"] == "too long")
    assert all((e["end"] - e["start"]) / fps > 2 for e in g["pruned"]["edges"] if e["reason"] == "too long")
    hubs = all_hubs(g)
    assert sum(h["splits_long_edge"] for h in hubs) == s["hubs_added_for_long_edges"]
    before = {h["original_id"]: member_set(h) for h in all_hubs(greedy)}
    for h in hubs:
        if not h["splits_long_edge"]:
            assert member_set(h) == before[h["original_id"]]
            continue
        keys = {k for m in h["members"] for k, f in truth[names[m["clip"]]] if abs(m["frame"] - f) <= 2}
        assert len(keys) == 1 and len(h["members"]) >= 2, h
    assert g["summary"]["coverage"] >= greedy["summary"]["coverage"] - 1e-9


def test_synthetic_hubs_are_the_key_poses(synthetic_graph):
    run, truth, graph, manifest = synthetic_graph
    names = [c["name"] for c in manifest["clips"]]
    hub_key = {}
    for h in all_hubs(graph):
        keys = set()
        for m in h["members"]:
            near = [(k, abs(m["frame"] - f)) for k, f in truth[names[m["clip"]]] if abs(m["frame"] - f) <= 2]
            assert near, f"hub {h['original_id']}: member {m} is not within 2 frames of a key pose"
            keys |= {k for k, _ in near}
        assert len(keys) == 1, f"hub {h['original_id']} mixes key poses {keys}"
        hub_key[h["original_id"]] = keys.pop()
    found = set(hub_key.values())
    assert RECURRING <= found, f"key poses without a hub: {RECURRING - found}"
    assert "E" not in found  # two occurrences only: fewer than --min-members
    # each recurring pose's hub holds (nearly) all its occurrences
    for k in RECURRING:
        occurrences = sum(1 for n in names for kk, _ in truth[n] if kk == k)
        best = max(len(h["members"]) for h in all_hubs(graph) if hub_key[h["original_id"]] == k)
        assert best >= min(3, occurrences)


def test_synthetic_edges_follow_the_key_pose_orders(synthetic_graph):
    """Along each clip the edges are the consecutive key poses that have hubs, in the clip's order."""
    run, truth, graph, manifest = synthetic_graph
    names = [c["name"] for c in manifest["clips"]]
    key_of = {}
    for h in graph["hubs"]:
        m = h["members"][0]
        key_of[h["id"]] = min(truth[names[m["clip"]]], key=lambda kf: abs(kf[1] - m["frame"]))[0]
    # a key pose's occurrence is on the graph when a kept hub has a member there (members whose
    # motion cannot be cut C1 into the others' are dropped: see test_members_agree_in_motion)
    members = {(m["clip"], m["frame"]) for h in graph["hubs"] for m in h["members"]}
    for c, name in enumerate(names):
        seq = [k for k, f in truth[name] if any((c, f + d) in members for d in range(-2, 3))]
        want = list(zip(seq, seq[1:]))
        edges = sorted((e for e in graph["edges"] if e["clip"] == c), key=lambda e: e["start"])
        got = [(key_of[e["from"]], key_of[e["to"]]) for e in edges]
        assert got == want, name
    assert graph["summary"]["coverage"] > 0.3


# --- 5. bad input ---------------------------------------------------------------------------

def first_lonely_frame(run) -> tuple[str, int]:
    """(clip name, frame) of a frame with no match at all: a hub of one member, with no edges."""
    manifest = json.loads((Path(run) / "manifest.json").read_text())
    with open(Path(run) / "matches.csv", newline="") as fh:
        matched = {(int(r["clip_a"]), int(r["frame_a"])) for r in csv.DictReader(fh)}
    for c, clip in enumerate(manifest["clips"]):
        for f in range(clip["frames"]):
            if (c, f) not in matched:
                return clip["name"], f
    pytest.skip("every frame has a match")


@pytest.fixture(scope="module")
def built_run(bandai_graph):
    """A run folder holding a finished graph; bad-input tests copy it and check graph.json stays."""
    return bandai_graph[0]


def _hubs(tmp_path, entries) -> Path:
    path = tmp_path / "hubs.json"
    path.write_text(entries if isinstance(entries, str) else json.dumps(entries))
    return path


BAD = {
    "no-manifest": (lambda run, tmp: ([], "no finished match stage")),
    "no-folder": (lambda run, tmp: ([], "no such run folder")),
    "hubs-not-json": (lambda run, tmp: (["--hubs", _hubs(tmp, "[{bad")], "not valid JSON")),
    "hubs-not-a-list": (lambda run, tmp: (["--hubs", _hubs(tmp, {"clip": "x"})], "expected a list")),
    "hubs-missing-file": (lambda run, tmp: (["--hubs", tmp / "nope.json"], "cannot read")),
    "hubs-bad-entry": (lambda run, tmp: (["--hubs", _hubs(tmp, [{"clip": "x"}])], "entry 0")),
    "hubs-unknown-clip": (lambda run, tmp: (["--hubs", _hubs(tmp, [{"clip": "no_such_clip", "frame": 3}])],
                                            "no_such_clip")),
    "hubs-frame-out-of-range": (lambda run, tmp: (["--hubs", _hubs(tmp, [{"clip": _clip0(run), "frame": 99999}])],
                                                  "frame 99999")),
    "hubs-negative-frame": (lambda run, tmp: (["--hubs", _hubs(tmp, [{"clip": _clip0(run), "frame": -1}])],
                                              "frame -1")),
    "hubs-time-out-of-range": (lambda run, tmp: (["--hubs", _hubs(tmp, [{"clip": _clip0(run), "time": 1e5}])],
                                                 "time 100000")),
    "no-hub-at-threshold": (lambda run, tmp: (["--min-members", "100000"], "no hub found")),
    "prunes-to-nothing": (lambda run, tmp: (["--hubs-only", "--hubs", _hubs(tmp, [dict(
        zip(("clip", "frame"), first_lonely_frame(run)))])], "prunes to nothing")),
}


def _clip0(run) -> str:
    return json.loads((Path(run) / "manifest.json").read_text())["clips"][0]["name"]


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input(case, built_run, tmp_path):
    run = tmp_path / "RUN"
    shutil.copytree(built_run, run)
    before = (run / "graph.json").read_bytes()
    args, message = BAD[case](run, tmp_path)
    target = run
    if case == "no-manifest":
        (run / "manifest.json").unlink()
    elif case == "no-folder":
        target = tmp_path / "nothing-here"
    p = stmcl("graph", target, *args)
    assert p.returncode == 2, f"{case}: exit {p.returncode}\n{p.stderr[-2000:]}"
    assert "Traceback" not in p.stderr + p.stdout
    assert "stmcl: error:" in p.stderr and message in p.stderr, p.stderr
    assert (run / "graph.json").read_bytes() == before, "graph.json changed"
    assert not (tmp_path / "nothing-here").exists()
    if case == "no-hub-at-threshold":
        assert "--min-members" in p.stderr and "threshold" in p.stderr  # says what to change
    if case == "prunes-to-nothing":
        assert "threshold" in p.stderr


def test_bad_input_writes_no_graph_in_a_fresh_run(bandai_match, tmp_path):
    run = copy_run(bandai_match, tmp_path / "RUN")
    p = stmcl("graph", run, "--min-members", "100000")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert not (run / "graph.json").exists() and not (run / "graph.png").exists()


@pytest.mark.parametrize("entry", [{"time": "Infinity"}, {"frame": "1e400"}], ids=["time-inf", "frame-1e400"])
def test_bad_input_infinite_pose(entry, built_run, tmp_path):
    run = tmp_path / "RUN"
    shutil.copytree(built_run, run)
    key, value = next(iter(entry.items()))
    hubs = _hubs(tmp_path, f'[{{"clip": "{_clip0(run)}", "{key}": {value}}}]')
    p = stmcl("graph", run, "--hubs", hubs)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr


def test_bad_input_fractional_frame(built_run, tmp_path):
    run = tmp_path / "RUN"
    shutil.copytree(built_run, run)
    p = stmcl("graph", run, "--hubs", _hubs(tmp_path, [{"clip": _clip0(run), "frame": 2.5}]), "--hubs-only")
    assert p.returncode == 2, p.stderr


def test_usage_errors(bandai_match):
    for args in (["--min-members", "0"], ["--max-hubs", "0"], ["--suggest", "0"], ["--hubs-only"]):
        p = stmcl("graph", bandai_match, *args)
        assert p.returncode == 2 and "Traceback" not in p.stderr, (args, p.stderr)
    assert not (bandai_match / "graph.json").exists()


# --- match sets from a library's matches: CSR, read a row group at a time --------------------------

def _old_member_lists(rows, cols, n):
    """The match sets as graph built them before MemberLists: a sorted unique array per frame, itself included."""
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    bounds = np.searchsorted(rows, np.arange(n + 1))
    return [np.unique(np.concatenate([[i], cols[bounds[i]:bounds[i + 1]]])) for i in range(n)]


@pytest.mark.parametrize("order", ["sorted", "shuffled with repeats and self pairs"])
def test_match_sets_from_pairs_equal_the_per_frame_lists(order, monkeypatch):
    """MatchSets.from_pairs gives every frame the set the per-frame construction gave (sorted, itself once),
    from pairs in stmcl's order or in any order (then sorted, repeats dropped), checked in chunks of any size;
    scores() equals score()."""
    from stmcl.matchsets import MatchSets

    monkeypatch.setattr(MatchSets, "CHUNK", 97)  # chunk edges fall inside rows and between disorders

    rng = np.random.default_rng(7)
    starts = np.array([0, 40, 41, 130, 200])  # a one-frame clip, frames with no match
    n = int(starts[-1])
    key = np.unique(rng.integers(0, n * n, 3000))
    rows, cols = (key // n).astype(np.int32), (key % n).astype(np.int32)
    rows, cols = rows[rows != cols], cols[rows != cols]
    if order != "sorted":
        extra = rng.integers(0, len(rows), 300)
        rows = np.concatenate([rows, rows[extra], [5, 5, 77]]).astype(np.int32)
        cols = np.concatenate([cols, cols[extra], [5, 5, 77]]).astype(np.int32)
        p = rng.permutation(len(rows))
        rows, cols = rows[p], cols[p]
    sets = MatchSets.from_pairs(rows, cols, starts)
    want = _old_member_lists(rows.astype(np.int64), cols.astype(np.int64), n)
    assert len(sets.members) == n
    for f in range(n):
        np.testing.assert_array_equal(sets.members[f], want[f], err_msg=str(f))
    clips, sizes = sets.scores()
    assert [(int(c), int(k)) for c, k in zip(clips, sizes)] == [sets.score(f) for f in range(n)]
    lists = MatchSets(want, sets.clip_of, starts)  # a list of arrays becomes MemberLists too
    np.testing.assert_array_equal(lists.members.frames, sets.members.frames)


def test_read_match_frames_reads_row_groups_and_names_the_bad_row(tmp_path):
    """read_match_frames: corpus-wide (rows, cols) as int32 over several row groups, equal to read_matches';
    a bad value in a later row group is named by its row in the whole file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from stmcl.errors import RunError
    from stmcl.run import read_match_frames, read_matches

    clip_frames = [30, 50, 20]
    starts = np.concatenate([[0], np.cumsum(clip_frames)])
    rng = np.random.default_rng(3)
    clip_a, clip_b = rng.integers(0, 3, 1000), rng.integers(0, 3, 1000)
    frame_a = (rng.random(1000) * np.array(clip_frames)[clip_a]).astype(int)
    frame_b = (rng.random(1000) * np.array(clip_frames)[clip_b]).astype(int)
    columns = {"clip_a": clip_a, "frame_a": frame_a, "clip_b": clip_b, "frame_b": frame_b}

    def write(cols):
        table = pa.table({k: pa.array(v, pa.int32()) for k, v in cols.items()})
        pq.write_table(table, tmp_path / "matches.parquet", row_group_size=128)

    write(columns)
    assert pq.ParquetFile(tmp_path / "matches.parquet").num_row_groups == 8
    rows, cols = read_match_frames(tmp_path, clip_frames)
    assert rows.dtype == cols.dtype == np.int32
    m = read_matches(tmp_path, clip_frames, ["clip_a", "frame_a", "clip_b", "frame_b"])
    np.testing.assert_array_equal(rows, starts[m["clip_a"]] + m["frame_a"])
    np.testing.assert_array_equal(cols, starts[m["clip_b"]] + m["frame_b"])
    bad = dict(columns, frame_b=frame_b.copy())
    bad["frame_b"][700] = 999
    write(bad)
    with pytest.raises(RunError, match="row 701: frame_b is past the end of its clip"):
        read_match_frames(tmp_path, clip_frames)


# --- choose_hubs on hand-made match sets -----------------------------------------------------

def _line_sets(positions):
    """One frame per clip; frame 0's match set holds every frame; distance = |x_a - x_b|."""
    from stmcl.matchsets import MatchSets

    n = len(positions)
    matches = {"clip_a": np.zeros(n - 1, np.int64), "frame_a": np.zeros(n - 1, np.int64),
               "clip_b": np.arange(1, n), "frame_b": np.zeros(n - 1, np.int64)}
    x = np.asarray(positions, dtype=np.float64)
    return MatchSets.from_matches(matches, np.arange(n + 1)), (lambda r, c: np.abs(x[r] - x[c]))


def test_members_within_T_of_the_final_medoid():
    from stmcl.stages.hubs import choose_hubs

    sets, distance = _line_sets([0, 1, 2, 8, 9, 15, 19])  # medoid 8 drops 19; the rest tie 2 and 8, argmin takes 2
    hubs = choose_hubs(sets, distance, threshold=10, gap=1, min_members=3)
    assert hubs
    for h in hubs:
        assert (h.distance_to_medoid <= 10).all(), (h.members, h.medoid, h.distance_to_medoid)


def test_hand_picked_pose_stays_in_its_hub():
    from stmcl.stages.hubs import choose_hubs

    sets, distance = _line_sets([100, 0, 1, 2])  # the picked pose (frame 0) is far from the others
    hubs = choose_hubs(sets, distance, threshold=50, gap=1, min_members=1, by_hand=[0], hubs_only=True)
    assert len(hubs) == 1
    assert 0 in hubs[0].members or hubs[0].medoid == 0


def test_members_agree_in_motion(bandai_graph, manifest):
    """For every pair of kept members of a hub (k cut into m), the predicted velocity jump of the cut
    — |ā − ½(a⁻ₖ + a⁺ₘ)| over body joints, a⁻ the velocity change just before k's frame (f−2..f), a⁺
    just after m's (f..f+2), ā the members' mean centred one, all turned into the medoid's frame,
    plus ½ · VELOCITY_WEIGHT/window · (|vₖ − v̄| + |vₘ − v̄|) — is within the corpus median velocity
    change; and every member plants and lifts each foot joint at its medoid's frames around the hub
    (f−1, f, f+1). Recomputed here, pair by pair, from the corpus positions."""
    from stmcl.clouds import make_features, spec_from_description
    from stmcl.corpus import load_corpus_from_manifest
    from stmcl.engine.alignment import pairs_from_features
    from stmcl.agreement import VELOCITY_WEIGHT
    from stmcl.contacts import ContactModel
    from stmcl.reference import apply_transform
    from stmcl.contacts import find_legs, planted_joints

    _, graph, _ = bandai_graph
    corpus = load_corpus_from_manifest(manifest)
    spec = spec_from_description(manifest["weights"])
    features = make_features(corpus.cloud_positions(), corpus.frame_counts, spec)
    starts = corpus.clip_starts
    body = corpus.cloud_joints
    bound = float(np.median(np.concatenate([np.linalg.norm(np.diff(c.positions[:, body], n=2, axis=0), axis=2)
                                            .max(axis=1) for c in corpus.clips])))
    assert graph["parameters"]["motion_bound"] == pytest.approx(bound, rel=1e-5)
    weight = VELOCITY_WEIGHT / spec.window
    model = ContactModel.from_description(manifest["contacts"], corpus.skeleton.names)
    legs = find_legs(corpus.skeleton, model.feet)
    plants = [planted_joints(c.positions, legs, model, corpus.fps) for c in corpus.clips]

    def plant_key(c, f):
        n = corpus.clips[c].frames
        return [bool(m[t]) for side in sorted(plants[c]) for _, m in sorted(plants[c][side].items())
                for t in (max(f - 1, 0), f, min(f + 1, n - 1))]

    worst, pairs = 0.0, 0
    for h in graph["hubs"]:
        frames = [(m["clip"], m["frame"]) for m in h["members"]]
        medoid = starts[h["medoid"]["clip"]] + h["medoid"]["frame"]
        assert all(plant_key(c, f) == plant_key(h["medoid"]["clip"], h["medoid"]["frame"]) for c, f in frames), h["id"]
        flat = np.array([starts[c] + f for c, f in frames])
        th = pairs_from_features(features, features, np.full(len(flat), medoid), flat)[1]
        rows = []
        for k, (c, f) in enumerate(frames):
            p = apply_transform(corpus.clips[c].positions[:, body], np.full(corpus.clips[c].frames, th[k]),
                                np.zeros(corpus.clips[c].frames), np.zeros(corpus.clips[c].frames))
            n = len(p)
            inner = 1 <= f < n - 1
            rows.append({"centre": p[f + 1] - 2 * p[f] + p[f - 1] if inner else None,
                         "v": (p[f + 1] - p[f - 1]) / 2 if inner else None,
                         "before": p[f] - 2 * p[f - 1] + p[f - 2] if f >= 2 else None,
                         "after": p[f + 2] - 2 * p[f + 1] + p[f] if f + 2 < n else None})
        centres = [r["centre"] for r in rows if r["centre"] is not None]
        if not centres:
            continue
        mean = np.mean(centres, axis=0)
        mean_v = np.mean([r["v"] for r in rows if r["v"] is not None], axis=0)
        off = [0.0 if r["v"] is None else 0.5 * weight * np.linalg.norm(r["v"] - mean_v, axis=1).max() for r in rows]
        for k, rk in enumerate(rows):
            for m, rm in enumerate(rows):
                if rk["before"] is None or rm["after"] is None:
                    continue
                jump = np.linalg.norm(mean - 0.5 * (rk["before"] + rm["after"]), axis=1).max() + off[k] + off[m]
                worst, pairs = max(worst, jump), pairs + 1
    print(f"\nworst predicted cut of {pairs} member pairs: {worst:.3f} (bound {bound:.3f}); "
          f"{graph['summary']['motion_outliers_dropped']} members dropped for motion")
    assert pairs > 0 and worst <= bound * (1 + 1e-6)
    reported = [o for h in graph["hubs"] for o in h["outliers"] if o["reason"] == "motion"]
    assert graph["summary"]["motion_outliers_dropped"] >= len(reported) > 0


def test_step_seconds_from_foot_strikes():
    """Strikes of either foot, within clips only; too few strikes or no feet: the default, said so."""
    from stmcl.stages.graph import DEFAULT_STEP_SECONDS, step_seconds

    gait = np.array((["L-"] * 5 + ["LR"] * 2 + ["-R"] * 5 + ["LR"] * 2) * 6)  # a strike every 7 frames
    assert step_seconds(gait, np.array([0]), 30.0) == (pytest.approx(7 / 30), "median time between foot strikes")
    two = np.concatenate([gait, gait[3:]])  # a second clip: no strike counted across the boundary
    assert step_seconds(two, np.array([0, len(gait)]), 30.0)[0] == pytest.approx(7 / 30)
    assert step_seconds(np.array(["LR"] * 50), np.array([0]), 30.0)[0] == DEFAULT_STEP_SECONDS
    assert step_seconds(None, np.array([0]), 30.0) == (DEFAULT_STEP_SECONDS, "default (no foot contacts)")


# --- components: every one reported, the kept one by frames, none dropped silently (issue 22) -------------

def test_strong_components_ranked_by_frames_not_hubs():
    from stmcl.graph_model import GraphEdges

    # hubs 0-1-2 in a cycle of short edges (3 hubs, 30 frames); hubs 3-4 in a cycle of long edges (2 hubs,
    # 200 frames); 2 → 3 joins them one way only; hub 5 has no edge inside any cycle
    rows = [(0, 0, 1, 0, 0, 10), (1, 1, 2, 0, 10, 20), (2, 2, 0, 0, 20, 30),
            (3, 2, 3, 1, 0, 50), (4, 3, 4, 1, 50, 150), (5, 4, 3, 1, 150, 250), (6, 4, 5, 2, 0, 9)]
    edges = GraphEdges(*np.array(rows).T, component=np.full(len(rows), -1))
    found = edges.strong_components(6)
    assert [sorted(c.hubs) for c in found] == [[3, 4], [0, 1, 2]]
    assert [c.frames for c in found] == [200, 30] and [sorted(c.edges) for c in found] == [[4, 5], [0, 1, 2]]
    assert edges.take([]).strong_components(6) == []


@pytest.mark.parametrize("name, family", [("dataset-2_walk_active_001", "dataset-2_walk"),
                                          ("dataset-2_walk-turn-left_elderly_012", "dataset-2_walk-turn-left"),
                                          ("run_fast_3", "run_fast"), ("walk01", "walk"), ("jog", "jog"), ("007", "007")])
def test_clip_family(name, family):
    from stmcl.stages.graph import clip_family

    assert clip_family(name) == family


def test_components_reported_and_chosen(bandai_graph, bandai_match, manifest, tmp_path):
    """summary.components lists every component (most frames first, exactly one kept, the kept one is the
    graph); --component N keeps another, and a bad N is exit 2 before anything is written."""
    run, graph, summary = bandai_graph
    comps = graph["summary"]["components"]
    assert summary["components"] == comps and graph["parameters"]["component"] is None
    kept = graph["parameters"]["components_kept"]
    assert [c["kept"] for c in comps] == [c["index"] in kept for c in comps] and comps[0]["kept"]
    # by default: every component with >= 5 % of the frames, and smaller ones (>= 1 %) with new clip families
    assert all(c["kept"] for c in comps if c["share"] >= 0.05)
    assert not any(c["kept"] for c in comps if c["share"] < 0.01)
    assert [c["frames"] for c in comps] == sorted((c["frames"] for c in comps), reverse=True)
    assert sum(comps[n]["hubs"] for n in kept) == len(graph["hubs"])
    assert sum(comps[n]["edges"] for n in kept) == len(graph["edges"])
    assert sum(comps[n]["frames"] for n in kept) == sum(e["end"] - e["start"] for e in graph["edges"])
    for c in comps:
        assert c["families"] and sum(f["clips"] for f in c["families"]) >= c["clips"] >= 1
        assert c["share"] == pytest.approx(c["frames"] / sum(clip["frames"] for clip in manifest["clips"]), abs=1e-6)
    lost = [e for e in graph["pruned"]["edges"] if e["reason"] == "not in the core"]
    assert {e["component"] for e in lost} - {None} <= set(range(1, len(comps)))
    if len(comps) < 2:
        pytest.skip("this corpus's graph has one strongly connected component")
    other = copy_run(bandai_match, tmp_path / "OTHER")
    p = run_ok("graph", other, "--component", "1", "--json")
    chosen = read_graph(other)
    assert chosen["parameters"]["component"] == 1 and json.loads(p.stdout)["components"][1]["kept"]
    assert chosen["parameters"]["components_kept"] == [1]
    assert len(chosen["hubs"]) == comps[1]["hubs"] and len(chosen["edges"]) == comps[1]["edges"]
    bad = copy_run(bandai_match, tmp_path / "BAD")
    p = stmcl("graph", bad, "--component", str(len(comps)))
    assert p.returncode == 2 and "--component" in p.stderr and "Traceback" not in p.stderr
    assert not (bad / "graph.json").exists()


def test_large_dropped_component_is_warned_about(bandai_match, tmp_path):
    """A component that --component drops with ≥ 5 % of the corpus's frames is named on stderr (and in --json's
    summary); without --component none is dropped, so nothing is warned about."""
    run = copy_run(bandai_match, tmp_path / "RUN")
    p = run_ok("graph", run)
    assert "warning: graph: dropped" not in p.stderr
    p = run_ok("graph", run, "--component", "0", "--force")
    comps = read_graph(run)["summary"]["components"]
    warned = [line for line in p.stderr.splitlines() if line.startswith("stmcl: warning: graph: dropped")]
    big = [c for c in comps if not c["kept"] and c["share"] >= 0.05]
    assert len(warned) == (1 if big else 0), p.stderr  # one warning names them all
    named = warned[0] if warned else ""
    for c in comps:
        text = f"{c['index']}: {c['hubs']} hubs, {c['edges']} edges, {100 * c['share']:.1f}% of the frames"
        assert (text in named) == (c in big), (text, named)
    if big:
        assert "without --component" in named
    if len(comps) > 1:
        assert f"{len(comps)} strongly connected components" in p.stderr


def _two_loops(reach_frame: int = 220):
    """Two clip pieces that never meet: hub 0 loops in clip 0 (frames 10 → 50), hub 1 in clip 2 (210 → 230);
    frame 10's match set reaches ``reach_frame``."""
    from stmcl.stages.hubs import Hub, HubChooser
    from stmcl.matchsets import MatchSets

    starts = np.arange(0, 401, 100)
    members = [np.array([f]) for f in range(400)]
    members[10] = np.array(sorted({10, reach_frame}))
    members[reach_frame] = np.array(sorted({10, reach_frame}))
    sets = MatchSets(members, np.repeat(np.arange(4), 100), starts)
    return sets, Hub, HubChooser


@pytest.mark.parametrize("case", ["joins", "too far", "moves unlike", "outside every edge"])
def test_join_components_gives_a_hub_a_member_in_the_other(case):
    from stmcl.stages.hubs import build_edges

    sets, Hub, HubChooser = _two_loops(reach_frame=300 if case == "outside every edge" else 220)
    far = case == "too far"
    chooser = HubChooser(sets, lambda rows, cols: np.full(len(cols), 2.0 if far else 0.5), 1.0, 5,
                         disagreement=(lambda m, medoid: np.full(len(m), 9.0)) if case == "moves unlike" else None,
                         motion_bound=1.0)
    for hid, frames in enumerate(([10, 50], [210, 230])):
        chooser.take(Hub(hid, frames[0], np.array(frames), frames[0], np.zeros(2)))
    assert len(build_edges(chooser.hubs, sets.clip_of, sets.clip_starts).strong_components(2)) == 2
    added = chooser.join_components()
    after = build_edges(chooser.hubs, sets.clip_of, sets.clip_starts).strong_components(2)
    if case == "joins":
        assert added == 1 and chooser.hubs[0].joins_components == 1
        assert list(chooser.hubs[0].members) == [10, 50, 220] and len(chooser.hubs[0].distance_to_medoid) == 3
        assert len(after) == 1 and after[0].hubs == {0, 1}
        assert not chooser.available[216:225].any()  # the new member's min gap is taken
    else:
        assert added == 0 and len(after) == 2 and list(chooser.hubs[0].members) == [10, 50]


def test_join_components_option(bandai_graph, bandai_match, tmp_path):
    _, graph, _ = bandai_graph
    s = graph["summary"]
    assert s["members_added_to_join_components"] == sum(h["joins_components"] for h in graph["hubs"]) \
        + sum(h["joins_components"] for h in graph["pruned"]["hubs"])
    run = copy_run(bandai_match, tmp_path / "RUN")
    run_ok("graph", run, "--no-join-components")
    plain = read_graph(run)
    assert plain["summary"]["members_added_to_join_components"] == 0
    assert not any(h["joins_components"] for h in plain["hubs"])
    assert s["coverage"] >= plain["summary"]["coverage"]


# --- hub choice's shortcuts equal what they replace (issue 22) ------------------------------------------------

@pytest.mark.parametrize("square", [False, True], ids=["alignment calls", "matrix products"])
def test_pair_memo_is_the_alignments(bandai_match, square):
    """PairMemo's lookups (either order of a pair, a frame with itself) are the numbers a direct alignments
    call gives, to float rounding, prepared by alignment calls or by square_from_features' matrix products (direct calls of other batch sizes differ that much among themselves), and
    its square gives medoid_of's medoid and row; pairs outside the set are computed."""
    from stmcl.context import RunContext
    from stmcl.matchsets import PairMemo, medoid_of

    ctx = RunContext(bandai_match)
    rng = np.random.default_rng(7)
    frames = np.sort(rng.choice(ctx.corpus.frames, 60, replace=False))
    memo = PairMemo(ctx.alignments, ctx.alignment_square if square else None)
    memo.CHUNK = 500  # several chunks
    memo.prepare(frames)
    rows, cols = rng.choice(frames, 400), rng.choice(frames, 400)
    rows[:5] = cols[:5]
    for a, b in ((rows, cols), (cols, rows)):
        want_d, want_t = ctx.alignments(a, b)[:2]
        got_d, got_t = memo(a, b)
        np.testing.assert_allclose(got_d, want_d, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got_t, want_t, rtol=0, atol=1e-12)
    outside = np.setdiff1d(np.arange(ctx.corpus.frames), frames)[:10]
    np.testing.assert_allclose(memo.distance(outside, frames[:10]), ctx.alignments(outside, frames[:10])[0],
                               rtol=1e-12, atol=1e-9)
    assert memo.square(np.append(frames[:3], outside[0])) is None
    members = frames[::3]
    direct = medoid_of(members, lambda r, c: ctx.alignments(r, c)[0])
    looked_up = medoid_of(members, None, memo.square(members))
    assert direct[0] == looked_up[0]
    np.testing.assert_allclose(direct[1], looked_up[1], rtol=1e-12, atol=1e-9)


def test_motion_jumps_equal_the_direct_difference(bandai_match):
    """MotionAgreement.pairs' batched product equals the [M, M, J, 3] difference it replaced (float rounding)."""
    from stmcl.context import RunContext
    from stmcl.agreement import VELOCITY_WEIGHT, MotionAgreement

    ctx = RunContext(bandai_match)
    agreement = MotionAgreement(ctx.corpus.cloud_positions(), ctx.corpus.clip_starts,
                                lambda r, c: ctx.alignments(r, c)[1], VELOCITY_WEIGHT / ctx.window)
    members = np.sort(np.random.default_rng(3).choice(ctx.corpus.frames, 40, replace=False))
    members[0] = 0  # a clip's first frame: no frames before it (NaN rows)
    got = agreement.pairs(members, int(members[5]))
    centre, before, after, v = agreement._turned(members, int(members[5]))
    mean, mean_v = np.nanmean(centre, axis=0), np.nanmean(v, axis=0)
    jump = np.linalg.norm(mean - 0.5 * (before[:, None] + after[None, :]), axis=3).max(axis=2)
    off = 0.5 * agreement.velocity_weight * np.nan_to_num(np.linalg.norm(v - mean_v, axis=2).max(axis=1))
    want = jump + off[:, None] + off[None, :]
    assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(want).any()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.nanmax(want))


def test_motion_terms_and_cuts_around_a_medoid_are_the_full_checks(bandai_match):
    """MotionAgreement's motion terms, computed for the frames asked for, are the per-corpus arrays they replaced
    (NaN at clip ends); pairs() a joint at a time is the batched product to the bit; CutsAround's checks of a
    shrinking subset are MotionAgreement.cuts of that subset to the bit (the drop loop's shortcut)."""
    from stmcl.context import RunContext
    from stmcl.agreement import VELOCITY_WEIGHT, MotionAgreement

    ctx = RunContext(bandai_match)
    positions, starts = ctx.corpus.cloud_positions(), ctx.corpus.clip_starts
    plants = importlib_graph()._contacts(ctx)[1]
    agreement = MotionAgreement(positions, starts, lambda r, c: ctx.alignments(r, c)[1],
                                VELOCITY_WEIGHT / ctx.window, plants)
    n = len(positions)
    clip = np.searchsorted(starts, np.arange(n), side="right") - 1
    want = np.full((4,) + positions.shape, np.nan)
    for k, (a, b, c) in enumerate(((-1, 0, 1), (-2, -1, 0), (0, 1, 2))):
        for f in range(n):
            if 0 <= f + a and f + c < n and clip[f + a] == clip[f] == clip[f + c]:
                want[k, f] = positions[f + a] - 2 * positions[f + b] + positions[f + c]
                if k == 0:
                    want[3, f] = (positions[f + 1] - positions[f - 1]) / 2
    frames = np.concatenate([starts[:-1], starts[1:] - 1, starts[:-1] + 1, np.arange(0, n, 7)])
    np.testing.assert_array_equal(agreement.motion(frames), want[:, frames])

    rng = np.random.default_rng(5)
    members = np.unique(np.concatenate([rng.choice(n, 50, replace=False), starts[:3], starts[1:4] - 1]))
    medoid = int(members[7])
    centre, before, after, v = agreement._turned(members, medoid)
    ok = ~np.isnan(centre[:, 0, 0])
    mean, mean_v = centre[ok].mean(axis=0), v[ok].mean(axis=0)
    jump = np.linalg.norm((mean - 0.5 * before)[:, None] - 0.5 * after[None], axis=3).max(axis=2)
    off = 0.5 * agreement.velocity_weight * np.nan_to_num(np.linalg.norm(v - mean_v, axis=2).max(axis=1))
    want_pairs = jump + off[:, None] + off[None, :]  # the formula in float64 numpy, [M, M, J] at once
    got_pairs = agreement.pairs(members, medoid)
    assert np.array_equal(np.isnan(got_pairs), np.isnan(want_pairs)) and np.isnan(want_pairs).any()
    np.testing.assert_allclose(got_pairs, want_pairs, rtol=1e-12, atol=1e-12 * np.nanmax(want_pairs))
    around = np.stack([np.where(clip[np.maximum(np.arange(n) - 1, 0)] == clip, np.roll(plants, 1, axis=0), plants),
                       plants, np.where(clip[np.minimum(np.arange(n) + 1, n - 1)] == clip,
                                        np.roll(plants, -1, axis=0), plants)], axis=1).reshape(n, -1)
    pairs = rng.integers(n, size=(2000, 2))
    pairs[:1000, 1] = np.minimum(pairs[:1000, 0] + 1, n - 1)  # neighbours: mostly the same feet
    same = np.all(around[pairs[:, 0]] == around[pairs[:, 1]], axis=1)
    assert same.any() and not same.all()
    np.testing.assert_array_equal(agreement.feet[pairs[:, 0]] == agreement.feet[pairs[:, 1]], same)
    same_feet = members[agreement.feet[members] == agreement.feet[medoid]]
    for subset in (members, same_feet):
        around, alive = agreement.around(subset, medoid), np.ones(len(subset), dtype=bool)
        for k in rng.permutation(len(subset))[:len(subset) - 2]:
            got, want_cuts = around.cuts(alive), agreement.cuts(subset[alive], medoid)
            np.testing.assert_array_equal(got[0], want_cuts[0])
            assert (got[1] is None) == (want_cuts[1] is None)
            if got[1] is not None:
                np.testing.assert_array_equal(got[1], want_cuts[1])
            alive[k] = False


def importlib_graph():
    import importlib

    return importlib.import_module("stmcl.stages.graph")


def test_one_member_per_neighbourhood_is_the_walk_in_closeness_order():
    """one_per_neighbourhood, which walks only the members with a clip neighbour within the gap, keeps what the
    walk over every member (seed first, then closest, then frame) keeps."""
    from stmcl.stages.hubs import one_per_neighbourhood

    rng = np.random.default_rng(2)
    starts = np.array([0, 40, 41, 130, 300])
    clip_of = np.repeat(np.arange(4), np.diff(starts))
    for trial in range(300):
        m = np.unique(rng.choice(300, int(rng.integers(1, 60)), replace=False))
        closeness = rng.choice([0.5, 1.0, 2.0], len(m)) if trial % 2 else rng.random(len(m))  # ties too
        seed, gap = int(rng.choice(m)), int(rng.integers(0, 12))
        kept = {}
        for f, _ in sorted(zip(m, closeness), key=lambda fd: (fd[0] != seed, fd[1], fd[0])):
            same = kept.setdefault(int(clip_of[f]), [])
            if all(abs(int(f) - k) >= gap for k in same):
                same.append(int(f))
        want = np.array(sorted(f for fs in kept.values() for f in fs), dtype=np.int64)
        np.testing.assert_array_equal(one_per_neighbourhood(m, closeness, seed, clip_of, gap), want)


def test_distances_from_one_frame_are_the_alignments(bandai_match):
    """square_from_features with cols (one frame's row of products) and PairMemo.distances_from, prepared or not,
    give the direct alignments' D to float rounding."""
    from stmcl.context import RunContext
    from stmcl.engine.alignment import square_from_features
    from stmcl.matchsets import PairMemo

    ctx = RunContext(bandai_match)
    rng = np.random.default_rng(9)
    frames = np.sort(rng.choice(ctx.corpus.frames, 80, replace=False))
    seed = int(frames[11])
    want = ctx.alignments(np.full(len(frames), seed), frames)[:2]
    d, theta = square_from_features(ctx.features, frames[:5], frames)
    assert d.shape == theta.shape == (5, len(frames))
    np.testing.assert_allclose(d[3], ctx.alignments(np.full(len(frames), frames[3]), frames)[0], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(theta[3], ctx.alignments(np.full(len(frames), frames[3]), frames)[1], atol=1e-12)
    memo = PairMemo(ctx.alignments, ctx.alignment_square)
    for prepared in (False, True):
        if prepared:
            memo.prepare(frames)
        np.testing.assert_allclose(memo.distances_from(seed, frames), want[0], rtol=1e-12, atol=1e-9)


def test_drop_loop_shortcut_chooses_the_same_hubs(bandai_match):
    """Hub choice with the drop loop's shortcut (HubChooser._drop_around) chooses the hubs, members, medoids and
    outliers that the full pass per dropped member chooses (no peeling in either: the pass drops one at a time)."""
    from stmcl.agreement import MotionAgreement
    from stmcl.context import RunContext
    from stmcl.stages.hubs import HubChooser

    graph = importlib_graph()
    ctx = RunContext(bandai_match)
    sets = graph.MatchSets.from_pairs(*ctx.match_frames(), ctx.corpus.clip_starts)
    plants = graph._contacts(ctx)[1]
    chosen = []
    for shortcut in (True, False):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(HubChooser, "PEEL_FROM", 10**9)
            if not shortcut:
                patch.delattr(MotionAgreement, "around")
            hubs = graph._choose(ctx, sets, graph.GraphOptions(), plants)[0]
        chosen.append([(h.seed, h.medoid, h.members.tolist(), h.outliers) for h in hubs])
    assert len(chosen[0]) > 10 and chosen[0] == chosen[1]


def test_worst_cuts_and_peeling_are_the_one_at_a_time_loop():
    """worst_cuts (compiled) is its formula in numpy; a peeling (large sets' drop loop on one cut matrix) drops
    in the order the one-at-a-time loop of worst_cuts drops on that matrix, NaN cuts (clip ends) counting for
    nothing and a kept member (a hand-picked seed) never going; it stops where the medoid (least row sum of the
    square) moves, where a share has gone, where fewer than the fewest are left or where all pass the bound."""
    from stmcl.agreement import peeling, worst_cuts

    def worst_numpy(d):
        if np.all(np.isnan(d)):
            return np.zeros(len(d))
        d = np.where(np.isnan(d), -np.inf, d)
        bad = np.maximum(d, 0)
        return (np.maximum(np.maximum(d.max(axis=1), d.max(axis=0)), 0.0) + 1e-9 * bad.sum(axis=1)
                + 1e-9 * bad.sum(axis=0))

    def loop(cuts, square, keep, first, fewest, share, bound):
        alive, dropped, worst = np.arange(len(cuts)), [], first
        medoid = int(np.argmin(square.sum(axis=1))) if square is not None else None
        while worst is not None:
            alive = alive[alive != worst]
            dropped.append(worst)
            if (len(alive) < fewest or len(alive) <= (1 - share) * len(cuts) or (square is not None and
                    alive[int(np.argmin(square[np.ix_(alive, alive)].sum(axis=1)))] != medoid)):
                break
            w = worst_numpy(cuts[np.ix_(alive, alive)])
            w[keep[alive]] = 0.0
            worst = int(alive[np.argmax(w)]) if w.max() > bound else None
        return dropped

    rng = np.random.default_rng(11)
    for trial in range(40):
        n = int(rng.integers(2, 120))
        cuts = rng.gamma(2.0, 1.0, (n, n))
        cuts[rng.integers(n), :] = cuts[:, rng.integers(n)] = np.nan  # a member with no frames before, one after
        if trial == 0:
            cuts[:] = np.nan
        np.testing.assert_allclose(worst_cuts(cuts), worst_numpy(cuts), rtol=1e-13, atol=0)
        x = rng.normal(size=(n, 2))
        square = np.linalg.norm(x[:, None] - x[None], axis=2)
        keep = np.zeros(n, dtype=bool)
        keep[rng.integers(n)] = trial % 2 == 1
        first = int(np.flatnonzero(~keep)[0])
        fewest, share, bound = int(rng.integers(1, 5)), float(rng.choice([0.25, 1.0])), float(rng.choice([0.0, 4.0]))
        for sq in (square, None):
            got = peeling(cuts, sq, keep, first, fewest, share, bound).tolist()
            assert got == loop(cuts, sq, keep, first, fewest, share, bound), (trial, sq is None)
            assert not keep[got].any()


def test_large_sets_keep_hubs_that_pass_the_exact_check(bandai_match):
    """With every set peeled (PEEL_FROM 1), each hub still passes the exact motion check around its medoid,
    and about as many hubs are found as by the one-at-a-time loop."""
    import importlib

    from stmcl.context import RunContext
    from stmcl.stages.hubs import HubChooser

    graph = importlib.import_module("stmcl.stages.graph")
    ctx = RunContext(bandai_match)
    sets = graph.MatchSets.from_pairs(*ctx.match_frames(), ctx.corpus.clip_starts)
    plants = graph._contacts(ctx)[1]
    found = {}
    for peel_from in (10**9, 1):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(HubChooser, "PEEL_FROM", peel_from)
            hubs, _, _, bound = graph._choose(ctx, sets, graph.GraphOptions(join_components=False,
                                                                             max_edge_seconds=np.inf), plants)
        agreement = graph.MotionAgreement(ctx.corpus.cloud_positions(), ctx.corpus.clip_starts,
                                          lambda r, c: ctx.alignments(r, c)[1], graph.VELOCITY_WEIGHT / ctx.window,
                                          plants)
        for h in hubs:
            assert np.max(agreement(h.members, h.medoid)) <= bound, (peel_from, h.id)
        found[peel_from] = len(hubs)
    assert found[10**9] > 10 and abs(found[1] - found[10**9]) <= 0.2 * found[10**9], found


def test_graph_picture_at_scale(tmp_path):
    """graph.png with hundreds of hubs: a ring per component, no per-hub labels or ids where they cannot fit;
    a small graph keeps its labels (issue 22)."""
    from PIL import Image

    from stmcl.graph_picture import IDS_UP_TO, LABELS_UP_TO, draw_graph, ring_layout
    from stmcl.graph_model import GraphEdges
    from stmcl.stages.hubs import Hub

    rng = np.random.default_rng(1)

    def graph(sizes):
        hubs, edges, groups, start = [], [], {}, 0
        for c, n in enumerate(sizes):
            ids = list(range(start, start + n))
            for i in ids:
                hubs.append(Hub(i, 0, np.arange(int(rng.integers(2, 40))), 0, np.zeros(1)))
                groups[i] = c
            for _ in range(n):
                a, b = rng.choice(ids, 2)
                edges.append((len(edges), int(a), int(b), 0, 0, 1, c))
            start += n
        return hubs, GraphEdges(*np.array(edges).T), groups, {h.id: f"clip_{h.id}\nat 1.00 s" for h in hubs}

    hubs, edges, groups, labels = graph([150, 60, 20])
    drawn = draw_graph(tmp_path / "big.png", hubs, edges, labels, "big", groups, {0: "0: walks", 1: "1", 2: "2"})
    assert drawn == {"hubs": 230, "rings": 3, "labels": 0, "ids": 0} and 230 > IDS_UP_TO
    with Image.open(tmp_path / "big.png") as im:
        assert min(im.size) > 400
    pos, rings = ring_layout(hubs, groups)
    for c, (cx, cy, r) in rings.items():  # every hub on its own component's ring, rings apart
        ring = [h.id for h in hubs if groups[h.id] == c]
        assert np.allclose([np.hypot(pos[i][0] - cx, pos[i][1] - cy) for i in ring], r)
    for a in rings:
        for b in rings:
            if a < b:
                (xa, ya, ra), (xb, yb, rb) = rings[a], rings[b]
                assert np.hypot(xa - xb, ya - yb) > ra + rb
    hubs, edges, groups, labels = graph([12, 6])
    drawn = draw_graph(tmp_path / "small.png", hubs, edges, labels, "small", groups)
    assert drawn == {"hubs": 18, "rings": 2, "labels": 18, "ids": 18} and 18 <= LABELS_UP_TO
