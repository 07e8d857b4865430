"""The localization experiment (sections 3.6.2, 5.9): two engines, one step.

* ``batched``: every array carries leading axes ``(runs, agents)``; one
  step of the whole batch is a handful of array operations.
* ``online``: every run through :class:`massol.agent.Agent`, one agent and
  one step at a time, with the same random streams.

Both call the step functions of :mod:`massol.agent.steps` and score with
:class:`massol.sim.metrics.LocalizationMetrics`, so they compute the same
thing (the tests check the JSON is equal to 1e-9).

One step: every agent flies its guidance's move, predicts with its
odometry, senses (own tile plus adjacent tiles per the schedule), updates,
builds its message, then folds in the ring weights of every message it
received in one update (eq. 3.14); what is scored is the belief times this
step's range-alone factors (:func:`massol.agent.steps.position_belief`).  Messages are lost independently with
``drop_rate``; silent and late agents follow :func:`transmit_schedule`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.agent import steps
from massol.agent.agent import Agent
from massol.agent.guidance import Heard
from massol.cooperation.rings import ring_geometry
from massol.core.filter import tile_marginal, uniform_belief
from massol.sim.flight import Flight, filter_ranging, landing_outcome, misleading_beliefs
from massol.sim.metrics import LocalizationMetrics
from massol.sim.scenario import Scenario

ENGINES = ("batched", "online")


class ChunkResult(NamedTuple):
    """Per-agent metrics ``(R, K)``, per-step series averaged over the chunk,
    conflict count, (when recorded) a trace of run 0, and statistics pooled
    over agent-steps per run (``(R, ...)``, e.g. reliability bins)."""

    per_agent: dict
    series: dict
    conflicts: int
    trace: dict | None = None
    pooled: dict | None = None


def run_batched(sc: Scenario, run_ids: np.ndarray, world_model, ring_method: str = "auto",
                record: bool = False) -> ChunkResult:
    """All runs and agents of the chunk as leading array axes."""
    R, K, T = len(run_ids), sc.agents, sc.steps
    runs = world_model.runs(run_ids)
    sensor, broadcast = runs.sensor(), runs.broadcast()
    fl = Flight(sc, run_ids, sensor=sensor)
    model, D = fl.model, fl.model.headings
    geometry = ring_geometry(sc.rows, sc.cols)  # shared by every chunk of this process
    ranging = filter_ranging(sc)
    belief = uniform_belief((R, K) + model.shape)
    trust = np.full((R, K, K), sc.trust)  # listener k's trust in sender h
    views = getattr(sensor, "views", None)  # images the sensor can see, for counting repeats
    view_counts = np.zeros((R, K, views), dtype=np.int64) if views else None
    metrics = LocalizationMetrics(R, K, T, sc.rows, sc.cols, D)
    conflicts = 0
    recorded = {"belief": [], "position": [], "heading": []} if record else None
    heard = None  # the messages of the previous step, for the cooperative guidance
    for t in range(T):
        moves = fl.move(t, belief, heard)
        reported = fl.odometry(moves, t)
        depth, tr, tc, on_map, u = fl.seen(t)
        observation = runs.observe(tr, tc, on_map, fl.state.heading, u, depth)
        if view_counts is not None:
            observation, view_counts = steps.discount_repeats(observation, view_counts, sc.repeats)
        # the prediction with odometry, then the sensing update (one pass per run and agent)
        sensed = steps.predict_and_sense(belief, model, reported, sc.odometry_accuracy, sc.odometry_model, sensor,
                                         observation, sc.on_conflict)
        belief, conflicts = sensed.posterior, conflicts + int(sensed.conflict.sum())
        estimate = belief  # what is scored: the belief and this step's range-alone factors
        if K > 1:
            q = broadcast.tile_distribution(broadcast.build(belief, sensed.likelihood))  # (R, K, H, W)
            if fl.misleading.any():
                lies = misleading_beliefs(sc, fl.state)
                q[:, fl.misleading] = broadcast.tile_distribution(broadcast.build(lies, lies))[:, fl.misleading]
            distances = fl.ranges(t)
            heard = Heard(q, fl.received(t))
            rr, kk, hh = np.nonzero(heard.received)
            if len(rr):
                # every message in one pass each: ring, evidence, trust mixture, product per listener
                # the listeners' tile beliefs (with one heading the belief itself, no copy)
                tiles = belief[..., 0] if D == 1 else tile_marginal(belief)
                fused_rings = steps.received_rings(q.reshape((R * K,) + q.shape[2:]), distances[rr, kk, hh], ranging,
                                                   geometry, tiles.reshape((R * K,) + q.shape[2:]),
                                                   rr * K + kk, trust[rr, kk, hh], ring_method, source=rr * K + hh)
                trust[rr, kk, hh] = fused_rings.trust
                fused = steps.fuse_rings(belief, fused_rings.message.reshape((R, K) + q.shape[2:]), sc.on_conflict)
                belief, conflicts = fused.posterior, conflicts + int(fused.conflict.sum())
                estimate = steps.position_belief(belief, fused_rings.range.reshape((R, K) + q.shape[2:]))
            trust = steps.forget_trust(trust, sc.trust, sc.trust_forgetting)
        s = fl.state
        metrics.add(t, estimate, s.row, s.col, s.heading, fl.draws(t).tie)
        if record:
            recorded["belief"].append(estimate[0].sum(axis=-1))
            recorded["position"].append(np.stack([s.row[0], s.col[0]], axis=-1))
            recorded["heading"].append(s.heading[0].copy())
    trace = {k: np.stack(v) for k, v in recorded.items()} if record else None
    return ChunkResult(_with_landing(sc, fl, metrics.per_agent()), metrics.series, conflicts, trace, metrics.pooled())


def run_online(sc: Scenario, run_ids: np.ndarray, world_model, ring_method: str = "auto") -> ChunkResult:
    """Every run through :class:`Agent`, one agent and one step at a time."""
    K, T = sc.agents, sc.steps
    parts, pooled, series, conflicts = [], [], [], 0
    geometry = ring_geometry(sc.rows, sc.cols)  # shared by every chunk of this process
    for run in run_ids:
        world = world_model.runs(np.array([run]))
        # step-by-step draws: the same numbers as the batched blocks
        fl = Flight(sc, np.array([run]), block=1, sensor=world.sensor())
        agents = [Agent(fl.model, world.sensor(0), world.broadcast(0), filter_ranging(sc),
                        odometry_accuracy=sc.odometry_accuracy, odometry_model=sc.odometry_model,
                        trust=sc.trust, trust_forgetting=sc.trust_forgetting, repeats=sc.repeats,
                        on_conflict=sc.on_conflict,
                        ring_method=ring_method, geometry=geometry) for _ in range(K)]
        metrics = LocalizationMetrics(1, K, T, sc.rows, sc.cols, fl.model.headings)
        heard = None
        for t in range(T):
            moves = fl.move(t, np.stack([a.belief for a in agents])[None], heard)
            reported = fl.odometry(moves, t)
            depth, tr, tc, on_map, u = fl.seen(t)
            observation = world.observe(tr, tc, on_map, fl.state.heading, u, depth)
            for k, agent in enumerate(agents):
                agent.predict(None if reported is None else int(reported[0, k]))
                agent.observe(_one_agent(observation, k))
            if K > 1:
                messages = [agent.message() for agent in agents]
                if fl.misleading.any():
                    lies = misleading_beliefs(sc, fl.state)[0]
                    kind = world.broadcast(0)
                    messages = [kind.build(lies[h], lies[h]) if fl.misleading[h] else m for h, m in enumerate(messages)]
                distances, received = fl.ranges(t), fl.received(t)
                heard = Heard(np.stack([agents[0].broadcast.tile_distribution(m) for m in messages])[None], received)
                for k, agent in enumerate(agents):
                    for h in range(K):
                        if received[0, k, h]:
                            agent.receive(messages[h], distances[0, k, h], sender=h)
                    agent.fuse()
            s = fl.state
            metrics.add(t, np.stack([a.position_belief for a in agents])[None], s.row, s.col, s.heading, fl.draws(t).tie)
        parts.append(_with_landing(sc, fl, metrics.per_agent()))
        pooled.append(metrics.pooled())
        series.append(metrics.series)
        conflicts += sum(a.conflicts for a in agents)
    per_agent = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    mean_series = {name: np.mean([s[name] for s in series], axis=0) for name in series[0]}
    return ChunkResult(per_agent, mean_series, conflicts, None,
                       {name: np.concatenate([p[name] for p in pooled]) for name in pooled[0]})


def _with_landing(sc: Scenario, fl: Flight, per_agent: dict) -> dict:
    """``per_agent`` plus the landing outcome when the agents fly the landing guidance."""
    if sc.guidance == "landing":
        per_agent.update(landing_outcome(sc, fl, fl.guidance.goodness))
    return per_agent


def _one_agent(observation, k: int):
    """Agent ``k``'s part of a batch-of-one observation (array fields lose their ``(1, K)`` axes)."""
    return type(observation)(*(f[0, k] if isinstance(f, np.ndarray) else f for f in observation))
