"""Discrete Bayes filter on batched beliefs (eqs. 3.6, 3.7, 3.14).

A belief is a float64 array ``(..., H, W, D)`` summing to one over the last
three axes; leading axes batch Monte Carlo runs and agents.  Sensors hand the
filter log-likelihoods of the same shape (or ``(..., H, W, 1)``, broadcast
over headings).

The filter works in the log domain, and underflow is handled in exactly one
place, :func:`update`: the posterior is ``exp(log b + log L - m)`` normalised,
with ``m`` the maximum of ``log b + log L`` over states.  A batch element
whose linear-scale product is comfortably representable (the common case)
takes the same arithmetic without the logarithm of the prior; one whose
product would underflow is redone in the log domain.  A sharply peaked
likelihood over thousands of steps therefore never turns the belief into all
zeros or NaN, and evidence that is merely very small (``log L = -746``) is
never mistaken for a contradiction.

Conflict policy.  Evidence contradicts the belief only when it is exactly
zero (``log L = -inf``) on the whole support of the prior.  ``on_conflict``
decides:

* ``"reset"`` (default): restart from the evidence alone, i.e. the posterior
  of a uniform prior, ``posterior ∝ likelihood`` (a kidnapped-robot restart);
* ``"keep"``: ignore the contradicting evidence, posterior = prior;
* ``"raise"``: raise :class:`BeliefConflictError`.

If the evidence is zero everywhere (it rules out every state) there is
nothing to restart from and the prior is kept whatever the policy (unless
``"raise"``).  The returned ``conflict`` mask says which batch elements hit
the policy.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.core import _kernels, motion
from massol.errors import MassolError

CONFLICT_POLICIES = ("reset", "keep", "raise")
STATE_AXES = (-3, -2, -1)
# Relative slack under which two probabilities count as a MAP tie.
MAP_TIE_RTOL = 1e-9


class BeliefConflictError(MassolError):
    """The evidence contradicts the belief everywhere."""


class UpdateResult(NamedTuple):
    """Posterior, ``log P(z)`` under the prior (natural log, ``-inf`` where the
    evidence contradicts the prior), the batch mask of conflicts, and the
    likelihood on the linear scale the update used (maximum one per batch
    element, broadcastable to the posterior)."""

    posterior: np.ndarray
    log_evidence: np.ndarray
    conflict: np.ndarray
    likelihood: np.ndarray | None = None


def uniform_belief(shape: tuple[int, ...]) -> np.ndarray:
    """Uniform belief of ``shape = (..., H, W, D)``."""
    n = int(np.prod(shape[-3:]))
    return np.full(shape, 1.0 / n)


def check_belief(belief: np.ndarray, name: str = "belief", atol: float = 1e-6) -> np.ndarray:
    """Raise ValueError unless ``belief`` is a finite, non-negative
    ``(..., H, W, D)`` array summing to one over its state axes."""
    b = np.asarray(belief, dtype=float)
    if b.ndim < 3:
        raise ValueError(f"{name} must have shape (..., H, W, D), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if (b < 0).any():
        raise ValueError(f"{name} has negative entries (min {b.min():.3g})")
    total = b.sum(axis=STATE_AXES)
    if not np.allclose(total, 1.0, atol=atol):
        worst = float(np.max(np.abs(total - 1.0)))
        raise ValueError(f"{name} does not sum to 1 over (H, W, D) (off by up to {worst:.3g})")
    return b


def update(belief: np.ndarray, log_likelihood: np.ndarray, on_conflict: str = "reset") -> UpdateResult:
    """Measurement update (eq. 3.6): ``posterior ∝ P(z | x) b(x)``.

    Parameters
    ----------
    belief : (..., H, W, D) float array, a distribution over states.
    log_likelihood : array broadcastable to ``belief``
        ``log P(z | x)`` (natural log, up to an additive constant per batch
        element; ``-inf`` allowed for impossible states, NaN and ``+inf``
        rejected).
    on_conflict : {"reset", "keep", "raise"}
        See the module docstring.

    Returns
    -------
    UpdateResult(posterior, log_evidence, conflict); nothing is mutated.
    ``log_evidence`` is ``log sum_x b(x) L(x)`` for the ``L`` given (``-inf``
    on a conflict).
    """
    if on_conflict not in CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
    belief = np.asarray(belief, dtype=float)
    log_likelihood = np.asarray(log_likelihood, dtype=float)
    if log_likelihood.ndim < 3:
        log_likelihood = log_likelihood.reshape((1,) * (3 - log_likelihood.ndim) + log_likelihood.shape)
    likelihood, shift = _shifted_likelihood(log_likelihood)
    b, lik, lead, _ = _batched(belief, likelihood)
    posterior = np.empty(b.shape)
    total = np.empty(len(b))
    _kernels.bayes_linear(b, lik, _LINEAR_FLOOR, posterior, total)  # the product, its total, divided
    shift = np.broadcast_to(shift.reshape(likelihood.shape[:-3] + (1, 1, 1)), lead + (1, 1, 1)).reshape(-1)
    return _bayes(belief, posterior, total, shift, likelihood, lambda: log_likelihood, on_conflict, lead)


def _shifted_likelihood(log_likelihood: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``exp(log L - shift)`` (``log_likelihood``'s shape, at least 3-D) and the
    shift ``(B,)``, each batch element's maximum (0 where all is ``-inf``)."""
    if log_likelihood.ndim < 3:
        log_likelihood = log_likelihood.reshape((1,) * (3 - log_likelihood.ndim) + log_likelihood.shape)
    lead = log_likelihood.shape[:-3]
    state = log_likelihood.shape[-3:]
    shift = np.empty(int(np.prod(lead)))
    likelihood = np.empty(lead + state)
    # one pass per batch element: the maximum of log L, and log L minus it (a contiguous
    # element as one flat run, a view of a larger array read where it lies)
    B, n = len(shift), int(np.prod(state))
    if log_likelihood.flags.c_contiguous:
        bad = _kernels.log_shift_flat(log_likelihood.reshape(B, n), likelihood.reshape(B, n), shift)
    elif (rows := _element_rows(log_likelihood, B, n)) is not None:
        bad = _kernels.log_shift_strided(rows, likelihood.reshape(B, n), shift)
    else:
        bad = _kernels.log_shift(log_likelihood.reshape((-1,) + state), likelihood.reshape((-1,) + state), shift)
    if bad:
        raise ValueError("log-likelihood contains NaN or +inf")
    np.exp(likelihood, out=likelihood)  # max one per batch element
    return likelihood, shift


