"""RF ranging models: how a measured range arises, and the ring kernel that explains it.

A ranging model does two jobs.  On the truth side it turns the true
distance between two agents and a draw of noise into the range the listener
measures; on the filter side it gives the ring weights of eq. 3.13 for a
measured range.  The simulator may use one model for the truth and another
for the filter (a mismatch the filter must survive).

* :class:`BoundedRanging`: ``|noise| <= epsilon`` uniformly (the
  dissertation's hard ring, section 3.6.1).
* :class:`GaussianRanging`: ``noise ~ N(0, sigma^2)``.

Both carry an ``outlier`` weight: the filter's ring evidence is floored at
it (:func:`massol.agent.steps.ring_evidence`), so a range the noise model
cannot explain never rules a tile out.

Distances are in tile units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.special import ndtri

from massol.cooperation.rings import RingGeometry, ring_weights


class Ranging(Protocol):
    """A ranging model (see the module docstring)."""

    noise: str

    def measure(self, true_distance: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Measured ranges from true distances and uniforms ``u`` on [0, 1) (broadcast)."""
        ...

    outlier: float

    def ring_weights(self, q: np.ndarray, distance: np.ndarray, geometry: RingGeometry, method: str = "auto",
                     source: np.ndarray | None = None) -> np.ndarray:
        """Eq. 3.13's kernel sum for ``(B,)`` measured ranges, ``(B, H, W)``
        (no outlier floor: :func:`massol.agent.steps.ring_evidence` adds it)."""
        ...


@dataclass(frozen=True)
class BoundedRanging:
    """Uniform noise on ``[-epsilon, epsilon]`` tiles; the hard ring of width
    ``2 epsilon``, with an ``outlier`` floor in the filter (a range the ring
    rules out still leaves the tile a likelihood ratio of ``outlier``)."""

    epsilon: float
    outlier: float = 1e-3
    noise: str = "bounded"

    def __post_init__(self):
        if not (np.isfinite(self.epsilon) and self.epsilon >= 0):
            raise ValueError(f"epsilon must be a finite number >= 0 (tiles), got {self.epsilon}")
        if not 0 <= self.outlier < 1:
            raise ValueError(f"outlier weight must lie in [0, 1), got {self.outlier}")

    def measure(self, true_distance: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(true_distance) + (2.0 * np.asarray(u) - 1.0) * self.epsilon

    def ring_weights(self, q, distance, geometry, method="auto", source=None):
        return ring_weights(q, distance, geometry, noise="bounded", epsilon=self.epsilon, method=method, source=source)


@dataclass(frozen=True)
class GaussianRanging:
    """Gaussian noise of standard deviation ``sigma`` tiles; the filter's
    kernel keeps an ``outlier`` floor (see :mod:`massol.cooperation.rings`)."""

    sigma: float
    outlier: float = 1e-3
    noise: str = "gaussian"

    def __post_init__(self):
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be a finite number > 0 (tiles), got {self.sigma}")
        if not 0 <= self.outlier < 1:
            raise ValueError(f"outlier weight must lie in [0, 1), got {self.outlier}")

    def measure(self, true_distance: np.ndarray, u: np.ndarray) -> np.ndarray:
        # The normal quantile of the uniform (u = 0 has probability 2^-53: kept finite).
        z = ndtri(np.maximum(np.asarray(u, dtype=float), np.finfo(float).tiny))
        return np.asarray(true_distance) + self.sigma * z

    def ring_weights(self, q, distance, geometry, method="auto", source=None):
        return ring_weights(q, distance, geometry, noise="gaussian", sigma=self.sigma, outlier=0.0,
                            method=method, source=source)


def ranging_model(noise: str, epsilon: float = 0.1, sigma: float = 0.5, outlier: float = 1e-3) -> Ranging:
    """The ranging model named ``noise`` (``"bounded"`` or ``"gaussian"``)."""
    if noise == "bounded":
        return BoundedRanging(epsilon, outlier)
    if noise == "gaussian":
        return GaussianRanging(sigma, outlier)
    raise ValueError(f"ranging noise must be one of ('bounded', 'gaussian'), got {noise!r}")
