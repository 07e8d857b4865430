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
    valid: np.ndarray | None = None  # (height, width) bool, False = nodata; None = every pixel valid
    bands: tuple[int, ...] | None = None  # the 1-based bands read as R, G, B
    notes: tuple[str, ...] = ()  # what was chosen or done silently before (default bands, reprojection)


def parse_bands(text: str) -> tuple[int, int, int]:
    """``"R,G,B"`` (1-based band numbers, e.g. ``"5,3,2"``) as a tuple; ImageError otherwise."""
    try:
        bands = tuple(int(x) for x in str(text).split(","))
    except ValueError:
        bands = ()
    if len(bands) != 3 or min(bands) < 1:
        raise ImageError(f"--bands must be three 1-based band numbers R,G,B such as 5,3,2, got {text!r}")
    return bands  # type: ignore[return-value]


def default_bands(count: int) -> tuple[tuple[int, int, int], str]:
    """The bands read as R, G, B when none are chosen, and why."""
    if count == 8:
        return WORLDVIEW8_RGB, "8 bands read as WorldView-2/3 (red 5, green 3, blue 2)"
    if count >= 3:
        return (1, 2, 3), f"{count} bands, bands 1, 2, 3 read as red, green, blue"
    return (1, 1, 1), f"{count} band(s), band 1 read as grey"


PIXEL_BYTES = 8 * 4  # float64 per band and the working copies of the stretch


def _check_pixels(path: Path, pixels: int, bands: int) -> None:
    """Refuse an image whose read would not fit in memory (the header's size, before decoding)."""
    from massol.checks import InputError, check_memory

    try:
        check_memory(pixels * bands * PIXEL_BYTES, f"reading {path} ({pixels / 1e6:.0f} Mpx)")
    except InputError as e:
        raise ImageError(str(e)) from None


def _check_complete_picture(path: Path, driver: str) -> None:
    """A truncated PNG or JPEG reads without complaint in GDAL; decode it fully with Pillow."""
    if driver not in ("PNG", "JPEG"):
        return
    from PIL import Image

    with open(path, "rb") as f:  # a complete file ends with its end marker (PNG IEND chunk, JPEG EOI)
        f.seek(max(0, path.stat().st_size - 16))
        tail = f.read()
    if (driver == "PNG" and not tail.endswith(b"IEND\xaeB`\x82")) or (driver == "JPEG" and b"\xff\xd9" not in tail):
        raise ImageError(f"{path}: a truncated {driver} image (its end marker is missing)")
    try:
        with Image.open(path) as im:
            im.load()
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise ImageError(f"{path}: a damaged, truncated or oversized {driver} image ({e})") from None


def _crs(text: str, path: Path):
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    try:
        return CRS.from_user_input(text)
    except CRSError as e:
        raise ImageError(f"the map's CRS {text!r} (to read {path} in) is not a CRS rasterio knows ({e})") from None


