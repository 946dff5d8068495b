"""Text columns from numpy arrays, byte-identical to Python's ``format`` (no Python object per value).

A column is a pair (chars [n, w] uint8, keep [n, w] bool); :func:`join_lines` lays columns side by
side and drops the characters not kept, giving the lines' bytes. Numbers are rounded with
np.rint (half to even) on the scaled value; where the scaling may have moved a value across a
rounding tie (it is within 1e-9 of one, or too large for exact integers), that value alone is
formatted by Python, so every output equals ``format(float(x), spec)``.
"""

from __future__ import annotations

import numpy as np

_DIGIT = np.uint8(ord("0"))
_TIE_MARGIN = 1e-9
_EXACT = 2.0 ** 52  # scaled values below this are exact integers after rint


def literal(text: str, n: int):
    """The same characters on every row."""
    b = np.frombuffer(text.encode(), dtype=np.uint8)
    return np.broadcast_to(b, (n, len(b))), np.ones((n, len(b)), dtype=bool)


def table(codes: np.ndarray, words: np.ndarray):
    """words[codes] for a [k, w] uint8 table of equal-width words."""
    chars = words[codes]
    return chars, np.ones(chars.shape, dtype=bool)


_QUAD = np.array([list(f"{k:04d}".encode()) for k in range(10_000)], dtype=np.uint8)  # 4 digits a lookup


