"""Read and write BVH files: tokens, hierarchy, channels. No maths beyond parsing.

The parser is written against the format, not against one exporter: any whitespace
(tabs, CRLF, CR, mixed line endings, trailing spaces), a UTF-8 BOM, exponents such as
``-6.47351e-005`` or ``.0083333``, any channel count and order on any joint. Every
problem is a :class:`BvhError` naming the file, the line and what was expected.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import StmclError
from .inputs import read_input_bytes
from .run import atomic_write_bytes

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
ALL_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS


class BvhError(StmclError):
    """A malformed BVH file: the message names the file, the line and what was expected."""

    def __init__(self, path, line, message):
        self.path, self.line = str(path), line
        where = f"{self.path}, line {line}" if line else self.path
        super().__init__(f"{where}: {message}")


@dataclass
class Joint:
    """One node of the hierarchy. End Sites have ``end_site=True`` and no channels."""

    name: str
    parent: int  # index into Skeleton.joints, -1 for the root
    offset: np.ndarray  # (3,) float64
    channels: list[str] = field(default_factory=list)
    end_site: bool = False


@dataclass
class Skeleton:
    """Joints in file (depth-first) order, so a parent always precedes its children."""

    joints: list[Joint]

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> np.ndarray:
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    @property
    def offsets(self) -> np.ndarray:
        return np.array([j.offset for j in self.joints], dtype=np.float64)

    @property
    def depths(self) -> np.ndarray:
        """Each joint's number of ancestors (a root's is 0)."""
        depth = np.zeros(len(self.joints), dtype=np.int64)
        for n, j in enumerate(self.joints):
            depth[n] = 0 if j.parent < 0 else depth[j.parent] + 1
        return depth

    @property
    def channel_count(self) -> int:
        return sum(len(j.channels) for j in self.joints)

    def channel_slices(self) -> list[slice]:
        """Where each joint's channels sit in a frame line."""
        out, start = [], 0
        for j in self.joints:
            out.append(slice(start, start + len(j.channels)))
            start += len(j.channels)
        return out

    def topology(self) -> list[tuple[str, str | None, bool]]:
        """(name, parent name, is End Site) per joint: what 'same skeleton' compares."""
        names = self.names
        return [(j.name, names[j.parent] if j.parent >= 0 else None, j.end_site) for j in self.joints]


@dataclass
class Motion:
    """A parsed BVH file: skeleton, frame time (s) and channel values [frames, channels]."""

    skeleton: Skeleton
    frame_time: float
    values: np.ndarray  # (F, C) float64
    path: str = ""

    @property
    def frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


MAX_BVH_BYTES = 2 * 1024 ** 3  # a BVH text bigger than this is refused before it is read
MIN_FRAME_TIME = 1e-6  # seconds: no capture runs at a million frames per second
MAX_DEPTH = 256  # joints nested deeper than this are refused (a real rig is a few tens deep)