def _coverage_shortfall(want: tuple[float, float, float, float], have: tuple[float, float, float, float],
                        slack: float) -> tuple[float, list[str]]:
    """Fraction of ``want``'s area outside ``have`` (both left, bottom, right, top) and the
    sides where ``want`` reaches out by more than ``slack`` (same units)."""
    l, b, r, t = want
    L, B, R, T = have
    area = max(r - l, 0.0) * max(t - b, 0.0)
    inter = max(min(r, R) - max(l, L), 0.0) * max(min(t, T) - max(b, B), 0.0)
    sides = [name for name, gap in (("west", L - l), ("south", B - b), ("east", r - R), ("north", t - T))
             if gap > slack]
    return (1.0 - inter / area if area > 0 else 1.0), sides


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
                bounds: tuple[float, float, float, float] | None = None, crs: str | None = None) -> Raster:
    """Read an image as RGB.

    Parameters
    ----------
    path : GeoTIFF, PNG or JPEG.
    bands : 1-based band indices to use as R, G, B; default (:func:`default_bands`,
        announced in ``Raster.notes``): (5, 3, 2) for 8-band WorldView data,
        (1, 2, 3) for 3- or more band images, the single band repeated for
        panchromatic data.
    bounds : read only this window (left, bottom, right, top), in ``crs``
        (default: the raster's CRS).  The image must cover it (half a pixel
        of slack); otherwise ImageError says how much is missing and where.
    crs : the CRS of ``bounds``; an image in another CRS is reprojected to it
        (rasterio WarpedVRT), or refused naming both CRSs.

    Nodata (the file's nodata value or mask) is honoured: ``Raster.valid`` is
    False there; an image (or window) with no valid pixel is refused.
    """
    import rasterio
    from rasterio.errors import CRSError, NotGeoreferencedWarning, RasterioIOError
    from rasterio.windows import from_bounds

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: no such image file")
    if path.stat().st_size == 0:
        raise ImageError(f"{path}: empty file, not an image")
    notes: list[str] = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as src:
                if src.driver in ("PNG", "JPEG"):  # decoded whole, here and by Pillow
                    _check_pixels(path, src.width * src.height, 3)
                _check_complete_picture(path, src.driver)
                ds, vrt = src, None
                if bounds is not None and crs is not None and src.crs is not None and src.crs != _crs(crs, path):
                    from rasterio.vrt import WarpedVRT

                    try:
                        vrt = WarpedVRT(src, crs=crs)
                    except (CRSError, RasterioIOError, ValueError) as e:
                        raise ImageError(f"{path}: the image is in {src.crs.to_string()} and the map in {crs}; "
                                         f"cannot reproject between them ({e})") from None
                    ds = vrt
                    notes.append(f"reprojected from {src.crs.to_string()} to the map's {crs}")
                footprint = tuple(ds.bounds)  # the image's ground, in the map's CRS when reprojected
                if vrt is not None:
                    # GDAL's default warp grid has its own origin: reading the map's bounds from it would
                    # round them to that grid (a fraction of a pixel off). Warp onto a grid whose edges
                    # are the map's bounds, at about the image's own resolution.
                    from rasterio.transform import from_origin

                    left, bottom, right, top = map(float, bounds)
                    width = max(1, int(round((right - left) / abs(vrt.transform.a))))
                    height = max(1, int(round((top - bottom) / abs(vrt.transform.e))))
                    _check_pixels(path, width * height, 3)
                    aligned = WarpedVRT(src, crs=crs, width=width, height=height,
                                        transform=from_origin(left, top, (right - left) / width,
                                                              (top - bottom) / height))
                    vrt.close()
                    ds = vrt = aligned
                try:
                    count = ds.count
                    if bands is None:
                        bands, why = default_bands(count)
                        notes.append(f"bands {','.join(map(str, bands))}: {why} (choose with --bands R,G,B)")
                    bands = tuple(int(b) for b in bands)
                    if len(bands) != 3 or any(not 1 <= b <= count for b in bands):
                        raise ImageError(f"{path}: has {count} band(s); cannot use bands {bands} as RGB "
                                         f"(1-based, each in 1..{count})")
                    georef = ds.crs is not None and not ds.transform.is_identity
                    window = None
                    if bounds is not None:
                        if not georef:
                            raise ImageError(f"{path}: not georeferenced, cannot read by bounds")
                        missing, sides = _coverage_shortfall(tuple(bounds), footprint,
                                                             slack=0.5 * abs(ds.transform.a))
                        if sides:
                            raise ImageError(f"{path}: the image does not cover the map's bounds: {missing:.1%} of "
                                             f"the map's area is missing (short on the {', '.join(sides)} side"
                                             f"{'s' if len(sides) > 1 else ''}); image bounds {tuple(round(x, 1) for x in footprint)}, "
                                             f"map bounds {tuple(round(x, 1) for x in bounds)}")
                        window = from_bounds(*bounds, transform=ds.transform).round_offsets().round_lengths()
                    n_pixels = (int(window.width) * int(window.height)) if window is not None else ds.width * ds.height
                    _check_pixels(path, n_pixels, 3)
                    data = ds.read(list(bands), window=window)
                    mask = ds.dataset_mask(window=window) if data.size else None
                    if georef:
                        b = ds.window_bounds(window) if window is not None else tuple(ds.bounds)
                        out_crs, pixel = ds.crs.to_string(), float(abs(ds.transform.a))
                    else:
                        b, out_crs, pixel = None, None, None
                finally:
                    if vrt is not None:
                        vrt.close()
    except (RasterioIOError, CRSError) as e:
        raise ImageError(f"{path}: not a readable image ({e})") from None
    if data.size == 0:
        raise ImageError(f"{path}: the requested window is empty")
    valid = None if mask is None or mask.all() else mask > 0
    if valid is not None and not valid.any():
        raise ImageError(f"{path}: every pixel is nodata" + (" in the map's bounds" if bounds is not None else ""))
    if data.dtype == np.uint8:
        rgb = np.moveaxis(data, 0, -1).copy()
    else:
        finite = np.isfinite(data.astype(np.float64))
        if not finite[:, valid if valid is not None else slice(None)].all():
            raise ImageError(f"{path}: contains NaN or infinite pixels (not marked nodata)")
        data = np.where(finite, data, 0)
        rgb = stretch_to_uint8(data if valid is None else np.where(valid, data, 0))
    if valid is not None:
        rgb[~valid] = 0
    return Raster(rgb=rgb, bounds=tuple(map(float, b)) if b is not None else None, crs=out_crs, pixel_m=pixel,
                  source=str(path), valid=valid, bands=bands, notes=tuple(notes))


def tile_valid_fraction(valid: np.ndarray | None, rows: int, cols: int) -> np.ndarray:
    """Fraction of valid (not nodata) pixels in each of the ``rows x cols`` tiles, ``(rows, cols)``."""
    if valid is None:
        return np.ones((rows, cols))
    H, W = valid.shape
    ys = np.round(np.arange(rows + 1) * H / rows).astype(int)
    xs = np.round(np.arange(cols + 1) * W / cols).astype(int)
    csum = np.pad(valid.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    total = csum[ys[1:, None], xs[None, 1:]] - csum[ys[:-1, None], xs[None, 1:]] \
        - csum[ys[1:, None], xs[None, :-1]] + csum[ys[:-1, None], xs[None, :-1]]
    area = (ys[1:] - ys[:-1])[:, None] * (xs[1:] - xs[:-1])[None, :]
    return total / np.maximum(area, 1)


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
