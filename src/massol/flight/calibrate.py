"""The flight sensor's temperature and outlier floor, fit on continuous-pose frames of the MAP's own image.

The descriptor sensor's exponential likelihood ``P(z | x) ∝ (1 - eps) exp(-(d_x - d_min) / tau) + eps``
(:func:`massol.sensors.descriptor_world.log_likelihood_maps`, ``eps`` its outlier weight) needs a
temperature ``tau``.  :func:`massol.sensors.descriptor_world.calibrate_temperature` fits it on the
map's tiles rotated by whole heading steps, views that are pixel-registered with the reference
descriptors; a flight's crops are not: the parafoil is anywhere in its tile (the own crop is
centred under the camera, up to half a tile off the tile's centre), flies any heading (up to 22.5
degrees off the heading state's rotation), sways, and sees the ground at a resolution that falls
with altitude.  (For fly_longmont the registered tiles give ``tau`` = 0.031, these views 0.037:
the temperature was not what made the flight over-confident, see ``evidence_weight`` in
:mod:`massol.flight.run` and docs/fly.md.)

So the flight fits its sensor on views that have all of that but the flight's imagery: frames
rendered from the **map's own image** (the WorldView-3 image the map was classified from) by the
flight's camera (:class:`~massol.flight.render.FlightCamera`, same intrinsics, crops and depth rule)
at random poses: position uniform over the map less half the edge margin, heading uniform, altitude
uniform from the scenario's lowest to its start altitude (whatever a flight's length), roll, pitch
and yaw jitter from the scenario.  Every crop (own tile and, where the footprint holds them, the
tiles ahead) is classified and matched to the map; ``tau`` and ``eps`` maximise the mean
``log P(true tile, true heading state | z)`` of the sensor's own normalised likelihood.  The
flight image (WorldView-2) is never read here, and the poses come from a fixed generator of their
own (:data:`CALIBRATION_SEED`), not from the flight's seed.

The fit is cached in :func:`massol.vision.classifier.cache_dir`, keyed by everything it depends on.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from massol.sensors import descriptor as dsc
from massol.sensors.descriptor_world import log_likelihood_maps

CALIBRATION_SEED = 20141006  # the poses' own stream (the WorldView-3 acquisition date), never a flight's seed
OUTLIER_GRID = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.2)


@dataclass(frozen=True)
class SensorFit:
    """The fitted sensor: ``tau`` (distance units), ``outlier`` (probability), on ``crops`` views;
    ``log_score_bits`` the mean ``-log2 P(true | z)`` at the fit (over ``hypotheses`` states), and
    ``recall_at_1`` the fraction whose most likely state is the true one."""

    tau: float
    outlier: float
    crops: int
    hypotheses: int
    log_score_bits: float
    recall_at_1: float
    source: str = "map_frames"

    def to_json(self) -> dict:
        return asdict(self)


def calibration_poses(cfg, bounds, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """``n`` random camera poses over ``bounds`` spanning the flight's altitudes and attitudes (m, deg)."""
    left, bottom, right, top = map(float, bounds)
    m = min(cfg.edge_margin_m / 2, 0.25 * min(right - left, top - bottom))
    lowest = cfg.min_altitude_m
    u = rng.random((n, 4))
    z = rng.standard_normal((n, 3))
    heading = u[:, 2] * 360.0
    return {"x": left + m + u[:, 0] * (right - left - 2 * m), "y": bottom + m + u[:, 1] * (top - bottom - 2 * m),
            "heading": heading, "altitude": lowest + u[:, 3] * (cfg.start_altitude_m - lowest),
            "roll": cfg.roll_sd_deg * z[:, 0], "pitch": cfg.pitch_sd_deg * z[:, 1],
            "yaw": heading + cfg.yaw_sd_deg * z[:, 2]}


