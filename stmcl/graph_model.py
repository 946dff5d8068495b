"""The graph's edges in memory, one shape for every stage: parallel arrays of graph.json's edge fields.

Hub choice builds them along the clips, the graph stage prunes them to their strongly connected core, snap,
synth, view and export read them back from graph.json (``GraphEdges.from_rows(graph["edges"])``) and snap
writes what it keeps with ``to_rows()``: graph.json stays the format on disk, the same rows to the byte.
A leaf module (numpy; scipy inside the one function that needs it).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

# the model's arrays and graph.json's keys for them (``component`` aside: a row may lack it)
ROW_KEYS = {"ids": "id", "source": "from", "target": "to", "clip": "clip", "start": "start", "end": "end"}


@dataclass(frozen=True)
class Component:
    """A strongly connected component of the hub graph with at least one edge inside it."""

    hubs: frozenset  # hub ids
    edges: tuple  # ids of the edges inside it (both ends in hubs), in edge order
    frames: int  # frames those edges carry: what a character can play inside it

    @property
    def key(self) -> tuple:
        """The one kept by default comes first: most frames (what the user has), then hubs, edges."""
        return (self.frames, len(self.hubs), len(self.edges), -min(self.hubs))


def _where_each(values: np.ndarray) -> dict[int, np.ndarray]:
    """Each value (ascending) → the indices where ``values`` holds it, ascending: one sort, not a scan per value."""
    if not len(values):
        return {}
    order = np.argsort(values, kind="stable")
    bounds = np.flatnonzero(np.diff(values[order])) + 1
    return dict(zip(values[order][np.r_[0, bounds]].tolist(), np.split(order, bounds)))


@dataclass(frozen=True, eq=False)
class GraphEdges:
    """Directed edges between hubs, each a piece of one clip: edge k is hub ``source[k]`` → ``target[k]``
    playing frames ``start[k]`` … ``end[k]`` of clip ``clip[k]``; ``ids`` are graph.json's edge ids,
    ``component`` the strongly connected component the graph stage kept it in (−1: none recorded). All int64."""

    ids: np.ndarray
    source: np.ndarray
    target: np.ndarray
    clip: np.ndarray
    start: np.ndarray
    end: np.ndarray
    component: np.ndarray
    # the graph.json rows they were read from (() when made here): their other keys (clip_name, seconds …)
    # and key order come back in to_rows, so a graph.json read and written again stays byte for byte the same
    rows: tuple = field(default=(), repr=False)

    def __post_init__(self):
        for name in (*ROW_KEYS, "component"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.int64).reshape(-1))
        if any(len(getattr(self, name)) != len(self.ids) for name in (*ROW_KEYS, "component")) or \
                (self.rows and len(self.rows) != len(self.ids)):
            raise ValueError("GraphEdges: arrays (and rows) of different lengths")

    @classmethod
    def from_rows(cls, rows: Iterable[dict]) -> GraphEdges:
        """graph.json's edge rows (``{"id", "from", "to", "clip", "start", "end"}``, maybe ``component``)."""
        rows = tuple(rows)

        def column(key: str) -> np.ndarray:
            return np.array([r[key] for r in rows], dtype=np.int64)

        component = np.array([-1 if r.get("component") is None else r["component"] for r in rows], dtype=np.int64)
        return cls(column("id"), column("from"), column("to"), column("clip"), column("start"), column("end"),
                   component, rows)

    def to_rows(self) -> list[dict]:
        """graph.json's edge rows: each read row with the model's values (Python ints), keys in its order;
        ``component`` where the row had one (null for −1) or the model has one."""
        out = []
        for k, values in enumerate(zip(*self.as_lists())):
            row = dict(self.rows[k]) if self.rows else {}
            row.update(zip(ROW_KEYS.values(), values[:-1]))
            if values[-1] >= 0 or "component" in row:
                row["component"] = values[-1] if values[-1] >= 0 else None
            out.append(row)
        return out

    def as_lists(self) -> list[list[int]]:
        """ids, source, target, clip, start, end and component as lists of Python ints: for JSON and loops."""
        return [getattr(self, name).tolist() for name in (*ROW_KEYS, "component")]

    def extra(self, key: str, default=None) -> list:
        """A key of the rows the model holds no array for (``clip_name``, ``seconds``), per edge."""
        return [r.get(key, default) for r in self.rows] if self.rows else [default] * len(self)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def frames(self) -> np.ndarray:
        """Frames each edge carries (end − start: its two hub frames count once, as in a walk)."""
        return self.end - self.start

    def take(self, which) -> GraphEdges:
        """The edges at ``which``: indices, a boolean mask or a slice, in that order."""
        k = np.arange(len(self))[which]
        return GraphEdges(self.ids[k], self.source[k], self.target[k], self.clip[k], self.start[k], self.end[k],
                          self.component[k], tuple(self.rows[i] for i in k) if self.rows else ())

    def id_mask(self, ids: Iterable[int]) -> np.ndarray:
        """True at each edge whose id is one of ``ids``."""
        return np.isin(self.ids, np.fromiter(ids, dtype=np.int64))

    def without(self, ids: Iterable[int]) -> GraphEdges:
        """The edges whose ids are not among ``ids``, in order."""
        return self.take(~self.id_mask(ids))

    @cached_property
    def _position(self) -> dict[int, int]:
        return {eid: k for k, eid in enumerate(self.ids.tolist())}

    def index_of(self, edge_id: int) -> int:
        """The index of the edge with this id (KeyError when none has it)."""
        return self._position[int(edge_id)]

    def out_edges(self) -> dict[int, np.ndarray]:
        """Hub → the indices of the edges leaving it, in edge order (only hubs some edge leaves)."""
        return _where_each(self.source)

    def in_edges(self) -> dict[int, np.ndarray]:
        """Hub → the indices of the edges arriving at it, in edge order (only hubs some edge reaches)."""
        return _where_each(self.target)

    def strong_components(self, hub_count: int) -> list[Component]:
        """Every strongly connected component that has an edge inside, the default one first (``Component.key``)."""
        from scipy.sparse import coo_matrix  # scipy: ~0.2 s to import, not needed at start-up
        from scipy.sparse.csgraph import connected_components  # scipy: ~0.2 s to import, not needed at start-up

        if not len(self):
            return []
        g = coo_matrix((np.ones(len(self)), (self.source, self.target)), shape=(hub_count, hub_count)).tocsr()
        _, labels = connected_components(g, directed=True, connection="strong")
        inside = np.flatnonzero(labels[self.source] == labels[self.target])
        hubs_of: dict[int, list[int]] = {}
        for hub, label in enumerate(labels.tolist()):
            hubs_of.setdefault(label, []).append(hub)
        found = []
        for label, at in _where_each(labels[self.source[inside]]).items():  # at: indices into inside
            k = inside[at]
            found.append(Component(frozenset(hubs_of[label]), tuple(self.ids[k].tolist()), int(self.frames[k].sum())))
        return sorted(found, key=lambda c: c.key, reverse=True)

    def strong_core(self) -> GraphEdges:
        """The edges on the largest strongly connected part (``Component.key``) of each component the graph
        kept (``component``; all one where none is recorded), in order: what stays on a cycle once edges went."""
        if not len(self):
            return self
        hub_count = 1 + int(max(self.source.max(), self.target.max()))
        core: set[int] = set()
        for c in dict.fromkeys(self.component.tolist()):
            found = self.take(self.component == c).strong_components(hub_count)
            core |= found[0].hubs if found else set()
        hubs = np.fromiter(core, dtype=np.int64)
        return self.take(np.isin(self.source, hubs) & np.isin(self.target, hubs))


__all__ = ["Component", "GraphEdges"]
