"""BVH parser and writer: whitespace/number/encoding variants, round trips, and every malformed case."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import corpus_params
from stmcl.bvh import BvhError, Joint, Motion, Skeleton, as_written, format_bvh, read_bvh, write_bvh

# --------------------------------------------------------------------------------------------
# a small synthetic file, written as lines so tests can name line numbers exactly

BASE_LINES = [
    "HIERARCHY",                                                            # 1
    "ROOT Hips",                                                            # 2
    "{",                                                                    # 3
    "  OFFSET 1 2 3",                                                       # 4
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",  # 5
    "  JOINT Chest",                                                        # 6
    "  {",                                                                  # 7
    "    OFFSET 0 10 0",                                                    # 8
    "    CHANNELS 3 Zrotation Xrotation Yrotation",                         # 9
    "    End Site",                                                         # 10
    "    {",                                                                # 11
    "      OFFSET 0 5 0",                                                   # 12
    "    }",                                                                # 13
    "  }",                                                                  # 14
    "}",                                                                    # 15
    "MOTION",                                                               # 16
    "Frames: 2",                                                            # 17
    "Frame Time: 0.0333333",                                                # 18
    "1 2 3 4 5 6 7 8 9",                                                    # 19
    "-1 -2 -3 -4 -5 -6 -7 -8 -9",                                           # 20
]
BASE_VALUES = np.array([[1, 2, 3, 4, 5, 6, 7, 8, 9], [-1, -2, -3, -4, -5, -6, -7, -8, -9]], dtype=float)


def text_of(lines, eol="\n"):
    return eol.join(lines) + eol


def write(tmp_path, content, name="clip.bvh"):
    path = tmp_path / name
    if isinstance(content, str):
        content = content.encode("utf-8")
    path.write_bytes(content)
    return path


def check_base(m: Motion):
    """The parsed BASE file, whatever its whitespace."""
    assert m.skeleton.names == ["Hips", "Chest", "Chest_End"]
    assert m.skeleton.parents.tolist() == [-1, 0, 1]
    assert [j.end_site for j in m.skeleton.joints] == [False, False, True]
    np.testing.assert_array_equal(m.skeleton.offsets, [[1, 2, 3], [0, 10, 0], [0, 5, 0]])
    assert m.skeleton.joints[0].channels == ["Xposition", "Yposition", "Zposition",
                                             "Zrotation", "Xrotation", "Yrotation"]
    assert m.skeleton.joints[1].channels == ["Zrotation", "Xrotation", "Yrotation"]
    assert m.skeleton.joints[2].channels == []
    assert m.frame_time == pytest.approx(0.0333333, rel=0, abs=0)
    assert m.values.dtype == np.float64
    np.testing.assert_array_equal(m.values, BASE_VALUES)


# --------------------------------------------------------------------------------------------
# the parser accepts


def test_plain_base(tmp_path):
    m = read_bvh(write(tmp_path, text_of(BASE_LINES)))
    check_base(m)
    assert m.frames == 2 and m.fps == pytest.approx(30.00003)


def test_tabs(tmp_path):
    lines = ["\t".join(line.split()) for line in BASE_LINES]
    lines = [("\t" * (n % 3)) + line for n, line in enumerate(lines)]
    lines[16] = "Frames:\t2"
    lines[17] = "Frame\tTime:\t0.0333333"
    check_base(read_bvh(write(tmp_path, text_of(lines))))


@pytest.mark.parametrize("eol", ["\r\n", "\r", "\n"], ids=["CRLF", "CR", "LF"])
def test_line_endings(tmp_path, eol):
    check_base(read_bvh(write(tmp_path, text_of(BASE_LINES, eol))))


def test_mixed_line_endings(tmp_path):
    eols = ["\n", "\r\n", "\r"]
    text = "".join(line + eols[n % 3] for n, line in enumerate(BASE_LINES))
    check_base(read_bvh(write(tmp_path, text)))


def test_mixed_line_endings_keep_line_numbers(tmp_path):
    """Line numbers in errors count CR, LF and CRLF each as one line end."""
    eols = ["\n", "\r\n", "\r"]
    lines = BASE_LINES.copy()
    lines[19] = "-1 -2 -3 -4 -5 -6 -7 -8 oops"
    text = "".join(line + eols[n % 3] for n, line in enumerate(lines))
    err = _error(tmp_path, text)
    assert "line 20" in str(err)


def test_trailing_spaces_and_blank_lines(tmp_path):
    lines = [line + "   \t " for line in BASE_LINES]
    # blank lines inside the hierarchy, between frame lines and at the end are whitespace too
    text = ("\n\n" + "\n".join(lines[:8]) + "\n \n\n" + "\n".join(lines[8:19]) + "\n\t\n"
            + "\n".join(lines[19:]) + "\n\n   \n")
    check_base(read_bvh(write(tmp_path, text)))


def test_blank_lines_around_motion_headers(tmp_path):
    lines = BASE_LINES[:16] + [""] + BASE_LINES[16:17] + ["  "] + BASE_LINES[17:]
    check_base(read_bvh(write(tmp_path, text_of(lines))))


def test_exponents_and_odd_decimals(tmp_path):
    lines = BASE_LINES.copy()
    lines[3] = "  OFFSET -6.47351e-005 .0083333 1E+2"
    lines[17] = "Frame Time: .0083333"
    lines[18] = "-6.47351e-005 .0083333 -.5 +3. 1e-300 2.5E3 0 -0 1.87007e-05"
    m = read_bvh(write(tmp_path, text_of(lines)))
    np.testing.assert_array_equal(m.skeleton.offsets[0], [-6.47351e-5, 0.0083333, 100.0])
    assert m.frame_time == 0.0083333
    np.testing.assert_array_equal(m.values[0], [-6.47351e-5, 0.0083333, -0.5, 3.0, 1e-300, 2500.0, 0.0, 0.0,
                                                1.87007e-5])


def test_utf8_bom(tmp_path):
    check_base(read_bvh(write(tmp_path, b"\xef\xbb\xbf" + text_of(BASE_LINES).encode())))


def test_bom_with_crlf_and_tabs(tmp_path):
    text = text_of(["\t".join(line.split()) for line in BASE_LINES], "\r\n")
    check_base(read_bvh(write(tmp_path, b"\xef\xbb\xbf" + text.encode())))


def chain_file(n_joints, frames=3, seed=0):
    """A chain of n_joints joints, 3 rotation channels each (root also 3 positions)."""
    rng = np.random.default_rng(seed)
    lines = ["HIERARCHY", "ROOT J0", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for n in range(1, n_joints):
        lines += [f"JOINT J{n}", "{", "OFFSET 0 1.5 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * n_joints
    width = 6 + 3 * (n_joints - 1)
    values = np.round(rng.uniform(-180, 180, (frames, width)), 4)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.01"]
    lines += [" ".join(repr(float(v)) for v in row) for row in values]
    return text_of(lines), values


def test_very_long_frame_line(tmp_path):
    text, values = chain_file(200)
    assert max(len(line) for line in text.splitlines()) > 4000
    m = read_bvh(write(tmp_path, text))
    assert len(m.skeleton.joints) == 201  # + End Site
    assert m.skeleton.channel_count == 6 + 3 * 199
    assert m.skeleton.parents.tolist() == list(range(-1, 200))
    np.testing.assert_array_equal(m.values, values)


ANY_CHANNELS = [
    "HIERARCHY",
    "ROOT Base",
    "{",
    "  OFFSET 0 0 0",
    "  CHANNELS 3 Yrotation Xposition Zrotation",          # odd order, mixed kinds on the root
    "  JOINT Slider",
    "  {",
    "    OFFSET 1 0 0",
    "    CHANNELS 2 Zposition Xposition",                  # position channels on a non-root joint
    "    JOINT Fixed",
    "    {",
    "      OFFSET 0 1 0",
    "      CHANNELS 0",                                    # a joint with no channels
    "      JOINT Hinge",
    "      {",
    "        OFFSET 0 0 1",
    "        CHANNELS 1 Xrotation",
    "        JOINT Full",
    "        {",
    "          OFFSET 0 2 0",
    "          CHANNELS 6 Yrotation Zposition Xrotation Yposition Zrotation Xposition",
    "          End Site",
    "          {",
    "            OFFSET 0 1 0",
    "          }",
    "        }",
    "      }",
    "    }",
    "  }",
    "}",
    "MOTION",
    "Frames: 2",
    "Frame Time: 0.04",
    "1 2 3 4 5 6 7 8 9 10 11 12",
    "13 14 15 16 17 18 19 20 21 22 23 24",
]


def test_channels_any_count_and_order(tmp_path):
    m = read_bvh(write(tmp_path, text_of(ANY_CHANNELS)))
    sk = m.skeleton
    assert sk.names == ["Base", "Slider", "Fixed", "Hinge", "Full", "Full_End"]
    assert [j.channels for j in sk.joints] == [
        ["Yrotation", "Xposition", "Zrotation"],
        ["Zposition", "Xposition"],
        [],
        ["Xrotation"],
        ["Yrotation", "Zposition", "Xrotation", "Yposition", "Zrotation", "Xposition"],
        [],
    ]
    assert sk.channel_count == 12
    assert [(s.start, s.stop) for s in sk.channel_slices()] == [(0, 3), (3, 5), (5, 5), (5, 6), (6, 12), (12, 12)]
    np.testing.assert_array_equal(m.values, [np.arange(1, 13), np.arange(13, 25)])
    assert m.frame_time == 0.04


def test_joint_without_channels_line(tmp_path):
    """CHANNELS is optional on a joint: no line means no channels."""
    lines = [line for line in ANY_CHANNELS if line.strip() != "CHANNELS 0"]
    m = read_bvh(write(tmp_path, text_of(lines)))
    assert m.skeleton.joints[2].name == "Fixed" and m.skeleton.joints[2].channels == []
    assert m.skeleton.channel_count == 12


# --------------------------------------------------------------------------------------------
# writer round trip


def assert_same_motion(a: Motion, b: Motion, rtol=1e-8):
    assert a.skeleton.topology() == b.skeleton.topology()
    assert [j.channels for j in a.skeleton.joints] == [j.channels for j in b.skeleton.joints]
    np.testing.assert_allclose(b.skeleton.offsets, a.skeleton.offsets, rtol=rtol, atol=0)
    assert b.frame_time == pytest.approx(a.frame_time, rel=rtol, abs=0)
    assert b.values.shape == a.values.shape
    np.testing.assert_allclose(b.values, a.values, rtol=rtol, atol=0)


@pytest.mark.parametrize("source", ["base", "any_channels", "chain"])
def test_round_trip_synthetic(tmp_path, source):
    text = {"base": lambda: text_of(BASE_LINES), "any_channels": lambda: text_of(ANY_CHANNELS),
            "chain": lambda: chain_file(40, frames=5)[0]}[source]()
    a = read_bvh(write(tmp_path, text, "a.bvh"))
    write_bvh(tmp_path / "b.bvh", a)
    b = read_bvh(tmp_path / "b.bvh")
    assert_same_motion(a, b, rtol=0)  # every value here has at most 9 significant digits
    assert format_bvh(b) == format_bvh(a)  # writing is idempotent
    assert [p.name for p in tmp_path.iterdir()] and not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


def test_round_trip_full_precision_values(tmp_path):
    """Arbitrary doubles survive to the printed precision (9 and 15 significant digits)."""
    rng = np.random.default_rng(42)
    a = read_bvh(write(tmp_path, text_of(ANY_CHANNELS)))
    a.values = rng.normal(0, 100, (7, a.skeleton.channel_count)) * 10.0 ** rng.integers(-8, 4, (7, 12))
    a.values[0, :3] = [-0.0, 0.0, -1e-300]
    a.skeleton.joints[1].offset = np.array([1 / 3, -2 / 7, 1e-7 / 3])
    for precision, rtol in [(9, 5e-9), (15, 5e-15)]:
        path = tmp_path / f"p{precision}.bvh"
        write_bvh(path, a, precision=precision)
        assert_same_motion(a, read_bvh(path), rtol=rtol)
        # snap measures its cuts on as_written instead of reading each clip back: the file's values to the bit
        np.testing.assert_array_equal(as_written(a.values, precision), read_bvh(path).values)


def test_round_trip_no_channels_at_all(tmp_path):
    lines = ["HIERARCHY", "ROOT A", "{", "OFFSET 0 0 0", "CHANNELS 0", "End Site", "{", "OFFSET 1 1 1", "}", "}",
             "MOTION", "Frames: 3", "Frame Time: 0.04", "", "", ""]
    sk = Skeleton([Joint("A", -1, np.zeros(3), []), Joint("A_End", 0, np.ones(3), [], True)])
    a = Motion(sk, 0.04, np.zeros((3, 0)))
    assert [line.strip() for line in format_bvh(a).splitlines()] == lines
    write_bvh(tmp_path / "none.bvh", a)
    assert_same_motion(a, read_bvh(tmp_path / "none.bvh"))


@pytest.mark.parametrize("path", corpus_params())
def test_round_trip_corpus(tmp_path, path):
    a = read_bvh(path)
    out = tmp_path / path.name
    write_bvh(out, a)
    b = read_bvh(out)
    assert_same_motion(a, b, rtol=1e-9)
    # the files print at most 9 significant digits, so the written values are the same doubles
    np.testing.assert_array_equal(b.values, a.values)
    np.testing.assert_array_equal(b.skeleton.offsets, a.skeleton.offsets)


# --------------------------------------------------------------------------------------------
# malformed input: BvhError naming the file, the line and what was expected


def _error(tmp_path, content, name="bad.bvh") -> BvhError:
    path = write(tmp_path, content, name)
    with pytest.raises(BvhError) as info:
        read_bvh(path)
    err = info.value
    assert str(path) in str(err), f"message does not name the file: {err}"
    return err


def _lines_error(tmp_path, lines):
    return _error(tmp_path, text_of(lines))


def replaced(n, new):
    """BASE_LINES with line n (1-based) replaced by new (a string, or a list of lines)."""
    lines = BASE_LINES.copy()
    lines[n - 1: n] = [new] if isinstance(new, str) else new
    return lines


def assert_line(err, n):
    assert err.line == n and f"line {n}:" in str(err), f"expected line {n}: {err}"


def test_missing_closing_brace(tmp_path):
    lines = BASE_LINES[:14] + BASE_LINES[15:]  # drop the root's '}'
    err = _lines_error(tmp_path, lines)
    # the hierarchy ends (MOTION on line 15) where a '}' was expected; the last hierarchy token is on line 14
    assert err.line in (14, 15), str(err)
    assert f"line {err.line}" in str(err)
    assert "'}'" in str(err)


def test_missing_closing_brace_inner(tmp_path):
    lines = BASE_LINES[:12] + BASE_LINES[13:]  # drop the End Site's '}'
    err = _lines_error(tmp_path, lines)
    assert err.line in (13, 14), str(err)
    assert "'}'" in str(err)


def test_extra_closing_brace(tmp_path):
    err = _lines_error(tmp_path, replaced(15, ["}", "}"]))
    assert_line(err, 16)
    assert "unbalanced" in str(err) and "'}'" in str(err)


def test_extra_closing_brace_inside(tmp_path):
    # an extra '}' after the End Site closes Chest early, then the root; the real root '}' is one too many
    err = _lines_error(tmp_path, replaced(13, ["    }", "    }"]))
    assert_line(err, 16)
    assert "unbalanced" in str(err)


@pytest.mark.parametrize("line_no, bad, found", [
    (6, "  BONE Chest", "'BONE'"),
    (10, "    End Sight", "'Sight'"),
    (8, "    OFFSETS 0 10 0", "'OFFSETS'"),
    (9, "    CHANNEL 3 Zrotation Xrotation Yrotation", "'CHANNEL'"),
    (2, "ROOTS Hips", "'ROOTS'"),
    (1, "HIERARCHIE", "'HIERARCHIE'"),
])
def test_unknown_keyword(tmp_path, line_no, bad, found):
    err = _lines_error(tmp_path, replaced(line_no, bad))
    assert_line(err, line_no)
    assert found in str(err) and "expected" in str(err)


def test_unknown_keyword_after_hierarchy(tmp_path):
    err = _lines_error(tmp_path, replaced(15, ["}", "ROOT Second"]))
    assert_line(err, 16)
    assert "'ROOT'" in str(err) and "MOTION" in str(err)


def test_channels_count_too_few_names(tmp_path):
    # 6 declared, 5 names: the parser reads the next keyword as a channel name
    err = _lines_error(tmp_path, replaced(5, "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation"))
    assert err.line in (5, 6), str(err)
    assert f"line {err.line}:" in str(err)
    assert "'JOINT'" in str(err) and "CHANNELS 6" in str(err)


def test_channels_count_too_many_names(tmp_path):
    err = _lines_error(tmp_path, replaced(9, "    CHANNELS 2 Zrotation Xrotation Yrotation"))
    assert_line(err, 9)
    assert "'Yrotation'" in str(err)


@pytest.mark.parametrize("bad", ["CHANNELS 7 Zrotation Xrotation Yrotation",
                                 "CHANNELS -1 Zrotation Xrotation Yrotation",
                                 "CHANNELS three Zrotation Xrotation Yrotation"])
def test_channels_count_invalid(tmp_path, bad):
    err = _lines_error(tmp_path, replaced(9, "    " + bad))
    assert_line(err, 9)
    assert "CHANNELS" in str(err)


def test_channels_count_invalid_alone_on_its_line(tmp_path):
    err = _lines_error(tmp_path, replaced(9, ["    CHANNELS 9", "    Zrotation Xrotation Yrotation"]))
    assert_line(err, 9)


@pytest.mark.parametrize("bad, name", [("Zrotation Wrotation Yrotation", "'Wrotation'"),
                                       ("Zrotation xrotation Yrotation", "'xrotation'"),
                                       ("Zrotation Xrotation Yrotation2", "'Yrotation2'")])
def test_unknown_channel_name(tmp_path, bad, name):
    err = _lines_error(tmp_path, replaced(9, "    CHANNELS 3 " + bad))
    assert_line(err, 9)
    assert name in str(err) and "unknown channel" in str(err) and "Xrotation" in str(err)


def test_repeated_channel(tmp_path):
    err = _lines_error(tmp_path, replaced(9, "    CHANNELS 3 Zrotation Xrotation Zrotation"))
    assert_line(err, 9)
    assert "'Zrotation'" in str(err)


def test_end_site_with_channels(tmp_path):
    lines = BASE_LINES[:12] + ["      CHANNELS 1 Xrotation"] + BASE_LINES[12:]
    err = _lines_error(tmp_path, lines)
    assert_line(err, 13)
    assert "End Site" in str(err)


@pytest.mark.parametrize("bad", ["  OFFSET 1 2", "  OFFSET 1 two 3", "  OFFSET 1 nan 3", "  OFFSET 1 2 inf"])
def test_bad_offset(tmp_path, bad):
    err = _lines_error(tmp_path, replaced(4, bad))
    # too few numbers: the parser meets CHANNELS on line 5 where the z offset was expected
    assert err.line in ((4, 5) if bad == "  OFFSET 1 2" else (4,)), str(err)
    assert "OFFSET" in str(err)


@pytest.mark.parametrize("row, expect", [
    ("1 2 3 4 5 6 7 8", "8 values"),
    ("1 2 3 4 5 6 7 8 9 10", "10 values"),
    ("1", "1 values"),
])
def test_frame_line_wrong_count(tmp_path, row, expect):
    err = _lines_error(tmp_path, replaced(20, row))
    assert_line(err, 20)
    assert expect in str(err) and "declare 9" in str(err)


def test_frame_line_empty_first_row_counts_as_missing(tmp_path):
    # a blank line is not a frame: with one of two frame lines blank, Frames: 2 is not satisfied
    err = _lines_error(tmp_path, replaced(19, ""))
    assert "Frames: 2" in str(err) and "1 frame lines" in str(err)


@pytest.mark.parametrize("token", ["abc", "1,5", "0x10", "--1", "1e", "7.5.3"])
def test_frame_line_non_numeric(tmp_path, token):
    err = _lines_error(tmp_path, replaced(20, f"-1 -2 -3 -4 {token} -6 -7 -8 -9"))
    assert_line(err, 20)
    assert repr(token) in str(err) and "not a number" in str(err)


@pytest.mark.parametrize("token", ["nan", "NaN", "inf", "-inf", "Infinity", "1e999"])
def test_frame_line_non_finite(tmp_path, token):
    err = _lines_error(tmp_path, replaced(19, f"1 2 3 {token} 5 6 7 8 9"))
    assert_line(err, 19)
    assert "not finite" in str(err) and repr(token) in str(err)


def test_frames_larger_than_lines(tmp_path):
    lines = replaced(17, "Frames: 5")
    err = _lines_error(tmp_path, lines)
    assert_line(err, len(lines))  # the end of the file, where frames 3-5 were expected
    assert "Frames: 5" in str(err) and "2 frame lines" in str(err)


def test_frames_smaller_than_lines(tmp_path):
    err = _lines_error(tmp_path, replaced(17, "Frames: 1"))
    assert_line(err, 20)  # the first line beyond the declared frames
    assert "Frames: 1" in str(err) and "more frame lines" in str(err)


@pytest.mark.parametrize("bad", ["Frames: 0", "Frames: -3", "Frames: two", "Frames: 2.5", "Frames:"])
def test_frames_header_invalid(tmp_path, bad):
    err = _lines_error(tmp_path, replaced(17, bad))
    assert_line(err, 17)
    assert "Frames" in str(err)


def test_frames_header_missing(tmp_path):
    err = _lines_error(tmp_path, replaced(17, "Frame Count: 2"))
    assert_line(err, 17)
    assert "expected 'Frames:'" in str(err)


@pytest.mark.parametrize("bad", ["Frame Time: 0", "Frame Time: -0.0333", "Frame Time: 0.0", "Frame Time: nan",
                                 "Frame Time: inf", "Frame Time: fast", "Frame Time:"])
def test_frame_time_invalid(tmp_path, bad):
    err = _lines_error(tmp_path, replaced(18, bad))
    assert_line(err, 18)
    assert "Frame Time" in str(err)


def test_frame_time_missing(tmp_path):
    err = _lines_error(tmp_path, replaced(18, "Rate: 30"))
    assert_line(err, 18)
    assert "expected 'Frame Time:'" in str(err)


def test_no_motion_section(tmp_path):
    err = _lines_error(tmp_path, BASE_LINES[:15])
    assert "MOTION" in str(err)


def test_truncated_hierarchy(tmp_path):
    err = _lines_error(tmp_path, BASE_LINES[:9] + BASE_LINES[15:])
    assert err.line in (9, 10), str(err)
    assert "expected" in str(err)


@pytest.mark.parametrize("content", [b"", b"   \n\n\t \r\n"], ids=["empty", "whitespace"])
def test_empty_file(tmp_path, content):
    err = _error(tmp_path, content)
    assert "empty" in str(err) and "HIERARCHY" in str(err)


def test_binary_file(tmp_path):
    rng = np.random.default_rng(42)
    blob = b"HIERARCHY\nROOT\x00\x01" + rng.integers(0, 256, 500, dtype=np.uint8).tobytes() + b"\x00"
    err = _error(tmp_path, blob)
    assert "binary" in str(err) and "NUL" in str(err)


def test_non_utf8_file(tmp_path):
    raw = text_of(replaced(6, "  JOINT Ch\xe9st")).encode("latin-1")
    err = _error(tmp_path, raw)
    assert_line(err, 6)
    assert "UTF-8" in str(err)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.bvh"
    with pytest.raises(BvhError) as info:
        read_bvh(path)
    assert str(path) in str(info.value)


def test_bvh_error_is_value_error():
    assert issubclass(BvhError, ValueError)
