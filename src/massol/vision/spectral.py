"""Spectral land-cover labels: the teacher of the land-cover classifier.

Multispectral bands a camera's true colour lacks (near-infrared, short-wave
infrared) name terrain at pixel scale: vegetation reflects near-infrared
(NDVI), water absorbs it (NDWI), bare soil is bright in SWIR and reddish,
asphalt is dark and flat across the spectrum.  These rules label the
training scenes; the classifier itself only ever sees true colour.

* ``read_imd`` / ``toa_reflectance``: DigitalGlobe ``.IMD`` calibration
  (``absCalFactor``, ``effectiveBandwidth``, ``meanSunEl``, acquisition date)
  to top-of-atmosphere reflectance, with the published band solar
  irradiances (Thuillier 2003, DigitalGlobe technical note
  "Radiometric use of WorldView-2/3 imagery", 2014/2016).
* ``spectral_labels``: per-pixel class index from reflectance bands.
* ``read_gpkg_polygons``: the polygons of a GeoPackage (SQLite + WKB), read
  with the standard library, so no GDAL vector driver is needed.

All functions are pure on arrays except the two readers.
"""

from __future__ import annotations

import datetime as _dt
import re
import sqlite3
import struct
from pathlib import Path

import numpy as np

from massol.errors import MassolError

CLASSES = ("water", "trees", "grass", "bare soil", "road", "building", "shadow")
"""The land-cover classes, in index order (the classifier's categories)."""

VEGETATION = ("trees", "grass")

# Band solar irradiance, W m-2 um-1 (Thuillier 2003 values of the DigitalGlobe notes).
ESUN = {
    "WV03": {"BAND_C": 1757.89, "BAND_B": 2004.61, "BAND_G": 1830.18, "BAND_Y": 1712.07, "BAND_R": 1535.33,
             "BAND_RE": 1348.08, "BAND_N": 1055.94, "BAND_N2": 858.77,
             "BAND_S1": 479.019, "BAND_S2": 263.797, "BAND_S3": 225.283, "BAND_S4": 197.552,
             "BAND_S5": 90.4178, "BAND_S6": 85.0642, "BAND_S7": 76.9507, "BAND_S8": 68.0988},
    "WV02": {"BAND_C": 1773.81, "BAND_B": 2007.27, "BAND_G": 1829.62, "BAND_Y": 1701.85, "BAND_R": 1538.85,
             "BAND_RE": 1346.09, "BAND_N": 1053.21, "BAND_N2": 856.599},
}


class SpectralError(MassolError):
    """Calibration metadata or vector labels cannot be read."""


def read_imd(path: str | Path) -> dict:
    """``{"satellite", "sun_elevation_deg", "date", "bands": [(name, absCalFactor, effectiveBandwidth), ...]}``
    from a DigitalGlobe ``.IMD`` file, bands in file order."""
    path = Path(path)
    if not path.is_file():
        raise SpectralError(f"{path}: no such .IMD file")
    text = path.read_text(errors="replace")
    bands = []
    for name, body in re.findall(r"BEGIN_GROUP = (BAND_\w+)(.*?)END_GROUP", text, flags=re.S):
        a = re.search(r"absCalFactor = ([-0-9.eE+]+);", body)
        w = re.search(r"effectiveBandwidth = ([-0-9.eE+]+);", body)
        if a and w:
            bands.append((name, a.group(1), w.group(1)))
    sat = re.search(r'satId = "(\w+)"', text)
    el = re.search(r"meanSunEl = +([-0-9.]+);", text)
    date = re.search(r"firstLineTime = (\d{4}-\d\d-\d\d)", text)
    if not bands or sat is None or el is None or date is None:
        raise SpectralError(f"{path}: missing band calibration, satId, meanSunEl or firstLineTime")
    return {"satellite": sat.group(1), "sun_elevation_deg": float(el.group(1)),
            "date": _dt.date.fromisoformat(date.group(1)),
            "bands": [(n, float(a), float(b)) for n, a, b in bands]}


def earth_sun_distance(date: _dt.date) -> float:
    """Earth-Sun distance in astronomical units (first-order approximation)."""
    doy = date.timetuple().tm_yday
    return float(1.0 - 0.01672 * np.cos(np.deg2rad(0.9856 * (doy - 4))))