def _element_rows(a: np.ndarray, B: int, n: int) -> np.ndarray | None:
    """``a`` (not C-contiguous) as a ``(B, n)`` view when every batch element is one
    contiguous run and the batch axes fold into one stride (a slice of a larger array such as one
    step of a ``(runs, steps, H, W)`` table), else None.  Decided from the strides: nothing is
    copied to find out."""
    if B == 0 or n == 0:
        return None
    expect = a.itemsize  # the state axes in C order within an element (axes of one entry: any stride)
    for size, stride in zip(a.shape[:-4:-1], a.strides[:-4:-1]):
        if size != 1 and stride != expect:
            return None
        expect *= size
    lead = [(size, stride) for size, stride in zip(a.shape[:-3], a.strides[:-3]) if size != 1]
    if any(stride != inner_stride * inner_size for (_, stride), (inner_size, inner_stride) in zip(lead, lead[1:])):
        return None
    return a.reshape(B, n)  # a view: the strides say the axes fold


def predict_update(belief: np.ndarray, model: motion.MotionModel, odometry: np.ndarray | None,
                   log_likelihood: np.ndarray, on_conflict: str = "reset", exact: bool = False) -> UpdateResult:
    """The prediction (eq. 3.7) and then the measurement update (eq. 3.6):
    ``update(motion.predict(belief, model, odometry, exact), log_likelihood,
    on_conflict)``, bitwise, with each batch element's prediction multiplied
    by its likelihood while it is in cache
    (:func:`massol.core._kernels.predict_bayes`); the predicted belief is not
    kept.  Where the prediction is not one gather (see
    :func:`massol.core.motion.gather_prediction`), the batch axes of the
    likelihood are not the belief's, or some batch element needs the log
    domain or the conflict policy, it is the two calls (the same results,
    the same guards).
    """
    if on_conflict not in CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
    gather = motion.gather_prediction(belief, model, odometry, exact)
    log_likelihood = np.asarray(log_likelihood, dtype=float)
    if _fits(gather, log_likelihood, model):
        likelihood, shift = _shifted_likelihood(log_likelihood)
        fused = _predict_bayes(gather, likelihood, model)
        if fused is not None:
            posterior, total, lead = fused
            return UpdateResult(posterior, (np.log(total) + shift).reshape(lead), np.zeros(lead, dtype=bool),
                                likelihood)
    return update(motion.predict(belief, model, odometry, exact), log_likelihood, on_conflict)


