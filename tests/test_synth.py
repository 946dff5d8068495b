"""`stmcl synth`: random walks, path following, target reaching, steering; BVH output; bad input.

Most tests run on a *fake* snapped run (each edge's frames cut from the corpus, see conftest.py's
fake_snap): planning and assembly do not depend on how the clips were snapped. The junction C0/C1
test runs on what `stmcl snap` produces and skips when that command is not registered.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import BANDAI_DIR, cli, fake_snap, locomotion_match
from conftest import cli_ok as ok

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def graph_run(tmp_path_factory):
    run = locomotion_match(tmp_path_factory.mktemp("synth"))
    ok("-q", "graph", run)
    return run


@pytest.fixture(scope="module")
def fake_run(graph_run, tmp_path_factory):
    run = tmp_path_factory.mktemp("fake") / "RUN"
    shutil.copytree(graph_run, run)
    fake_snap(run)
    return run


@pytest.fixture(scope="module")
def snapped_run(graph_run, tmp_path_factory):
    from stmcl.cli import main

    if "snap" not in main.commands:
        pytest.skip("`stmcl snap` is not registered yet")
    run = tmp_path_factory.mktemp("snapped") / "RUN"
    shutil.copytree(graph_run, run)
    ok("-q", "snap", run)
    return run


def summary(*args):
    return json.loads(ok(*args, "--json").stdout)


def write(path, text):
    path.write_text(text)
    return path


# --- a minimal independent BVH reader ---------------------------------------------------------

def mini_read(path):
    """(joints [(name, parent, offset, channels)], frame_time, values) — a reader sharing no code with stmcl."""
    text = Path(path).read_text().split("MOTION")
    toks = text[0].split()
    joints, stack, i = [], [], 1
    while i < len(toks):
        t = toks[i]
        if t in ("ROOT", "JOINT"):
            joints.append([toks[i + 1], stack[-1] if stack else -1, None, []])
            i += 2
        elif t == "End":
            joints.append([joints[stack[-1]][0] + "_End", stack[-1], None, []])
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[-1][2] = np.array([float(v) for v in toks[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            joints[-1][3] = toks[i + 2:i + 2 + n]
            i += 2 + n
        else:
            raise ValueError(t)
    lines = [ln for ln in text[1].strip().splitlines() if ln.strip()]
    frames = int(lines[0].split(":")[1])
    ft = float(lines[1].split(":")[1])
    values = np.array([[float(v) for v in ln.split()] for ln in lines[2:]])
    assert values.shape[0] == frames
    return joints, ft, values


def mini_positions(joints, values):
    """Global positions by plain matrix products (position channels replace OFFSET)."""
    def rot(axis, deg):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]

    out = np.zeros((len(values), len(joints), 3))
    for f, row in enumerate(values):
        col, G, P = 0, [], []
        for j, (name, parent, offset, chans) in enumerate(joints):
            t, R = offset.copy(), np.eye(3)
            for ch in chans:
                v = row[col]
                col += 1
                if ch.endswith("position"):
                    t["XYZ".index(ch[0])] = v
                else:
                    R = R @ rot(ch[0], v)
            if parent < 0:
                G.append(R)
                P.append(t)
            else:
                G.append(G[parent] @ R)
                P.append(P[parent] + G[parent] @ t)
            out[f, j] = P[-1]
    return out


# --- random walks -------------------------------------------------------------------------------

def test_walk_bvh_reads_with_two_readers(fake_run, tmp_path):
    from stmcl.bvh import read_bvh
    from stmcl.skeleton import forward_kinematics

    out = tmp_path / "walk.bvh"
    s = summary("synth", fake_run, "--walk", 8, "--seed", 3, "-o", out)
    assert s["mode"] == "walk" and s["frames"] == 8 * 30 + 1 and abs(s["duration"] - 8) < 1e-9
    assert s["edge_count"] >= 2 and s["timings"]["planning"] < 1
    m = read_bvh(out)
    assert m.frames == s["frames"] and abs(m.fps - 30) < 1e-6
    joints, ft, values = mini_read(out)
    assert [j[0] for j in joints] == m.skeleton.names and abs(ft - m.frame_time) < 1e-12
    assert np.allclose(values, m.values, atol=1e-6)
    ours = forward_kinematics(m.skeleton, m.values)[0]
    theirs = mini_positions(joints, values[::10])
    assert np.abs(ours[::10] - theirs).max() < 1e-6 * max(1.0, np.abs(ours).max())


def test_walk_seeds_deterministic_and_varied(fake_run, tmp_path):
    a, b, c = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh"
    sa = summary("synth", fake_run, "--walk", 20, "--seed", 7, "-o", a)
    summary("synth", fake_run, "--walk", 20, "--seed", 7, "-o", b)
    sc = summary("synth", fake_run, "--walk", 20, "--seed", 8, "-o", c)
    assert a.read_bytes() == b.read_bytes()
    assert sa["edges"] != sc["edges"]


def test_walk_avoids_repeating_edges(fake_run):
    from stmcl.stages.synth import load_graph, plan_random_walk

    g = load_graph(fake_run)
    walk = plan_random_walk(g, 40.0, seed=1)
    used = {}
    for e in walk.edges:
        hub = int(g.edges.source[e])
        fresh = [x for x in g.out_edges[hub] if used.get(int(x), 0) < used.get(e, 0)]
        assert not fresh, f"edge {e} repeated while {fresh} at hub {hub} were less used"
        used[e] = used.get(e, 0) + 1


def test_walk_follows_the_graph_and_lines_up(fake_run):
    """Consecutive clips differ by the planner's junction transform: predicted root track == written one."""
    from stmcl.stages.synth import load_graph, plan_random_walk, root_track, synthesize
    from stmcl import floor

    g = load_graph(fake_run)
    walk = plan_random_walk(g, 15.0, seed=2)
    walk.frames = None
    xz = root_track(g, synthesize(g, walk))[0]
    for a, b in zip(walk.edges[:-1], walk.edges[1:]):
        assert g.edges.target[a] == g.edges.source[b]
    W, pred, last = (0.0, 0.0, 0.0), [], -1
    for e in walk.edges:
        if last >= 0:
            W = floor.compose(W, tuple(g.succ_M[last][np.searchsorted(g.succ[last], e)]))
        p = floor.apply_xz(tuple(np.array([v]) for v in W), g.local_xz[e][None])[0]
        pred.append(p if last < 0 else p[1:])
        last = e
    assert np.abs(np.concatenate(pred) - xz).max() < 1e-6 * g.height