def toa_reflectance(dn: np.ndarray, imd: dict) -> np.ndarray:
    """``(B, H, W)`` digital numbers -> ``(B, H, W)`` float32 top-of-atmosphere reflectance.

    ``rho = pi L d^2 / (E_sun cos(theta_s))`` with radiance ``L = absCalFactor * DN / effectiveBandwidth``.
    """
    dn = np.asarray(dn, dtype=np.float64)
    if dn.shape[0] != len(imd["bands"]):
        raise SpectralError(f"{dn.shape[0]} bands of data but the .IMD describes {len(imd['bands'])}")
    esun_table = ESUN.get(imd["satellite"])
    if esun_table is None:
        raise SpectralError(f"no solar irradiance table for satellite {imd['satellite']!r}")
    try:
        esun = np.array([esun_table[n] for n, _, _ in imd["bands"]])
    except KeyError as e:
        raise SpectralError(f"no solar irradiance for band {e.args[0]} of {imd['satellite']}") from None
    gain = np.array([a / b for _, a, b in imd["bands"]])
    d = earth_sun_distance(imd["date"])
    cos_sz = np.cos(np.deg2rad(90.0 - imd["sun_elevation_deg"]))
    scale = np.pi * d * d / (esun * cos_sz) * gain
    return (dn * scale[:, None, None]).astype(np.float32)


def normalized_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a - b) / (a + b)``, 0 where both are 0 (any matching shapes)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    s = a + b
    return np.where(s > 0, (a - b) / np.where(s > 0, s, 1.0), 0.0)


def _local_cv(x: np.ndarray, size: int = 5) -> np.ndarray:
    """Local coefficient of variation (std / mean) over ``size x size`` windows."""
    import cv2

    x = x.astype(np.float32)
    m = cv2.blur(x, (size, size))
    m2 = cv2.blur(x * x, (size, size))
    return np.sqrt(np.maximum(m2 - m * m, 0.0)) / np.maximum(m, 1e-6)


def spectral_labels(blue: np.ndarray, green: np.ndarray, red: np.ndarray, nir: np.ndarray,
                    swir1: np.ndarray | None = None, swir2: np.ndarray | None = None) -> np.ndarray:
    """Per-pixel class index into :data:`CLASSES` from reflectance bands, all ``(H, W)``.

    Rules, in order (first match wins):
      water      NDWI = (G - NIR)/(G + NIR) > 0.1, NIR < 0.15 and visible mean < 0.1 (dark)
      shadow     visible mean < 0.05 and NIR < 0.12 (too dark to name)
      trees      NDVI > 0.3 and a textured canopy (5x5 coefficient of variation of NIR > 0.12)
      grass      NDVI > 0.3 and smooth, or 0.18 < NDVI <= 0.3 (dry grass, fields)
      bare soil  reddish ((R - B)/(R + B) > 0.12) and, with SWIR, SWIR1 > NIR (BSI > 0)
      road       visible mean < 0.2 and spectrally flat (asphalt, concrete, parking)
      building   everything else (roofs, bright impervious)
    Reflectances are unitless (0..1). The rules are heuristics; docs/terrain.md judges what they give.
    """
    b, g, r, n = (np.asarray(x, np.float64) for x in (blue, green, red, nir))
    ndvi = normalized_difference(n, r)
    ndwi = normalized_difference(g, n)
    vis = (b + g + r) / 3.0
    redness = normalized_difference(r, b)
    flat = np.abs(redness) < 0.12
    cv = _local_cv(n)
    out = np.full(b.shape, CLASSES.index("building"), dtype=np.int8)
    if swir1 is not None:
        bsi = normalized_difference(np.asarray(swir1) + r, n + b)
        soil = (redness > 0.12) & (bsi > 0.0)
    else:
        soil = redness > 0.12
    road = (vis < 0.2) & flat
    veg = ndvi > 0.3
    # assign from the lowest precedence up, so the first rule listed wins
    out[road] = CLASSES.index("road")
    out[soil & (ndvi <= 0.18)] = CLASSES.index("bare soil")
    out[(ndvi > 0.18) & ~veg] = CLASSES.index("grass")
    out[veg & (cv <= 0.12)] = CLASSES.index("grass")
    out[veg & (cv > 0.12)] = CLASSES.index("trees")
    out[(vis < 0.05) & (n < 0.12)] = CLASSES.index("shadow")
    out[(ndwi > 0.1) & (n < 0.15) & (vis < 0.1)] = CLASSES.index("water")
    return out


