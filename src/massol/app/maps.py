"""Semantic maps from imagery: build, draw and evaluate (``massol map ...``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from massol.report.plots import format_table, plot_semantic_map
from massol.world.semantic_map import MapError, SemanticMap, load_map

EVALUATION_KEYS = ("descriptor", "distance", "likelihood", "matching")
EVALUATION_METRICS = ("recall_at_1", "recall_at_5", "recall_at_10", "median_rank", "p_true_over_uniform")
DEMO_EVALUATION_METRICS = ("recall_at_1", "recall_at_5", "median_rank", "p_true_over_uniform")


CLASSIFIERS = ("imagenet", "landcover")


def classifier_for(onnx: str | None = None, labels: str | None = None, places365: str | None = None,
                   caffe: tuple[str, str] | None = None, name: str = "imagenet"):
    """The scene classifier to build a map with: a Places365 checkpoint, a Caffe
    network (prototxt, caffemodel), an ONNX model with its labels file, or by
    name: ``"imagenet"`` (the default, EfficientNet-Lite0, ImageNet-1k) or
    ``"landcover"`` (terrain classes from true colour, :mod:`massol.vision.landcover`)."""
    from massol.vision import classifier as cl

    if name not in CLASSIFIERS:
        raise cl.ClassifierError(f"unknown classifier {name!r}; choose one of {', '.join(CLASSIFIERS)}")
    if name == "landcover":
        if onnx or places365 or caffe:
            raise cl.ClassifierError("--classifier landcover cannot be combined with --onnx, --places365 or --caffe")
        from massol.vision.landcover import LandcoverClassifier

        return LandcoverClassifier()

    if places365:
        return cl.Places365Classifier(places365)
    if caffe:
        proto, model = caffe
        return cl.CaffeClassifier(proto, model, labels)
    if onnx:
        return cl.OnnxClassifier(onnx, labels)
    return cl.EfficientNetLite0Classifier()


def build_map_file(image: str | Path, rows: int, cols: int, out: str | Path, classifier=None,
                   like: str | Path | None = None, headings: bool = True) -> SemanticMap:
    """Cut ``image`` into ``rows x cols`` tiles, classify every tile and save the
    semantic map to ``out``; ``like`` a map whose georeferenced bounds to read
    the image by (to build queries aligned with it)."""
    from massol.vision.imagery import read_raster
    from massol.vision.mapping import build_map

    bounds = None
    if like is not None:
        ref = load_map(like)
        if ref.bounds is None:
            raise MapError(f"{like}: that map has no georeference to copy")
        bounds = ref.bounds
    raster = read_raster(image, bounds=bounds)
    m = build_map(raster, rows, cols, classifier if classifier is not None else classifier_for(), headings=headings)
    m.save(out)
    return m


def most_present(m: SemanticMap, n: int = 5) -> list[str]:
    """The ``n`` categories with the largest mean probability over the map."""
    return [m.categories[i] for i in (-m.probs.mean(axis=(0, 1))).argsort()[:n]]


def map_background(m: SemanticMap):
    """The imagery a map was built from (its ``source`` read by its bounds), ``(h, w, 3)``
    uint8, or None when that file is gone or unreadable."""
    from massol.vision.imagery import ImageError, read_raster

    if not m.source or not Path(m.source).is_file():
        return None
    try:
        return read_raster(m.source, bounds=m.bounds).rgb
    except ImageError:
        try:
            return read_raster(m.source).rgb
        except ImageError:
            return None


def map_json(m: SemanticMap) -> dict[str, Any]:
    """``{"categories", "probs" (rows x cols x C), "bounds", "crs", ...}`` of a map, for other tools."""
    return {"categories": list(m.categories), "probs": m.probs.tolist(),
            "bounds": list(m.bounds) if m.bounds is not None else None, "crs": m.crs,
            "rows": m.rows, "cols": m.cols, "classifier": m.classifier, "tile_size_m": m.tile_size_m}


def write_json_atomic(data: Any, out: str | Path) -> Path:
    """Write ``data`` as JSON to ``out`` through a temporary file in the same folder."""
    import os
    import tempfile

    out = Path(out)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent if str(out.parent) else ".")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def show_map(map_file: str | Path, out: str | Path | None = None, top: int = 1,
             json_out: str | Path | None = None) -> Path | None:
    """Draw the map into the PNG ``out`` (the imagery under a colour-coded layer of each
    tile's top category with a legend, when the source image is still there; otherwise
    the top ``top`` categories of every tile) and/or write :func:`map_json` to ``json_out``."""
    m = load_map(map_file)
    if json_out is not None:
        write_json_atomic(map_json(m), json_out)
    if out is None:
        return None
    return plot_semantic_map(m, out, top=top, background=map_background(m))


def evaluate_map(map_file: str | Path, queries_file: str | Path, json_out: str | Path | None = None) -> list[dict[str, Any]]:
    """Recall and likelihood quality of the query map against the map, one row
    per descriptor x distance x likelihood x matching; written to ``json_out``."""
    from massol.vision.mapping import evaluate_queries

    rows = evaluate_queries(load_map(map_file), load_map(queries_file))
    if json_out is not None:
        Path(json_out).write_text(json.dumps(rows, indent=1))
    return rows


def format_evaluation(rows: Sequence[dict[str, Any]], metrics: Sequence[str] = EVALUATION_METRICS,
                      markdown: bool = False) -> str:
    return format_table(rows, EVALUATION_KEYS, keys=(), metrics=metrics, markdown=markdown)