# --- junctions of real snap output ----------------------------------------------------------

def test_junctions_c0_c1_on_snap_output(snapped_run):
    from stmcl.corpus import load_corpus_from_manifest
    from stmcl.run import read_manifest
    from stmcl.stages.synth import load_graph, placements, plan_random_walk, synthesize
    from stmcl.skeleton import forward_kinematics

    g = load_graph(snapped_run)
    walk = plan_random_walk(g, 30.0, seed=0)
    walk.frames = None
    motion = synthesize(g, walk)
    pos = forward_kinematics(motion.skeleton, motion.values, g.position_channels)[0][:, g.body]
    # C0: each next clip's (dropped) first frame, placed, equals the written junction frame
    P = placements(g, walk)
    j = 0
    for k, e in enumerate(walk.edges):
        if k:
            th, x0, z0 = P[k]
            q = g.positions[e][0, g.body]
            c, s = math.cos(th), math.sin(th)
            moved = np.stack([c * q[:, 0] + s * q[:, 2] + x0, q[:, 1], -s * q[:, 0] + c * q[:, 2] + z0], -1)
            assert np.abs(moved - pos[j]).max() <= 1e-4 * g.height, f"junction {k}: C0"
        j += int(g.frames[e]) - 1
    # C1: the velocity jump at each junction — the one-sided (second-order) velocities leaving the
    # junction frame minus those arriving (a plain first difference would count the motion's own
    # acceleration as a jump) — ≤ the corpus's median frame-to-frame velocity change; both the
    # largest over the corpus's point-cloud joints (end sites excluded), as `stmcl snap` checks it
    corpus = load_corpus_from_manifest(read_manifest(snapped_run))
    cloud = corpus.cloud_joints
    changes = np.concatenate([np.linalg.norm(np.diff(c.positions[:, cloud], 2, axis=0), axis=-1).max(axis=1)
                              for c in corpus.clips])
    pos = forward_kinematics(motion.skeleton, motion.values, g.position_channels)[0][:, cloud]
    limit = float(np.median(changes))
    j = np.cumsum([int(g.frames[e]) - 1 for e in walk.edges])[:-1]
    v_out = (-3 * pos[j] + 4 * pos[j + 1] - pos[j + 2]) / 2
    v_in = (3 * pos[j] - 4 * pos[j - 1] + pos[j - 2]) / 2
    jumps = np.linalg.norm(v_out - v_in, axis=-1).max(axis=1)
    assert jumps.max() <= limit, f"C1: velocity jumps {np.sort(jumps)[-5:]} vs limit {limit:.3g}"


