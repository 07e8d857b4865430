"""Flights in continuous space (massol.flight): truth, odometry, camera, the run loop, metrics.

The end-to-end tests fly over a synthetic georeferenced image whose tiles have distinct colours,
classified by a colour-histogram stand-in for the network, so they run in seconds without the
vision extra's weights; tests/test_cli.py flies the real fly_longmont for a few steps.
"""

from dataclasses import replace

import numpy as np
import pytest

from massol.flight.config import FlyConfig, load_fly, parse_fly
from massol.flight.run import FlyData, calibration_keys, fly, fly_run
from massol.flight.truth import GridOdometry, Odometry, ParafoilFlight, dwell_odometry
from massol.sim.scenario import ConfigError

cv2 = pytest.importorskip("cv2")

BOUNDS = (500000.0, 4400000.0, 501000.0, 4401000.0)  # 1 km square, metres (UTM-like)


def _rngs(k, seed=0):
    return [np.random.default_rng([seed, i]) for i in range(k)]


# --- config -----------------------------------------------------------------------------------------------------

def test_builtin_fly_longmont_parses_with_its_documented_grid():
    cfg = load_fly("fly_longmont")
    assert (cfg.rows, cfg.cols, cfg.agents, cfg.runs, cfg.steps) == (10, 10, (1, 4), 8, 400)
    assert cfg.flight_image.startswith("wv2")  # the flight image is never the map's (WorldView-3)


@pytest.mark.parametrize("raw, fragment", [
    ({"flight": {"airspeed": 10}}, "flight.airspeed"),
    ({"flight": {"airspeed_m_s": -1.0}}, "flight.airspeed_m_s"),
    ({"sensing": {"descriptor": "pixels"}}, "sensing.descriptor"),
    ({"odometry": {"odometry_accuracy": 1.5}}, "odometry.odometry_accuracy"),
    ({"bogus": {}}, "bogus"),
    ({"agents": [0]}, "agents"),
    ({"flight": {"wind_m_s": [1.0]}}, "flight.wind_m_s"),
    ({"sensing": {"heading_aware": "yes"}}, "sensing.heading_aware"),
    ({"guidance": {"policy": "landing"}}, "guidance.policy"),  # no landing guidance in flight
    ({"guidance": {"policy": 3}}, "guidance.policy"),
    ({"guidance": {"view_channel": "fuzzy"}}, "guidance.view_channel"),
    ({"guidance": {"temperature": 0.0}}, "guidance.temperature"),
    ({"guidance": {"temperature": 1.5}}, "guidance.temperature"),
    ({"guidance": {"temperature": float("nan")}}, "guidance.temperature"),
    ({"guidance": {"autopilot": 1}}, "guidance.autopilot"),
    ({"guidance": {"depth": 2}}, "guidance.depth"),
    ({"guidance": "information"}, "guidance"),
    ({"odometry": {"motion": "teleport"}}, "odometry.motion"),
])
def test_a_bad_fly_key_is_a_config_error_naming_it(raw, fragment):
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        parse_fly(raw)


# --- truth ------------------------------------------------------------------------------------------------------

def test_parafoil_always_advances_turns_within_its_limit_sinks_and_stays_over_the_map():
    cfg = FlyConfig(airspeed_m_s=12.0, glide_ratio=4.0, start_altitude_m=1000.0, min_altitude_m=100.0,
                    max_turn_rate_deg_s=5.0)
    f = ParafoilFlight(cfg, BOUNDS, _rngs(16))
    prev = (f.x.copy(), f.y.copy(), f.heading.copy(), f.altitude.copy())
    for _ in range(600):
        f.step()
        step = np.hypot(f.x - prev[0], f.y - prev[1])
        np.testing.assert_allclose(step, 12.0, rtol=1e-9)  # always advancing at airspeed (no wind)
        turn = (f.heading - prev[2] + 180) % 360 - 180
        assert np.all(np.abs(turn) <= 5.0 + 1e-9)
        np.testing.assert_allclose(f.altitude, np.maximum(prev[3] - 3.0, 100.0))  # sink = v / glide ratio
        prev = (f.x.copy(), f.y.copy(), f.heading.copy(), f.altitude.copy())
        left, bottom, right, top = BOUNDS
        assert np.all((f.x > left) & (f.x < right) & (f.y > bottom) & (f.y < top))
    assert np.ptp(f.heading) > 90  # it does turn


