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
    if depth > 0 and Dm == 1 and lead:
        return _combine_batch_last(log_maps[..., 0], seen, log_neutral, depth, headings)
    own = np.moveaxis(log_maps[..., 0, :, :, :], -1, -3)  # (..., Dm, H, W)
    out = np.array(np.broadcast_to(own, lead + (headings, H, W)))  # heading-major
    if depth == 0:
        return np.moveaxis(out, -3, -1)
    # Heading-major, so each adjacent tile is one slice-add per heading, read
    # from the observation maps padded with their neutral value (all
    # observations padded in one go); an unseen tile adds nothing.
    pad = depth
    offsets = adjacent_offsets(depth)
    padded = np.empty(lead + (n - 1, H + 2 * pad, W + 2 * pad, Dm))
    padded[:] = log_neutral[..., 1:, None, None, None]
    padded[..., pad:pad + H, pad:pad + W, :] = log_maps[..., 1:, :, :, :]
    padded[~seen[..., 1:]] = 0.0
    if Dm == 1:
        padded = padded[..., 0]
    for j in range(n - 1):
        if not seen[..., 1 + j].any():
            continue
        pj = padded[..., j, :, :] if Dm == 1 else padded[..., j, :, :, :]
        for h in range(headings):
            dr, dc = offsets[h, j]
            # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
            if Dm == 1:
                out[..., h, :, :] += pj[..., pad + dr:pad + dr + H, pad + dc:pad + dc + W]
            else:
                out[..., h, :, :] += pj[..., pad + dr:pad + dr + H, pad + dc:pad + dc + W, h]
    return np.moveaxis(out, -3, -1)


def _combine_batch_last(log_maps: np.ndarray, seen: np.ndarray, log_neutral: np.ndarray, depth: int,
                        headings: int) -> np.ndarray:
    """:func:`combine_log_observations` for heading-free maps ``(..., n, H, W)``
    with batch axes, computed with the batch as the last (contiguous) axis:
    each slice-add then runs over ``W x batch`` contiguous values instead of
    ``W``.  The same additions in the same order, so the same numbers."""
    *lead, n, H, W = log_maps.shape
    lead = tuple(lead)
    B = int(np.prod(lead))
    pad = depth
    maps = log_maps.reshape((B, n, H, W))
    seen_t = np.ascontiguousarray(np.broadcast_to(seen, lead + (n,)).reshape(B, n)[:, 1:].T)  # (n - 1, B)
    neutral_t = np.broadcast_to(log_neutral, lead + (n,)).reshape(B, n)[:, 1:].T
    # the neutral value around the map, the observation maps inside; an unseen tile adds nothing
    padded = np.empty((n - 1, H + 2 * pad, W + 2 * pad, B))
    padded[:] = np.where(seen_t, neutral_t, 0.0)[:, None, None, :]
    np.copyto(padded[:, pad:pad + H, pad:pad + W, :], np.moveaxis(maps[:, 1:], 0, -1), where=seen_t[:, None, None, :])
    out = np.empty((headings, H, W, B))
    out[:] = np.moveaxis(maps[:, 0], 0, -1)
    offsets = adjacent_offsets(depth)
    for j in range(n - 1):
        if not seen_t[j].any():
            continue
        pj = padded[j]
        for h in range(headings):
            dr, dc = offsets[h, j]
            # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
            out[h] += pj[pad + dr:pad + dr + H, pad + dc:pad + dc + W]
    return np.ascontiguousarray(np.transpose(out, (3, 1, 2, 0))).reshape(lead + (H, W, headings))