def calibration_views(cfg, map_rgb: np.ndarray, map_bounds, n_poses: int,
                      rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
    """Crops of frames rendered from the map's image at random poses, and each crop's true state.

    Returns ``(crops, truth)``: ``truth`` ``(n,)`` flat indices ``(row * cols + col) * 8 + h``
    (tile the crop shows, heading state nearest the pose's heading); crops of tiles off the map are
    left out.
    """
    from massol.flight.render import FlightCamera

    cam = FlightCamera(map_rgb, map_bounds, cfg.rows, cfg.cols, cfg.fov_deg, cfg.frame_px, cfg.crop_px, cfg.max_depth)
    p = calibration_poses(cfg, cam.bounds, n_poses, rng)
    crops, truth = [], []
    for i in range(n_poses):
        frame = cam.render(p["x"][i], p["y"][i], p["altitude"][i], p["roll"][i], p["pitch"][i], p["yaw"][i])
        centres, h = cam.body_offsets(p["heading"][i])
        n = 1 + 3 * cam.depth(centres, p["altitude"][i], p["roll"][i], p["pitch"][i])
        r0, c0 = cam.tile_of(p["x"][i], p["y"][i])
        rr, cc = r0 + cam.offsets[h, :n, 0], c0 + cam.offsets[h, :n, 1]
        on = (rr >= 0) & (rr < cfg.rows) & (cc >= 0) & (cc < cfg.cols)
        views = cam.crops(frame, centres[:n], p["altitude"][i], p["roll"][i], p["pitch"][i])
        crops.extend(v for v, ok in zip(views, on) if ok)
        truth.extend(((rr[on] * cfg.cols + cc[on]) * 8 + h).tolist())
    return crops, np.asarray(truth, np.int64)


class _Distances:
    """A :class:`~massol.sensors.descriptor.NeighbourIndex` stand-in that returns distances computed
    once, so every evaluation of the fit runs the sensor's own :func:`log_likelihood_maps`."""

    def __init__(self, d: np.ndarray):
        self.d = d

    def distances(self, query: np.ndarray) -> np.ndarray:
        return self.d


def normalised_log_likelihood(d: np.ndarray, rows: int, cols: int, tau: float, outlier: float) -> np.ndarray:
    """``(Q, N)`` ``log P(state | z)`` of the live sensor (exponential likelihood with outlier floor)
    from ``(Q, N)`` distances, normalised over the ``N`` hypotheses."""
    maps, _ = log_likelihood_maps(np.zeros((len(d), 1)), np.zeros((d.shape[1], 1)), rows, cols, "euclidean",
                                  "exponential", tau, _Distances(d), outlier)
    flat = maps.reshape(len(d), -1)
    return flat - logsumexp(flat, axis=1, keepdims=True)


def fit_tau_outlier(d: np.ndarray, truth: np.ndarray, rows: int, cols: int,
                    outliers=OUTLIER_GRID) -> tuple[float, float, float]:
    """``(tau, outlier, mean log P(true))`` maximising the mean log-probability of the true state:
    ``tau`` by a bounded scalar search for each outlier weight of the grid, the best pair kept."""
    d = np.asarray(d, float)
    t = np.asarray(truth)
    idx = np.arange(len(t))
    scale = float(np.median(d)) or 1.0
    best = (np.nan, np.nan, -np.inf)
    for eps in outliers:
        def loss(log_tau, eps=eps):
            return -float(np.mean(normalised_log_likelihood(d, rows, cols, float(np.exp(log_tau)), eps)[idx, t]))

        res = minimize_scalar(loss, bounds=(np.log(scale) - 12, np.log(scale) + 4), method="bounded",
                              options={"xatol": 1e-3})
        if -res.fun > best[2]:
            best = (float(np.exp(res.x)), float(eps), float(-res.fun))
    return best


def _cache_key(cfg, world_map, classifier_name: str, n_poses: int, map_rgb: np.ndarray) -> str:
    keys = ("rows", "cols", "fov_deg", "frame_px", "crop_px", "max_depth", "start_altitude_m", "min_altitude_m",
            "edge_margin_m", "roll_sd_deg", "pitch_sd_deg", "yaw_sd_deg", "descriptor", "distance", "heading_aware")
    h = hashlib.sha256(json.dumps({k: getattr(cfg, k) for k in keys}, sort_keys=True).encode())
    h.update(f"{classifier_name}|{n_poses}|{CALIBRATION_SEED}|{OUTLIER_GRID}".encode())
    h.update(np.ascontiguousarray(map_rgb).tobytes())
    ref = world_map.descriptor(cfg.descriptor, per_heading=cfg.heading_aware)
    h.update(np.ascontiguousarray(ref, np.float64).tobytes())
    return h.hexdigest()[:16]


def fit_flight_sensor(cfg, world_map, map_rgb: np.ndarray, map_bounds, classifier, n_poses: int | None = None,
                      cache: bool = True) -> SensorFit:
    """Fit the live sensor's ``tau`` and outlier weight on ``n_poses`` frames of the map's own image
    (``map_rgb`` over ``map_bounds``: the image ``world_map`` was classified from; never the flight's).

    Cached in the classifier cache directory when ``cache`` and the classifier is one of massol's
    own (deterministic, named by its weights); any other backend is fit afresh each time.
    """
    n_poses = int(n_poses or cfg.calibration_frames)
    name = getattr(classifier, "name", type(classifier).__name__)
    path = None
    if cache and type(classifier).__module__.startswith("massol."):
        from massol.vision.classifier import cache_dir

        path = cache_dir() / f"fly-sensor-fit-{_cache_key(cfg, world_map, name, n_poses, map_rgb)}.json"
        if path.is_file():
            try:
                return SensorFit(**json.loads(path.read_text()))
            except (ValueError, TypeError):
                pass  # a damaged cache entry: fit again
    rng = np.random.default_rng(np.random.SeedSequence(CALIBRATION_SEED, spawn_key=(n_poses,)))
    crops, truth = calibration_views(cfg, map_rgb, map_bounds, n_poses, rng)
    out = classifier.classify(crops, batch_size=64)
    desc = out.embedding if cfg.descriptor == "embedding" else out.probs
    ref = world_map.descriptor(cfg.descriptor, per_heading=cfg.heading_aware)
    ref = ref.reshape(-1, ref.shape[-1])
    Dm = ref.shape[0] // (cfg.rows * cfg.cols)
    truth = truth if Dm == 8 else truth // 8
    d = dsc.distances(desc, ref, cfg.distance)
    tau, eps, mean_log = fit_tau_outlier(d, truth, cfg.rows, cfg.cols)
    ll = normalised_log_likelihood(d, cfg.rows, cfg.cols, tau, eps)
    fit = SensorFit(tau, eps, len(truth), ref.shape[0], float(-mean_log / np.log(2)),
                    float(np.mean(ll.argmax(axis=1) == truth)))
    if path is not None:
        from massol.files import write_text

        write_text(path, json.dumps(fit.to_json()), "sensor fit")
    return fit
