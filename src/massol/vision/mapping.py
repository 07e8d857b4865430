"""Building semantic maps from imagery and judging them before flight (sections 5.2-5.4).

``build_map`` cuts a raster into an ``H x W`` grid, classifies every tile
(and, optionally, every tile rotated to each of the 8 headings, the view a
camera flying that heading would have) and returns a
:class:`~massol.semantic_map.SemanticMap`.

``evaluate_queries`` compares a map with query descriptors of the same grid
(tile ``(r, c)`` of the queries shows tile ``(r, c)`` of the map, e.g. the
other satellite of the dgsamples pair) for every descriptor x distance x
likelihood x matching mode, so a user can judge a map before flying.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp

from massol.sensors import descriptor as dsc
from massol.vision.classifier import Classifier
from massol.vision.imagery import Raster, cut_tiles, rotate_to_heading, tile_valid_fraction
from massol.sensors.descriptor_world import calibrate_temperature  # noqa: F401  (re-exported)
from massol.world.semantic_map import MapError, SemanticMap, check_compatible

HEADING_MARGIN = 0.25  # context around a tile so a 45-degree rotation stays inside the image


def classify_tiles(raster: Raster, rows: int, cols: int, classifier: Classifier, headings: bool = True):
    """Classify the grid's tiles: returns (probs, embedding, heading_probs, heading_embedding)."""
    tiles = cut_tiles(raster.rgb, rows, cols, margin=HEADING_MARGIN if headings else 0.0)
    images = []
    for r in range(rows):
        for c in range(cols):
            if headings:
                images.extend(rotate_to_heading(tiles[r, c], h, HEADING_MARGIN) for h in range(8))
            else:
                images.append(tiles[r, c])
    out = classifier.classify(images)
    D = 8 if headings else 1
    probs = out.probs.reshape(rows, cols, D, -1)
    emb = out.embedding.reshape(rows, cols, D, -1) if out.embedding is not None else None
    if headings:
        return probs[:, :, 0], (emb[:, :, 0] if emb is not None else None), probs, emb
    return probs[:, :, 0], (emb[:, :, 0] if emb is not None else None), None, None


UNOBSERVED_BELOW = 0.5  # a tile with less than this fraction of valid (not nodata) pixels is unobserved


def build_map(raster: Raster, rows: int, cols: int, classifier: Classifier, headings: bool = True) -> SemanticMap:
    """Classify the ``rows x cols`` tiles of ``raster`` into a :class:`SemanticMap`.

    Nodata: a tile with less than :data:`UNOBSERVED_BELOW` valid pixels is
    marked unobserved (``SemanticMap.observed`` False) and its probability
    rows (north-up and per heading) are set uniform; its embedding is zero.
    """
    probs, emb, hprobs, hemb = classify_tiles(raster, rows, cols, classifier, headings)
    observed = None
    if raster.valid is not None:
        observed = tile_valid_fraction(raster.valid, rows, cols) >= UNOBSERVED_BELOW
        if not observed.any():
            from massol.vision.imagery import ImageError

            raise ImageError(f"{raster.source}: every tile of the {rows}x{cols} grid is mostly nodata")
        if observed.all():
            observed = None
        else:
            C = probs.shape[-1]
            probs = np.where(observed[..., None], probs, 1.0 / C)
            if hprobs is not None:
                hprobs = np.where(observed[..., None, None], hprobs, 1.0 / C)
            if emb is not None:
                emb = np.where(observed[..., None], emb, 0.0)
            if hemb is not None:
                hemb = np.where(observed[..., None, None], hemb, 0.0)
    tile_m = None
    if raster.bounds is not None:
        left, bottom, right, top = raster.bounds
        tile_m = float(((right - left) / cols + (top - bottom) / rows) / 2)
    return SemanticMap(probs=probs, categories=tuple(classifier.categories), classifier=classifier.name,
                       tile_size_m=tile_m, bounds=raster.bounds, crs=raster.crs, embedding=emb, heading_probs=hprobs,
                       heading_embedding=hemb, source=raster.source, observed=observed)


def _flat(a: np.ndarray) -> np.ndarray:
    return a.reshape(-1, a.shape[-1])


HALVES = ("west", "east")  # the folds of sensors.descriptor_world.spatial_folds
SELECTED_MATCHING = ("rotated", "heading-aware")  # what a camera flying a heading sees (chapter 5)


def match_rows(m: SemanticMap, queries: list[SemanticMap], kind: str, mode: str):
    """Query descriptors of every variant for one matching mode: ``(q (Q, E),
    ref (N * Dm, E), truth (Q,), tile (Q,), Dm)``; unobserved tiles left out."""
    n = m.rows * m.cols
    observed = np.ones(n, bool) if m.observed is None else np.asarray(m.observed, bool).ravel()
    qs, truth, tile = [], [], []
    for q in queries:
        seen = observed if q.observed is None else observed & np.asarray(q.observed, bool).ravel()
        if mode == "north-up":
            qs.append(_flat(q.descriptor(kind))[seen])
            t = np.flatnonzero(seen)
            truth.append(t)
        else:
            qh = q.descriptor(kind, True).reshape(n, 8, -1)[seen]  # (tile, heading) rows
            qs.append(qh.reshape(-1, qh.shape[-1]))
            t = np.repeat(np.flatnonzero(seen), 8)
            truth.append(t * 8 + np.tile(np.arange(8), int(seen.sum())) if mode == "heading-aware" else t)
        tile.append(t)
    ref = m.descriptor(kind, True).reshape(n * 8, -1) if mode == "heading-aware" else _flat(m.descriptor(kind))
    return np.concatenate(qs), ref, np.concatenate(truth), np.concatenate(tile), 8 if mode == "heading-aware" else 1


