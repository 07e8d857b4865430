"""Compiled kernel of one step's localization metrics (definitions in :mod:`massol.core.metrics`).

Private to :mod:`massol.core`: :func:`massol.core.metrics.score_step` calls
:func:`score_step` with contiguous arrays whose ``(R, K)`` axes are flattened
to one batch axis ``B = R K``.  One pass per batch element over its states
finds the MAP state and the runner-up (the rule of
:func:`massol.core.filter.map_state_and_margin`, written out again here so the
scoring reads the belief once), then every per-agent metric of the step is
added to its running sum (but the log score: numba's ``log2`` and numpy's
differ in the last bit on some machines, so the caller takes it with numpy
from the probabilities of the true states the kernel hands back).  Each sum
adds the same values in the same order as the numpy code it replaced (the
series means in numpy's pairwise order), so the results are bitwise equal
where ``hypot`` is (libm's in both).
Imports only numpy and numba; no ``parallel`` (a sweep runs one worker per core).
"""

from __future__ import annotations

import numba
import numpy as np

_f8, _i8, _b1 = numba.float64, numba.int64, numba.boolean

# rows of the running sums ``acc`` ``(N_SUMS, B)`` written by :func:`score_step` (massol.core.metrics.SCORE_SUMS)
CORRECT, CORRECT_TILE, DISTANCE, HEADING, MARGIN, MARGIN_CORRECT, LOG_SCORE, CONFIDENT_WRONG = range(8)
N_SUMS = 8
# entries of the step's ``series`` ``(3,)``: the batch means of correctness, distance error, margin
FRACTION_CORRECT, DISTANCE_ERROR, MAP_CONFIDENCE = range(3)
_N_HEADINGS = 8  # the heading error is circular over eight headings (massol.core.grid.heading_error)
# A MAP probability within this relative distance below a calibration bin's lower edge or the
# confident threshold counts as on it.  Set-sensing beliefs are uniform over their consistent tiles,
# so P(MAP) is often an exact ratio (1/2, 3/10, 9/10) that rounding leaves one ulp either side of
# the edge; without it such a step's bin, and the calibration error, follow the last bit.
EDGE_RTOL = 1e-9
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


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _top_two(row):
    """The best value of ``row`` ``(S,)``, S >= 1, and the runner-up (the best value
    at any other index; equal to the best when it is tied), and whether ``row``
    holds a NaN (the two values are then meaningless).

    Eight interleaved lanes of compare-and-select, each keeping its best and
    runner-up, merged at the end: no branch and no dependency from one value to
    the next, so the pass runs at about the speed of a read.  The lanes' plain
    sums reveal a NaN (a NaN never wins a comparison)."""
    S = row.shape[0]
    n8 = S - S % 8
    inf = np.inf
    b0 = b1 = b2 = b3 = b4 = b5 = b6 = b7 = -inf
    r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = -inf
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    for i in range(0, n8, 8):
        v = row[i + 0]
        lo = v if v < b0 else b0
        r0 = lo if lo > r0 else r0
        b0 = v if v > b0 else b0
        s0 += v
        v = row[i + 1]
        lo = v if v < b1 else b1
        r1 = lo if lo > r1 else r1
        b1 = v if v > b1 else b1
        s1 += v
        v = row[i + 2]
        lo = v if v < b2 else b2
        r2 = lo if lo > r2 else r2
        b2 = v if v > b2 else b2
        s2 += v
        v = row[i + 3]
        lo = v if v < b3 else b3
        r3 = lo if lo > r3 else r3
        b3 = v if v > b3 else b3
        s3 += v
        v = row[i + 4]
        lo = v if v < b4 else b4
        r4 = lo if lo > r4 else r4
        b4 = v if v > b4 else b4
        s4 += v
        v = row[i + 5]
        lo = v if v < b5 else b5
        r5 = lo if lo > r5 else r5
        b5 = v if v > b5 else b5
        s5 += v
        v = row[i + 6]
        lo = v if v < b6 else b6
        r6 = lo if lo > r6 else r6
        b6 = v if v > b6 else b6
        s6 += v
        v = row[i + 7]
        lo = v if v < b7 else b7
        r7 = lo if lo > r7 else r7
        b7 = v if v > b7 else b7
        s7 += v
    for i in range(n8, S):
        v = row[i]
        lo = v if v < b0 else b0
        r0 = lo if lo > r0 else r0
        b0 = v if v > b0 else b0
        s0 += v
    # merge: the runner-up is the best of the lanes' runners-up and of the lanes' bests but one at the top
    best = b0
    for x in (b1, b2, b3, b4, b5, b6, b7):
        best = x if x > best else best
    run = r0
    for x in (r1, r2, r3, r4, r5, r6, r7):
        run = x if x > run else run
    seen = False
    for x in (b0, b1, b2, b3, b4, b5, b6, b7):
        if x == best and not seen:
            seen = True
        elif x > run:
            run = x
    total = ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))
    return best, run, total != total


