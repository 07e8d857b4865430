"""The truth of a flight in continuous space: parafoil motion, attitude jitter, dead reckoning.

Positions are metres in the map's CRS (``x`` east, ``y`` north), headings degrees clockwise from
north, altitude metres above ground.  Per step of ``dt`` seconds (arrays over agents ``(K,)``):

* turn rate ``omega`` follows a damped random walk, ``omega <- 0.9 omega + N(0, turn_noise)``,
  clipped to ``+-max_turn_rate``; a guided parafoil (``step(turn_rate)``, :mod:`massol.flight.guide`)
  flies its autopilot's commanded rate plus a gust, ``omega = command + N(0, turn_noise)``, clipped
  likewise (the same random numbers); when the point ``lookahead`` seconds ahead leaves the map less
  its edge margin, the parafoil turns toward the map's centre at up to the maximum rate (a guided
  one too: the geofence);
* the heading advances, ``psi <- psi + omega dt``, and the parafoil always flies at airspeed:
  ``(x, y) <- (x, y) + dt (v sin psi + w_e, v cos psi + w_n)`` with wind ``(w_e, w_n)``;
* it sinks at ``v / glide_ratio`` (the glide model behind eq. 3.9's reachability) down to ``min_altitude``;
* the camera's attitude is the heading plus jitter: roll, pitch and yaw ``~ N(0, sd)`` per frame;
* odometry (section 3.1: body-frame translation and yaw from the IMU): the measured heading change
  ``omega dt + N(0, heading_sd)`` and ground distance ``|d(x, y)| (1 + N(0, distance_sd))``.

Every random number comes from the agent's own generator, so adding agents never changes an
agent's flight (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOOKAHEAD_S = 15.0


@dataclass(frozen=True)
class Pose:
    """True poses of ``K`` agents: ``x``, ``y`` (m), ``heading`` (deg), ``altitude`` (m); camera
    attitude ``roll``, ``pitch``, ``yaw`` (deg; yaw is the camera's heading, clockwise from north)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    altitude: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray


@dataclass(frozen=True)
class Odometry:
    """Dead reckoning over one step: measured heading change (deg) and ground distance (m), ``(K,)``."""

    turn_deg: np.ndarray
    distance_m: np.ndarray


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles to [-180, 180) degrees."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


class ParafoilFlight:
    """The true flights of ``K`` parafoils over a map of ``bounds`` (left, bottom, right, top) in metres.

    ``rngs`` holds one generator per agent; ``cfg`` a :class:`~massol.flight.config.FlyConfig`.
    The start is uniform over the map less twice the edge margin, heading uniform in [0, 360).
    """

    def __init__(self, cfg, bounds: tuple[float, float, float, float], rngs: list[np.random.Generator]):
        self.cfg = cfg
        self.bounds = tuple(map(float, bounds))
        self.rngs = rngs
        left, bottom, right, top = self.bounds
        m = min(2 * cfg.edge_margin_m, 0.25 * min(right - left, top - bottom))
        u = np.array([r.random(3) for r in rngs]).reshape(len(rngs), 3)
        self.x = left + m + u[:, 0] * (right - left - 2 * m)
        self.y = bottom + m + u[:, 1] * (top - bottom - 2 * m)
        self.heading = u[:, 2] * 360.0
        self.altitude = np.full(len(rngs), float(cfg.start_altitude_m))
        self.omega = np.zeros(len(rngs))
        self.pose = self._attitude()

    @property
    def agents(self) -> int:
        return len(self.rngs)

    def _normal(self, n: int) -> np.ndarray:
        """``(K, n)`` standard normals, one row from each agent's generator."""
        return np.array([r.standard_normal(n) for r in self.rngs]).reshape(self.agents, n)

    def _attitude(self) -> Pose:
        c = self.cfg
        z = self._normal(3)
        return Pose(self.x.copy(), self.y.copy(), self.heading.copy(), self.altitude.copy(),
                    c.roll_sd_deg * z[:, 0], c.pitch_sd_deg * z[:, 1], self.heading + c.yaw_sd_deg * z[:, 2])

    def step(self, turn_rate: np.ndarray | None = None) -> Odometry:
        """Fly one step of ``dt``; returns the odometry of the step and updates :attr:`pose`.

        ``turn_rate`` ``(K,)`` deg/s: the autopilot's commands of guided parafoils (then the
        turn rate is the command plus a gust, not the damped random walk); None: unguided."""
        c, dt = self.cfg, self.cfg.dt_s
        z = self._normal(3)
        left, bottom, right, top = self.bounds
        cx, cy = (left + right) / 2, (bottom + top) / 2
        v = c.airspeed_m_s
        rad = np.radians(self.heading)
        ax = self.x + LOOKAHEAD_S * v * np.sin(rad)
        ay = self.y + LOOKAHEAD_S * v * np.cos(rad)
        m = c.edge_margin_m
        leaving = (ax < left + m) | (ax > right - m) | (ay < bottom + m) | (ay > top - m)
        home = np.degrees(np.arctan2(cx - self.x, cy - self.y))  # bearing to the centre, clockwise from north
        rate_max = c.max_turn_rate_deg_s
        omega = 0.9 * self.omega + c.turn_noise_deg_s * z[:, 0]
        if turn_rate is not None:  # guided: the commanded rate and a gust (the same draw)
            omega = np.asarray(turn_rate, dtype=float) + c.turn_noise_deg_s * z[:, 0]
        omega = np.where(leaving, wrap_deg(home - self.heading) / dt, omega)
        self.omega = np.clip(omega, -rate_max, rate_max)
        self.heading = (self.heading + self.omega * dt) % 360.0
        rad = np.radians(self.heading)
        dx = dt * (v * np.sin(rad) + c.wind_m_s[0])
        dy = dt * (v * np.cos(rad) + c.wind_m_s[1])
        self.x, self.y = self.x + dx, self.y + dy
        self.altitude = np.maximum(self.altitude - c.sink_rate_m_s * dt, c.min_altitude_m)
        self.pose = self._attitude()
        return Odometry(self.omega * dt + c.heading_sd_deg * z[:, 1],
                        np.hypot(dx, dy) * np.maximum(1.0 + c.distance_sd * z[:, 2], 0.0))


class GridOdometry:
    """Dead reckoning turned into body-frame grid moves (section 5.6): one :class:`massol.Agent`
    steps its tile x heading belief whenever it has turned or flown a tile's worth.

    The measured heading change accumulates until it reaches half a heading step (22.5 deg): the
    move turns by one step (at most one per step, the move set's limit; the rest waits).  The
    measured distance accumulates until it reaches ``advance_m`` (by default the mean of a tile's
    side and diagonal, since the agent does not know whether its absolute heading is a cardinal or
    a diagonal one): the move advances one tile.  ``moves`` is the nonholonomic move set; the
    report is the index of ``(turn, advance)`` in it, or -1 (no move this step).
    """

    def __init__(self, agents: int, moves: tuple[tuple[int, int], ...], advance_m: float):
        self.moves = {tuple(m): i for i, m in enumerate(moves)}
        self.advance_m = float(advance_m)
        self.turn_acc = np.zeros(agents)
        self.dist_acc = np.zeros(agents)

    def report(self, odo: Odometry) -> np.ndarray:
        """``(K,)`` int move indices of this step (-1: no grid move)."""
        self.turn_acc = self.turn_acc + odo.turn_deg
        self.dist_acc = self.dist_acc + odo.distance_m
        turn = np.clip(np.round(self.turn_acc / 45.0), -1, 1).astype(int)
        self.turn_acc = self.turn_acc - 45.0 * turn
        advance = (self.dist_acc >= self.advance_m).astype(int)
        self.dist_acc = self.dist_acc - self.advance_m * advance
        out = np.full(len(turn), -1)
        for k, (t, a) in enumerate(zip(turn, advance)):
            if t or a:
                out[k] = self.moves.get((int(t), int(a)), -1)
        return out


def dwell_odometry(moves: tuple[tuple[int, int], ...], turn: np.ndarray, flown_m: np.ndarray, advance_m: float,
                   accuracy: float) -> np.ndarray:
    """Per-step odometry weights ``P(m_obs | m)`` ``(K, n_moves)`` of the sub-tile dwell model.

    The grid state is a tile, the parafoil is anywhere in it (uniform, unknown to the agent), so
    having flown ``d`` metres of a tile's ``advance_m`` it has crossed into the next tile with
    probability ``d / advance_m`` whatever the time since the last crossing (a geometric dwell with
    the true mean): each step advances with probability ``q = flown_m / advance_m`` (clipped to 1)
    and stays with ``1 - q``, on the turn ``turn`` ``(K,)`` in {-1, 0, 1} that the dead reckoning
    reports this step (:class:`GridOdometry`).  ``1 - accuracy`` is the chance of any other move per
    tile flown (as a reported move's at ``odometry_accuracy``), spread uniformly: ``q (1 - accuracy)``
    per step.  ``moves`` is the move set, ``(turn, advance)`` pairs.
    """
    turns = np.array([m[0] for m in moves])
    advances = np.array([m[1] for m in moves])
    q = np.clip(np.asarray(flown_m, float) / float(advance_m), 0.0, 1.0)[:, None]
    on_turn = turns[None, :] == np.asarray(turn)[:, None]
    dwell = on_turn * np.where(advances[None, :] == 1, q, 1.0 - q)
    other = q * (1.0 - accuracy)
    return (1.0 - other) * dwell + other / len(moves)
