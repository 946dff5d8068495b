"""``stmcl view RUN``: one self-contained HTML page that plays the snapped graph and lets a person steer.

The page carries everything inline (script, style, data; no network, no server): the skeleton, every
edge's snapped clip as global joint positions in its native place, each edge's ``arrive`` and ``leave``
transforms (the junction alignment A(e, e') = arrive[e] · leave[e']⁻¹ exactly as
:func:`stmcl.stages.synth.placements` composes them), hub members aligned to their medoid with the common pose, the
distance overview (when the run has one) and any BVH motions given with ``--motion``.

Joint positions travel quantized (POSITION_STEPS steps per body height, under a millimetre for a person),
as differences from the previous frame of the same edge (or pose of the same hub) in varints, deflated and
base64: about 10× smaller than float32, so a library's graph stays a page a browser opens (issue 22). The player in ``stmcl/viewer/viewer.js`` plays edges with plain cuts, as
``stmcl synth`` does: same clips, same alignment, so what a person steers is what synth writes.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import logging
import os
import re
import zlib
from importlib import resources
from typing import cast

import numpy as np

from .. import floor
from ..bvh import read_bvh
from ..context import RunContext
from ..errors import RunError
from ..images import min_pool, pyplot, read_exr
from ..lock import stage_lock
from ..run import atomic_write_text, check_outputs, check_recorded, is_inside
from ..skeleton import forward_kinematics
from .synth import load_graph

log = logging.getLogger("stmcl")


class ViewError(RunError):
    """Bad view input: a run that is not snapped, an unreadable motion file, an unwritable output."""


POSITION_STEPS = 2048  # quantization steps per body height: 0.8 mm for a 1.7 m person (errors ≤ 0.4 mm)


def _b64(a: np.ndarray) -> str:
    """float32 little-endian bytes of ``a``, deflated, base64 (the page inflates them into a Float32Array)."""
    return base64.b64encode(zlib.compress(np.ascontiguousarray(a, dtype="<f4").tobytes(), 6)).decode("ascii")


PACK_ROWS = 1 << 14  # rows packed at a time: a library's page holds ~10⁷ coordinates, their temporaries ~40 B each


def pack_positions(a: np.ndarray, starts, step: float) -> str:
    """Rows of ``a`` [R, ...] as round(a / step), each row but a segment's first (``starts``, row indices) as
    its difference from the row before, zigzag varints (most take one byte), deflated, base64. The page adds
    them back up per segment and multiplies by ``step``; :func:`unpack_positions` is the same in numpy. Packed
    PACK_ROWS rows at a time into one deflate stream, so memory stays bounded on a whole library's page."""
    a = np.asarray(a)
    if a.size and np.round(np.abs(a).max() / step) >= 2**30:
        raise ViewError(f"joint positions reach {np.abs(a).max():.4g}: too far from the origin to quantize "
                        f"in steps of {step:.3g}")
    first = np.asarray(starts, dtype=np.int64)
    deflate, out, before = zlib.compressobj(6), [], 0  # before: the last row of the slice before, quantized
    for lo in range(0, len(a), PACK_ROWS):
        hi = min(lo + PACK_ROWS, len(a))
        q = np.round(np.asarray(a[lo:hi], dtype=np.float64) / step).astype(np.int64)
        d = q.copy()
        d[1:] -= q[:-1]
        d[0] -= before
        here = first[(first >= lo) & (first < hi)] - lo
        d[here] = q[here]
        before = q[-1]
        out.append(deflate.compress(_varints(((d << 1) ^ (d >> 63)).ravel())))  # zigzag: 0, -1, 1 … → 0, 1, 2 …
    out.append(deflate.flush())
    return base64.b64encode(b"".join(out)).decode("ascii")


def _varints(z: np.ndarray) -> bytes:
    """Unsigned integers below 2³⁵ as little-endian base-128 varints (7 bits a byte, the high bit: more follow)."""
    count = 1 + cast(np.ndarray, sum((z >= 1 << (7 * k)).astype(np.int64) for k in range(1, 5)))
    groups = np.stack([(z >> (7 * k)) & 0x7F | ((count > k + 1) << 7) for k in range(5)], axis=1)
    return groups.astype(np.uint8)[np.arange(5)[None, :] < count[:, None]].tobytes()