@numba.njit(cache=True, nogil=True)  # typed by its callers
def _map_state(row, u, use_u, rtol):
    """MAP state and margin of one belief ``row`` ``(S,)``, S >= 2: the rule of
    ``massol.core.filter.map_state_and_margin`` (with ``_kernels.top_two``).

    The best state is the first maximum (a NaN counts as the maximum, as for
    ``np.argmax``; the margin is then NaN and the lowest tie index 0); states
    within ``rtol`` of it are ties, broken by the uniform ``u`` in [0, 1) when
    ``use_u`` (uniformly among them, in index order), else given to the lowest
    index.  Returns (state, margin = best - runner-up)."""
    S = row.shape[0]
    best, run, maybe_nan = _top_two(row)
    if maybe_nan:  # a NaN, or +inf beside -inf
        for i in range(S):
            if row[i] != row[i]:
                return (i, np.nan) if use_u else (0, np.nan)
    k = 0
    while row[k] != best:  # the first maximum, as np.argmax
        k += 1
    margin = best - run
    near = best * (1.0 - rtol)
    if run < near:  # the usual case: one state at the peak
        return k, margin
    if not use_u:  # the lowest index within rtol of the best
        for i in range(k):
            if row[i] >= near:
                return i, margin
        return k, margin
    n_ties = 0
    for i in range(S):
        if row[i] >= near:
            n_ties += 1
    pick = min(np.int64(u * n_ties), n_ties - 1)
    for i in range(S):
        if row[i] >= near:
            if pick <= 0:
                return i, margin
            pick -= 1
    return k, margin


@numba.njit(numba.void(_in(_f8, 2), _in(_i8, 1), _in(_i8, 1), _in(_i8, 1), _in(_f8, 1), _b1, _i8, _i8, _i8,
                       _f8, _f8, _f8, _f8, _out(_f8, 2), _out(_f8, 3), _out(_f8, 1), _out(_f8, 2),
                       _out(_f8, 1)), cache=True, nogil=True)
def score_step(flat, row, col, heading, u, use_u, agents, cols, headings, rtol, dmax, confident, step,
               acc, bins, first, scratch, series):
    """Add one step's metrics of beliefs ``flat`` ``(B, S)``, ``B = R K`` (run-major),
    ``S = H W D`` states in ``(row * W + col) * D + heading`` order, to the running sums.

    ``row``, ``col``, ``heading`` ``(B,)`` int64: the true states; ``u`` ``(B,)``:
    MAP tie uniforms (read only when ``use_u``); ``rtol``: the MAP tie tolerance;
    ``dmax``: the map's largest tile distance; ``confident``: the MAP probability
    called confident; ``step``: the 1-based step number written into ``first``.
    Updated in place: ``acc`` ``(N_SUMS, B)`` (rows CORRECT..CONFIDENT_WRONG but
    LOG_SCORE, left to the caller; HEADING only when ``headings > 1``), ``bins`` ``(R, 3, n_bins)`` per-run count,
    summed MAP probability and summed correctness (agents pooled within a run),
    ``first`` ``(B,)`` (NaN until the first correct step).  Written: ``scratch``
    ``(3, B)`` (distance error, margin, probability of the true state) and
    ``series`` ``(3,)`` (batch means).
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
                est, margin = _map_state(flat[b], u[b] if use_u else 0.0, use_u, rtol)
            est_tile, est_head = divmod(est, headings)
            est_r, est_c = divmod(est_tile, cols)
            tile_ok = est_r == row[b] and est_c == col[b]
            ok = tile_ok and est_head == heading[b]
            dist = np.hypot(np.float64(est_r - row[b]), np.float64(est_c - col[b])) / dmax  # figure 3-4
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
            acc[CONFIDENT_WRONG, b] += 1.0 if p_map * (1.0 + EDGE_RTOL) >= confident and not ok else 0.0
            x = p_map * n_bins * (1.0 + EDGE_RTOL)  # the bin as numpy's calibration_bins finds it, for any p_map
            if not np.isfinite(x):  # no bin; 0 * p_map is NaN in every bin's summed confidence
                for j in range(n_bins):
                    pooled[1, j] += np.nan
            elif -1.0 < x < 9.2e18:  # else int64 conversion gives no bin
                j = min(np.int64(x), n_bins - 1)
                pooled[0, j] += 1.0
                pooled[1, j] += p_map
                pooled[2, j] += 1.0 if ok else 0.0
            if ok:
                n_correct += 1
                if first[b] != first[b]:
                    first[b] = step
            scratch[0, b] = dist
            scratch[1, b] = margin
            scratch[2, b] = p_true
        for i in range(3):
            for j in range(n_bins):
                bins[r, i, j] += pooled[i, j]
    series[FRACTION_CORRECT] = n_correct / B
    series[DISTANCE_ERROR] = pairwise_sum(scratch[0]) / B
    series[MAP_CONFIDENCE] = pairwise_sum(scratch[1]) / B
