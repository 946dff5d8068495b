"""What the synth modules share: their error, CSV rows, the search frontier."""

from __future__ import annotations

import csv
import io
import math
import re

import numpy as np

from ...bvh import is_number
from ...errors import RunError
from ...inputs import read_input_text
from ...numfmt import DECIMAL_TEXT

MAX_MOTION_SECONDS = 3600.0  # the longest motion one synth makes (an hour: 108,000 frames at 30 fps)
MAX_PATH_POINTS = 10_000  # points of a --path (one a body height apart is 170 m of path)
MAX_CSV_BYTES = 64 << 20  # a path, command or label CSV: a million rows is already far more than a plan can use


class SynthError(RunError):
    """Bad synth input: a run that is not snapped, a malformed CSV, an impossible option."""


ASCII_NUMBER = re.compile(DECIMAL_TEXT.pattern + r"|[+-]?(inf|infinity|nan)", re.I)


def number(text: str) -> float:
    """A CSV cell as a number, written as people write one (ASCII digits, point, exponent; inf and nan pass, for
    the callers' "must be finite"); ValueError for Python's extras (``2_4``, full-width digits) and the rest."""
    if not ASCII_NUMBER.fullmatch(text.strip()):
        raise ValueError(text)
    return float(text)


def check_motion_seconds(seconds: float, what: str) -> None:
    """SynthError for a motion longer than MAX_MOTION_SECONDS (``what`` says whose length it is)."""
    if seconds > MAX_MOTION_SECONDS:
        raise SynthError(f"{what}: about {seconds:.4g} s of motion; synth makes at most {MAX_MOTION_SECONDS:g} s")


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _csv_rows(path, what: str) -> list[list[str]]:
    """The rows of a UTF-8 CSV file given with option ``what``; SynthError when it cannot be read."""
    text = read_input_text(path, lambda reason: SynthError(f"{what} {path}: {reason}"), limit=MAX_CSV_BYTES)
    try:
        return list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise SynthError(f"{what} {path}: not a CSV file ({exc})") from None


def read_points_csv(path, columns: int, what: str):
    """Rows of ``columns`` finite numbers; an optional header line of names; SynthError otherwise."""
    rows = _csv_rows(path, what)
    out: list[list[float]] = []
    header: list[str] | None = None
    for n, row in enumerate(rows, 1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if header is None and not out and not is_number(cells[0]):
            header = [c.lower() for c in cells]
            continue
        if len(cells) != columns:
            raise SynthError(f"{what} {path}, line {n}: {len(cells)} values; expected {columns}")
        try:
            vals = [number(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not ASCII_NUMBER.fullmatch(c))
            raise SynthError(f"{what} {path}, line {n}: {bad!r} is not a number") from None
        if not all(math.isfinite(v) for v in vals):
            raise SynthError(f"{what} {path}, line {n}: values must be finite numbers (found {', '.join(cells)})")
        out.append(vals)
    if not out:
        raise SynthError(f"{what} {path}: no data rows")
    return np.array(out, dtype=np.float64), header


def _backtrack(frontiers, parent, edge):
    """Edge sequence ending with ``edge`` whose parent is row ``parent`` of the last frontier."""
    seq = [edge]
    for level in range(len(frontiers) - 1, 0, -1):
        f = frontiers[level]
        seq.append(int(f["last"][parent]))
        parent = int(f["parent"][parent])
    return seq[::-1], parent


def _expand_all(g, frontier):
    """(parent rows, edges, M) for every out-edge of every frontier state."""
    pp, ee, mm = [], [], []
    for i in range(len(frontier["t"])):
        l = int(frontier["last"][i])
        if l >= 0:
            cand, M = g.succ[l], g.succ_M[l]
        else:
            cand = g.out_edges[int(frontier["hub"][i])]
            M = np.zeros((len(cand), 3))
        pp.append(np.full(len(cand), i))
        ee.append(cand)
        mm.append(M)
    return np.concatenate(pp), np.concatenate(ee), np.concatenate(mm)


def _nth_in_group(groups):
    """For each element, how many earlier elements share its group (0 for the first)."""
    order = np.argsort(groups, kind="stable")
    g = groups[order]
    start = np.concatenate([[0], np.nonzero(g[1:] != g[:-1])[0] + 1]) if len(g) else np.zeros(0, np.int64)
    first = np.repeat(start, np.diff(np.concatenate([start, [len(g)]])))
    out = np.empty(len(g), dtype=np.int64)
    out[order] = np.arange(len(g)) - first
    return out


def _dedup(key, score, limit):
    """Rows (best score first) keeping one per distinct key row, at most ``limit``."""
    order = np.argsort(score, kind="stable")
    _, first = np.unique(key[order], axis=0, return_index=True)
    return order[np.sort(first)][:limit]


def _start_hub(g, start):
    if start not in g.out_edges:
        raise SynthError(f"--start {start}: no such hub; the graph's hubs are {', '.join(map(str, g.hubs))}")
    return int(start)

def _round(x, n=4):
    return None if x is None else round(float(x), n)