def test_junction_alignment_is_the_direct_one_on_snap_output(snapped_run):
    """A(e, e') composed from per-edge hub transforms (one alignment per edge) equals the direct least-squares
    alignment of e'’s first pose onto e's last (one per junction), because snapped edges start and end
    exactly at their hubs' common poses."""
    from stmcl import floor
    from stmcl.stages.synth import load_graph

    g = load_graph(snapped_run)
    w = np.full(len(g.body), 1.0 / len(g.body))
    junctions = 0
    for n in range(len(g.edges)):
        nxt = g.succ[n]
        last = np.broadcast_to(g.positions[n][-1, g.body], (len(nxt), len(g.body), 3))
        first = np.stack([g.positions[k][0, g.body] for k in nxt])
        direct = np.stack(floor.align(last, first, w)[1:], -1)
        turn = np.abs((direct[:, 0] - g.succ_A[n][:, 0] + np.pi) % (2 * np.pi) - np.pi)
        assert turn.max() < 1e-6 and np.abs(direct[:, 1:] - g.succ_A[n][:, 1:]).max() < 1e-6 * g.height, n
        junctions += len(nxt)
    assert junctions > len(g.edges)


# --- path following, targets, commands ----------------------------------------------------------

_S_CURVE = "".join(f"{100 * math.sin(2 * math.pi * z / 1200):.3f},{z:.3f}\n" for z in np.linspace(0, 2400, 121))


@pytest.mark.parametrize("name,points", [("straight", "0,0\n0,600\n"), ("L", "0,0\n0,500\n400,500\n"),
                                         ("S", _S_CURVE)])  # S: gentle curves, 1 m amplitude, 12 m wavelength
def test_path_following(fake_run, tmp_path, name, points):
    path = write(tmp_path / f"{name}.csv", "x,z\n" + points)
    s = summary("synth", fake_run, "--path", path, "-o", tmp_path / "p.bvh", "--preview", tmp_path / "p.png")
    m = s["metrics"]
    assert m["mean_deviation"] < 30 and m["reached_end"], m
    assert s["ok"] and m["distance_left"] == 0 and m["path_max_deviation"] >= m["path_mean_deviation"], m
    assert m["max_deviation"] >= m["mean_deviation"]
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_target_5m(fake_run, tmp_path):
    s = summary("synth", fake_run, "--target", "300,400", "-o", tmp_path / "t.bvh")
    m = s["metrics"]
    assert m["reached"] and m["final_error"] < 30 and 0 < m["time"] < 15, m
    s = summary("synth", fake_run, "--target", "-300,400,-90")
    m = s["metrics"]
    assert m["final_error"] < 30 and m["final_heading_error_deg"] <= 15 + 1e-6, m


def test_commands_latency(fake_run, tmp_path):
    cmds = write(tmp_path / "c.csv", "time,heading\n0,0\n3,90\n6,-45\n")
    s = summary("synth", fake_run, "--commands", cmds, "-o", tmp_path / "c.bvh")
    rows = s["metrics"]["commands"]
    assert len(rows) == 3 and abs(s["duration"] - 9) < 1e-9
    for r in rows:
        assert r["latency"] is not None and 0 <= r["latency"] <= 1.5
    assert all(r["settle"] is None or r["settle"] >= r["latency"] for r in rows)
    s = summary("synth", fake_run, "--commands", write(tmp_path / "s.csv", "time,speed\n0,100\n4,300\n"))
    assert all(r["latency"] is not None for r in s["metrics"]["commands"])


