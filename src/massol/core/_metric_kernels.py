"""Compiled kernel of one step's localization metrics (definitions in :mod:`massol.core.metrics`).

Private to :mod:`massol.core`: :func:`massol.core.metrics.score_step` calls
:func:`score_step` with contiguous arrays whose ``(R, K)`` axes are flattened
to one batch axis ``B = R K``.  One pass per batch element over its states
finds the MAP state and the runner-up (the rule of
:func:`massol.core.filter.map_state_and_margin`, written out again here so the
scoring reads the belief once), then every per-agent metric of the step is
added to its running sum.  Each sum adds the same values in the same order as
the numpy code it replaced (the series means in numpy's pairwise order), so
the results are bitwise equal where ``log2`` and ``hypot`` are.
Imports only numpy and numba; no ``parallel`` (a sweep runs one worker per core).
"""

from __future__ import annotations

import numba
import numpy as np

_f8, _i8, _b1 = numba.float64, numba.int64, numba.boolean

# rows of the running sums ``acc`` ``(N_SUMS, B)`` written by :func:`score_step`
CORRECT, CORRECT_TILE, DISTANCE, HEADING, MARGIN, MARGIN_CORRECT, LOG_SCORE, CONFIDENT_WRONG = range(8)
N_SUMS = 8
# entries of the step's ``series`` ``(3,)``: the batch means of correctness, distance error, margin
FRACTION_CORRECT, DISTANCE_ERROR, MAP_CONFIDENCE = range(3)
_N_HEADINGS = 8  # the heading error is circular over eight headings (massol.core.grid.heading_error)
_PW_BLOCK = 128  # numpy's pairwise-summation block


def _in(dtype, ndim):
    """A C-contiguous input array type (read-only views accepted)."""
    return numba.types.Array(dtype, ndim, "C", readonly=True)


