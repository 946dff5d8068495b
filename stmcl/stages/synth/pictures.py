"""Pictures of a synthesized motion: the preview (trajectory and filmstrip) and the GIF."""

from __future__ import annotations

import io
import math
import os

import numpy as np

from ...bvh import Skeleton
from ...images import pyplot
from ...run import atomic_save_figure, atomic_write_bytes
from .common import SynthError
from .graph import SnappedGraph


def _bones(skeleton: Skeleton, body: np.ndarray):
    inside = set(body.tolist())
    return [(j.parent, n) for n, j in enumerate(skeleton.joints) if j.parent >= 0 and n in inside
            and j.parent in inside]


def draw_preview(path, g: SnappedGraph, positions, xz, junctions, fpath=None, target=None, summary=None,
                 strip: int = 8):
    """Top-down root trajectory (over the path or target, hub visits marked) and a filmstrip of poses."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 9), dpi=100)
    grid = fig.add_gridspec(2, strip, height_ratios=[3, 1])
    ax = fig.add_subplot(grid[0, :])
    if fpath is not None:
        ax.plot(fpath.points[:, 0], fpath.points[:, 1], "-", color="0.6", lw=6, alpha=0.5, label="path")
    if target is not None:
        ax.plot([target[0]], [target[1]], "r*", ms=18, label="target")
        if target[2] is not None:
            h = math.radians(target[2])
            ax.annotate("", xy=(target[0] + 0.3 * g.height * math.sin(h), target[1] + 0.3 * g.height * math.cos(h)),
                        xytext=(target[0], target[1]), arrowprops={"arrowstyle": "->", "color": "r"})
    ax.plot(xz[:, 0], xz[:, 1], "-", color="C0", lw=1.5, label="root")
    j = np.asarray(junctions, dtype=np.int64)
    ax.plot(xz[j, 0], xz[j, 1], "o", color="C1", ms=4, label="hub visits")
    ax.plot(xz[:1, 0], xz[:1, 1], "g^", ms=10, label="start")
    ax.plot(xz[-1:, 0], xz[-1:, 1], "ks", ms=8, label="end")
    shown = np.linspace(0, len(xz) - 1, strip).round().astype(int)
    ax.plot(xz[shown, 0], xz[shown, 1], "x", color="C3", ms=8, label="filmstrip poses")
    for n, f in enumerate(shown):
        ax.annotate(str(n + 1), (xz[f, 0], xz[f, 1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()  # the floor seen from above (Y up): +X right, +Z down, so a left turn is drawn as one
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("x (corpus units)")
    ax.set_ylabel("z (corpus units), seen from above")
    if summary:
        ax.set_title(preview_title(summary), fontsize=10)
    bones = _bones(g.skeleton, g.body)
    lo = positions[:, g.body, 1].min()
    hi = positions[:, g.body, 1].max()
    half = max(2, int(round(0.25 * g.fps)))
    for n, f in enumerate(shown):
        a = fig.add_subplot(grid[1, n])
        step = xz[min(f + half, len(xz) - 1)] - xz[max(f - half, 0)]  # the way it travels here
        ang = math.atan2(step[0], step[1]) if np.hypot(*step) > 0.02 * g.height else 0.0
        d = np.array([math.sin(ang), math.cos(ang)])  # travel direction on the floor
        p = positions[f]
        across = (p[:, 0] - xz[f, 0]) * d[0] + (p[:, 2] - xz[f, 1]) * d[1]  # seen from its left side
        a.axhline(lo, color="0.5", lw=0.8)  # the floor
        for u, v in bones:
            a.plot([across[u], across[v]], [p[u, 1], p[v, 1]], "-", color="k", lw=1)
        a.set_xlim(-0.5 * (hi - lo), 0.5 * (hi - lo))
        a.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        a.set_aspect("equal")
        a.tick_params(labelsize=6)
        if n:
            a.set_yticklabels([])
        else:
            a.set_ylabel("height (corpus units)", fontsize=7)
        a.set_xlabel("along travel", fontsize=7)
        a.set_title(f"{n + 1}: {f / g.fps:.1f} s", fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, format=image_format(path, "--preview"))


IMAGE_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}


def image_format(path, option: str) -> str:
    """The picture format a file name asks for (PNG or JPEG); SynthError for any other."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in IMAGE_FORMATS:
        raise SynthError(f"{option} {path}: write a .png, .jpg or .jpeg file (not {ext or 'no extension'!r})")
    return IMAGE_FORMATS[ext]


