"""graph.png: hubs on a ring per component, edges as arrows whose width grows with their count, labels and ids
where they fit (readable from a few hubs to a thousand)."""

from __future__ import annotations

import re
import textwrap

import numpy as np

from .graph_model import GraphEdges
from .images import pyplot
from .run import atomic_save_figure


def _wrap_name(name: str, width: int) -> str:
    """A clip name on lines of about ``width`` characters, broken after '_' or '-' (never inside a word)."""
    lines = [""]
    for part in re.split(r"(?<=[_-])", name):
        if lines[-1] and len(lines[-1]) + len(part) > width:
            lines.append("")
        lines[-1] += part
    return "\n".join(lines)


LABELS_UP_TO = 30  # hubs in a picture with every hub's clip, time and members written beside it
IDS_UP_TO = 120  # hubs in a picture with every hub's id written in its marker


def ring_layout(hubs, groups: dict | None = None) -> tuple[dict, dict]:
    """Hub id → (x, y) and component → (centre x, centre y, radius): each component's hubs on a ring of its own,
    about one unit apart, the rings packed in rows, largest first (one ring where ``groups`` is None)."""
    members: dict = {}
    for h in hubs:
        members.setdefault((groups or {}).get(h.id, 0), []).append(h.id)
    order = sorted(members, key=lambda c: (-len(members[c]), c))
    radius = {c: max(1.2, len(members[c]) / (2 * np.pi)) for c in order}
    # rows about 1.4 times as wide as the rings' total area is tall: a landscape picture
    width = max(2.6 * radius[order[0]], 1.4 * np.sqrt(sum((2.6 * r) ** 2 for r in radius.values()))) if order else 1.0
    pos, rings, x, y, row_height = {}, {}, 0.0, 0.0, 0.0
    for c in order:
        d = 2.6 * radius[c]  # the ring, its loops and its title
        if x > 0 and x + d > width * 1.01:
            x, y, row_height = 0.0, y - row_height, 0.0
        cx, cy = x + d / 2, y - d / 2
        rings[c] = (cx, cy, radius[c])
        angle = 2 * np.pi * np.arange(len(members[c])) / len(members[c])
        for hid, a in zip(members[c], angle):
            pos[hid] = (cx + radius[c] * np.cos(a), cy + radius[c] * np.sin(a))
        x, row_height = x + d, max(row_height, d)
    return pos, rings


def _edge_paths(ends: np.ndarray, widths: np.ndarray, unit: float, thin: float, steps: int = 16) -> np.ndarray:
    """Arcs from each pair of hub positions ([E, 2, 2]) to the other, bending left as matplotlib's arc3 with
    rad 0.15 (so A → B and B → A stay apart), pulled back at both ends clear of the hub markers: [E, steps, 2]."""
    a, b = ends[:, 0], ends[:, 1]
    d = b - a
    control = (a + b) / 2 + 0.15 * np.stack([d[:, 1], -d[:, 0]], axis=1)
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    shrink = np.minimum(10 * thin / unit / length, 0.3)[:, None]  # 10 points, as a share of the arc
    t = shrink + (1 - 2 * shrink) * np.linspace(0.0, 1.0, steps)[None, :]  # [E, steps]
    t = t[..., None]
    return (1 - t) ** 2 * a[:, None] + 2 * t * (1 - t) * control[:, None] + t ** 2 * b[:, None]


def _arrow_heads(paths: np.ndarray, widths: np.ndarray, unit: float, thin: float) -> np.ndarray:
    """A filled triangle at each arc's end, pointing along it, sized as matplotlib's "-|>" of the same width."""
    if not len(paths):
        return np.zeros((0, 3, 2))
    tip, back = paths[:, -1], paths[:, -2]
    along = tip - back
    along /= np.maximum(np.hypot(along[:, 0], along[:, 1]), 1e-12)[:, None]
    across = np.stack([-along[:, 1], along[:, 0]], axis=1)
    scale = ((10 + 4 * widths) * thin / unit)[:, None]
    base = tip - 0.4 * scale * along
    return np.stack([tip, base + 0.2 * scale * across, base - 0.2 * scale * across], axis=1)


def _loop_paths(at: np.ndarray, centres: np.ndarray, steps: int = 24) -> np.ndarray:
    """A self-loop as a small ring just outside its hub, away from its component's ring centre: [L, steps, 2]."""
    out = at - centres
    out /= np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-9)[:, None]
    angle = np.linspace(0.0, 2 * np.pi, steps)
    ring = 0.2 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return (at + 0.3 * out)[:, None, :] + ring[None, :, :]


def _hub_texts(ax, hubs, pos, rings, groups, labels, unit: float) -> tuple[int, int]:
    """Each hub's id on its marker (up to IDS_UP_TO hubs) and its label outside its ring (up to LABELS_UP_TO):
    how many of each were drawn."""
    ids = len(hubs) if len(hubs) <= IDS_UP_TO else 0
    named = len(hubs) if len(hubs) <= LABELS_UP_TO else 0
    for h in hubs if ids or named else ():
        x, y = pos[h.id]
        if ids:
            ax.text(x, y, str(h.id), ha="center", va="center", fontsize=max(4.0, min(8.0, 0.4 * unit)), zorder=4)
        if named:
            cx, cy, r = rings[(groups or {}).get(h.id, 0)]
            lx, ly = cx + (x - cx) * (1 + 0.9 / r), cy + (y - cy) * (1 + 0.9 / r)
            name = _wrap_name(labels[h.id].split("\n")[0], 26)
            ax.text(lx, ly, name + "\n" + "\n".join(labels[h.id].split("\n")[1:]) + f"\n{len(h.members)} members",
                    ha="center", va="center", fontsize=6)
    return ids, named