def _read_text(path) -> str:
    data = read_input_bytes(path, lambda reason: BvhError(path, 0, reason), MAX_BVH_BYTES)  # links followed
    if not data.strip():
        raise BvhError(path, 0, "file is empty; expected a BVH file starting with HIERARCHY")
    if b"\x00" in data:
        raise BvhError(path, 0, "file is binary (contains NUL bytes); expected a BVH text file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise BvhError(path, line, "file is not UTF-8 text; expected a BVH text file") from None


class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its line number."""

    def __init__(self, path, lines):
        self.path = path
        self.items = [(tok, n + 1) for n, line in enumerate(lines) for tok in line.split()]
        self.pos = 0

    def peek(self):
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    @property
    def line(self):
        if self.pos < len(self.items):
            return self.items[self.pos][1]
        return self.items[-1][1] if self.items else 0

    def next(self, expected):
        if self.pos >= len(self.items):
            raise BvhError(self.path, self.line, f"unexpected end of file; expected {expected}")
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word):
        tok, line = self.next(repr(word))
        if tok != word:
            raise BvhError(self.path, line, f"expected {word!r}, found {tok!r}")

    def number(self, what):
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise BvhError(self.path, line, f"expected {what} (a number), found {tok!r}") from None
        if not math.isfinite(value):
            raise BvhError(self.path, line, f"{what} is not finite ({tok!r})")
        return value

    def integer(self, what):
        tok, line = self.next(what)
        try:
            return int(tok)
        except ValueError:
            raise BvhError(self.path, line, f"expected {what} (an integer), found {tok!r}") from None


def _parse_joint(tokens: _Tokens, joints: list[Joint], parent: int, keyword: str, depth: int = 0):
    line = tokens.line
    if depth > MAX_DEPTH:
        raise BvhError(tokens.path, line, f"joints nested deeper than {MAX_DEPTH} levels; not a skeleton")
    if keyword == "End":
        tokens.expect("Site")
        name = f"{joints[parent].name}_End"
        end_site = True
    else:
        name, line = tokens.next("a joint name")
        if name == "{":
            raise BvhError(tokens.path, line, f"{keyword} without a name")
        end_site = False
    tokens.expect("{")
    tokens.expect("OFFSET")
    offset = np.array([tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z")])
    channels: list[str] = []
    if tokens.peek() == "CHANNELS":
        if end_site:
            raise BvhError(tokens.path, tokens.line, "an End Site cannot have CHANNELS")
        tokens.next("CHANNELS")
        count_line = tokens.line
        count = tokens.integer("the CHANNELS count")
        if not 0 <= count <= 6:
            raise BvhError(tokens.path, count_line, f"CHANNELS count {count} is not between 0 and 6")
        for _ in range(count):
            ch, cline = tokens.next(f"{count} channel names")
            if ch not in ALL_CHANNELS:
                raise BvhError(tokens.path, cline,
                               f"unknown channel {ch!r} (CHANNELS {count} declares {count} names from "
                               f"{', '.join(ALL_CHANNELS)})")
            if ch in channels:
                raise BvhError(tokens.path, cline, f"channel {ch!r} repeated on joint {name!r}")
            channels.append(ch)
    index = len(joints)
    joints.append(Joint(name, parent, offset, channels, end_site))
    while True:
        tok, tline = tokens.next("'}', JOINT or End Site")
        if tok == "}":
            return
        if tok in ("JOINT", "End"):
            if end_site:
                raise BvhError(tokens.path, tline, "an End Site cannot have children")
            _parse_joint(tokens, joints, index, tok, depth + 1)
        else:
            raise BvhError(tokens.path, tline, f"unknown keyword {tok!r}; expected '}}', JOINT or End Site")


def _header_value(path, lines, n, label):
    """The value after 'Frames:' or 'Frame Time:' on the first non-blank line from n (0-based).

    Returns (value text, index of that line)."""
    while n < len(lines) and not lines[n].strip():
        n += 1
    if n >= len(lines):
        raise BvhError(path, n, f"unexpected end of file; expected '{label}'")
    text = lines[n].strip()
    compact = " ".join(text.split())
    if not compact.startswith(label):
        raise BvhError(path, n + 1, f"expected '{label}', found {text[:40]!r}")
    return compact[len(label):].strip(), n


def read_bvh(path) -> Motion:
    """Parse one BVH file; raise BvhError on anything malformed."""
    path = os.fspath(path)
    lines = _read_text(path).splitlines()
    motion_at = next((n for n, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if motion_at is None:
        raise BvhError(path, len(lines), "no MOTION section")
    tokens = _Tokens(path, lines[:motion_at])
    tokens.expect("HIERARCHY")
    joints: list[Joint] = []
    tok, line = tokens.next("ROOT")
    if tok != "ROOT":
        raise BvhError(path, line, f"expected 'ROOT', found {tok!r}")
    _parse_joint(tokens, joints, -1, "ROOT")
    if tokens.peek() is not None:
        tok, line = tokens.next("MOTION")
        if tok == "}":
            raise BvhError(path, line, "unbalanced braces: '}' without a matching '{'")
        raise BvhError(path, line, f"unknown keyword {tok!r} after the hierarchy; expected MOTION "
                                   "(one ROOT per file)")
    seen = {}
    for j in joints:
        if j.name in seen:
            raise BvhError(path, 0, f"joint name {j.name!r} is used twice; joints are told apart by name")
        seen[j.name] = True
    skeleton = Skeleton(joints)

    frames_text, at = _header_value(path, lines, motion_at + 1, "Frames:")
    try:
        frames = int(frames_text)
    except ValueError:
        raise BvhError(path, at + 1, f"expected an integer after 'Frames:', found {frames_text!r}") from None
    if frames <= 0:
        raise BvhError(path, at + 1, f"Frames: {frames}; a clip needs at least one frame")
    time_text, at = _header_value(path, lines, at + 1, "Frame Time:")
    try:
        frame_time = float(time_text)
    except ValueError:
        raise BvhError(path, at + 1, f"expected a number after 'Frame Time:', found {time_text!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BvhError(path, at + 1, f"Frame Time {time_text} must be a positive number")
    if frame_time < MIN_FRAME_TIME:  # 5e-324 s: a rate of infinity frames per second
        raise BvhError(path, at + 1, f"Frame Time {time_text} s is over {1 / MIN_FRAME_TIME:,.0f} frames per second; "
                                     "expected seconds per frame (e.g. 0.0333333 for 30 fps)")

    width = skeleton.channel_count
    if width == 0:  # nothing to read: a skeleton without channels has empty frame lines, one per frame
        if frames > len(lines) - at - 1:
            raise BvhError(path, at + 1, f"'Frames: {frames}' but the file has only {len(lines) - at - 1} lines "
                                         "after it")
        return Motion(skeleton, frame_time, np.zeros((frames, 0)), path)
    first = at + 1
    rows: list[list[str]] = []  # per frame line: its line number and its fields
    numbers: list[int] = []
    for n in range(first, len(lines)):
        fields = lines[n].split()
        if not fields:
            continue
        if len(rows) == frames:
            raise BvhError(path, n + 1, f"more frame lines than 'Frames: {frames}' declares")
        if len(fields) != width:
            raise BvhError(path, n + 1, f"frame {len(rows)} has {len(fields)} values; the CHANNELS declare {width}")
        rows.append(fields)
        numbers.append(n)
    if len(rows) != frames:
        raise BvhError(path, len(lines), f"'Frames: {frames}' but {len(rows)} frame lines present")
    try:
        values = np.array(rows, dtype=np.float64)  # one conversion for the whole clip
    except ValueError:
        k = next(k for k, fields in enumerate(rows) if not all(is_number(f) for f in fields))
        bad = next(f for f in rows[k] if not is_number(f))
        raise BvhError(path, numbers[k] + 1, f"frame {k}: {bad!r} is not a number") from None
    finite = np.isfinite(values)
    if not finite.all():
        k = int(np.argmin(finite.all(axis=1)))
        bad = rows[k][int(np.argmin(finite[k]))]
        raise BvhError(path, numbers[k] + 1, f"frame {k}: value {bad!r} is not finite")
    return Motion(skeleton, frame_time, values, path)


def is_number(text) -> bool:
    """Whether ``text`` parses as a float (BVH values, CSV headers)."""
    try:
        float(text)
        return True
    except ValueError:
        return False


def _fmt(x: float, precision: int) -> str:
    text = f"{x:.{precision}g}"
    return "0" if text == "-0" else text


def format_bvh(motion: Motion, precision: int = 9) -> str:
    """BVH text for a motion; ``precision`` significant digits per value."""
    sk = motion.skeleton
    children: dict[int, list[int]] = {i: [] for i in range(len(sk.joints))}
    for i, j in enumerate(sk.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    out = ["HIERARCHY"]

    def emit(i, depth):
        j = sk.joints[i]
        pad = "  " * depth
        head = "ROOT" if j.parent < 0 else ("End Site" if j.end_site else "JOINT")
        out.append(f"{pad}{head}" if j.end_site else f"{pad}{head} {j.name}")
        out.append(pad + "{")
        out.append(f"{pad}  OFFSET " + " ".join(_fmt(v, precision) for v in j.offset))
        if not j.end_site:
            out.append(f"{pad}  CHANNELS {len(j.channels)}" + "".join(" " + c for c in j.channels))
        for c in children[i]:
            emit(c, depth + 1)
        out.append(pad + "}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.frames}")
    out.append(f"Frame Time: {_fmt(motion.frame_time, precision)}")
    values = np.asarray(motion.values, dtype=np.float64) + 0.0  # + 0.0: -0.0 becomes 0 (as _fmt writes it)
    line = " ".join([f"%.{precision}g"] * values.shape[1])  # one format per frame line, not one per value
    out.extend(line % tuple(row) for row in values.tolist())
    return "\n".join(out) + "\n"


def as_written(values: np.ndarray, precision: int = 9) -> np.ndarray:
    """Channel values as :func:`format_bvh` writes them and :func:`read_bvh` reads them back (each rounded to
    ``precision`` significant digits), without the text: what a reader of the file will play."""
    values = np.asarray(values, dtype=np.float64) + 0.0
    text = " ".join([f"%.{precision}g"] * values.size) % tuple(values.ravel().tolist())  # one format, as format_bvh
    return np.array(text.split(), dtype=np.float64).reshape(values.shape)


def write_bvh(path, motion: Motion, precision: int = 9, fsync: bool = True) -> None:
    """Write atomically: a temporary name in the same folder, renamed when complete (fsynced unless told not
    to: files in a folder that is synced and renamed as a whole)."""
    atomic_write_bytes(path, format_bvh(motion, precision).encode("utf-8"), fsync)


__all__ = ["BvhError", "Joint", "Motion", "Skeleton", "as_written", "format_bvh", "is_number", "read_bvh", "write_bvh",
           "ALL_CHANNELS", "POSITION_CHANNELS", "ROTATION_CHANNELS"]
