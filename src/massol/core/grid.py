"""Grids, headings and set worlds (dissertation sections 3.4.1, 3.6.1, 3.6.2, 5.5).

A map is a grid of ``H x W`` tiles, row 0 at the north edge and column 0 at the
west edge; tile index ``i = row * W + col``.  Distances between tiles are
Euclidean between tile centres, in tile units.

Headings are 8 states, index 0..7 = N, NE, E, SE, S, SW, W, NW (clockwise,
45 degrees apart).  ``HEADING_STEPS[h]`` is the (d_row, d_col) of one tile of
advance along heading ``h``.

A *set world* labels every tile with one of ``M`` disjoint sets (eq. 3.2).
Worlds are plain ``(H, W)`` integer arrays; the generators here take an explicit
``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

N_HEADINGS = 8
HEADING_NAMES = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
# (d_row, d_col) per heading; row grows southward, column grows eastward.
HEADING_STEPS = np.array(
    [(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)], dtype=np.int64
)
# Slack for comparing tile distances, which are square roots of integers,
# with a measured range (a ring's edge is inclusive).
DIST_TOL = 1e-9
# The 9 moves of the free model of section 3.6.1: stay, or one of the 8 neighbours.
FREE_STEPS = np.vstack([np.zeros((1, 2), dtype=np.int64), HEADING_STEPS])


def max_tile_distance(rows: int, cols: int) -> float:
    """Largest centre-to-centre distance on the grid (tile units), the
    normaliser ``D = max(d_ij)`` of figure 3-4."""
    return float(np.hypot(rows - 1, cols - 1)) if rows * cols > 1 else 1.0


def tile_distance(a_row, a_col, b_row, b_col) -> np.ndarray:
    """Euclidean distance between tile centres (tile units); broadcasts."""
    return np.hypot(np.asarray(a_row) - np.asarray(b_row), np.asarray(a_col) - np.asarray(b_col))


def heading_error(h_est, h_true) -> np.ndarray:
    """Circular heading difference in heading steps, in 0..4; broadcasts."""
    d = np.abs(np.asarray(h_est) - np.asarray(h_true)) % N_HEADINGS
    return np.minimum(d, N_HEADINGS - d)


def shift2d(a: np.ndarray, d_row: int, d_col: int, fill: float = 0.0) -> np.ndarray:
    """Return ``out`` with ``out[..., r, c] = a[..., r - d_row, c - d_col]``.

    Cells whose source lies outside the grid get ``fill``.  Moving mass by
    ``(d_row, d_col)`` is ``shift2d(mass, d_row, d_col)``; looking up the value
    at ``(r + d_row, c + d_col)`` is ``shift2d(a, -d_row, -d_col)``.
    """
    H, W = a.shape[-2:]
    out = np.full_like(a, fill)
    if abs(d_row) >= H or abs(d_col) >= W:
        return out
    dst_r = slice(max(d_row, 0), H + min(d_row, 0))
    src_r = slice(max(-d_row, 0), H + min(-d_row, 0))
    dst_c = slice(max(d_col, 0), W + min(d_col, 0))
    src_c = slice(max(-d_col, 0), W + min(-d_col, 0))
    out[..., dst_r, dst_c] = a[..., src_r, src_c]
    return out


def add_shifted(out: np.ndarray, a: np.ndarray, d_row: int, d_col: int) -> None:
    """In place: ``out[..., r, c] += a[..., r - d_row, c - d_col]`` where the
    source lies on the grid (the allocation-free form of :func:`shift2d`)."""
    H, W = a.shape[-2:]
    if abs(d_row) >= H or abs(d_col) >= W:
        return
    dst = (..., slice(max(d_row, 0), H + min(d_row, 0)), slice(max(d_col, 0), W + min(d_col, 0)))
    src = (..., slice(max(-d_row, 0), H + min(-d_row, 0)), slice(max(-d_col, 0), W + min(-d_col, 0)))
    out[dst] += a[src]


def inner_region(rows: int, cols: int, inner: tuple[int, int] | None) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1) half-open bounds of the centred inner region
    of the edge-free setup (section 3.6.2, figure 3-5); the whole map if
    ``inner`` is None."""
    if inner is None:
        return 0, rows, 0, cols
    ih, iw = inner
    if not (1 <= ih <= rows and 1 <= iw <= cols):
        raise ValueError(f"inner region {ih}x{iw} does not fit in a {rows}x{cols} map")
    r0 = (rows - ih) // 2
    c0 = (cols - iw) // 2
    return r0, r0 + ih, c0, c0 + iw


