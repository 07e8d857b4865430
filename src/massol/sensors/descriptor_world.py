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
gathers rows.  The table holds log-likelihoods (a small temperature never
underflows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy.special import logsumexp

from massol.sensors import descriptor as dsc
from massol.sensors.adjacent import combine_log_observations
from massol.sensors.base import DescriptorObservation, ReadingChannel, ViewObservation
from massol.world.semantic_map import MapError, SemanticMap, check_compatible

DESCRIPTORS = ("probs", "embedding")


@dataclass(frozen=True)
class DescriptorWorld:
    """Precomputed sensor table.

    ``log_likelihood`` is ``(N, V, 8, H, W, Dm)``: for a query of tile ``n``
    (flat index), variant ``v``, camera heading ``h``, the log-likelihood
    over the hypothesis tile (and heading, ``Dm = 8``; ``Dm = 1`` when
    matching is heading-free), shifted to maximum zero.  ``log_neutral``
    ``(N, V, 8)`` is the log of the mean likelihood over hypotheses (the
    factor for a hypothesis whose predicted tile is off the map).  ``tau``
    is the likelihood's temperature: a float, or ``(N,)`` per query tile
    when it was cross-fitted on held-out tiles (:func:`cross_fitted_temperatures`).
    """

    log_likelihood: np.ndarray
    log_neutral: np.ndarray
    rows: int
    cols: int
    heading_aware: bool
    tau: float | np.ndarray | None
    description: str

    @property
    def variants(self) -> int:
        return self.log_likelihood.shape[1]

    @property
    def views(self) -> int:
        """Number of distinct images (tile x variant x camera heading)."""
        return int(np.prod(self.log_likelihood.shape[:3]))

    def view_index(self, tile: np.ndarray, variant: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """Flat row of the view table for (tile, variant, camera heading); broadcasts."""
        return (np.asarray(tile) * self.variants + np.asarray(variant)) * 8 + np.asarray(heading)


def calibrate_temperature(m: SemanticMap, kind: str, metric: str) -> float:
    """Fit the exponential likelihood's temperature on the map alone: its
    tiles rotated to the other headings (augmentations) against its
    north-up descriptors.  Never uses the queries."""
    if m.descriptor(kind, True) is None:
        raise MapError("calibration needs per-heading descriptors; rebuild the map with headings")
    ref = m.descriptor(kind).reshape(m.rows * m.cols, -1)
    aug = m.descriptor(kind, True)[:, :, 1:]  # headings 1..7
    n = m.rows * m.cols
    q = aug.transpose(2, 0, 1, 3).reshape(7 * n, -1)
    truth = np.tile(np.arange(n), 7)
    return dsc.fit_temperature(dsc.distances(q, ref, metric), truth)


TAU_FITS = ("map", "held-out")


def spatial_folds(rows: int, cols: int) -> np.ndarray:
    """``(rows * cols,)`` fold of each tile (row-major): 0 for the west half
    of the map (columns ``< cols / 2``), 1 for the east half.  A spatial
    split: neighbouring tiles, whose images share errors, mostly fall in the
    same fold."""
    return np.tile((np.arange(cols) >= cols / 2).astype(np.int64), rows)


def held_out_temperature(world_map: SemanticMap, queries: list[SemanticMap], fit_tiles: np.ndarray,
                         descriptor: str, distance: str, likelihood: str, heading_aware: bool = False,
                         outlier: float = 0.0) -> float:
    """The temperature fitted on the in-flight images of the tiles
    ``fit_tiles`` (``(N,)`` bool, row-major) only: every variant and heading
    of a tile scored together against the whole map (:func:`fit_temperature`
    with ``groups``), the way the filter multiplies them.  Tiles unobserved in
    the map or a query are left out."""
    N = world_map.rows * world_map.cols
    Dm = 8 if heading_aware else 1
    ref = world_map.descriptor(descriptor, per_heading=heading_aware).reshape(N * Dm, -1)
    keep = np.asarray(fit_tiles, bool).ravel().copy()
    if world_map.observed is not None:
        keep &= np.asarray(world_map.observed, bool).ravel()
    d, truth, groups = [], [], []
    for q in queries:
        use = keep if q.observed is None else keep & np.asarray(q.observed, bool).ravel()
        tiles = np.flatnonzero(use)
        if not len(tiles):
            continue
        qd = q.descriptor(descriptor, per_heading=True)
        qd = qd.reshape(N, 8, -1)[tiles].reshape(len(tiles) * 8, -1)  # (tile, heading) rows
        tile = np.repeat(tiles, 8)
        d.append(dsc.distances(qd, ref, distance))
        truth.append(tile * Dm + (np.tile(np.arange(8), len(tiles)) if heading_aware else 0))
        groups.append(tile)
    if not d:
        raise MapError("no observed tile to fit the temperature on (every held-out tile is unobserved)")
    return dsc.fit_temperature(np.concatenate(d), np.concatenate(truth), likelihood, groups=np.concatenate(groups),
                               outlier=outlier, per_tile=Dm)


def cross_fitted_temperatures(world_map: SemanticMap, queries: list[SemanticMap], descriptor: str, distance: str,
                              likelihood: str, heading_aware: bool = False, outlier: float = 0.0) -> np.ndarray:
    """``(N,)`` temperature per query tile, each fitted on the other fold of
    :func:`spatial_folds` (:func:`held_out_temperature`): no image is ever
    scored with a temperature fitted on it or on its half of the map."""
    if world_map.cols < 2:
        raise MapError("a held-out temperature splits the map into a west and an east half: it needs at least "
                       f"2 columns, the map has {world_map.cols}")
    folds = spatial_folds(world_map.rows, world_map.cols)
    tau = np.empty(folds.shape)
    for f in (0, 1):
        tau[folds == f] = held_out_temperature(world_map, queries, folds != f, descriptor, distance, likelihood,
                                               heading_aware, outlier)
    return tau


def build_descriptor_world(world_map: SemanticMap, queries: list[SemanticMap], descriptor: str = "probs",
                           distance: str = "euclidean", likelihood: str = "inverse", heading_aware: bool = False,
                           tau: float | None = None, ann_candidates: int = 0, outlier: float = 0.0,
                           tau_fit: str = "map") -> DescriptorWorld:
    """Precompute the descriptor sensor of a map and its in-flight query maps.

    Every query tile at every camera heading is matched against the map
    (eqs. 5.1-5.2 or the calibrated exponential).  When ``tau`` is None it
    is chosen by ``tau_fit``: ``"map"`` fits the exponential's on the map's
    own rotated tiles (the inverse likelihood keeps eq. 5.2's, 1);
    ``"held-out"`` cross-fits it on the in-flight images of the other half
    of the map (:func:`cross_fitted_temperatures`), for either likelihood.
    """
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
    if tau_fit not in TAU_FITS:
        raise ValueError(f"tau_fit must be one of {TAU_FITS}, got {tau_fit!r}")
    if tau is None and tau_fit == "held-out":
        tau = cross_fitted_temperatures(world_map, queries, descriptor, distance, likelihood, heading_aware, outlier)
    elif likelihood == "exponential" and tau is None:
        tau = calibrate_temperature(world_map, descriptor, distance)  # the map's own augmentations, never the flight
    tau_rows = np.repeat(tau, 8) if np.ndim(tau) == 1 else tau  # per (tile, heading) query row
    Dm = 8 if heading_aware else 1
    table = np.empty((N, len(queries), 8, H, W, Dm))
    log_neutral = np.empty((N, len(queries), 8))
    index = dsc.NeighbourIndex(ref, distance, candidates=ann_candidates) if ann_candidates else None
    for v, q in enumerate(queries):
        qd = q.descriptor(descriptor, per_heading=True).reshape(N * 8, -1)  # (tile, heading) rows
        maps, neutral = log_likelihood_maps(qd, ref, H, W, distance, likelihood, tau_rows, index, outlier)
        maps, neutral = neutral_where_unobserved(maps, neutral, world_map.observed, q.observed)
        table[:, v] = maps.reshape(N, 8, H, W, Dm)
        log_neutral[:, v] = neutral.reshape(N, 8)
    desc = f"{descriptor}/{distance}/{likelihood}" + ("/heading-aware" if heading_aware else "")
    if np.ndim(tau) == 1:
        desc += "/tau held-out " + ", ".join(f"{t:.4g}" for t in np.unique(tau))
    return DescriptorWorld(table, log_neutral, H, W, heading_aware, tau, desc)


def neutral_where_unobserved(maps: np.ndarray, neutral: np.ndarray, map_observed: np.ndarray | None,
                             query_observed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Unobserved tiles (mostly nodata in the imagery, :attr:`SemanticMap.observed`) carry no evidence.

    ``maps`` ``(N * 8, H, W, Dm)`` log-likelihoods of the queries of every
    tile at every heading (tile-major), ``neutral`` ``(N * 8,)``.  A map tile
    that is unobserved gets, as a hypothesis, the neutral factor of each query
    (the same as a hypothesis off the map); a query tile that is unobserved
    observes nothing: its rows are flat (zero) and its neutral factor is zero.
    Returns new arrays; unchanged when both masks are None.
    """
    if map_observed is None and query_observed is None:
        return maps, neutral
    maps, neutral = maps.copy(), neutral.copy()
    if map_observed is not None and not map_observed.all():
        maps[:, ~np.asarray(map_observed, bool), :] = neutral[:, None, None]
    if query_observed is not None and not query_observed.all():
        rows = np.repeat(~np.asarray(query_observed, bool).ravel(), 8)  # (N * 8,), tile-major then heading
        maps[rows] = 0.0
        neutral[rows] = 0.0
    return maps, neutral


def log_likelihood_maps(query: np.ndarray, reference: np.ndarray, rows: int, cols: int, distance: str,
                        likelihood: str, tau: float | np.ndarray | None, index: dsc.NeighbourIndex | None = None,
                        outlier: float = 0.0):
    """Eqs. 5.1-5.2 (or the exponential likelihood) for ``(Q, E)`` observed
    descriptors against ``(H * W * Dm, E)`` map descriptors (tile-major, then
    heading when the map is heading-aware); ``tau`` a temperature, or
    ``(Q,)`` one per query.

    ``outlier`` is the probability that an image does not look like its
    tile on the map at all (another season, another sensor, a cloud): the
    likelihood relative to the best tile becomes ``(1 - outlier) L / L_max +
    outlier``, so no single image can make a tile more than ``1 / outlier``
    times likelier than another.

    Returns ``(log_maps (Q, H, W, Dm), log_neutral (Q,))``: each map shifted
    to maximum zero, and the log of its mean (the factor for a hypothesis
    whose predicted tile is off the map).
    """
    Dm = reference.shape[0] // (rows * cols)
    d = index.distances(query) if index is not None else dsc.distances(query, reference, distance)
    if np.ndim(tau) == 1:
        tau = np.asarray(tau, dtype=float)[:, None]  # one temperature per query row
    maps = dsc.floored(dsc.log_likelihood(d, likelihood, tau=tau), outlier)
    neutral = logsumexp(maps, axis=-1) - np.log(maps.shape[-1])
    return maps.reshape(len(query), rows, cols, Dm), neutral


@dataclass(frozen=True)
class DescriptorSensor:
    """The descriptor sensor of a :class:`DescriptorWorld` (sections 5.4, 5.8).

    An observation is a :class:`~massol.sensors.base.ViewObservation`: the
    rows of the view table the agent's camera produced (the image of the
    tile it looks at, from one in-flight variant, rotated to its heading).
    """

    world: DescriptorWorld

    @property
    def views(self) -> int:
        return self.world.views

    @property
    def rows(self) -> int:
        return self.world.rows

    @property
    def cols(self) -> int:
        return self.world.cols

    def log_likelihood(self, observation: ViewObservation, headings: int) -> np.ndarray:
        """``log P(z | x)``, ``(..., H, W, headings)``; see :func:`combine_log_observations`."""
        N, V, C = self.world.log_likelihood.shape[:3]
        flat_table = self.world.log_likelihood.reshape((N * V * C,) + self.world.log_likelihood.shape[3:])
        view = np.asarray(observation.view)
        log_maps = flat_table[view]
        log_neutral = self.world.log_neutral.reshape(-1)[view]
        return combine_log_observations(log_maps, np.asarray(observation.seen), log_neutral, observation.depth,
                                        headings, observation.weight)

    def reading_channel(self) -> ReadingChannel:
        """The view table as a hard-decision channel: the reading of a view is
        the map tile it matches best (the maximum of its likelihood row, over
        headings too when matching is heading-aware), each in-flight variant
        equally likely: ``(H * W, 8, H * W)`` over (seen tile, camera heading).
        A lower bound on what the soft likelihood tells (data processing)."""
        table = self.world.log_likelihood  # (N, V, 8, H, W, Dm)
        N, V = table.shape[:2]
        best = table.max(axis=-1).reshape(N, V, 8, N).argmax(axis=-1)  # (N, V, 8)
        prob = np.zeros((N, 8, N))
        n, c = np.meshgrid(np.arange(N), np.arange(8), indexing="ij")
        for v in range(V):  # a handful of in-flight variants
            np.add.at(prob, (n, c, best[:, v]), 1.0 / V)
        return ReadingChannel.of(prob)


@dataclass(frozen=True)
class LiveDescriptorSensor:
    """The descriptor sensor for descriptors computed in flight (a camera
    frame through the classifier): distances to the map are computed for
    each observation, not read from a table.

    ``reference`` ``(H * W * Dm, E)``: the map's descriptors, tile-major (and
    per heading when ``Dm = 8``); an observation is a
    :class:`~massol.sensors.base.DescriptorObservation`.  ``observed``
    ``(H, W)`` bool or None: map tiles that are mostly nodata carry no
    evidence (the neutral factor, as in the table sensor).
    """

    reference: np.ndarray
    rows: int
    cols: int
    distance: str = "euclidean"
    likelihood: str = "inverse"
    tau: float | None = None
    outlier: float = 0.0
    observed: np.ndarray | None = None

    @classmethod
    def of_map(cls, world_map: SemanticMap, descriptor: str = "probs", distance: str = "euclidean",
               likelihood: str = "inverse", heading_aware: bool = False, tau: float | None = None,
               outlier: float = 0.0):
        """The live sensor of a semantic map (``tau`` fit on the map's own rotations when needed)."""
        if likelihood == "exponential" and tau is None:
            tau = calibrate_temperature(world_map, descriptor, distance)
        ref = world_map.descriptor(descriptor, per_heading=heading_aware)
        return cls(ref.reshape(-1, ref.shape[-1]), world_map.rows, world_map.cols, distance, likelihood, tau, outlier,
                   world_map.observed)

    def log_likelihood(self, observation: DescriptorObservation, headings: int) -> np.ndarray:
        """``log P(z | x)``, ``(..., H, W, headings)``; see :func:`combine_log_observations`."""
        desc = np.asarray(observation.descriptor, dtype=float)
        lead = desc.shape[:-1]
        maps, neutral = log_likelihood_maps(desc.reshape(-1, desc.shape[-1]), self.reference, self.rows, self.cols,
                                            self.distance, self.likelihood, self.tau, outlier=self.outlier)
        maps, neutral = neutral_where_unobserved(maps, neutral, self.observed, None)
        return combine_log_observations(maps.reshape(lead + maps.shape[1:]), np.asarray(observation.seen),
                                        neutral.reshape(lead), observation.depth, headings)


def view_of(world: DescriptorWorld, tiles_r: np.ndarray, tiles_c: np.ndarray, heading: np.ndarray,
            u_variant: np.ndarray) -> np.ndarray:
    """The view-table rows a camera produces (truth side of the simulator).

    ``tiles_r``, ``tiles_c``, ``u_variant`` ``(..., n)``; ``heading``
    ``(...)`` the camera heading.  Tiles off the map are clipped (the
    observation marks them unseen).  Each variant is equally likely.
    """
    flat = np.clip(tiles_r, 0, world.rows - 1) * world.cols + np.clip(tiles_c, 0, world.cols - 1)
    v = np.minimum((np.asarray(u_variant) * world.variants).astype(np.int64), world.variants - 1)
    return world.view_index(flat, v, np.broadcast_to(np.asarray(heading)[..., None], flat.shape))
