"""The in-memory edge model (stmcl/graph_model.py): graph.json's rows in and out unchanged, the strongly
connected core against a brute-force answer, and a real run's graph."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stmcl.graph_model import GraphEdges

ROWS = [  # as graph.json holds them: extra keys between and after the model's, component last
    {"id": 0, "from": 0, "to": 1, "clip": 2, "clip_name": "walk_001", "start": 5, "end": 20, "seconds": 0.5,
     "component": 0},
    {"id": 3, "from": 1, "to": 0, "clip": 2, "clip_name": "walk_001", "start": 20, "end": 41, "seconds": 0.7,
     "component": 1},
]


def test_rows_come_back_as_they_were_read():
    for rows in (ROWS, [{k: v for k, v in r.items() if k != "component"} for r in ROWS],  # runs before components
                 [dict(r, component=None) for r in ROWS], [dict(ROWS[0], note=[1, 2]), ROWS[1]], []):
        edges = GraphEdges.from_rows(rows)
        back = edges.to_rows()
        assert back == rows and json.dumps(back) == json.dumps(rows)
        assert all(type(v) is type(r[k]) and list(b) == list(r) for b, r in zip(back, rows) for k, v in b.items())
    edges = GraphEdges.from_rows(ROWS)
    assert edges.component.tolist() == [0, 1] and edges.frames.tolist() == [15, 21] and len(edges) == 2
    assert GraphEdges.from_rows([dict(r, component=None) for r in ROWS]).component.tolist() == [-1, -1]
    assert edges.take(np.array([False, True])).to_rows() == [ROWS[1]] and edges.without([0]).to_rows() == [ROWS[1]]
    assert edges.index_of(3) == 1 and edges.extra("clip_name") == ["walk_001"] * 2
    with pytest.raises(KeyError):
        edges.index_of(1)
    made = GraphEdges([7], [1], [2], [0], [3], [9], [-1])  # made here: the model's keys only
    assert made.to_rows() == [{"id": 7, "from": 1, "to": 2, "clip": 0, "start": 3, "end": 9}]
    assert made.as_lists() == [[7], [1], [2], [0], [3], [9], [-1]]
    assert made.extra("clip_name", "") == [""]


def test_by_hub_lookups_keep_edge_order():
    edges = GraphEdges(np.arange(5) + 10, [2, 0, 2, 1, 0], [0, 2, 1, 2, 2], [0] * 5, [0] * 5, [1] * 5, [-1] * 5)
    assert {h: k.tolist() for h, k in edges.out_edges().items()} == {0: [1, 4], 1: [3], 2: [0, 2]}
    assert {h: k.tolist() for h, k in edges.in_edges().items()} == {0: [0], 1: [2], 2: [1, 3, 4]}
    assert edges.take([]).out_edges() == {}


def _brute_force_core(src, dst, frames, component) -> list[int]:
    """The indices of the edges strong_core keeps, found by reachability (transitive closure) in each group."""
    hubs = 1 + max(max(src), max(dst))
    core: set[int] = set()
    for c in sorted(set(component)):
        group = [k for k in range(len(src)) if component[k] == c]
        reach = np.eye(hubs, dtype=bool)
        for k in group:
            reach[src[k], dst[k]] = True
        for m in range(hubs):  # Warshall
            reach |= reach[:, m:m + 1] & reach[m:m + 1, :]
        same = reach & reach.T
        best = None
        for h in range(hubs):
            part = set(np.flatnonzero(same[h]).tolist())
            inside = [k for k in group if src[k] in part and dst[k] in part]
            if inside and h == min(part):
                key = (sum(frames[k] for k in inside), len(part), len(inside), -h)
                best = max(best, (key, part)) if best else (key, part)
        core |= best[1] if best else set()
    return [k for k in range(len(src)) if src[k] in core and dst[k] in core]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_strong_core_against_brute_force(seed):
    """200 edges over 30 hubs in 3 components, mostly forward along each component's hubs (so each has several
    strongly connected parts), some across components; ids shuffled."""
    rng = np.random.default_rng(seed)
    component = rng.integers(0, 3, 200)
    a = 10 * component + rng.integers(0, 10, 200)
    b = np.where(rng.random(200) < 0.9, np.clip(a + rng.integers(-1, 3, 200), 10 * component, 10 * component + 9),
                 rng.integers(0, 30, 200))
    start = rng.integers(0, 500, 200)
    end = start + rng.integers(1, 60, 200)
    ids = rng.permutation(1000)[:200]
    edges = GraphEdges(ids, a, b, rng.integers(0, 5, 200), start, end, np.where(component == 2, -1, component))
    want = _brute_force_core(a.tolist(), b.tolist(), (end - start).tolist(), edges.component.tolist())
    core = edges.strong_core()
    assert core.ids.tolist() == ids[want].tolist()
    assert 0 < len(core) < len(edges)  # a test of something: parts go
    rows = [dict(r, clip_name="x") for r in edges.to_rows()]
    assert GraphEdges.from_rows(rows).strong_core().to_rows() == [rows[k] for k in want]


def test_a_real_run(example_run):
    """The example run's graph.json: its rows round-trip to the byte, it is its own core, and the model's
    lookups agree with the rows."""
    from stmcl.stages.graph import export_tables
    from stmcl.stages.synth import load_graph

    graph = json.loads((example_run / "graph.json").read_text())
    edges = GraphEdges.from_rows(graph["edges"])
    assert json.dumps(edges.to_rows(), indent=1) == json.dumps(graph["edges"], indent=1)
    assert edges.strong_core().ids.tolist() == edges.ids.tolist()  # graph and snap keep only the core
    assert len(edges.strong_components(len(graph["hubs"]))) >= 1
    for k, row in enumerate(graph["edges"]):
        assert edges.index_of(row["id"]) == k and int(edges.frames[k]) == row["end"] - row["start"]
    leaving = {h: edges.ids[k].tolist() for h, k in edges.out_edges().items()}
    assert leaving == {h["id"]: [e["id"] for e in graph["edges"] if e["from"] == h["id"]] for h in graph["hubs"]}
    _, tables = export_tables(graph)  # GraphML's edges: a row without seconds gets them as the graph stage wrote
    assert export_tables(dict(graph, edges=[{k: v for k, v in e.items() if k != "seconds"} for e in graph["edges"]]))[1] \
        == tables
    g = load_graph(example_run)  # synth's graph holds the same edges, by id
    assert g.edges.to_rows() == sorted(graph["edges"], key=lambda e: e["id"])
    assert {h: g.edges.ids[k].tolist() for h, k in g.out_edges.items()} == leaving
