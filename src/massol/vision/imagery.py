"""Reading imagery and cutting it into map tiles (dissertation sections 5.2, 5.3).

Rasters are read with rasterio (GeoTIFF with georeference; PNG and JPEG
through GDAL's drivers too).  Multispectral and 16-bit data are turned into
8-bit RGB with a per-band percentile contrast stretch.  Tiles are cut on
georeferenced bounds when both images are georeferenced, so the tile (r, c)
of a satellite map and of in-flight imagery cover the same ground.

An edge module: reads files, never writes them.
"""

from __future__ import annotations

from massol.errors import MassolError

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# WorldView-2/3 8-band order: coastal, blue, green, yellow, red, red edge, NIR1, NIR2.
WORLDVIEW8_RGB = (5, 3, 2)
MIN_TILE_PIXELS = 16


class ImageError(MassolError):
    """An image file is missing, unreadable or unusable."""


@dataclass(frozen=True)
class Raster:
    """An 8-bit RGB image and, when georeferenced, its geotransform.

    ``rgb`` is ``(height, width, 3)`` uint8; ``bounds`` (left, bottom, right,
    top) and ``crs`` are None for plain pictures; ``pixel_m`` is the ground
    sample distance in metres (None if unknown).
    """

    rgb: np.ndarray
    bounds: tuple[float, float, float, float] | None
    crs: str | None
    pixel_m: float | None
    source: str


