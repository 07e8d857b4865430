"""Guidance: which move an agent flies next.

A guidance policy chooses a move index among the legal moves of the motion
model at the agent's state.  The dissertation's agents take random walks
(:class:`RandomWalk`); better policies are options of the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from massol.core.motion import sample_moves

GUIDANCE_POLICIES = ("random",)


class Guidance(Protocol):
    """A guidance policy."""

    name: str

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        """Move indices ``(...)`` from the legal moves ``(..., n_moves)`` bool at
        the true state, uniforms ``u`` ``(...)`` and, for policies that use
        it, the agent's belief ``(..., H, W, D)``."""
        ...


@dataclass(frozen=True)
class RandomWalk:
    """Uniform over the legal moves (sections 3.6.2, 5.9)."""

    name: str = "random"

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        return sample_moves(legal, u)


def guidance_policy(name: str) -> Guidance:
    """The guidance policy called ``name``."""
    if name == "random":
        return RandomWalk()
    raise ValueError(f"guidance policy must be one of {GUIDANCE_POLICIES}, got {name!r}")
