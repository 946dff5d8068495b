"""Outputs other tools and people read (issue 17): names beside indices, the graph exported for networkx,
the JSON Schemas against the files the stages write, and a stage that would make later outputs stale."""

from __future__ import annotations

import json

import pytest

from conftest import run_ok, stmcl


def test_graph_json_names_its_clips(example_run):
    manifest = json.loads((example_run / "manifest.json").read_text())
    names = [c["name"] for c in manifest["clips"]]
    graph = json.loads((example_run / "graph.json").read_text())
    for e in graph["edges"] + graph["pruned"]["edges"]:
        assert e["clip_name"] == names[e["clip"]]
    for h in graph["hubs"]:
        for place in [h["medoid"], h["seed"]] + h["members"]:
            assert place["clip_name"] == names[place["clip"]]


def test_schemas_describe_the_files_written(example_run, varied_or_example):
    from jsonschema import Draft202012Validator

    from stmcl.schemas import schema

    for run in (example_run, varied_or_example):
        for name in ("manifest", "graph"):
            Draft202012Validator.check_schema(schema(name))
            errors = list(Draft202012Validator(schema(name)).iter_errors(json.loads((run / f"{name}.json").read_text())))
            assert not errors, [e.message for e in errors[:3]]


@pytest.fixture(scope="module")
def varied_or_example(request):
    """The shared corpus with its varied folder, snapped, where present; else the example run."""
    from conftest import BANDAI_DIR, VARIED_DIR

    if BANDAI_DIR.is_dir() and VARIED_DIR.is_dir():
        return request.getfixturevalue("varied_snap")[0]
    return request.getfixturevalue("example_run")


def test_graph_exports_networkx_reads(snapped, tmp_path):
    nx = pytest.importorskip("networkx")
    graph = json.loads((snapped / "graph.json").read_text())
    for name in ("g.graphml", "g.json"):
        run_ok("graph", snapped, "--force", "--export", tmp_path / name)
        graph = json.loads((snapped / "graph.json").read_text())
        if name.endswith(".graphml"):
            g = nx.read_graphml(tmp_path / name, force_multigraph=True)
            key = str
        else:
            g = nx.node_link_graph(json.loads((tmp_path / name).read_text()), edges="edges")
            key = int
        assert isinstance(g, nx.MultiDiGraph)
        assert g.number_of_nodes() == len(graph["hubs"]) and g.number_of_edges() == len(graph["edges"])
        for e in graph["edges"]:
            found = [d for d in g.get_edge_data(key(e["from"]), key(e["to"])).values() if d["start"] == e["start"]
                     and d["clip_name"] == e["clip_name"]]
            assert found and found[0]["end"] == e["end"] and found[0]["seconds"] == pytest.approx(e["seconds"])
        for h in graph["hubs"]:
            assert g.nodes[key(h["id"])]["members"] == len(h["members"])
    p = stmcl("graph", snapped, "--force", "--export", tmp_path / "g.csv")
    assert p.returncode == 2 and ".graphml or a .json" in p.stderr, p.stderr


def test_graph_on_a_snapped_run_refuses_without_force(snapped):
    before = (snapped / "graph.json").read_bytes()
    p = stmcl("graph", snapped)
    assert p.returncode == 2 and "clips" in p.stderr and "--force" in p.stderr, p.stderr
    assert (snapped / "graph.json").read_bytes() == before and (snapped / "clips").is_dir()
    p = run_ok("graph", snapped, "--force")
    assert "removed" in p.stderr and not (snapped / "clips").exists()
    assert "snap" not in json.loads((snapped / "graph.json").read_text())
    p = stmcl("synth", snapped, "--walk", "3")
    assert p.returncode == 2 and "snap" in p.stderr


def test_match_force_removes_what_later_stages_made(snapped):
    manifest = json.loads((snapped / "manifest.json").read_text())
    corpus = manifest["clips"][0]["path"].rsplit("/", 1)[0]
    p = run_ok("match", corpus, "--threshold", "q0.05", "-o", snapped, "--force", "--images", "none")
    for name in ("graph.json", "graph.png", "clips"):
        assert not (snapped / name).exists() and f"removed {snapped / name}" in p.stderr, p.stderr