def stretch_to_uint8(bands: np.ndarray, low: float = 2.0, high: float = 98.0) -> np.ndarray:
    """Per-band percentile stretch of ``(C, H, W)`` data to ``(H, W, C)`` uint8.

    Zeros are treated as nodata and ignored when computing percentiles.
    """
    bands = np.asarray(bands, dtype=np.float64)
    out = np.empty(bands.shape[1:] + (bands.shape[0],), dtype=np.uint8)
    for i, band in enumerate(bands):
        valid = band[band > 0] if (band > 0).any() else band.ravel()
        lo, hi = np.percentile(valid, [low, high])
        if hi <= lo:
            hi = lo + 1.0
        out[..., i] = np.clip((band - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)
    return out


def read_raster(path: str | Path, bands: tuple[int, ...] | None = None,
                bounds: tuple[float, float, float, float] | None = None) -> Raster:
    """Read an image as RGB.

    Parameters
    ----------
    path : GeoTIFF, PNG or JPEG.
    bands : 1-based band indices to use as R, G, B; default: (5, 3, 2) for
        8-band WorldView data, (1, 2, 3) for 3- or 4-band images, the single
        band repeated for panchromatic data.
    bounds : read only this window (left, bottom, right, top) in the
        raster's CRS.
    """
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
    from rasterio.windows import from_bounds

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: no such image file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                count = ds.count
                if bands is None:
                    bands = WORLDVIEW8_RGB if count == 8 else (1, 2, 3) if count >= 3 else (1, 1, 1)
                if len(bands) != 3 or any(not 1 <= b <= count for b in bands):
                    raise ImageError(f"{path}: has {count} band(s); cannot use bands {tuple(bands)} as RGB")
                georef = ds.crs is not None and not ds.transform.is_identity
                window = None
                if bounds is not None:
                    if not georef:
                        raise ImageError(f"{path}: not georeferenced, cannot read by bounds")
                    window = from_bounds(*bounds, transform=ds.transform).round_offsets().round_lengths()
                data = ds.read(list(bands), window=window)
                if georef:
                    b = ds.window_bounds(window) if window is not None else tuple(ds.bounds)
                    crs, pixel = ds.crs.to_string(), float(abs(ds.transform.a))
                else:
                    b, crs, pixel = None, None, None
    except RasterioIOError as e:
        raise ImageError(f"{path}: not a readable image ({e})") from None
    if data.size == 0:
        raise ImageError(f"{path}: the requested window is empty")
    if data.dtype == np.uint8:
        rgb = np.moveaxis(data, 0, -1).copy()
    else:
        if not np.isfinite(data.astype(np.float64)).all():
            raise ImageError(f"{path}: contains NaN or infinite pixels")
        rgb = stretch_to_uint8(data)
    return Raster(rgb=rgb, bounds=tuple(map(float, b)) if b is not None else None, crs=crs, pixel_m=pixel, source=str(path))


def common_bounds(*rasters_bounds: tuple[float, float, float, float], square: bool = True) -> tuple[float, float, float, float]:
    """Intersection of bounds (left, bottom, right, top); optionally the
    largest centred square inside it."""
    left = max(b[0] for b in rasters_bounds)
    bottom = max(b[1] for b in rasters_bounds)
    right = min(b[2] for b in rasters_bounds)
    top = min(b[3] for b in rasters_bounds)
    if right <= left or top <= bottom:
        raise ImageError("the images do not overlap")
    if square:
        side = min(right - left, top - bottom)
        cx, cy = (left + right) / 2, (bottom + top) / 2
        left, right, bottom, top = cx - side / 2, cx + side / 2, cy - side / 2, cy + side / 2
    return left, bottom, right, top


def cut_tiles(rgb: np.ndarray, rows: int, cols: int, margin: float = 0.0) -> np.ndarray:
    """Cut an image into ``rows x cols`` equal tiles.

    ``margin`` (fraction of a tile) widens each tile on every side where the
    image allows (context for rotating a tile to a heading); tiles are then
    resampled to a common size.  Returns ``(rows, cols, th, tw, 3)`` uint8.
    """
    import cv2

    H, W = rgb.shape[:2]
    if rows < 1 or cols < 1:
        raise ImageError(f"a grid needs at least 1x1 tiles, got {rows}x{cols}")
    th, tw = H / rows, W / cols
    if th < MIN_TILE_PIXELS or tw < MIN_TILE_PIXELS:
        raise ImageError(f"image of {W}x{H} px is too small for a {rows}x{cols} grid "
                         f"(tiles of {tw:.1f}x{th:.1f} px; at least {MIN_TILE_PIXELS} px per side needed)")
    size_h = int(round(th * (1 + 2 * margin)))
    size_w = int(round(tw * (1 + 2 * margin)))
    padded = cv2.copyMakeBorder(rgb, int(np.ceil(th * margin)), int(np.ceil(th * margin)),
                                int(np.ceil(tw * margin)), int(np.ceil(tw * margin)), cv2.BORDER_REFLECT)
    oy, ox = int(np.ceil(th * margin)), int(np.ceil(tw * margin))
    out = np.empty((rows, cols, size_h, size_w, 3), dtype=np.uint8)
    for r in range(rows):
        for c in range(cols):
            y0 = int(round(r * th - th * margin)) + oy
            x0 = int(round(c * tw - tw * margin)) + ox
            y1 = int(round((r + 1) * th + th * margin)) + oy
            x1 = int(round((c + 1) * tw + tw * margin)) + ox
            out[r, c] = cv2.resize(padded[y0:y1, x0:x1], (size_w, size_h), interpolation=cv2.INTER_AREA)
    return out


def rotate_to_heading(tile_with_margin: np.ndarray, heading: int, margin: float) -> np.ndarray:
    """The view of a camera flying at ``heading`` (0 = N, clockwise, 45 deg
    steps) over a tile: the image rotated so the heading points up, cropped
    to the tile.  ``tile_with_margin`` comes from :func:`cut_tiles` with the
    same ``margin`` (>= 0.21 keeps the 45-degree corners inside the image)."""
    import cv2

    h, w = tile_with_margin.shape[:2]
    # Flying toward heading h, the ground appears rotated by +45 h degrees
    # (counter-clockwise) in the camera frame.
    M = cv2.getRotationMatrix2D((w / 2, h / 2), 45.0 * heading, 1.0)
    rotated = cv2.warpAffine(tile_with_margin, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    ch, cw = int(round(h / (1 + 2 * margin))), int(round(w / (1 + 2 * margin)))
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    return rotated[y0:y0 + ch, x0:x0 + cw]
