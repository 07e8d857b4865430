"""MASSOL messages: what an agent broadcasts and the tile distribution a listener reads from it.

Two message kinds (Algorithm 1):

* **sets** (eq. 3.12): the set probabilities ``P(S(x_h) = S_m)`` of the
  broadcaster's running estimate, ``M`` numbers; the listener spreads each
  set's mass uniformly over its tiles, ``q_h(j) = P_m / |S_m|`` (eq. 3.13).
* **raw** (section 5.7): the broadcaster's latest raw-measurement
  distribution ``P(x_h | z_h)`` over tiles, never passed through its own
  filter, so successive messages are independent evidence.

A message kind (:class:`SetBroadcast`, :class:`RawBroadcast`) holds what
building and reading a message needs (the map's labels) and is shared by
the broadcaster and every listener, since all fly the same map.  Messages
are frozen dataclasses of small arrays whose leading axes batch runs and
agents in the simulator and are empty for one live agent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Union

import numpy as np

from massol.core.filter import tile_marginal


BROADCAST_MODES = ("sets", "raw")


def set_onehot(world: np.ndarray, sets: int) -> np.ndarray:
    """``(..., H * W, sets)`` float membership of every tile in every set."""
    H, W = world.shape[-2:]
    return (world[..., None] == np.arange(sets)).astype(float).reshape(world.shape[:-2] + (H * W, sets))


def _matmul_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a (..., n) @ b (..., n, m) -> (..., m)`` with ``b``'s batch axes
    broadcast against ``a``'s; when ``b`` has a singleton axis where ``a``
    batches agents, the agents become the rows of one product per run."""
    lead_a, lead_b = a.shape[:-1], b.shape[:-2]
    if len(lead_a) == len(lead_b) and lead_b and lead_b[-1] == 1:
        return a @ b[..., 0, :, :]
    return (a[..., None, :] @ b)[..., 0, :]


def set_message(belief: np.ndarray, world: np.ndarray, sets: int, onehot: np.ndarray | None = None) -> np.ndarray:
    """Set probabilities of a belief (eq. 3.12): ``P_m = sum_{j in S_m} b(j)``.

    Parameters
    ----------
    belief : (..., H, W, D)
    world : (..., H, W) int labels (broadcast against the belief's batch axes).
    onehot : optional :func:`set_onehot` of ``world`` (computed when None).

    Returns
    -------
    (..., sets), sums to one.
    """
    tile = belief.sum(axis=-1)
    onehot = set_onehot(world, sets) if onehot is None else onehot
    return _matmul_batched(tile.reshape(tile.shape[:-2] + (-1,)), onehot)


def spread_set_message(set_probs: np.ndarray, world: np.ndarray, sets: int,
                       onehot_t: np.ndarray | None = None, sizes: np.ndarray | None = None) -> np.ndarray:
    """Tile distribution ``q(j) = P_m / |S_m|`` implied by a set message (eq. 3.13).

    ``set_probs`` is ``(..., sets)``, ``world`` ``(..., H, W)``; returns ``(..., H, W)``.
    Empty sets carry no tiles; their probability is dropped and q renormalised.
    ``onehot_t`` is the optional ``(..., sets, H * W)`` transpose of :func:`set_onehot`,
    ``sizes`` the optional ``(..., sets)`` set sizes ``|S_m|`` (its sum over tiles).
    """
    H, W = world.shape[-2:]
    if onehot_t is None:
        onehot_t = np.ascontiguousarray(np.swapaxes(set_onehot(world, sets), -1, -2))
    if sizes is None:
        sizes = onehot_t.sum(axis=-1)  # |S_m|
    per_tile = np.divide(set_probs, sizes, out=np.zeros(np.broadcast_shapes(set_probs.shape, sizes.shape)),
                         where=sizes > 0)
    q = _matmul_batched(per_tile, onehot_t)  # q(j) = P_m / |S_m| for j in S_m
    total = q.sum(axis=-1, keepdims=True)
    q /= np.where(total > 0, total, 1.0)  # in place: no second map-sized array per step
    return q.reshape(q.shape[:-1] + (H, W))


def raw_message(likelihood: np.ndarray) -> np.ndarray:
    """Raw-measurement message (section 5.7): ``P(x | z)`` of the latest
    observation under a uniform prior, marginalised over headings.

    ``likelihood`` ``(..., H, W, D)`` is the observation's likelihood scaled
    to maximum one (as the filter's update returns it); returns ``(..., H, W)``.
    """
    tile = tile_marginal(likelihood)  # a new array, bitwise sum(axis=-1)
    total = tile.sum(axis=(-2, -1), keepdims=True)
    if not (np.isfinite(total).all() and (total > 0).all()):
        raise ValueError("a raw-measurement message needs a finite, non-zero likelihood")
    tile /= total  # in place: the sum is a new array
    return tile


@dataclass(frozen=True)
class SetMessage:
    """Eq. 3.12: ``set_probs`` ``(..., M)``, the broadcaster's set probabilities."""

    set_probs: np.ndarray


@dataclass(frozen=True)
class RawMessage:
    """Section 5.7: ``tile_probs`` ``(..., H, W)``, the latest measurement's ``P(x | z)``."""

    tile_probs: np.ndarray


Message = Union[SetMessage, RawMessage]


class MessageKind(Protocol):
    """How a message is built by its broadcaster and read by a listener."""

    name: str

    def build(self, belief: np.ndarray, likelihood: np.ndarray) -> Message:
        """The message of an agent whose belief (after its own update) is
        ``belief`` ``(..., H, W, D)`` and whose latest observation had
        ``likelihood`` ``(..., H, W, D)`` (scaled to maximum one)."""
        ...

    def tile_distribution(self, message: Message) -> np.ndarray:
        """``q_h`` ``(..., H, W)``, the broadcaster's distribution over tiles (eq. 3.13)."""
        ...


@dataclass(frozen=True)
class SetBroadcast:
    """Set messages over a labelled map; ``labels`` ``(..., H, W)`` broadcast
    against the batch axes of beliefs and messages."""

    labels: np.ndarray
    sets: int
    name: str = "sets"

    def __post_init__(self):
        onehot = set_onehot(np.asarray(self.labels), self.sets)
        object.__setattr__(self, "_onehot", onehot)
        object.__setattr__(self, "_onehot_t", np.ascontiguousarray(np.swapaxes(onehot, -1, -2)))
        object.__setattr__(self, "_sizes", self._onehot_t.sum(axis=-1))  # |S_m|, once per map

    def build(self, belief: np.ndarray, likelihood: np.ndarray | None = None) -> SetMessage:
        return SetMessage(set_message(belief, self.labels, self.sets, self._onehot))

    def tile_distribution(self, message: SetMessage) -> np.ndarray:
        return spread_set_message(message.set_probs, self.labels, self.sets, self._onehot_t, self._sizes)


@dataclass(frozen=True)
class RawBroadcast:
    """Raw-measurement messages (needs no map to read)."""

    name: str = "raw"

    def build(self, belief: np.ndarray | None, likelihood: np.ndarray) -> RawMessage:
        return RawMessage(raw_message(likelihood))

    def tile_distribution(self, message: RawMessage) -> np.ndarray:
        return message.tile_probs
