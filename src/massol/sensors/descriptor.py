"""The descriptor sensor: from an observed descriptor to P(x | z) over map tiles (eqs. 5.1, 5.2).

Distances between an observation's descriptor and every map tile's (exact,
vectorised):

* ``euclidean`` (the dissertation's), ``hellinger`` (for probability vectors:
  ``||sqrt(a) - sqrt(b)|| / sqrt(2)``), ``cosine`` (``1 - cos``).

Likelihoods:

* ``inverse`` (eqs. 5.1-5.2): ``d~ = d + delta``, ``P(x | z) = 1 / (d~_x sum_x' 1 / d~_x')``;
  with a temperature ``tau`` (default 1, the dissertation's) ``P(x | z) ∝ d~_x^(-1 / tau)``.
* ``exponential``: ``P(x | z) ∝ exp(-d_x / tau)``.

Both are ``log P(x | z) = score_x / tau + const``: the temperature is the one
knob that says how far one image is to be trusted.  :func:`fit_temperature`
fits it (and optionally an outlier floor) on data the user has: held-out
tiles of another image pair, or augmentations of the map itself, never the
images it is then scored on.  ``groups`` fits it to the product of all the
images of one ground tile (the filter multiplies them as if independent;
when their errors are shared, the fitted temperature grows to say so).

:class:`NeighbourIndex` is the optional approximate-nearest-neighbour route
for very large maps: descriptors projected by PCA to a few dimensions, a
k-d tree (scipy) proposes candidate tiles, exact distances are computed for
those only and every other tile gets the largest candidate distance.  It only
pays when a map has tens of thousands of tiles or more; on a 400-tile map the
exact route costs under a millisecond (``bench/run.py``), so exact is the default.

:func:`evaluate` reports recall@k, the median rank of the true tile and the
mean ``P(true) / uniform`` so a user can judge a map before flying.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from massol.core.metrics import calibration_bins, expected_calibration_error, is_confident, log_score_bits

DISTANCES = ("euclidean", "hellinger", "cosine")
LIKELIHOODS = ("inverse", "exponential")


def distances(query: np.ndarray, reference: np.ndarray, metric: str = "euclidean") -> np.ndarray:
    """``(Q, N)`` distances between ``(Q, E)`` queries and ``(N, E)`` map descriptors."""
    q = np.asarray(query, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if q.ndim != 2 or r.ndim != 2 or q.shape[1] != r.shape[1]:
        raise ValueError(f"descriptors must be (Q, E) and (N, E) with the same E, got {q.shape} and {r.shape}")
    if metric == "hellinger":
        if (q < 0).any() or (r < 0).any():
            raise ValueError("the Hellinger distance needs non-negative (probability) descriptors")
        q, r = np.sqrt(q), np.sqrt(r)
        metric, scale = "euclidean", 1.0 / np.sqrt(2.0)
    else:
        scale = 1.0
    if metric == "euclidean":
        sq = (q * q).sum(1)[:, None] + (r * r).sum(1)[None, :] - 2.0 * q @ r.T
        return scale * np.sqrt(np.maximum(sq, 0.0))
    if metric == "cosine":
        qn = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-300)
        rn = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-300)
        return np.clip(1.0 - qn @ rn.T, 0.0, 2.0)
    raise ValueError(f"distance must be one of {DISTANCES}, got {metric!r}")


def log_likelihood(d: np.ndarray, kind: str = "inverse", delta: float = 1e-6, tau: float | None = None) -> np.ndarray:
    """``log P(x | z)`` rows (each a normalised log-distribution) from ``(Q, N)`` distances.

    ``tau`` the temperature: required for ``exponential``; for ``inverse``
    None means 1 (eq. 5.2 as written).  Computed in the log domain, so a
    small temperature never underflows to a row of zeros.
    """
    return _normalised(score(d, kind, delta), kind, tau)


def score(d: np.ndarray, kind: str = "inverse", delta: float = 1e-6) -> np.ndarray:
    """The unnormalised log-likelihood at temperature 1: ``-log(d + delta)``
    (eq. 5.1) or ``-d`` (exponential), ``(Q, N)``."""
    d = np.asarray(d, dtype=np.float64)
    if not np.isfinite(d).all() or (d < 0).any():
        raise ValueError("distances must be finite and non-negative")
    if kind == "inverse":
        if not delta > 0:
            raise ValueError(f"delta must be > 0 (eq. 5.1 keeps d + delta positive), got {delta}")
        return -np.log(d + delta)  # eq. 5.1: P ∝ 1 / (d + delta)
    if kind == "exponential":
        return -d
    raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {kind!r}")


def _normalised(z: np.ndarray, kind: str, tau) -> np.ndarray:
    if tau is None and kind == "inverse":
        tau = 1.0
    if tau is None or not np.all(np.asarray(tau) > 0):
        raise ValueError(f"the {kind} likelihood needs a temperature tau > 0, got {tau}")
    z = z / tau
    return z - logsumexp(z, axis=-1, keepdims=True)  # eq. 5.2: normalise over tiles


def floored(log_p: np.ndarray, outlier: float) -> np.ndarray:
    """Log-likelihood rows with an outlier floor: relative to the row's best
    tile, ``(1 - outlier) L / L_max + outlier`` (an image unrelated to its tile
    with probability ``outlier``), shifted to maximum zero; unchanged at 0."""
    if not 0 <= outlier < 1:
        raise ValueError(f"the descriptor sensor's outlier weight must lie in [0, 1), got {outlier}")
    z = log_p - log_p.max(axis=-1, keepdims=True)
    if outlier > 0:
        z = np.logaddexp(np.log1p(-outlier) + z, np.log(outlier))
    return z


def likelihood(d: np.ndarray, kind: str = "inverse", delta: float = 1e-6, tau: float | None = None) -> np.ndarray:
    """``P(x | z)`` rows (each sums to one) from ``(Q, N)`` distances (eqs. 5.1-5.2)."""
    return np.exp(log_likelihood(d, kind, delta, tau))


def fit_temperature(d: np.ndarray, true_index: np.ndarray, kind: str = "exponential",
                    groups: np.ndarray | None = None, outlier: float = 0.0, delta: float = 1e-6,
                    per_tile: int = 1) -> float:
    """Temperature maximising the mean log ``P(true | z)`` on calibration
    pairs: ``(Q, N)`` distances, ``(Q,)`` true hypotheses, ``kind`` the
    likelihood.

    ``groups`` ``(Q,)`` (optional): the images of one group (one ground tile,
    every variant and heading) are scored together, as the product of their
    floored likelihoods, the way the filter combines them; the fit then
    maximises the mean log ``P(true | every image of the group)``, which
    penalises a temperature that is right for one image but too sharp for a
    tile's images whose errors are shared.  ``outlier`` the floor applied to
    each image (:func:`floored`) before the product.  ``per_tile``: the
    hypotheses are (tile, heading) pairs, tile-major, ``per_tile`` per tile
    (heading-aware matching); a group is then scored on the tile, each
    image's likelihood summed over the map's headings first.
    """
    d = np.asarray(d, dtype=np.float64)
    t = np.asarray(true_index)
    if len(t) != len(d) or len(t) == 0:
        raise ValueError(f"need one true index per calibration query, got {len(t)} for {len(d)} queries")
    z0 = score(d, kind, delta)
    spread = float(np.median(np.abs(z0 - np.median(z0, axis=-1, keepdims=True)))) or 1.0

    def loss(log_tau):
        log_p = floored(log_likelihood(d, kind, delta, tau=float(np.exp(log_tau))), outlier)
        if groups is None:
            log_p = log_p - logsumexp(log_p, axis=-1, keepdims=True)
            return -np.mean(log_p[np.arange(len(t)), t])
        log_post, truth = group_posterior(log_p, t, groups, per_tile)
        return -np.mean(log_post[np.arange(len(truth)), truth])

    from scipy.optimize import minimize_scalar  # here: scipy.optimize costs 0.2 s to import, and only a fit needs it

    res = minimize_scalar(loss, bounds=(np.log(spread) - 12, np.log(spread) + 8), method="bounded")
    return float(np.exp(res.x))


def group_posterior(log_lik: np.ndarray, true_index: np.ndarray, groups: np.ndarray,
                    per_tile: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The log posterior over tiles of each group of images (one ground tile's
    images, multiplied as the filter does, from a uniform prior), and the
    group's true tile: ``((G, N / per_tile), (G,))`` from ``(Q, N)``
    log-likelihoods, ``(Q,)`` true hypotheses and ``(Q,)`` group labels."""
    g = np.unique(np.asarray(groups), return_inverse=True)[1].ravel()
    order = np.argsort(g, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(g[order]) != 0])
    first = order[starts]  # one row per group (the truth is the group's)
    if per_tile > 1:  # P(tile | z): sum over the map's headings
        log_lik = logsumexp(log_lik.reshape(len(log_lik), -1, per_tile), axis=-1)
    summed = np.add.reduceat(log_lik[order], starts, axis=0)  # product of the group's likelihoods
    return summed - logsumexp(summed, axis=-1, keepdims=True), np.asarray(true_index)[first] // per_tile