def test_gif_and_preview(fake_run, tmp_path):
    """The GIF covers the whole motion at its own pace (GIF delays are centiseconds: rounded from the
    cumulative time, so no drift); the preview is a PNG or a JPEG by its name, any other name is exit 2."""
    from PIL import Image

    s = summary("synth", fake_run, "--walk", 12, "--gif", tmp_path / "w.gif", "--preview", tmp_path / "w.png")
    assert (tmp_path / "w.png").read_bytes()[:4] == b"\x89PNG" and s["preview"]
    with Image.open(tmp_path / "w.gif") as im:
        delays = []
        for k in range(im.n_frames):
            im.seek(k)
            delays.append(im.info["duration"])
    assert s["gif"]["frames"] == len(delays) and s["gif"]["fps"] == 15
    assert abs(sum(delays) / 1000 - (s["duration"] + 1 / 15)) <= 0.011, (sum(delays), s["duration"])
    s = summary("synth", fake_run, "--walk", 2, "--preview", tmp_path / "w.jpg")
    assert (tmp_path / "w.jpg").read_bytes()[:3] == b"\xff\xd8\xff"
    for bad in ("w.bmp", "w"):
        r = cli("synth", fake_run, "--walk", 2, "--preview", tmp_path / bad)
        assert r.exit_code == 2 and ".png, .jpg or .jpeg" in r.output and not (tmp_path / bad).exists(), r.output
    r = cli("synth", fake_run, "--walk", 2, "--gif", tmp_path / "w.png")
    assert r.exit_code == 2 and "a .gif file" in r.output
    for bad in ("walk.fbx", "walk"):  # synth writes BVH text: a name that says otherwise is refused, not written
        r = cli("synth", fake_run, "--walk", 2, "-o", tmp_path / bad)
        assert r.exit_code == 2 and "name the file .bvh or .glb" in r.output and not (tmp_path / bad).exists(), r.output
    r = cli("synth", fake_run, "--walk", 2)  # no -o: it says that nothing was written
    assert r.exit_code == 0 and "planned only: -o FILE.bvh (or FILE.glb) writes the motion" in r.output, r.output


def test_gif_view_is_not_a_mirror_image():
    """Issue 25 item 1: the GIF's camera is a true view of a Y-up right-handed world: screen right × screen up =
    toward the camera, for any azimuth; points nearer the camera are drawn lower (it looks down on the floor)."""
    from stmcl.stages.synth.pictures import oblique

    for azimuth in (0.0, 35.0, 120.0):
        basis = oblique(np.eye(3), azimuth, 0.0)  # rows: where +X, +Y, +Z land on the screen
        right, up = basis[:, 0], basis[:, 1]  # the world vectors along screen right and screen up
        toward = np.cross(right, up)
        a = np.radians(azimuth)
        assert np.allclose(toward, [np.sin(a), 0.0, np.cos(a)])
        assert oblique(np.array(toward), azimuth, 20.0)[1] < 0 < oblique(-np.array(toward), azimuth, 20.0)[1]


def test_gif_timing_long_motions():
    """A long motion is shown whole at a lower rate, not cut: the delays add up to its duration."""
    from stmcl.stages.synth import gif_timing

    for frames, fps in [(3001, 30.0), (601, 30.0), (2, 30.0), (12001, 120.0)]:
        idx, delays, rate = gif_timing(frames, fps)
        duration = (frames - 1) / fps
        assert len(idx) <= 600 and idx[0] == 0 and idx[-1] >= frames - 1 - fps / rate
        assert abs(delays.sum() / 1000 - (duration + 1 / rate)) <= 0.011 and np.all(delays % 10 == 0)


# --- an impossible path: bounded time, best walk with its error -----------------------------