def _digits(v: np.ndarray, width: int) -> np.ndarray:
    """The last ``width`` decimal digits of non-negative int64 values, zero-padded, as chars [n, width]."""
    quads = -(-width // 4)
    parts = [_QUAD[(v // 10 ** (4 * q)) % 10_000] for q in range(quads - 1, -1, -1)]
    chars = parts[0] if quads == 1 else np.concatenate(parts, axis=1)
    return chars[:, 4 * quads - width:]


def integers(values: np.ndarray, width: int | None = None):
    """Non-negative integers in decimal ('{:d}')."""
    v = np.asarray(values, dtype=np.int64)
    if len(v) and v.min() < 0:
        raise ValueError("integers() formats non-negative values only")
    width = width or max(1, len(str(int(v.max()) if len(v) else 0)))
    chars = _digits(v, width)
    lead = np.cumprod(chars[:, :-1] == _DIGIT, axis=1, dtype=np.uint8).sum(axis=1)  # leading zeros
    keep = np.arange(width)[None, :] >= lead[:, None]
    return chars, keep


def _python(values, spec, rows, chars, keep):
    """Format values[rows] with Python into the columns (the few values numpy cannot round exactly)."""
    for r in rows:
        text = format(float(values[r]), spec).encode()
        if len(text) > chars.shape[1]:
            raise ValueError(f"{values[r]!r} formats wider than its column ({spec})")
        chars[r, :] = ord(" ")
        chars[r, :len(text)] = np.frombuffer(text, dtype=np.uint8)
        keep[r, :] = False
        keep[r, :len(text)] = True


def _scaled(x: np.ndarray, k: np.ndarray):
    """rint(x · 10^k) and whether that is certainly the correctly rounded value (k ≥ 0 or < 0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        up = np.power(10.0, np.abs(k))
        y = np.where(k >= 0, x * up, x / up)
        frac = y - np.floor(y)
        sure = np.isfinite(y) & (y < _EXACT) & (np.abs(frac - 0.5) > _TIE_MARGIN * np.maximum(1.0, y * 1e-6))
        return np.where(sure, np.rint(y), 0.0).astype(np.int64), sure


def fixed(values: np.ndarray, decimals: int):
    """'{:.{decimals}f}' of float values (sign kept for negative zero, as Python does)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    scaled, sure = _scaled(np.abs(x), np.full(n, decimals))
    scaled = np.where(sure, scaled, 0)
    whole, frac = np.divmod(scaled, 10 ** decimals)
    ic, ik = integers(whole)
    sign = (np.full((n, 1), ord("-"), np.uint8), np.signbit(x)[:, None])
    point = literal("." if decimals else "", n)
    parts = [sign, (ic, ik), point] + ([(_digits(frac, decimals), np.ones((n, decimals), bool))] if decimals else [])
    chars = np.concatenate([c for c, _ in parts], axis=1)
    keep = np.concatenate([k for _, k in parts], axis=1)
    bad = np.nonzero(~sure)[0]
    if len(bad):  # room for Python's text of the values numpy could not round exactly
        pad = max(len(format(float(x[r]), f".{decimals}f")) for r in bad)
        if pad > chars.shape[1]:
            chars = np.pad(chars, ((0, 0), (0, pad - chars.shape[1])))
            keep = np.pad(keep, ((0, 0), (0, pad - keep.shape[1])))
        _python(x, f".{decimals}f", bad, chars, keep)
    return chars, keep


def general6(values: np.ndarray):
    """'{:.6g}' of float values (6 significant digits, trailing zeros removed, exponent outside 1e-4 … 1e6)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    width = 14  # -d.ddddde-XX
    chars = np.full((n, width), ord(" "), dtype=np.uint8)
    keep = np.zeros((n, width), dtype=bool)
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
    up = pos & (m == 1_000_000)  # rounded up to the next power of ten
    m, e = np.where(up, 100_000, m), e + up
    sure &= pos & (np.abs(e) < 100)
    zero = np.isfinite(x) & (x == 0)
    sure |= zero
    m = np.where(zero, 0, m)
    md = _digits(m, 6)
    trailing = np.cumprod(md[:, :0:-1] == _DIGIT, axis=1, dtype=np.uint8).sum(axis=1)
    last = 5 - trailing.astype(np.int64)  # index of the last significant digit kept
    chars[:, 0], keep[:, 0] = ord("-"), np.signbit(x) & sure
    for X in np.unique(e[sure & ~zero]):
        rows = np.nonzero(sure & ~zero & (e == X))[0]
        cols = []  # (character source, keep) per output column after the sign
        if -4 <= X < 6:
            if X >= 0:
                digits = [(md[rows, i], None) for i in range(X + 1)]
                frac = [(md[rows, i], last[rows] >= i) for i in range(X + 1, 6)]
            else:
                digits = [(np.full(len(rows), _DIGIT), None)]
                frac = [(np.full(len(rows), _DIGIT), None) for _ in range(-X - 1)]
                frac += [(md[rows, i], last[rows] >= i) for i in range(6)]
            point = (np.full(len(rows), ord("."), np.uint8), last[rows] > X if X >= 0 else None)
            cols = digits + [point] + frac
            tail = []
        else:
            cols = [(md[rows, 0], None), (np.full(len(rows), ord("."), np.uint8), last[rows] > 0)]
            cols += [(md[rows, i], last[rows] >= i) for i in range(1, 6)]
            text = np.array([f"e{int(X):+03d}".encode()] * len(rows))
            tail = [(text.view(np.uint8).reshape(len(rows), -1)[:, i], None) for i in range(4)]
        cols += tail
        chars[rows, 1:1 + len(cols)] = np.stack([src for src, _ in cols], axis=1)
        keep[rows, 1:1 + len(cols)] = np.stack([np.ones(len(rows), bool) if k is None else k for _, k in cols], axis=1)
    zrows = np.nonzero(zero)[0]
    chars[zrows, 1], keep[zrows, 1] = _DIGIT, True
    _python(x, ".6g", np.nonzero(~sure)[0], chars, keep)
    return chars, keep


def join_lines(columns, separator: str = ",") -> bytes:
    """The rows of ``columns`` as lines: columns joined by ``separator``, each line ending in a newline."""
    n = columns[0][0].shape[0]
    parts = []
    for k, col in enumerate(columns):
        if k:
            parts.append(literal(separator, n))
        parts.append(col)
    parts.append(literal("\n", n))
    chars = np.concatenate([np.asarray(c, dtype=np.uint8) for c, _ in parts], axis=1)
    keep = np.concatenate([np.asarray(k, dtype=bool) for _, k in parts], axis=1)
    return chars[keep].tobytes()
