"""Compiled kernels of the message pipeline (eqs. 3.13, 3.14), one pass per message.

:func:`message_rings` takes every message of a step from the broadcaster's
tile distribution to the listener's fused factors in one go: the bounded
ring as shifted sums over the ring's tile offsets (eq. 3.13), the ratio to
the empty message's ring with the outlier floor, the range-alone factor,
the sender-trust mixture scaled by its peak and the product over the
senders of each listener (eq. 3.14's product).  The numpy path it replaces
made some ten passes over every message's map; here each message's map is
read once into a scratch row of ``N`` values and finished there.

Imports only numpy and numba (the cooperation layer wraps it:
:func:`massol.agent.steps.received_rings`).  float64, no fastmath: every
value is the same sequence of IEEE operations as the numpy code it
replaces, except the trust agreement's sum (a plain running sum instead of
numpy's blocked one: round-off, about 1e-16 relative).
"""

from __future__ import annotations

import numba
import numpy as np

# how the kernel finishes each message
FACTORS = 0  # write the message and range factors per message (ring_factors)
TRUSTED = 1  # the trust mixtures, their products per listener and the posterior trust (received_rings)


@numba.njit(cache=True, nogil=True)
def message_rings(q, source, ring, rows, cols, off_start, off_dr, off_dc, w_given, given_row,
                  w_empty, empty_mean, outlier, tile_belief, listener, trust, mode,
                  ring_product, range_product, message_out, range_out, posterior):
    """Eq. 3.13's ring, its evidence and (``mode == TRUSTED``) eq. 3.14's product, per message.

    Shapes (``B`` messages, ``U`` distinct rings, ``N = rows * cols`` tiles,
    ``L`` listeners; all float64 or int64, C-contiguous):

    * ``q`` ``(Bq, N)`` broadcaster tile distributions; ``source`` ``(B,)``
      the row of ``q`` each message reads.
    * ``ring`` ``(B,)`` the distinct ring (0..U-1) of each message's range.
    * ``off_start`` ``(U + 1,)``, ``off_dr``, ``off_dc`` ``(n,)``: ring
      ``u``'s tile offsets are ``off_*[off_start[u]:off_start[u + 1]]``, in
      ``(d_row, d_col)`` order (the order a CSR ring matrix sums a tile's
      partners in, so the sums are the same bitwise).
    * ``given_row`` ``(B,)``: where not negative, the message's ring
      weights are ``w_given[given_row]`` ``(G, N)`` (computed elsewhere:
      Gaussian kernels, FFT) and the offsets are not used.
    * ``w_empty`` ``(U, N)`` the empty message's ring ``w_u`` of each
      distinct ring, ``empty_mean`` ``(U,)`` its mean over the map;
      ``outlier`` the floor ``o``.
    * ``tile_belief`` ``(L, N)`` each listener's tile belief, ``listener``
      ``(B,)`` whose message it is, ``trust`` ``(B,)`` the listener's trust
      in its sender.

    Per message ``b`` (ring ``u``), with ``w`` the ring weights:

    * message factor ``l = w * ((1 - o) / w_u) + o`` (one where ``w_u <= 1e-300``),
    * range factor ``g = (1 - o) * w_u / mean(w_u) + o`` (mean one where it is zero).

    ``mode == FACTORS``: ``message_out[b] = l``, ``range_out[b] = g``.
    ``mode == TRUSTED``: the agreement ``e = sum_i b(i) l(i) g(i)``, the
    posterior trust ``t e / (t e + 1 - t)`` into ``posterior[b]``; the
    mixtures divided by their peaks, ``(t x + 1 - t) / (t max(x) + 1 - t)``
    (as ``x * (t / peak) + (1 - t) / peak``), multiplied into
    ``ring_product[listener[b]]`` and ``range_product[listener[b]]``
    (``(L, N)``, which the caller fills with ones), in message order; the
    range mixture also into ``range_out[b]`` when ``range_out`` has ``B``
    rows.  Nothing is returned.
    """
    B = source.shape[0]
    N = rows * cols
    acc = np.empty(N)
    msg = np.empty(N)
    rng = np.empty(N)
    keep_range = range_out.shape[0] == B
    for b in range(B):
        u = ring[b]
        g_row = given_row[b]
        if g_row >= 0:
            for i in range(N):
                acc[i] = w_given[g_row, i]
        else:
            s = source[b]
            for i in range(N):
                acc[i] = 0.0
            for o in range(off_start[u], off_start[u + 1]):
                dr = off_dr[o]
                dc = off_dc[o]
                r_a = max(0, -dr)
                r_b = min(rows, rows - dr)
                c_a = max(0, -dc)
                c_b = min(cols, cols - dc)
                for r in range(r_a, r_b):
                    base = r * cols
                    shifted = (r + dr) * cols + dc
                    for c in range(c_a, c_b):
                        acc[base + c] += q[s, shifted + c]
        mean = empty_mean[u]
        if not mean > 1e-300:
            mean = 1.0
        peak_l = -np.inf
        peak_g = -np.inf
        agreement = 0.0
        k = listener[b]
        for i in range(N):
            wu = w_empty[u, i]
            if wu > 1e-300:
                lv = acc[i] * ((1.0 - outlier) / wu) + outlier
            else:
                lv = acc[i] * 0.0 + 1.0
            gv = (1.0 - outlier) * wu / mean + outlier
            msg[i] = lv
            rng[i] = gv
            if lv > peak_l or lv != lv:
                if peak_l == peak_l:
                    peak_l = lv
            if gv > peak_g or gv != gv:
                if peak_g == peak_g:
                    peak_g = gv
            if mode == TRUSTED:
                agreement += tile_belief[k, i] * lv * gv
        if mode == FACTORS:
            for i in range(N):
                message_out[b, i] = msg[i]
                range_out[b, i] = rng[i]
            continue
        t = trust[b]
        rest = 1.0 - t
        posterior[b] = t * agreement / (t * agreement + rest)
        p_l = t * peak_l + rest
        if not p_l > 0:
            p_l = 1.0
        p_g = t * peak_g + rest
        if not p_g > 0:
            p_g = 1.0
        w_l, r_l = t / p_l, rest / p_l
        w_g, r_g = t / p_g, rest / p_g
        for i in range(N):
            m = msg[i] * w_l + r_l
            gm = rng[i] * w_g + r_g
            ring_product[k, i] *= m
            range_product[k, i] *= gm
            if keep_range:
                range_out[b, i] = gm
