"""Semantic maps: a grid of tiles described by category probabilities (SPEC part 1; sections 5.2, 5.3).

A :class:`SemanticMap` holds, for an ``H x W`` grid, each tile's
category-probability vector ``probs`` ``(H, W, C)``, optionally the
classifier's pooled embedding ``(H, W, E)``, optionally the same per heading
(the tile's image rotated to each of the 8 headings: ``(H, W, 8, C)``), the
category names, the classifier's name, the tile size in metres and the
georeference.  Saved as a compressed ``.npz`` with a JSON header.

Unobserved tiles: ``observed`` is an optional ``(H, W)`` boolean mask (array
``observed`` in the file); ``False`` marks a tile whose imagery is mostly
nodata.  Its ``probs`` row is still a probability vector (uniform by
convention) so every reader stays valid, and the descriptor sensor gives
such a tile a neutral likelihood (:func:`massol.sensors.descriptor_world.
neutral_where_unobserved`).  ``None`` (no array in the file) = all observed.

Loading checks everything (shapes, finiteness, non-negative rows that sum
to one, category names) and says what is wrong; :func:`check_compatible`
refuses to compare maps built with different category sets.
"""

from __future__ import annotations

from massol.errors import MassolError

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "massol-semantic-map/1"


class MapError(MassolError):
    """A semantic map is malformed or incompatible."""


def check_probability_rows(probs: np.ndarray, where: str, n_categories: int | None = None, atol: float = 1e-4) -> np.ndarray:
    """Raise MapError unless the last axis holds probability vectors."""
    p = np.asarray(probs, dtype=np.float64)
    if n_categories is not None and p.shape[-1] != n_categories:
        raise MapError(f"{where}: probability vectors have length {p.shape[-1]}, expected {n_categories} (one per category)")
    bad = ~np.isfinite(p)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0][:-1])
        raise MapError(f"{where}: NaN or infinite probability at tile {idx}")
    if (p < 0).any():
        idx = tuple(int(i) for i in np.argwhere(p < 0)[0][:-1])
        raise MapError(f"{where}: negative probability at tile {idx}")
    sums = p.sum(axis=-1)
    off = np.abs(sums - 1.0) > atol
    if off.any():
        idx = tuple(int(i) for i in np.argwhere(off)[0])
        raise MapError(f"{where}: probabilities at tile {idx} sum to {sums[idx]:.6f}, not 1")
    return p


