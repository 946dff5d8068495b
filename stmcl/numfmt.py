"""Text columns from numpy arrays, byte-identical to Python's ``format`` (no Python object per value).

A column is a uint8 array [n, w] of characters, NUL where a row's text is shorter than w;
:func:`join_lines` lays columns side by side and drops the NULs, giving the lines' bytes.
Numbers are rounded with np.rint (half to even) on the scaled value; where the scaling may have
moved a value across a rounding tie (it is within 1e-9 of one, or too large for exact integers),
that value alone is formatted by Python, so every output equals ``format(float(x), spec)``.
"""

from __future__ import annotations

import re

import numpy as np

# numbers as people write them, in ASCII (Python's int() and float() also take 2_4 and full-width digits): what
# the command line (cli/numbers.py) and synth's CSV files accept
INTEGER_TEXT = re.compile(r"[+-]?[0-9]+")
DECIMAL_TEXT = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?")

_NUL = 0
_DIGIT = ord("0")
_TIE_MARGIN = 1e-9
_EXACT = 2.0 ** 52  # scaled values below this are exact integers after rint
# 4-digit groups: zero-padded ("0042"), NUL-padded ("\0\042", a number's leading group), empty
_QUADS = np.array([list(f"{k:04d}".encode()) for k in range(10_000)]
                  + [list(f"{k:>4d}".replace(" ", "\0").encode()) for k in range(10_000)]
                  + [[0, 0, 0, 0]] * 10_000, dtype=np.uint8)


def literal(text: str, n: int) -> np.ndarray:
    """The same characters on every row."""
    return np.broadcast_to(np.frombuffer(text.encode(), dtype=np.uint8), (n, len(text.encode())))


def table(codes: np.ndarray, words: np.ndarray) -> np.ndarray:
    """words[codes] for a [k, w] uint8 table of words (NUL-padded)."""
    return words[codes]


