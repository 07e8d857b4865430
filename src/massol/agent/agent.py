"""One agent's online estimator: the belief over tile x heading and its step.

:class:`Agent` is what runs on a parafoil (or as one process of a live
swarm): it predicts with its odometry, updates on each observation, builds
its broadcast, and folds in every message it hears with the range its radio
measured.  Each method calls the batched step functions of
:mod:`massol.agent.steps` with no leading axes, so the agent computes
exactly what the simulator computes for it.

Messages received during a step are buffered and fused together in one
update (eq. 3.14) by :meth:`Agent.fuse`, which :meth:`Agent.predict` and
:meth:`Agent.estimate` call first when messages are pending.  A received
ring is used in two parts (:func:`massol.agent.steps.ring_factors`): what
the message says is folded into the filter's belief; what the range alone
says about the map's geometry is the same constraint every step, so each
sender's latest one multiplies the belief only when it is read
(:attr:`Agent.position_belief`, :meth:`Agent.estimate`) and is dropped when
the agent moves: counted once, never accumulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from massol.agent import steps
from massol.cooperation.messages import Message, MessageKind
from massol.cooperation.ranging import Ranging
from massol.cooperation.rings import RingGeometry
from massol.core.filter import (CONFLICT_POLICIES, check_belief, credible_tiles, map_state, tile_marginal,
                                uniform_belief)
from massol.core.motion import MotionModel


@dataclass(frozen=True)
class Estimate:
    """An agent's position estimate.

    ``row``, ``col``, ``heading``: the MAP state (0-based; heading 0..7 =
    N..NW, 0 for the heading-free model); ``probability``: its posterior
    probability; ``tile_probability``: the MAP tile's marginal;
    ``credible_tiles`` ``(H, W)`` bool: the smallest set of tiles holding at
    least ``credible_mass`` of the belief.
    """

    row: int
    col: int
    heading: int
    probability: float
    tile_probability: float
    credible_tiles: np.ndarray
    credible_mass: float

    @property
    def credible_size(self) -> int:
        """Number of tiles in the credible set."""
        return int(self.credible_tiles.sum())


class Agent:
    """One agent's estimator (Algorithm 1).

    Parameters
    ----------
    motion : MotionModel
        The grid and the motion model (free or nonholonomic).
    sensor : a sensor model (:class:`massol.sensors.base.Sensor`) whose
        ``log_likelihood(observation, D)`` explains what :meth:`observe` is given.
    broadcast : a message kind (:class:`massol.cooperation.messages.SetBroadcast`
        or ``RawBroadcast``), the same for every agent of the swarm.
    ranging : the ranging model of the filter
        (:class:`massol.cooperation.ranging.BoundedRanging` or ``GaussianRanging``).
    odometry_accuracy : float in (0, 1] or None
        Accuracy of the body-frame odometry reports given to :meth:`predict`.
    odometry_model : {"reweight", "exact"}
        Section 5.6's reweighted transition, or full Bayes with the report as evidence.
    trust, trust_forgetting : float
        Prior probability that a sender is honest, and how fast trust returns
        to it per step (:func:`massol.agent.steps.trusted_evidence`).
    repeats : {"once", "harmonic", "full"}
        How an image the agent has seen before counts (sensors whose
        observations name their image, :func:`massol.agent.steps.discount_repeats`).
    on_conflict : {"reset", "keep", "raise"}
        The filter's conflict policy (:mod:`massol.core.filter`).
    ring_method : ring-weight method (:func:`massol.cooperation.rings.ring_weights`).
    belief : optional starting belief ``(H, W, D)``; uniform by default.
    """

    def __init__(self, motion: MotionModel, sensor, broadcast: MessageKind, ranging: Ranging, *,
                 odometry_accuracy: float | None = None, odometry_model: str = "reweight",
                 trust: float = 0.99, trust_forgetting: float = 0.05, repeats: str = "once",
                 on_conflict: str = "reset", ring_method: str = "auto",
                 belief: np.ndarray | None = None, geometry: RingGeometry | None = None):
        if on_conflict not in CONFLICT_POLICIES:
            raise ValueError(f"on_conflict must be one of {CONFLICT_POLICIES}, got {on_conflict!r}")
        if (sensor.rows, sensor.cols) != (motion.rows, motion.cols):
            raise ValueError(f"the sensor's map is {sensor.rows}x{sensor.cols}, the motion model's "
                             f"{motion.rows}x{motion.cols}")
        self.motion = motion
        self.sensor = sensor
        self.broadcast = broadcast
        self.ranging = ranging
        self.odometry_accuracy = odometry_accuracy
        if odometry_model not in ("reweight", "exact"):
            raise ValueError(f"odometry_model must be 'reweight' or 'exact', got {odometry_model!r}")
        self.odometry_model = odometry_model
        self.on_conflict = on_conflict
        self.ring_method = ring_method
        self.geometry = geometry if geometry is not None else RingGeometry(motion.rows, motion.cols)
        if belief is None:
            self._belief = uniform_belief(motion.shape)
        else:
            b = check_belief(belief)
            if b.shape != motion.shape:
                raise ValueError(f"belief has shape {b.shape}, the motion model needs {motion.shape}")
            self._belief = b.copy()
        self._last_likelihood: np.ndarray | None = None
        if not 0 < trust <= 1 or not 0 <= trust_forgetting <= 1:
            raise ValueError(f"trust must lie in (0, 1] and trust_forgetting in [0, 1], got {trust}, {trust_forgetting}")
        self.trust_prior = float(trust)
        self.trust_forgetting = float(trust_forgetting)
        self.trust: dict = {}  # sender id -> probability that it is honest
        if repeats not in steps.REPEAT_RULES:
            raise ValueError(f"repeats must be one of {steps.REPEAT_RULES}, got {repeats!r}")
        self.repeats = repeats
        views = getattr(sensor, "views", None)
        self._view_counts = np.zeros(views, dtype=np.int64) if views else None
        self._inbox: list[tuple[np.ndarray, float, object]] = []
        self._ranges: dict = {}  # sender -> its latest range-alone factor (H, W) of this step
        self.conflicts = 0

    @property
    def belief(self) -> np.ndarray:
        """The current belief ``(H, W, D)`` (read-only view; pending messages not yet fused)."""
        view = self._belief.view()
        view.flags.writeable = False
        return view

    @property
    def position_belief(self) -> np.ndarray:
        """The belief :meth:`estimate` reads ``(H, W, D)``: :attr:`belief` times
        the latest range-alone factor of each sender heard since the last
        move (:func:`massol.agent.steps.position_belief`; pending messages not
        yet fused)."""
        if not self._ranges:
            return self.belief
        product = np.ones(self._belief.shape[:-1])
        for factor in self._ranges.values():  # in arrival order, as the simulator multiplies them
            product = product * factor
        return steps.position_belief(self._belief, product)

    def predict(self, odometry: int | None = None, odometry_weights: np.ndarray | None = None) -> None:
        """Move the belief by the motion model (eq. 3.7); ``odometry`` is the
        reported body-frame move index (section 5.6), or None for none;
        ``odometry_weights`` ``(n_moves,)``, when given, is ``P(m_obs | m)``
        itself and replaces ``odometry`` (:func:`steps.predict`).
        The ranges heard before the move no longer constrain the position."""
        self.fuse()
        self._ranges = {}
        self.trust = {h: float(steps.forget_trust(np.float64(v), self.trust_prior, self.trust_forgetting))
                      for h, v in self.trust.items()}
        report = None if odometry is None else np.asarray(odometry)
        self._belief = steps.predict(self._belief, self.motion, report, self.odometry_accuracy, self.odometry_model,
                                     odometry_weights)

    def observe(self, observation) -> None:
        """Update on one observation of this agent's sensor (eq. 3.6); an image
        seen before counts as the ``repeats`` rule says."""
        if self._view_counts is not None and hasattr(observation, "view"):
            observation, self._view_counts = steps.discount_repeats(observation, self._view_counts, self.repeats)
        res = steps.sense(self._belief, self.sensor, observation, self.on_conflict)
        self._belief = res.posterior
        self._last_likelihood = res.likelihood
        self.conflicts += int(res.conflict)

    def message(self) -> Message:
        """This agent's broadcast: set probabilities of its belief (eq. 3.12)
        or its latest measurement (section 5.7)."""
        if self.broadcast.name == "raw" and self._last_likelihood is None:
            raise ValueError("a raw-measurement message needs an observation first")
        return self.broadcast.build(self._belief, self._last_likelihood)

    def receive(self, message: Message, distance: float, sender=None) -> None:
        """Queue another agent's message with the range measured to it (tile
        units); ``sender`` (any hashable id) lets the agent keep a trust per sender."""
        d = float(distance)
        if not np.isfinite(d):
            raise ValueError(f"a measured range must be finite, got {distance}")
        self._inbox.append((self.broadcast.tile_distribution(message), d, sender))

    def fuse(self) -> None:
        """Fold every queued message into the belief in one update (eqs. 3.13, 3.14),
        each weighed by the trust in its sender, and keep each sender's
        range-alone factor for :attr:`position_belief`.  A sender heard twice
        before a fuse counts once (its latest message)."""
        if not self._inbox:
            return
        latest = {}
        for i, (_, _, s) in enumerate(self._inbox):
            latest[("anonymous", i) if s is None else s] = i
        inbox = [self._inbox[i] for i in sorted(latest.values())]
        keys = [k for k, _ in sorted(latest.items(), key=lambda kv: kv[1])]
        self._inbox = []
        q = np.stack([m for m, _, _ in inbox])
        d = np.array([d for _, d, _ in inbox])
        senders = [s for _, _, s in inbox]
        prior = np.array([self.trust.get(s, self.trust_prior) for s in senders])
        rings = steps.received_rings(q, d, self.ranging, self.geometry, tile_marginal(self._belief)[None],
                                     np.zeros(len(q), dtype=np.int64), prior, self.ring_method, keep_ranges=True)
        for s, v in zip(senders, rings.trust):
            if s is not None:
                self.trust[s] = float(v)
        product = rings.message[0]  # the product in arrival order, as the simulator multiplies them
        res = steps.fuse_rings(self._belief, product, self.on_conflict)
        self._belief = res.posterior
        self.conflicts += int(res.conflict)
        for key, factor in zip(keys, rings.ranges):
            self._ranges.pop(key, None)
            self._ranges[key] = factor

    def estimate(self, mass: float = 0.9) -> Estimate:
        """MAP state, its probability and the ``mass`` credible set of tiles."""
        self.fuse()
        b = self.position_belief
        H, W, D = b.shape
        s = int(map_state(b))
        tile, heading = divmod(s, D)
        row, col = divmod(tile, W)
        return Estimate(row, col, heading, float(b.reshape(-1)[s]), float(b[row, col].sum()),
                        credible_tiles(b, mass), mass)
