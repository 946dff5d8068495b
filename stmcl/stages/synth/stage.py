"""The synth stage: inputs checked, a walk planned, the motion written and measured."""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ...bvh import Motion, Skeleton, write_bvh
from ...context import RunContext
from ...gltf import write_glb
from ...lock import stage_lock
from ...option_fields import option
from ...run import check_outputs, is_inside
from ...skeleton import forward_kinematics, quat_from_matrix
from .common import _round, _wrap, check_motion_seconds, SynthError
from .graph import load_graph
from .walks import Walk, frames_to_path_end, junction_frames, plan_random_walk, root_track, synthesize
from .paths import DEFAULT_BEAM, FloorPath, check_path, path_progress, plan_path, read_path_csv
from .target import checked_target, parse_target, plan_target
from .commands import command_report, plan_commands, read_commands_csv
from .pictures import draw_gif, draw_preview, image_format


MODES = ("walk", "path", "target", "commands")
OUTPUT_ENDINGS = (".bvh", ".glb")
DEFAULT_PLAN_LIMIT = 300.0  # seconds: a whole library's circle takes a few




@dataclass(frozen=True)
class SynthOptions:
    """The choices of ``stmcl synth``, named as its options. Lengths are in corpus units, times in seconds,
    angles in degrees."""

    mode: str = "walk"  # one of MODES (the CLI: which of --walk, --path, --target, --commands is given)
    seconds: float | None = option(None, "Random walk of this many seconds.", "number", flag="--walk",
                                   metavar="SECONDS")
    seed: int = option(0, "Seed of --walk: same seed, same file.", "integer", bounds=(0, None), metavar="N",
                       show_default=True)
    path_file: str | os.PathLike | np.ndarray | list | tuple | None = option(  # the API: also the points [N, 2]
        None, "Follow the floor polyline in FILE.csv (x,z rows in corpus units, the BVH's, usually cm; header 'x,z' "
        "optional), from the origin facing +Z.", "file", flag="--path", metavar="FILE.csv")
    target: str | np.ndarray | list | tuple | None = option(  # the API: also a tuple (x, z[, deg])
        None, "Reach X,Z (corpus units), facing DEG degrees if given (0 = facing +Z, 90 = +X), from the origin facing "
        "+Z, as soon as the graph allows.", "text", metavar="X,Z[,DEG]")
    commands_file: str | None = option(None, "Steering script: time,heading / time,speed / time,heading,speed rows "
                                       "(seconds, degrees, corpus units per second).", "file", flag="--commands",
                                       metavar="FILE.csv")
    duration: float | None = option(None, "Length of a --commands motion in seconds (default: last command + 3 s).",
                                    "number", metavar="SECONDS")
    start: int | None = option(None, "Start hub id (default: chosen by the planner / the seed).", "integer",
                               metavar="HUB")
    tolerance: float | None = option(None, "--target: arrival tolerance in corpus units (default 6 % of the "
                                     "skeleton's height).", "number", metavar="LENGTH")
    heading_tolerance: float = option(15.0, "--target: arrival heading tolerance in degrees.", "number",
                                      metavar="DEG", show_default=True)
    clips: str | None = option(None, "Only edges from clips whose names match, e.g. '*walk*,*run*' (hubs stay shared; "
                               "the graph is pruned again to a strongly connected core).", "text",
                               metavar="GLOB[,GLOB]")
    labels: str | None = option(None, "Only edges from the clips this clip,label CSV lists (clip names as in the "
                                "run's manifest).", "file", metavar="FILE.csv")
    label: str | None = option(None, "With --labels: only the clips with these labels, e.g. 'locomotion'.", "text",
                               metavar="NAME[,NAME]")
    beam: int = option(DEFAULT_BEAM, "--path: states the search keeps per step (wider: closer to the path, slower).",
                       "integer", bounds=(1, 100_000), metavar="N", show_default=True)
    output: str | None = option(None, "Write the motion to FILE.bvh, or FILE.glb (glTF 2.0 binary, metres).", "file",
                                short="-o", metavar="FILE.bvh|FILE.glb")
    preview: str | None = option(None, "PNG: top-down root trajectory and a filmstrip of poses.", "file",
                                 metavar="FILE.png")
    gif: str | None = option(None, "Animated stick figure (needs pillow).", "file", metavar="FILE.gif")
    plan_limit: float = option(DEFAULT_PLAN_LIMIT, "--path, --target: search at most this long, then write the best "
                               "motion found and exit 3.", "number", bounds=(0, None), min_open=True,
                               metavar="SECONDS", show_default=True)


