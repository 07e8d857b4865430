"""Random streams named by purpose, keyed on run id, drawn a block of steps at a time.

Every random number of a run comes from a stream of its own purpose:
``SeedSequence(seed, spawn_key=(run, 0))`` draws the run's world and
``SeedSequence(seed, spawn_key=(run, 1 + agent, PURPOSES[purpose]))`` each
agent's start, walk, odometry, sensing, ranging and message-loss noise.  A
stream is drawn in blocks of steps as the flight goes, so memory does not
grow with the flight's length, and a generator's draws do not depend on how
they are split into blocks: agent ``k`` of run ``r`` sees the same numbers
whatever the batch size, the number of workers, the block size, the number
of other agents or the value of ``p`` (common random numbers make
comparisons between agent counts sharper).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

PURPOSES = {"start": 1, "walk": 2, "odometry": 3, "sensing": 4, "ranging": 5, "loss": 6}
DEFAULT_BLOCK = 128


def world_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of run ``run``'s world."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run), 0)))


def agent_rng(seed: int, run: int, agent: int, purpose: str) -> np.random.Generator:
    """The generator of one agent's stream of ``purpose`` (see :data:`PURPOSES`)."""
    if purpose not in PURPOSES:
        raise ValueError(f"unknown stream purpose {purpose!r}; known: {tuple(PURPOSES)}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run), 1 + int(agent), PURPOSES[purpose])))


def uniform(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return rng.random(shape)


class BlockStream:
    """Per-step draws ``(R, K, *per_step)`` of one purpose for a batch of runs and agents.

    ``draw(rng, shape)`` draws from one generator (uniforms by default); the
    stream calls it once per run, agent and block of ``block`` steps.  Steps
    must be read in order (:meth:`at` with t = 0, 1, 2, ...).
    """

    def __init__(self, seed: int, run_ids: np.ndarray, agents: int, purpose: str, per_step: tuple[int, ...],
                 draw: Callable[[np.random.Generator, tuple[int, ...]], np.ndarray] = uniform,
                 block: int = DEFAULT_BLOCK):
        if block < 1:
            raise ValueError(f"block must be >= 1 step, got {block}")
        self._rngs = [[agent_rng(seed, r, k, purpose) for k in range(agents)] for r in run_ids]
        self._per_step = tuple(per_step)
        self._draw = draw
        self._block = int(block)
        self._start = 0
        self._values: np.ndarray | None = None

    def at(self, t: int) -> np.ndarray:
        """The draws of step ``t``, ``(R, K, *per_step)``."""
        if self._values is None or t >= self._start + self._block:
            if self._values is not None and t != self._start + self._block:
                raise ValueError(f"streams are read step by step: step {t} after block {self._start}")
            if self._values is None and t != 0:
                raise ValueError(f"streams are read step by step from step 0, not {t}")
            if self._values is not None:
                self._start += self._block
            shape = (self._block,) + self._per_step
            self._values = np.stack([np.stack([self._draw(g, shape) for g in row]) for row in self._rngs])
        if t < self._start:
            raise ValueError(f"streams are read step by step: step {t} was already passed")
        return self._values[:, :, t - self._start]


def draw_once(seed: int, run_ids: np.ndarray, agents: int, purpose: str, shape: tuple[int, ...]) -> np.ndarray:
    """One draw of uniforms ``(R, K, *shape)`` at the start of the flight (e.g. start states)."""
    return np.stack([np.stack([agent_rng(seed, r, k, purpose).random(shape) for k in range(agents)])
                     for r in run_ids])
