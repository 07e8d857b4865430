"""Fly it: frames rendered and classified, one :class:`massol.Agent` per parafoil,
Algorithm 1 over a simulated radio, and the error in metres.

One run flies ``max(agents)`` parafoils (:class:`~massol.flight.truth.ParafoilFlight`), renders
each one's camera frame from the flight image when its agent observes
(:class:`~massol.flight.render.FlightCamera`) and classifies the crops of every parafoil; since no
camera depends on an estimate, all of a run's crops are classified in batches and matched to the
map in one call before the agents filter (:func:`fly_run`; the same numbers as step by step).
For each team size ``n`` of the scenario the parafoils are split into ``max(agents) // n`` teams
of ``n`` estimators that hear only each other (``n = 1``: every parafoil alone), so the 1-agent
and the 4-agent rows score the very same parafoils, flights and frames: a paired comparison.

Per step and agent (the estimator is :class:`massol.Agent`; nothing here re-implements a step):

1. odometry: the dead-reckoned turn and distance accumulate into a body-frame grid move
   (:class:`~massol.flight.truth.GridOdometry`); when there is one, ``Agent.predict(move)``
   (eqs. 3.7, 5.6 on the nonholonomic model of section 5.5).
2. sensing: on a grid-move step the agent sees its own tile and the tiles ahead (depth from the
   footprint, section 5.8); between moves it sees its own tile only, every ``frame_every``-th step,
   its likelihood raised to ``frame_weight`` times the steps since its last frame (about ten frames
   look at the same tile per tile flown: together they count as about one more view, not ten).
   Every frame's power is then multiplied by ``evidence_weight``: a tile is seen again and again
   (ahead at three moves, then under the camera) and its views share their errors, so counting
   each at full weight counts the same evidence several times.  The descriptor sensor is
   :class:`~massol.sensors.descriptor_world.LiveDescriptorSensor` (the exponential likelihood with
   ``tau`` and an outlier floor fit on frames of the map's own image, :func:`flight_sensor`).
3. radio: on its grid-move steps an agent broadcasts its raw-measurement message (section 5.7);
   each team mate hears it unless lost, with the range measured between their true 3-D positions
   plus Gaussian noise, turned into a horizontal distance with both altitudes known (section 5.7's
   Pythagorean step) and into tiles.  The filter's ring (eq. 3.13) is Gaussian with
   ``sigma^2 = (ranging_sd / tile)^2 + 1/6``: the RF noise plus the spread between the distance of
   two points and that of their tiles' centres (two independent uniform offsets per axis).
4. ``Agent.estimate()`` fuses the rings (eq. 3.14) and gives the MAP state scored below.

Metrics per run (agent-steps pooled): ``error_m`` is the distance from the MAP tile's centre to
the true position; ``within_tile`` whether the true position lies in the MAP tile; the true state
for the calibration keys is the tile under the parafoil and the heading state nearest its heading;
``distinct_view_fraction`` is the fraction of classified crops whose pixels are not byte-equal to
any other crop of the run.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from massol.agent.agent import Agent
from massol.cooperation.messages import RawBroadcast
from massol.cooperation.ranging import GaussianRanging
from massol.core.metrics import calibration_bins, expected_calibration_error, is_confident, log_score_bits
from massol.core.motion import MOVE_SETS, MotionModel
from massol.flight.config import FlyConfig
from massol.flight.guide import STREAM_GUIDANCE, TURN_STEP_DEG, Autopilot, choose_command, fly_policy, guided
from massol.flight.render import FlightCamera
from massol.flight.truth import GridOdometry, ParafoilFlight, dwell_odometry
from massol.sensors.base import DescriptorObservation
from massol.sensors.adjacent import combine_log_observations
from massol.sensors.descriptor_world import LiveDescriptorSensor, log_likelihood_maps
from massol.sim.metrics import calibration_summary, reliability_diagram
from massol.sim.scenario import ConfigError

MOVES = MOVE_SETS["unicycle6"]
STREAM_FLIGHT, STREAM_RADIO = 3, 4  # spawn-key slots beside massol.sim.streams' (1 flight, 2 radio)
ROW_METRICS = ("error_m_median", "error_m_late_median", "error_m_final", "fraction_within_tile",
               "distinct_view_fraction", "log_score", "confident_wrong", "calibration_error")
SERIES = ("error_m", "fraction_within_tile", "p_map")


class FrameEvidence(NamedTuple):
    """One frame's evidence for one agent: ``log_likelihood`` ``(H, W, D)`` of its crops under the
    live descriptor sensor, and the power ``weight`` in (0, 1] the likelihood is raised to."""

    log_likelihood: np.ndarray
    weight: float


@dataclass(frozen=True)
class FrameSensor:
    """The sensor an agent of a flight holds: the live descriptor sensor's log-likelihood, computed
    once per step for every parafoil (and shared by every team that flies it), raised to the
    frame's weight: ``w log P(z | x)``."""

    rows: int
    cols: int

    def log_likelihood(self, observation: FrameEvidence, headings: int) -> np.ndarray:
        """``(H, W, headings)``."""
        ll = np.asarray(observation.log_likelihood)
        if ll.shape != (self.rows, self.cols, headings):
            raise ValueError(f"frame evidence has shape {ll.shape}, expected {(self.rows, self.cols, headings)}")
        return observation.weight * ll


