"""Semantic maps from imagery: build, draw and evaluate (``massol map ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from massol.files import write_json
from massol.report.plots import format_table, plot_semantic_map
from massol.world.semantic_map import MapError, SemanticMap, load_map

EVALUATION_KEYS = ("descriptor", "distance", "likelihood", "matching")
EVALUATION_METRICS = ("recall_at_1", "recall_at_5", "recall_at_10", "median_rank", "p_true_over_uniform")
DEMO_EVALUATION_METRICS = ("recall_at_1", "recall_at_5", "median_rank", "p_true_over_uniform")


def classifier_for(onnx: str | None = None, labels: str | None = None, places365: str | None = None,
                   caffe: tuple[str, str] | None = None):
    """The scene classifier to build a map with: a Places365 checkpoint, a Caffe
    network (prototxt, caffemodel), an ONNX model with its labels file, or by
    default EfficientNet-Lite0 (ImageNet-1k)."""
    from massol.vision import classifier as cl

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


def show_map(map_file: str | Path, out: str | Path, top: int = 1) -> Path:
    """Draw the top ``top`` categories of every tile into the PNG ``out``."""
    return plot_semantic_map(load_map(map_file), out, top=top)


def evaluate_map(map_file: str | Path, queries_file: str | Path, json_out: str | Path | None = None) -> list[dict[str, Any]]:
    """Recall and likelihood quality of the query map against the map, one row
    per descriptor x distance x likelihood x matching; written to ``json_out``."""
    from massol.vision.mapping import evaluate_queries

    rows = evaluate_queries(load_map(map_file), load_map(queries_file))
    if json_out is not None:
        write_json(json_out, rows)
    return rows


def format_evaluation(rows: Sequence[dict[str, Any]], metrics: Sequence[str] = EVALUATION_METRICS,
                      markdown: bool = False) -> str:
    return format_table(rows, EVALUATION_KEYS, keys=(), metrics=metrics, markdown=markdown)
