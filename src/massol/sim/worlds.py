"""The world of a scenario: what the tiles are, built in one place and passed in.

A world model knows, for a batch of runs, (a) the truth side: what an
agent at a tile sees (set labels through the sensor channel, or an image of
the in-flight imagery), and (b) the model side: the sensor and the message
kind the agents' filters use.  Set worlds are drawn per run (or fixed by
``world.seed``); a semantic world is one map with its in-flight views for
every run.  :func:`world_model` builds the world from a scenario, and the
harness hands it to every chunk.  A run's set world depends only on the seed,
the run and the world's keys, not on the point of a sweep (``p``, agents), so
a process keeps the ones it drew (:func:`run_set_world`, a bounded cache) and a
sweep's twelve points draw each world once per process, not once per point.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from massol.cooperation.messages import RawBroadcast, SetBroadcast
from massol.core import grid
from massol.sensors.base import SetObservation, ViewObservation
from massol.sensors.descriptor_world import DescriptorSensor, DescriptorWorld, view_of
from massol.sensors.sets import SetSensor, observe_sets
from massol.sim.scenario import DATASET_NAMES, ConfigError, Scenario
from massol.sim.streams import world_rng


def draw_set_world(sc: Scenario, rng: np.random.Generator) -> np.ndarray:
    """One ``(H, W)`` set world of the scenario's kind."""
    if sc.world_kind == "homogeneous" or sc.sets == 1:
        return grid.homogeneous_world(sc.rows, sc.cols)
    if sc.world_kind == "uniform":
        return grid.uniform_world(sc.rows, sc.cols, sc.sets, rng)
    return grid.correlated_world(sc.rows, sc.cols, sc.sets, sc.correlation_length, rng)


# the set worlds a process has drawn, newest last, within a byte budget (a 30x30 map is 7 KB)
WORLD_CACHE_BYTES = 32 * 2**20
_worlds: OrderedDict = OrderedDict()
_worlds_bytes = 0
_worlds_lock = threading.Lock()  # chunks may run in threads (a Dask worker)


def run_set_world(sc: Scenario, run: int) -> np.ndarray:
    """Run ``run``'s ``(H, W)`` set world (:func:`draw_set_world` with :func:`world_rng`), read-only.

    The same array for the same seed, run and world keys: kept by the process
    (least recently used dropped beyond :data:`WORLD_CACHE_BYTES`), since drawing
    it (a numpy generator per run, about 75 us) was 5 % of a figure 3-3 sweep."""
    global _worlds_bytes
    key = (sc.seed, int(run), sc.world_kind, sc.rows, sc.cols, sc.sets, sc.correlation_length)
    with _worlds_lock:
        labels = _worlds.get(key)
        if labels is not None:
            _worlds.move_to_end(key)
            return labels
    labels = draw_set_world(sc, world_rng(sc.seed, run))
    labels.flags.writeable = False
    with _worlds_lock:
        if key not in _worlds and labels.nbytes <= WORLD_CACHE_BYTES:
            _worlds[key] = labels
            _worlds_bytes += labels.nbytes
            while _worlds_bytes > WORLD_CACHE_BYTES:
                _worlds_bytes -= _worlds.popitem(last=False)[1].nbytes
    return labels


@dataclass(frozen=True)
class SetRuns:
    """The set worlds of a batch of runs: ``labels`` ``(R, H, W)``."""

    labels: np.ndarray
    sets: int
    p: float
    broadcast_kind: str

    def run(self, i: int) -> "SetRuns":
        """Run ``i`` of the batch alone (a batch of one)."""
        return SetRuns(self.labels[i:i + 1], self.sets, self.p, self.broadcast_kind)

    def sensor(self, run: int | None = None) -> SetSensor:
        """The set sensor of every agent of the batch (``run`` None; labels
        ``(R, 1, H, W)``) or of one run's agents (labels ``(H, W)``)."""
        labels = self.labels[:, None] if run is None else self.labels[run]
        return SetSensor(labels, self.sets, self.p)

    def broadcast(self, run: int | None = None):
        if self.broadcast_kind == "raw":
            return RawBroadcast()
        return SetBroadcast(self.labels[:, None] if run is None else self.labels[run], self.sets)

    def observe(self, tiles_r, tiles_c, on_map, heading, u_sense, depth: int) -> SetObservation:
        """What the agents see: ``tiles_*``, ``on_map``, ``u_sense[..., 0:2]`` ``(R, K, n)``."""
        H, W = self.labels.shape[-2:]
        run = np.arange(len(self.labels))[:, None, None]
        true_sets = self.labels[run, np.clip(tiles_r, 0, H - 1), np.clip(tiles_c, 0, W - 1)]
        observed = observe_sets(true_sets, self.sets, self.p, u_sense[..., 0], u_sense[..., 1])
        return SetObservation(np.where(on_map, observed, -1), depth)


