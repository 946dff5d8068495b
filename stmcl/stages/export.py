"""``stmcl export RUN -o FILE…``: the graph for other tools, read from RUN and never changing it.

Formats by the file's ending: ``.graphml`` and ``.json`` (node-link) hold graph.json's hubs and edges (networkx
reads both); ``.glb`` (glTF 2.0 binary) holds the snapped clips, one animation per edge on the skeleton, for
Blender, Unreal, Unity, Godot and three.js; ``.runtime.json`` (with its ``.runtime.bin`` beside it) is the
runtime graph a game loop plays with plain cuts: hubs, edges, every edge's poses and the junction transforms
A(e, e′) (README "Export"). All of them are read from graph.json as it stands, so after snap they hold what
snap kept, not the edges it dropped.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os

import numpy as np

from ..context import RunContext
from ..errors import StmclError
from ..gltf import METRES_PER_CM, local_quaternions, node_names, write_glb
from ..lock import stage_lock
from ..run import atomic_write_bytes, atomic_write_text, check_outputs, is_inside
from ..skeleton import local_translations
from .graph import export_graph
from .synth.graph import SnappedGraph, junction_alignment, load_graph

RUNTIME_FORMAT = "stmcl-runtime-graph"
RUNTIME_VERSION = 1
FORMATS = {".graphml": "graphml", ".json": "node-link", ".glb": "glb", ".runtime.json": "runtime"}
NEEDS_SNAP = {"glb", "runtime"}


class ExportError(StmclError):
    """An export that cannot be made: an unknown ending, a run not yet snapped for a format that needs clips."""


def format_of(path) -> str:
    """The format an output's ending names (``.runtime.json`` before ``.json``); ExportError for any other."""
    name = os.path.basename(os.fspath(path)).lower()
    for ending in sorted(FORMATS, key=len, reverse=True):
        if name.endswith(ending) and len(name) > len(ending):
            return FORMATS[ending]
    raise ExportError(f"-o {path}: name the file by its format: {', '.join(FORMATS)}")


def runtime_bin_path(path) -> str:
    """The binary file beside a runtime graph's JSON: NAME.runtime.json → NAME.runtime.bin."""
    path = os.fspath(path)
    return path[: -len(".json")] + ".bin"


def edge_name(row: dict) -> str:
    """An edge's animation name (of its :func:`_edge_rows` row): its id, hubs and clip, e.g.
    'edge12_h3-h5_walk_normal_001'."""
    return f"edge{row['id']}_h{row['from']}-h{row['to']}_{row['clip_name'] or row['clip']}"


def _edge_rows(g: SnappedGraph) -> list[dict]:
    ids, source, target, clip, start, end, _ = g.edges.as_lists()
    names = g.edges.extra("clip_name", "")
    return [{"id": ids[n], "from": source[n], "to": target[n], "clip": clip[n], "clip_name": names[n],
             "start": start[n], "end": end[n], "frames": int(g.frames[n]), "animation": n} for n in range(len(ids))]


def write_graph_glb(g: SnappedGraph, path, progress=None) -> dict:
    """Every edge of the snapped graph as an animation of one rig (see :mod:`stmcl.gltf`); the graph's hubs and
    edges (with each edge's animation index) in the scene's extras, each animation's edge in its own.
    ``progress(items, length)`` wraps the edges as they become animations."""
    rows = _edge_rows(g)
    extras = {"stmcl": {"fps": g.fps, "units": "m", "hubs": [int(h) for h in g.hubs], "edges": rows}}
    clips = ((edge_name(row), v) for row, v in zip(rows, g.values))
    size = write_glb(path, g.skeleton, progress(clips, len(rows)) if progress else clips, g.fps,
                     g.position_channels, extras=extras, clip_extras=[{"stmcl_edge": r} for r in rows])
    return {"format": "glb", "file": os.fspath(path), "bytes": size, "animations": len(rows),
            "joints": len(g.skeleton.joints)}


def runtime_arrays(g: SnappedGraph) -> dict[str, np.ndarray]:
    """The runtime graph's arrays: every edge's local joint rotations (xyzw) and its position-channel joints'
    local translations (metres), frames of all edges one after another; each edge's arrive and leave
    transforms; the junctions A(e, e′) as rows per edge (CSR: next_offsets, next_edges, junctions)."""
    moving = np.array([n for n, j in enumerate(g.skeleton.joints) if any(c.endswith("position") for c in j.channels)],
                      dtype=np.int32)
    rotations = [local_quaternions(g.skeleton, v) for v in g.values]
    translations = [local_translations(g.skeleton, v, g.position_channels)[:, moving] * METRES_PER_CM
                    for v in g.values]
    counts = np.array([len(s) for s in g.succ], dtype=np.int64)
    junctions = [np.stack(junction_alignment(g.arrive[n], g.leave[g.succ[n]]), -1) for n in range(len(g.succ))]
    in_metres = np.array([1.0, METRES_PER_CM, METRES_PER_CM])
    return {
        "frame_offsets": np.concatenate([[0], np.cumsum(g.frames)]).astype(np.int64),
        "rotations": np.concatenate(rotations).astype(np.float32),
        "translated_joints": moving,
        "translations": np.concatenate(translations).astype(np.float32),
        "arrive": g.arrive * in_metres,
        "leave": g.leave * in_metres,
        "next_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "next_edges": np.concatenate(g.succ).astype(np.int32) if len(g.succ) else np.zeros(0, np.int32),
        "junctions": (np.concatenate(junctions) * in_metres) if junctions else np.zeros((0, 3)),
    }