def score_queries(d: np.ndarray, truth: np.ndarray, tile: np.ndarray, lik: str, tau, per_tile: int) -> dict[str, Any]:
    """Recall, per-image calibration (over tiles) and the calibration of each
    tile's images multiplied (``tile_*``) at temperature ``tau`` (a float, or
    ``(Q,)`` one per query row); ``d`` ``(Q, N * per_tile)`` distances,
    ``truth``, ``tile`` ``(Q,)`` from :func:`match_rows`."""
    if np.ndim(tau) == 1:
        tau = np.asarray(tau, dtype=float)[:, None]
    log_p = dsc.log_likelihood(d, lik, tau=tau)
    log_tile = log_p
    if per_tile > 1:  # P(tile | z) = sum over the map's headings
        log_tile = logsumexp(log_p.reshape(len(d), -1, per_tile), axis=-1)
    out = dsc.evaluate(np.exp(log_tile), truth // per_tile)
    out.update(dsc.calibration(log_tile, truth // per_tile))
    grouped = dsc.calibration(*dsc.group_posterior(log_p, truth, tile, per_tile))
    out.update({f"tile_{k}": v for k, v in grouped.items() if k in ("log_score", "calibration_error",
                                                                       "confident_wrong")})
    return out


def evaluate_queries(m: SemanticMap, queries: SemanticMap | list[SemanticMap]) -> list[dict[str, Any]]:
    """One row per descriptor x distance x likelihood x matching x temperature
    x scored half of the map.

    The map's tiles are split into a west and an east half
    (:func:`~massol.sensors.descriptor_world.spatial_folds`); every row
    scores the query images of one half (``scored``).  ``temperature``:
    ``"map"`` is fit on the map's own rotated tiles (the exponential; the
    inverse keeps eq. 5.2's 1), ``"held-out"`` on the query images of the
    *other* half (every image of a tile scored together, as the filter
    multiplies them).  ``selection_score`` is the other half's tile log
    score at its own fit: the candidate with the lowest, among the matching
    modes a camera flying a heading has (rotated, heading-aware), is
    ``selected`` by that half, and its row shows how it does on the half it
    never saw.  Metrics: recall@1/5/10, median rank and P(true)/uniform of
    the true tile; ``log_score`` (bits; ``uniform_bits`` a uniform belief's),
    ``calibration_error``, ``confident_wrong`` of one image's posterior over
    tiles; ``tile_*`` the same for each tile's images multiplied together.
    """
    queries = list(queries) if isinstance(queries, (list, tuple)) else [queries]
    if not queries:
        raise MapError("map evaluate needs at least one query map")
    for q in queries:
        check_compatible(m, q)
    if m.cols < 2:
        raise MapError("map evaluate splits the map into a west and an east half: it needs at least 2 columns")
    from massol.sensors.descriptor_world import spatial_folds

    n = m.rows * m.cols
    folds = spatial_folds(m.rows, m.cols)
    have_headings = m.heading_probs is not None and all(q.heading_probs is not None for q in queries)
    rows = []
    for kind in ("probs", "embedding"):
        if kind == "embedding" and (m.embedding is None or any(q.embedding is None for q in queries)):
            continue
        for metric in dsc.DISTANCES:
            if metric == "hellinger" and kind != "probs":
                continue
            modes = ["north-up"] + (["rotated", "heading-aware"] if have_headings else [])
            tau_map = calibrate_temperature(m, kind, metric) if have_headings else None
            for mode in modes:
                q, ref, truth, tile, per_tile = match_rows(m, queries, kind, mode)
                d = dsc.distances(q, ref, metric)
                half = folds[tile]
                for lik in dsc.LIKELIHOODS:
                    for f, scored in enumerate(HALVES):
                        test, fit = half == f, half != f
                        if not test.any() or not fit.any():
                            continue
                        key = {"descriptor": kind, "distance": metric, "likelihood": lik, "matching": mode}
                        taus = {"map": 1.0 if lik == "inverse" else tau_map}
                        taus["held-out"] = dsc.fit_temperature(d[fit], truth[fit], lik, groups=tile[fit],
                                                               per_tile=per_tile)
                        for temperature, tau in taus.items():
                            if tau is None:
                                continue
                            row = {**key, "temperature": temperature, "scored": scored, "tau": float(tau)}
                            row.update(score_queries(d[test], truth[test], tile[test], lik, tau, per_tile))
                            if temperature == "held-out":
                                row["selection_score"] = score_queries(d[fit], truth[fit], tile[fit], lik, tau,
                                                                 per_tile)["tile_log_score"]
                            rows.append(row)
    return mark_selected(rows)


def mark_selected(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Set ``selected`` on each row: True for the held-out-temperature row,
    per scored half, whose *other* half chose it (lowest ``selection_score``
    among the matching modes in :data:`SELECTED_MATCHING`)."""
    for r in rows:
        r["selected"] = False
    for scored in HALVES:
        pool = [r for r in rows if r["scored"] == scored and r["temperature"] == "held-out"
                and r["matching"] in SELECTED_MATCHING]
        if pool:
            min(pool, key=lambda r: r["selection_score"])["selected"] = True
    return rows


def selected_sensors(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows :func:`mark_selected` chose, one per scored half."""
    return [r for r in rows if r.get("selected")]