@dataclass(frozen=True)
class DescriptorRuns:
    """A semantic world: one descriptor table for every run of the batch."""

    world: DescriptorWorld
    runs: int

    def run(self, i: int) -> "DescriptorRuns":
        return DescriptorRuns(self.world, 1)

    def sensor(self, run: int | None = None) -> DescriptorSensor:
        return DescriptorSensor(self.world)

    def broadcast(self, run: int | None = None):
        return RawBroadcast()

    def observe(self, tiles_r, tiles_c, on_map, heading, u_sense, depth: int) -> ViewObservation:
        """The camera sees each tile at the agent's heading (north-up for the free model)."""
        return ViewObservation(view_of(self.world, tiles_r, tiles_c, heading, u_sense[..., 0]), on_map, depth)


class SetWorldModel:
    """Set worlds drawn per run (or one fixed by ``world.seed``)."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self._fixed = None if sc.world_seed is None else draw_set_world(
            sc, np.random.default_rng(np.random.SeedSequence(sc.world_seed)))

    def runs(self, run_ids: np.ndarray) -> SetRuns:
        sc = self.sc
        if self._fixed is not None:
            labels = np.broadcast_to(self._fixed, (len(run_ids),) + self._fixed.shape)
        else:
            labels = np.stack([run_set_world(sc, r) for r in run_ids])
        return SetRuns(np.ascontiguousarray(labels), sc.sets, sc.p, sc.broadcast)


class DescriptorWorldModel:
    """A semantic map and its in-flight views (section 5.3)."""

    def __init__(self, world: DescriptorWorld):
        self.world = world

    def runs(self, run_ids: np.ndarray) -> DescriptorRuns:
        return DescriptorRuns(self.world, len(run_ids))


def uses_landcover(sc: Scenario) -> bool:
    """Whether a semantic scenario wants land-cover maps: ``sensing.descriptor = "landcover"``
    (the land-cover composition of each view) or ``landing.weights = "landcover"``."""
    return sc.descriptor == "landcover" or sc.landing_weights == "landcover"


def load_semantic_maps(sc: Scenario):
    """(map, [query maps]) of a semantic scenario."""
    landcover = uses_landcover(sc)
    if sc.semantic_map in DATASET_NAMES and not sc.semantic_queries:
        from massol.vision.datasets import longmont_maps

        clf = None
        if landcover:
            from massol.vision.landcover import LandcoverClassifier

            clf = LandcoverClassifier()
        world_map, queries = longmont_maps(sc.rows, sc.cols, classifier=clf, layout=sc.semantic_map)
    else:
        from massol.world.semantic_map import load_map

        world_map = load_map(sc.semantic_map)
        queries = [load_map(q) for q in sc.semantic_queries]
    if landcover:
        from massol.vision.spectral import CLASSES

        if any(tuple(m.categories) != CLASSES for m in [world_map, *queries]):
            raise ConfigError("sensing.descriptor / landing.weights = 'landcover' need maps built with "
                              "massol map build --classifier landcover")
    if (world_map.rows, world_map.cols) != (sc.rows, sc.cols):
        raise ConfigError(f"key 'world.rows'/'world.cols' say {sc.rows}x{sc.cols} but the map is "
                          f"{world_map.rows}x{world_map.cols}")
    return world_map, list(queries)


def descriptor_world(sc: Scenario) -> DescriptorWorld:
    """The precomputed descriptor sensor of a semantic scenario."""
    from massol.sensors.descriptor_world import build_descriptor_world

    world_map, queries = load_semantic_maps(sc)
    if sc.descriptor == "landcover":  # the land-cover composition: the probabilities of land-cover maps
        from dataclasses import replace

        sc = replace(sc, descriptor="probs")
    return build_descriptor_world(world_map, queries, sc.descriptor, sc.distance, sc.likelihood, sc.heading_aware,
                                  sc.tau, sc.ann_candidates, sc.sensor_outlier, sc.tau_fit)


def world_model(sc: Scenario):
    """The world model of a localization scenario."""
    if sc.world_kind == "semantic":
        return DescriptorWorldModel(descriptor_world(sc))
    return SetWorldModel(sc)
