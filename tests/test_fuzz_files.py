"""Fuzzing the loaders with generated bad files: semantic maps, weight tables,
scenario files, environments, images.  Every bad file is refused with a
MassolError (the CLI's exit 2) naming it; nothing else may escape, and no
temporary file is left behind.  Bounded to a few seconds."""

from __future__ import annotations

import io
import json
import math
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzz_helpers import leftovers, record
from massol.errors import MassolError
from massol.world.semantic_map import FORMAT, MapError, SemanticMap, load_map

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
CATS = ("valley", "hay", "lake")


def good_map(rows=3, cols=4, observed=None) -> SemanticMap:
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(len(CATS)), size=(rows, cols))
    return SemanticMap(probs=p, categories=CATS, classifier="test", tile_size_m=10.0,
                       bounds=(0.0, 0.0, 40.0, 30.0), crs="EPSG:32613", observed=observed)


def npz_bytes(header, **arrays) -> bytes:
    buf = io.BytesIO()
    if header is not None:
        arrays["header"] = np.array(json.dumps(header))
    np.savez(buf, **arrays)
    return buf.getvalue()


GOOD_HEADER = {"format": FORMAT, "categories": list(CATS), "classifier": "test", "tile_size_m": 10.0,
               "bounds": [0, 0, 40, 30], "crs": "EPSG:32613", "source": "", "notes": {}}
BAD_HEADER_VALUES = {  # values each header field must refuse
    "categories": [None, 0, "x", [1, 2, 3], ["a", "b"], {}, ["valley", "valley", "hay"]],
    "classifier": [None, 0, [], {}],
    "tile_size_m": [0, -1, math.inf, "x", [], True],
    "bounds": [0, "x", [1, 2], [0, 0, math.nan, 1], [0, 0, "a", 1], {}],
    "crs": [5, [], {}],
    "notes": [5, "x", []],
    "format": [None, 0, "massol-semantic-map/0"],
}


@st.composite
def bad_map_files(draw) -> bytes:
    """A map file broken in one of the ways the issue lists."""
    kind = draw(st.sampled_from(["empty", "truncated", "garbage", "no_probs", "no_header", "header_field",
                                 "header_missing", "nan", "dtype", "shape", "not_object", "observed"]))
    probs = good_map().probs
    if kind == "empty":
        return b""
    if kind == "truncated":
        data = npz_bytes(GOOD_HEADER, probs=probs)
        return data[:draw(st.integers(1, len(data) - 30))]  # the end record is 22 bytes
    if kind == "garbage":
        return draw(st.binary(min_size=1, max_size=300))
    if kind == "no_probs":
        return npz_bytes(GOOD_HEADER, embedding=probs)
    if kind == "no_header":
        return npz_bytes(None, probs=probs)
    if kind == "header_field":
        key = draw(st.sampled_from(sorted(BAD_HEADER_VALUES)))
        value = draw(st.sampled_from(BAD_HEADER_VALUES[key]))
        return npz_bytes({**GOOD_HEADER, key: value}, probs=probs)
    if kind == "header_missing":
        key = draw(st.sampled_from(["categories", "classifier", "format"]))
        return npz_bytes({k: v for k, v in GOOD_HEADER.items() if k != key}, probs=probs)
    if kind == "nan":
        p = probs.copy()
        p[draw(st.integers(0, 2)), draw(st.integers(0, 3)), 0] = draw(st.sampled_from([math.nan, math.inf, -0.5]))
        return npz_bytes(GOOD_HEADER, probs=p)
    if kind == "dtype":
        dtype = draw(st.sampled_from(["U3", "complex128", "S2"]))
        return npz_bytes(GOOD_HEADER, probs=probs.astype(dtype))
    if kind == "shape":
        shape = draw(st.sampled_from([(12,), (3, 4), (3, 4, 2), (0, 4, 3), (3, 4, 3, 1)]))
        return npz_bytes(GOOD_HEADER, probs=np.full(shape, 1.0 / max(shape[-1], 1)))
    if kind == "not_object":
        buf = io.BytesIO()
        np.savez(buf, header=np.array(json.dumps([1, 2])), probs=probs)
        return buf.getvalue()
    return npz_bytes(GOOD_HEADER, probs=probs, observed=draw(st.sampled_from(
        [np.zeros((3, 4), bool), np.ones((2, 2), bool), np.ones((3, 4), np.float64)])))


@FUZZ
@given(data=bad_map_files())
def test_bad_map_files_are_refused_by_name(tmp_path, data):
    path = tmp_path / "m.npz"
    path.write_bytes(data)
    with pytest.raises(MapError) as e:
        load_map(path)
    assert str(path) in str(e.value)
    record("map files", "refused")


