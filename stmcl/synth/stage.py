"""The synth stage: inputs checked, a walk planned, the motion written and measured."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from ..bvh import write_bvh
from .common import _round, _wrap, SynthError
from .graph import load_graph
from .walks import junction_frames, plan_random_walk, root_track, synthesize
from .paths import FloorPath, path_progress, plan_path, read_path_csv
from .target import parse_target, plan_target
from .commands import command_report, plan_commands, read_commands_csv
from .pictures import draw_gif, draw_preview, image_format


MODES = ("walk", "path", "target", "commands")




def synth(run, mode: str, *, seconds=None, seed=0, path_file=None, target=None, commands_file=None,
          duration=None, start=None, output=None, preview=None, gif=None, tolerance=None,
          heading_tolerance=15.0, clips=None, labels=None, label=None, beam=192) -> dict:
    """Plan a walk in the snapped graph of RUN, write it as one BVH, return the summary. ``clips``: only
    edges from clips matching these comma-separated patterns (e.g. '*walk*,*run*': locomotion only);
    ``labels``: only edges from the clips a clip,label CSV lists (with ``label``: those with these labels).
    The summary's ``ok`` is false when a path's end or a target was not reached."""
    if mode not in MODES:
        raise SynthError(f"unknown mode {mode!r}")
    if preview:
        image_format(preview, "--preview")
    if gif:
        if os.path.splitext(os.fspath(gif))[1].lower() != ".gif":
            raise SynthError(f"--gif {gif}: write a .gif file")
        try:
            import PIL  # noqa: F401
        except ImportError:
            raise SynthError("--gif needs pillow (pip install pillow); use --preview for a PNG") from None
    inputs = {}
    if mode == "walk":
        if seconds is None or not (math.isfinite(seconds) and seconds > 0):
            raise SynthError(f"--walk: duration must be a positive number of seconds, not {seconds!r}")
    elif mode == "path":
        inputs["path"] = read_path_csv(path_file)
    elif mode == "target":
        target = parse_target(target)
    elif mode == "commands":
        inputs["commands"] = read_commands_csv(commands_file)
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise SynthError(f"--duration must be a positive number of seconds, not {duration!r}")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise SynthError(f"--tolerance must be a positive length, not {tolerance!r}")

    t_load = time.perf_counter()
    g = load_graph(run, clips, labels, label)
    t_load = time.perf_counter() - t_load
    t_plan = time.perf_counter()
    info: dict = {}
    fpath = None
    if mode == "walk":
        walk = plan_random_walk(g, seconds, seed, start)
        info["start_hub"] = int(g.src[walk.edges[0]])
    elif mode == "path":
        fpath = FloorPath(inputs["path"], 0.04 * g.height)
        walk, info = plan_path(g, fpath, start, beam)
        if not walk.edges:
            raise SynthError("the planner found no walk")
    elif mode == "target":
        walk, info = plan_target(g, target[:2], target[2], start, tolerance, heading_tolerance)
    else:
        walk, info = plan_commands(g, inputs["commands"], duration, start)
    t_plan = time.perf_counter() - t_plan

    t_syn = time.perf_counter()
    if mode == "path":  # end at the frame nearest the path's end once the walk got there
        full = synthesize(g, walk)
        xz, _, _ = root_track(g, full)
        lastn = int(g.frames[walk.edges[-1]])
        tail = np.arange(max(0, len(xz) - lastn), len(xz))
        dend = np.hypot(*(xz[tail] - fpath.points[-1]).T)
        walk.frames = int(tail[int(np.argmin(dend))]) + 1
    motion = synthesize(g, walk)
    xz, psi, positions = root_track(g, motion)
    t_syn = time.perf_counter() - t_syn
    metrics: dict = {}
    if mode == "path":
        dev = fpath.distance(xz)
        # the whole path: how far each of its points is from the motion (a part not walked counts in full)
        walked = path_progress(xz, fpath, g.height)
        cover, left, end_error = walked["cover"], walked["left"], walked["end_error"]
        metrics = {"mean_deviation": _round(dev.mean()), "max_deviation": _round(dev.max()),
                   "path_mean_deviation": _round(cover.mean()), "path_max_deviation": _round(cover.max()),
                   "path_length": _round(fpath.length), "end_error": _round(end_error),
                   "reached_end": bool(walked["reached"]),
                   "distance_left": _round(left),
                   "search_levels": info["levels"], "search_beam": info["beam"],
                   "search_reached_end": info["reached_in_search"]}
    elif mode == "target":
        err = float(np.hypot(xz[-1, 0] - target[0], xz[-1, 1] - target[1]))
        metrics = {"target": [target[0], target[1]] + ([target[2]] if target[2] is not None else []),
                   "reached": info["reached"], "time": _round((len(xz) - 1) / g.fps),
                   "final_error": _round(err), "tolerance": _round(info["tolerance"])}
        if target[2] is not None:
            metrics["final_heading_error_deg"] = _round(abs(math.degrees(float(_wrap(psi[-1] - math.radians(
                target[2]))))), 2)
    elif mode == "commands":
        metrics = {"commands": command_report(g, walk, info, psi)}
    elif mode == "walk":
        metrics = {"seed": seed, "distinct_edges": len(set(walk.edges)),
                   "repeated_edges": len(walk.edges) - len(set(walk.edges))}
    junctions = junction_frames(g, walk)
    summary = {
        "mode": mode, "run": os.fspath(run), "duration": _round((motion.frames - 1) / g.fps), "frames": motion.frames,
        "fps": g.fps, "edges": [g.edge_ids[e] for e in walk.edges], "edge_count": len(walk.edges),
        "hubs_visited": [int(g.src[walk.edges[0]])] + [int(g.dst[e]) for e in walk.edges],
        "start_hub": info.get("start_hub"), "metrics": metrics,
        "ok": bool(metrics.get("reached_end", True) and metrics.get("reached", True)),
        "clips": clips, "selection": g.selection, "graph_edges_used": len(g.edge_ids),
        "timings": {"load": _round(t_load), "planning": _round(t_plan, 5), "synthesis": _round(t_syn)},
        "output": os.fspath(output) if output else None,
    }
    if output:
        write_bvh(output, motion)
    if preview:
        draw_preview(preview, g, positions, xz, junctions, fpath, target, summary)
        summary["preview"] = os.fspath(preview)
    if gif:
        summary["gif"] = dict(draw_gif(gif, g, positions, xz), file=os.fspath(gif))
    return summary