def draw_graph(path, hubs, edges: GraphEdges, labels, title="", groups: dict | None = None,
               ring_titles: dict | None = None) -> dict:
    """Hubs on rings (one per component, ``groups``: hub id → component, ``ring_titles``: component → text),
    edges as arrows whose width grows with their count, self-loops as small rings; each hub's label only
    up to LABELS_UP_TO hubs, its id up to IDS_UP_TO, so that a picture of 1,000 hubs stays readable.
    Returns what it drew: {"hubs", "rings", "labels", "ids"}."""
    plt = pyplot()
    from matplotlib.collections import LineCollection, PolyCollection  # matplotlib: ~0.4 s to import, pictures only
    from matplotlib.lines import Line2D  # matplotlib: ~0.4 s to import, pictures only

    pos, rings = ring_layout(hubs, groups)
    xs = [x for x, _ in pos.values()] or [0.0]
    ys = [y for _, y in pos.values()] or [0.0]
    pad = 1.9 if len(hubs) <= LABELS_UP_TO else 1.0
    wide = max(max(xs) - min(xs), 2.0) + 2 * pad
    tall = max(max(ys) - min(ys), 2.0) + 2 * pad
    inches = 9 if len(hubs) <= LABELS_UP_TO else 12
    size = (inches, float(np.clip(inches * tall / wide, 0.5 * inches, 1.2 * inches)))
    unit = min(size[0] * 0.85 / wide, size[1] * 0.85 / tall) * 72  # points per layout unit (hubs ~1 unit apart)
    count: dict[tuple[int, int], int] = {}
    for pair in zip(edges.source.tolist(), edges.target.tolist()):
        count[pair] = count.get(pair, 0) + 1
    top = max(count.values()) if count else 1
    thin = min(1.0, max(0.25, unit / 40))  # lines and markers shrink with the spacing
    alpha = 0.55 * min(1.0, 300 / max(len(count), 1)) ** 0.5  # and fade where thousands would cover each other
    fig, ax = plt.subplots(figsize=size, dpi=100)
    pairs = sorted(count.items())
    widths = np.array([(0.6 + 3.5 * k / top) * thin for _, k in pairs])
    loops = np.array([s == t for (s, t), _ in pairs], dtype=bool)
    ends = np.array([(pos[s], pos[t]) for (s, t), _ in pairs]).reshape(-1, 2, 2)
    centres = np.array([rings[(groups or {}).get(s, 0)][:2] for (s, _), _ in pairs]).reshape(-1, 2)
    paths, heads = _edge_paths(ends[~loops], widths[~loops], unit, thin), _loop_paths(ends[loops, 0], centres[loops])
    # one collection per kind (not a patch per edge: a library's thousands of arrows took most of graph's drawing)
    ax.add_collection(LineCollection(list(paths) + list(heads), linewidths=np.concatenate([widths[~loops],
                                     widths[loops]]), colors="tab:blue", alpha=alpha, capstyle="round"))
    ax.add_collection(PolyCollection(list(_arrow_heads(paths, widths[~loops], unit, thin)), facecolors="tab:blue",
                                     edgecolors="none", alpha=alpha))
    most = max((len(h.members) for h in hubs), default=1)

    def area(members):  # marker area grows with the hub's member count, within its spacing
        return (0.6 * unit) ** 2 * (0.35 + 0.65 * members / most)

    drawn = {"hubs": len(hubs), "rings": len(rings), "labels": 0, "ids": 0}
    if hubs:
        xy = np.array([pos[h.id] for h in hubs])
        ax.scatter(xy[:, 0], xy[:, 1], s=area(np.array([len(h.members) for h in hubs])), c="tab:orange", zorder=3,
                   edgecolors="k", linewidths=0.5 * thin)
    drawn["ids"], drawn["labels"] = _hub_texts(ax, hubs, pos, rings, groups, labels, unit)
    if len(rings) > 1:
        for c, (cx, cy, r) in rings.items():
            text = (ring_titles or {}).get(c, f"component {c}")
            chars = max(10, int(2.6 * r * unit / (7 * 0.6)))  # what fits above the ring at 7 pt
            ax.text(cx, cy + r + 0.45, textwrap.fill(text, chars), ha="center", va="bottom",
                    fontsize=7, color="0.2", zorder=5, bbox={"boxstyle": "round", "fc": "white", "ec": "none",
                                                             "alpha": 0.8})
    sizes = sorted({1, max(1, top // 2), top})
    handles = [Line2D([], [], color="tab:blue", alpha=0.55, lw=(0.6 + 3.5 * k / top) * thin,
                      label=f"{k} edge{'s' if k > 1 else ''}") for k in sizes]
    members = sorted({min(len(h.members) for h in hubs), most}) if hubs else []
    handles += [ax.scatter([], [], s=area(m), c="tab:orange", edgecolors="k", label=f"hub of {m} members")
                for m in members]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.98, 1.0), fontsize=7, frameon=False,
              labelspacing=1.6, borderpad=1.0, title="edges between two hubs (width) · hubs (size)", title_fontsize=7)
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    ax.set_xlim(cx - wide / 2, cx + wide / 2)
    ax.set_ylim(cy - tall / 2, cy + tall / 2)
    ax.set_aspect("equal")
    ax.axis("off")
    # wrapped to the picture, and clear of the rings' titles (which may take two lines above the top ring)
    ax.set_title(textwrap.fill(title, int(size[0] * 72 / (9 * 0.6))), fontsize=9, pad=14 if len(rings) > 1 else 6)
    atomic_save_figure(fig, path, format="png", bbox_inches="tight")
    return drawn


__all__ = ["IDS_UP_TO", "LABELS_UP_TO", "draw_graph", "ring_layout"]
