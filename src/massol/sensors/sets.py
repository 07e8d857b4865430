"""The set sensor and adjacent-tile sensing (eqs. 3.3, 4.2; sections 5.8, figure 5-6).

Set sensor: the observed set is the true set of the tile with probability
``p`` and otherwise uniform over the other ``M - 1`` sets (eq. 4.2), so

    P(z = s | x) = p                 if S(x) = s
                 = (1 - p) / (M - 1)  otherwise.

Adjacent-tile sensing of depth ``k`` (0..3): besides its own tile, an agent at
heading ``h`` sees the three tiles it may move to next (headings h-1, h, h+1,
one step away) and, for depth 2 and 3, those three pushed one and two more
tiles along ``h``.  Each seen tile is an independent set observation.  The
hypothesis state ``(r, c, h)`` predicts which tile each observation came from,
so adjacent sensing is a geometric constraint per heading.  A seen tile that
lies off the map yields no observation; a hypothesis whose predicted tile is
off the map gets the neutral factor ``1 / M`` (the chance of any particular
label from an unmapped tile), so the map's edge alone never localises.

Descending schedule (section 5.8): with maximum depth ``k_max`` the flight is
split into ``k_max + 1`` equal parts flown at depths ``k_max, ..., 1, 0`` (in
the dissertation ``k_max = 3``, each depth a quarter of the flight).
"""

from __future__ import annotations

import numpy as np

from massol.core.grid import HEADING_STEPS, N_HEADINGS

MAX_ADJACENT_DEPTH = 3
SCHEDULES = ("descending", "constant")


def set_loglik_table(world: np.ndarray, sets: int, p: float) -> np.ndarray:
    """``log P(z = s | x)`` for every observed set ``s`` and tile ``x``.

    Parameters
    ----------
    world : (..., H, W) int labels in ``0..sets-1``.
    p : float in (0, 1], sensor fidelity (eq. 3.3).

    Returns
    -------
    (..., sets, H, W) float; ``-inf`` where ``p = 1`` rules a tile out.
    """
    if not 0 < p <= 1:
        raise ValueError(f"sensor fidelity p must lie in (0, 1], got {p}")
    world = np.asarray(world)
    if sets == 1:
        return np.zeros(world.shape[:-2] + (1,) + world.shape[-2:])
    wrong = (1.0 - p) / (sets - 1)
    match = world[..., None, :, :] == np.arange(sets)[:, None, None]
    with np.errstate(divide="ignore"):
        return np.where(match, np.log(p), np.log(wrong))


def observe_sets(true_sets: np.ndarray, sets: int, p: float, u_ok: np.ndarray, u_which: np.ndarray) -> np.ndarray:
    """Draw set observations (eq. 4.2) from uniforms ``u_ok``, ``u_which``."""
    true_sets = np.asarray(true_sets)
    if sets == 1:
        return np.zeros_like(true_sets)
    wrong = (true_sets + 1 + (u_which * (sets - 1)).astype(np.int64)) % sets
    return np.where(u_ok < p, true_sets, wrong)


def adjacent_offsets(depth: int) -> np.ndarray:
    """``(8, 3 * depth, 2)`` tile offsets (d_row, d_col) of the adjacent tiles
    seen at each heading, ordered by depth level then lateral (-1, 0, +1)."""
    if not 0 <= depth <= MAX_ADJACENT_DEPTH:
        raise ValueError(f"adjacent depth must lie in 0..{MAX_ADJACENT_DEPTH}, got {depth}")
    out = np.zeros((N_HEADINGS, 3 * depth, 2), dtype=np.int64)
    for h in range(N_HEADINGS):
        j = 0
        for level in range(1, depth + 1):
            for lateral in (-1, 0, 1):
                out[h, j] = HEADING_STEPS[(h + lateral) % N_HEADINGS] + (level - 1) * HEADING_STEPS[h]
                j += 1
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


def observation_loglik(table: np.ndarray, observed: np.ndarray, depth: int, headings: int) -> np.ndarray:
    """Log of :func:`observation_likelihood` (``log_table`` in, log out)."""
    with np.errstate(divide="ignore"):
        return np.log(observation_likelihood(np.exp(table), observed, depth, headings))


