"""A world seen through the descriptor sensor (sections 5.3, 5.4, 5.7): the chapter-5 setup on real imagery.

The map is a :class:`~massol.semantic_map.SemanticMap` from one sensor; the
"in-flight" observations are query semantic maps of the same grid from
another sensor (several per tile where available, section 5.3), each holding
every tile's descriptor at each of the 8 headings (the camera image rotated
to the agent's heading).

An agent at tile ``t`` flying heading ``h`` that looks at tile ``t'``
observes the descriptor of ``t'`` at heading ``h`` from one of the query
variants; the sensor turns it into ``P(x | z)`` over map tiles (eqs. 5.1-5.2,
or the calibrated exponential), or over map tiles x headings when the map
holds per-heading descriptors (heading-aware matching).  All of it is
precomputed once per scenario into a table, so the filter's hot loop only
gathers rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from massol.sensors import descriptor as dsc
from massol.world.semantic_map import MapError, SemanticMap, check_compatible

DESCRIPTORS = ("probs", "embedding")


@dataclass(frozen=True)
class DescriptorWorld:
    """Precomputed sensor table.

    ``likelihood`` is ``(N, V, 8, H, W, Dm)``: for a query of tile ``n``
    (flat index), variant ``v``, camera heading ``h``, the likelihood over the
    hypothesis tile (and heading, ``Dm = 8``; ``Dm = 1`` when matching is
    heading-free), scaled to maximum one.  ``neutral`` ``(N, V, 8)`` is the
    mean over hypotheses (the factor for a hypothesis whose predicted tile is
    off the map).  ``tau`` is the exponential likelihood's temperature.
    """

    likelihood: np.ndarray
    neutral: np.ndarray
    rows: int
    cols: int
    heading_aware: bool
    tau: float | None
    description: str

    @property
    def variants(self) -> int:
        return self.likelihood.shape[1]


def build_descriptor_world(world_map: SemanticMap, queries: list[SemanticMap], descriptor: str = "probs",
                           distance: str = "euclidean", likelihood: str = "inverse", heading_aware: bool = False,
                           tau: float | None = None, ann_candidates: int = 0) -> DescriptorWorld:
    if descriptor not in DESCRIPTORS:
        raise ValueError(f"descriptor must be one of {DESCRIPTORS}, got {descriptor!r}")
    if not queries:
        raise MapError("a descriptor world needs at least one query map (the in-flight imagery)")
    for q in queries:
        check_compatible(world_map, q)
        if q.heading_probs is None:
            raise MapError(f"query map {q.source or '?'} has no per-heading descriptors; rebuild it with headings")
    H, W = world_map.rows, world_map.cols
    N = H * W
    ref = world_map.descriptor(descriptor, per_heading=heading_aware)
    ref = ref.reshape(N * (8 if heading_aware else 1), -1)
    if likelihood == "exponential" and tau is None:
        from massol.vision.mapping import calibrate_temperature

        tau = calibrate_temperature(world_map, descriptor, distance)  # the map's own augmentations, never the flight
    Dm = 8 if heading_aware else 1
    table = np.empty((N, len(queries), 8, H, W, Dm))
    for v, q in enumerate(queries):
        qd = q.descriptor(descriptor, per_heading=True).reshape(N * 8, -1)  # (tile, heading) rows
        if ann_candidates:
            d = dsc.NeighbourIndex(ref, distance, candidates=ann_candidates).distances(qd)
        else:
            d = dsc.distances(qd, ref, distance)
        p = dsc.likelihood(d, likelihood, tau=tau)
        table[:, v] = p.reshape(N, 8, H, W, Dm)
    peak = table.max(axis=(3, 4, 5), keepdims=True)
    table /= peak
    neutral = table.mean(axis=(3, 4, 5))
    desc = f"{descriptor}/{distance}/{likelihood}" + ("/heading-aware" if heading_aware else "")
    return DescriptorWorld(table, neutral, H, W, heading_aware, tau, desc)


def observe(world: DescriptorWorld, tiles_r: np.ndarray, tiles_c: np.ndarray, on_map: np.ndarray,
            heading: np.ndarray, u_variant: np.ndarray):
    """Gather the likelihood maps of the seen tiles.

    ``tiles_r``, ``tiles_c``, ``on_map``, ``u_variant`` are ``(R, K, n)``;
    ``heading`` ``(R, K)`` is the camera heading.  Returns ``(maps (R, K, n,
    H, W, Dm), neutral (R, K, n))``; entries off the map are placeholders
    (the caller marks them unseen).
    """
    flat = np.clip(tiles_r, 0, world.rows - 1) * world.cols + np.clip(tiles_c, 0, world.cols - 1)
    v = np.minimum((u_variant * world.variants).astype(np.int64), world.variants - 1)
    h = np.broadcast_to(heading[..., None], flat.shape)
    return world.likelihood[flat, v, h], world.neutral[flat, v, h]