def predict_update_linear(belief: np.ndarray, model: motion.MotionModel, odometry: np.ndarray | None,
                          likelihood: np.ndarray, on_conflict: str = "reset", exact: bool = False) -> UpdateResult:
    """:func:`predict_update` for a likelihood already on a linear scale (as
    :func:`update_linear` takes it): ``update_linear(motion.predict(belief,
    model, odometry, exact), likelihood, on_conflict)``, bitwise, one
    compiled pass per batch element where :func:`predict_update` fuses."""
    if on_conflict not in CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
    gather = motion.gather_prediction(belief, model, odometry, exact)
    likelihood = np.asarray(likelihood, dtype=float)
    fused = None
    if _fits(gather, likelihood, model) and likelihood.flags.c_contiguous:
        fused = _predict_bayes(gather, likelihood, model)
    elif gather is None and likelihood.flags.c_contiguous:
        box = motion.box_prediction(belief, model, odometry, exact)
        if box is not None and likelihood.shape == box[2] + model.shape:
            fused = _predict_box_bayes(box, likelihood)
    if fused is not None:
        posterior, total, lead = fused
        return UpdateResult(posterior, np.log(total).reshape(lead), np.zeros(lead, dtype=bool), likelihood)
    return update_linear(motion.predict(belief, model, odometry, exact), likelihood, on_conflict)


def _fits(gather, likelihood: np.ndarray, model: motion.MotionModel) -> bool:
    """Whether the fused kernel takes ``likelihood``: a gather prediction, the belief's batch
    axes, and the state axes ``(H, W, D)`` or ``(H, W, 1)``."""
    return gather is not None and likelihood.ndim >= 3 and likelihood.shape[:-3] == gather[-1] \
        and likelihood.shape[-3:-1] == model.shape[:2] and likelihood.shape[-1] in (1, model.headings)


def _predict_bayes(gather, likelihood: np.ndarray, model: motion.MotionModel):
    """The fused prediction and product (:func:`massol.core._kernels.predict_bayes`) of a
    contiguous linear-scale ``likelihood`` (maximum at most one): ``(posterior (lead + (H, W, D)),
    total (B,), lead)``, or None where some batch element needs :func:`_bayes`'s guards."""
    src, weights, mode, (legal, count, dr, dc, source), lead = gather
    B, (H, W, D) = len(src), model.shape
    posterior, total = np.empty((B, H * W, D)), np.empty(B)
    _kernels.predict_bayes(src, weights, legal, count, dr, dc, source, mode,
                           likelihood.reshape(B, H * W, likelihood.shape[-1]), _LINEAR_FLOOR, posterior, total)
    if (total >= _LINEAR_FLOOR).all() and (total < np.inf).all():  # the usual case: no guard is needed
        return posterior.reshape(lead + (H, W, D)), total, lead
    return None