def likelihood_table(world: np.ndarray, sets: int, p: float) -> np.ndarray:
    """``P(z = s | x) / p``: :func:`set_loglik_table` on a linear scale with
    maximum one (every factor lies in [0, 1], so a product over the at most
    10 seen tiles stays far above underflow).  Shape ``(..., sets, H, W)``."""
    return np.exp(set_loglik_table(world, sets, p) - (np.log(p) if sets > 1 else 0.0))


def observation_likelihood(table: np.ndarray, observed: np.ndarray, depth: int, headings: int) -> np.ndarray:
    """Likelihood of a set observation over all states.

    Parameters
    ----------
    table : (R, M, H, W) from :func:`likelihood_table` (one world per run).
    observed : (R, K, 1 + 3 * depth) int
        Observed set of the own tile, then of each adjacent tile in the order
        of :func:`adjacent_offsets`; ``-1`` where the seen tile was off the map.
    depth : adjacent depth of this observation.
    headings : D, size of the heading axis (1 only with ``depth == 0``).

    Returns
    -------
    (R, K, H, W, D) float likelihood on the table's scale.
    """
    R, M, H, W = table.shape
    run = np.arange(R)[:, None, None]
    seen = observed >= 0
    maps = table[run, np.maximum(observed, 0)]  # (R, K, n, H, W)
    # 1/M on the table's scale: each tile's column over observed sets sums to the scale
    neutral = np.broadcast_to((table[:, :, 0, 0].sum(axis=1) / M)[:, None, None], seen.shape)
    return combine_observations(maps[..., None], seen, neutral, depth, headings)


def combine_observations(maps: np.ndarray, seen: np.ndarray, neutral: np.ndarray, depth: int, headings: int) -> np.ndarray:
    """Product of the likelihoods of the own tile and the adjacent tiles seen.

    Parameters
    ----------
    maps : (R, K, 1 + 3 * depth, H, W, Dm)
        Likelihood of each observation as a function of the tile (and, with
        ``Dm = D``, the heading) it came from; observation 0 is the own tile.
    seen : (R, K, 1 + 3 * depth) bool, False where the seen tile was off the map.
    neutral : (R, K, 1 + 3 * depth) factor for a hypothesis whose predicted
        tile lies off the map.
    depth, headings : adjacent depth and D.

    Returns
    -------
    (R, K, H, W, D): hypothesis ``(r, c, h)`` predicts that observation ``j``
    came from ``(r, c) + offset_j(h)`` (figure 5-6), a geometric constraint per heading.
    """
    R, K, n, H, W, Dm = maps.shape
    if depth > 0 and headings != N_HEADINGS:
        raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
    own = maps[:, :, 0]
    out = np.array(np.broadcast_to(np.moveaxis(own, -1, 2), (R, K, headings, H, W)))  # heading-major
    if depth == 0:
        return np.moveaxis(out, 2, -1)
    # Work heading-major so each adjacent tile is one slice-multiply per
    # heading, read from the observation maps padded with their neutral value
    # (all observations padded in one go).
    pad = depth
    offsets = adjacent_offsets(depth)
    adj = maps[:, :, 1:]
    padded = np.empty((R, K, n - 1, H + 2 * pad, W + 2 * pad, Dm))
    padded[:] = neutral[:, :, 1:, None, None, None]
    padded[:, :, :, pad:pad + H, pad:pad + W] = adj
    padded[~seen[:, :, 1:]] = 1.0  # unseen tiles contribute nothing
    if Dm == 1:
        padded = padded[..., 0]
    for j in range(n - 1):
        if not seen[:, :, 1 + j].any():
            continue
        pj = padded[:, :, j]
        for h in range(headings):
            dr, dc = offsets[h, j]
            # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
            window = pj[:, :, pad + dr:pad + dr + H, pad + dc:pad + dc + W]
            out[:, :, h] *= window if Dm == 1 else window[..., h]
    return np.moveaxis(out, 2, -1)
