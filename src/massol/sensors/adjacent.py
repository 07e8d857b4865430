"""Adjacent-tile sensing and the descending schedule (section 5.8, figure 5-6).

Besides its own tile, an agent at heading ``h`` sees the three tiles it may
move to next (headings h-1, h, h+1, one step away) and, for depth 2 and 3,
those three pushed one and two more tiles along ``h``.  Each seen tile is an
independent observation.  The hypothesis state ``(r, c, h)`` predicts which
tile each observation came from, so adjacent sensing is a geometric
constraint per heading.  A seen tile that lies off the map yields no
observation; a hypothesis whose predicted tile is off the map gets a neutral
factor (the sensor's mean likelihood), so the map's edge alone never localises.

Descending schedule: with maximum depth ``k_max`` the flight is split into
``k_max + 1`` equal parts flown at depths ``k_max, ..., 1, 0`` (in the
dissertation ``k_max = 3``, each depth a quarter of the flight).

Every function here is sensor-agnostic and works on log-likelihoods.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from massol.core.grid import HEADING_STEPS, N_HEADINGS
from massol.sensors import _kernels

MAX_ADJACENT_DEPTH = 3
SCHEDULES = ("descending", "constant")


def adjacent_offsets(depth: int) -> np.ndarray:
    """``(8, 3 * depth, 2)`` tile offsets (d_row, d_col) of the adjacent tiles
    seen at each heading, ordered by depth level then lateral (-1, 0, +1)
    (a read-only table, built once per depth)."""
    if not 0 <= depth <= MAX_ADJACENT_DEPTH:
        raise ValueError(f"adjacent depth must lie in 0..{MAX_ADJACENT_DEPTH}, got {depth}")
    return _adjacent_offsets(int(depth))


@lru_cache(maxsize=None)
def _adjacent_offsets(depth: int) -> np.ndarray:
    out = np.zeros((N_HEADINGS, 3 * depth, 2), dtype=np.int64)
    for h in range(N_HEADINGS):
        j = 0
        for level in range(1, depth + 1):
            for lateral in (-1, 0, 1):
                out[h, j] = HEADING_STEPS[(h + lateral) % N_HEADINGS] + (level - 1) * HEADING_STEPS[h]
                j += 1
    out.flags.writeable = False
    return out


def depth_schedule(steps: int, max_depth: int, schedule: str = "descending") -> np.ndarray:
    """Adjacent depth at each step ``0..steps-1`` (section 5.8)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"adjacent schedule must be one of {SCHEDULES}, got {schedule!r}")
    if not 0 <= max_depth <= MAX_ADJACENT_DEPTH:
        raise ValueError(f"adjacent depth must lie in 0..{MAX_ADJACENT_DEPTH}, got {max_depth}")
    if schedule == "constant":
        return np.full(steps, max_depth, dtype=np.int64)
    t = np.arange(steps)
    return max_depth - (t * (max_depth + 1)) // max(steps, 1)


def seen_tiles(rows: int, cols: int, pos_r, pos_c, heading, depth: int):
    """Tiles seen by walkers at (pos_r, pos_c, heading): own tile first.

    Returns (r, c, on_map) arrays of shape ``(..., 1 + 3 * depth)``.
    """
    pos_r, pos_c, heading = map(np.asarray, (pos_r, pos_c, heading))
    off = adjacent_offsets(depth)[heading]  # (..., 3*depth, 2)
    r = np.concatenate([pos_r[..., None], pos_r[..., None] + off[..., 0]], axis=-1)
    c = np.concatenate([pos_c[..., None], pos_c[..., None] + off[..., 1]], axis=-1)
    on_map = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    return r, c, on_map


