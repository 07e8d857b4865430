"""Pictures of flights (an edge module): the error in metres against time, the GIF of camera
frames beside beliefs over the map with true and estimated tracks, and GeoJSON tracks.

matplotlib is imported lazily on the Agg backend; every function that writes a file writes a
temporary file in the same folder and renames it (``os.replace``), so a reader never sees half a
file.  ``draw_*`` functions take axes and return the figure.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from massol.report.plots import _pyplot


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path`` (same suffix), then rename it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, payload: Any) -> Path:
    """JSON file, written atomically."""
    return write_atomic(path, lambda p: p.write_text(json.dumps(payload, indent=1)))


def draw_error_series(series: Sequence[dict[str, Any]], dt_s: float = 1.0, ax=None, title: str = ""):
    """Mean error in metres against flight time, one line per team size; returns the figure."""
    if ax is None:
        _, ax = _pyplot().subplots(figsize=(7, 4))
    for s in series:
        err = np.asarray(s["error_m"])
        k = s["agents"]
        ax.plot(np.arange(1, len(err) + 1) * dt_s, err, label=f"{k} agent{'s' if k > 1 else ''}")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("error of the MAP tile's centre (m)")
    ax.set_title(title or "localization error in metres")
    ax.grid(alpha=0.3)
    ax.legend()
    return ax.figure


def plot_error_series(series: Sequence[dict[str, Any]], path: str | Path, dt_s: float = 1.0, title: str = "") -> Path:
    """:func:`draw_error_series` saved as a PNG (atomically)."""
    fig = draw_error_series(series, dt_s, title=title)
    fig.tight_layout()
    out = write_atomic(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    _pyplot().close(fig)
    return out


def flight_animation(frames: np.ndarray, beliefs: np.ndarray, true_px: np.ndarray, est_px: np.ndarray,
                     background: np.ndarray, path: str | Path, every: int = 5, fps: int = 8, title: str = "") -> Path:
    """Animated GIF: per agent, its rendered camera frame beside its tile belief over the map image
    with the true (cyan) and estimated (red) tracks so far.

    ``frames`` ``(T, K, px, px, 3)`` uint8; ``beliefs`` ``(T, K, H, W)``; ``true_px`` and ``est_px``
    ``(T, K, 2)`` positions in map tile units (column, row; tile centres at integers);
    ``background`` the map's RGB image.
    """
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    T, K, H, W = beliefs.shape
    steps = list(range(0, T, every)) + ([T - 1] if (T - 1) % every else [])
    fig, axes = plt.subplots(K, 2, figsize=(6.4, 3.2 * K), squeeze=False)
    art = []
    extent = (-0.5, W - 0.5, H - 0.5, -0.5)
    for k in range(K):
        a_cam, a_map = axes[k]
        im_cam = a_cam.imshow(frames[0, k])
        a_cam.set_xticks([]); a_cam.set_yticks([])
        a_cam.set_title(f"agent {k + 1}: camera (heading up)", fontsize=8)
        a_map.imshow(background, extent=extent)
        im_b = a_map.imshow(beliefs[0, k], cmap="autumn_r", vmin=0, vmax=1, extent=extent, interpolation="nearest",
                            alpha=_alpha(beliefs[0, k]))
        (tl,) = a_map.plot([], [], "c-", lw=1.5)
        (el,) = a_map.plot([], [], "r-", lw=1, alpha=0.8)
        (tm,) = a_map.plot([], [], "c*", ms=10, mec="k")
        (em,) = a_map.plot([], [], "rs", ms=6, mfc="none")
        a_map.set_xlim(extent[0], extent[1]); a_map.set_ylim(extent[2], extent[3])
        a_map.set_xticks([]); a_map.set_yticks([])
        a_map.set_title("belief, true (cyan) and MAP (red) track", fontsize=8)
        art.append((im_cam, im_b, tl, el, tm, em))
    label = fig.suptitle("")

    def draw(t):
        for k, (im_cam, im_b, tl, el, tm, em) in enumerate(art):
            im_cam.set_data(frames[t, k])
            b = beliefs[t, k]
            im_b.set_data(b / max(float(b.max()), 1e-300))
            im_b.set_alpha(_alpha(b))
            tl.set_data(true_px[:t + 1, k, 0], true_px[:t + 1, k, 1])
            el.set_data(est_px[:t + 1, k, 0], est_px[:t + 1, k, 1])
            tm.set_data([true_px[t, k, 0]], [true_px[t, k, 1]])
            em.set_data([est_px[t, k, 0]], [est_px[t, k, 1]])
        label.set_text(f"{title}  step {t + 1}/{T}")
        return []

    anim = FuncAnimation(fig, draw, frames=steps, blit=False)
    fig.set_dpi(70)
    out = write_atomic(path, lambda p: anim.save(p, writer=PillowWriter(fps=fps)))
    plt.close(fig)
    return out


def _alpha(b: np.ndarray) -> np.ndarray:
    """Per-tile opacity: the belief scaled to its maximum (unlikely tiles leave the map visible)."""
    return np.clip(b / max(float(b.max()), 1e-300), 0.0, 1.0) * 0.8


def tracks_geojson(tracks: dict[str, np.ndarray], crs: str, properties: dict[str, dict] | None = None) -> dict:
    """A GeoJSON FeatureCollection of LineStrings in WGS84 (longitude, latitude) from tracks
    ``(T, 2)`` of (x, y) metres in ``crs``, reprojected with ``rasterio.warp.transform``."""
    from rasterio.warp import transform

    features = []
    for name, xy in tracks.items():
        xy = np.asarray(xy, float)
        lon, lat = transform(crs, "EPSG:4326", xy[:, 0].tolist(), xy[:, 1].tolist())
        features.append({"type": "Feature", "properties": {"name": name, **(properties or {}).get(name, {})},
                         "geometry": {"type": "LineString",
                                      "coordinates": [[round(a, 8), round(b, 8)] for a, b in zip(lon, lat)]}})
    return {"type": "FeatureCollection", "features": features}
