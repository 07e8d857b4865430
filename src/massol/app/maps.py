"""Semantic maps from imagery: build, draw and evaluate (``massol map ...``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from massol.files import write_json
from massol.report.plots import format_table, plot_semantic_map
from massol.world.semantic_map import MapError, SemanticMap, load_map

EVALUATION_KEYS = ("descriptor", "distance", "likelihood", "matching", "temperature", "scored")
EVALUATION_METRICS = ("tau", "recall_at_1", "recall_at_5", "median_rank", "log_score", "calibration_error",
                      "confident_wrong", "tile_log_score", "tile_confident_wrong", "selected")
DEMO_EVALUATION_METRICS = ("recall_at_1", "log_score", "tile_log_score", "tile_confident_wrong", "selected")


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
                   like: str | Path | None = None, headings: bool = True, bands: tuple[int, int, int] | None = None,
                   announce: Callable[[str], None] | None = None) -> SemanticMap:
    """Cut ``image`` into ``rows x cols`` tiles, classify every tile and save the
    semantic map to ``out`` (atomically); ``like`` a map whose georeferenced
    bounds (and CRS: the image is reprojected to it) to read the image by, to
    build queries aligned with it; the image must cover those bounds.
    ``bands`` the 1-based bands read as R, G, B (default announced);
    ``announce(line)`` is told what was chosen (bands, reprojection, tiles
    marked unobserved for nodata)."""
    from massol.files import check_output_path
    from massol.vision.imagery import read_raster
    from massol.vision.mapping import build_map

    check_output_path(out, (".npz",), "semantic map")
    bounds = crs = None
    if like is not None:
        ref = load_map(like)
        if ref.bounds is None:
            raise MapError(f"{like}: that map has no georeference to copy")
        bounds, crs = ref.bounds, ref.crs
    raster = read_raster(image, bands=bands, bounds=bounds, crs=crs)
    m = build_map(raster, rows, cols, classifier if classifier is not None else classifier_for(), headings=headings)
    if announce is not None:
        for line in raster.notes:
            announce(f"{image}: {line}")
        if m.observed is not None:
            announce(f"{image}: {int((~m.observed).sum())} of {rows * cols} tiles are mostly nodata, marked unobserved")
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


def show_map(map_file: str | Path, out: str | Path | None = None, top: int = 1,
             json_out: str | Path | None = None) -> Path | None:
    """Draw the map into the PNG ``out`` (the imagery under a colour-coded layer of each
    tile's top category with a legend, when the source image is still there; otherwise
    the top ``top`` categories of every tile) and/or write :func:`map_json` to ``json_out``."""
    from massol.files import check_output_path

    if out is not None:
        check_output_path(out, (".png",), "map picture")
    m = load_map(map_file)
    if not 1 <= top <= len(m.categories):
        raise MapError(f"top must be in 1..{len(m.categories)} (the map's categories), got {top}")
    if json_out is not None:
        write_json(json_out, map_json(m))
    if out is None:
        return None
    return plot_semantic_map(m, out, top=top, background=map_background(m))


def evaluate_map(map_file: str | Path, queries_file: str | Path | Sequence[str | Path],
                 json_out: str | Path | None = None) -> list[dict[str, Any]]:
    """Recall and likelihood quality of the query maps (the in-flight images;
    one file or several of the same grid) against the map, one row per
    descriptor x distance x likelihood x matching x temperature x scored half
    (:func:`massol.vision.mapping.evaluate_queries`: each half of the map
    selects a sensor that the other half scores); written to ``json_out``."""
    from massol.vision.mapping import evaluate_queries

    files = [queries_file] if isinstance(queries_file, (str, Path)) else list(queries_file)
    rows = evaluate_queries(load_map(map_file), [load_map(f) for f in files])
    if json_out is not None:
        write_json(json_out, rows)
    return rows


def format_evaluation(rows: Sequence[dict[str, Any]], metrics: Sequence[str] = EVALUATION_METRICS,
                      markdown: bool = False) -> str:
    return format_table(rows, EVALUATION_KEYS, keys=(), metrics=metrics, markdown=markdown)


def format_selection(rows: Sequence[dict[str, Any]]) -> str:
    """One line per half: the sensor the other half selected and how it scores here."""
    from massol.vision.mapping import HALVES, selected_sensors

    lines = []
    for r in selected_sensors(list(rows)):
        other = HALVES[1 - HALVES.index(r["scored"])]
        lines.append(f"selected on the {other} half, scored on the {r['scored']} half: {r['descriptor']}/"
                     f"{r['distance']}/{r['likelihood']}/{r['matching']}, tau {r['tau']:.4g}; tile log score "
                     f"{r['tile_log_score']:.2f} bits (uniform {r['uniform_bits']:.2f}), confident wrong "
                     f"{r['tile_confident_wrong']:.3f}, recall@1 of one image {r['recall_at_1']:.2f}")
    return "\n".join(lines)