def combine_log_observations(log_maps: np.ndarray, seen: np.ndarray, log_neutral: np.ndarray, depth: int,
                              headings: int, weight: np.ndarray | None = None) -> np.ndarray:
    """Log-likelihood of the own tile's and the adjacent tiles' observations together.

    Parameters
    ----------
    log_maps : (..., 1 + 3 * depth, H, W, Dm)
        ``log P(z_j | tile)`` of each observation ``j`` as a function of the
        tile (and, with ``Dm = D``, the heading) it came from; ``j = 0`` is
        the own tile.
    seen : (..., 1 + 3 * depth) bool, False where the seen tile was off the map.
    log_neutral : (..., 1 + 3 * depth) log factor for a hypothesis whose
        predicted tile lies off the map.
    depth, headings : adjacent depth and D.
    weight : (..., 1 + 3 * depth) or None: each observation's log-likelihood
        (and neutral factor) is multiplied by it (a tempered, repeated image).

    Returns
    -------
    (..., H, W, D): hypothesis ``(r, c, h)`` predicts that observation ``j``
    came from ``(r, c) + offset_j(h)`` (figure 5-6), a geometric constraint
    per heading; the observations are independent given the state, so
    their log-likelihoods add.
    """
    *lead, n, H, W, Dm = log_maps.shape
    lead = tuple(lead)
    if weight is not None:
        weight = np.asarray(weight, dtype=float)
        log_maps = log_maps * weight[..., None, None, None]
        log_neutral = log_neutral * weight
    if depth > 0 and headings != N_HEADINGS:
        raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
    if not 1 <= n <= 1 + 3 * depth or Dm not in (1, headings):
        raise ValueError(f"{n} observation maps over {Dm} headings do not fit depth {depth} and {headings} headings")
    lead = np.broadcast_shapes(lead, np.shape(seen)[:-1], np.shape(log_neutral)[:-1])
    B = int(np.prod(lead, dtype=np.int64))
    maps = np.ascontiguousarray(np.broadcast_to(log_maps, lead + (n, H, W, Dm)), dtype=float).reshape(B * n, H, W, Dm)
    out = combine_indexed(maps, np.arange(B * n, dtype=np.int64).reshape(B, n),
                          np.broadcast_to(seen, lead + (n,)).reshape(B, n),
                          np.broadcast_to(log_neutral, lead + (n,)).reshape(B, n), depth, headings)
    return out.reshape(lead + (H, W, headings))


def combine_indexed(maps: np.ndarray, index: np.ndarray, seen: np.ndarray, log_neutral: np.ndarray, depth: int,
                    headings: int, product: bool = False) -> np.ndarray:
    """:func:`combine_log_observations` with the maps handed in by index.

    ``maps`` ``(S, H, W, Dm)`` distinct log-likelihood maps; ``index``,
    ``seen``, ``log_neutral`` ``(B, n)``: observation ``j`` of batch entry
    ``b`` has the map ``maps[index[b, j]]``.  Returns ``(B, H, W, headings)``.
    A sensor whose observation picks one of a few maps (the set sensor: one
    map per set) passes its table, so nothing of size ``B x n x H x W`` is
    gathered.  The additions are those of :func:`combine_log_observations`, in
    the same order (one compiled kernel, :func:`massol.sensors._kernels.combine_adjacent`).
    With ``product``, ``maps`` and ``log_neutral`` are likelihoods on the linear
    scale instead, multiplied in the same order, and each batch element is
    returned over its maximum: ``exp(combined - max)`` to round-off.
    """
    S, H, W, Dm = maps.shape
    B, n = np.shape(index)
    if depth > 0 and headings != N_HEADINGS:
        raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
    if not 1 <= n <= 1 + 3 * depth or Dm not in (1, headings):
        raise ValueError(f"{n} observation maps over {Dm} headings do not fit depth {depth} and {headings} headings")
    out = np.empty((B, H, W, headings))
    # one compiled pass per batch element: each seen adjacent tile one shifted add per heading
    # (an unseen tile adds nothing; off the map, the neutral factor)
    _kernels.combine_adjacent(np.ascontiguousarray(maps, dtype=float), np.ascontiguousarray(index, dtype=np.int64),
                              np.ascontiguousarray(seen, dtype=bool), np.ascontiguousarray(log_neutral, dtype=float),
                              _offset_table(depth, headings), out, bool(product))
    return out


@lru_cache(maxsize=None)
def _offset_table(depth: int, headings: int) -> np.ndarray:
    """``(headings, 3 * depth, 2)`` offsets of :func:`adjacent_offsets` (none for depth 0)."""
    return np.ascontiguousarray(adjacent_offsets(depth)[:headings]) if depth else np.zeros((headings, 0, 2), np.int64)