def test_impossible_circle_on_walk_only_corpus(tmp_path):
    if not BANDAI_DIR.is_dir():
        pytest.skip("bandai-namco corpus absent")
    corpus = tmp_path / "walks"
    corpus.mkdir()
    for f in sorted(BANDAI_DIR.glob("dataset-2_walk_*.bvh")):
        shutil.copy(f, corpus / f.name)
    run = tmp_path / "RUN"
    ok("-q", "match", corpus, "--threshold", "q0.02", "-o", run, "--images", "none")
    ok("-q", "graph", run)
    fake_snap(run)
    a = np.linspace(0, 2 * np.pi, 73)
    # a circle of 1.5 m radius: walks alone turn too wide for it (the search walks the 3 m one, 27 % off at most)
    circle = write(tmp_path / "circle.csv", "".join(f"{150 * math.sin(t):.3f},{150 - 150 * math.cos(t):.3f}\n"
                                                     for t in a))
    t = time.perf_counter()
    r = cli("synth", run, "--path", circle, "-o", tmp_path / "c.bvh", "--json")
    assert time.perf_counter() - t < 30
    # the end not reached is never silent: exit 3, the distance left on stderr and in the summary
    assert r.exit_code == 3, r.output
    s = json.loads(r.stdout)
    m = s["metrics"]
    assert m["mean_deviation"] > 0 and math.isfinite(m["max_deviation"]) and s["frames"] > 1
    assert s["timings"]["planning"] < 10
    assert not s["ok"] and not m["reached_end"] and 0 < m["distance_left"] <= m["path_length"], m
    assert m["path_max_deviation"] > m["max_deviation"] / 2  # the whole path counts: a part not walked too
    assert f"{m['distance_left']:.1f} corpus units of path short of the end" in r.stderr
    assert (tmp_path / "c.bvh").is_file()  # the best walk is still written


# --- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("text,needle", [
    ("x,z\n0,0\n1,abc\n", "'abc' is not a number"),
    ("x,z\n0,0\n0,nan\n", "finite"),
    ("x,z\n0,0\n1,2,3\n", "3 values"),
    ("x,z\n0,0\n", "at least two points"),
    ("", "no data rows"),
    ("a,b\n0,0\n1,1\n", "header"),
])
def test_bad_path_csv(fake_run, tmp_path, text, needle):
    r = cli("synth", fake_run, "--path", write(tmp_path / "p.csv", text))
    assert r.exit_code == 2 and needle in r.output, r.output


@pytest.mark.parametrize("args,needle", [
    (["--walk", "-1"], "positive"),
    (["--walk", "nan"], "not a number"),
    (["--walk", "0"], "positive"),
    (["--target", "1,nan"], "finite"),
    (["--target", "1"], "X,Z"),
    (["--walk", "2", "--start", "999"], "no such hub"),
    ([], "exactly one"),
])
def test_bad_options(fake_run, args, needle):
    r = cli("synth", fake_run, *args)
    assert r.exit_code == 2 and needle in r.output, r.output


def test_bad_commands(fake_run, tmp_path):
    for text, needle in (("time,heading\n0,0\n-1,5\n", "negative"), ("time,heading\n2,0\n1,5\n", "decrease"),
                         ("time,heading\n0,inf\n", "finite"), ("time,colour\n0,1\n", "header")):
        r = cli("synth", fake_run, "--commands", write(tmp_path / "c.csv", text))
        assert r.exit_code == 2 and needle in r.output, (text, r.output)


def test_not_snapped(graph_run, fake_run, tmp_path):
    r = cli("synth", graph_run, "--walk", 2)
    assert r.exit_code == 2 and "not snapped" in r.output
    broken = tmp_path / "RUN"
    shutil.copytree(fake_run, broken)
    (broken / "clips" / "0.bvh").unlink()
    r = cli("synth", broken, "--walk", 2)
    assert r.exit_code == 2 and "not snapped" in r.output and "missing" in r.output
    r = cli("synth", tmp_path / "nowhere", "--walk", 2)
    assert r.exit_code == 2


def test_graph_without_edges_or_exits(fake_run, tmp_path):
    """A graph.json edited so that nothing can be walked: a clear error naming graph.json, exit 2."""
    import json

    for how in ("no-edges", "dead-end"):
        broken = tmp_path / how
        shutil.copytree(fake_run, broken)
        graph = json.loads((broken / "graph.json").read_text())
        if how == "no-edges":
            graph["edges"] = []
        else:  # every edge leaving one hub removed: walks into it could never go on
            hub = graph["edges"][0]["from"]
            graph["edges"] = [e for e in graph["edges"] if e["from"] != hub]
        (broken / "graph.json").write_text(json.dumps(graph))
        r = cli("synth", broken, "--walk", 2)
        assert r.exit_code == 2, r.output
        assert "graph.json" in r.output and "Traceback" not in r.output, r.output