def _predict_box_bayes(box, likelihood: np.ndarray):
    """:func:`_predict_bayes` for the free random walk's box prediction
    (:func:`massol.core._kernels.predict_box_bayes`): a likelihood over the
    states ``lead + (H, W, 1)``, contiguous."""
    src, legal_count, lead = box
    B, H, W = src.shape
    posterior, total = np.empty((B, H * W)), np.empty(B)
    _kernels.predict_box_bayes(src, legal_count, likelihood.reshape(B, H * W), _LINEAR_FLOOR, posterior, total)
    if (total >= _LINEAR_FLOOR).all() and (total < np.inf).all():
        return posterior.reshape(lead + (H, W, 1)), total, lead
    return None


def update_linear(belief: np.ndarray, likelihood: np.ndarray, on_conflict: str = "reset") -> UpdateResult:
    """:func:`update` for a likelihood already on a linear scale.

    ``likelihood`` (broadcastable to ``belief``) is ``c P(z | x)`` for some
    ``c > 0`` per batch element: finite, non-negative, with its maximum at
    most one (ring weights divided by their peak, eq. 3.14), so that taking
    its logarithm only to exponentiate it again would be wasted work.  The
    same underflow guard applies: a batch element whose product is too small
    is redone in the log domain.  ``log_evidence`` is ``log(c P(z))``.
    """
    if on_conflict not in CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
    belief = np.asarray(belief, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)

    def log_likelihood():
        if (likelihood < 0).any():
            raise ValueError("likelihood has negative entries")
        with np.errstate(divide="ignore"):
            return np.log(likelihood)

    b, lik, lead, _ = _batched(belief, likelihood)
    posterior = np.empty(b.shape)
    total = np.empty(len(b))
    _kernels.bayes_linear(b, lik, _LINEAR_FLOOR, posterior, total)
    return _bayes(belief, posterior, total, np.zeros(len(b)), likelihood, log_likelihood, on_conflict, lead)


def _batched(belief: np.ndarray, likelihood: np.ndarray):
    """``belief`` as ``(B, H * W, D)`` and ``likelihood`` as ``(B, H * W, Dl)``
    (``Dl`` 1 for a likelihood over tiles, else ``D``), contiguous, over the
    broadcast batch axes ``lead``; also ``lead`` and the likelihood's shape
    (its own batch axes broadcast to ``lead``)."""
    if belief.ndim < 3:
        raise ValueError(f"belief must have shape (..., H, W, D), got {belief.shape}")
    H, W, D = belief.shape[-3:]
    lead = np.broadcast_shapes(belief.shape[:-3], likelihood.shape[:-3])
    if likelihood.ndim >= 3 and likelihood.shape[-3:-1] == (H, W) and likelihood.shape[-1] in (1, D):
        state = likelihood.shape[-3:]
    else:
        state = (H, W, D)  # any other broadcastable shape: spelled out
    ll_shape = lead + state
    B = int(np.prod(lead))
    b = _contiguous(belief, lead + (H, W, D)).reshape(B, H * W, D)
    lik = _contiguous(likelihood, ll_shape).reshape(B, H * W, state[-1])
    return b, lik, lead, ll_shape