@dataclass
class FlyData:
    """What a flight needs besides its config: the semantic map, the flight image and a classifier."""

    world_map: Any
    flight_rgb: np.ndarray
    flight_bounds: tuple[float, float, float, float]
    classifier: Any
    map_rgb: np.ndarray | None = None  # the image the map was classified from (WorldView-3): GIF, sensor fit
    map_bounds: tuple[float, float, float, float] | None = None  # its ground square (default: flight_bounds)


def load_fly_data(cfg: FlyConfig, classifier=None) -> FlyData:
    """The Longmont maps (cached) and the WorldView-2 flight image (never the map's image)."""
    from massol.vision.classifier import default_classifier
    from massol.vision.datasets import longmont_maps, longmont_pair

    if cfg.map != "longmont":
        raise ConfigError(f"key 'world.map': fly scenarios fly the packaged Longmont pair (map = \"longmont\"), "
                          f"got {cfg.map!r}")
    clf = classifier or default_classifier()
    world_map, _ = longmont_maps(cfg.rows, cfg.cols, clf)
    pair = longmont_pair()
    flight = pair.flight[0 if cfg.flight_image == "wv2_mul" else 1]
    return FlyData(world_map, flight.rgb, flight.bounds, clf, map_rgb=pair.satellite.rgb,
                   map_bounds=pair.satellite.bounds)


def flight_sensor(cfg: FlyConfig, data: FlyData) -> tuple[LiveDescriptorSensor, dict[str, Any]]:
    """The live descriptor sensor of a flight and how its likelihood was set.

    ``calibration = "map_frames"`` (the default): ``tau`` and the outlier floor fit on frames of the
    map's own image at random continuous poses (:func:`massol.flight.calibrate.fit_flight_sensor`;
    never the flight image, never the flight's seeds).  ``"map_tiles"``: ``tau`` fit on the map's
    tiles rotated by whole heading steps (:func:`~massol.sensors.descriptor_world.calibrate_temperature`),
    no outlier floor.  The inverse likelihood (eqs. 5.1-5.2) has no temperature to fit.
    """
    m = data.world_map
    if cfg.likelihood != "exponential":
        return LiveDescriptorSensor.of_map(m, cfg.descriptor, cfg.distance, cfg.likelihood, cfg.heading_aware), {
            "calibration": None}
    if cfg.calibration == "map_tiles":
        s = LiveDescriptorSensor.of_map(m, cfg.descriptor, cfg.distance, cfg.likelihood, cfg.heading_aware)
        return s, {"calibration": "map_tiles", "tau": s.tau, "outlier": 0.0}
    from massol.flight.calibrate import fit_flight_sensor

    if data.map_rgb is None:
        raise ConfigError("key 'sensing.calibration' = \"map_frames\" needs the map's own image; "
                          "use \"map_tiles\" for a map without one")
    fit = fit_flight_sensor(cfg, m, data.map_rgb, data.map_bounds or data.flight_bounds, data.classifier)
    s = LiveDescriptorSensor.of_map(m, cfg.descriptor, cfg.distance, cfg.likelihood, cfg.heading_aware, tau=fit.tau,
                                    outlier=fit.outlier)
    return s, {"calibration": "map_frames", **fit.to_json()}


def calibration_keys(p_true: np.ndarray, p_map: np.ndarray, map_correct: np.ndarray) -> dict:
    """The shared calibration metrics (:mod:`massol.core.metrics`) of a run's agent-steps.

    ``p_true`` P(true state), ``p_map`` P(MAP state), ``map_correct`` bool, any equal shapes.
    ``log_score``: mean ``-log2 P(true)`` (bits); ``confident_wrong``: fraction with ``P(MAP) >=
    0.9`` and the MAP wrong; ``calibration_error``: this run's expected calibration error of
    ``P(MAP)`` (10 equal-width bins); ``calibration_bins`` ``(3, bins)`` for pooling over runs.
    """
    pm = np.asarray(p_map, float).ravel()
    ok = np.asarray(map_correct, bool).ravel()
    bins = np.stack(calibration_bins(pm, ok))
    return {"log_score": float(np.mean(log_score_bits(np.asarray(p_true, float).ravel()))),
            "confident_wrong": float(np.mean(is_confident(pm) & ~ok)),
            "calibration_error": float(expected_calibration_error(*bins)),
            "calibration_bins": bins}


