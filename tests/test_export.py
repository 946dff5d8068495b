"""`stmcl export` and `synth -o FILE.glb`: read back by readers that are not ours.

The .glb is imported by Blender's own glTF importer (Debian's `blender`, in .ci/run) and its bones' world positions
compared with stmcl's forward kinematics of the same clips; the runtime graph is read with numpy alone, as the
README documents it, and played as a game loop would: plain cuts, each placed by its junction transform.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import cli, run_ok, stmcl

BLENDER = shutil.which("blender")
needs_blender = pytest.mark.skipif(BLENDER is None, reason="Blender (Debian's `blender`, its glTF importer) is not "
                                                           "installed: apt-get install blender")
READER = Path(__file__).parent / "readers" / "blender_gltf.py"
TOLERANCE_M = 1e-3  # the bound on joint positions, metres; what Blender gives back is ~1e-6 m off


def blender_read(glb: Path, tmp_path: Path) -> dict:
    """Blender's import of ``glb``: per action, the bone heads of each key frame, turned back to glTF's Y-up."""
    out = tmp_path / f"{glb.stem}.blender.json"
    p = subprocess.run([BLENDER, "-b", "--factory-startup", "--python-exit-code", "3", "--python", str(READER),
                        "--", str(glb), str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0 and out.exists(), p.stdout[-3000:] + p.stderr[-3000:]
    result = json.loads(out.read_text())
    for action in result["actions"].values():
        action["positions"] = {name: np.array([[f[name][0], f[name][2], -f[name][1]] for f in action["frames"]])
                               for name in action["frames"][0]}  # Blender's Z-up (x, −z, y) back to (x, y, z)
    return result


def fk_metres(bvh_motion) -> np.ndarray:
    from stmcl.skeleton import forward_kinematics

    return forward_kinematics(bvh_motion.skeleton, bvh_motion.values)[0] * 0.01


def run_files(run: Path) -> dict:
    return {str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run.rglob("*"))
            if p.is_file()}


@needs_blender
def test_blender_imports_every_edge_at_the_bvh_joint_positions(example_run, tmp_path):
    from stmcl.bvh import read_bvh
    from stmcl.gltf import node_names

    before = run_files(example_run)
    run_ok("export", example_run, "-o", tmp_path / "graph.glb")
    assert run_files(example_run) == before  # export only reads RUN
    graph = json.loads((example_run / "graph.json").read_text())
    files = {s["id"]: s["file"] for s in graph["snap"]["edges"]}
    result = blender_read(tmp_path / "graph.glb", tmp_path)
    assert result["armatures"] == 1 and result["meshes"] == 1
    assert len(result["actions"]) == len(graph["edges"])
    worst = 0.0
    for name, action in result["actions"].items():
        edge = int(name.split("_")[0].removeprefix("edge"))
        motion = read_bvh(example_run / files[edge])
        want = fk_metres(motion)
        assert len(action["keys"]) == motion.frames, name
        got = np.stack([action["positions"][n] for n in node_names(motion.skeleton)], axis=1)
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst < TOLERANCE_M, worst


@needs_blender
def test_synth_glb_is_the_bvh_it_would_write(example_run, tmp_path):
    from stmcl.bvh import read_bvh
    from stmcl.gltf import node_names

    run_ok("synth", example_run, "--walk", "4", "--seed", "3", "-o", tmp_path / "walk.bvh")
    run_ok("synth", example_run, "--walk", "4", "--seed", "3", "-o", tmp_path / "walk.glb")
    motion = read_bvh(tmp_path / "walk.bvh")
    (action,) = blender_read(tmp_path / "walk.glb", tmp_path)["actions"].values()
    got = np.stack([action["positions"][n] for n in node_names(motion.skeleton)], axis=1)
    assert got.shape[0] == motion.frames
    assert np.abs(got - fk_metres(motion)).max() < TOLERANCE_M


def read_runtime(path: Path) -> tuple[dict, dict]:
    """The runtime graph as the README documents it: the JSON, and its arrays from the .bin (numpy only)."""
    doc = json.loads(path.read_text())
    blob = (path.parent / doc["binary"]["file"]).read_bytes()
    assert hashlib.sha256(blob).hexdigest() == doc["binary"]["sha256"] and len(blob) == doc["binary"]["bytes"]
    arrays = {name: np.frombuffer(blob, dtype=a["dtype"], count=int(np.prod(a["shape"])), offset=a["offset"])
              .reshape(a["shape"]) for name, a in doc["binary"]["arrays"].items()}
    return doc, arrays


def quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q.astype(np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def play_edge(doc: dict, arrays: dict, edge: int) -> np.ndarray:
    """A game loop's forward kinematics of one edge: joint positions [F, J, 3] in metres, its own coordinates."""
    lo, hi = arrays["frame_offsets"][edge], arrays["frame_offsets"][edge + 1]
    joints = doc["skeleton"]["joints"]
    rot = quat_matrix(arrays["rotations"][lo:hi])
    trans = np.broadcast_to(np.array([j["offset"] for j in joints]), (hi - lo, len(joints), 3)).copy()
    trans[:, arrays["translated_joints"]] = arrays["translations"][lo:hi]
    g_rot, g_pos = np.empty_like(rot), np.empty_like(trans)
    for n, j in enumerate(joints):
        p = j["parent"]
        g_rot[:, n] = rot[:, n] if p < 0 else g_rot[:, p] @ rot[:, n]
        g_pos[:, n] = trans[:, n] if p < 0 else g_pos[:, p] + np.einsum("fab,fb->fa", g_rot[:, p], trans[:, n])
    return g_pos


