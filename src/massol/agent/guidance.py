"""Guidance: which move an agent flies next.

A guidance policy chooses a body-frame move index (a turn/advance of the
motion model, :mod:`massol.core.motion`) for every agent.  The dissertation's
agents take random walks (:class:`RandomWalk`, sections 3.6.2 and 5.9) and
name guidance as future work; the other policies fly to localize.

* ``information`` (:class:`InformationGain`): active Markov localization
  (Burgard, Fox and Thrun) with a one-step lookahead.  For every candidate
  move ``m`` the agent predicts its belief as if it flew ``m`` exactly,
  ``b_m = predict(b, m)`` (eq. 3.7 with an exact odometry likelihood,
  eq. 5.6 at accuracy 1), and scores the expected entropy of its belief
  after the next observation,

      E[H(X | Z)] ~= H(b_m) - sum_j I_j(b_m),

  where ``I_j`` is the mutual information between the state and the reading
  of the ``j``-th tile it will see (own tile first, then the adjacent tiles of
  the sensing schedule, section 5.8), under the sensor's reading channel
  (:class:`massol.sensors.base.ReadingChannel`).  The observations of the
  seen tiles are independent given the state, so the sum is an upper bound
  on their joint information (exact for the own tile alone); the joint
  information is also at most the belief's entropy, so the score is capped
  below at 0 (``capped``, third round: a planner's channel that credits more
  than the belief holds, the descriptor sensor's hard decision, otherwise
  ranks moves by how many uncertain tiles they show, docs/guidance.md).
  It flies the move with the lowest score; moves that would all settle the
  belief (score 0) are ties.
* ``cooperative`` (:class:`CooperativeInformation`): the same score minus
  the information the rings of the others' next messages would carry
  (eq. 3.13): for each agent heard at the previous step, the mutual
  information between the listener's tile after the move and the distance
  to that broadcaster, whose tile is distributed as its last message says
  (:meth:`MessageKind.tile_distribution`, eq. 3.13), with distances rounded
  to bins of at least one tile.  A move scores well where a ring would split
  the belief's modes.

What a policy may use: the agent's belief, its map (the sensor model), its
motion model and the messages it received; never the true state.  The
truth then applies the chosen move at the true state: when that move is
illegal there (off the map, or outside the inner region of the edge-free
setup) the agent flies a uniform legal move instead, an advancing one when
there is one (the map's edge as a geofence; a deterministic fallback, the
best-scored legal move, kept agents that face the edge blocked for tens of
steps).  Scores within ``tolerance`` (``TIE_TOLERANCE``, round-off; the
earlier ``NEAR_TIE`` = 0.05 nats is an option, docs/guidance.md) of the
best score are ties, broken by the walk's uniform draw (``StepDraws.walk``),
so both simulator engines choose the same move although their arithmetic
differs by round-off.

Seen-slot conditioning (:func:`planning_belief`; second round,
``seen_slots``, on by default): the information
policies plan on the belief conditioned on which slots of the agent's last
observation gave a reading (a seen tile off the map gives none).  The
filter deliberately ignores that (the sensor's neutral factor), but it
tells the planner where its views point: an agent whose views fell off
the map is near an edge, facing it, and turns back.  The conditioned
belief is used for the choice only, never carried forward.

Approximations, stated: one step of lookahead; the move is assumed flown
exactly (the filter itself still predicts with the scenario's odometry
model, and without odometry with the random-walk prior); a view of the
descriptor sensor is reduced to the map tile it matches best
(``guidance.view_channel = "hard"``) or read as the filter's own soft
likelihood (``"soft"``, :func:`soft_view_channel`); the others are assumed to stay
where their last message puts them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import NamedTuple, Protocol

import numpy as np
import scipy.fft
from scipy.special import logsumexp

from massol.core import motion
from massol.core.grid import HEADING_STEPS, N_HEADINGS, add_shifted
from massol.core.motion import MotionModel, sample_moves
from massol.sensors.adjacent import adjacent_offsets
from massol.sensors.base import ReadingChannel

GUIDANCE_POLICIES = ("random", "information", "cooperative", "landing")
VIEW_CHANNELS = ("hard", "soft")
LANDING_WEIGHTS = (0.7, 0.0, 0.3)  # eq. 3.8: goodness, surroundings, reachability (landing.sites.choose_site)
TIE_TOLERANCE = 1e-9  # nats: round-off (best_legal's default)
NEAR_TIE = 0.05  # nats: the information policies' ties before the seen-slot conditioning (docs/guidance.md)
MAX_DISTANCE_BINS = 32


class Heard(NamedTuple):
    """The messages an agent heard at the previous step.

    ``q`` ``(..., Kh, H, W)``: each broadcaster's tile distribution
    (:meth:`massol.cooperation.messages.MessageKind.tile_distribution`);
    ``received`` ``(..., K, Kh)`` bool: listener ``k`` heard broadcaster ``h``.
    """

    q: np.ndarray
    received: np.ndarray


class Guidance(Protocol):
    """A guidance policy."""

    name: str

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None, *, depth: int = 0,
               heard: Heard | None = None, step: int = 0, seen: np.ndarray | None = None) -> np.ndarray:
        """Move indices ``(..., K)`` from the legal moves ``(..., K, n_moves)``
        bool at the true state, uniforms ``u`` ``(..., K)`` (tie-breaking) and,
        for policies that use them, the agents' beliefs ``(..., K, H, W, D)``
        before the step's prediction, the adjacent-sensing depth of the
        coming observation, the messages heard at the previous step,
        the step index ``step`` (of the scenario's flight) and ``seen``
        ``(..., K, J)`` bool: which slots of each agent's last observation
        gave a reading (own tile first, then the adjacent tiles in
        :func:`~massol.sensors.adjacent.adjacent_offsets` order; False where
        the seen tile lay off the map), None when not known."""
        ...


@dataclass(frozen=True)
class RandomWalk:
    """Uniform over the legal moves (sections 3.6.2, 5.9)."""

    name: str = "random"

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None, *, depth: int = 0,
               heard: Heard | None = None, step: int = 0, seen: np.ndarray | None = None) -> np.ndarray:
        return sample_moves(legal, u)


def entropy_nats(p: np.ndarray, axis=-1) -> np.ndarray:
    """Shannon entropy in nats over ``axis`` (0 log 0 = 0; tiny negative round-off counts as 0)."""
    p = np.asarray(p, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return terms.sum(axis=axis)


def predict_moves(belief: np.ndarray, model: MotionModel) -> np.ndarray:
    """The belief after each candidate move flown exactly: ``(..., n_moves, H, W, D)``.

    Eq. 3.7 with the exact odometry likelihood of each move (eq. 5.6 at
    accuracy 1, :func:`massol.core.motion.predict`); a state where the move
    is illegal falls back to the uniform legal moves, as the filter does.
    """
    n = model.n_moves
    return motion.predict(np.asarray(belief, dtype=float)[..., None, :, :, :], model, np.eye(n))


def seen_mass(pred: np.ndarray, depth: int, channel_headings: int) -> np.ndarray:
    """Mass of the belief on the tile seen at each slot, ``(..., J, H * W, Dc)``.

    ``pred`` ``(..., H, W, D)``; slot ``j`` is the own tile (``j = 0``) or
    an adjacent tile of depth ``depth`` (:func:`massol.sensors.adjacent.adjacent_offsets`),
    ``J = 1 + 3 * depth``.  State ``(r, c, h)`` sees the tile
    ``(r, c) + offset_j(h)`` at camera heading ``h``; ``Dc = 1`` sums over
    headings, ``Dc = 8`` keeps them.  Mass whose seen tile is off the map is dropped.
    """
    *lead, H, W, D = pred.shape
    J = 1 + 3 * depth
    offsets = adjacent_offsets(depth) if depth > 0 else None
    out = np.zeros(tuple(lead) + (J, channel_headings, H, W))  # heading-major: contiguous slices
    heads = np.ascontiguousarray(np.moveaxis(pred, -1, -3))  # (..., D, H, W)
    for j in range(J):
        for h in range(D):
            dst = out[..., j, h if channel_headings > 1 else 0, :, :]
            dr, dc = (0, 0) if j == 0 else offsets[h, j - 1]
            add_shifted(dst, heads[..., h, :, :], int(dr), int(dc))
    return np.moveaxis(out, -3, -1).reshape(tuple(lead) + (J, H * W, channel_headings))


def reading_information(pred: np.ndarray, channel: ReadingChannel, depth: int) -> np.ndarray:
    """``I_j`` (nats) of each seen tile's reading about the state, summed over slots: ``(...,)``.

    ``pred`` ``(..., H, W, D)`` (normalised); ``channel`` as
    :class:`~massol.sensors.base.ReadingChannel` with leading axes that
    broadcast against ``pred``'s.  A hypothesis whose seen tile lies off
    the map reads uniformly (the filter gives it the neutral factor).
    ``I = H(Z) - H(Z | X)`` with ``P(z) = sum_x b(x) P(z | x)``.
    """
    D = pred.shape[-1]
    prob, ent = channel.prob, channel.entropy  # (..., T, Dc, Z), (..., T, Dc)
    Z = prob.shape[-1]
    if D == 1 and prob.shape[-2] > 1:  # heading-free motion: the camera looks north-up
        prob, ent = prob[..., :1, :], ent[..., :1]
    Dc = prob.shape[-2]
    mass = seen_mass(pred, depth, Dc)  # (..., J, T, Dc)
    *lead, J, T, _ = mass.shape
    flat = mass.reshape(tuple(lead) + (J, T * Dc))
    off = np.clip(pred.sum(axis=(-3, -2, -1))[..., None] - flat.sum(axis=-1), 0.0, None)  # (..., J)
    pz = flat @ prob.reshape(prob.shape[:-3] + (T * Dc, Z)) + off[..., None] / Z
    h_cond = (flat @ ent.reshape(ent.shape[:-2] + (T * Dc, 1)))[..., 0] + off * np.log(Z)
    return np.clip(entropy_nats(pz) - h_cond, 0.0, None).sum(axis=-1)


def expected_entropy(belief: np.ndarray, model: MotionModel, channel: ReadingChannel, depth: int = 0,
                     capped: bool = False):
    """One-step lookahead: expected posterior entropy (nats) of every move and
    the predicted beliefs, ``((..., n_moves), (..., n_moves, H, W, D))``.

    ``E[H] ~= H(b_m) - sum_j I_j(b_m)`` (module docstring); ``channel``'s
    leading axes broadcast against ``belief``'s leading axes.  ``capped``:
    at least 0 (the joint information of the readings is at most the
    belief's entropy, so the sum over slots is also capped at ``H(b_m)``).
    """
    pred = predict_moves(belief, model)
    chan = ReadingChannel(channel.prob[..., None, :, :, :], channel.entropy[..., None, :, :])  # a move axis
    score = entropy_nats(pred, axis=(-3, -2, -1)) - reading_information(pred, chan, depth)
    return (np.maximum(score, 0.0) if capped else score), pred


@lru_cache(maxsize=64)
def slots_on_map(rows: int, cols: int, headings: int, depth: int) -> np.ndarray:
    """``(J, H * W * D)`` bool: whether state ``(r, c, h)`` (flat, heading
    last) sees slot ``j`` on the map (own tile ``j = 0``, then the adjacent
    tiles of depth ``depth``, :func:`~massol.sensors.adjacent.adjacent_offsets`).
    Read-only (cached)."""
    J = 1 + 3 * depth
    if depth > 0 and headings != N_HEADINGS:
        raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
    r, c, h = np.meshgrid(np.arange(rows), np.arange(cols), np.arange(headings), indexing="ij")
    on = np.ones((J, rows, cols, headings), dtype=bool)
    if depth > 0:
        off = adjacent_offsets(depth)[h]  # (H, W, D, 3 * depth, 2)
        rr, cc = r[..., None] + off[..., 0], c[..., None] + off[..., 1]
        on[1:] = np.moveaxis((rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols), -1, 0)
    out = on.reshape(J, -1)
    out.setflags(write=False)
    return out


def planning_belief(belief: np.ndarray, seen: np.ndarray | None) -> np.ndarray:
    """The belief ``(..., H, W, D)`` conditioned on which slots of the last
    observation gave a reading, ``seen`` ``(..., J)`` bool (``J = 1 + 3 * depth``).

    An observation says which of its slots lay on the map (a seen tile off
    the map gives no reading); the filter deliberately ignores that (the
    sensor's neutral factor: the map's edge alone never localizes), but it
    tells the planner which way the agent's views point: an agent whose
    views fell off the map is near an edge, facing it.  Only the states
    whose slots lie on the map exactly where ``seen`` says keep their mass
    (a deterministic likelihood, used for planning only and never carried
    forward, so no evidence is counted twice in the estimate).  Where no
    state with mass agrees (which the filter's belief may allow after a
    conflict), the belief is returned as it is; None: as it is.
    """
    if seen is None:
        return belief
    belief = np.asarray(belief, dtype=float)
    *lead, H, W, D = belief.shape
    seen = np.asarray(seen, bool)
    on = slots_on_map(H, W, D, (seen.shape[-1] - 1) // 3)  # (J, N)
    agree = (on == seen[..., :, None]).all(axis=-2).reshape(seen.shape[:-1] + (H, W, D))
    kept = belief * agree
    total = kept.sum(axis=(-3, -2, -1), keepdims=True)
    ok = total > 1e-12 * belief.sum(axis=(-3, -2, -1), keepdims=True)
    return np.where(ok, kept / np.where(ok, total, 1.0), belief)


def best_legal(score: np.ndarray, legal: np.ndarray, u: np.ndarray, tolerance: float = TIE_TOLERANCE) -> np.ndarray:
    """The legal move with the lowest score ``(..., n_moves)``; scores within
    ``tolerance`` of the best are ties, chosen among by the uniforms ``u`` ``(...)``."""
    s = np.where(legal, score, np.inf)
    near = legal & (s <= s.min(axis=-1, keepdims=True) + tolerance)
    return sample_moves(near, u)


def advancing_moves(model: MotionModel) -> np.ndarray:
    """``(n_moves,)`` bool: the moves that leave the tile (new views)."""
    if model.kind == "free":
        return np.arange(model.n_moves) > 0  # move 0 stays
    return np.array([advance == 1 for _, advance in model.moves])


def choose_or_fall_back(score: np.ndarray, legal: np.ndarray, u: np.ndarray, tolerance: float = TIE_TOLERANCE,
                        advancing: np.ndarray | None = None) -> np.ndarray:
    """The move with the lowest score ``(..., n_moves)`` over every move (what
    the agent knows: its belief does not say where the map's edge is); where
    the truth forbids it (``legal`` ``(..., n_moves)`` bool at the true state)
    a uniform legal move instead, among the legal ``advancing`` moves
    ``(n_moves,)`` bool when there are any.

    The fallback is random, not the best-scored legal move: at a belief
    that barely changes (an agent facing the edge sees nothing new), the
    best legal move is the same every step (``stay``), and a deterministic
    fallback keeps the agent there, blocked, for tens of steps (the long
    tail of ``steps_to_first_match``, docs/guidance.md); an advancing move
    takes it to new views.  ``u`` ``(...)`` breaks ties or draws the
    fallback, never both.
    """
    legal = np.asarray(legal, bool)
    best = best_legal(score, np.ones_like(legal), u, tolerance)
    allowed = np.take_along_axis(legal, best[..., None], axis=-1)[..., 0]
    pool = legal
    if advancing is not None:
        onward = legal & np.asarray(advancing, bool)
        pool = np.where(onward.any(axis=-1, keepdims=True), onward, legal)
    return np.where(allowed, best, sample_moves(pool, u))


@dataclass(frozen=True)
class InformationGain:
    """Fly the move that minimises the expected entropy after the next
    observation (one-step lookahead; module docstring).

    ``model``: the agent's motion model; ``channel``: its sensor's reading
    channel (:meth:`SetSensor.reading_channel`, :meth:`DescriptorSensor.reading_channel`),
    with leading axes broadcasting against the beliefs' ``(..., K)``;
    ``capped``: the expected entropy is at least 0 (:func:`expected_entropy`;
    False: the second round's uncapped sum, kept by ``massol fly``);
    ``seen_slots``: plan on the belief conditioned on the last observation's
    slots (:func:`planning_belief`; False: the first round's plain belief).
    """

    model: MotionModel
    channel: ReadingChannel = field(repr=False)
    tolerance: float = TIE_TOLERANCE
    name: str = "information"
    capped: bool = True
    seen_slots: bool = True

    def scores(self, belief: np.ndarray, depth: int = 0, heard: Heard | None = None, step: int = 0) -> np.ndarray:
        """Expected posterior entropy (nats) of every move, ``(..., K, n_moves)``."""
        return expected_entropy(belief, self.model, self.channel, depth, self.capped)[0]

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None, *, depth: int = 0,
               heard: Heard | None = None, step: int = 0, seen: np.ndarray | None = None) -> np.ndarray:
        if belief is None:
            raise ValueError(f"guidance policy {self.name!r} needs the agents' beliefs")
        plan = planning_belief(belief, seen) if self.seen_slots else belief
        return choose_or_fall_back(self.scores(plan, depth, heard), legal, u,
                                   self.tolerance, advancing_moves(self.model))


@dataclass(frozen=True)
class CooperativeInformation(InformationGain):
    """:class:`InformationGain` minus the information of the rings to come
    from the agents heard at the previous step (module docstring)."""

    name: str = "cooperative"

    @cached_property
    def _distance_spectra(self) -> tuple[np.ndarray, tuple[int, int]]:
        """Spectra of the distance-bin indicators on the circular ``(2H-1, 2W-1)`` grid."""
        H, W = self.model.rows, self.model.cols
        dr = np.fft.ifftshift(np.arange(-(H - 1), H))
        dc = np.fft.ifftshift(np.arange(-(W - 1), W))
        dist = np.hypot(dr[:, None], dc[None, :])
        width = max(1.0, float(dist.max()) / MAX_DISTANCE_BINS)
        bins = np.rint(dist / width).astype(np.int64)
        kernels = (bins[None] == np.arange(bins.max() + 1)[:, None, None]).astype(float)
        shape = kernels.shape[-2:]
        return scipy.fft.rfft2(kernels), shape

    def distance_channel(self, q: np.ndarray) -> np.ndarray:
        """``A[..., b, x] = P(bin of |x - Y| = b)``, ``Y ~ q``: ``(..., B, H, W)``
        for tile distributions ``q`` ``(..., H, W)`` (a convolution, as eq. 3.13's ring)."""
        spectra, shape = self._distance_spectra
        H, W = q.shape[-2:]
        conv = scipy.fft.irfft2(scipy.fft.rfft2(q, s=shape)[..., None, :, :] * spectra, s=shape)
        return np.clip(conv[..., :H, :W], 0.0, None)

    def ring_information(self, pred: np.ndarray, heard: Heard) -> np.ndarray:
        """Nats the heard broadcasters' next rings tell each listener about its
        tile after each move, summed over broadcasters: ``(..., K, n_moves)``.

        ``pred`` ``(..., K, n_moves, H, W, D)``; ``I = H(B) - H(B | X)`` per broadcaster.
        """
        *lead, K, n, H, W, D = pred.shape
        tiles = pred.sum(axis=-1).reshape(tuple(lead) + (1, K * n, H * W))
        A = self.distance_channel(np.asarray(heard.q, dtype=float))  # (..., Kh, B, H, W)
        A = A.reshape(A.shape[:-2] + (H * W,))
        pb = tiles @ np.swapaxes(A, -1, -2)  # (..., Kh, K * n, B)
        h_cond = (tiles @ entropy_nats(A, axis=-2)[..., None])[..., 0]  # (..., Kh, K * n)
        info = np.clip(entropy_nats(pb) - h_cond, 0.0, None)
        info = np.moveaxis(info.reshape(info.shape[:-1] + (K, n)), -3, -1)  # (..., K, n, Kh)
        return (info * np.asarray(heard.received, bool)[..., None, :]).sum(axis=-1)

    def scores(self, belief: np.ndarray, depth: int = 0, heard: Heard | None = None, step: int = 0) -> np.ndarray:
        own, pred = expected_entropy(belief, self.model, self.channel, depth, self.capped)
        if heard is None or not np.asarray(heard.received).any():
            return own
        return own - self.ring_information(pred, heard)


def tempered(channel: ReadingChannel, temperature: float) -> ReadingChannel:
    """Each row of ``channel`` raised to ``temperature`` and renormalised over readings."""
    if temperature == 1.0:
        return channel
    with np.errstate(divide="ignore"):
        logp = temperature * np.log(channel.prob)
    return ReadingChannel.of(np.exp(logp - logsumexp(logp, axis=-1, keepdims=True)))


def soft_view_channel(table: np.ndarray, temperature: float = 1.0) -> ReadingChannel:
    """The view table (``(N, V, 8, H, W, Dm)`` log-likelihoods, :class:`DescriptorWorld`)
    as the filter itself reads it: the reading of a view is a tile drawn from
    the posterior the filter would hold after that view alone (uniform prior,
    eq. 5.2's likelihood raised to ``temperature``), in-flight variants equally
    likely: ``P(z | seen tile, camera heading)`` ``(N, 8, N)``.

    Unlike the hard decision (the best-matching tile), this channel is only
    as informative as the filter's likelihood is sharp: a view whose
    likelihood is flat tells the planner nothing, however distinct its best match.
    """
    table = np.asarray(table, dtype=float)
    N, V, C = table.shape[:3]
    flat = temperature * table.reshape(N, V, C, -1)
    post = np.exp(flat - logsumexp(flat, axis=-1, keepdims=True)).reshape(N, V, C, N, -1).sum(axis=-1)
    return ReadingChannel.of(post.mean(axis=1))


def planning_channel(sensor, temperature: float = 1.0, view_channel: str = "hard") -> ReadingChannel:
    """The reading channel the policies plan with.

    A set sensor: its confusion channel (eq. 4.2), rows raised to
    ``temperature`` (``(0, 1]``; below 1 the planner trusts the sensor less
    than the filter does).  A descriptor (view-table) sensor: the hard
    decision (``view_channel = "hard"``, :meth:`DescriptorSensor.reading_channel`;
    ``temperature`` does not apply) or :func:`soft_view_channel` at ``temperature``.
    """
    if not 0 < temperature <= 1:
        raise ValueError(f"the guidance temperature must lie in (0, 1], got {temperature}")
    if view_channel not in VIEW_CHANNELS:
        raise ValueError(f"the guidance view channel must be one of {VIEW_CHANNELS}, got {view_channel!r}")
    world = getattr(sensor, "world", None)
    table = getattr(world, "log_likelihood", None)
    if table is not None and np.ndim(table) == 6:
        return soft_view_channel(table, temperature) if view_channel == "soft" else sensor.reading_channel()
    return tempered(sensor.reading_channel(), temperature)


@dataclass(frozen=True)
class LandingAware:
    """Fly to localize, then to land: :attr:`seek` (information seeking)
    while the agent's MAP tile has probability below ``threshold``; from
    then on, head for the best reachable site of its map.

    The site (eq. 3.8 with ``w = LANDING_WEIGHTS``, reachability ``D_y`` of
    eq. 3.9 from the MAP tile) is chosen from the agent's
    belief when it first passes the threshold, and kept (the agent commits
    to it, :meth:`choose_committed`): ``goodness`` ``(..., K or 1, H, W)`` of its map (broadcasting
    against the beliefs' leading axes), glide distance ``d_go`` = the steps
    left in the flight (an agent advances at most one tile a step), and a
    site must lie within it.  The move is the one that brings the MAP state
    (tile and its likeliest heading) nearest the site, counting where the
    next straight advance would take it (so that it turns toward a site
    behind it); moves illegal at the MAP state are not planned.
    """

    seek: InformationGain
    goodness: np.ndarray = field(repr=False)
    threshold: float = 0.5
    steps: int = 1
    name: str = "landing"

    @property
    def model(self) -> MotionModel:
        return self.seek.model

    def sites(self, belief: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
        """``(site, localized)`` ``(..., K)``: the flat index of each agent's
        chosen site (-1 while not localized) and whether P(MAP tile) reached
        ``threshold``; ``belief`` ``(..., K, H, W, D)``."""
        *lead, K, H, W, D = belief.shape
        tiles = belief.sum(axis=-1).reshape(tuple(lead) + (K, H * W))
        own = tiles.argmax(axis=-1)
        localized = np.take_along_axis(tiles, own[..., None], axis=-1)[..., 0] >= self.threshold
        r0, c0 = np.divmod(own, W)
        rr, cc = np.divmod(np.arange(H * W), W)
        dist = np.hypot(rr - r0[..., None], cc - c0[..., None])  # (..., K, H * W) tiles
        d_go = max(float(self.steps - step - 1), 1e-9)
        reach = d_go / (dist + d_go)  # eq. 3.9, one agent
        g = np.asarray(self.goodness, dtype=float)
        g = g.reshape(g.shape[:-2] + (H * W,))
        w = LANDING_WEIGHTS
        G = np.where(dist <= d_go, w[0] * g + w[2] * reach, -np.inf)  # eq. 3.8 (w2 = 0: no surroundings)
        site = G.argmax(axis=-1)
        return np.where(localized, site, -1), localized

    def approach(self, belief: np.ndarray, site: np.ndarray) -> np.ndarray:
        """Distance score (tiles) of every move toward ``site`` ``(..., K)`` from
        the MAP state: ``(..., K, n_moves)``; inf where illegal at the MAP state."""
        *lead, K, H, W, D = belief.shape
        flat = belief.reshape(tuple(lead) + (K, H * W * D))
        state = flat.argmax(axis=-1)
        tile, heading = np.divmod(state, D)
        r, c = np.divmod(tile, W)
        n = self.model.n_moves
        moves = np.arange(n)
        r1, c1, h1 = motion.apply_moves(self.model, r[..., None], c[..., None], heading[..., None], moves)
        sr, sc = np.divmod(np.maximum(site, 0), W)
        sr, sc = sr[..., None], sc[..., None]
        near = np.hypot(r1 - sr, c1 - sc)
        if self.model.kind == "free":
            ahead = near
        else:
            ahead = np.hypot(r1 + HEADING_STEPS[h1, 0] - sr, c1 + HEADING_STEPS[h1, 1] - sc)
        legal = self.model.legal_table[r[..., None], c[..., None], heading[..., None], moves]
        return np.where(legal, near + ahead, np.inf)

    def choose(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None = None, *, depth: int = 0,
               heard: Heard | None = None, step: int = 0, seen: np.ndarray | None = None) -> np.ndarray:
        return self.choose_committed(legal, u, belief, depth=depth, heard=heard, step=step, seen=seen)[0]

    def choose_committed(self, legal: np.ndarray, u: np.ndarray, belief: np.ndarray | None, *, depth: int = 0,
                         heard: Heard | None = None, step: int = 0, committed: np.ndarray | None = None,
                         seen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(moves, sites)`` ``(..., K)``: an agent keeps the site it committed
        to (``committed`` ``(..., K)``, -1: none yet) and commits to one the
        first step it is localized; it heads for its site from then on."""
        if belief is None:
            raise ValueError(f"guidance policy {self.name!r} needs the agents' beliefs")
        fresh, _ = self.sites(belief, step)
        site = fresh if committed is None else np.where(committed >= 0, committed, fresh)
        score = self.seek.scores(planning_belief(belief, seen) if self.seek.seen_slots else belief, depth, heard)
        going = site >= 0
        if going.any():
            score = np.where(going[..., None], self.approach(belief, site), score)
        return choose_or_fall_back(score, legal, u, self.seek.tolerance, advancing_moves(self.model)), site


def guidance_policy(name: str, model: MotionModel | None = None, sensor=None, *, temperature: float = 1.0,
                    view_channel: str = "hard", goodness: np.ndarray | None = None, threshold: float = 0.5,
                    steps: int = 1, capped: bool = True, seen_slots: bool = True) -> Guidance:
    """The guidance policy called ``name``; ``information``, ``cooperative``
    and ``landing`` need the agents' motion model and sensor (one with
    ``reading_channel()``; :func:`planning_channel` with ``temperature`` and
    ``view_channel``); ``landing`` also the goodness ``(..., H, W)`` of the
    agents' map, the localization ``threshold`` and the flight's ``steps``;
    ``capped``, ``seen_slots``: :class:`InformationGain`'s."""
    if name == "random":
        return RandomWalk()
    if name not in GUIDANCE_POLICIES:
        raise ValueError(f"guidance policy must be one of {GUIDANCE_POLICIES}, got {name!r}")
    if model is None or sensor is None:
        raise ValueError(f"guidance policy {name!r} needs the agents' motion model and sensor")
    if not hasattr(sensor, "reading_channel"):
        raise ValueError(f"guidance policy {name!r} needs a sensor with a reading channel "
                         f"(the set or view-table sensor), got {type(sensor).__name__}")
    channel = planning_channel(sensor, temperature, view_channel)
    if name == "landing":
        if goodness is None:
            raise ValueError("guidance policy 'landing' needs the goodness of the agents' map")
        seek = InformationGain(model, channel, capped=capped, seen_slots=seen_slots)
        return LandingAware(seek, np.asarray(goodness, dtype=float), threshold, steps)
    cls = InformationGain if name == "information" else CooperativeInformation
    return cls(model, channel, capped=capped, seen_slots=seen_slots)
