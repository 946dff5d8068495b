"""floor.py, the production floor transforms, against the float64 oracle and against each other."""

import numpy as np
import pytest

from stmcl import floor
from stmcl.reference import align as oracle_align, apply_transform as oracle_apply


@pytest.mark.parametrize("seed", range(5))
def test_align_is_the_oracle(seed):
    rng = np.random.default_rng(seed)
    p, q = rng.normal(size=(2, 7, 11, 3)) * 50
    w = rng.random(11)
    w /= w.sum()
    for got, want in zip(floor.align(p, q, w), oracle_align(p, q, w)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_compose_invert_apply_agree(seed):
    rng = np.random.default_rng(seed)
    t1, t2 = (tuple(rng.normal(size=(3, 4)) * [[3], [40], [40]]) for _ in range(2))
    q = rng.normal(size=(4, 6, 3)) * 30
    np.testing.assert_allclose(floor.apply_points(t1, q), oracle_apply(q, *t1), atol=1e-9)
    both = floor.apply_points(floor.compose(t1, t2), q)
    np.testing.assert_allclose(both, floor.apply_points(t1, floor.apply_points(t2, q)), atol=1e-9)
    back = floor.apply_points(floor.invert(t1), floor.apply_points(t1, q))
    np.testing.assert_allclose(back, q, atol=1e-9)
    xz = floor.apply_xz(t1, q[..., [0, 2]])
    np.testing.assert_allclose(xz, floor.apply_points(t1, q)[..., [0, 2]], atol=1e-9)
    ident = floor.apply_points(floor.identity(4), q)
    np.testing.assert_array_equal(ident, q)


def test_align_frames_recovers_a_known_transform():
    rng = np.random.default_rng(9)
    moving = rng.normal(size=(12, 3)) * 20
    t = (0.7, 15.0, -4.0)
    target = floor.apply_points(tuple(np.array(v) for v in t), moving)
    np.testing.assert_allclose(floor.align_frames(target, moving), t, atol=1e-9)
