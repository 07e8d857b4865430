"""The filter against exact enumeration of every trajectory on tiny grids."""

import itertools

import numpy as np
import pytest

from massol.core.filter import uniform_belief, update
from massol.core.motion import MotionModel, dense_transition, odometry_likelihood, predict


@pytest.mark.parametrize("kind,rows,cols,steps", [("free", 2, 2, 3), ("nonholonomic", 1, 2, 3), ("free", 1, 3, 4)])
def test_filter_equals_trajectory_enumeration(kind, rows, cols, steps):
    rng = np.random.default_rng(7)
    model = MotionModel(rows, cols, kind)
    S = rows * cols * model.headings
    liks = rng.random((steps, S)) + 0.05
    odos = [odometry_likelihood(np.array(rng.integers(model.n_moves)), model.n_moves, 0.8) if kind == "nonholonomic" else None
            for _ in range(steps)]
    Ts = [dense_transition(model, o) for o in odos]
    # exact: sum over all state sequences x0..xT of prior * prod T * prod lik
    final = np.zeros(S)
    for path in itertools.product(range(S), repeat=steps + 1):
        w = 1.0 / S
        for t in range(steps):
            w *= Ts[t][path[t + 1], path[t]] * liks[t, path[t + 1]]
        final[path[-1]] += w
    final /= final.sum()
    b = uniform_belief(model.shape)
    for t in range(steps):
        b = predict(b, model, odos[t])
        b = update(b, np.log(liks[t]).reshape(model.shape)).posterior
    np.testing.assert_allclose(b.ravel(), final, rtol=1e-10)
