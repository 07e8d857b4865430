"""The chapter-6 experiment (section 6.3.2): landing scores without a map, shared by Algorithm 2.

Agents fly random walks over the real imagery of a semantic world (the
satellite map gives the baseline scores ``L``; in-flight query images give
what agents see), see their own tile and the adjacent tiles of the
descending schedule (section 5.8), score what they see with eq. 6.1, keep
their own database (own observations overwrite), broadcast the score of
their current tile (one number) and fill unscored tiles at the measured
range from others' broadcasts (first value wins).  At the end of the flight
each agent's database is compared with ``L`` by eq. 6.2.

``landing_distance_floor`` is the theoretical minimum: eq. 6.2 between the
camera scores of every tile (each tile seen once, a random query variant and
heading, averaged over 256 draws) and the satellite scores.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.landing import sites as landing
from massol.sim.flight import Flight
from massol.sim.localization import ChunkResult
from massol.sim.scenario import Scenario
from massol.sim.worlds import load_semantic_maps


class LandingTables(NamedTuple):
    """Satellite scores ``L`` ``(H, W)``, camera scores ``(N, V, 8)`` and the eq. 6.2 floor."""

    satellite: np.ndarray
    camera: np.ndarray
    floor: float


def landing_tables(sc: Scenario) -> LandingTables:
    """Score the map and the in-flight views with the scenario's weight table (eq. 6.1)."""
    world_map, queries = load_semantic_maps(sc)
    weights, _, _ = landing.load_weights(sc.landing_weights).vector(world_map.categories)
    L = landing.goodness(world_map.probs, weights)
    cam = np.stack([landing.goodness(q.heading_probs, weights) for q in queries], axis=2)  # (H, W, V, 8)
    cam = cam.reshape(sc.rows * sc.cols, len(queries), 8)
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(2**31,)))
    N = sc.rows * sc.cols
    draws = cam[np.arange(N)[None], rng.integers(0, cam.shape[1], (256, N)), rng.integers(0, 8, (256, N))]
    floor = float(np.mean(landing.normalized_distance(draws.reshape(256, sc.rows, sc.cols), L)))
    return LandingTables(L, cam, floor)


def run_landing(sc: Scenario, run_ids: np.ndarray, tables: LandingTables) -> ChunkResult:
    """Algorithm 2 for a chunk of runs (batched over runs and agents)."""
    L, cam = tables.satellite, tables.camera
    R, K, T = len(run_ids), sc.agents, sc.steps
    H, W = sc.rows, sc.cols
    fl = Flight(sc, run_ids)
    db = np.full((R, K, H, W), np.nan)
    V = cam.shape[1]
    for t in range(T):
        fl.move(t)
        _, sr, sc_, on_map, u = fl.seen(t)
        s = fl.state
        flat = np.clip(sr, 0, H - 1) * W + np.clip(sc_, 0, W - 1)
        variant = np.minimum((u[..., 0] * V).astype(np.int64), V - 1)
        scores = cam[flat, variant, np.broadcast_to(s.heading[..., None], flat.shape)]
        db = landing.observe_scores(db, sr, sc_, scores, on_map)  # own observations overwrite
        if K > 1:
            own_score = scores[..., 0]  # broadcast: the score of the agent's current tile
            d_meas = fl.ranges(t)
            received = fl.received(t)
            for h in range(K):  # in agent order, so the first value wins deterministically
                db = landing.fill_from_broadcast(db, s.row, s.col, d_meas[:, :, h],
                                                 np.broadcast_to(own_score[:, h, None], (R, K)), sc.epsilon,
                                                 received[:, :, h])
    per_agent = {"landing_distance": landing.normalized_distance(db, L),
                 "landing_coverage": np.isfinite(db).mean(axis=(-2, -1))}
    return ChunkResult(per_agent, {}, 0)