def _digits(v: np.ndarray, width: int) -> np.ndarray:
    """The last ``width`` decimal digits of non-negative int64 values, zero-padded."""
    quads = -(-width // 4)
    parts = [_QUADS[(v // 10 ** (4 * q)) % 10_000] for q in range(quads - 1, -1, -1)]
    chars = parts[0] if quads == 1 else np.concatenate(parts, axis=1)
    return chars[:, 4 * quads - width:]


def integers(values: np.ndarray) -> np.ndarray:
    """Non-negative integers in decimal ('{:d}'), as wide as the largest."""
    v = np.asarray(values, dtype=np.int64)
    if len(v) and v.min() < 0:
        raise ValueError("integers() formats non-negative values only")
    top = int(v.max()) if len(v) else 0
    quads = max(1, -(-len(str(top)) // 4))
    parts = []
    for q in range(quads - 1, -1, -1):
        low = 10 ** (4 * q)
        mode = np.where(v >= low * 10_000, 0, np.where((v >= low) | (q == 0), 1, 2))
        parts.append(_QUADS[(v // low) % 10_000 + 10_000 * mode])
    return parts[0] if quads == 1 else np.concatenate(parts, axis=1)


def _python(values, spec, rows, chars) -> np.ndarray:
    """Format values[rows] with Python into the column (the few values numpy cannot round exactly)."""
    texts = [format(float(values[r]), spec).encode() for r in rows]
    width = max([chars.shape[1]] + [len(t) for t in texts])
    if width > chars.shape[1]:
        chars = np.pad(chars, ((0, 0), (0, width - chars.shape[1])))
    for r, text in zip(rows, texts):
        chars[r, :] = _NUL
        chars[r, :len(text)] = np.frombuffer(text, dtype=np.uint8)
    return chars


with np.errstate(over="ignore"):
    _POW10 = 10.0 ** np.arange(400)  # 10^k as Python computes it (inf past 10^308)


def _scaled(x: np.ndarray, k):
    """rint(x · 10^k) and whether that is certainly the correctly rounded value."""
    with np.errstate(over="ignore", invalid="ignore"):
        k = np.asarray(k)
        up = _POW10[np.minimum(np.abs(k), len(_POW10) - 1)]
        y = np.where(k >= 0, x * up, x / up)
        frac = y - np.floor(y)
        sure = np.isfinite(y) & (y < _EXACT) & (np.abs(frac - 0.5) > _TIE_MARGIN * np.maximum(1.0, y * 1e-6))
        return np.where(sure, np.rint(y), 0.0).astype(np.int64), sure


def fixed(values: np.ndarray, decimals: int) -> np.ndarray:
    """'{:.{decimals}f}' of float values (sign kept for negative zero, as Python does)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    scaled, sure = _scaled(np.abs(x), decimals)
    whole, frac = np.divmod(scaled, 10 ** decimals)
    sign = np.where(np.signbit(x), ord("-"), _NUL).astype(np.uint8)[:, None]
    parts = [sign, integers(whole)]
    if decimals:
        parts += [literal(".", n), _digits(frac, decimals)]
    chars = np.concatenate(parts, axis=1)
    bad = np.nonzero(~sure)[0]
    return _python(x, f".{decimals}f", bad, chars) if len(bad) else chars


_TRAILING = np.array([4] + [len(str(k)) - len(str(k).rstrip("0")) for k in range(1, 10_000)], dtype=np.int64)
# general6's layouts: output column → source column of [6 digits, point or NUL, "0", NUL, "e", ±, 2 exponent digits,
# "."]; rows 0 … 9 the fixed layouts of exponents −4 … 5, row 10 the exponential one
_G6_WIDTH = 12
_G6_SOURCE_CONST = np.array([ord("0"), _NUL, ord("e")], dtype=np.uint8)


def _g6_layouts() -> np.ndarray:
    pt, zero, nul, e, sign, x1, x2, dot = 6, 7, 8, 9, 10, 11, 12, 13
    rows = []
    for X in range(-4, 6):
        if X >= 0:
            cols = list(range(X + 1)) + [pt] + list(range(X + 1, 6))
        else:
            cols = [zero, dot] + [zero] * (-X - 1) + list(range(6))
        rows.append(cols)
    rows.append([0, pt, 1, 2, 3, 4, 5, e, sign, x1, x2])
    return np.array([r + [nul] * (_G6_WIDTH - len(r)) for r in rows], dtype=np.int64)


_G6_LAYOUTS = _g6_layouts()


def general6(values: np.ndarray) -> np.ndarray:
    """'{:.6g}' of float values (6 significant digits, trailing zeros removed, exponent outside 1e-4 … 1e6)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    a = np.abs(x)
    pos = np.isfinite(a) & (a > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(pos, np.floor(np.log10(np.where(pos, a, 1.0))), 0).astype(np.int64)
    m, sure = _scaled(a, 5 - e)
    for _ in range(2):  # log10 off by one near powers of ten; rounding up to 10^6
        off = np.nonzero(pos & ((m < 100_000) | (m >= 1_000_000)))[0]
        if not len(off):
            break
        e[off] += np.where(m[off] < 100_000, -1, 1)
        m[off], sure[off] = _scaled(a[off], 5 - e[off])
    zero = np.isfinite(x) & (x == 0)
    sure = (sure & pos & (np.abs(e) < 100)) | zero
    m, e = np.where(sure & ~zero, m, 0), np.where(sure & ~zero, e, 0)
    low = m % 10_000
    trailing = np.minimum(5, np.where(low == 0, 4 + ((m // 10_000) % 10 == 0), _TRAILING[low]))
    fixed_form = (e >= -4) & (e < 6)
    integer = np.where(fixed_form, np.maximum(e, 0), 0)  # digits up to here stay; trailing zeros after it go
    source = np.empty((n, 14), dtype=np.uint8)
    source[:, :6] = _digits(m, 6)
    source[:, :6][np.arange(6)[None, :] > np.maximum(5 - trailing, integer)[:, None]] = _NUL
    source[:, 6] = np.where(5 - trailing > integer, ord("."), _NUL)
    source[:, 7:10] = _G6_SOURCE_CONST
    source[:, 10] = np.where(e < 0, ord("-"), ord("+"))
    source[:, 11:13] = _QUADS[np.abs(e)][:, 2:]
    source[:, 13] = ord(".")
    layout = _G6_LAYOUTS[np.where(fixed_form, e + 4, 10)]
    chars = np.empty((n, 1 + _G6_WIDTH), dtype=np.uint8)
    chars[:, 0] = np.where(np.signbit(x) & sure, ord("-"), _NUL)
    chars[:, 1:] = np.take_along_axis(source, layout, axis=1)
    bad = np.nonzero(~sure)[0]
    return _python(x, ".6g", bad, chars) if len(bad) else chars


def join_lines(columns, separator: str = ",") -> bytes:
    """The rows of ``columns`` as lines: columns joined by ``separator``, each line ending in a newline."""
    n = columns[0].shape[0]
    parts = []
    for k, col in enumerate(columns):
        if k:
            parts.append(literal(separator, n))
        parts.append(col)
    parts.append(literal("\n", n))
    return np.concatenate(parts, axis=1).tobytes().translate(None, b"\0")