def place(t, p: np.ndarray) -> np.ndarray:
    """The README's floor transform T = (θ, x0, z0) applied to points p [..., 3]."""
    th, x0, z0 = t
    c, s = np.cos(th), np.sin(th)
    return np.stack([c * p[..., 0] + s * p[..., 2] + x0, p[..., 1], -s * p[..., 0] + c * p[..., 2] + z0], -1)


def compose(t1, t2):
    th1, a1, b1 = t1
    th2, a2, b2 = t2
    c, s = np.cos(th1), np.sin(th1)
    return th1 + th2, c * a2 + s * b2 + a1, -s * a2 + c * b2 + b1


def test_runtime_graph_plays_with_plain_cuts(example_run, tmp_path):
    from stmcl.bvh import read_bvh

    out = tmp_path / "game" / "graph.runtime.json"
    out.parent.mkdir()
    s = json.loads(run_ok("export", example_run, "-o", out, "--json").stdout)
    assert [o["format"] for o in s["outputs"]] == ["runtime"] and (tmp_path / "game" / "graph.runtime.bin").exists()
    doc, arrays = read_runtime(out)
    graph = json.loads((example_run / "graph.json").read_text())
    assert doc["format"] == "stmcl-runtime-graph" and doc["units"] == "m"
    assert [e["id"] for e in doc["edges"]] == [e["id"] for e in graph["edges"]]
    files = {e["id"]: e["file"] for e in graph["snap"]["edges"]}
    for n, e in enumerate(doc["edges"]):  # each edge's poses are its snapped clip's
        assert np.abs(play_edge(doc, arrays, n) - fk_metres(read_bvh(example_run / files[e["id"]]))).max() < 1e-4
    rng, world, worst, edge = np.random.default_rng(7), (0.0, 0.0, 0.0), 0.0, 0
    for _ in range(60):  # a random walk: at each cut the next edge's first pose lands on this edge's last one
        lo, hi = arrays["next_offsets"][edge], arrays["next_offsets"][edge + 1]
        assert hi > lo, "an edge with no edge after it"
        k = int(rng.integers(lo, hi))
        nxt = int(arrays["next_edges"][k])
        assert doc["edges"][nxt]["from"] == doc["edges"][edge]["to"]
        ending = place(world, play_edge(doc, arrays, edge)[-1])
        world = compose(world, tuple(arrays["junctions"][k]))
        worst = max(worst, float(np.abs(place(world, play_edge(doc, arrays, nxt)[0]) - ending).max()))
        edge = nxt
    assert worst < TOLERANCE_M, worst  # C0 at every cut, snapped (the common poses), placed by A(e, e′) alone