def calibration(log_post: np.ndarray, true_index: np.ndarray) -> dict[str, float]:
    """How far a posterior's confidence is earned (as in every simulate row,
    :mod:`massol.core.metrics`): ``log_score`` (mean ``-log2 P(true)``, bits),
    ``uniform_bits`` (a uniform belief's), ``calibration_error`` (ECE of the
    MAP probability, 10 bins), ``confident_wrong`` (MAP probability >= 0.9
    and wrong), ``map_correct``; ``(Q, N)`` log posteriors (normalised here),
    ``(Q,)`` truths."""
    lp = np.asarray(log_post, dtype=float)
    lp = lp - logsumexp(lp, axis=-1, keepdims=True)
    t = np.asarray(true_index)
    p_map = np.exp(lp.max(axis=-1))
    correct = lp[np.arange(len(t)), t] >= lp.max(axis=-1)  # ties count as correct
    count, conf, hits = calibration_bins(p_map, correct)
    return {"log_score": float(np.mean(log_score_bits(np.exp(lp[np.arange(len(t)), t])))),
            "uniform_bits": float(np.log2(lp.shape[-1])),
            "calibration_error": float(expected_calibration_error(count, conf, hits)),
            "confident_wrong": float(np.mean(is_confident(p_map) & ~correct)),
            "map_correct": float(np.mean(correct))}