def write_runtime(g: SnappedGraph, path) -> dict:
    """The runtime graph: NAME.runtime.bin (the arrays, little-endian, each at an 8-byte aligned offset) then
    NAME.runtime.json (what they are, the skeleton, hubs and edges, the bin's SHA-256), each atomically."""
    arrays, parts, offset, index = runtime_arrays(g), [], 0, {}
    for name, a in arrays.items():
        data = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()
        index[name] = {"dtype": a.dtype.newbyteorder("<").str, "shape": list(a.shape), "offset": offset,
                       "bytes": len(data)}
        parts.append(data + b"\0" * (-len(data) % 8))
        offset += len(data) + (-len(data) % 8)
    blob = b"".join(parts)
    bin_path = runtime_bin_path(path)
    atomic_write_bytes(bin_path, blob)
    joints = [{"name": name, "parent": j.parent, "offset": (j.offset * METRES_PER_CM).tolist(),
               "rotates": any(c.endswith("rotation") for c in j.channels)}
              for name, j in zip(node_names(g.skeleton), g.skeleton.joints)]
    doc = {"format": RUNTIME_FORMAT, "version": RUNTIME_VERSION, "fps": g.fps, "units": "m", "up": "+y",
           "transform": "T = (theta, x0, z0): p -> (cos(theta) x + sin(theta) z + x0, y, "
                        "-sin(theta) x + cos(theta) z + z0), theta in radians, x0 and z0 in metres",
           "skeleton": {"joints": joints, "motion_root": g.motion_root},
           "hubs": [int(h) for h in g.hubs], "edges": _edge_rows(g),
           "binary": {"file": os.path.basename(bin_path), "bytes": len(blob),
                      "sha256": hashlib.sha256(blob).hexdigest(), "arrays": index}}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    return {"format": "runtime", "file": os.fspath(path), "binary": bin_path, "bytes": len(blob),
            "edges": len(g.edges), "junctions": int(arrays["next_offsets"][-1])}


def run_export(run, outputs: list, clips: str | None = None, progress=None) -> dict:
    """Write each of ``outputs`` (paths; the format by the ending, see FORMATS) from RUN (a folder or a
    RunContext), which stays as it is. ``clips``: for .glb and runtime graphs, only the edges from clips matching
    these comma-separated patterns (pruned again to a strongly connected core, as synth's --clips).
    ``progress(items, length)`` wraps the edges of each .glb as they are written. Returns {"outputs": [what each
    holds]}."""
    if not outputs:
        raise ExportError("give one or more outputs: -o FILE.glb, FILE.runtime.json, FILE.graphml or FILE.json")
    formats = [format_of(p) for p in outputs]
    needs_clips = sorted(NEEDS_SNAP & set(formats))
    if clips is not None and not needs_clips:
        raise ExportError("--clips chooses the edges of .glb and .runtime.json outputs; GraphML and node-link JSON "
                          "hold the whole graph")
    ctx = RunContext.of(run)
    graph = ctx.graph(needs=f"stmcl graph {ctx.path}")
    named = [(f"-o ({fmt})", p) for fmt, p in zip(formats, outputs)]
    named += [("-o (runtime binary)", runtime_bin_path(p)) for fmt, p in zip(formats, outputs) if fmt == "runtime"]
    check_outputs(named, ExportError, ctx.path)
    if needs_clips and graph.get("snap") is None:
        raise ExportError(f"{ctx.path}: {', '.join(needs_clips)} export needs the snapped clips; run `stmcl snap {ctx.path}` first "
                          "(GraphML and node-link JSON need only the graph)")
    writes_run = any(is_inside(p, ctx.path) for _, p in named)
    with stage_lock(ctx.path, "stmcl export") if writes_run else contextlib.nullcontext():
        g = load_graph(ctx, clips) if needs_clips else None
        done = []
        for fmt, path in zip(formats, outputs):
            if fmt in NEEDS_SNAP:
                assert g is not None  # loaded above for every format that needs it
                done.append(write_graph_glb(g, path, progress) if fmt == "glb" else write_runtime(g, path))
            else:
                export_graph(graph, path)
                done.append({"format": fmt, "file": os.fspath(path), "hubs": len(graph["hubs"]),
                             "edges": len(graph["edges"])})
    return {"run": ctx.path, "snapped": graph.get("snap") is not None, "outputs": done}


__all__ = ["ExportError", "FORMATS", "format_of", "run_export", "runtime_arrays", "runtime_bin_path"]