def is_file_name(value) -> bool:
    return isinstance(value, (str, os.PathLike))


def path_points(value) -> np.ndarray:
    """The path of ``path_file``: a CSV file's x,z rows, or the points themselves (an array or sequence [N, 2])."""
    if value is None or is_file_name(value):
        return read_path_csv(value)
    try:
        pts = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SynthError(f"path_file: points must be numbers [[x, z], …], not {value!r}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise SynthError(f"path_file: points must be finite (x, z) pairs, shape [N, 2], not shape {pts.shape}")
    return check_path(pts, "path_file")


def target_of(value) -> tuple:
    """(x, z, heading° or None) of ``target``: the command line's "x,z[,deg]", or a sequence of 2 or 3 numbers."""
    if value is None or isinstance(value, str):
        return parse_target(value)
    try:
        numbers = np.array(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise SynthError(f"target must be (x, z) or (x, z, heading_deg), not {value!r}") from None
    return checked_target([float(v) for v in numbers], repr(value))


@dataclass(frozen=True)
class SynthMotion:
    """The motion synth made, as arrays (what it writes to ``output``): lengths in corpus units, Y up."""

    skeleton: Skeleton
    fps: float
    values: np.ndarray  # [F, C] channel values, as the BVH holds them
    positions: np.ndarray  # [F, J, 3] global joint positions
    position_channels: str  # how the values' position channels place their joints (the run's)

    @cached_property
    def rotations(self) -> np.ndarray:
        """[F, J, 4] global joint rotations, unit quaternions (w, x, y, z): made on first use (the command line
        never reads them)."""
        return quat_from_matrix(forward_kinematics(self.skeleton, self.values, self.position_channels)[1])

    @property
    def frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def joint_names(self) -> list[str]:
        return self.skeleton.names


def _check(options: SynthOptions) -> dict:
    """Every input read and checked before the graph loads: a bad CSV costs no time. Returns what was read."""
    mode = options.mode
    if mode not in MODES:
        raise SynthError(f"unknown mode {mode!r}")
    if options.output and os.path.splitext(os.fspath(options.output))[1].lower() not in OUTPUT_ENDINGS:
        raise SynthError(f"-o {options.output}: synth writes BVH or glTF binary; name the file .bvh or .glb")
    if options.preview:
        image_format(options.preview, "--preview")
    if options.gif:
        if os.path.splitext(os.fspath(options.gif))[1].lower() != ".gif":
            raise SynthError(f"--gif {options.gif}: write a .gif file")
        try:
            import PIL  # noqa: F401 - pillow is optional: only --gif needs it
        except ImportError:
            raise SynthError("--gif needs pillow (pip install pillow); use --preview for a PNG") from None
    inputs: dict = {}
    if mode == "walk":
        seconds = options.seconds
        if seconds is None or not (math.isfinite(seconds) and seconds > 0):
            raise SynthError(f"--walk: duration must be a positive number of seconds, not {seconds!r}")
        check_motion_seconds(seconds, f"--walk {seconds:g}")
    elif mode == "path":
        inputs["path"] = path_points(options.path_file)
    elif mode == "target":
        inputs["target"] = target_of(options.target)
    elif mode == "commands":
        inputs["commands"] = read_commands_csv(options.commands_file)
        duration = options.duration
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise SynthError(f"--duration must be a positive number of seconds, not {duration!r}")
        last = float(inputs["commands"]["time"][-1])
        check_motion_seconds(duration if duration is not None else last + 3.0,
                             f"--duration {duration:g}" if duration is not None else f"--commands (last at {last:g} s)")
    if isinstance(options.seed, bool) or not isinstance(options.seed, int) or options.seed < 0:
        raise SynthError(f"--seed must be a whole number ≥ 0, not {options.seed!r}")
    if not (isinstance(options.plan_limit, (int, float)) and options.plan_limit > 0):
        raise SynthError(f"--plan-limit must be a positive number of seconds, not {options.plan_limit!r}")
    tolerance = options.tolerance
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise SynthError(f"--tolerance must be a positive length, not {tolerance!r}")
    return inputs


def _plan(g, options: SynthOptions, inputs: dict):
    """The walk the mode asks for, what the planner says about it, and the floor path (path mode)."""
    mode, start = options.mode, options.start
    deadline = time.monotonic() + options.plan_limit
    info: dict = {}
    fpath = None
    if mode == "walk":
        assert options.seconds is not None  # _check refused a walk without its length
        walk = plan_random_walk(g, options.seconds, options.seed, start)
        info["start_hub"] = int(g.edges.source[walk.edges[0]])
    elif mode == "path":
        points = inputs["path"]
        length = float(np.sum(np.hypot(*np.diff(points, axis=0).T)))
        check_motion_seconds(length / max(g.typical_speed, 1e-9),
                             f"--path of length {length:.4g} at the graph's typical speed {g.typical_speed:.4g}/s")
        fpath = FloorPath(points, 0.04 * g.height)  # after the check: it is resampled finely
        walk, info = plan_path(g, fpath, start, options.beam, deadline)
        if not walk.edges and info["stopped_at_plan_limit"]:  # no level ran: one edge from the start, cut short
            first = int(g.out_edges[start if start is not None else g.hubs[0]][0])
            walk, info = Walk([first], walk.start), dict(info, start_hub=int(g.edges.source[first]))
        if not walk.edges:
            raise SynthError("the planner found no walk")
    elif mode == "target":
        target = inputs["target"]
        walk, info = plan_target(g, target[:2], target[2], start, options.tolerance, options.heading_tolerance,
                                 deadline=deadline)
    else:
        walk, info = plan_commands(g, inputs["commands"], options.duration, start)
    return walk, info, fpath


def _metrics(g, options: SynthOptions, inputs: dict, walk, info: dict, fpath, xz, psi) -> dict:
    """How well the motion did what the mode asked, measured on the motion as synthesized."""
    mode = options.mode
    if mode == "path":
        dev = fpath.distance(xz)
        # the whole path: how far each of its points is from the motion (a part not walked counts in full)
        walked = path_progress(xz, fpath, g.height)
        cover, left, end_error = walked["cover"], walked["left"], walked["end_error"]
        return {"mean_deviation": _round(dev.mean()), "max_deviation": _round(dev.max()),
                "path_mean_deviation": _round(cover.mean()), "path_max_deviation": _round(cover.max()),
                "path_length": _round(fpath.length), "end_error": _round(end_error),
                "reached_end": bool(walked["reached"]),
                "distance_left": _round(left),
                "search_levels": info["levels"], "search_beam": info["beam"],
                "search_reached_end": info["reached_in_search"],
                "stopped_at_plan_limit": info["stopped_at_plan_limit"]}
    if mode == "target":
        target = inputs["target"]
        err = float(np.hypot(xz[-1, 0] - target[0], xz[-1, 1] - target[1]))
        metrics = {"target": [target[0], target[1]] + ([target[2]] if target[2] is not None else []),
                   "reached": info["reached"], "time": _round((len(xz) - 1) / g.fps),
                   "final_error": _round(err), "tolerance": _round(info["tolerance"]),
                   "stopped_at_plan_limit": info["stopped_at_plan_limit"]}
        if target[2] is not None:
            metrics["final_heading_error_deg"] = _round(abs(math.degrees(float(_wrap(psi[-1] - math.radians(
                target[2]))))), 2)
        return metrics
    if mode == "commands":
        return {"commands": command_report(g, walk, info, psi)}
    return {"seed": options.seed, "distinct_edges": len(set(walk.edges)),
            "repeated_edges": len(walk.edges) - len(set(walk.edges))}


def write_motion(path, motion: Motion, position_channels: str) -> None:
    """The motion as BVH or, for a .glb, as glTF 2.0 binary: one animation named 'synth' (see stmcl.gltf)."""
    if os.path.splitext(os.fspath(path))[1].lower() == ".glb":
        write_glb(path, motion.skeleton, [("synth", motion.values)], motion.fps, position_channels)
    else:
        write_bvh(path, motion)


def synth(run, options: SynthOptions) -> dict:
    """:func:`synth_motion`'s summary (what ``--json`` prints)."""
    return synth_motion(run, options)[0]


def synth_motion(run, options: SynthOptions) -> tuple[dict, SynthMotion]:
    """Plan a walk in the snapped graph of RUN (a folder or a RunContext), write it (``output``) as BVH or
    glTF, return the summary and the motion. ``options.clips``: only edges from clips matching these
    comma-separated patterns (e.g. '*walk*,*run*': locomotion only); ``options.labels``: only edges from the
    clips a clip,label CSV lists (with ``label``: those with these labels). The summary's ``ok`` is false when
    a path's end or a target was not reached."""
    inputs = _check(options)
    t_load = time.perf_counter()
    ctx = RunContext.of(run)
    outputs = [("-o", options.output), ("--preview", options.preview), ("--gif", options.gif)]
    read = [p for p in (options.path_file, options.commands_file, options.labels) if is_file_name(p)]
    check_outputs(outputs, SynthError, ctx.path, inputs=[*ctx.clip_paths, *read])
    writes_run = any(path and is_inside(path, ctx.path) for _, path in outputs)
    with stage_lock(ctx.path, "stmcl synth") if writes_run else contextlib.nullcontext():
        return _synth(ctx, options, inputs, t_load)


def _synth(ctx: RunContext, options: SynthOptions, inputs: dict, t_load: float) -> tuple[dict, SynthMotion]:
    """synth once its outputs are checked (and RUN locked when they are inside it)."""
    g = load_graph(ctx, options.clips, options.labels, options.label)
    t_load = time.perf_counter() - t_load
    t_plan = time.perf_counter()
    walk, info, fpath = _plan(g, options, inputs)
    t_plan = time.perf_counter() - t_plan

    t_syn = time.perf_counter()
    motion = synthesize(g, walk)
    xz, psi, positions = root_track(g, motion)
    if options.mode == "path":  # end at the frame nearest the path's end once the walk got there
        # a prefix of the motion is the motion of the shorter walk (every step looks only backwards)
        walk.frames = n = frames_to_path_end(g, walk, xz, fpath.points[-1])
        motion = Motion(motion.skeleton, motion.frame_time, motion.values[:n], motion.path)
        xz, psi, positions = xz[:n], psi[:n], positions[:n]
    t_syn = time.perf_counter() - t_syn
    metrics = _metrics(g, options, inputs, walk, info, fpath, xz, psi)
    output, preview, gif = options.output, options.preview, options.gif
    summary = {
        "mode": options.mode, "run": g.run, "duration": _round((motion.frames - 1) / g.fps),
        "frames": motion.frames, "fps": g.fps, "edges": [int(g.edges.ids[e]) for e in walk.edges],
        "edge_count": len(walk.edges),
        "hubs_visited": [int(g.edges.source[walk.edges[0]])] + [int(g.edges.target[e]) for e in walk.edges],
        "start_hub": info.get("start_hub"), "metrics": metrics,
        "ok": bool(metrics.get("reached_end", True) and metrics.get("reached", True)),
        "clips": options.clips, "selection": g.selection, "graph_edges_used": len(g.edges),
        "timings": {"load": _round(t_load), "planning": _round(t_plan, 5), "synthesis": _round(t_syn)},
        "output": os.fspath(output) if output else None,
    }
    if output:
        write_motion(output, motion, g.position_channels)
    if preview:
        draw_preview(preview, g, positions, xz, junction_frames(g, walk), fpath, inputs.get("target"), summary)
        summary["preview"] = os.fspath(preview)
    if gif:
        summary["gif"] = dict(draw_gif(gif, g, positions, xz), file=os.fspath(gif))
    return summary, SynthMotion(motion.skeleton, g.fps, motion.values, positions, g.position_channels)