def test_export_needs_no_force_and_follows_what_snap_kept(example_run, tmp_path):
    """GraphML and node-link JSON from a graph-only run and from a snapped one, each with graph.json's edges as
    they stand (snap's drops gone); .glb on a run not yet snapped: exit 2, saying what to run."""
    import networkx as nx

    run = tmp_path / "RUN"
    shutil.copytree(example_run, run)
    graph = json.loads((run / "graph.json").read_text())
    run_ok("export", run, "-o", tmp_path / "g.graphml", "-o", tmp_path / "g.json")
    g = nx.read_graphml(tmp_path / "g.graphml", force_multigraph=True)
    assert g.number_of_edges() == len(graph["edges"]) and g.number_of_nodes() == len(graph["hubs"])
    links = nx.node_link_graph(json.loads((tmp_path / "g.json").read_text()), edges="edges")
    assert sorted(k for _, _, k in links.edges(keys=True)) == sorted(e["id"] for e in graph["edges"])
    run_ok("-q", "graph", run, "--force")  # a graph-only run: the snapped clips gone
    before = run_files(run)
    run_ok("export", run, "-o", tmp_path / "h.graphml")
    p = stmcl("export", run, "-o", tmp_path / "h.glb")
    assert p.returncode == 2 and f"run `stmcl snap {run}` first" in p.stderr and not (tmp_path / "h.glb").exists()
    assert run_files(run) == before


@pytest.mark.parametrize("name, says", [("g.fbx", "name the file by its format"),
                                        (".glb", "name the file by its format"),
                                        ("missing/g.glb", "does not exist")])
def test_export_refuses_bad_outputs(example_run, tmp_path, name, says):
    r = cli("export", example_run, "-o", tmp_path / name)
    assert r.exit_code == 2 and says in r.output, r.output


def test_export_refuses_to_overwrite_the_runs_own_files(snapped):
    r = cli("export", snapped, "-o", snapped / "graph.json")
    assert r.exit_code == 2 and "graph.json" in r.output, r.output


def test_export_clips_picks_edges_and_is_refused_where_it_cannot(example_run, tmp_path):
    graph = json.loads((example_run / "graph.json").read_text())
    s = json.loads(run_ok("export", example_run, "-o", tmp_path / "w.runtime.json", "--clips", "*walk*",
                          "--json").stdout)
    doc = json.loads((tmp_path / "w.runtime.json").read_text())
    assert 0 < s["outputs"][0]["edges"] == len(doc["edges"]) < len(graph["edges"])
    assert all("walk" in e["clip_name"] for e in doc["edges"]), [e["clip_name"] for e in doc["edges"]]
    r = cli("export", example_run, "-o", tmp_path / "g.graphml", "--clips", "*walk*")
    assert r.exit_code == 2 and "--clips chooses the edges of .glb" in r.output, r.output


def test_the_glb_is_what_pygltflib_writes_for_the_same_model(example_run, tmp_path):
    """stmcl writes the glTF JSON itself (pygltflib's own conversion deep-copies every value: too slow for a
    library); pygltflib reads the file, and its own writer gives the same JSON and the same binary chunk."""
    import pygltflib

    run_ok("export", example_run, "-o", tmp_path / "g.glb")
    raw = (tmp_path / "g.glb").read_bytes()
    assert raw[:4] == b"glTF" and int.from_bytes(raw[4:8], "little") == 2
    assert int.from_bytes(raw[8:12], "little") == len(raw) and len(raw) % 4 == 0
    model = pygltflib.GLTF2().load_binary(tmp_path / "g.glb")
    theirs = b"".join(model.save_to_bytes())

    def json_chunk(data: bytes) -> dict:
        return json.loads(data[20:20 + int.from_bytes(data[12:16], "little")])

    assert json_chunk(raw) == json_chunk(theirs)
    assert model.binary_blob() == theirs[-len(model.binary_blob()):] and len(model.animations) > 0
