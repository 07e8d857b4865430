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

from massol.sensors import descriptor as dsc
from massol.vision.classifier import Classifier
from massol.vision.imagery import Raster, cut_tiles, rotate_to_heading, tile_valid_fraction
from massol.sensors.descriptor_world import calibrate_temperature  # noqa: F401  (re-exported)
from massol.world.semantic_map import SemanticMap, check_compatible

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


def evaluate_queries(m: SemanticMap, queries: SemanticMap) -> list[dict[str, Any]]:
    """One row per descriptor x distance x likelihood x matching mode."""
    check_compatible(m, queries)
    n = m.rows * m.cols
    rows = []
    have_headings = m.heading_probs is not None and queries.heading_probs is not None
    for kind in ("probs", "embedding"):
        if m.embedding is None and kind == "embedding":
            continue
        if queries.embedding is None and kind == "embedding":
            continue
        for metric in dsc.DISTANCES:
            if metric == "hellinger" and kind != "probs":
                continue
            modes = [("north-up", _flat(queries.descriptor(kind)), _flat(m.descriptor(kind)), np.arange(n), 1)]
            if have_headings:
                qh = queries.descriptor(kind, True).transpose(2, 0, 1, 3).reshape(8 * n, -1)  # heading-major
                truth = np.tile(np.arange(n), 8)
                modes.append(("rotated", qh, _flat(m.descriptor(kind)), truth, 1))
                modes.append(("heading-aware", qh, m.descriptor(kind, True).reshape(n * 8, -1), truth, 8))
            tau = calibrate_temperature(m, kind, metric) if have_headings else None
            for mode, q, ref, truth, per_tile in modes:
                d = dsc.distances(q, ref, metric)
                for lik in dsc.LIKELIHOODS:
                    if lik == "exponential" and tau is None:
                        continue
                    p = dsc.likelihood(d, lik, tau=tau)
                    if per_tile > 1:  # P(tile) = sum over the map's headings
                        p = p.reshape(len(q), n, per_tile).sum(axis=2)
                    row = {"descriptor": kind, "distance": metric, "likelihood": lik, "matching": mode}
                    row.update(dsc.evaluate(p, truth))
                    if lik == "exponential":
                        row["tau"] = tau
                    rows.append(row)
    return rows
