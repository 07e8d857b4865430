"""Motion models against a loop-built dense transition and against filterpy."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol.core import motion
from massol.core.grid import region_mask
from massol.core.motion import MOVE_SETS, MotionModel, dense_transition, odometry_likelihood, predict


def _random_belief(rng, shape):
    b = rng.random(shape)
    return b / b.sum(axis=(-3, -2, -1), keepdims=True)


@pytest.mark.parametrize("kind,moves", [("free", MOVE_SETS["unicycle6"]), ("nonholonomic", MOVE_SETS["unicycle6"]),
                                        ("nonholonomic", MOVE_SETS["dissertation8"])])
def test_predict_equals_dense_transition(kind, moves):
    rng = np.random.default_rng(1)
    model = MotionModel(4, 5, kind, moves)
    b = _random_belief(rng, (3,) + model.shape)
    T = dense_transition(model)
    ref = (T @ b.reshape(3, -1).T).T.reshape(b.shape)
    np.testing.assert_allclose(predict(b, model), ref, atol=1e-14)
    # left-stochastic: every column sums to one
    np.testing.assert_allclose(T.sum(axis=0), 1.0, atol=1e-12)


@pytest.mark.parametrize("accuracy", [0.7, 1.0])
@pytest.mark.parametrize("kind", ["nonholonomic", "free"])
def test_predict_with_odometry_equals_dense(accuracy, kind):
    rng = np.random.default_rng(2)
    model = MotionModel(3, 4, kind)
    b = _random_belief(rng, model.shape)
    for reported in range(model.n_moves):
        odo = odometry_likelihood(np.array(reported), model.n_moves, accuracy)
        T = dense_transition(model, odo)
        ref = (T @ b.ravel()).reshape(b.shape)
        np.testing.assert_allclose(predict(b, model, odo), ref, atol=1e-14)
        assert predict(b, model, odo).sum() == pytest.approx(1.0)


def test_exact_odometry_moves_mass_along_the_reported_move():
    model = MotionModel(5, 5, "nonholonomic")
    b = np.zeros(model.shape)
    b[2, 2, 0] = 1.0  # facing north in the middle
    advance_right = model.moves.index((1, 1))
    out = predict(b, model, odometry_likelihood(np.array(advance_right), model.n_moves, 1.0))
    assert out[1, 3, 1] == pytest.approx(1.0)  # turned to NE and advanced


def test_exact_odometry_illegal_at_state_falls_back_to_uniform_legal_moves():
    model = MotionModel(3, 3, "nonholonomic")
    b = np.zeros(model.shape)
    b[0, 1, 0] = 1.0  # on the north edge facing north: advancing north is illegal
    forward = model.moves.index((0, 1))
    out = predict(b, model, odometry_likelihood(np.array(forward), model.n_moves, 1.0))
    assert out.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(out, predict(b, model))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.sampled_from(["free", "nonholonomic"]), st.integers(0, 2**32 - 1))
def test_predict_conserves_mass_and_positivity(rows, cols, kind, seed):
    rng = np.random.default_rng(seed)
    model = MotionModel(rows, cols, kind)
    b = _random_belief(rng, (2,) + model.shape)
    out = predict(b, model)
    assert (out >= 0).all()
    np.testing.assert_allclose(out.sum(axis=(-3, -2, -1)), 1.0, atol=1e-12)


def test_free_predict_equals_filterpy_predict():
    """The free model's T(x'|x) = 1/n_legal(x) on the 3x3 neighbourhood is
    filterpy's convolution of b / n_legal with a ones kernel (mode='constant')."""
    fp = pytest.importorskip("filterpy.discrete_bayes")
    rng = np.random.default_rng(3)
    model = MotionModel(10, 10, "free")
    n_legal = model.legal_table.sum(axis=-1)[..., 0]
    b = _random_belief(rng, model.shape)[..., 0]
    ref = fp.predict(b / n_legal, 0, np.ones((3, 3)), mode="constant")
    np.testing.assert_allclose(predict(b[..., None], model)[..., 0], ref, atol=1e-15)


def test_sampled_moves_are_legal_and_uniform():
    rng = np.random.default_rng(4)
    legal = np.array([True, False, True, True, False, False])
    u = rng.random(60000)
    moves = motion.sample_moves(np.broadcast_to(legal, (60000, 6)), u)
    counts = np.bincount(moves, minlength=6)
    assert counts[~legal].sum() == 0
    np.testing.assert_allclose(counts[legal] / 60000, 1 / 3, atol=0.01)


def test_walk_stays_inside_the_inner_region():
    rng = np.random.default_rng(5)
    model = MotionModel(12, 12, "nonholonomic")
    region = region_mask(12, 12, (4, 4))
    legal = model.legal(region)
    r, c, h = np.full(500, 5), np.full(500, 5), rng.integers(0, 8, 500)
    for _ in range(200):
        m = motion.sample_moves(legal[r, c, h], rng.random(500))
        r, c, h = motion.apply_moves(model, r, c, h, m)
        assert region[r, c].all()


def test_odometry_reports_have_the_stated_accuracy():
    rng = np.random.default_rng(6)
    true = rng.integers(0, 6, 100000)
    rep = motion.report_odometry(true, 6, 0.8, rng.random(100000), rng.random(100000))
    assert np.mean(rep == true) == pytest.approx(0.8, abs=0.01)
    wrong = rep[rep != true] - true[rep != true]
    assert len(np.unique(wrong % 6)) == 5  # errors spread over all other moves


def test_bad_motion_arguments_are_refused():
    with pytest.raises(ValueError, match="motion model"):
        MotionModel(3, 3, "teleport")
    with pytest.raises(ValueError, match="advance"):
        MotionModel(3, 3, "nonholonomic", ((0, 2),))
    with pytest.raises(ValueError, match="accuracy"):
        odometry_likelihood(np.array(0), 6, 0.0)
    with pytest.raises(ValueError, match="state shape"):
        predict(np.ones((3, 3, 1)) / 9, MotionModel(3, 3, "nonholonomic"))


def test_exact_odometry_is_full_bayes_with_the_report_as_evidence():
    """Loop reference: b'(x') ∝ sum_x b(x) sum_m P(m | x) P(m_obs | m) [x' = x + m]."""
    model = MotionModel(4, 5, "nonholonomic")
    rng = np.random.default_rng(3)
    b = rng.random((4, 5, 8))
    b /= b.sum()
    odo = odometry_likelihood(np.array(2), model.n_moves, 0.7)
    legal = model.legal_table
    ref = np.zeros_like(b)
    for r in range(4):
        for c in range(5):
            for h in range(8):
                ms = [m for m in range(model.n_moves) if legal[r, c, h, m]]
                for m in ms:
                    dr, dc = model.move_offset(m, h)
                    ref[r + dr, c + dc, (h + model.move_turn(m)) % 8] += b[r, c, h] * odo[m] / len(ms)
    ref /= ref.sum()
    np.testing.assert_allclose(predict(b, model, odo, exact=True), ref, rtol=1e-12)
    # the reweighted transition differs: it drops P(m_obs | x)
    assert not np.allclose(predict(b, model, odo), ref)