def test_a_map_saves_atomically_and_keeps_its_unobserved_mask(tmp_path):
    obs = np.ones((3, 4), bool)
    obs[0, 0] = False
    m = good_map(observed=obs)
    m.save(tmp_path / "a.npz")
    assert (load_map(tmp_path / "a.npz").observed == obs).all()
    with pytest.raises(MassolError):  # a folder where the file should go: refused, nothing left behind
        m.save(tmp_path)
    assert not leftovers(tmp_path)
    record("map files", "ok")


def test_unobserved_tiles_get_a_neutral_descriptor_likelihood():
    from massol.sensors.descriptor_world import neutral_where_unobserved

    rng = np.random.default_rng(1)
    maps = np.log(rng.uniform(0.1, 1, (12 * 8, 3, 4, 1)))
    neutral = np.log(rng.uniform(0.1, 1, 12 * 8))
    map_obs = np.ones((3, 4), bool)
    map_obs[1, 2] = False
    q_obs = np.ones((3, 4), bool)
    q_obs[0, 1] = False
    out, nout = neutral_where_unobserved(maps, neutral, map_obs, q_obs)
    seen = np.repeat(q_obs.ravel(), 8)
    assert np.allclose(out[seen, 1, 2, 0], neutral[seen])  # unobserved map tile: the neutral factor
    assert (out[~seen] == 0).all() and (nout[~seen] == 0).all()  # unobserved query tile: no evidence
    assert np.array_equal(out[seen][:, map_obs], maps[seen][:, map_obs])  # the rest unchanged


# --- weight tables ------------------------------------------------------------------------------------------------

TOML_VALUES = st.sampled_from(['1', '"good"', '[1, 2]', '["a", 3]', 'nan', 'inf', '-1', '2.5', 'true', '{ a = 1 }',
                               '["valley"]', '0.3'])


@FUZZ
@given(key=st.sampled_from(["default", "good", "bad", "good_weight", "bad_weight", "name", "weights"]), value=TOML_VALUES)
def test_weight_tables_with_wrong_types_are_refused(tmp_path, key, value):
    from massol.landing.sites import LandingError, load_weights

    path = tmp_path / "w.toml"
    path.write_text(f"{key} = {value}\n")
    try:
        table = load_weights(path)
    except LandingError as e:
        assert str(path) in str(e)
        record("weight tables", "refused")
        return
    record("weight tables", "ok")
    assert all(0 <= v <= 1 and math.isfinite(v) for v in table.weights.values())
    assert 0 <= table.default <= 1


# --- scenario files -------------------------------------------------------------------------------------------------

SCENARIO_KEYS = ["p", "agents", "runs", "steps", "seed", "world.rows", "world.cols", "world.sets",
                 "world.correlation_length", "world.kind", "cooperation.epsilon", "cooperation.sigma",
                 "cooperation.drop_rate", "cooperation.silent_agents", "cooperation.late_agents",
                 "cooperation.outlier", "motion.odometry_accuracy", "sensing.tau"]
SCENARIO_VALUES = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, -1, 0, 10**9, 10**30, 1e300, "x", True,
                                             [], 0.5, 3, 2]), st.integers(-5, 50), st.floats(allow_nan=True))


@FUZZ
@given(changes=st.dictionaries(st.sampled_from(SCENARIO_KEYS), SCENARIO_VALUES, min_size=1, max_size=4))
def test_scenarios_are_valid_or_refused_never_silently_wrong(changes):
    from massol.sim.memory import estimate_bytes
    from massol.sim.scenario import ConfigError, parse_sweep

    raw = {"agents": 2, "world": {"kind": "correlated", "sets": 3}, "cooperation": {}}
    for key, value in changes.items():
        if "." in key:
            sec, sub = key.split(".")
            raw.setdefault(sec, {})[sub] = value
        else:
            raw[key] = value
    try:
        sweep = parse_sweep(raw)
    except ConfigError:
        record("scenarios", "refused")
        return
    record("scenarios", "ok")
    for _, sc in sweep.points():
        for name in ("p", "epsilon", "sigma", "drop_rate", "correlation_length", "outlier"):
            assert math.isfinite(getattr(sc, name)), (name, changes)
        assert sc.silent_agents + sc.late_agents <= sc.agents
        assert estimate_bytes(sc, 1, 1) > 0


def test_scenario_paths_resolve_from_the_scenario_file(tmp_path, monkeypatch):
    from massol.sim.scenario import load_sweep

    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "s.toml").write_text('[world]\nkind = "semantic"\nmap = "maps/m.npz"\n'
                                             'queries = ["maps/q.npz"]\n[cooperation]\nbroadcast = "raw"\n')
    monkeypatch.chdir(tmp_path)
    sc = load_sweep(tmp_path / "sub" / "s.toml").base
    assert sc.semantic_map == str(tmp_path / "sub" / "maps" / "m.npz")
    assert sc.semantic_queries == (str(tmp_path / "sub" / "maps" / "q.npz"),)


