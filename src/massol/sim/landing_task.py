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

import numpy as np

from massol.landing import sites as landing

from massol.sensors import sets as sensing
from massol.sim.scenario import Scenario


def landing_tables(sc: Scenario):
    """(satellite scores L (H, W), camera scores (N, V, 8), floor)."""
    from massol.sim.harness import load_semantic_maps

    world_map, queries = load_semantic_maps(sc)
    weights, _, _ = landing.load_weights(sc.landing_weights).vector(world_map.categories)
    L = landing.goodness(world_map.probs, weights)
    cam = np.stack([landing.goodness(q.heading_probs, weights) for q in queries], axis=2)  # (H, W, V, 8)
    cam = cam.reshape(sc.rows * sc.cols, len(queries), 8)
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(2**31,)))
    N = sc.rows * sc.cols
    draws = cam[np.arange(N)[None], rng.integers(0, cam.shape[1], (256, N)), rng.integers(0, 8, (256, N))]
    floor = float(np.mean(landing.normalized_distance(draws.reshape(256, sc.rows, sc.cols), L)))
    return L, cam, floor


def landing_chunk(sc: Scenario, run_ids: np.ndarray, tables) -> tuple[dict, dict, int]:
    from massol.sim.harness import start_flight, true_step

    L, cam, _ = tables
    R, K, T = len(run_ids), sc.agents, sc.steps
    H, W = sc.rows, sc.cols
    fl = start_flight(sc, run_ids)
    pos_r, pos_c, head = fl.pos_r, fl.pos_c, fl.head
    db = np.full((R, K, H, W), np.nan)
    V = cam.shape[1]
    for t in range(T):
        _, (pos_r, pos_c, head) = true_step(fl, pos_r, pos_c, head, t)
        depth = int(fl.schedule[t])
        sr, sc_, on_map = sensing.seen_tiles(H, W, pos_r, pos_c, head, depth)
        flat = np.clip(sr, 0, H - 1) * W + np.clip(sc_, 0, W - 1)
        variant = np.minimum((fl.sen_u[:, :, t, :sr.shape[-1], 0] * V).astype(np.int64), V - 1)
        scores = cam[flat, variant, np.broadcast_to(head[..., None], flat.shape)]
        db = landing.observe_scores(db, sr, sc_, scores, on_map)  # own observations overwrite
        if K > 1:
            own_score = scores[..., 0]  # broadcast: the score of the agent's current tile
            d_true = np.hypot(pos_r[:, :, None] - pos_r[:, None, :], pos_c[:, :, None] - pos_c[:, None, :])
            d_meas = d_true + (2.0 * fl.rng_u[:, :, t, :] - 1.0) * sc.epsilon
            for h in range(K):  # in agent order, so the first value wins deterministically
                received = (fl.drop_u[:, :, t, h] >= sc.drop_rate) & fl.tx[t, h] & (np.arange(K) != h)[None, :]
                db = landing.fill_from_broadcast(db, pos_r, pos_c, d_meas[:, :, h],
                                                 np.broadcast_to(own_score[:, h, None], (R, K)), sc.epsilon, received)
    per_agent = {"landing_distance": landing.normalized_distance(db, L),
                 "landing_coverage": np.isfinite(db).mean(axis=(-2, -1))}
    return per_agent, {}, 0
