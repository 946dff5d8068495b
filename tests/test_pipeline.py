"""End to end on a corpus from another exporter's conventions: 120 fps, YXZ rotation order,
position channels on the root only, CRLF line endings and tabs. Every stage must run on it."""

import json

import numpy as np
import pytest

from conftest import run_ok


def write_other_exporter_corpus(folder, frames=2400):
    from stmcl.bvh import Joint, Motion, Skeleton, format_bvh
    from stmcl.skeleton import euler_from_matrix, local_rotations
    from stmcl.synthetic import synthetic_motions

    folder.mkdir()
    for name, m in synthetic_motions(frames, seed=5, fps=120):
        sk = m.skeleton
        rot = local_rotations(sk, m.values)
        joints, cols = [], []
        for jid, (j, sl) in enumerate(zip(sk.joints, sk.channel_slices())):
            if j.end_site:
                joints.append(Joint(j.name, j.parent, j.offset, [], True))
                continue
            pos = [(ch, c) for ch, c in zip(j.channels, range(sl.start, sl.stop)) if ch.endswith("position")]
            joints.append(Joint(j.name, j.parent, j.offset, [ch for ch, _ in pos] + ["Yrotation", "Xrotation",
                                                                                       "Zrotation"]))
            ang = euler_from_matrix(rot[:, jid], "YXZ")
            cols += [m.values[:, c] for _, c in pos] + [ang[:, 0], ang[:, 1], ang[:, 2]]
        text = format_bvh(Motion(Skeleton(joints), m.frame_time, np.stack(cols, 1)), precision=7)
        (folder / f"{name}.bvh").write_bytes(text.replace("  ", "\t").replace("\n", "\r\n").encode())


@pytest.fixture(scope="module")
def other_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("other")
    write_other_exporter_corpus(base / "corpus")
    run = base / "RUN"
    summary = json.loads(run_ok("match", base / "corpus", "--threshold", "q0.05", "-o", run, "--images", "none",
                                "--json").stdout)
    return base, run, summary


def test_match_resamples_to_30_fps(other_run):
    _, run, summary = other_run
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["fps"] == 30.0
    assert all(c["native_fps"] == pytest.approx(120.0) for c in manifest["clips"])
    assert summary["counts"]["frames"] == sum(c["frames"] for c in manifest["clips"])
    assert summary["counts"]["frames"] < 2400 / 4 + len(manifest["clips"])  # every 4th frame kept
    assert summary["counts"]["matches"] > 0


def test_graph_snap_synth_run(other_run, tmp_path):
    _, run, _ = other_run
    graph = json.loads(run_ok("graph", run, "--json").stdout)
    assert graph["hubs"] >= 1 and graph["edges"] >= 1
    report = json.loads(run_ok("snap", run, "--json").stdout)
    assert report["checks"]["c0_ok"], report["checks"]
    out = tmp_path / "walk.bvh"
    run_ok("synth", run, "--walk", 5, "-o", out)
    from stmcl.bvh import read_bvh

    motion = read_bvh(out)
    assert motion.fps == pytest.approx(30.0, rel=1e-6) and motion.frames == 151
    assert motion.skeleton.joints[1].channels == ["Yrotation", "Xrotation", "Zrotation"]