def test_a_run_that_does_not_fit_in_memory_is_refused_with_the_figure(monkeypatch):
    from massol.sim.harness import simulate
    from massol.sim.scenario import parse_sweep

    monkeypatch.setenv("MASSOL_MEMORY_LIMIT_GB", "0.05")
    sc = parse_sweep({"agents": 4, "runs": 10, "steps": 2, "world": {"rows": 1000, "cols": 1000}}).base
    with pytest.raises(MassolError, match=r"needs about [0-9.]+ GB of memory, more than the 0.05 GB"):
        simulate(sc)


# --- environments (massol entropy) --------------------------------------------------------------------------------

@FUZZ
@given(text=st.text(alphabet=" ab1\n\t#\x00é", max_size=60))
def test_environment_files_parse_or_are_refused(tmp_path, text):
    from massol.app.entropy import load_environment

    path = tmp_path / "env.txt"
    path.write_text(text)
    try:
        labels = load_environment(path)
    except MassolError:
        record("environments", "refused")
        return
    record("environments", "ok")
    assert labels.ndim == 2 and labels.max() >= 1


# --- images -----------------------------------------------------------------------------------------------------------

rasterio = pytest.importorskip("rasterio")


def geotiff(path, data, nodata=None, crs="EPSG:32613", west=500000.0, north=4400000.0, pixel=1.0):
    from rasterio.transform import from_origin

    with rasterio.open(path, "w", driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0],
                       dtype=data.dtype, crs=crs, transform=from_origin(west, north, pixel, pixel),
                       nodata=nodata) as ds:
        ds.write(data)
    return path