def preview_title(summary: dict) -> str:
    """The preview's title as a sentence with units."""
    m = summary.get("metrics", {})
    head = {"walk": "Random walk", "path": "Path following", "target": "Reaching a target",
            "commands": "Steering by commands"}[summary["mode"]]
    text = f"{head}: {summary['duration']:.1f} s of motion on {summary['edge_count']} edges"
    if summary["mode"] == "path":
        text += (f"; the root stays {m['mean_deviation']:.1f} units from the path on average "
                 f"({m['max_deviation']:.1f} at most); " +
                 ("the end was reached." if m["reached_end"] else f"{m['distance_left']:.0f} units of path were left."))
    elif summary["mode"] == "target":
        text += ("; the target was reached" if m["reached"] else "; the target was not reached") + \
            f", {m['final_error']:.1f} units away at the end."
    elif summary["mode"] == "walk":
        text += f", {m['distinct_edges']} of them distinct (seed {m['seed']})."
    else:
        text += "."
    return text


def gif_timing(frames: int, fps: float, want_fps: float = 15.0, max_frames: int = 600):
    """Which motion frames a GIF shows and for how long: the whole motion, at ``want_fps`` or slower so
    that it stays within ``max_frames``; GIF delays are whole centiseconds, so each delay is rounded
    from the cumulative time (no drift: the GIF ends when the motion does). (indices, delays in ms, fps)."""
    duration = (frames - 1) / fps
    rate = max(1.0, min(want_fps, (max_frames - 1) / duration)) if duration > 0 else want_fps
    times: np.ndarray = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    if times[-1] < duration - 1e-9:
        times = np.append(times, duration)  # the last frame too: the GIF ends where the motion does
    idx = np.minimum(np.rint(times * fps).astype(int), frames - 1)
    ends = np.append(times[1:], times[-1] + 1.0 / rate)
    stamps = np.rint(np.concatenate([[0.0], ends]) * 100).astype(int)  # centiseconds
    return idx, np.maximum(np.diff(stamps), 1) * 10, rate


GIF_SIDE = 400  # pixels a side of the animated GIF


def oblique(p: np.ndarray, azimuth: float = 35.0, elevation: float = 20.0) -> np.ndarray:
    """Screen (right, up) of points [..., 3] seen by a camera above the floor (Y up, right-handed), turned
    ``azimuth`` degrees about Y from looking along −Z: at azimuth 0 +X is to the right and +Z toward the camera
    (right × up = toward: a true view, not a mirror image, which looking along +Z with +X to the right was:
    every left turn drawn as a right one), and nearer points lower."""
    az, el = math.radians(azimuth), math.radians(elevation)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    right = math.cos(az) * x - math.sin(az) * z
    toward = math.sin(az) * x + math.cos(az) * z  # toward the camera
    return np.stack([right, y * math.cos(el) - toward * math.sin(el)], -1)


def draw_gif(path, g: SnappedGraph, positions, xz) -> dict:
    """An animated stick figure (oblique view following the root) of the whole motion, drawn straight into
    Pillow images (a matplotlib figure saved per frame took 15 s for 30 s of motion); returns the frames shown
    and their rate."""
    from PIL import Image, ImageDraw  # pillow: optional (only --gif), ~0.01 s to import

    idx, delays, rate = gif_timing(len(positions), g.fps)
    bones = _bones(g.skeleton, g.body)
    scr = oblique(positions)
    trail = oblique(np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], -1))
    h, side = g.height, GIF_SIDE
    scale = side / (1.8 * h)  # the view: 0.9 h either side of the root, 1.0 h below it and 0.8 h above
    total = (len(positions) - 1) / g.fps
    palette = [255, 255, 255, 0, 0, 0, 31, 119, 180]  # 0 white, 1 black (figure, text), 2 blue (trail)
    images = []
    for f in idx:
        c = scr[f, g.motion_root]
        shift, flip = np.array([c[0] - 0.9 * h, c[1] + 0.8 * h]), np.array([scale, -scale])
        img = Image.new("P", (side, side), 0)  # drawn in the palette's colours: no quantizing a frame
        img.putpalette(palette)
        draw = ImageDraw.Draw(img)
        if f > 0:
            draw.line(((trail[:f + 1] - shift) * flip).ravel().tolist(), fill=2, width=1)
        joints = ((scr[f] - shift) * flip).tolist()
        for a, b in bones:
            draw.line(joints[a] + joints[b], fill=1, width=2)
        draw.text((8, 6), f"{f / g.fps:.2f} s of {total:.2f} s", fill=1)
        images.append(img)
    out = io.BytesIO()
    images[0].save(out, format="GIF", save_all=True, append_images=images[1:], duration=[int(d) for d in delays],
                   loop=0)
    atomic_write_bytes(path, out.getvalue())
    return {"frames": len(idx), "fps": round(rate, 4), "seconds": round(float(np.sum(delays)) / 1000, 3)}
