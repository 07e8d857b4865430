import numpy as np
import pytest

from massol.core import grid


def test_shift2d_moves_mass():
    a = np.arange(12.0).reshape(3, 4)
    s = grid.shift2d(a, 1, -1)
    assert s[1, 0] == a[0, 1] and s[0].sum() == 0 and s[:, -1].sum() == 0
    out = np.zeros_like(a)
    grid.add_shifted(out, a, 1, -1)
    np.testing.assert_array_equal(out, s)


def test_worlds():
    rng = np.random.default_rng(0)
    w = grid.uniform_world(30, 30, 5, rng)
    assert w.shape == (30, 30) and set(np.unique(w)) == set(range(5))
    c = grid.correlated_world(30, 30, 5, 2.0, rng)
    same_u = np.mean(w[:, 1:] == w[:, :-1])
    same_c = np.mean(c[:, 1:] == c[:, :-1])
    assert same_u < 0.3 < 0.6 < same_c  # neighbours agree far more often in a correlated world
    assert (grid.homogeneous_world(3, 3) == 0).all()


def test_inner_region_and_errors():
    assert grid.inner_region(30, 30, (10, 10)) == (10, 20, 10, 20)
    with pytest.raises(ValueError, match="does not fit"):
        grid.inner_region(5, 5, (6, 2))
    with pytest.raises(ValueError, match="sets"):
        grid.uniform_world(2, 2, 5, np.random.default_rng())
    with pytest.raises(ValueError, match="labels"):
        grid.validate_world(np.array([[0, 3]]), 3)


def test_heading_error_is_circular():
    assert grid.heading_error(0, 7) == 1 and grid.heading_error(2, 6) == 4 and grid.heading_error(5, 5) == 0