@dataclass
class TeamTrace:
    """Per-step record of one team in one run: ``(T, K)`` arrays, and the true / estimated tracks."""

    error_m: np.ndarray
    within: np.ndarray
    p_true: np.ndarray
    p_map: np.ndarray
    correct: np.ndarray
    est_xy: np.ndarray  # (T, K, 2) MAP tile centres
    belief: list = field(default_factory=list)  # optional (T, K, H, W) tile beliefs
    true_xy: np.ndarray | None = None  # (T, K, 2) guided flights: this team's own true track
    moves: np.ndarray | None = None  # (T, K) guided flights: the commanded move of each decision (-1: none)


@dataclass
class RunTrace:
    """One run: the true track ``(T, K, 2)``, altitude ``(T, K)``, per-team traces, the distinct
    view fraction, and optionally the frames ``(T, K, px, px, 3)``."""

    true_xy: np.ndarray
    altitude: np.ndarray
    teams: dict[int, TeamTrace]
    distinct_view_fraction: float
    frames: dict[int, np.ndarray] = field(default_factory=dict)


def _rng(seed: int, run: int, agent: int, slot: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 1 + agent, slot)))


@dataclass
class FlightViews:
    """What the cameras of one run saw (phase 1 of :func:`fly_run`; nothing in it depends on an estimate).

    ``true_xy`` ``(T, K, 2)``, ``altitude`` ``(T, K)``, ``moves`` ``(T, K)`` grid-move indices (-1: none),
    ``tile`` ``(T, K, 2)`` the tile under each parafoil, ``heading_state`` ``(T, K)`` the heading state
    nearest its heading; ``crops`` every classified crop of the run in order; per observed
    ``(t, k)`` (``observed`` ``(T, K)`` bool) its crops are ``crops[start : start + count]``, ``seen``
    ``(T, K, 1 + 3 max_depth)`` marks those of tiles on the map, ``weight`` ``(T, K)`` the power of its
    likelihood; ``frames`` the kept frames per step ``(K, px, px, 3)``; ``flown`` ``(T, K)`` the
    measured ground distance of each step (m; ``odometry.motion = "dwell"``).
    """

    true_xy: np.ndarray
    altitude: np.ndarray
    moves: np.ndarray
    tile: np.ndarray
    heading_state: np.ndarray
    observed: np.ndarray
    start: np.ndarray
    count: np.ndarray
    seen: np.ndarray
    weight: np.ndarray
    crops: list
    frames: dict[int, np.ndarray]
    flown: np.ndarray | None = None  # (T, K) the dead-reckoned ground distance of each step (m), for the dwell

    @property
    def distinct_view_fraction(self) -> float:
        """Fraction of the crops observed on the map whose pixels no other crop of the run has."""
        hashes = [hashlib.blake2b(self.crops[s + j].tobytes(), digest_size=16).digest()
                  for s, c, seen in zip(self.start[self.observed], self.count[self.observed], self.seen[self.observed])
                  for j in np.flatnonzero(seen[:c])]
        return len(set(hashes)) / max(len(hashes), 1)


def fly_views(cfg: FlyConfig, data: FlyData, run: int, keep_frames: int = 0, frame_px: int = 160) -> FlightViews:
    """Fly run ``run``'s parafoils and cut their cameras' crops (truth side; see :func:`fly_run`).

    A parafoil's frame is rendered and cut when the agent observes: on each of its grid-move steps
    (own tile and tiles ahead, full weight) and, between moves, every ``frame_every``-th step (own
    tile only, likelihood power ``min(1, frame_weight * steps since its last observation)``: the
    evidence per second flown is the same for every ``frame_every``); every weight is then
    multiplied by ``evidence_weight``: the tiles ahead are seen again at the next moves and the own
    tile in every frame over it, so one tile's views share their errors (the same ground against
    the same map tile), and counting each at full weight counts that evidence several times.  ``keep_frames`` > 0 also
    renders every such step's frames (and the last), resized to ``frame_px``, for the animation.
    """
    import cv2

    K, T = max(cfg.agents), cfg.steps
    cam = FlightCamera(data.flight_rgb, data.flight_bounds, cfg.rows, cfg.cols, cfg.fov_deg, cfg.frame_px,
                       cfg.crop_px, cfg.max_depth)
    flight = ParafoilFlight(cfg, data.flight_bounds, [_rng(cfg.seed, run, k, STREAM_FLIGHT) for k in range(K)])
    odo = GridOdometry(K, MOVES, cam.tile_m * (1 + np.sqrt(2)) / 2)
    n_all = 1 + 3 * cfg.max_depth
    v = FlightViews(np.zeros((T, K, 2)), np.zeros((T, K)), np.full((T, K), -1), np.zeros((T, K, 2), np.int64),
                    np.zeros((T, K), np.int64), np.zeros((T, K), bool), np.zeros((T, K), np.int64),
                    np.zeros((T, K), np.int64), np.zeros((T, K, n_all), bool), np.zeros((T, K)), [], {},
                    np.zeros((T, K)))
    since = np.zeros(K, np.int64)  # steps since each agent's last observed frame
    for t in range(T):
        dead = flight.step()
        moves = odo.report(dead)
        v.flown[t] = dead.distance_m
        pose = flight.pose
        v.moves[t] = moves
        v.true_xy[t] = np.stack([pose.x, pose.y], axis=1)
        v.altitude[t] = pose.altitude
        r0, c0 = cam.tile_of(pose.x, pose.y)
        v.tile[t] = np.stack([r0, c0], axis=1)
        v.heading_state[t] = np.round(pose.heading / 45.0).astype(np.int64) % 8  # as FlightCamera.body_offsets
        since += 1
        keep = bool(keep_frames) and (t % keep_frames == 0 or t == T - 1)
        for k in range(K):
            look = moves[k] >= 0 or since[k] >= cfg.frame_every
            if not (look or keep):
                continue
            frame = cam.render(pose.x[k], pose.y[k], pose.altitude[k], pose.roll[k], pose.pitch[k], pose.yaw[k])
            if keep:
                v.frames.setdefault(t, np.zeros((K, frame_px, frame_px, 3), np.uint8))[k] = cv2.resize(
                    frame, (frame_px, frame_px), interpolation=cv2.INTER_AREA)
            if not look:
                continue
            n, seen, weight, crops = look_at(cfg, cam, frame, pose, k, int(moves[k]), int(since[k]), r0[k], c0[k])
            v.observed[t, k], v.start[t, k], v.count[t, k] = True, len(v.crops), n
            v.seen[t, k, :n] = seen
            v.weight[t, k] = weight
            v.crops.extend(crops)
            since[k] = 0
    return v


