"""Property tests (Hypothesis, derandomized: the same examples every run) of every reader of user files:
BVH, manifest.json, matches.csv and graph.json. Whatever the bytes, only the project's own errors come out
(exit 2 with a message), and what is accepted satisfies what later stages rely on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is in the test extra: pip install -e .[test]")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from stmcl.bvh import BvhError, read_bvh  # noqa: E402
from stmcl.errors import RunError  # noqa: E402
from stmcl.run import read_graph, read_manifest, read_matches  # noqa: E402

FIXED = dict(derandomize=True, database=None, deadline=None,
             suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

BVH = b"""HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 8 0
      }
    }
  }
  JOINT LeftLeg
  {
    OFFSET 10 -40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 1 2 3 4 5 6 7 8 9
1 90 0 0 0 5 1 2 3 4 5 6 7 8 9
2 90 0 0 0 10 1 2 3 4 5 6 7 8 9
"""
TOKENS = BVH.split() + [b"nan", b"inf", b"-inf", b"1e400", b"-0", b"1e-400", b"999999999999", b"-5", b"0x10",
                        b"\xc3\xa9", b"{", b"}", b"JOINT", b"ROOT", b"CHANNELS", b"Frames:", b"End", b"\x00"]


def _check_motion(m) -> None:
    assert m.frames >= 1 and m.values.shape == (m.frames, m.skeleton.channel_count)
    assert np.all(np.isfinite(m.values)) and math.isfinite(m.frame_time) and m.frame_time > 0
    assert len(set(m.skeleton.names)) == len(m.skeleton.names)


def _read_bvh_bytes(tmp_path, data: bytes):
    path = tmp_path / "f.bvh"
    path.write_bytes(data)
    try:
        _check_motion(read_bvh(path))
    except BvhError:
        pass


@settings(max_examples=300, **FIXED)
@given(cut=st.integers(0, len(BVH)), flips=st.lists(st.tuples(st.integers(0, len(BVH) - 1), st.integers(0, 255)),
                                                    max_size=12))
def test_bvh_truncated_or_flipped(tmp_path, cut, flips):
    b = bytearray(BVH[:cut] if cut < len(BVH) and not flips else BVH)
    for at, value in flips:
        b[at] = value
    _read_bvh_bytes(tmp_path, bytes(b))


@settings(max_examples=300, **FIXED)
@given(soup=st.lists(st.sampled_from(TOKENS), max_size=200), sep=st.sampled_from([b" ", b"\n", b"\t", b"\r\n"]))
def test_bvh_token_soup(tmp_path, soup, sep):
    _read_bvh_bytes(tmp_path, sep.join(soup))


@settings(max_examples=300, **FIXED)
@given(data=st.binary(max_size=2000))
def test_bvh_random_bytes(tmp_path, data):
    _read_bvh_bytes(tmp_path, data)


@settings(max_examples=200, **FIXED)
@given(encoding=st.sampled_from(["utf-16", "utf-16-le", "utf-32", "latin-1", "cp1252", "utf-8-sig"]),
       name=st.text(min_size=1, max_size=12))
def test_bvh_other_encodings(tmp_path, encoding, name):
    text = BVH.decode().replace("Spine", name.replace("{", "").replace("}", "") or "x")
    try:
        data = text.encode(encoding)
    except UnicodeEncodeError:
        return
    _read_bvh_bytes(tmp_path, data)


# --- run folder files ----------------------------------------------------------------------------------------

def _manifest() -> dict:
    from stmcl import __version__

    return {"version": __version__, "fps": 30.0, "window_half": 1, "joints": ["Hips", "Spine", "Head"],
            "clips": [{"name": "a", "path": "/nonexistent/a.bvh", "frames": 40, "sha256": "0" * 64},
                      {"name": "b", "path": "/nonexistent/b.bvh", "frames": 30, "sha256": "1" * 64}],
            "weights": {"window_half": 1, "time_weights": [0.25, 0.5, 0.25], "joint_weight_values": [1, 1, 1]},
            "threshold": {"value": 12.5, "spec": "q0.01"}, "min_gap": 3, "position_channels": "replace",
            "contacts": None}


ODD = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                st.text(max_size=5), st.lists(st.integers(-3, 3), max_size=3),
                st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def _mutate(obj, draw, depth=0):
    """obj with some values, at any depth, replaced by odd JSON values."""
    if isinstance(obj, dict) and obj and depth < 4:
        out = dict(obj)
        for key in draw(st.lists(st.sampled_from(sorted(out)), max_size=3, unique=True)):
            out[key] = draw(ODD) if draw(st.booleans()) else _mutate(out[key], draw, depth + 1)
        if draw(st.integers(0, 9)) == 0:
            out.pop(draw(st.sampled_from(sorted(out))))
        return out
    if isinstance(obj, list) and obj and depth < 4:
        out = list(obj)
        for k in draw(st.lists(st.integers(0, len(out) - 1), max_size=2, unique=True)):
            out[k] = draw(ODD) if draw(st.booleans()) else _mutate(out[k], draw, depth + 1)
        return out
    return draw(ODD) if draw(st.integers(0, 3)) == 0 else obj


@settings(max_examples=300, **FIXED)
@given(data=st.data())
def test_manifest_mutations(tmp_path, data):
    m = _mutate(_manifest(), data.draw)
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    try:
        got = read_manifest(tmp_path)
    except RunError:
        return
    assert got["fps"] > 0 and len(got["weights"]["time_weights"]) == 2 * got["window_half"] + 1
    assert all(c["frames"] >= 1 for c in got["clips"]) and len(set(got["joints"])) == len(got["joints"])


CLIP_FRAMES = [40, 30]
HEADER = "clip_a,frame_a,clip_b,frame_b,distance,theta,x0,z0,contacts_a,contacts_b"
CELL = st.one_of(st.integers(-5, 50).map(str), st.floats(allow_nan=True).map(repr), st.sampled_from(
    ["LR", "L-", "-R", "--", "XY", "", "nan", "1e400", '"', "\x00", "\xff", ",", "0x1"]), st.text(max_size=4))


@settings(max_examples=300, **FIXED)
@given(rows=st.lists(st.lists(CELL, min_size=8, max_size=11), max_size=6), header=st.booleans(),
       raw=st.binary(max_size=40))
def test_matches_csv_rows(tmp_path, rows, header, raw):
    text = "\n".join(([HEADER] if header else []) + [",".join(r) for r in rows]) + "\n"
    (tmp_path / "matches.csv").write_bytes(text.encode("utf-8", "surrogatepass") + (raw if not header else b""))
    try:
        m = read_matches(tmp_path, CLIP_FRAMES)
    except RunError:
        return
    for side in "ab":
        clip, frame = m[f"clip_{side}"], m[f"frame_{side}"]
        assert np.all((clip >= 0) & (clip < len(CLIP_FRAMES)))
        assert np.all((frame >= 0) & (frame < np.asarray(CLIP_FRAMES)[clip]))
    assert np.all(np.isfinite(m["distance"])) and np.all(m["distance"] >= 0)


def _graph() -> dict:
    members = [[(0, 5), (1, 4)], [(0, 20), (1, 15)]]
    hubs = [{"id": h, "medoid": {"clip": ms[0][0], "frame": ms[0][1]},
             "members": [{"clip": c, "frame": f, "distance_to_medoid": 0.0} for c, f in ms]}
            for h, ms in enumerate(members)]
    edges = [{"id": 0, "from": 0, "to": 1, "clip": 0, "start": 5, "end": 20},
             {"id": 1, "from": 0, "to": 1, "clip": 1, "start": 4, "end": 15}]
    return {"version": "0.1.0", "hubs": hubs, "edges": edges, "pruned": {"hubs": [], "edges": [], "frames_lost": 0}}


@settings(max_examples=400, **FIXED)
@given(data=st.data())
def test_graph_mutations(tmp_path, data):
    g = _mutate(_graph(), data.draw)
    (tmp_path / "graph.json").write_text(json.dumps(g))
    try:
        got = read_graph(tmp_path, clip_frames=CLIP_FRAMES)
    except RunError:
        return
    hubs = {h["id"]: h for h in got["hubs"]}
    for e in got["edges"]:
        assert e["from"] in hubs and e["to"] in hubs
        assert 0 <= e["clip"] < len(CLIP_FRAMES) and 0 <= e["start"] < e["end"] < CLIP_FRAMES[e["clip"]]


@settings(max_examples=200, **FIXED)
@given(data=st.binary(max_size=300))
def test_run_files_random_bytes(tmp_path, data):
    for name, read in (("manifest.json", lambda: read_manifest(tmp_path)),
                       ("graph.json", lambda: read_graph(tmp_path, clip_frames=CLIP_FRAMES)),
                       ("matches.csv", lambda: read_matches(tmp_path, CLIP_FRAMES)),
                       ("matches.parquet", lambda: read_matches(tmp_path, CLIP_FRAMES))):
        (tmp_path / "matches.parquet").unlink(missing_ok=True)  # the reader takes it before the CSV
        (tmp_path / name).write_bytes(data)
        try:
            read()
        except RunError:
            pass


@pytest.fixture(scope="module")
def real_files(tmp_path_factory) -> list[bytes]:
    """Real BVH files: the shared mini corpus where present, else the example corpus (another exporter's
    layout: ours)."""
    from conftest import MINI_DIR
    from stmcl.synthetic import make_example_corpus

    paths = sorted(MINI_DIR.glob("*.bvh")) if MINI_DIR.is_dir() else \
        make_example_corpus(tmp_path_factory.mktemp("example"))
    return [open(p, "rb").read() for p in paths]


@settings(max_examples=300, **FIXED)
@given(data=st.data())
def test_real_files_mutated(tmp_path, real_files, data):
    """Real files cut short, with lines dropped or repeated, or bytes changed: a BvhError or a sound motion."""
    src = data.draw(st.sampled_from(real_files))
    lines = src.split(b"\n")
    kind = data.draw(st.sampled_from(["cut", "lines", "bytes"]))
    if kind == "cut":
        out = src[:data.draw(st.integers(0, len(src)))]
    elif kind == "lines":
        for _ in range(data.draw(st.integers(1, 6))):
            k = data.draw(st.integers(0, len(lines) - 1))
            if data.draw(st.booleans()):
                del lines[k]
            else:
                lines.insert(k, lines[data.draw(st.integers(0, len(lines) - 1))])
        out = b"\n".join(lines)
    else:
        b = bytearray(src)
        for at, value in data.draw(st.lists(st.tuples(st.integers(0, len(b) - 1), st.integers(0, 255)), min_size=1,
                                            max_size=8)):
            b[at] = value
        out = bytes(b)
    _read_bvh_bytes(tmp_path, out)


# --- a skeleton's identity and its conversion on load (issues 25 and 26) ------------------------------------

def _chain(order: str, root_offset=(0.0, 90.0, 0.0), leg=(10.0, -40.0, 0.0), tip=(0.0, -40.0, 0.0)) -> bytes:
    """BVH bytes of a root (6 channels, rotations in ``order``) with one leg, four frames of motion."""
    rot = " ".join(f"{a}rotation" for a in order)
    frames = ["10 95 -3 20 -35 60 5 10 15", "12 94 -1 25 -30 70 10 5 15", "14 93 1 30 -25 80 15 0 15",
              "16 92 3 35 -20 90 20 -5 15"]
    return (f"HIERARCHY\nROOT Hips\n{{\n  OFFSET {' '.join(map(str, root_offset))}\n  CHANNELS 6 Xposition Yposition "
            f"Zposition {rot}\n  JOINT Leg\n  {{\n    OFFSET {' '.join(map(str, leg))}\n    CHANNELS 3 {rot}\n"
            f"    End Site\n    {{\n      OFFSET {' '.join(map(str, tip))}\n    }}\n  }}\n}}\nMOTION\nFrames: 4\n"
            f"Frame Time: 0.0333333\n" + "\n".join(frames) + "\n").encode()


ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


@settings(max_examples=60, **FIXED)
@given(order=st.sampled_from(ORDERS), up=st.sampled_from(["y", "z"]), scale=st.floats(0.01, 100.0),
       mode=st.sampled_from(["replace", "add"]))
def test_a_turned_and_scaled_file_is_the_same_body(tmp_path, order, up, scale, mode):
    """Whatever the root's rotation order and the position-channel mode: a copy turned by the inverse of --up's
    turn and scaled by 1/scale, loaded with --up and --scale, puts every joint where the original has it (FK of
    the converted channels, so the conversion is of the motion, not of its reading)."""
    from stmcl.axes import TURN_OF, oriented, turned
    from stmcl.skeleton import forward_kinematics

    (tmp_path / "chain.bvh").write_bytes(_chain(order))
    original = read_bvh(tmp_path / "chain.bvh")
    copy = turned(original, TURN_OF[up].T, 1.0 / scale)
    back = oriented(copy, up, scale)
    want = forward_kinematics(original.skeleton, original.values, mode)[0]
    np.testing.assert_allclose(forward_kinematics(back.skeleton, back.values, mode)[0], want, atol=1e-9 * max(1, scale))
    seen = forward_kinematics(copy.skeleton, copy.values, mode)[0]  # the copy itself, rows: p @ turn / scale
    np.testing.assert_allclose(seen @ TURN_OF[up].T * scale, want, atol=1e-9 * max(1, scale), rtol=1e-9)


@settings(max_examples=80, **FIXED)
@given(joint=st.sampled_from(["Leg", "tip", "Hips"]), delta=st.floats(-50.0, 50.0), axis=st.integers(0, 2))
def test_an_offset_is_the_skeleton_unless_channels_replace_it(joint, delta, axis):
    """A bone OFFSET moved by more than OFFSET_TOLERANCE of the longest bone is another body (named); by less, or an
    End Site's by any amount, or one that position channels replace, is the same skeleton (the tip counted)."""
    from stmcl.bvh import Joint, Skeleton
    from stmcl.corpus import OFFSET_TOLERANCE, offset_mismatch

    def skeleton(shift: dict) -> Skeleton:
        base = {"Hips": [0.0, 90.0, 0.0], "Leg": [10.0, -40.0, 0.0], "tip": [0.0, -40.0, 0.0]}
        for name, (k, d) in shift.items():
            base[name][k] += d
        six = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
        return Skeleton([Joint("Hips", -1, np.array(base["Hips"]), six),
                         Joint("Leg", 0, np.array(base["Leg"]), six[3:]),
                         Joint("tip", 1, np.array(base["tip"]), [], True)])

    ref, other = skeleton({}), skeleton({joint: (axis, delta)})
    message, tips = offset_mismatch(ref, other, "replace")
    longest = float(np.linalg.norm([10.0, -40.0, 0.0]))
    if joint == "Leg" and abs(delta) > OFFSET_TOLERANCE * longest:
        assert message is not None and "'Leg'" in message and "another body" in message
    else:
        assert message is None
    assert tips == ([2] if np.any(other.offsets[2] != ref.offsets[2]) else [])
    message_add, _ = offset_mismatch(ref, other, "add")  # adding position channels: the root's OFFSET places it
    if joint == "Hips" and abs(delta) > OFFSET_TOLERANCE * float(np.linalg.norm([0.0, 90.0, 0.0])):
        assert message_add is not None and "'Hips'" in message_add