def region_mask(rows: int, cols: int, inner: tuple[int, int] | None) -> np.ndarray:
    """Boolean ``(rows, cols)`` mask of the region agents may move in."""
    r0, r1, c0, c1 = inner_region(rows, cols, inner)
    mask = np.zeros((rows, cols), dtype=bool)
    mask[r0:r1, c0:c1] = True
    return mask


# --- set worlds ---------------------------------------------------------------


def uniform_world(rows: int, cols: int, sets: int, rng: np.random.Generator) -> np.ndarray:
    """Each tile's set drawn independently and uniformly from ``sets``
    (section 3.6.2).  Returns ``(rows, cols)`` int labels in ``0..sets-1``."""
    _check_world_args(rows, cols, sets)
    return rng.integers(0, sets, size=(rows, cols))


def homogeneous_world(rows: int, cols: int) -> np.ndarray:
    """The 1-set control world of section 3.6.2 (every tile in set 0)."""
    _check_world_args(rows, cols, 1)
    return np.zeros((rows, cols), dtype=np.int64)


def correlated_world(
    rows: int, cols: int, sets: int, correlation_length: float, rng: np.random.Generator
) -> np.ndarray:
    """A spatially correlated, terrain-like set world (3.6.2, last paragraph).

    One white-noise field per set is smoothed with a Gaussian of standard
    deviation ``correlation_length`` tiles and each tile takes the set whose
    field is largest there, which gives contiguous patches of comparable size.
    """
    _check_world_args(rows, cols, sets)
    if not correlation_length > 0:
        raise ValueError(f"correlation_length must be > 0 tiles, got {correlation_length}")
    if sets == 1:
        return homogeneous_world(rows, cols)
    noise = rng.standard_normal((sets, rows, cols))
    from scipy import ndimage  # here: importing it costs a worker process 0.1-0.3 s, and only this world needs it

    fields = ndimage.gaussian_filter(noise, sigma=(0, correlation_length, correlation_length), mode="reflect")
    return np.argmax(fields, axis=0).astype(np.int64)


def set_sizes(world: np.ndarray, sets: int) -> np.ndarray:
    """``|S_m|`` for every set; ``world`` is ``(..., H, W)``, result ``(..., sets)``."""
    flat = world.reshape(world.shape[:-2] + (-1,))
    return (flat[..., None] == np.arange(sets)).sum(axis=-2)


def validate_world(world: np.ndarray, sets: int) -> np.ndarray:
    """Check a label grid: 2-D (or batched), integer, labels in ``0..sets-1``."""
    world = np.asarray(world)
    if world.ndim < 2:
        raise ValueError(f"a world is an (H, W) grid of set labels, got shape {world.shape}")
    if not np.issubdtype(world.dtype, np.integer):
        raise ValueError(f"world labels must be integers, got dtype {world.dtype}")
    if world.size and (world.min() < 0 or world.max() >= sets):
        raise ValueError(f"world labels must lie in 0..{sets - 1}, found {world.min()}..{world.max()}")
    return world


def _check_world_args(rows: int, cols: int, sets: int) -> None:
    if rows < 1 or cols < 1:
        raise ValueError(f"a world needs at least 1x1 tiles, got {rows}x{cols}")
    if sets < 1:
        raise ValueError(f"a world needs at least 1 set, got {sets}")
    if sets > rows * cols:
        raise ValueError(f"{sets} sets do not fit in {rows * cols} tiles")