def test_wind_drifts_the_ground_track():
    cfg = FlyConfig(wind_m_s=(3.0, 0.0), turn_noise_deg_s=0.0, edge_margin_m=0.0)
    f = ParafoilFlight(cfg, (0.0, 0.0, 1e6, 1e6), _rngs(4))
    x0, y0, h = f.x.copy(), f.y.copy(), f.heading.copy()
    f.step()
    np.testing.assert_allclose(f.x - x0, 10 * np.sin(np.radians(h)) + 3.0)
    np.testing.assert_allclose(f.y - y0, 10 * np.cos(np.radians(h)))


def test_adding_agents_never_changes_an_agents_own_flight():
    cfg = FlyConfig()
    a, b = ParafoilFlight(cfg, BOUNDS, _rngs(1)), ParafoilFlight(cfg, BOUNDS, _rngs(4))
    for _ in range(50):
        oa, ob = a.step(), b.step()
        assert a.x[0] == b.x[0] and a.pose.roll[0] == b.pose.roll[0] and oa.turn_deg[0] == ob.turn_deg[0]


def test_grid_odometry_advances_once_per_tile_and_turns_once_per_heading_step():
    moves = ((0, 0), (-1, 0), (1, 0), (0, 1), (-1, 1), (1, 1))
    odo = GridOdometry(1, moves, 100.0)
    reports = [int(odo.report(Odometry(np.zeros(1), np.full(1, 10.0)))[0]) for _ in range(30)]
    assert reports.count(moves.index((0, 1))) == 3 and reports.count(-1) == 27
    assert [i for i, r in enumerate(reports) if r >= 0] == [9, 19, 29]
    odo = GridOdometry(1, moves, 100.0)
    reports = [int(odo.report(Odometry(np.full(1, 5.0), np.zeros(1)))[0]) for _ in range(18)]  # 90 deg right
    assert reports.count(moves.index((1, 0))) == 2 and reports.count(-1) == 16


def test_the_dwell_advances_with_the_chance_of_having_crossed_a_tile_boundary():
    moves = ((0, 0), (-1, 0), (1, 0), (0, 1), (-1, 1), (1, 1))
    w = dwell_odometry(moves, np.array([0, 1, 0]), np.array([10.0, 10.0, 0.0]), 100.0, 0.5)
    # 10 m of a 100 m tile: advance 0.1, stay 0.9 on the reported turn; 0.1 * (1 - 0.5) spread over all moves
    other = 0.1 * 0.5
    np.testing.assert_allclose(w[0], (1 - other) * np.array([0.9, 0, 0, 0.1, 0, 0]) + other / 6)
    np.testing.assert_allclose(w[1], (1 - other) * np.array([0, 0, 0.9, 0, 0, 0.1]) + other / 6)
    np.testing.assert_allclose(w[2], [1, 0, 0, 0, 0, 0])  # nothing flown: nothing moves
    # through the filter's own prediction: flying a tile's length straight east from the middle of a
    # long row moves the mean column by one tile, spread over the neighbours (the boundary unknown)
    from massol.agent import steps
    from massol.core.motion import MotionModel

    model = MotionModel(1, 40, "nonholonomic", moves)
    b = np.zeros((1, 40, 8))
    b[0, 20, 2] = 1.0  # heading state 2: east
    for _ in range(10):
        b = steps.predict(b, model, odometry_weights=dwell_odometry(moves, np.zeros(1, int), np.full(1, 10.0),
                                                                     100.0, 1.0)[0])
    col = b.sum(axis=(0, 2))
    assert col @ np.arange(40) == pytest.approx(21.0) and 0.3 < col[21] < 0.5 and col[20] > 0.3
    # the weights of a single reported move give section 5.6's reweighting exactly
    from massol.core.motion import odometry_likelihood

    np.testing.assert_allclose(steps.predict(b, model, odometry_weights=odometry_likelihood(np.array(3), 6, 0.7)),
                               steps.predict(b, model, np.array(3), 0.7))