def test_clips_restrict_the_edges(fake_run, tmp_path):
    """--clips: every edge used comes from a matching clip; a pattern that matches nothing is exit 2."""
    manifest = json.loads((fake_run / "manifest.json").read_text())
    graph = json.loads((fake_run / "graph.json").read_text())
    names = [c["name"] for c in manifest["clips"]]
    clip_of = {e["id"]: names[e["clip"]] for e in graph["edges"]}
    turns = sorted({n for n in clip_of.values() if "turn" in n})
    if not turns:
        pytest.skip("no turning clip on this graph")
    r = cli("synth", fake_run, "--walk", "20", "--clips", "*turn*", "--json")
    if r.exit_code == 2:  # the turning clips alone form no cycle here: the message says so
        assert "no cycle" in r.output, r.output
    else:
        assert r.exit_code == 0, r.output
        s = json.loads(r.stdout)
        assert s["clips"] == "*turn*" and 0 < s["graph_edges_used"] < len(graph["edges"])
        assert all("turn" in clip_of[e] for e in s["edges"]), s["edges"]
    r = cli("synth", fake_run, "--walk", "5", "--clips", "*no-such-clip*")
    assert r.exit_code == 2 and "no edge" in r.output, r.output


def test_labels_restrict_the_edges(fake_run, tmp_path):
    """--labels FILE.csv [--label NAME]: only edges from the clips with those labels; names the run lacks
    are a warning (a library's labels file on a part of it), bad files and options are exit 2."""
    manifest = json.loads((fake_run / "manifest.json").read_text())
    graph = json.loads((fake_run / "graph.json").read_text())
    names = [c["name"] for c in manifest["clips"]]
    clip_of = {e["id"]: names[e["clip"]] for e in graph["edges"]}
    turns = {n for n in names if "turn" in n}  # the same selection as --clips '*turn*'
    if not turns & set(clip_of.values()):
        pytest.skip("no turning clip on this graph")
    rows = "".join(f"{n},{'turning' if n in turns else 'other'}\n" for n in names)
    labels = write(tmp_path / "labels.csv", "clip,label\n" + rows + "not-in-this-run,turning\n")
    r = cli("synth", fake_run, "--walk", "20", "--labels", labels, "--label", "turning", "--json")
    via_clips = cli("synth", fake_run, "--walk", "20", "--clips", "*turn*", "--json")
    assert r.exit_code == via_clips.exit_code, (r.output, via_clips.output)
    if r.exit_code == 2:
        assert "no cycle" in r.output, r.output
    else:
        assert r.exit_code == 0, r.output
        s = json.loads(r.stdout)
        assert all(clip_of[e] in turns for e in s["edges"]) and 0 < s["graph_edges_used"] < len(graph["edges"])
        assert s["edges"] == json.loads(via_clips.stdout)["edges"]
        sel = s["selection"]
        assert sel["labels"] == ["turning"] and sel["clips"] == len(turns) and sel["unknown_clips"] == ["not-in-this-run"]
    r = cli("synth", fake_run, "--walk", "5", "--labels", labels, "--json")  # no --label: every labelled clip
    assert r.exit_code == 0 and json.loads(r.stdout)["graph_edges_used"] == len(graph["edges"]), r.output
    assert "1 clip of" in r.stderr and "not-in-this-run" in r.stderr
    for args, needle in [(["--label", "sport"], "no clip in"), (["--label", "locomotion", "--clips", "*"], "not both")]:
        r = cli("synth", fake_run, "--walk", "5", "--labels", labels, *args)
        assert r.exit_code == 2 and needle in r.output, r.output
    r = cli("synth", fake_run, "--walk", "5", "--label", "x")
    assert r.exit_code == 2 and "goes with --labels" in r.output, r.output
    for text, needle in [("a,b,c\n", "expected two values"), ("a,x\na,y\n", "labelled both"),
                         ("clip,label\n", "no clip,label rows"), ("nope,x\n", "none of its clips")]:
        r = cli("synth", fake_run, "--walk", "5", "--labels", write(tmp_path / "bad.csv", text))
        assert r.exit_code == 2 and needle in r.output, (text, r.output)
    r = cli("synth", fake_run, "--walk", "5", "--labels", tmp_path / "absent.csv")
    assert r.exit_code == 2 and "cannot read" in r.output, r.output


