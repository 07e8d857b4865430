"""Guidance in flight: each parafoil's agent chooses where it flies next (``[guidance] policy``).

The planner is :mod:`massol.agent.guidance`, the one ``massol simulate`` flies; this module only
turns the continuous flight into its terms and back (docs/guidance.md, ``fly_longmont``):

* **Feasible commands.** A parafoil always advances; in one tile flown (``advance_m``, 120.7 m, about
  12 s) it can turn one heading step (45 degrees at 3.7 deg/s, within the 6 deg/s limit).  So its
  commands are the *advancing* moves of the filter's nonholonomic move set (section 5.5,
  ``unicycle6``): turn left and advance, straight on, turn right and advance.  The policy scores
  every move of the motion model with the filter's own prediction (eq. 3.7,
  :func:`massol.agent.guidance.expected_entropy`) and the best feasible one is flown (ties within
  the policy's tolerance broken by the agent's own uniform).
* **When.** At the start and whenever the agent's dead reckoning (:class:`GridOdometry`) reports
  that it has flown a tile's worth (an advancing grid move); the command is held until then.
* **Autopilot** (:class:`Autopilot`): a turn command turns at ``min(max_turn_rate, 45 v /
  advance_m)`` until the *measured* turn (the IMU's, section 3.1) reaches 45 degrees, then flies
  straight; the truth adds a gust to the commanded rate and keeps its geofence (it turns home near
  the map's edge whatever the command, as the grid's truth falls back where a move is illegal).
* **What the planner reads.** The agent's belief (after the last step's rings), its motion model,
  the depth of its last move's observation (the footprint it last saw ahead) and the map: the
  *reading channel* of a view is built from the map's own descriptors
  (:func:`reference_views`: each tile x heading's map descriptor read by the flight's live sensor,
  a :class:`~massol.sensors.descriptor_world.DescriptorWorld` of one variant) through
  :func:`massol.agent.guidance.planning_channel`: ``view_channel = "hard"`` (default, chosen on
  seed 0) credits a view with its best-matching tile (the map's own descriptor matches itself: a
  perfect sensor, an upper bound); ``"soft"`` with the posterior the filter would hold after it at
  the power the filter gives a move's frame (``evidence_weight``, times ``guidance.temperature``).
  ``cooperative`` also reads the messages heard since its last decision (latest per sender).

Nothing here reads the true pose: the truth only flies the commands.
"""

from __future__ import annotations

import numpy as np

from massol.agent.guidance import Heard, advancing_moves, best_legal, guidance_policy, planning_belief
from massol.core.motion import MotionModel, sample_moves
from massol.flight.config import FlyConfig
from massol.sensors.descriptor_world import (DescriptorSensor, DescriptorWorld, LiveDescriptorSensor,
                                             log_likelihood_maps, neutral_where_unobserved)

STREAM_GUIDANCE = 5  # spawn-key slot of each parafoil's tie-break stream (flight 3, radio 4)
TURN_STEP_DEG = 45.0  # one heading step of the grid


def guided(cfg: FlyConfig) -> bool:
    """Do the parafoils of ``cfg`` fly commands (a guidance policy, or the random one on the autopilot)?"""
    return cfg.guidance != "random" or cfg.guidance_autopilot


def reference_views(sensor: LiveDescriptorSensor) -> DescriptorSensor:
    """The map's own descriptors as the view table of a descriptor world: ``(N, 1, 8, H, W, Dm)``
    log-likelihoods, the view of tile ``n`` from camera heading ``c`` being the map's descriptor of
    ``(n, c)`` (heading-free matching: the tile's one descriptor from every heading), read by the
    flight's live sensor (its distance, temperature and outlier floor)."""
    H, W = sensor.rows, sensor.cols
    N = H * W
    ref = np.asarray(sensor.reference, dtype=float)
    Dm = ref.shape[0] // N
    maps, neutral = log_likelihood_maps(ref, ref, H, W, sensor.distance, sensor.likelihood, sensor.tau,
                                        outlier=sensor.outlier)
    maps, neutral = neutral_where_unobserved(maps, neutral, sensor.observed, None)
    table = maps.reshape(N, Dm, H, W, Dm)
    neutral = neutral.reshape(N, Dm)
    if Dm == 1:
        table, neutral = np.repeat(table, 8, axis=1), np.repeat(neutral, 8, axis=1)
    world = DescriptorWorld(table[:, None], neutral[:, None], H, W, Dm == 8, sensor.tau,
                            "the map's own descriptors read by the flight's sensor")
    return DescriptorSensor(world)


def fly_policy(cfg: FlyConfig, sensor: LiveDescriptorSensor, motion: MotionModel):
    """The guidance policy of ``cfg`` (:func:`massol.agent.guidance.guidance_policy`)."""
    if cfg.guidance == "random":
        return guidance_policy("random")
    return guidance_policy(cfg.guidance, motion, reference_views(sensor),
                           temperature=cfg.evidence_weight * cfg.guidance_temperature,
                           view_channel=cfg.guidance_view_channel,
                           capped=False)  # fly keeps the second round's uncapped score: not re-flown with the cap


def choose_command(policy, motion: MotionModel, belief: np.ndarray, u: float, depth: int,
                   heard_q: list[np.ndarray], seen: np.ndarray | None = None) -> int:
    """The move index one agent flies next: the feasible (advancing) move with the lowest score of
    ``policy`` for its belief ``(H, W, D)``; ``heard_q`` the tile distributions ``(H, W)`` of the
    messages it heard since its last decision; ``u`` its tie-break uniform; ``seen`` ``(1 + 3 d,)``
    bool: which slots of its last grid-move observation (depth ``d``) lay on the map, for a policy
    with ``seen_slots`` (:func:`massol.agent.guidance.planning_belief`); None: the belief as it is
    (what ``massol fly`` passes today, docs/guidance.md)."""
    feasible = advancing_moves(motion)[None]
    uu = np.array([u])
    if not hasattr(policy, "scores"):  # the random policy: uniform over the feasible commands
        return int(sample_moves(feasible, uu)[0])
    heard = Heard(np.stack(heard_q), np.ones((1, len(heard_q)), bool)) if heard_q else None  # (Kh, H, W), (K = 1, Kh)
    plan = np.asarray(belief)[None]
    if seen is not None and getattr(policy, "seen_slots", False):
        plan = planning_belief(plan, np.asarray(seen, bool)[None])
    score = policy.scores(plan, depth, heard)  # (1, n_moves)
    return int(best_legal(score, feasible, uu, policy.tolerance)[0])


class Autopilot:
    """Turn commands for ``K`` guided parafoils from what each agent knows (its measured turns).

    :meth:`command` sets a turn of ``turn`` heading steps (-1, 0, +1); :meth:`turn_rate` is the
    commanded rate, ``rate`` deg/s toward what is left of the turn (at most what is left in one
    step of ``dt``); :meth:`flown` takes the measured turn of a step off what is left.
    """

    def __init__(self, agents: int, rate: float, dt: float):
        self.left = np.zeros(agents)  # degrees still to turn
        self.rate, self.dt = float(rate), float(dt)

    def command(self, k: int, turn: int) -> None:
        self.left[k] = TURN_STEP_DEG * turn

    def turn_rate(self) -> np.ndarray:
        return np.sign(self.left) * np.minimum(self.rate, np.abs(self.left) / self.dt)

    def flown(self, measured_turn_deg: np.ndarray) -> None:
        after = self.left - np.asarray(measured_turn_deg, dtype=float)
        self.left = np.where(after * self.left > 0, after, 0.0)  # done once the turn is made
