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

from massol.cooperation import _kernels
from massol.core.filter import tile_marginal


BROADCAST_MODES = ("sets", "raw")


def _world_rows(labels: np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """``(prod(lead),)`` int64: the map (a row of ``labels`` flattened to ``(-1, H * W)``) of every
    batch entry, the map's batch axes ``labels.shape[:-2]`` broadcast against ``lead``."""
    maps = labels.shape[:-2]
    full = np.broadcast_shapes(maps, lead)
    return _kernels.kernel_array(
        np.broadcast_to(np.arange(int(np.prod(maps, dtype=np.int64))).reshape(maps), full).reshape(-1), np.int64)


def _map_labels(world: np.ndarray) -> np.ndarray:
    """``(n_maps, H * W)`` int64 labels, the map's batch axes flattened."""
    world = np.asarray(world)
    return _kernels.kernel_array(world.reshape((-1, world.shape[-2] * world.shape[-1])), np.int64)


def set_message(belief: np.ndarray, world: np.ndarray, sets: int, labels: np.ndarray | None = None) -> np.ndarray:
    """Set probabilities of a belief (eq. 3.12): ``P_m = sum_{j in S_m} b(j)``.

    Parameters
    ----------
    belief : (..., H, W, D)
    world : (..., H, W) int labels (broadcast against the belief's batch axes).
    labels : optional ``world`` as ``(n_maps, H * W)`` int64 (:class:`SetBroadcast` keeps it).

    Returns
    -------
    (..., sets), sums to one.  One compiled pass
    (:func:`massol.cooperation._kernels.set_probabilities`).
    """
    belief = np.asarray(belief, dtype=float)
    world = np.asarray(world)
    H, W, D = belief.shape[-3:]
    lead = np.broadcast_shapes(belief.shape[:-3], world.shape[:-2])
    rows = _world_rows(world, lead)
    full = lead + (H, W, D)
    # a broadcast view is read-only, so the kernel would get a copy: broadcast only what needs it
    b = _kernels.kernel_array(belief if belief.shape == full else np.broadcast_to(belief, full)).reshape(
        len(rows), H * W, D)
    out = np.empty((len(rows), sets))
    _kernels.set_probabilities(b, rows, _map_labels(world) if labels is None else labels, out)
    return out.reshape(lead + (sets,))


def spread_set_message(set_probs: np.ndarray, world: np.ndarray, sets: int, labels: np.ndarray | None = None,
                       sizes: np.ndarray | None = None) -> np.ndarray:
    """Tile distribution ``q(j) = P_m / |S_m|`` implied by a set message (eq. 3.13).

    ``set_probs`` is ``(..., sets)``, ``world`` ``(..., H, W)``; returns ``(..., H, W)``.
    Empty sets carry no tiles; their probability is dropped and q renormalised.
    ``labels`` is the optional ``(n_maps, H * W)`` int64 ``world``, ``sizes`` the optional
    ``(n_maps, sets)`` set sizes ``|S_m|``.  One compiled pass
    (:func:`massol.cooperation._kernels.spread_sets`).
    """
    world = np.asarray(world)
    H, W = world.shape[-2:]
    labels = _map_labels(world) if labels is None else labels
    if sizes is None:
        sizes = set_sizes(labels, sets)
    set_probs = np.asarray(set_probs, dtype=float)
    lead = np.broadcast_shapes(set_probs.shape[:-1], world.shape[:-2])
    rows = _world_rows(world, lead)
    full = lead + (set_probs.shape[-1],)
    probs = _kernels.kernel_array(set_probs if set_probs.shape == full else np.broadcast_to(set_probs, full)).reshape(
        len(rows), -1)
    if probs.shape[-1] != sets:
        raise ValueError(f"a set message over {sets} sets has {sets} probabilities, got {probs.shape[-1]}")
    q = np.empty((len(rows), H * W))
    _kernels.spread_sets(probs, rows, labels, sizes, q)
    return q.reshape(lead + (H, W))


def set_sizes(labels: np.ndarray, sets: int) -> np.ndarray:
    """``(n_maps, sets)`` float: how many tiles of each map ``labels`` ``(n_maps, H * W)`` each set holds."""
    return _kernels.kernel_array((labels[..., None] == np.arange(sets)).sum(axis=-2), float)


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
        labels = _map_labels(self.labels)  # (n_maps, H * W) int64, once per map
        object.__setattr__(self, "_labels", labels)
        object.__setattr__(self, "_sizes", set_sizes(labels, self.sets))  # |S_m|, once per map

    def build(self, belief: np.ndarray, likelihood: np.ndarray | None = None) -> SetMessage:
        return SetMessage(set_message(belief, self.labels, self.sets, self._labels))

    def tile_distribution(self, message: SetMessage) -> np.ndarray:
        return spread_set_message(message.set_probs, self.labels, self.sets, self._labels, self._sizes)


@dataclass(frozen=True)
class RawBroadcast:
    """Raw-measurement messages (needs no map to read)."""

    name: str = "raw"

    def build(self, belief: np.ndarray | None, likelihood: np.ndarray) -> RawMessage:
        return RawMessage(raw_message(likelihood))

    def tile_distribution(self, message: RawMessage) -> np.ndarray:
        return message.tile_probs