# --- camera -----------------------------------------------------------------------------------------------------

def _tile_image(px_per_tile=50, rows=10, cols=10, seed=0):
    """A georeferenced RGB image whose tiles are distinct flat colours with a little texture."""
    rng = np.random.default_rng(seed)
    colours = rng.integers(20, 235, (rows, cols, 3))
    img = np.repeat(np.repeat(colours, px_per_tile, 0), px_per_tile, 1)
    img = img + rng.integers(-10, 11, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), colours


def test_a_nadir_crop_at_the_tile_centre_shows_that_tile():
    from massol.flight.render import FlightCamera

    img, colours = _tile_image()
    cam = FlightCamera(img, BOUNDS, 10, 10, fov_deg=60.0, frame_px=320, crop_px=32, max_depth=3)
    x, y = cam.tile_centre(3, 6)
    frame = cam.render(x, y, 300.0, 0.0, 0.0, 0.0)
    centres, h = cam.body_offsets(0.0)
    crop = cam.crops(frame, centres[:1], 300.0, 0.0, 0.0)[0]
    inner = crop[8:24, 8:24].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(inner, colours[3, 6], atol=12)
    # flying east, the tile ahead (depth 1, straight on) is the tile to the east
    centres, h = cam.body_offsets(90.0)
    assert h == 2
    frame = cam.render(x, y, 600.0, 0.0, 0.0, 90.0)
    ahead = cam.crops(frame, centres[2:3], 600.0, 0.0, 0.0)[0]
    np.testing.assert_allclose(ahead[8:24, 8:24].reshape(-1, 3).mean(axis=0), colours[3, 7], atol=15)


def test_the_adjacent_depth_shrinks_as_the_parafoil_descends():
    from massol.flight.render import FlightCamera

    img, _ = _tile_image()
    cam = FlightCamera(img, BOUNDS, 10, 10, fov_deg=60.0, frame_px=320, crop_px=32, max_depth=3)
    centres, _ = cam.body_offsets(30.0)
    depths = [cam.depth(centres, a, 0.0, 0.0) for a in (1500.0, 900.0, 600.0, 300.0, 120.0)]
    assert depths == sorted(depths, reverse=True) and depths[0] == 3 and depths[-1] == 0


# --- metrics ----------------------------------------------------------------------------------------------------

def test_calibration_keys_against_a_hand_computed_example():
    p_true = np.array([0.5, 0.25, 0.95, 0.0])
    p_map = np.array([0.5, 0.6, 0.95, 0.92])
    ok = np.array([True, False, True, False])
    out = calibration_keys(p_true, p_map, ok)
    from massol.core.metrics import LOG_SCORE_CAP

    assert out["log_score"] == pytest.approx(np.mean([1.0, 2.0, -np.log2(0.95), LOG_SCORE_CAP]))
    assert out["confident_wrong"] == pytest.approx(0.25)
    # bins: 0.5 -> [0.5, 0.6) acc 1; 0.6 -> [0.6, 0.7) acc 0; 0.95 and 0.92 -> [0.9, 1.0] acc 0.5
    ece = (abs(1 - 0.5) + abs(0 - 0.6) + 2 * abs(0.5 - (0.95 + 0.92) / 2)) / 4
    assert out["calibration_error"] == pytest.approx(ece)


# --- a whole flight over the synthetic image ------------------------------------------------------------------