def rank_of_truth(p: np.ndarray, true_index: np.ndarray) -> np.ndarray:
    """1-based rank of the true tile in each row of ``p`` (ties count against it)."""
    p = np.asarray(p)
    truth = p[np.arange(len(p)), np.asarray(true_index)]
    return (p >= truth[:, None]).sum(axis=1)


def evaluate(p: np.ndarray, true_index: np.ndarray) -> dict[str, float]:
    """Recall@1/5/10, median rank of the true tile, mean P(true)/uniform."""
    ranks = rank_of_truth(p, true_index)
    n = p.shape[1]
    return {
        "recall_at_1": float(np.mean(ranks <= 1)),
        "recall_at_5": float(np.mean(ranks <= 5)),
        "recall_at_10": float(np.mean(ranks <= 10)),
        "median_rank": float(np.median(ranks)),
        "p_true_over_uniform": float(np.mean(p[np.arange(len(p)), np.asarray(true_index)]) * n),
    }


class NeighbourIndex:
    """Approximate nearest neighbours over map descriptors (see the module docstring).

    Parameters
    ----------
    reference : (N, E) map descriptors.
    metric : one of DISTANCES (hellinger and cosine are turned into Euclidean
        geometry first: square roots, unit vectors).
    dims : PCA dimensions of the k-d tree (<= E).
    candidates : how many tiles the tree proposes per query.
    """

    def __init__(self, reference: np.ndarray, metric: str = "euclidean", dims: int = 16, candidates: int = 64):
        from scipy.spatial import cKDTree

        if metric not in DISTANCES:
            raise ValueError(f"distance must be one of {DISTANCES}, got {metric!r}")
        self.reference = np.asarray(reference, dtype=np.float64)
        self.metric = metric
        x = self._geometry(self.reference)
        self.mean = x.mean(axis=0)
        _, _, vt = np.linalg.svd(x - self.mean, full_matrices=False)
        self.basis = vt[: max(1, min(dims, vt.shape[0]))].T
        self.tree = cKDTree((x - self.mean) @ self.basis)
        self.candidates = max(1, min(candidates, len(self.reference)))

    def _geometry(self, a: np.ndarray) -> np.ndarray:
        if self.metric == "hellinger":
            return np.sqrt(np.maximum(a, 0.0))
        if self.metric == "cosine":
            return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
        return a

    def distances(self, query: np.ndarray) -> np.ndarray:
        """``(Q, N)`` distances: exact for the proposed candidates, the largest
        candidate distance elsewhere (an upper-bound stand-in)."""
        q = np.asarray(query, dtype=np.float64)
        _, idx = self.tree.query((self._geometry(q) - self.mean) @ self.basis, k=self.candidates)
        idx = np.asarray(idx).reshape(len(q), -1)
        out = np.empty((len(q), len(self.reference)))
        for i in range(len(q)):  # per query: a handful of candidates, exact distances
            d = distances(q[i:i + 1], self.reference[idx[i]], self.metric)[0]
            out[i] = d.max()
            out[i, idx[i]] = d
        return out
