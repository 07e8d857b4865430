"""Own evidence that is earned (issue 9, item 4): the descriptor likelihood's temperature is
fitted on held-out tiles, never on the images it then scores, and map evaluate selects a sensor
on one half of the map and scores it on the other."""

import numpy as np
import pytest

from massol.sensors import descriptor as dsc
from massol.sensors.descriptor_world import (build_descriptor_world, cross_fitted_temperatures,
                                             calibrate_temperature, spatial_folds)
from massol.world.semantic_map import SemanticMap


def _maps(rows=6, cols=6, cats=8, shared=1.0, own=0.15, rotation=0.01, seed=3):
    """A map and two in-flight query maps (variants) of the same grid with
    per-heading descriptors.  Each query tile = the map tile + an error
    ``shared`` by every image of that tile (another season) + an error of its
    own per image; the map's own rotations differ from north-up by only
    ``rotation`` (so a temperature fitted on them is far too sharp)."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(rows, cols, cats))

    def semantic(x):
        p = np.exp(x) / np.exp(x).sum(-1, keepdims=True)
        return SemanticMap(probs=p[:, :, 0], categories=tuple(f"c{i}" for i in range(cats)), classifier="synthetic",
                           heading_probs=p, embedding=x[:, :, 0], heading_embedding=x)

    world = semantic(base[:, :, None] + rotation * rng.normal(size=(rows, cols, 8, cats)))
    season = shared * rng.normal(size=(rows, cols, 1, cats))
    queries = [semantic(base[:, :, None] + season + own * rng.normal(size=(rows, cols, 8, cats))) for _ in range(2)]
    return world, queries


def test_spatial_folds_split_west_from_east():
    f = spatial_folds(3, 4).reshape(3, 4)
    assert (f[:, :2] == 0).all() and (f[:, 2:] == 1).all()


def _single_and_grouped_fits(**maps):
    """Distances ``(2 n 8, n)`` of every in-flight image to every map tile, each
    image's true tile, and the exponential's temperature fitted per image
    and per tile group (a tile's images as one product)."""
    world, queries = _maps(**maps)
    n = world.rows * world.cols
    ref = world.descriptor("embedding").reshape(n, -1)
    q = np.concatenate([x.descriptor("embedding", True).reshape(n * 8, -1) for x in queries])
    tile = np.tile(np.repeat(np.arange(n), 8), 2)
    d = dsc.distances(q, ref, "euclidean")
    return d, tile, dsc.fit_temperature(d, tile, "exponential"), dsc.fit_temperature(d, tile, "exponential", groups=tile)


def test_a_shared_error_makes_the_grouped_temperature_softer():
    """The filter multiplies a tile's images as if independent; when they share
    an error, the temperature fitted on each image alone is too sharp for their
    product, and the grouped fit says so."""
    d, tile, single, grouped = _single_and_grouped_fits()
    assert grouped > 2 * single
    at_single = dsc.calibration(*dsc.group_posterior(dsc.log_likelihood(d, "exponential", tau=single), tile, tile))
    at_grouped = dsc.calibration(*dsc.group_posterior(dsc.log_likelihood(d, "exponential", tau=grouped), tile, tile))
    assert at_grouped["log_score"] < at_single["log_score"]
    assert at_single["confident_wrong"] > at_grouped["confident_wrong"]


def test_without_a_shared_error_the_grouped_fit_does_not_soften():
    """Images with independent errors: their product is already right at the
    single-image temperature, and the grouped fit is no softer."""
    d, tile, single, grouped = _single_and_grouped_fits(shared=0.0, own=1.2)
    assert grouped <= single
    at_single = dsc.calibration(*dsc.group_posterior(dsc.log_likelihood(d, "exponential", tau=single), tile, tile))
    assert at_single["confident_wrong"] == 0 and at_single["log_score"] < 0.01


def test_cross_fitted_temperature_never_sees_the_tiles_it_scores():
    """Change only the east half's in-flight images: the east tiles' temperature
    (fitted on the west) stays, the west tiles' (fitted on the east) moves."""
    world, queries = _maps()
    east = spatial_folds(world.rows, world.cols).reshape(world.rows, world.cols) == 1
    tau = cross_fitted_temperatures(world, queries, "embedding", "euclidean", "exponential")
    rng = np.random.default_rng(1)
    changed = []
    for q in queries:
        e = q.heading_embedding + np.where(east[..., None, None], 2.0 * rng.normal(size=q.heading_embedding.shape), 0)
        changed.append(SemanticMap(probs=q.probs, categories=q.categories, classifier=q.classifier,
                                   heading_probs=q.heading_probs, embedding=e[:, :, 0], heading_embedding=e))
    tau2 = cross_fitted_temperatures(world, changed, "embedding", "euclidean", "exponential")
    assert np.allclose(tau[east.ravel()], tau2[east.ravel()])
    assert not np.allclose(tau[~east.ravel()], tau2[~east.ravel()], rtol=0.05)


def test_the_held_out_temperature_reaches_the_sensor_table():
    world, queries = _maps()
    w = build_descriptor_world(world, queries, "embedding", "euclidean", "exponential", tau_fit="held-out")
    assert w.tau.shape == (world.rows * world.cols,) and len(np.unique(w.tau)) == 2
    inverse = build_descriptor_world(world, queries, "probs", "euclidean", "inverse", tau_fit="held-out")
    eq_5_2 = build_descriptor_world(world, queries, "probs", "euclidean", "inverse")
    assert eq_5_2.tau is None and not np.allclose(inverse.log_likelihood, eq_5_2.log_likelihood)
    with pytest.raises(ValueError, match="tau_fit"):
        build_descriptor_world(world, queries, tau_fit="flight")


def test_map_evaluate_detects_a_temperature_sharper_than_the_truth():
    """The map's own rotations are nearly identical, so the temperature fitted
    on them is far too sharp for in-flight images of another season: scored on
    held-out tiles, that sensor is confidently wrong and worse than a uniform
    belief once a tile's images are multiplied; the held-out fit is not."""
    from massol.vision.mapping import evaluate_queries

    world, queries = _maps()
    assert calibrate_temperature(world, "embedding", "euclidean") < 0.2
    rows = [r for r in evaluate_queries(world, queries) if (r["descriptor"], r["distance"], r["likelihood"],
                                                            r["matching"]) == ("embedding", "euclidean",
                                                                               "exponential", "rotated")]
    for half in ("west", "east"):
        by = {r["temperature"]: r for r in rows if r["scored"] == half}
        assert by["map"]["tile_log_score"] > by["map"]["uniform_bits"]
        assert by["map"]["tile_confident_wrong"] > 0.1
        assert by["held-out"]["tile_log_score"] < by["held-out"]["uniform_bits"]
        assert by["held-out"]["tile_confident_wrong"] <= 0.05


def test_map_evaluate_selects_on_one_half_and_scores_on_the_other():
    """Each half's selection uses only the other half's images: ruining the
    east half's images changes nothing about what the west half selected and
    the temperature it fitted, only how the selection scores on the east."""
    from massol.vision.mapping import evaluate_queries, selected_sensors

    world, queries = _maps()
    rows = evaluate_queries(world, queries)
    chosen = {r["scored"]: r for r in selected_sensors(rows)}
    assert set(chosen) == {"west", "east"}
    assert all(r["temperature"] == "held-out" and r["matching"] in ("rotated", "heading-aware")
               for r in chosen.values())
    east = spatial_folds(world.rows, world.cols).reshape(world.rows, world.cols) == 1
    rng = np.random.default_rng(2)
    ruined = []
    for q in queries:
        noise = np.where(east[..., None, None], 3.0 * rng.normal(size=q.heading_embedding.shape), 0)
        e, lp = q.heading_embedding + noise, np.log(q.heading_probs) + noise[..., :q.heading_probs.shape[-1]]
        p = np.exp(lp) / np.exp(lp).sum(-1, keepdims=True)
        ruined.append(SemanticMap(probs=p[:, :, 0], categories=q.categories, classifier=q.classifier,
                                  heading_probs=p, embedding=e[:, :, 0], heading_embedding=e))
    again = {r["scored"]: r for r in selected_sensors(evaluate_queries(world, ruined))}
    keys = ("descriptor", "distance", "likelihood", "matching", "tau", "selection_score")
    assert [again["east"][k] for k in keys] == pytest.approx([chosen["east"][k] for k in keys])
    assert again["east"]["tile_log_score"] > chosen["east"]["tile_log_score"]


def test_tau_fit_key_is_validated():
    from massol.sim.scenario import ConfigError, parse_sweep

    base = {"world": {"kind": "semantic", "map": "longmont"}, "motion": {"model": "nonholonomic"},
            "cooperation": {"broadcast": "raw", "epsilon": 0.02}}
    with pytest.raises(ConfigError, match="tau_fit"):
        parse_sweep({**base, "sensing": {"tau_fit": "flight"}})
    assert parse_sweep({**base, "sensing": {"tau_fit": "held-out"}}).base.tau_fit == "held-out"
