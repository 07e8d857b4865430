"""The symmetric confusion channel: "correct with probability ``a``, otherwise
uniform over the other ``n - 1`` values".

It is the set sensor of eq. 4.2 (``n`` sets, fidelity ``p``) and the
odometry report of section 5.6 (``n`` moves, accuracy ``a``): one model,
one implementation, used by both.
"""

from __future__ import annotations

import numpy as np


def confusion_matrix(n: int, accuracy: float) -> np.ndarray:
    """``C[observed, true]`` of the symmetric channel, ``(n, n)``; columns sum to one.

    ``C = a`` on the diagonal and ``(1 - a) / (n - 1)`` elsewhere (eq. 4.2);
    a one-value channel is always right.
    """
    if not 0 < accuracy <= 1:
        raise ValueError(f"accuracy must lie in (0, 1], got {accuracy}")
    if n < 1:
        raise ValueError(f"a channel needs at least one value, got {n}")
    if n == 1:
        return np.ones((1, 1))
    c = np.full((n, n), (1.0 - accuracy) / (n - 1))
    np.fill_diagonal(c, accuracy)
    return c


def draw(true_values: np.ndarray, n: int, accuracy: float, u_ok: np.ndarray, u_which: np.ndarray) -> np.ndarray:
    """Pass ``true_values`` (ints in ``0..n-1``) through the channel with the
    uniforms ``u_ok`` (is the report right) and ``u_which`` (which wrong value)."""
    true_values = np.asarray(true_values)
    if n == 1:
        return np.zeros_like(true_values)
    wrong = (true_values + 1 + (np.asarray(u_which) * (n - 1)).astype(np.int64)) % n
    return np.where(np.asarray(u_ok) < accuracy, true_values, wrong)