def unpack_positions(text: str, starts, step: float, shape) -> np.ndarray:
    """What the page decodes from :func:`pack_positions` (float64 here, float32 there)."""
    raw = np.frombuffer(zlib.decompress(base64.b64decode(text)), dtype=np.uint8).astype(np.int64)
    z: np.ndarray = np.zeros(0, np.int64)
    if len(raw):
        last = np.nonzero(raw < 0x80)[0]  # each varint's last byte
        begin = np.concatenate([[0], last[:-1] + 1])
        shift = 7 * (np.arange(len(raw)) - np.repeat(begin, last - begin + 1))
        z = np.add.reduceat((raw & 0x7F) << shift, begin)
    d = ((z >> 1) ^ -(z & 1)).reshape(shape)
    bounds = [int(x) for x in starts] + [len(d)]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        d[lo:hi] = np.cumsum(d[lo:hi], axis=0)
    return d * step


def _hub_members(ctx: RunContext, g, graph: dict) -> tuple[np.ndarray, list[dict]]:
    """Per hub: the common pose (the snapped first frame of an edge leaving it) and
    each member's original pose from the corpus, all rigidly aligned (about y, on the floor) onto the
    medoid; [rows, J, 3] and per hub its slice and member labels."""
    corpus = ctx.corpus
    names = [c.name for c in corpus.clips]
    rows, out = [], []
    start = 0
    for h in graph["hubs"]:
        med = corpus.clips[h["medoid"]["clip"]].positions[h["medoid"]["frame"]]
        leaving = g.out_edges.get(h["id"])  # every hub of the graph's edges has one (load_graph checks)
        if leaving is None:
            continue
        common = g.positions[leaving[0]][0]
        poses = [common] + [corpus.clips[m["clip"]].positions[m["frame"]] for m in h["members"]]
        for p in poses:
            th, x0, z0 = floor.align_frames(med[g.body], p[g.body])
            rows.append(floor.apply_points((np.array([th]), np.array([x0]), np.array([z0])), p[None])[0])
        out.append({"hub": h["id"], "offset": start, "count": len(poses),
                    "members": [f"{names[m['clip']]} @ {m['frame']}" for m in h["members"]]})
        start += len(poses)
    return np.array(rows, dtype=np.float32), out


def _components(graph: dict, g) -> list[dict]:
    """The kept components (graph.json's summary), each with a label and its first edge (an index into the
    page's edges); empty where the graph is one component or names none."""
    first: dict[int, int] = {}
    for n, component in enumerate(g.edges.component.tolist()):
        if component >= 0:
            first.setdefault(component, n)
    if len(first) < 2:
        return []
    about = {c["index"]: c for c in graph.get("summary", {}).get("components", [])}
    out = []
    for c, n in sorted(first.items()):
        info = about.get(c, {})
        families = ", ".join(f["family"] for f in info.get("families", [])[:3])
        share = f", {100 * info['share']:.0f}% of the frames" if "share" in info else ""
        out.append({"index": c, "first_edge": n, "label": f"{c}: {families or 'component'}{share}"})
    return out


