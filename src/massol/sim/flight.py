"""The truth of a batch of flights: where the agents really are, what they report and who hears whom.

Everything here is the world's side of the simulation, shared by the
localization and landing experiments and by both engines: start states,
the guidance policy flying the true walk (inside the inner region of the
edge-free setup), odometry reports, the adjacent-sensing schedule, who
transmits when, true and measured ranges, and message loss.  Random numbers
come from :mod:`massol.sim.streams`, a block of steps at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from massol.agent.guidance import Guidance, Heard, guidance_policy
from massol.cooperation.ranging import Ranging, ranging_model
from massol.core import grid, motion
from massol.sensors import adjacent
from massol.sim.scenario import Scenario
from massol.sim.streams import DEFAULT_BLOCK, AgentStreams, StepDraws, StreamReads


def transmit_schedule(sc: Scenario) -> np.ndarray:
    """``(steps, agents)`` bool: does agent k transmit at step t.

    ``silent_agents`` (the highest agent indices) stop transmitting after
    ``silent_after`` of the flight; ``late_agents`` (the next highest) only
    start after ``join_after`` of it.
    """
    K, T = sc.agents, sc.steps
    tx = np.ones((T, K), dtype=bool)
    t = np.arange(T)[:, None]
    silent = np.arange(K) >= K - sc.silent_agents
    late = (np.arange(K) >= K - sc.silent_agents - sc.late_agents) & ~silent
    tx &= ~(silent[None, :] & (t >= sc.silent_after * T))
    tx &= ~(late[None, :] & (t < sc.join_after * T))
    return tx


def filter_ranging(sc: Scenario) -> Ranging:
    """The ranging model the agents' filters assume ([cooperation])."""
    return ranging_model(sc.ranging_noise, sc.epsilon, sc.sigma, sc.outlier)


def truth_ranging(sc: Scenario) -> Ranging:
    """The ranging noise the world really has ([truth]; each key absent: the model's)."""
    noise = sc.truth_ranging_noise or sc.ranging_noise
    epsilon = sc.epsilon if sc.truth_epsilon is None else sc.truth_epsilon
    sigma = sc.sigma if sc.truth_sigma is None else sc.truth_sigma
    return ranging_model(noise, epsilon, sigma, 0.0)