@dataclass(frozen=True)
class SemanticMap:
    probs: np.ndarray
    categories: tuple[str, ...]
    classifier: str
    tile_size_m: float | None = None
    bounds: tuple[float, float, float, float] | None = None
    crs: str | None = None
    embedding: np.ndarray | None = None
    heading_probs: np.ndarray | None = None
    heading_embedding: np.ndarray | None = None
    source: str = ""
    notes: dict = field(default_factory=dict)
    observed: np.ndarray | None = None  # (H, W) bool: False = tile mostly nodata (unobserved); None = all observed

    def __post_init__(self):
        validate_map(self)

    @property
    def rows(self) -> int:
        return self.probs.shape[0]

    @property
    def cols(self) -> int:
        return self.probs.shape[1]

    def descriptor(self, kind: str, per_heading: bool = False) -> np.ndarray:
        """``"probs"`` or ``"embedding"`` descriptors, ``(H, W, E)`` or ``(H, W, 8, E)``."""
        if kind not in ("probs", "embedding"):
            raise MapError(f"descriptor must be 'probs' or 'embedding', got {kind!r}")
        arr = (self.heading_probs if kind == "probs" else self.heading_embedding) if per_heading else \
            (self.probs if kind == "probs" else self.embedding)
        if arr is None:
            what = "per-heading " if per_heading else ""
            raise MapError(f"this map has no {what}{kind} descriptors (rebuild it with them)")
        return arr

    def save(self, path: str | Path) -> Path:
        from massol.files import save_npz

        path = Path(path)
        header = {"format": FORMAT, "categories": list(self.categories), "classifier": self.classifier,
                  "tile_size_m": self.tile_size_m, "bounds": self.bounds, "crs": self.crs, "source": self.source,
                  "notes": self.notes}
        arrays = {"probs": self.probs}
        for name in ("embedding", "heading_probs", "heading_embedding", "observed"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        # atomically: never leave a half-written map (or a temporary file) where a good one was
        return save_npz(path, "semantic map", header=np.array(json.dumps(header)), **arrays)


def validate_map(m: SemanticMap) -> None:
    p = np.asarray(m.probs)
    if p.ndim != 3 or p.shape[0] < 1 or p.shape[1] < 1:
        raise MapError(f"map probabilities must be (rows, cols, categories), got shape {p.shape}")
    if len(m.categories) != p.shape[2]:
        raise MapError(f"{p.shape[2]} probabilities per tile but {len(m.categories)} category names")
    if len(set(m.categories)) != len(m.categories):
        raise MapError("category names must be unique")
    check_probability_rows(p, "map", len(m.categories))
    if m.heading_probs is not None:
        hp = np.asarray(m.heading_probs)
        if hp.shape != p.shape[:2] + (8, p.shape[2]):
            raise MapError(f"per-heading probabilities must be {p.shape[:2] + (8, p.shape[2])}, got {hp.shape}")
        check_probability_rows(hp, "map (per heading)", len(m.categories))
    for name in ("embedding", "heading_embedding"):
        e = getattr(m, name)
        if e is not None:
            e = np.asarray(e)
            want = p.shape[:2] if name == "embedding" else p.shape[:2] + (8,)
            if e.shape[:-1] != want:
                raise MapError(f"{name} must be {want} + (features,), got {e.shape}")
            if not np.isfinite(e).all():
                raise MapError(f"{name} contains NaN or infinite values")
    if m.observed is not None:
        o = np.asarray(m.observed)
        if o.shape != p.shape[:2] or o.dtype != bool:
            raise MapError(f"observed must be a boolean (rows, cols) = {p.shape[:2]} mask, got {o.dtype} {o.shape}")
        if not o.any():
            raise MapError("no tile of the map is observed (the imagery is all nodata)")
    if m.tile_size_m is not None and not (isinstance(m.tile_size_m, (int, float)) and 0 < m.tile_size_m < np.inf):
        raise MapError(f"tile size must be > 0 m, got {m.tile_size_m}")


ARRAYS = ("probs", "embedding", "heading_probs", "heading_embedding", "observed")
_HEADER_TYPES = {"categories": (list,), "classifier": (str,), "tile_size_m": (int, float, type(None)),
                 "bounds": (list, type(None)), "crs": (str, type(None)), "source": (str,), "notes": (dict,)}


def load_map(path: str | Path) -> SemanticMap:
    """Read a semantic map file (``.npz``, :data:`FORMAT`); every problem (not a
    file, empty, truncated, missing ``probs`` or header fields, wrong types,
    dtypes or shapes, NaN) raises :class:`MapError` naming the file."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise MapError(f"{path}: no such map file")
    if path.stat().st_size == 0:
        raise MapError(f"{path}: empty file, not a massol semantic map")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise MapError(f"{path}: a single .npy array, not a massol semantic map (.npz with a header)")
            if "header" not in z.files:
                raise MapError(f"{path}: no 'header' in the file; not a massol semantic map")
            if "probs" not in z.files:
                raise MapError(f"{path}: no 'probs' array (rows x cols x categories) in the map file")
            header = json.loads(str(z["header"]))
            arrays = {k: z[k] for k in ARRAYS if k in z.files}
    except MapError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile, RuntimeError) as e:
        raise MapError(f"{path}: not a massol semantic map, or a truncated one ({_one_line(e)})") from None
    if not isinstance(header, dict):
        raise MapError(f"{path}: the header is not a JSON object")
    if header.get("format") != FORMAT:
        raise MapError(f"{path}: unknown map format {header.get('format')!r} (expected {FORMAT})")
    for key, types in _HEADER_TYPES.items():
        if key in ("categories", "classifier") and key not in header:
            raise MapError(f"{path}: header field '{key}' is missing")
        if key in header and not isinstance(header[key], types) or isinstance(header.get(key), bool):
            raise MapError(f"{path}: header field '{key}' has the wrong type ({type(header[key]).__name__})")
    if not all(isinstance(c, str) for c in header["categories"]):
        raise MapError(f"{path}: header field 'categories' must be a list of names (strings)")
    bounds = header.get("bounds")
    if bounds is not None and not (len(bounds) == 4 and all(isinstance(b, (int, float)) and not isinstance(b, bool)
                                                            and np.isfinite(b) for b in bounds)):
        raise MapError(f"{path}: header field 'bounds' must be [west, south, east, north] finite numbers, got {bounds!r}")
    for name, a in arrays.items():
        kind = "b" if name == "observed" else "fiu"
        if a.dtype.kind not in kind:
            raise MapError(f"{path}: array '{name}' has dtype {a.dtype}; expected "
                           + ("bool" if name == "observed" else "real numbers"))
    try:
        return SemanticMap(
            categories=tuple(header["categories"]), classifier=header["classifier"],
            tile_size_m=header.get("tile_size_m"), bounds=tuple(bounds) if bounds else None, crs=header.get("crs"),
            source=header.get("source", ""), notes=header.get("notes", {}), **arrays,
        )
    except MapError as e:
        raise MapError(f"{path}: {e}") from None


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def check_compatible(a: SemanticMap, b: SemanticMap, what: str = "queries") -> None:
    """Refuse to compare descriptors from different category sets or grids."""
    if a.categories != b.categories:
        only_a = sorted(set(a.categories) - set(b.categories))[:3]
        raise MapError(f"the map and the {what} use different category sets ({a.classifier}: {len(a.categories)} "
                       f"categories, {b.classifier}: {len(b.categories)}; e.g. {only_a or 'same names, other order'}); "
                       "build both with the same classifier")
    if (a.rows, a.cols) != (b.rows, b.cols):
        raise MapError(f"the map is {a.rows}x{a.cols} tiles but the {what} are {b.rows}x{b.cols}")