def _contiguous(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape``, C-contiguous: ``a`` itself when it already is (no
    broadcast view built), else a copy."""
    if a.shape == shape and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(np.broadcast_to(a, shape))


def _bayes(belief: np.ndarray, posterior: np.ndarray, total: np.ndarray, shift: np.ndarray, likelihood: np.ndarray,
           log_likelihood, on_conflict: str, lead: tuple[int, ...]) -> UpdateResult:
    """The one Bayes step (eq. 3.6) behind :func:`update` and :func:`update_linear`.

    ``posterior`` ``(B, H * W, D)`` is the kernel's product ``b(x) L(x)``,
    already divided by its ``total`` ``(B,)`` where that is at least
    ``_LINEAR_FLOOR``; ``L`` is ``likelihood = exp(log L - shift)``, at most one
    per batch element (``shift`` ``(B,)`` finite); ``log_likelihood()``
    returns ``log L`` broadcastable to the belief (computed only when some
    batch element needs the log domain); ``lead`` the batch axes.
    """
    shape = lead + belief.shape[-3:]
    if not np.isfinite(total).all():
        raise ValueError("belief or likelihood contains NaN or infinite values")
    with np.errstate(divide="ignore"):
        log_evidence = np.log(total) + shift
    small = total < _LINEAR_FLOOR
    posterior = posterior.reshape(shape)
    if not small.any():
        return UpdateResult(posterior, log_evidence.reshape(lead), np.zeros(lead, dtype=bool), likelihood)
    # The product underflows for some batch elements: redo those in the log
    # domain, shifting by the maximum of log prior + log likelihood (eq. 3.6).
    small = small.reshape(lead)
    log_lik = np.broadcast_to(log_likelihood(), shape)
    with np.errstate(divide="ignore"):
        log_joint = np.log(np.broadcast_to(belief, shape)[small]) + log_lik[small]
    m = np.max(log_joint, axis=STATE_AXES, keepdims=True)
    conflict_small = ~np.isfinite(m)  # -inf: zero evidence on the whole support of the prior
    m = np.where(conflict_small, 0.0, m)
    joint = np.exp(log_joint - m)
    joint_total = joint.sum(axis=STATE_AXES, keepdims=True)
    posterior[small] = joint / np.where(conflict_small, 1.0, joint_total)
    log_ev = log_evidence.reshape(lead)
    with np.errstate(divide="ignore"):
        log_ev[small] = np.where(conflict_small, -np.inf, m + np.log(joint_total))[..., 0, 0, 0]
    conflict = np.zeros(lead, dtype=bool)
    conflict[small] = conflict_small[..., 0, 0, 0]
    if not conflict.any():
        return UpdateResult(posterior, log_ev, conflict, likelihood)
    if on_conflict == "raise":
        raise BeliefConflictError(f"evidence contradicts the belief in {int(conflict.sum())} batch element(s)")
    lik = np.broadcast_to(likelihood, shape)[conflict]
    lik_total = lik.sum(axis=STATE_AXES, keepdims=True)
    keep = (on_conflict == "keep") | (lik_total <= 0.0)
    posterior[conflict] = np.where(keep, np.broadcast_to(belief, shape)[conflict],
                                   lik / np.where(lik_total > 0, lik_total, 1.0))
    return UpdateResult(posterior, log_ev, conflict, likelihood)


# Below this total the linear-scale product may have lost precision to
# underflow; such batch elements are redone in the log domain.  Above it, only
# states whose product went subnormal (< 2.2e-308) lose digits, and those hold
# less than 2.2e-298 of the posterior.
_LINEAR_FLOOR = 1e-10


def map_state(belief: np.ndarray, u: np.ndarray | None = None, rtol: float = MAP_TIE_RTOL) -> np.ndarray:
    """Flat index ``(row * W + col) * D + heading`` of the MAP state.  Shape ``(...)``.

    States within a relative ``rtol`` of the maximum are ties (so two
    computations of the same belief that differ by round-off decode the
    same).  Ties are broken by the uniforms ``u`` ``(...)`` in [0, 1)
    (uniformly among the tied states), or go to the lowest index when ``u``
    is None.
    """
    return map_state_and_margin(belief, u, rtol)[0]


def map_state_and_margin(belief: np.ndarray, u: np.ndarray | None = None,
                         rtol: float = MAP_TIE_RTOL) -> tuple[np.ndarray, np.ndarray]:
    """:func:`map_state` and :func:`map_margin` of the same belief, sharing
    the best state and the second best value: a belief has a tie exactly
    where the second best lies within ``rtol`` of the best, so the tied
    states are ranked only there."""
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    lead = flat.shape[:-1]
    if flat.shape[-1] < 2:
        return np.zeros(lead, dtype=np.int64), np.ones(lead)
    top, first_near, second = _top_two(flat, rtol)
    peak = np.take_along_axis(flat, top[..., None], axis=-1)
    margin = peak[..., 0] - second
    if u is None:
        return first_near, margin
    tied = second >= peak[..., 0] * (1.0 - rtol)
    if not tied.any():  # the usual case: one state at the peak, nothing to break
        return top, margin
    # the ranks of the tied states, only where there is a tie
    ties = flat[tied] >= peak[tied] * (1.0 - rtol)
    n_ties = ties.sum(axis=-1)
    rank = np.cumsum(ties, axis=-1)
    pick = np.minimum((np.broadcast_to(np.asarray(u), tied.shape)[tied] * n_ties).astype(np.int64), n_ties - 1)
    out = top.copy()
    out[tied] = np.argmax(rank > pick[..., None], axis=-1)
    return out, margin


def _top_two(flat: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of ``flat`` ``(..., S)``, S >= 2: the index of the best value
    (``np.argmax``), the lowest index within ``rtol`` of it, and the best
    value at any other index (:func:`massol.core._kernels.top_two`)."""
    lead = flat.shape[:-1]
    rows = np.ascontiguousarray(flat, dtype=float).reshape(-1, flat.shape[-1])
    top = np.empty(len(rows), dtype=np.int64)
    first_near = np.empty(len(rows), dtype=np.int64)
    second = np.empty(len(rows))
    _kernels.top_two(rows, rtol, top, first_near, second)
    return top.reshape(lead), first_near.reshape(lead), second.reshape(lead)


def tile_marginal(belief: np.ndarray) -> np.ndarray:
    """The belief over tiles, ``belief.sum(axis=-1)`` of a ``(..., H, W, D)``
    belief, as a new ``(..., H, W)`` array (bitwise numpy's sum; one compiled
    pass, :func:`massol.core._kernels.heading_sum`, for up to 8 headings)."""
    belief = np.asarray(belief, dtype=float)
    if belief.ndim < 1 or not 1 <= belief.shape[-1] <= 8:
        return belief.sum(axis=-1)
    D = belief.shape[-1]
    out = np.empty(belief.shape[:-1])
    _kernels.heading_sum(np.ascontiguousarray(belief).reshape(-1, D), out.reshape(-1))
    return out


def credible_tiles(belief: np.ndarray, mass: float = 0.9) -> np.ndarray:
    """The smallest set of tiles holding at least ``mass`` of the belief.

    ``belief`` is ``(..., H, W, D)``; returns an ``(..., H, W)`` bool mask
    (tiles taken in order of decreasing marginal probability).
    """
    if not 0 < mass <= 1:
        raise ValueError(f"credible mass must lie in (0, 1], got {mass}")
    tile = belief.sum(axis=-1)
    flat = tile.reshape(tile.shape[:-2] + (-1,))
    order = np.argsort(-flat, axis=-1, kind="stable")
    ranked = np.take_along_axis(flat, order, axis=-1)
    before = np.cumsum(ranked, axis=-1) - ranked  # mass of the better tiles
    keep_ranked = before < mass * (1.0 - 1e-12)
    keep = np.zeros_like(keep_ranked)
    np.put_along_axis(keep, order, keep_ranked, axis=-1)
    return keep.reshape(tile.shape)


def map_margin(belief: np.ndarray) -> np.ndarray:
    """MAP confidence ``P(MAP) - P(second best)`` (figure 5-11).  Shape ``(...)``."""
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    if flat.shape[-1] < 2:
        return np.ones(flat.shape[:-1])
    # the best, then the best of the others: the same two entries a partition finds, in one pass
    top, _, second = _top_two(flat, MAP_TIE_RTOL)
    return np.take_along_axis(flat, top[..., None], axis=-1)[..., 0] - second
