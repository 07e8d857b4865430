"""Vectorised Monte Carlo harness (sections 3.6.2, 5.9).

Every run is a world (a new one per run unless ``world_seed`` fixes it), ``K``
agents taking random walks, and one filter per agent.  Runs are batched: the
belief array is ``(runs, agents, H, W, D)`` and every step is a handful of
array operations over the whole batch.

Randomness is reproducible per run and independent of batching: run ``r``'s
world comes from ``SeedSequence(seed, spawn_key=(r, 0))`` and agent ``k``'s
walk, odometry, sensing and listening noise from ``spawn_key=(r, 1 + k)``,
each drawn for the whole flight up front.  Agent ``k`` of run ``r`` therefore
flies the same path and sees the same sensor noise whatever the batch size,
the number of other agents or the value of ``p`` (common random numbers make
the comparisons between agent counts sharper).

One step: every agent moves (uniform over legal moves, inside the inner
region of the edge-free setup), predicts with its odometry, senses (own tile
plus adjacent tiles per the schedule), updates, broadcasts its message, then
folds in the ring weights of every message it received (eq. 3.14).  Messages
are lost independently with ``drop_rate``; ``silent_agents`` (the highest
agent indices) stop transmitting after ``silent_after`` of the flight, and
``late_agents`` (the next highest) only start transmitting after
``join_after`` of it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from massol.cooperation import rings as cooperation

from massol.core import grid

from massol.core import motion

from massol.sensors import descriptor_world as semantic_world

from massol.sensors import sets as sensing
from massol.sim.scenario import Scenario
from massol.core.filter import map_margin, uniform_belief, update_scaled
from massol.core.metrics import entropy_bits

# uniforms per agent per step: move, odometry ok, odometry which
_N_MOTION_U = 3
_N_SEEN = 1 + 3 * sensing.MAX_ADJACENT_DEPTH


@dataclass(frozen=True)
class SimulationResult:
    """Per-run metrics (each ``(runs,)``, averaged over agents and steps),
    per-agent metrics (``(runs, agents)``), per-step series averaged over runs
    and agents, and the number of filter updates that hit the conflict policy."""

    scenario: Scenario
    per_run: dict[str, np.ndarray]
    series: dict[str, np.ndarray] = field(default_factory=dict)
    per_agent: dict[str, np.ndarray] = field(default_factory=dict)
    conflicts: int = 0
    extras: dict = field(default_factory=dict)

    def summary(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        n = len(next(iter(self.per_run.values())))
        for name, values in self.per_run.items():
            finite = values[np.isfinite(values)]
            if len(finite) == 0:
                out[name] = None
                out[name + "_se"] = None
                continue
            out[name] = float(finite.mean())
            out[name + "_se"] = float(finite.std(ddof=1) / np.sqrt(len(finite))) if len(finite) > 1 else 0.0
        out["runs"] = n
        return out


def make_world(sc: Scenario, rng: np.random.Generator) -> np.ndarray:
    if sc.world_kind == "semantic":
        return np.zeros((sc.rows, sc.cols), dtype=np.int64)  # tiles are described by the semantic map, not sets
    if sc.world_kind == "homogeneous" or sc.sets == 1:
        return grid.homogeneous_world(sc.rows, sc.cols)
    if sc.world_kind == "uniform":
        return grid.uniform_world(sc.rows, sc.cols, sc.sets, rng)
    return grid.correlated_world(sc.rows, sc.cols, sc.sets, sc.correlation_length, rng)


def _run_streams(sc: Scenario, run_ids: np.ndarray):
    """Draw every random number of the given runs (the only per-run loop,
    outside the time loop)."""
    K, T = sc.agents, sc.steps
    worlds, starts, mot, sen, rng_u, rng_n, drop_u = [], [], [], [], [], [], []
    fixed = None
    if sc.world_seed is not None:
        fixed = make_world(sc, np.random.default_rng(np.random.SeedSequence(sc.world_seed)))
    for r in run_ids:
        if fixed is None:
            worlds.append(make_world(sc, np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(int(r), 0)))))
        else:
            worlds.append(fixed)
        a_start, a_mot, a_sen, a_ru, a_rn, a_drop = [], [], [], [], [], []
        for k in range(K):
            g = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(int(r), 1 + k)))
            a_start.append(g.random(3))
            a_mot.append(g.random((T, _N_MOTION_U)))
            a_sen.append(g.random((T, _N_SEEN, 2)))
            a_ru.append(g.random((T, K)))
            a_rn.append(g.standard_normal((T, K)))
            a_drop.append(g.random((T, K)))
        starts.append(a_start)
        mot.append(a_mot)
        sen.append(a_sen)
        rng_u.append(a_ru)
        rng_n.append(a_rn)
        drop_u.append(a_drop)
    return (np.stack(worlds), np.asarray(starts), np.asarray(mot), np.asarray(sen),
            np.asarray(rng_u), np.asarray(rng_n), np.asarray(drop_u))


def transmit_schedule(sc: Scenario) -> np.ndarray:
    """``(steps, agents)`` bool: does agent k transmit at step t."""
    K, T = sc.agents, sc.steps
    tx = np.ones((T, K), dtype=bool)
    t = np.arange(T)[:, None]
    silent = np.arange(K) >= K - sc.silent_agents
    late = (np.arange(K) >= K - sc.silent_agents - sc.late_agents) & ~silent
    tx &= ~(silent[None, :] & (t >= sc.silent_after * T))
    tx &= ~(late[None, :] & (t < sc.join_after * T))
    return tx


def simulate(
    sc: Scenario,
    chunk: int | None = None,
    progress: Callable[[int], None] | None = None,
    ring_method: str = "auto",
    workers: int = 1,
) -> SimulationResult:
    """Run ``sc.runs`` Monte Carlo runs of one scenario point.

    ``chunk`` bounds how many runs are batched at once (default: sized to keep
    the belief batch around 2 MB, cache-sized); ``workers`` processes share
    the chunks.  Results do not depend on either.  ``progress(n)`` is called
    with the number of run-steps just completed.
    """
    return simulate_many([sc], chunk=chunk, progress=progress, ring_method=ring_method, workers=workers)[0]


def default_chunk(sc: Scenario) -> int:
    states = sc.rows * sc.cols * sc.headings
    return int(max(1, min(sc.runs, 2.5e5 // (states * sc.agents))))


def simulate_many(
    scenarios: list[Scenario],
    chunk: int | None = None,
    progress: Callable[[int], None] | None = None,
    ring_method: str = "auto",
    workers: int | None = 1,
    engine: str = "batched",
) -> list[SimulationResult]:
    """Run several scenario points, their run chunks spread over ``workers``
    processes (joblib/loky; None = every core).  Per-run seeding makes the
    results independent of the worker count and of the chunking."""
    tasks = []
    for i, sc in enumerate(scenarios):
        size = chunk or default_chunk(sc)
        for start in range(0, sc.runs, size):
            tasks.append((i, np.arange(start, min(sc.runs, start + size))))
    n_workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    n_workers = min(n_workers, len(tasks))
    from massol.sim.landing_task import landing_chunk, landing_tables

    worlds = {i: (landing_tables(sc) if sc.task == "landing" else descriptor_world_for(sc))
              for i, sc in enumerate(scenarios) if sc.world_kind == "semantic"}

    calls = [(landing_chunk, (scenarios[i], ids, worlds[i])) if scenarios[i].task == "landing"
             else (_simulate_chunk, (scenarios[i], ids, ring_method, worlds.get(i))) for i, ids in tasks]
    if n_workers == 1:
        outputs = (f(*args) for f, args in calls)
    else:
        from joblib import Parallel, delayed

        outputs = Parallel(n_jobs=n_workers, return_as="generator")(delayed(f)(*args) for f, args in calls)
    collected: list[list] = [[] for _ in scenarios]
    for (i, ids), out in zip(tasks, outputs):
        collected[i].append(out)
        if progress is not None:
            progress(len(ids) * scenarios[i].steps)
    results = []
    for i, (sc, parts) in enumerate(zip(scenarios, collected)):
        names = list(parts[0][0])
        per_agent = {name: np.concatenate([p[0][name] for p in parts]) for name in names}
        series = {name: sum(p[1][name] * len(p[0][names[0]]) for p in parts) / sc.runs for name in parts[0][1]}
        extras = {"landing_distance_floor": worlds[i][2]} if sc.task == "landing" else {}
        results.append(SimulationResult(
            scenario=sc,
            per_run={name: _mean_over_agents(v) for name, v in per_agent.items()},
            series=series,
            per_agent=per_agent,
            conflicts=sum(p[2] for p in parts),
            extras=extras,
        ))
    return results


def load_semantic_maps(sc: Scenario):
    """(map, [query maps]) of a semantic scenario."""
    if sc.semantic_map == "longmont" and not sc.semantic_queries:
        from massol.vision.datasets import longmont_maps

        world_map, queries = longmont_maps(sc.rows, sc.cols)
    else:
        from massol.world.semantic_map import load_map

        world_map = load_map(sc.semantic_map)
        queries = [load_map(q) for q in sc.semantic_queries]
    if (world_map.rows, world_map.cols) != (sc.rows, sc.cols):
        from massol.sim.scenario import ConfigError

        raise ConfigError(f"key 'world.rows'/'world.cols' say {sc.rows}x{sc.cols} but the map is "
                          f"{world_map.rows}x{world_map.cols}")
    return world_map, list(queries)


def descriptor_world_for(sc: Scenario):
    """The precomputed descriptor sensor of a semantic scenario (cached per process)."""
    from massol.sensors.descriptor_world import build_descriptor_world

    key = (sc.semantic_map, sc.semantic_queries, sc.rows, sc.cols, sc.descriptor, sc.distance, sc.likelihood,
           sc.heading_aware, sc.tau, sc.ann_candidates)
    if key not in _WORLD_CACHE:
        world_map, queries = load_semantic_maps(sc)
        _WORLD_CACHE[key] = build_descriptor_world(world_map, queries, sc.descriptor, sc.distance,
                                                   sc.likelihood, sc.heading_aware, sc.tau, sc.ann_candidates)
    return _WORLD_CACHE[key]


_WORLD_CACHE: dict = {}


def trace(sc: Scenario, run: int = 0) -> dict[str, np.ndarray]:
    """One run step by step, for pictures: ``belief`` ``(steps, agents, H, W)``
    tile marginals, ``position`` ``(steps, agents, 2)`` true (row, col) and
    ``heading`` ``(steps, agents)``.  Same streams as run ``run`` of :func:`simulate`."""
    world = descriptor_world_for(sc) if sc.world_kind == "semantic" else None
    return _simulate_chunk(sc, np.array([run]), "auto", world, record=True)[3]


class Flight(NamedTuple):
    """Everything about the true flights of a batch of runs that does not
    depend on what the agents estimate: the model, the legal moves of the
    true walk (inside the inner region), every random stream, the adjacent
    schedule, who transmits when, and the starting states ``(R, K)``."""

    model: motion.MotionModel
    truth_legal: np.ndarray
    worlds: np.ndarray
    mot_u: np.ndarray
    sen_u: np.ndarray
    rng_u: np.ndarray
    rng_n: np.ndarray
    drop_u: np.ndarray
    schedule: np.ndarray
    tx: np.ndarray
    pos_r: np.ndarray
    pos_c: np.ndarray
    head: np.ndarray


def start_flight(sc: Scenario, run_ids: np.ndarray) -> Flight:
    model = motion.MotionModel(sc.rows, sc.cols, sc.motion, sc.moves)
    r0, r1, c0, c1 = grid.inner_region(sc.rows, sc.cols, sc.inner)
    worlds, starts, mot_u, sen_u, rng_u, rng_n, drop_u = _run_streams(sc, run_ids)
    D = model.headings
    return Flight(
        model=model, truth_legal=model.legal(grid.region_mask(sc.rows, sc.cols, sc.inner)), worlds=worlds,
        mot_u=mot_u, sen_u=sen_u, rng_u=rng_u, rng_n=rng_n, drop_u=drop_u,
        schedule=sensing.depth_schedule(sc.steps, sc.adjacent_depth, sc.adjacent_schedule), tx=transmit_schedule(sc),
        pos_r=r0 + np.minimum((starts[..., 0] * (r1 - r0)).astype(np.int64), r1 - r0 - 1),
        pos_c=c0 + np.minimum((starts[..., 1] * (c1 - c0)).astype(np.int64), c1 - c0 - 1),
        head=np.minimum((starts[..., 2] * D).astype(np.int64), D - 1),
    )


def true_step(fl: Flight, pos_r, pos_c, head, t: int):
    """Every walker takes a uniformly random legal move: (moves, new state)."""
    moves = motion.sample_moves(fl.truth_legal[pos_r, pos_c, head], fl.mot_u[:, :, t, 0])
    return moves, motion.apply_moves(fl.model, pos_r, pos_c, head, moves)


def _simulate_chunk(sc: Scenario, run_ids: np.ndarray, ring_method: str, descriptor_world=None, record: bool = False):
    R, K, T = len(run_ids), sc.agents, sc.steps
    H, W = sc.rows, sc.cols
    fl = start_flight(sc, run_ids)
    model, D = fl.model, fl.model.headings
    worlds, mot_u, sen_u, rng_u, rng_n, drop_u = fl.worlds, fl.mot_u, fl.sen_u, fl.rng_u, fl.rng_n, fl.drop_u
    schedule, tx = fl.schedule, fl.tx
    pos_r, pos_c, head = fl.pos_r, fl.pos_c, fl.head
    table = sensing.likelihood_table(worlds, sc.sets, sc.p)  # (R, M, H, W), max 1
    geometry = cooperation.RingGeometry(H, W)
    dmax = grid.max_tile_distance(H, W)
    run_ix = np.arange(R)[:, None]
    onehot = (worlds.reshape(R, H * W, 1) == np.arange(sc.sets)).astype(float)  # (R, N, M)
    sizes = onehot.sum(axis=1, keepdims=True)  # (R, 1, M)
    inv_sizes = np.divide(1.0, sizes, out=np.zeros_like(sizes), where=sizes > 0)

    belief = uniform_belief((R, K, H, W, D))
    h_max = np.log2(H * W * D)

    acc = {name: np.zeros((R, K)) for name in ("correct", "correct_tile", "distance", "heading", "margin", "margin_correct")}
    first = np.full((R, K), np.nan)
    series = {"fraction_correct": np.zeros(T), "distance_error": np.zeros(T), "map_confidence": np.zeros(T)}
    n_conf = 0
    recorded = {"belief": [], "position": [], "heading": []} if record else None

    for t in range(T):
        # --- truth moves and odometry --------------------------------------
        moves, (pos_r, pos_c, head) = true_step(fl, pos_r, pos_c, head, t)
        odo = None
        if sc.odometry_accuracy is not None:
            reported = motion.report_odometry(moves, model.n_moves, sc.odometry_accuracy, mot_u[:, :, t, 1], mot_u[:, :, t, 2])
            odo = motion.odometry_likelihood(reported, model.n_moves, sc.odometry_accuracy)
        belief = motion.predict(belief, model, odo)

        # --- own sensing -----------------------------------------------------
        depth = int(schedule[t])
        sr, sc_, on_map = sensing.seen_tiles(H, W, pos_r, pos_c, head, depth)
        n_seen = sr.shape[-1]
        u = sen_u[:, :, t, :n_seen]
        if descriptor_world is None:
            true_sets = worlds[run_ix[..., None], np.clip(sr, 0, H - 1), np.clip(sc_, 0, W - 1)]
            observed = sensing.observe_sets(true_sets, sc.sets, sc.p, u[..., 0], u[..., 1])
            observed = np.where(on_map, observed, -1)
            lik = sensing.observation_likelihood(table, observed, depth, D)
        else:  # the camera sees each tile at the agent's heading (north-up for the free model)
            maps, neutral = semantic_world.observe(descriptor_world, sr, sc_, on_map, head, u[..., 0])
            lik = sensing.combine_observations(maps, on_map, neutral, depth, D)
        res = update_scaled(belief, lik, sc.on_conflict)
        belief, n_conf = res.posterior, n_conf + int(res.conflict.sum())

        # --- cooperation (Algorithm 1) ----------------------------------------
        if K > 1:
            if sc.broadcast == "sets":
                # eq. 3.12 then 3.13 as two batched products with the (run, tile, set) one-hot
                set_probs = belief.sum(axis=-1).reshape(R, K, H * W) @ onehot
                q = (set_probs * inv_sizes) @ onehot.transpose(0, 2, 1)
                q = q.reshape(R, K, H, W)
            else:
                tile_lik = lik.sum(axis=-1)  # section 5.7: P(x | z) of the latest observation
                q = (tile_lik / tile_lik.sum(axis=(-2, -1), keepdims=True)).reshape(R, K, H, W)
            d_true = np.hypot(pos_r[:, :, None] - pos_r[:, None, :], pos_c[:, :, None] - pos_c[:, None, :])
            if sc.ranging_noise == "bounded":
                d_meas = d_true + (2.0 * rng_u[:, :, t, :] - 1.0) * sc.epsilon
            else:
                d_meas = d_true + sc.sigma * rng_n[:, :, t, :]
            valid = (drop_u[:, :, t, :] >= sc.drop_rate) & tx[t][None, None, :] & ~np.eye(K, dtype=bool)[None]
            rr, kk, hh = np.nonzero(valid)
            if len(rr):
                w = cooperation.ring_weights(
                    q.reshape(R * K, H, W), d_meas[rr, kk, hh], geometry, noise=sc.ranging_noise,
                    epsilon=sc.epsilon, sigma=sc.sigma, outlier=sc.outlier, method=ring_method,
                    source=rr * K + hh,
                )
                # eq. 3.14: the product of every received ring, each scaled to max one
                peak = w.max(axis=(-2, -1), keepdims=True)
                per_pair = np.ones((R, K, K, H, W))
                per_pair[rr, kk, hh] = w / np.where(peak > 0, peak, 1.0)
                res = update_scaled(belief, per_pair.prod(axis=2)[..., None], sc.on_conflict)
                belief, n_conf = res.posterior, n_conf + int(res.conflict.sum())

        # --- metrics (SPEC part 7) --------------------------------------------
        flat = belief.reshape(R, K, -1)
        est = np.argmax(flat, axis=-1)
        est_tile, est_head = np.divmod(est, D)
        est_r, est_c = np.divmod(est_tile, W)
        tile_ok = (est_r == pos_r) & (est_c == pos_c)
        ok = tile_ok & (est_head == head)
        dist = np.hypot(est_r - pos_r, est_c - pos_c) / dmax
        margin = map_margin(belief)
        acc["correct"] += ok
        acc["correct_tile"] += tile_ok
        acc["distance"] += dist
        if D > 1:
            acc["heading"] += grid.heading_error(est_head, head) / D
        acc["margin"] += margin
        acc["margin_correct"] += np.where(ok, margin, 0.0)
        first = np.where(np.isnan(first) & ok, t + 1, first)
        series["fraction_correct"][t] = ok.mean()
        series["distance_error"][t] = dist.mean()
        series["map_confidence"][t] = margin.mean()
        if record:
            recorded["belief"].append(belief[0].sum(axis=-1))
            recorded["position"].append(np.stack([pos_r[0], pos_c[0]], axis=-1))
            recorded["heading"].append(head[0].copy())

    entropy_final = entropy_bits(belief) / h_max if h_max > 0 else np.zeros((R, K))
    with np.errstate(invalid="ignore", divide="ignore"):
        margin_correct = acc["margin_correct"] / acc["correct"]
    per_agent = {
        "fraction_correct": acc["correct"] / T,
        "fraction_correct_tile": acc["correct_tile"] / T,
        "distance_error": acc["distance"] / T,
        "heading_error": acc["heading"] / T if D > 1 else np.full((R, K), np.nan),
        "steps_to_first_match": np.where(np.isnan(first), 1.0, first / T),
        "entropy_remaining": entropy_final,
        "map_confidence": acc["margin"] / T,
        "map_confidence_correct": margin_correct,
    }
    if record:
        return per_agent, series, n_conf, {k: np.stack(v) for k, v in recorded.items()}
    return per_agent, series, n_conf


def _mean_over_agents(v: np.ndarray) -> np.ndarray:
    """Mean over the agent axis ignoring NaN (undefined) entries; NaN where
    every agent is undefined."""
    n = np.isfinite(v).sum(axis=1)
    total = np.where(np.isfinite(v), v, 0.0).sum(axis=1)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)
