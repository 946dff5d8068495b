"""stmcl.numfmt: numpy-formatted columns equal Python's format() for every value (matches.csv stays byte-stable)."""

from __future__ import annotations

import numpy as np
import pytest

from stmcl import numfmt

EDGES = [0.0, -0.0, 1e6, 999999.5, 999999.4, 0.0001, 0.00009999995, 100000.5, 1.5, 2.5, 123456.5, 1e-5, 5e-5,
         123000, 120000, 100000, 10, 1, 12000.5, 0.125, -0.0000125, 2.5e-7, 1234.56785, 1e300, -1e-300, 3e-310]


def _values(dtype, n=60_000, seed=1):
    """Values over 18 decades, both signs, whole numbers, and the rounding edges above."""
    rng = np.random.default_rng(seed)
    spread = rng.standard_normal(n) * 10.0 ** rng.integers(-9, 9, n)
    whole = np.round(rng.standard_normal(n // 4) * 10.0 ** rng.integers(0, 7, n // 4))
    with np.errstate(over="ignore"):
        return np.concatenate([spread, whole, EDGES]).astype(dtype)


def _lines(column) -> list[str]:
    return numfmt.join_lines([column]).decode().split("\n")[:-1]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_general6_equals_python(dtype):
    x = np.concatenate([_values(dtype), np.array([np.inf, -np.inf, np.nan], dtype)])
    assert _lines(numfmt.general6(x)) == [format(float(v), ".6g") for v in x]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("decimals", [0, 4, 6])
def test_fixed_equals_python(dtype, decimals):
    x = _values(dtype)
    x = np.concatenate([x[np.abs(x) < 1e12], np.array([1e17, -3e20, 2.0 ** 60], dtype)])
    assert _lines(numfmt.fixed(x, decimals)) == [format(float(v), f".{decimals}f") for v in x]


def test_integers_and_join():
    rng = np.random.default_rng(2)
    v = np.concatenate([np.arange(0, 10_050), rng.integers(0, 10 ** 12, 20_000), [10 ** 8, 99_999_999, 10 ** 12]])
    assert _lines(numfmt.integers(v)) == [str(int(k)) for k in v]
    words = np.frombuffer(b"LRL---\0R", dtype=np.uint8).reshape(-1, 2)
    codes = np.array([0, 3, 2])
    text = numfmt.join_lines([numfmt.integers(np.array([5, 10, 0])), numfmt.table(codes, words),
                              numfmt.fixed(np.array([-0.0, 2.5, 1e-9]), 2)])
    assert text == b"5,LR,-0.00\n10,R,2.50\n0,--,0.00\n"
    with pytest.raises(ValueError):
        numfmt.integers(np.array([-1]))