def _out(dtype, ndim):
    return numba.types.Array(dtype, ndim, "C")


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _block_sum(a, start, n):
    """``a[start:start + n].sum()`` for ``n <= 128`` in numpy's order: a plain
    running sum below 8 values, else eight interleaved running sums."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - n % 8:
        j = start + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@numba.njit(cache=True, nogil=True)  # typed by its callers
def pairwise_sum(a):
    """``a.sum()`` of a 1-d float64 array in numpy's pairwise order (blocks of at
    most 128 values, each summed by :func:`_block_sum`; longer runs halved at a
    multiple of 8 and the halves' sums added), so the result is bitwise numpy's.
    The halving is walked with an explicit stack (numba's cache cannot hold a
    self-recursive function)."""
    n = a.shape[0]
    if n <= _PW_BLOCK:
        return _block_sum(a, 0, n)
    starts = np.empty(64, dtype=np.int64)
    sizes = np.empty(64, dtype=np.int64)
    phase = np.zeros(64, dtype=np.int64)  # 0: left half to sum, 1: right half to sum, 2: both summed
    left = np.empty(64)
    starts[0], sizes[0], depth, res = 0, n, 0, 0.0
    while depth >= 0:
        s, m = starts[depth], sizes[depth]
        if m <= _PW_BLOCK:
            res = _block_sum(a, s, m)
            depth -= 1
            continue
        half = m // 2
        half -= half % 8
        if phase[depth] == 0:
            phase[depth] = 1
            starts[depth + 1], sizes[depth + 1], phase[depth + 1] = s, half, 0
            depth += 1
        elif phase[depth] == 1:
            left[depth], phase[depth] = res, 2
            starts[depth + 1], sizes[depth + 1], phase[depth + 1] = s + half, m - half, 0
            depth += 1
        else:
            res = left[depth] + res
            depth -= 1
    return res


@numba.njit(cache=True, nogil=True)
def _map_state(flat, b, u, use_u, rtol):
    """MAP state and margin of belief ``flat[b]`` ``(S,)``, S >= 2: the rule of
    ``massol.core.filter.map_state_and_margin`` (with ``_kernels.top_two``).

    The best state is the first maximum (a NaN counts as the maximum, as for
    ``np.argmax``); states within ``rtol`` of it are ties, broken by the uniform
    ``u`` in [0, 1) when ``use_u`` (uniformly among them, in index order), else
    given to the lowest index.  Returns (state, margin = best - runner-up)."""
    S = flat.shape[1]
    best = flat[b, 0]
    run = -np.inf
    k = 0
    nan = best != best
    for i in range(1, S):
        v = flat[b, i]
        if v > best:
            run = best
            best = v
            k = i
        elif v > run:
            run = v
        nan |= v != v
    if nan:  # as top_two: the first NaN is the best, the runner-up NaN, the lowest tie index 0
        k = 0
        while flat[b, k] == flat[b, k]:
            k += 1
        best = flat[b, k]
        margin = best - np.nan
        return (k, margin) if use_u else (0, margin)
    margin = best - run
    near = best * (1.0 - rtol)
    if run < near:  # the usual case: one state at the peak
        return k, margin
    if not use_u:  # the lowest index within rtol of the best
        for i in range(k):
            if flat[b, i] >= near:
                return i, margin
        return k, margin
    n_ties = 0
    for i in range(S):
        if flat[b, i] >= near:
            n_ties += 1
    pick = min(np.int64(u * n_ties), n_ties - 1)
    for i in range(S):
        if flat[b, i] >= near:
            if pick <= 0:
                return i, margin
            pick -= 1
    return k, margin


@numba.njit(numba.void(_in(_f8, 2), _in(_i8, 1), _in(_i8, 1), _in(_i8, 1), _in(_f8, 1), _b1, _i8, _i8, _i8,
                       _f8, _f8, _f8, _f8, _f8, _out(_f8, 2), _out(_f8, 3), _out(_f8, 1), _out(_f8, 2),
                       _out(_f8, 1)), cache=True, nogil=True)
def score_step(flat, row, col, heading, u, use_u, agents, cols, headings, rtol, dmax, cap, confident, step,
               acc, bins, first, scratch, series):
    """Add one step's metrics of beliefs ``flat`` ``(B, S)``, ``B = R K`` (run-major),
    ``S = H W D`` states in ``(row * W + col) * D + heading`` order, to the running sums.

    ``row``, ``col``, ``heading`` ``(B,)`` int64: the true states; ``u`` ``(B,)``:
    MAP tie uniforms (read only when ``use_u``); ``rtol``: the MAP tie tolerance;
    ``dmax``: the map's largest tile distance; ``cap``: the log score of a true
    state of probability zero (bits); ``confident``: the MAP probability called
    confident; ``step``: the 1-based step number written into ``first``.
    Updated in place: ``acc`` ``(N_SUMS, B)`` (rows CORRECT..CONFIDENT_WRONG;
    HEADING only when ``headings > 1``), ``bins`` ``(R, 3, n_bins)`` per-run count,
    summed MAP probability and summed correctness (agents pooled within a run),
    ``first`` ``(B,)`` (NaN until the first correct step).  Written: ``scratch``
    ``(2, B)`` (distance error, margin) and ``series`` ``(3,)`` (batch means).
    """
    B, S = flat.shape
    R, n_bins = bins.shape[0], bins.shape[2]
    n_correct = 0
    pooled = np.zeros((3, n_bins))
    for r in range(R):
        pooled[:] = 0.0
        for b in range(r * agents, (r + 1) * agents):
            if S < 2:
                est, margin = 0, 1.0
            else:
                est, margin = _map_state(flat, b, u[b] if use_u else 0.0, use_u, rtol)
            est_tile, est_head = divmod(est, headings)
            est_r, est_c = divmod(est_tile, cols)
            tile_ok = est_r == row[b] and est_c == col[b]
            ok = tile_ok and est_head == heading[b]
            dist = np.hypot(np.float64(est_r - row[b]), np.float64(est_c - col[b])) / dmax
            true_state = (row[b] * cols + col[b]) * headings + heading[b]
            if true_state < 0 or true_state >= S:
                raise IndexError("true state outside the map")
            p_true, p_map = flat[b, true_state], flat[b, est]
            acc[CORRECT, b] += 1.0 if ok else 0.0
            acc[CORRECT_TILE, b] += 1.0 if tile_ok else 0.0
            acc[DISTANCE, b] += dist
            if headings > 1:
                d = abs(est_head - heading[b]) % _N_HEADINGS
                acc[HEADING, b] += min(d, _N_HEADINGS - d) / headings
            acc[MARGIN, b] += margin
            if ok:
                acc[MARGIN_CORRECT, b] += margin
            score = -np.log2(p_true)
            acc[LOG_SCORE, b] += cap if score > cap else score  # NaN stays NaN, as np.minimum
            acc[CONFIDENT_WRONG, b] += 1.0 if p_map >= confident and not ok else 0.0
            if p_map == p_map:
                j = min(np.int64(p_map * n_bins), n_bins - 1)
                pooled[0, j] += 1.0
                pooled[1, j] += p_map
                pooled[2, j] += 1.0 if ok else 0.0
            if ok:
                n_correct += 1
                if first[b] != first[b]:
                    first[b] = step
            scratch[0, b] = dist
            scratch[1, b] = margin
        for i in range(3):
            for j in range(n_bins):
                bins[r, i, j] += pooled[i, j]
    series[FRACTION_CORRECT] = n_correct / B
    series[DISTANCE_ERROR] = pairwise_sum(scratch[0]) / B
    series[MAP_CONFIDENCE] = pairwise_sum(scratch[1]) / B