def _overview(run, manifest: dict, limit: int = 512) -> dict | None:
    """The run's distance overview (RUN/distances/overview.exr) as a PNG (√D, magma, min-pooled to at
    most ``limit`` pixels a side), with the frames each pixel stands for and the clips' first frames."""
    path = os.path.join(run, "distances", "overview.exr")
    if not os.path.isfile(path):
        return None
    try:
        check_recorded(run, manifest, "distances/overview.exr")
    except RunError as exc:  # as a damaged image: said in the panel and on stderr, the page still made
        log.warning("%s", exc)
        return {"error": str(exc)}
    try:
        d, header = read_exr(path)
    except Exception as exc:  # a damaged image must not cost the page: said in the panel instead
        return {"error": f"{path}: unreadable ({exc})"}
    factor = int(str(header.get("pool_factor", "1")).strip("b'\"") or 1)
    q = max(1, -(-d.shape[0] // limit))
    d = min_pool(d, q)
    img = np.sqrt(np.where(np.isfinite(d), d, np.nan))
    plt = pyplot()

    buf = io.BytesIO()
    finite = img[np.isfinite(img)]
    vmax = float(np.quantile(finite, 0.98)) if finite.size else 1.0
    plt.imsave(buf, np.nan_to_num(img, nan=vmax), cmap="magma", vmin=0.0, vmax=vmax, format="png")
    starts = np.concatenate([[0], np.cumsum([c["frames"] for c in manifest["clips"]])]).tolist()
    return {"png": base64.b64encode(buf.getvalue()).decode("ascii"), "pixels": int(d.shape[0]),
            "frames_per_pixel": factor * q, "clip_starts": starts, "max_sqrt_distance": vmax}


def _motion(path, fps_hint: float, position_channels: str) -> tuple[dict, np.ndarray]:
    """A BVH file's joint positions [F, J, 3] and what the page needs to draw it (its own skeleton)."""
    try:
        m = read_bvh(path)
    except OSError as exc:
        raise ViewError(f"--motion {path}: cannot read ({exc.strerror or exc})") from None
    p = forward_kinematics(m.skeleton, m.values, position_channels)[0]
    if not np.all(np.isfinite(p)):
        raise ViewError(f"--motion {path}: joint positions are not finite")
    return {"name": os.path.basename(os.fspath(path)), "fps": 1.0 / m.frame_time if m.frame_time > 0 else fps_hint,
            "frames": int(m.frames), "joints": list(m.skeleton.names), "parents": m.skeleton.parents.tolist()}, p


def view_data(run, motions=()) -> tuple[dict, dict]:
    """The page's data: a JSON-able description and the arrays it refers to (by name; float, as the page
    decodes them: those named in ``quantized`` travel as pack_positions, the others as float32)."""
    ctx = RunContext.of(run)
    run, manifest = ctx.path, ctx.manifest
    g = load_graph(ctx)
    graph = g.document
    names = ctx.clip_names
    offsets = np.concatenate([[0], np.cumsum(g.frames)]).astype(int)
    edges = []
    for n, (eid, a, b, c, s, t, component) in enumerate(zip(*g.edges.as_lists())):
        edges.append({"id": eid, "from": a, "to": b, "clip": names[c], "start": s, "end": t,
                      "frames": int(g.frames[n]), "offset": int(offsets[n]), "seconds": round(float(g.seconds[n]), 6),
                      "speed": round(float(g.speed[n]), 4), "component": component if component >= 0 else None,
                      "arrive": [float(v) for v in g.arrive[n]],
                      "leave": [float(v) for v in g.leave[n]]})
    heading = np.concatenate([g.local_heading[n] + g.first_frame[n][0] for n in range(len(g.edges))])
    positions = np.concatenate(g.positions)
    members, hubs = _hub_members(ctx, g, graph)
    clip_edges: dict[str, list[int]] = {}
    for n, e in enumerate(edges):
        clip_edges.setdefault(e["clip"], []).append(n)
    clips = [{"name": c["name"], "frames": int(c["frames"]), "seconds": round((c["frames"] - 1) / g.fps, 3),
              "edges": clip_edges.get(c["name"], [])} for c in manifest["clips"]]
    arrays = {"positions": positions, "heading": heading, "members": members}
    motion_meta = []
    for k, path in enumerate(motions):
        meta, p = _motion(path, g.fps, g.position_channels)
        same = meta["joints"] == list(g.skeleton.names)  # the graph's skeleton: its motion root and body
        meta["root"] = int(g.motion_root) if same else 0
        meta["body"] = [int(j) for j in g.body] if same else list(range(len(meta["joints"])))
        meta["array"] = f"motion{k}"
        arrays[meta["array"]] = p
        motion_meta.append(meta)
    floor_y = float(min([positions[..., 1].min()] + [arrays[m["array"]][..., 1].min() for m in motion_meta]))
    step = g.height / POSITION_STEPS
    quantized = {"positions": {"step": step, "starts": [int(x) for x in offsets[:-1]]},
                 "members": {"step": step, "starts": [h["offset"] for h in hubs]}}
    quantized.update({m["array"]: {"step": step, "starts": [0]} for m in motion_meta})
    data = {
        "run": os.path.basename(os.path.abspath(run)), "fps": g.fps, "height": g.height,
        "joints": list(g.skeleton.names), "parents": g.skeleton.parents.tolist(), "root": int(g.motion_root),
        "body": [int(j) for j in g.body],  # joints a floor transform moves (static helpers above the root are not drawn)
        "floor_y": floor_y, "edges": edges, "hubs": hubs, "clips": clips,
        "components": _components(graph, g), "start_edge": int(np.argmax(g.edges.source == g.moving_start_hub())),
        "typical_speed": round(g.typical_speed, 4), "motions": motion_meta,
        "overview": _overview(run, manifest),
        "summary": {k: graph.get("summary", {}).get(k) for k in ("hubs", "edges", "coverage")},
        "shapes": {name: list(a.shape) for name, a in arrays.items()},
        "quantized": quantized,  # joint positions: see pack_positions (the others are float32)
    }
    return data, arrays


def render_page(data: dict, arrays: dict) -> str:
    """The HTML text: the template with style, script and data inlined."""
    folder = resources.files("stmcl") / "viewer"
    html = (folder / "viewer.html").read_text(encoding="utf-8")
    css = (folder / "viewer.css").read_text(encoding="utf-8")
    js = (folder / "viewer.js").read_text(encoding="utf-8")
    quantized = data.get("quantized", {})
    packed = {k: pack_positions(v, quantized[k]["starts"], quantized[k]["step"]) if k in quantized else _b64(v)
              for k, v in arrays.items()}
    # allow_nan=False: a NaN or an infinity would be JSON no browser parses (a dead page); < > & as escapes, so
    # no name (``</script>``, ``<!--<script>``) can end or re-enter the script element
    blob = json.dumps({"data": data, "arrays": packed}, separators=(",", ":"), allow_nan=False)
    blob = blob.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    title = f"stmcl view: {data['run']}".replace("&", "&amp;").replace("<", "&lt;")
    inline = {"{{TITLE}}": title, "/*{{CSS}}*/": css, "/*{{DATA}}*/": blob, "/*{{JS}}*/": js}
    # one pass over the template: what is inlined is never searched for placeholders (a clip named /*{{JS}}*/)
    return re.sub("|".join(map(re.escape, inline)), lambda m: inline[m.group(0)], html)


def write_view(run, output=None, motions=()) -> dict:
    """Write RUN's page (default RUN/view.html; RUN a folder or a RunContext) atomically; a summary of what
    it holds."""
    run_path = run.path if isinstance(run, RunContext) else os.fspath(run)
    output = os.fspath(output) if output else os.path.join(run_path, "view.html")
    check_outputs([("-o", output)], ViewError, run_path, own=("view.html",), inputs=motions)  # before loading
    # the lock only when the page goes into RUN: a run on a read-only archive can still be viewed with -o elsewhere
    writes_run = is_inside(output, run_path)
    with stage_lock(run_path, "stmcl view") if writes_run else contextlib.nullcontext():
        ctx = RunContext.of(run)
        check_outputs([("-o", output)], ViewError, run_path, own=("view.html",), inputs=[*motions, *ctx.clip_paths])
        data, arrays = view_data(ctx, motions)
        page = render_page(data, arrays)
        try:
            atomic_write_text(output, page)
        except OSError as exc:
            raise ViewError(f"-o {output}: cannot write ({exc.strerror or exc})") from None
    return {"output": output, "bytes": len(page.encode("utf-8")), "edges": len(data["edges"]),
            "hubs": len(data["hubs"]), "frames": int(arrays["positions"].shape[0]),
            "motions": [m["name"] for m in data["motions"]], "overview": data["overview"] is not None}


__all__ = ["ViewError", "pack_positions", "render_page", "unpack_positions", "view_data", "write_view"]