class HistogramClassifier:
    """Stand-in for the network: an 8-bin histogram of each channel (24 numbers summing to one)."""

    name = "histogram"
    categories = tuple(f"c{i}" for i in range(24))

    def classify(self, images, batch_size=32):
        from massol.vision.classifier import Classification

        out = []
        for im in images:
            h = np.concatenate([np.bincount(im[..., c].ravel() // 32, minlength=8) for c in range(3)]).astype(float)
            out.append((h + 1e-3) / (h + 1e-3).sum())
        return Classification(np.array(out), None)


def _synthetic_data(flat: bool = False):
    from massol.world.semantic_map import SemanticMap

    img, _ = _tile_image(seed=1)
    if flat:
        img = np.full_like(img, 128)
    clf = HistogramClassifier()
    tiles = [img[r * 50:(r + 1) * 50, c * 50:(c + 1) * 50] for r in range(10) for c in range(10)]
    probs = clf.classify(tiles).probs.reshape(10, 10, -1)
    m = SemanticMap(probs=probs, categories=clf.categories, classifier=clf.name, tile_size_m=100.0, bounds=BOUNDS,
                    crs="EPSG:32613")
    return FlyData(m, img, BOUNDS, clf, map_rgb=img)


def _small_cfg(**kw):
    base = dict(agents=(1, 3), runs=1, steps=120, descriptor="probs", distance="euclidean", likelihood="exponential",
                heading_aware=False, crop_px=32, frame_px=200, start_altitude_m=700.0, roll_sd_deg=1.0,
                pitch_sd_deg=1.0)
    base.update(kw)
    return FlyConfig(**base)


def test_a_flight_localizes_in_metres_with_every_view_new():
    # the exponential likelihood's temperature and floor: fit on frames of the map's image
    res = fly(_small_cfg(calibration_frames=40), _synthetic_data())
    assert res.sensor["calibration"] == "map_frames" and res.sensor["tau"] > 0
    rows = {r["agents"]: r for r in res.rows}
    for r in rows.values():
        assert r["distinct_view_fraction"] == 1.0  # continuous poses: no two crops alike
        assert r["error_m_late_median"] < 120.0  # a blind guess on the 1 km square is about 380 m
        for key in ("log_score", "confident_wrong", "calibration_error"):
            assert np.isfinite(r[key]) and key + "_se" in r
    series = {s["agents"]: s for s in res.series}
    assert len(series[3]["error_m"]) == 120


def test_the_sub_tile_dwell_is_less_confidently_wrong_than_predicting_on_grid_move_reports():
    # the same flights and frames; the grid-move reports put the tile change where 120.7 m have been
    # flown, not where the boundary is, and the belief is sure of a tile the parafoil has left
    data = _synthetic_data()
    report = {r["agents"]: r for r in fly(_small_cfg(calibration_frames=40), data).rows}
    dwell = {r["agents"]: r for r in fly(_small_cfg(calibration_frames=40, odometry_motion="dwell"), data).rows}
    for n, r in dwell.items():
        assert r["error_m_late_median"] < 120.0
        assert r["log_score"] < report[n]["log_score"] and r["confident_wrong"] < report[n]["confident_wrong"]
        assert r["fraction_within_tile"] >= report[n]["fraction_within_tile"] - 0.05


def test_a_uniform_flight_image_repeats_views_and_the_fraction_says_so():
    cfg = _small_cfg(steps=20, agents=(1,), roll_sd_deg=0.0, pitch_sd_deg=0.0, yaw_sd_deg=0.0)
    data = _synthetic_data(flat=True)
    tr = fly_run(cfg, data, 0, __import__("massol.sensors.descriptor_world", fromlist=["x"]).LiveDescriptorSensor.of_map(
        data.world_map, "probs", "euclidean", "inverse"))
    assert tr.distinct_view_fraction < 0.5


# --- the command --------------------------------------------------------------------------------------------------

def test_massol_fly_refuses_a_bad_key_with_exit_2(tmp_path, capsys):
    from massol.cli.main import main

    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[flight]\nairspeed_m_s = "fast"\n')
    assert main(["fly", "--config", str(bad), "--json", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("massol: error:") and "flight.airspeed_m_s" in err
    assert main(["fly", "--config", "fly_longmont", "--runs", "0", "--json", str(tmp_path / "r.json")]) == 2
    assert not (tmp_path / "r.json").exists()


def _longmont_or_skip() -> None:
    """Skip unless the classifier runtime, rasterio and the Longmont imagery are here."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("rasterio")
    from massol.vision.datasets import DataError, longmont_paths

    try:
        longmont_paths()
    except DataError as e:
        pytest.skip(str(e))


def test_massol_fly_over_longmont_writes_json_gif_geojson_and_plot(tmp_path):
    import json

    _longmont_or_skip()
    from massol.cli.main import main

    out = tmp_path / "fly"
    argv = ["fly", "--config", "fly_longmont", "--runs", "1", "--steps", "6", "--agents", "1,2", "--quiet",
            "--json", str(out / "r.json"), "--gif", str(out / "f.gif"), "--geojson", str(out / "t.geojson"),
            "--plot", str(out / "e.png")]
    assert main(argv) == 0
    payload = json.loads((out / "r.json").read_text())
    rows = {r["agents"]: r for r in payload["results"]}
    assert set(rows) == {1, 2}
    for key in ("error_m_median", "error_m_late_median", "error_m_final", "fraction_within_tile",
                "distinct_view_fraction", "log_score", "confident_wrong", "calibration_error"):
        assert key in rows[2] and key + "_se" in rows[2]
    assert rows[1]["distinct_view_fraction"] == 1.0
    assert len(payload["series"][0]["error_m"]) == 6
    # the sensor was fit on the map's own image (WorldView-3), and the JSON says how
    assert payload["sensor"]["calibration"] == "map_frames" and payload["sensor"]["tau"] > 0
    assert payload["config"]["flight_image"] == "wv2_mul"
    geo = json.loads((out / "t.geojson").read_text())
    lon, lat = np.array(geo["features"][0]["geometry"]["coordinates"]).T
    assert np.all((lon > -105.2) & (lon < -105.0) & (lat > 40.1) & (lat < 40.2))  # Longmont, Colorado
    assert (out / "f.gif").read_bytes()[:3] == b"GIF" and (out / "e.png").stat().st_size > 0
    assert not list(out.glob(".*"))  # no temporary file left behind


# --- the flight sensor's fit (massol.flight.calibrate) ------------------------------------------------------------

def test_fit_tau_outlier_recovers_the_temperature_and_floor_that_made_the_data():
    from scipy.special import logsumexp

    from massol.flight.calibrate import fit_tau_outlier

    rng = np.random.default_rng(3)
    Q, N, tau, eps = 3000, 100, 0.05, 0.02
    d = rng.uniform(0.2, 0.6, (Q, N))
    # draw each query's true state from the sensor's own normalised likelihood
    L = (1 - eps) * np.exp(-(d - d.min(axis=1, keepdims=True)) / tau) + eps
    logp = np.log(L) - logsumexp(np.log(L), axis=1, keepdims=True)
    truth = np.array([rng.choice(N, p=np.exp(row)) for row in logp])
    t_hat, e_hat, _ = fit_tau_outlier(d, truth, 10, 10, outliers=(0.0, 0.005, 0.02, 0.08))
    assert t_hat == pytest.approx(tau, rel=0.2) and e_hat == 0.02


def _synthetic_map_data(seed_img: int = 1):
    """Synthetic data whose flight image is NOT the map's image (the map's is the seed_img tiles)."""
    data = _synthetic_data()
    img, _ = _tile_image(seed=seed_img)
    data.map_rgb, data.map_bounds = img, BOUNDS
    return data


def test_the_flight_sensor_is_fit_on_the_maps_image_never_the_flight_image_nor_its_seed():
    from massol.flight.run import flight_sensor

    cfg = replace(_small_cfg(), calibration_frames=40)
    data = _synthetic_map_data()
    _, fit = flight_sensor(cfg, data)
    assert fit["calibration"] == "map_frames" and fit["tau"] > 0 and 0 <= fit["outlier"] < 1 and fit["crops"] > 40
    # the flight image replaced by noise, the flight's seed changed: the same fit
    noisy = _synthetic_map_data()
    noisy.flight_rgb = np.random.default_rng(0).integers(0, 256, noisy.flight_rgb.shape, dtype=np.uint8)
    _, fit_noisy = flight_sensor(replace(cfg, seed=12345), noisy)
    assert fit_noisy == fit
    # another map image: another fit (it is the map's image the sensor is fit on)
    other = _synthetic_map_data()
    other.map_rgb = np.ascontiguousarray(other.map_rgb[:, :, ::-1])
    _, fit_other = flight_sensor(cfg, other)
    assert fit_other["tau"] != fit["tau"]
    # the registered-tile fit of the previous version is still there on request
    from massol.world.semantic_map import MapError

    with pytest.raises(MapError, match="per-heading"):  # the synthetic map has no rotated tiles to fit on
        flight_sensor(replace(cfg, calibration="map_tiles"), data)


def test_the_batched_run_equals_classifying_each_step_as_it_comes():
    from massol.flight.run import flight_sensor

    cfg = _small_cfg(steps=60, frame_every=2, calibration_frames=30)
    data = _synthetic_map_data()
    sensor, _ = flight_sensor(cfg, data)
    fast = fly_run(cfg, data, 0, sensor)
    slow = fly_run(cfg, data, 0, sensor, stream=True)
    for n in fast.teams:
        a, b = fast.teams[n], slow.teams[n]
        np.testing.assert_allclose(a.p_map, b.p_map, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.p_true, b.p_true, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(a.est_xy, b.est_xy)
    assert fast.distinct_view_fraction == slow.distinct_view_fraction == 1.0


def test_frame_every_classifies_fewer_frames_at_the_same_evidence_per_second():
    from massol.flight.run import fly_views

    data = _synthetic_map_data()
    every1 = fly_views(_small_cfg(steps=120), data, 0)
    every4 = fly_views(_small_cfg(steps=120, frame_every=4), data, 0)
    np.testing.assert_array_equal(every1.moves, every4.moves)  # the same flights
    between1 = every1.observed & (every1.moves < 0)
    between4 = every4.observed & (every4.moves < 0)
    assert between4.sum() < 0.35 * between1.sum() and len(every4.crops) < len(every1.crops) - 2 * between4.sum()
    assert np.all(every1.weight[between1] == pytest.approx(0.1))
    assert set(np.round(every4.weight[between4], 9)) <= {0.1, 0.2, 0.3, 0.4}
    # the power-weighted evidence between moves is the same, but for the last < 4 steps before each move
    w1, w4, moves = every1.weight[between1].sum(), every4.weight[between4].sum(), (every1.moves >= 0).sum()
    assert w1 - 0.3 * moves - 1e-9 <= w4 <= w1 + 1e-9 and w4 > 0.5 * w1


# --- guidance in flight (massol.flight.guide) -----------------------------------------------------------------------

def test_the_autopilot_turns_one_heading_step_by_its_measured_turn_then_flies_straight():
    from massol.flight.guide import Autopilot

    cfg = FlyConfig(turn_noise_deg_s=0.0, heading_sd_deg=0.0, distance_sd=0.0)
    big = (0.0, 0.0, 100000.0, 100000.0)  # far from any edge: no geofence
    f = ParafoilFlight(cfg, big, _rngs(3))
    pilot = Autopilot(3, 45.0 * 10.0 / 120.7, cfg.dt_s)
    for k, turn in enumerate((-1, 0, 1)):
        pilot.command(k, turn)
    start = f.heading.copy()
    rates = []
    for _ in range(30):
        rates.append(pilot.turn_rate())
        odo = f.step(pilot.turn_rate())
        pilot.flown(odo.turn_deg)
    turned = (f.heading - start + 180) % 360 - 180
    np.testing.assert_allclose(turned, [-45.0, 0.0, 45.0], atol=1e-9)
    rates = np.array(rates)
    assert np.abs(rates).max() <= 45.0 * 10.0 / 120.7 + 1e-12 and np.all(rates[-15:] == 0)  # then straight


def test_a_guided_agent_flies_the_best_feasible_command():
    from massol.core.motion import MotionModel
    from massol.flight.guide import choose_command
    from massol.flight.run import MOVES

    motion = MotionModel(10, 10, "nonholonomic", MOVES)

    class Fixed:
        tolerance = 0.05

        def __init__(self, score):
            self.score = np.array([score])

        def scores(self, belief, depth, heard):
            return self.score

    belief = np.full((10, 10, 8), 1 / 800)
    # an in-place move scores best, but a parafoil always advances: the best advancing move is flown
    assert MOVES[choose_command(Fixed([0.0, 0.0, 0.0, 0.5, 0.3, 0.9]), motion, belief, 0.5, 3, [])] == (-1, 1)
    # scores within the tolerance are ties, broken by the uniform
    picks = {choose_command(Fixed([0.0, 0.0, 0.0, 0.31, 0.3, 0.9]), motion, belief, u, 3, []) for u in (0.1, 0.9)}
    assert {MOVES[m] for m in picks} == {(0, 1), (-1, 1)}


def test_the_planners_views_of_the_map_credit_what_the_filter_takes():
    from massol.agent.guidance import planning_channel
    from massol.flight.guide import reference_views
    from massol.flight.run import flight_sensor

    cfg = _small_cfg(calibration_frames=30)
    data = _synthetic_map_data()
    sensor, _ = flight_sensor(cfg, data)
    views = reference_views(sensor)
    assert views.world.log_likelihood.shape == (100, 1, 8, 10, 10, 1)
    hard = planning_channel(views, 1.0, "hard")
    soft_full = planning_channel(views, 1.0, "soft")
    soft_weak = planning_channel(views, cfg.evidence_weight * 0.1, "soft")
    for ch in (hard, soft_full, soft_weak):
        np.testing.assert_allclose(ch.prob.sum(axis=-1), 1.0)
    # a map tile's own descriptor matches itself best; the filter's likelihood raised to a small
    # power tells less about the tile (higher conditional entropy) than at full power
    np.testing.assert_allclose(hard.prob[np.arange(100), 0, np.arange(100)], 1.0)
    assert hard.entropy.mean() < soft_full.entropy.mean() < soft_weak.entropy.mean()


@pytest.mark.parametrize("policy", ["information", "cooperative"])
def test_guided_parafoils_fly_feasible_commands_each_team_its_own_flight(policy):
    from massol.flight.run import MOVES, fly_run_guided, flight_sensor

    cfg = _small_cfg(steps=60, calibration_frames=30, guidance=policy)
    data = _synthetic_map_data()
    sensor, _ = flight_sensor(cfg, data)
    tr = fly_run_guided(cfg, data, 0, sensor)
    for n, team in tr.teams.items():
        assert np.all(team.moves[0] >= 0)  # every agent decides at the start
        chosen = team.moves[team.moves >= 0]
        assert len(chosen) > 3 * 3 and all(MOVES[m][1] == 1 for m in chosen)  # a decision per tile flown
        assert np.isfinite(team.error_m).all() and team.error_m[len(team.error_m) // 2:].mean() < 200
    # the same starts, then each team size flies where its own beliefs send it
    np.testing.assert_allclose(tr.teams[1].true_xy[0], tr.teams[3].true_xy[0])
    unguided = fly_run(cfg.__class__(**{**cfg.__dict__, "guidance": "random"}), data, 0, sensor)
    assert not np.allclose(unguided.true_xy, tr.true_xy)


def test_massol_fly_guidance_over_longmont_writes_its_files(tmp_path):
    import json

    _longmont_or_skip()
    from massol.cli.main import main

    out = tmp_path / "fly"
    argv = ["fly", "--config", "fly_longmont", "--runs", "1", "--steps", "8", "--agents", "1,2", "--quiet",
            "--guidance", "cooperative", "--json", str(out / "r.json"), "--gif", str(out / "f.gif"),
            "--geojson", str(out / "t.geojson")]
    assert main(argv) == 0
    payload = json.loads((out / "r.json").read_text())
    assert payload["config"]["guidance"] == "cooperative"
    assert {r["agents"] for r in payload["results"]} == {1, 2}
    names = [f["properties"].get("name", "") for f in json.loads((out / "t.geojson").read_text())["features"]]
    assert (out / "f.gif").read_bytes()[:3] == b"GIF" and len(names) == 2 + 2 + 2 + 2  # own tracks of the 1-teams
    assert main(["fly", "--config", "fly_longmont", "--guidance", "landing", "--json", str(out / "x.json")]) == 2
    assert not (out / "x.json").exists()