@st.composite
def bad_images(draw, tmp):
    import cv2

    kind = draw(st.sampled_from(["empty", "garbage", "truncated_png", "truncated_jpeg", "all_nodata", "huge_png"]))
    path = tmp / f"img_{kind}.{'jpg' if 'jpeg' in kind else 'tif' if kind == 'all_nodata' else 'png'}"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(draw(st.binary(min_size=1, max_size=200)))
    elif kind.startswith("truncated"):
        img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
        ok, enc = cv2.imencode(path.suffix, img)
        data = enc.tobytes()
        path.write_bytes(data[:draw(st.integers(len(data) // 4, len(data) - 16))])
    elif kind == "all_nodata":
        geotiff(path, np.zeros((3, 32, 32), np.uint16), nodata=0)
    else:  # a PNG whose header claims 200000 x 200000 pixels
        import struct
        import zlib

        ihdr = struct.pack(">IIBBBBB", 200000, 200000, 8, 2, 0, 0, 0)
        chunk = b"IHDR" + ihdr
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk
                         + struct.pack(">I", zlib.crc32(chunk)))
    return path


@FUZZ
@given(data=st.data())
def test_bad_images_are_refused(tmp_path, data):
    from massol.vision.imagery import ImageError, read_raster

    path = data.draw(bad_images(tmp_path))
    with pytest.raises(ImageError) as e:
        read_raster(path)
    assert str(path) in str(e.value)
    record("images", "refused")


def test_nodata_is_honoured_and_coverage_checked(tmp_path):
    from massol.vision.imagery import ImageError, read_raster, tile_valid_fraction

    data = np.random.default_rng(0).integers(1, 4000, (3, 40, 40)).astype(np.uint16)
    data[:, :, :15] = 0  # the western 15 columns are nodata
    path = geotiff(tmp_path / "a.tif", data, nodata=0)
    r = read_raster(path)
    assert r.valid is not None and not r.valid[:, :15].any() and r.valid[:, 15:].all()
    assert r.bands == (1, 2, 3) and any("bands 1,2,3" in n for n in r.notes)
    frac = tile_valid_fraction(r.valid, 2, 4)
    assert np.allclose(frac[:, 0], 0) and np.allclose(frac[:, 1], 0.5) and np.allclose(frac[:, 2:], 1)
    with pytest.raises(ImageError, match=r"50.0% of the map's area is missing \(short on the east side\)"):
        read_raster(path, bounds=(500020.0, 4399960.0, 500060.0, 4400000.0))  # half of it east of the image
    small = read_raster(path, bounds=(500020.0, 4399970.0, 500040.0, 4399990.0), bands=(3, 2, 1))
    assert small.rgb.shape == (20, 20, 3) and small.bands == (3, 2, 1)
    with pytest.raises(ImageError, match="cannot use bands"):
        read_raster(path, bands=(4, 2, 1))
    record("images", "refused")


def test_another_crs_is_reprojected_to_the_map(tmp_path):
    from rasterio.warp import transform_bounds

    from massol.vision.imagery import read_raster

    data = np.random.default_rng(0).integers(1, 255, (3, 200, 200)).astype(np.uint8)
    path = geotiff(tmp_path / "utm.tif", data, crs="EPSG:32613", pixel=10.0)
    l, b, r, t = transform_bounds("EPSG:32613", "EPSG:4326", 500500.0, 4398500.0, 501500.0, 4399500.0)
    out = read_raster(path, bounds=(l, b, r, t), crs="EPSG:4326")
    assert out.crs == "EPSG:4326" and any("reprojected" in n for n in out.notes)
    assert out.rgb.size > 0
    record("images", "ok")


def test_map_build_like_end_to_end(tmp_path, capsys):
    """``massol map build --like``: a flight image that holds the map's pixels inside a larger
    extent gives the map's own tiles back (aligned by georeference, not by pixel grid); one that
    covers half the map is refused with the shortfall and writes nothing; one in another CRS is
    reprojected to the map's, and that is announced."""
    from rasterio.warp import transform_bounds

    from massol.cli.main import main
    from massol.world.semantic_map import load_map

    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(5)
    # a smooth scene (features of ~10 m), so that resampling by a fraction of a pixel changes little,
    # while a misaligned or mirrored query would differ
    field = np.stack([gaussian_filter(rng.normal(size=(116, 116)), 5.0) for _ in range(3)])
    scene = (50 + 2950 * (field - field.min()) / np.ptp(field)).astype(np.uint16)
    inner = scene[:, 10:106, 10:106]
    map_img = geotiff(tmp_path / "map.tif", np.ascontiguousarray(inner))  # bounds 500000..500096 E
    big = geotiff(tmp_path / "big.tif", scene, west=499990.0, north=4400010.0)
    half = geotiff(tmp_path / "half.tif", np.ascontiguousarray(scene[:, :, :58]), west=499990.0, north=4400010.0)
    m_path, q_path = tmp_path / "map.npz", tmp_path / "q.npz"
    build = ["--grid", "3x3", "--classifier", "landcover"]
    assert main(["map", "build", str(map_img), "--out", str(m_path), *build]) == 0
    assert main(["map", "build", str(big), "--out", str(q_path), "--like", str(m_path), *build]) == 0
    m, q = load_map(m_path), load_map(q_path)
    assert q.bounds == m.bounds and q.crs == m.crs
    np.testing.assert_allclose(q.probs, m.probs, atol=1e-6)
    capsys.readouterr()

    refused = tmp_path / "refused.npz"
    assert main(["map", "build", str(half), "--out", str(refused), "--like", str(m_path), *build]) == 2
    err = capsys.readouterr().err
    assert "missing" in err and "east" in err and "Traceback" not in err
    assert not refused.exists() and not leftovers(tmp_path)

    # the same ground in geographic coordinates (about 1e-5 degree pixels): reprojected, announced
    l, b, r, t = transform_bounds("EPSG:32613", "EPSG:4326", 499990.0, 4399894.0, 500106.0, 4400010.0)
    from rasterio.transform import from_bounds
    from rasterio.warp import Resampling, reproject

    width, height = 160, 160
    geo = np.zeros((3, height, width), np.uint16)
    reproject(scene, geo, src_transform=rasterio.transform.from_origin(499990.0, 4400010.0, 1.0, 1.0),
              src_crs="EPSG:32613", dst_transform=from_bounds(l, b, r, t, width, height), dst_crs="EPSG:4326",
              resampling=Resampling.nearest)
    geo_path = tmp_path / "geo.tif"
    with rasterio.open(geo_path, "w", driver="GTiff", width=width, height=height, count=3, dtype=geo.dtype,
                       crs="EPSG:4326", transform=from_bounds(l, b, r, t, width, height)) as ds:
        ds.write(geo)
    g_path = tmp_path / "g.npz"
    assert main(["map", "build", str(geo_path), "--out", str(g_path), "--like", str(m_path), *build]) == 0
    out = capsys.readouterr()
    assert "reprojected" in out.out + out.err
    g = load_map(g_path)
    assert g.bounds == m.bounds and g.crs == m.crs
    from massol.vision.imagery import read_raster

    import cv2

    own = read_raster(map_img).rgb.astype(float)
    warped = read_raster(geo_path, bounds=m.bounds, crs=m.crs).rgb  # at the image's own ~0.7 m pixels
    warped = cv2.resize(warped, own.shape[1::-1], interpolation=cv2.INTER_AREA).astype(float)
    assert np.corrcoef(warped.ravel(), own.ravel())[0, 1] > 0.95  # the same ground, pixel for pixel
    assert np.abs(g.probs - m.probs).sum(axis=-1).mean() < 0.5 * np.abs(m.probs[::-1, ::-1] - m.probs).sum(axis=-1).mean()
    record("images", "ok")