def look_at(cfg: FlyConfig, cam: FlightCamera, frame: np.ndarray, pose, k: int, move: int, since: int,
            r0: int, c0: int) -> tuple[int, np.ndarray, float, list]:
    """Parafoil ``k``'s observation of ``frame`` at ``pose``: ``(n, seen (n,), weight, crops)``.

    On a grid-move step (``move`` >= 0) its own tile and the tiles ahead the footprint holds (the
    depth), at full weight; between moves its own tile only, at ``frame_weight`` times the
    ``since`` steps since its last observation; every weight times ``evidence_weight`` (see
    :func:`fly_views`).  ``(r0, c0)`` is the tile under it; ``seen`` marks crops of tiles on the map.
    """
    centres, h = cam.body_offsets(pose.heading[k])
    depth = cam.depth(centres, pose.altitude[k], pose.roll[k], pose.pitch[k]) if move >= 0 else 0
    n = 1 + 3 * depth
    rr, cc = r0 + cam.offsets[h, :n, 0], c0 + cam.offsets[h, :n, 1]
    seen = (rr >= 0) & (rr < cfg.rows) & (cc >= 0) & (cc < cfg.cols)
    seen[0] = True  # the own tile's view always counts (the parafoil stays over the map)
    weight = cfg.evidence_weight * (1.0 if move >= 0 else min(1.0, cfg.frame_weight * since))
    return n, seen, weight, cam.crops(frame, centres[:n], pose.altitude[k], pose.roll[k], pose.pitch[k])


def _descriptors(cfg: FlyConfig, classifier, crops: list) -> np.ndarray:
    out = classifier.classify(crops, batch_size=64)
    desc = out.embedding if cfg.descriptor == "embedding" else out.probs
    if desc is None:
        raise ConfigError("key 'sensing.descriptor' is 'embedding' but the classifier gives no embedding")
    return np.asarray(desc, float)