def misleading_beliefs(sc: Scenario, state: "TrueState") -> np.ndarray:
    """What a misleading agent claims: a belief ``(R, K, H, W, D)`` certain of
    the wrong tile half the map away from its true tile (row + H // 2, column
    + W // 2, wrapped), at its true heading.  It builds its broadcast from
    this belief (a set message of that tile's set, or a raw message that is
    that tile), so the lie is confident and consistent from step to step."""
    R, K = state.row.shape
    D = 1 if sc.motion == "free" else 8
    out = np.zeros((R, K, sc.rows, sc.cols, D))
    rr, kk = np.meshgrid(np.arange(R), np.arange(K), indexing="ij")
    out[rr, kk, (state.row + sc.rows // 2) % sc.rows, (state.col + sc.cols // 2) % sc.cols,
        np.minimum(state.heading, D - 1)] = 1.0
    return out


def map_goodness(sc: Scenario, sensor) -> np.ndarray:
    """Landing goodness of the agents' map, ``(..., H, W)`` in [0, 1], for the landing guidance.

    A semantic world: eq. 6.1 on the map's category probabilities with
    ``landing.weights``.  A set world has no categories: set ``s`` of ``M``
    stands in with goodness ``s / (M - 1)`` (a synthetic stand-in, stated in
    docs/guidance.md).  The map is the truth's too, so this is also each
    site's true goodness.
    """
    if sc.world_kind == "semantic":
        from massol.landing import sites
        from massol.sim.worlds import load_semantic_maps

        world_map, _ = load_semantic_maps(sc)
        weights, _, _ = sites.load_weights(sc.landing_weights).vector(world_map.categories)
        return sites.goodness(world_map.probs, weights)
    labels = np.asarray(sensor.labels, dtype=float)
    return labels / max(sc.sets - 1, 1)


def landing_outcome(sc: Scenario, flight: "Flight", goodness: np.ndarray) -> dict[str, np.ndarray]:
    """Per-agent landing outcome ``(R, K)`` at the end of a flight with the
    landing guidance: ``landing_site_distance`` (tiles from the true final
    tile to the site it committed to; NaN where it never localized),
    ``landing_site_goodness`` (that site's true goodness, NaN likewise) and
    ``landing_goodness`` (the true goodness of the tile it ends on).
    ``goodness`` ``(..., H, W)`` as :func:`map_goodness` gives it."""
    s = flight.state
    R, K = s.row.shape
    g = np.asarray(goodness, dtype=float)
    g = np.broadcast_to(g.reshape(g.shape[:-2] + (-1,)), (R, K, sc.rows * sc.cols))
    site = flight.site if flight.site is not None else np.full((R, K), -1)
    sr, scol = np.divmod(np.maximum(site, 0), sc.cols)
    have = site >= 0
    final = s.row * sc.cols + s.col
    return {
        "landing_site_distance": np.where(have, np.hypot(s.row - sr, s.col - scol), np.nan),
        "landing_site_goodness": np.where(have, np.take_along_axis(g, np.maximum(site, 0)[..., None], -1)[..., 0],
                                          np.nan),
        "landing_goodness": np.take_along_axis(g, final[..., None], -1)[..., 0],
    }


def scenario_guidance(sc: Scenario, model: motion.MotionModel, sensor) -> Guidance:
    """The scenario's ``[guidance]`` policy for agents with motion model ``model`` and
    sensor ``sensor`` (the simulator's truth and a live agent build it alike)."""
    return guidance_policy(sc.guidance, model, sensor, temperature=sc.guidance_temperature,
                           view_channel=sc.guidance_view_channel,
                           goodness=map_goodness(sc, sensor) if sc.guidance == "landing" else None,
                           threshold=sc.guidance_landing_threshold, steps=sc.steps)


@dataclass
class TrueState:
    """True positions ``(R, K)`` int: row, column, heading."""

    row: np.ndarray
    col: np.ndarray
    heading: np.ndarray


class Flight:
    """The true flights of a batch of runs (``run_ids``), step by step.

    ``block`` is how many steps of random numbers are drawn at once (results
    do not depend on it).
    """

    def __init__(self, sc: Scenario, run_ids: np.ndarray, guidance: Guidance | None = None,
                 block: int = DEFAULT_BLOCK, sensor=None):
        self.sc = sc
        self.run_ids = np.asarray(run_ids)
        self.model = motion.MotionModel(sc.rows, sc.cols, sc.motion, sc.moves)
        # The scenario's policy (``sensor``: the agents' sensor, which the information policies need)
        if guidance is None:
            guidance = scenario_guidance(sc, self.model, sensor)
        self.guidance = guidance
        self.site = None  # (R, K) flat tile of each agent's committed landing site, -1: none yet
        self.last_seen = None  # (R, K, J) slots of the last observation that gave a reading
        self.ranging = truth_ranging(sc)
        liars = min(sc.misleading_agents, sc.agents - 1)
        self.misleading = np.arange(sc.agents) >= sc.agents - liars  # (K,) the liars; never all of them
        self._dmax = grid.max_tile_distance(sc.rows, sc.cols)
        self.truth_legal = self.model.legal(grid.region_mask(sc.rows, sc.cols, sc.inner))
        self.schedule = adjacent.depth_schedule(sc.steps, sc.adjacent_depth, sc.adjacent_schedule)
        self.tx = transmit_schedule(sc)
        K = sc.agents
        # a flight shorter than a block draws only its own steps (the draws do not depend on the block)
        reads = StreamReads(odometry=sc.odometry_accuracy is not None, tiles_seen=1 + 3 * int(self.schedule.max(initial=0)),
                            outliers=sc.truth_outlier_rate > 0)
        self._streams = AgentStreams(sc.seed, self.run_ids, K, 1 + 3 * adjacent.MAX_ADJACENT_DEPTH,
                                     block=max(1, min(block, sc.steps)), read=reads)
        self._step, self._draws = -1, None
        r0, r1, c0, c1 = grid.inner_region(sc.rows, sc.cols, sc.inner)
        u = self._streams.start
        D = self.model.headings
        self.state = TrueState(
            row=r0 + np.minimum((u[..., 0] * (r1 - r0)).astype(np.int64), r1 - r0 - 1),
            col=c0 + np.minimum((u[..., 1] * (c1 - c0)).astype(np.int64), c1 - c0 - 1),
            heading=np.minimum((u[..., 2] * D).astype(np.int64), D - 1),
        )

    def draws(self, t: int) -> StepDraws:
        """Step ``t``'s random numbers (read once per step, in order)."""
        if t != self._step:
            self._draws, self._step = self._streams.at(t), t
        return self._draws

    def move(self, t: int, belief: np.ndarray | None = None, heard: Heard | None = None) -> np.ndarray:
        """Every agent flies the move its guidance chooses at step ``t`` from its
        belief ``(R, K, H, W, D)`` before the step's prediction and the messages
        it heard at step ``t - 1``; returns the moves ``(R, K)``."""
        s = self.state
        legal, u, depth = self.truth_legal[s.row, s.col, s.heading], self.draws(t).walk, int(self.schedule[t])
        if hasattr(self.guidance, "choose_committed"):  # the landing guidance: sites kept from step to step
            moves, self.site = self.guidance.choose_committed(legal, u, belief, depth=depth, heard=heard, step=t,
                                                              committed=self.site, seen=self.last_seen)
        else:
            moves = self.guidance.choose(legal, u, belief, depth=depth, heard=heard, step=t, seen=self.last_seen)
        row, col, heading = motion.apply_moves(self.model, s.row, s.col, s.heading, moves)
        self.state = TrueState(row, col, heading)
        return moves

    def odometry(self, moves: np.ndarray, t: int) -> np.ndarray | None:
        """Reported body-frame moves ``(R, K)`` (section 5.6), or None without odometry."""
        if self.sc.odometry_accuracy is None:
            return None
        u = self.draws(t).odometry
        return motion.report_odometry(moves, self.model.n_moves, self.sc.odometry_accuracy, u[..., 0], u[..., 1])

    def seen(self, t: int):
        """(depth, tiles_r, tiles_c, on_map ``(R, K, n)``, uniforms ``(R, K, n, 2)``) of step ``t``."""
        depth = int(self.schedule[t])
        s = self.state
        r, c, on_map = adjacent.seen_tiles(self.sc.rows, self.sc.cols, s.row, s.col, s.heading, depth)
        self.last_seen = on_map  # what the observation tells: which slots gave a reading (for the guidance)
        return depth, r, c, on_map, self.draws(t).sensing[:, :, :r.shape[-1]]

    def true_ranges(self) -> np.ndarray:
        """``(R, K, K)`` true distances between agents (tile units)."""
        s = self.state
        return np.hypot(s.row[:, :, None] - s.row[:, None, :], s.col[:, :, None] - s.col[:, None, :])

    def ranges(self, t: int) -> np.ndarray:
        """``(R, K, K)`` ranges measured by listener k to broadcaster h at step
        ``t``: the truth's ranging noise, and with probability
        ``truth.outlier_rate`` a garbage range uniform on [0, d_max]."""
        d = self.draws(t)
        measured = self.ranging.measure(self.true_ranges(), d.ranging)
        if self.sc.truth_outlier_rate > 0:
            measured = np.where(d.outlier < self.sc.truth_outlier_rate, d.outlier_value * self._dmax, measured)
        return measured

    def received(self, t: int) -> np.ndarray:
        """``(R, K, K)`` bool: listener k hears broadcaster h at step ``t``
        (h transmits, the message is not lost, h is not k)."""
        K = self.sc.agents
        return (self.draws(t).loss >= self.sc.drop_rate) & self.tx[t][None, None, :] & ~np.eye(K, dtype=bool)[None]
