"""Discrete Bayes filter on batched beliefs (eqs. 3.6, 3.7, 3.14).

A belief is a float64 array ``(..., H, W, D)`` summing to one over the last
three axes; leading axes batch Monte Carlo runs and agents.  Sensors hand the
filter log-likelihoods of the same shape (or ``(..., H, W, 1)``, broadcast
over headings).

Underflow is handled in exactly one place, :func:`update`: the
log-likelihood is shifted by its maximum over states before exponentiating,
so a sharply peaked likelihood over thousands of steps never turns the belief
into all zeros or NaN.  :func:`update_scaled` is the same update for
likelihoods a sensor already produced on a linear scale with maximum one
(products of a few bounded factors), which saves the exponential.

Conflict policy.  If the evidence gives zero probability to every state the
belief gives mass to (a contradiction, e.g. a hard ranging constraint that
the noise broke), the product is all zero.  ``on_conflict`` decides:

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

from massol.errors import MassolError

from typing import NamedTuple

import numpy as np

CONFLICT_POLICIES = ("reset", "keep", "raise")
STATE_AXES = (-3, -2, -1)


class BeliefConflictError(MassolError):
    """The evidence contradicts the belief everywhere."""


class UpdateResult(NamedTuple):
    """Posterior, ``log P(z)`` under the prior (natural log, ``-inf`` where the
    evidence contradicts the prior), and the batch mask of conflicts."""

    posterior: np.ndarray
    log_evidence: np.ndarray
    conflict: np.ndarray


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
        ``log P(z | x)`` (natural log; ``-inf`` allowed for impossible
        states, NaN and ``+inf`` rejected).
    on_conflict : {"reset", "keep", "raise"}
        See the module docstring.

    Returns
    -------
    UpdateResult(posterior, log_evidence, conflict); nothing is mutated.
    """
    log_likelihood = np.asarray(log_likelihood, dtype=float)
    # The one underflow guard: shift by the max over states, exponentiate.
    shift = np.max(log_likelihood, axis=STATE_AXES, keepdims=True)
    if np.isnan(shift).any() or np.isposinf(shift).any():  # max propagates NaN and +inf
        raise ValueError("log-likelihood contains NaN or +inf")
    finite_shift = np.where(np.isfinite(shift), shift, 0.0)
    res = update_scaled(belief, np.exp(log_likelihood - finite_shift), on_conflict)
    return res._replace(log_evidence=res.log_evidence + finite_shift[..., 0, 0, 0])


def update_scaled(belief: np.ndarray, likelihood: np.ndarray, on_conflict: str = "reset") -> UpdateResult:
    """Measurement update with a likelihood given on a linear scale.

    ``likelihood`` is ``c * P(z | x)`` for an unknown constant ``c > 0`` per
    batch element, finite and non-negative, with its maximum over states
    near one (as :func:`update` and the sensors produce it) so the product
    with the belief cannot underflow.  ``log_evidence`` is then
    ``log(c P(z))``.
    """
    if on_conflict not in CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
    product = belief * likelihood
    total = product.sum(axis=STATE_AXES, keepdims=True)
    if not np.isfinite(total).all():
        raise ValueError("belief or likelihood contains NaN or infinite values")
    conflict = total <= 0.0
    with np.errstate(divide="ignore"):
        log_evidence = np.log(total)[..., 0, 0, 0]
    if not conflict.any():
        product /= total
        return UpdateResult(product, log_evidence, conflict[..., 0, 0, 0])
    if (np.asarray(likelihood) < 0).any():
        raise ValueError("likelihood has negative entries")
    if on_conflict == "raise":
        raise BeliefConflictError(f"evidence contradicts the belief in {int(conflict.sum())} batch element(s)")
    lik = np.broadcast_to(likelihood, product.shape)
    lik_total = lik.sum(axis=STATE_AXES, keepdims=True)
    keep = conflict & ((on_conflict == "keep") | (lik_total <= 0.0))
    reset = conflict & ~keep
    safe_total = np.where(conflict, 1.0, total)
    safe_lik_total = np.where(lik_total > 0, lik_total, 1.0)
    posterior = np.where(
        reset, lik / safe_lik_total, np.where(keep, np.broadcast_to(belief, product.shape), product / safe_total)
    )
    return UpdateResult(posterior, log_evidence, conflict[..., 0, 0, 0])


def normalized_likelihood(log_likelihood: np.ndarray) -> np.ndarray:
    """``P(x | z)`` under a uniform prior: the likelihood normalised over
    states (the raw-measurement distribution of section 5.7)."""
    shape = log_likelihood.shape
    return update(np.full(shape, 1.0), log_likelihood, on_conflict="keep").posterior


def map_state(belief: np.ndarray) -> np.ndarray:
    """Flat index ``(row * W + col) * D + heading`` of the MAP state; ties go
    to the lowest index.  Shape ``(...)``."""
    return np.argmax(belief.reshape(belief.shape[:-3] + (-1,)), axis=-1)


def map_margin(belief: np.ndarray) -> np.ndarray:
    """MAP confidence ``P(MAP) - P(second best)`` (figure 5-11).  Shape ``(...)``."""
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    if flat.shape[-1] < 2:
        return np.ones(flat.shape[:-1])
    top2 = -np.partition(-flat, 1, axis=-1)[..., :2]
    return top2[..., 0] - top2[..., 1]