def frame_log_likelihoods(cfg: FlyConfig, views: FlightViews, desc: np.ndarray, sensor: LiveDescriptorSensor,
                          headings: int) -> np.ndarray:
    """``(T, K, H, W, headings)`` log-likelihood of every observed frame (zero where unobserved).

    The live sensor's per-crop maps (:func:`log_likelihood_maps`, eqs. 5.1-5.2 or the exponential
    likelihood) are computed for every crop of the run in one call, then combined per frame by
    :func:`combine_log_observations` (own tile plus tiles ahead, figure 5-6), one call per depth:
    the same numbers as :meth:`LiveDescriptorSensor.log_likelihood` frame by frame.
    """
    T, K = views.observed.shape
    H, W = cfg.rows, cfg.cols
    out = np.zeros((T, K, H, W, headings))
    if not len(desc):
        return out
    maps, neutral = log_likelihood_maps(desc, sensor.reference, H, W, sensor.distance, sensor.likelihood,
                                        sensor.tau, outlier=sensor.outlier)
    for n in np.unique(views.count[views.observed]):
        tk = np.argwhere(views.observed & (views.count == n))
        idx = views.start[tk[:, 0], tk[:, 1]][:, None] + np.arange(n)  # (M, n) rows of maps
        out[tk[:, 0], tk[:, 1]] = combine_log_observations(maps[idx], views.seen[tk[:, 0], tk[:, 1], :n],
                                                           neutral[idx], (n - 1) // 3, headings)
    return out


def fly_run(cfg: FlyConfig, data: FlyData, run: int, sensor: LiveDescriptorSensor, keep_frames: int = 0,
            keep_beliefs: bool = False, progress: Callable[[int], None] | None = None,
            frame_px: int = 160, stream: bool = False) -> RunTrace:
    """Fly run ``run`` of the scenario; see the module docstring.  ``keep_frames`` > 0 keeps every
    such step's frames (and the last), resized to ``frame_px``, for the animation.

    Nothing a camera sees depends on an estimate, so the run goes in phases: the parafoils fly and
    their crops are cut (:func:`fly_views`); every crop of the run is classified in batches and
    matched to the map in one call (:func:`frame_log_likelihoods`); then the agents filter step by
    step.  ``stream=True`` classifies and matches each step's crops as they come instead (the same
    numbers to floating-point rounding, slower; ``tests/test_flight.py`` compares the two).
    """
    teams = sorted(set(cfg.agents))
    K = max(teams)
    T = cfg.steps
    views = fly_views(cfg, data, run, keep_frames, frame_px)
    motion = MotionModel(cfg.rows, cfg.cols, "nonholonomic", MOVES)
    tile_m = ((data.flight_bounds[2] - data.flight_bounds[0]) / cfg.cols
              + (data.flight_bounds[3] - data.flight_bounds[1]) / cfg.rows) / 2
    left, top = data.flight_bounds[0], data.flight_bounds[3]
    if stream:
        log_lik = np.zeros((T, K, cfg.rows, cfg.cols, motion.headings))
        for t in range(T):
            ks = np.flatnonzero(views.observed[t])
            if not len(ks):
                continue
            n_max = int(views.count[t, ks].max())
            desc = _descriptors(cfg, data.classifier, [views.crops[views.start[t, k] + j]
                                                       for k in ks for j in range(views.count[t, k])])
            batch = np.zeros((len(ks), n_max, desc.shape[1]))
            seen_b = np.zeros((len(ks), n_max), bool)
            i = 0
            for b, k in enumerate(ks):
                n = views.count[t, k]
                batch[b, :n], seen_b[b, :n] = desc[i:i + n], views.seen[t, k, :n]
                i += n
            log_lik[t, ks] = sensor.log_likelihood(DescriptorObservation(batch, seen_b, (n_max - 1) // 3),
                                                   motion.headings)
    else:
        desc = _descriptors(cfg, data.classifier, views.crops)
        log_lik = frame_log_likelihoods(cfg, views, desc, sensor, motion.headings)
    radio = [_rng(cfg.seed, run, k, STREAM_RADIO) for k in range(K)]
    sigma = float(np.sqrt((cfg.ranging_sd_m / tile_m) ** 2 + 1 / 6))
    ranging = GaussianRanging(sigma, cfg.outlier)
    frame_sensor = FrameSensor(cfg.rows, cfg.cols)
    # team size n: the K parafoils in K // n teams of n that hear only each other (n = 1: every
    # parafoil alone), so every row scores the same parafoils, frames and flights (paired)
    groups = {n: [list(range(g * n, (g + 1) * n)) for g in range(K // n)] for n in teams}
    agents = {n: [Agent(motion, frame_sensor, RawBroadcast(), ranging, odometry_accuracy=cfg.odometry_accuracy)
                  for _ in range(n * (K // n))] for n in teams}
    rec = {}
    for n in teams:
        m = n * (K // n)
        rec[n] = TeamTrace(np.zeros((T, m)), np.zeros((T, m), bool), np.zeros((T, m)), np.zeros((T, m)),
                           np.zeros((T, m), bool), np.zeros((T, m, 2)))
    for t in range(T):
        for n_team in teams:
            team_step(cfg, t, agents[n_team], groups[n_team], views, log_lik[t], radio, tile_m, (left, top),
                      rec[n_team], keep_beliefs)
        if progress is not None:
            progress(1)
    for tr in rec.values():
        if keep_beliefs:
            tr.belief = np.array(tr.belief).reshape(T, -1, cfg.rows, cfg.cols)
    return RunTrace(views.true_xy, views.altitude, rec, views.distinct_view_fraction, views.frames)


def team_step(cfg: FlyConfig, t: int, team: list, groups: list, views: FlightViews, log_lik_t: np.ndarray,
              radio: list, tile_m: float, origin: tuple[float, float], tr: TeamTrace, keep_beliefs: bool,
              heard: list | None = None) -> None:
    """Step ``t`` of one team's estimators (agent ``i`` flies parafoil ``i`` of ``views``): predict
    with the grid move, observe the frame's evidence ``log_lik_t`` ``(K, H, W, D)``, broadcast on
    move steps to the group's mates over the radio (``radio``: each listener's generator), estimate,
    and record into ``tr``.  ``heard`` (one dict per agent) collects the latest message heard from
    each sender, for the cooperative guidance."""
    moves = views.moves[t]
    x, y = views.true_xy[t, :, 0], views.true_xy[t, :, 1]
    altitude = views.altitude[t]
    left, top = origin
    dwell = None
    if cfg.odometry_motion == "dwell":  # every step: advance with the chance of having crossed a boundary
        turn = np.array([MOVES[m][0] if m >= 0 else 0 for m in moves])
        dwell = dwell_odometry(MOVES, turn, views.flown[t], tile_m * (1 + np.sqrt(2)) / 2, cfg.odometry_accuracy)
    for k, agent in enumerate(team):
        if dwell is not None:
            agent.predict(odometry_weights=dwell[k])
        elif moves[k] >= 0:
            agent.predict(int(moves[k]))
        if views.observed[t, k]:
            agent.observe(FrameEvidence(log_lik_t[k], float(views.weight[t, k])))
    for group in groups:
        for h_ in group:
            if moves[h_] < 0 or len(group) == 1:
                continue
            msg = team[h_].message()
            for k in group:
                if k == h_:
                    continue
                u = radio[k].random(2)
                if u[0] < cfg.drop_rate:
                    continue
                dz = altitude[k] - altitude[h_]
                d3 = np.sqrt((x[k] - x[h_]) ** 2 + (y[k] - y[h_]) ** 2 + dz ** 2)
                measured = d3 + cfg.ranging_sd_m * _normal(u[1])  # RF ranging between true 3-D positions
                horizontal = np.sqrt(max(measured ** 2 - dz ** 2, 0.0))  # section 5.7: known altitudes
                team[k].receive(msg, horizontal / tile_m, sender=h_)
                if heard is not None:
                    heard[k][h_] = msg
    for k, agent in enumerate(team):
        est = agent.estimate()
        r0, c0 = views.tile[t, k]
        h = views.heading_state[t, k]
        ex, ey = left + (est.col + 0.5) * tile_m, top - (est.row + 0.5) * tile_m
        tr.est_xy[t, k] = ex, ey
        tr.error_m[t, k] = np.hypot(ex - x[k], ey - y[k])
        tr.within[t, k] = (est.row, est.col) == (r0, c0)
        b = agent.position_belief  # what est reads (the range factors of this step)
        inside = 0 <= r0 < cfg.rows and 0 <= c0 < cfg.cols
        tr.p_true[t, k] = b[r0, c0, h] if inside else 0.0
        tr.p_map[t, k] = est.probability
        tr.correct[t, k] = tr.within[t, k] and est.heading == h
        if keep_beliefs:
            tr.belief.append(b.sum(axis=-1).copy())


class _StepViews:
    """One step's observations of every guided parafoil, in the layout :func:`frame_log_likelihoods` reads."""

    def __init__(self, count, start, seen):
        self.observed = (np.asarray(count) > 0)[None]
        self.count, self.start, self.seen = np.asarray(count)[None], np.asarray(start)[None], np.asarray(seen)[None]


def fly_run_guided(cfg: FlyConfig, data: FlyData, run: int, sensor: LiveDescriptorSensor, keep_frames: int = 0,
                   keep_beliefs: bool = False, progress: Callable[[int], None] | None = None,
                   frame_px: int = 160) -> RunTrace:
    """Run ``run`` with guided parafoils (:mod:`massol.flight.guide`; ``[guidance] policy``).

    Where a parafoil flies now depends on its team's estimates, so each team size flies its own
    parafoils (the same starts: parafoil ``k`` has the same generators in every team size), and a
    step's crops are classified as they come.  Per step: every agent whose dead reckoning reported
    a tile flown (and every agent at the start) chooses its next command from its belief; the
    parafoils fly their autopilot's turn rates; the cameras look (:func:`look_at`); the crops are
    classified and matched; each team filters (:func:`team_step`).  The returned trace's
    ``true_xy``, ``altitude`` and ``frames`` are the largest team's; each team's own track is in
    its ``TeamTrace.true_xy``.
    """
    import cv2

    teams = sorted(set(cfg.agents))
    K, T = max(teams), cfg.steps
    cam = FlightCamera(data.flight_rgb, data.flight_bounds, cfg.rows, cfg.cols, cfg.fov_deg, cfg.frame_px,
                       cfg.crop_px, cfg.max_depth)
    motion = MotionModel(cfg.rows, cfg.cols, "nonholonomic", MOVES)
    policy = fly_policy(cfg, sensor, motion)
    advance_m = cam.tile_m * (1 + np.sqrt(2)) / 2
    rate = min(cfg.max_turn_rate_deg_s, TURN_STEP_DEG * cfg.airspeed_m_s / advance_m)
    tile_m = ((data.flight_bounds[2] - data.flight_bounds[0]) / cfg.cols
              + (data.flight_bounds[3] - data.flight_bounds[1]) / cfg.rows) / 2
    origin = (data.flight_bounds[0], data.flight_bounds[3])
    ranging = GaussianRanging(float(np.sqrt((cfg.ranging_sd_m / tile_m) ** 2 + 1 / 6)), cfg.outlier)
    frame_sensor = FrameSensor(cfg.rows, cfg.cols)
    n_all = 1 + 3 * cfg.max_depth
    side: dict[int, dict] = {}
    for n in teams:
        m = n * (K // n)
        side[n] = {
            "flight": ParafoilFlight(cfg, data.flight_bounds, [_rng(cfg.seed, run, k, STREAM_FLIGHT) for k in range(m)]),
            "odo": GridOdometry(m, MOVES, advance_m), "pilot": Autopilot(m, rate, cfg.dt_s),
            "radio": [_rng(cfg.seed, run, k, STREAM_RADIO) for k in range(m)],
            "tie": [_rng(cfg.seed, run, k, STREAM_GUIDANCE) for k in range(m)],
            "agents": [Agent(motion, frame_sensor, RawBroadcast(), ranging, odometry_accuracy=cfg.odometry_accuracy)
                       for _ in range(m)],
            "groups": [list(range(g * n, (g + 1) * n)) for g in range(K // n)],
            "heard": [{} for _ in range(m)], "since": np.zeros(m, np.int64), "depth": np.full(m, cfg.max_depth),
            "decide": np.ones(m, bool),
            "views": FlightViews(np.zeros((T, m, 2)), np.zeros((T, m)), np.full((T, m), -1),
                                 np.zeros((T, m, 2), np.int64), np.zeros((T, m), np.int64), np.zeros((T, m), bool),
                                 np.zeros((T, m), np.int64), np.zeros((T, m), np.int64), np.zeros((T, m, n_all), bool),
                                 np.zeros((T, m)), [], {}, np.zeros((T, m))),
            "trace": TeamTrace(np.zeros((T, m)), np.zeros((T, m), bool), np.zeros((T, m)), np.zeros((T, m)),
                               np.zeros((T, m), bool), np.zeros((T, m, 2)), moves=np.full((T, m), -1)),
        }
    hashes: list[bytes] = []

    def blind(count, start, seen):  # a parafoil that does not observe this step
        count.append(0)
        start.append(0)
        seen.append(np.zeros(n_all, bool))

    for t in range(T):
        crops, count, start, seen = [], [], [], []
        for n in teams:
            sd, v = side[n], side[n]["views"]
            for k in np.flatnonzero(sd["decide"]):  # 1. choose from the belief after step t - 1
                agent = sd["agents"][k]
                q = [agent.broadcast.tile_distribution(msg) for _, msg in sorted(sd["heard"][k].items())]
                move = choose_command(policy, motion, agent.belief, float(sd["tie"][k].random()),
                                      int(sd["depth"][k]), q)
                sd["heard"][k] = {}
                sd["pilot"].command(k, MOVES[move][0])
                sd["trace"].moves[t, k] = move
            odo = sd["flight"].step(sd["pilot"].turn_rate())  # 2. fly the commands
            sd["pilot"].flown(odo.turn_deg)
            moves = sd["odo"].report(odo)
            v.flown[t] = odo.distance_m
            sd["decide"] = np.array([mv >= 0 and MOVES[mv][1] == 1 for mv in moves])
            pose = sd["flight"].pose
            v.moves[t] = moves
            v.true_xy[t] = np.stack([pose.x, pose.y], axis=1)
            v.altitude[t] = pose.altitude
            r0, c0 = cam.tile_of(pose.x, pose.y)
            v.tile[t] = np.stack([r0, c0], axis=1)
            v.heading_state[t] = np.round(pose.heading / 45.0).astype(np.int64) % 8
            sd["since"] += 1
            keep = n == K and bool(keep_frames) and (t % keep_frames == 0 or t == T - 1)
            for k in range(len(moves)):  # 3. the cameras
                look = moves[k] >= 0 or sd["since"][k] >= cfg.frame_every
                if not (look or keep):
                    blind(count, start, seen)
                    continue
                frame = cam.render(pose.x[k], pose.y[k], pose.altitude[k], pose.roll[k], pose.pitch[k], pose.yaw[k])
                if keep:
                    v.frames.setdefault(t, np.zeros((len(moves), frame_px, frame_px, 3), np.uint8))[k] = cv2.resize(
                        frame, (frame_px, frame_px), interpolation=cv2.INTER_AREA)
                if not look:
                    blind(count, start, seen)
                    continue
                n_k, seen_k, weight, crops_k = look_at(cfg, cam, frame, pose, k, int(moves[k]), int(sd["since"][k]),
                                                       r0[k], c0[k])
                v.observed[t, k], v.count[t, k], v.weight[t, k] = True, n_k, weight
                v.seen[t, k, :n_k] = seen_k
                if moves[k] >= 0:
                    sd["depth"][k] = (n_k - 1) // 3  # the footprint it last saw ahead (known to the agent)
                hashes.extend(hashlib.blake2b(crops_k[j].tobytes(), digest_size=16).digest()
                              for j in np.flatnonzero(seen_k))
                start.append(len(crops))
                count.append(n_k)
                seen.append(np.pad(seen_k, (0, n_all - n_k)))
                crops.extend(crops_k)
                sd["since"][k] = 0
        # 4. classify and match this step's crops of every parafoil at once
        desc = _descriptors(cfg, data.classifier, crops) if crops else np.zeros((0, 1))
        log_lik = frame_log_likelihoods(cfg, _StepViews(count, start, np.array(seen)), desc, sensor, motion.headings)[0]
        i = 0
        for n in teams:  # 5. the teams filter
            sd = side[n]
            m = len(sd["agents"])
            team_step(cfg, t, sd["agents"], sd["groups"], sd["views"], log_lik[i:i + m], sd["radio"], tile_m, origin,
                      sd["trace"], keep_beliefs, sd["heard"])
            i += m
        if progress is not None:
            progress(1)
    rec = {}
    for n in teams:
        tr = side[n]["trace"]
        tr.true_xy = side[n]["views"].true_xy
        if keep_beliefs:
            tr.belief = np.array(tr.belief).reshape(T, -1, cfg.rows, cfg.cols)
        rec[n] = tr
    big = side[K]["views"]
    return RunTrace(big.true_xy, big.altitude, rec, len(set(hashes)) / max(len(hashes), 1), big.frames)


def _normal(u: float) -> float:
    from scipy.special import ndtri

    return float(ndtri(min(max(u, 1e-300), 1 - 1e-16)))


def run_metrics(tr: TeamTrace, distinct: float) -> dict[str, float]:
    """The row metrics of one team in one run (agent-steps pooled)."""
    T = tr.error_m.shape[0]
    out = {"error_m_median": float(np.median(tr.error_m)),
           "error_m_late_median": float(np.median(tr.error_m[T // 2:])),
           "error_m_final": float(np.mean(tr.error_m[-1])),
           "fraction_within_tile": float(np.mean(tr.within)),
           "distinct_view_fraction": distinct}
    out.update(calibration_keys(tr.p_true, tr.p_map, tr.correct))
    return out


@dataclass(frozen=True)
class FlyResult:
    """Rows per team size (mean and standard error over runs), per-step series, the traces kept."""

    config: FlyConfig
    rows: tuple[dict[str, Any], ...]
    series: tuple[dict[str, Any], ...]
    elapsed_s: float
    traces: tuple[RunTrace, ...] = ()
    sensor: dict[str, Any] = field(default_factory=dict)  # how the sensor's likelihood was set (flight_sensor)

    def to_json(self) -> dict[str, Any]:
        return {"config": self.config.to_json(), "sensor": self.sensor, "results": list(self.rows),
                "series": list(self.series), "elapsed_s": self.elapsed_s}


def fly(cfg: FlyConfig, data: FlyData | None = None, keep: int = 0, progress: Callable[[int], None] | None = None,
        keep_frames: int = 0) -> FlyResult:
    """Fly every run of ``cfg``; keep the traces of the first ``keep`` runs (beliefs; frames every
    ``keep_frames`` steps when > 0)."""
    started = time.perf_counter()
    data = data or load_fly_data(cfg)
    sensor, sensor_fit = flight_sensor(cfg, data)  # fit on the map's own image, never the flight's
    per_run = {n: [] for n in cfg.agents}
    series = {n: {s: np.zeros(cfg.steps) for s in SERIES} for n in cfg.agents}
    kept = []
    run_one = fly_run_guided if guided(cfg) else fly_run
    for r in range(cfg.runs):
        tr = run_one(cfg, data, r, sensor, keep_frames=keep_frames if r < keep else 0, keep_beliefs=r < keep,
                     progress=progress)
        for n, team in tr.teams.items():
            per_run[n].append(run_metrics(team, tr.distinct_view_fraction))
            series[n]["error_m"] += team.error_m.mean(axis=1) / cfg.runs
            series[n]["fraction_within_tile"] += team.within.mean(axis=1) / cfg.runs
            series[n]["p_map"] += team.p_map.mean(axis=1) / cfg.runs
        if r < keep:
            kept.append(tr)
    rows = []
    for n in cfg.agents:
        row: dict[str, Any] = {"agents": n, "runs": cfg.runs, "steps": cfg.steps}
        for m in ROW_METRICS:
            v = np.array([x[m] for x in per_run[n]])
            row[m] = float(v.mean())
            row[m + "_se"] = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
        # ECE pooled over every run's agent-steps, jackknife SE over runs (as massol simulate's rows)
        bins = np.stack([x["calibration_bins"] for x in per_run[n]])
        row["calibration_error"], row["calibration_error_se"] = calibration_summary(bins)
        row["reliability"] = reliability_diagram(bins)
        rows.append(row)
    out_series = [{"agents": n, **{s: series[n][s].tolist() for s in SERIES}} for n in cfg.agents]
    return FlyResult(cfg, tuple(rows), tuple(out_series), time.perf_counter() - started, tuple(kept), sensor_fit)