def one_hot(labels: np.ndarray, n_classes: int = len(CLASSES)) -> np.ndarray:
    """``(H, W)`` int labels (-1 = unlabelled) -> ``(H, W, C)`` float32 one-hot (zeros where unlabelled)."""
    out = np.zeros(labels.shape + (n_classes,), np.float32)
    ok = labels >= 0
    out[ok, labels[ok]] = 1.0
    return out


def _wkb_polygons(buf: bytes) -> list[list[list[tuple[float, float]]]]:
    """Polygons (list of rings of (x, y)) from WKB Polygon / MultiPolygon (2-D, Z or M ignored)."""
    pos = 0

    def read(fmt):
        nonlocal pos
        vals = struct.unpack_from(fmt, buf, pos)
        pos += struct.calcsize(fmt)
        return vals

    def geometry():
        (order,) = read("B")
        e = "<" if order == 1 else ">"
        (kind,) = read(e + "I")
        dims = 2 + (kind // 1000 in (1, 2)) + (kind // 1000 == 3)
        base = kind % 1000
        if base == 3:
            (nrings,) = read(e + "I")
            rings = []
            for _ in range(nrings):
                (npts,) = read(e + "I")
                pts = read(e + "d" * (dims * npts))
                rings.append([(pts[i], pts[i + 1]) for i in range(0, len(pts), dims)])
            return [rings]
        if base == 6:
            (nparts,) = read(e + "I")
            polys = []
            for _ in range(nparts):
                polys.extend(geometry())
            return polys
        raise SpectralError(f"unsupported WKB geometry type {kind} (polygons only)")

    return geometry()


def read_gpkg_polygons(path: str | Path, label_field: str = "name") -> list[tuple[str, list]]:
    """``[(label, polygon rings), ...]`` of every polygon feature in a GeoPackage
    (GeoPackage binary header + WKB, read with sqlite3)."""
    path = Path(path)
    if not path.is_file():
        raise SpectralError(f"{path}: no such GeoPackage")
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            tables = [t for (t,) in con.execute("select table_name from gpkg_contents where data_type='features'")]
            out = []
            for t in tables:
                geom = con.execute("select column_name from gpkg_geometry_columns where table_name=?", (t,)).fetchone()[0]
                for blob, label in con.execute(f'select "{geom}", "{label_field}" from "{t}"'):
                    flags = blob[3]
                    env = (0, 32, 48, 48, 64)[(flags >> 1) & 7]
                    for poly in _wkb_polygons(bytes(blob[8 + env:])):
                        out.append((str(label), poly))
        finally:
            con.close()
    except sqlite3.Error as e:
        raise SpectralError(f"{path}: not a readable GeoPackage ({e})") from None
    return out


def relative_labels(green: np.ndarray, red: np.ndarray, nir: np.ndarray, water_ndwi: float = 0.3,
                    veg_ndvi: float = 0.2) -> np.ndarray:
    """Labels for uncalibrated digital numbers (no ``.IMD``), ``(H, W)`` each: water where
    NDWI > ``water_ndwi``; otherwise trees / grass where NDVI > ``veg_ndvi`` (textured / smooth
    NIR, as in :func:`spectral_labels`); otherwise bare soil. Ratios need no calibration."""
    g, r, n = (np.asarray(x, np.float64) for x in (green, red, nir))
    ndvi = normalized_difference(n, r)
    ndwi = normalized_difference(g, n)
    out = np.full(g.shape, CLASSES.index("bare soil"), dtype=np.int8)
    veg = (ndvi > veg_ndvi) & (ndwi <= water_ndwi)
    cv = _local_cv(n)
    out[veg] = CLASSES.index("grass")
    out[veg & (cv > 0.12)] = CLASSES.index("trees")
    out[ndwi > water_ndwi] = CLASSES.index("water")
    return out
