"""Landing-site scores and decisions on real maps (``massol landing ...``, chapter 6)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from massol.files import write_json
from massol.landing.sites import LandingError, Parafoil, choose_site, goodness, load_weights
from massol.world.semantic_map import check_probability_rows, load_map


@dataclass(frozen=True)
class LandingMap:
    """Goodness of every tile of a map and its best sites; ``payload`` is the JSON
    document (``map``, ``weights``, ``matched``, ``unknown``, ``goodness``,
    ``best_sites`` and, with a finer map, ``averaged_from_finer`` and
    ``rank_correlation_with_finer``)."""

    payload: dict[str, Any]
    shape: tuple[int, int]
    finer_shape: tuple[int, int] | None = None

    @property
    def best_sites(self) -> list[dict[str, Any]]:
        return self.payload["best_sites"]


def _array(path: str | Path, what: str) -> np.ndarray:
    """A real-valued ``.npy`` array (not pickled, not an ``.npz``), as float64."""
    try:
        a = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise LandingError(f"{path}: no such {what} file") from None
    except (OSError, ValueError, EOFError) as e:
        raise LandingError(f"{path}: not a .npy array ({' '.join(str(e).split())})") from None
    if not isinstance(a, np.ndarray):
        if hasattr(a, "close"):
            a.close()
        raise LandingError(f"{path}: an .npz archive; the {what} is a single .npy array")
    if a.dtype.kind not in "fiub":
        raise LandingError(f"{path}: the {what} has dtype {a.dtype}; expected real numbers")
    return a.astype(np.float64)


def landing_map(map_file: str | Path, out: str | Path, weights: str | Path = "imagenet1k", top: int = 5,
                finer: str | Path | None = None, json_out: str | Path | None = None) -> LandingMap:
    """Goodness g = d_z . w (eq. 6.1) of every tile of ``map_file`` under the weight
    table ``weights``, drawn to the PNG ``out`` (figure 6-1), its ``top`` best
    sites; with ``finer`` (a finer map of the same ground) the finer goodness
    averaged down and its Spearman rank correlation with this one (figure 6-2)."""
    from massol.files import check_output_path

    check_output_path(out, (".png",), "landing map picture")
    if isinstance(top, bool) or not isinstance(top, (int, np.integer)) or top < 1:
        raise LandingError(f"top must be an integer >= 1 (best sites to list), got {top!r}")
    m = load_map(map_file)
    table = load_weights(weights)
    w, matched, unknown = table.vector(m.categories, strict=False)
    if not matched:
        raise LandingError(f"no category of weight table {table.name!r} matches the map's classifier ({m.classifier})")
    g = goodness(m.probs, w)
    flat_probs = m.probs.reshape(-1, len(m.categories))
    best = [{"row": int(i // m.cols), "col": int(i % m.cols), "goodness": float(g.ravel()[i]),
             "top_categories": [m.categories[j] for j in np.argsort(-flat_probs[i])[:3]]}
            for i in np.argsort(-g.ravel())[:top]]
    payload: dict[str, Any] = {"map": str(map_file), "weights": table.name, "matched": matched, "unknown": unknown,
                               "goodness": g.tolist(), "best_sites": best}
    finer_shape = None
    if finer is not None:
        fine = load_map(finer)
        if fine.rows % m.rows or fine.cols % m.cols:
            raise LandingError(f"{finer}: the finer map {fine.rows}x{fine.cols} is not a refinement of "
                               f"{m.rows}x{m.cols}")
        gf = goodness(fine.probs, table.vector(fine.categories, strict=False)[0])
        fr, fc = fine.rows // m.rows, fine.cols // m.cols
        averaged = gf.reshape(m.rows, fr, m.cols, fc).mean(axis=(1, 3))
        from scipy.stats import spearmanr

        payload["averaged_from_finer"] = averaged.tolist()
        payload["rank_correlation_with_finer"] = float(spearmanr(averaged.ravel(), g.ravel()).statistic)
        finer_shape = (fine.rows, fine.cols)
    # drawn only once every input has been checked, so that a refused --finer leaves no picture behind
    from massol.app.maps import map_background
    from massol.report.plots import plot_landing_map

    plot_landing_map(g, out, title=f"landing goodness, {m.rows}x{m.cols}, {table.name}", background=map_background(m))
    if json_out is not None:
        write_json(json_out, payload)
    return LandingMap(payload, (m.rows, m.cols), finer_shape)


def choose_landing_site(altitude: float, sink_rate: float = 4.0, glide_ratio: float = 3.0, *,
                        map_file: str | Path | None = None, belief_file: str | Path | None = None,
                        database_file: str | Path | None = None, position: tuple[int, int] | None = None,
                        tile_m: float | None = None, weights: str | Path = "imagenet1k",
                        json_out: str | Path | None = None) -> dict[str, Any]:
    """The best reachable landing site (section 3.8).  Localized: ``map_file`` and
    ``belief_file`` (the agent's belief over the map, ``(H, W)`` or ``(H, W, D)``);
    not localized: ``database_file`` (the agent's odometric score database, NaN
    for unscored tiles) and the agent's 0-based ``position`` in it.  Returns the
    JSON document (``frame``, ``glide_distance_m``, ``decision``, ``site``)."""
    para = Parafoil(altitude=altitude, sink_rate=sink_rate, glide_ratio=glide_ratio)
    if tile_m is not None and not (isinstance(tile_m, (int, float)) and 0 < tile_m < np.inf):
        raise LandingError(f"tile size must be a finite number of metres > 0, got {tile_m!r}")
    probs = cats = w = None
    if map_file is not None:
        if belief_file is None:
            raise LandingError("a localized decision needs the agent's belief over the map")
        m = load_map(map_file)
        w, _, _ = load_weights(weights).vector(m.categories, strict=False)
        probs, cats = m.probs, m.categories
        g = goodness(m.probs, w)
        tile_m = tile_m or m.tile_size_m or 100.0
        belief = _array(belief_file, "belief")
        if belief.ndim == 3:
            belief = belief.sum(axis=-1)
        if belief.shape != g.shape:
            raise LandingError(f"{belief_file}: the belief has shape {belief.shape}, the map is {g.shape}")
        check_probability_rows(belief.reshape(1, -1), str(belief_file))
        pos = tuple(int(x) for x in np.unravel_index(np.argmax(belief), belief.shape))
        frame = f"map frame, localized at tile {pos} (P = {belief.max():.2f})"
    elif database_file is not None:
        db = _array(database_file, "score database")
        if db.ndim != 2:
            raise LandingError(f"{database_file}: a score database is a 2-D array of scores (NaN = unscored), "
                               f"got shape {db.shape}")
        g = db.astype(float)
        if np.isinf(g).any() or ((g < 0) | (g > 1)).any():
            raise LandingError(f"{database_file}: scores must be goodness values in [0, 1] or NaN (unscored)")
        if position is None:
            raise LandingError("a decision in the agent's own frame needs the agent's position in its database")
        pos = tuple(int(x) for x in position)
        if not (0 <= pos[0] < g.shape[0] and 0 <= pos[1] < g.shape[1]):
            raise LandingError(f"position {pos[0] + 1},{pos[1] + 1} (1-based) is outside the "
                               f"{g.shape[0]}x{g.shape[1]} database {database_file}")
        tile_m = tile_m or 100.0
        frame = "the agent's own odometric frame"
    else:
        raise LandingError("give either a map and a belief (localized) or a score database and a position (not localized)")
    site, why = choose_site(g, pos, tile_m, para, probs, cats, w)
    out = {"frame": frame, "glide_distance_m": para.glide_distance_m, "decision": why,
           "site": None if site is None else {**site.__dict__, "reasons": [list(r) for r in site.reasons]}}
    if json_out is not None:
        write_json(json_out, out)
    return out