# --- issue 13's paths on real and synthetic graphs ---------------------------------------------

# (graph, path) pairs the search does not walk to the end yet; the closing notes of issue 13 say why
_NOT_YET = {("example", "zigzag 90°"), ("example", "figure eight")}


@pytest.mark.parametrize("graph", ["shared", "shared+varied", "example"])
@pytest.mark.parametrize("shape", ["circle 3 m", "zigzag 90°", "spiral", "figure eight", "U-turn"])
def test_issue13_paths(graph, shape, request, tmp_path):
    """Each of issue 13's paths (bench/synth.py's shapes, scaled to the body) through `synth()` as the CLI
    runs it: the end reached with nothing of the path left, deviations within a loose guard (the bench
    table has the numbers against the issue's 6 % / 25 %), planning within 1 s per 10 s of motion plus
    the search's start-up."""
    from stmcl.stages.synth import SynthOptions, shape_paths, synth

    if graph == "shared" and not BANDAI_DIR.is_dir():  # its run falls back to the example graph: covered below
        pytest.skip(f"{BANDAI_DIR} absent")
    run = {"shared": lambda: request.getfixturevalue("snapped_run"),
           "shared+varied": lambda: request.getfixturevalue("varied_snap")[0],
           "example": lambda: request.getfixturevalue("example_run")}[graph]()
    if (graph, shape) in _NOT_YET:
        request.applymarker(pytest.mark.xfail(strict=True, reason="the search does not get past a bend this "
                                              "graph's motions do not turn within half a body height of"))
    from stmcl.stages.synth import load_graph

    h = load_graph(run).height
    pts = shape_paths(h)[shape]
    csv = write(tmp_path / "p.csv", "x,z\n" + "".join(f"{x:.3f},{z:.3f}\n" for x, z in pts))
    s = synth(run, SynthOptions("path", path_file=csv))
    m = s["metrics"]
    assert m["reached_end"] and m["distance_left"] == 0 and s["ok"], m
    assert m["path_max_deviation"] <= 0.5 * h + 1e-9  # what reached_end means: every path point walked
    assert m["mean_deviation"] <= 0.2 * h and m["max_deviation"] <= 0.6 * h, m
    assert s["timings"]["planning"] <= 0.1 * s["duration"] + 2.0, s["timings"]


def test_an_edge_from_a_hub_that_does_not_exist(fake_run, tmp_path):
    """graph.json edited into an edge from hub 999: exit 2 naming the edge, not a walk 'from hub 999'."""
    run = tmp_path / "RUN"
    shutil.copytree(fake_run, run)
    graph = json.loads((run / "graph.json").read_text())
    graph["edges"][0]["from"] = 999
    (run / "graph.json").write_text(json.dumps(graph))
    r = cli("synth", run, "--walk", "5")
    assert r.exit_code == 2 and "edge 0" in r.output and "hub 999 does not exist" in r.output, r.output


def test_gif_frames_show_the_figure_and_the_command_says_what_it_wrote(fake_run, tmp_path):
    """The GIF is drawn straight into palette images (a matplotlib figure per frame took 15 s for 30 s of
    motion): every frame shows the stick figure; the command says which pictures it wrote."""
    import numpy as np
    from PIL import Image

    r = cli("synth", fake_run, "--walk", 4, "--gif", tmp_path / "w.gif", "--preview", tmp_path / "w.png")
    assert r.exit_code == 0, r.output
    assert f"wrote {tmp_path / 'w.gif'} (" in r.output and f"wrote {tmp_path / 'w.png'}" in r.output, r.output
    with Image.open(tmp_path / "w.gif") as im:
        for k in range(im.n_frames):
            im.seek(k)
            dark = np.asarray(im.convert("L")) < 64
            assert 50 < dark.sum() < 0.2 * dark.size, (k, int(dark.sum()))  # a figure, not a blank or a blot
