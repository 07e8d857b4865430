"""The descriptor sensor: from an observed descriptor to P(x | z) over map tiles (eqs. 5.1, 5.2).

Distances between an observation's descriptor and every map tile's (exact,
vectorised):

* ``euclidean`` (the dissertation's), ``hellinger`` (for probability vectors:
  ``||sqrt(a) - sqrt(b)|| / sqrt(2)``), ``cosine`` (``1 - cos``).

Likelihoods:

* ``inverse`` (eqs. 5.1-5.2): ``d~ = d + delta``, ``P(x | z) = 1 / (d~_x sum_x' 1 / d~_x')``.
* ``exponential``: ``P(x | z) ∝ exp(-d_x / tau)``, with the temperature ``tau``
  fit by :func:`fit_temperature` on data the user has (held-out pairs or
  augmentations of the map itself), never on the test flight.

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
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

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

    Computed in the log domain, so a small temperature never underflows to
    a row of zeros.
    """
    d = np.asarray(d, dtype=np.float64)
    if not np.isfinite(d).all() or (d < 0).any():
        raise ValueError("distances must be finite and non-negative")
    if kind == "inverse":
        if not delta > 0:
            raise ValueError(f"delta must be > 0 (eq. 5.1 keeps d + delta positive), got {delta}")
        z = -np.log(d + delta)  # eq. 5.1: P ∝ 1 / (d + delta)
    elif kind == "exponential":
        if tau is None or not tau > 0:
            raise ValueError(f"the exponential likelihood needs a temperature tau > 0, got {tau}")
        z = -d / tau
    else:
        raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {kind!r}")
    return z - logsumexp(z, axis=-1, keepdims=True)  # eq. 5.2: normalise over tiles


def likelihood(d: np.ndarray, kind: str = "inverse", delta: float = 1e-6, tau: float | None = None) -> np.ndarray:
    """``P(x | z)`` rows (each sums to one) from ``(Q, N)`` distances (eqs. 5.1-5.2)."""
    return np.exp(log_likelihood(d, kind, delta, tau))


def fit_temperature(d: np.ndarray, true_index: np.ndarray) -> float:
    """Temperature maximising the mean log ``P(true | z)`` of the exponential
    likelihood on calibration pairs (``(Q, N)`` distances, ``(Q,)`` truths)."""
    d = np.asarray(d, dtype=np.float64)
    t = np.asarray(true_index)
    scale = float(np.median(d)) or 1.0

    def loss(log_tau):
        log_p = log_likelihood(d, "exponential", tau=float(np.exp(log_tau)))
        return -np.mean(log_p[np.arange(len(t)), t])

    res = minimize_scalar(loss, bounds=(np.log(scale) - 12, np.log(scale) + 4), method="bounded")
    return float(np.exp(res.x))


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
