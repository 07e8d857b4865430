"""Ring weights of MASSOL (eq. 3.13).

A listener ``k`` measures only the scalar distance ``d_kh`` to a
broadcaster ``h`` (RF ranging) and multiplies its belief at each tile ``i``
by the broadcaster's probability mass on the ring of radius ``d_kh`` around
``i`` (eq. 3.13):

    w(i) = sum_j  K(d_kh - dist(i, j))  q_h(j)

where ``q_h`` is the broadcaster's distribution over tiles implied by its
message (:mod:`massol.cooperation.messages`) and ``K`` is the ranging-noise
kernel (:mod:`massol.cooperation.ranging`).

Ranging noise
    * ``"bounded"``: ``|noise| <= epsilon``, ``K`` the indicator of
      ``|d - dist| <= epsilon`` (the dissertation's hard ring).
    * ``"gaussian"``: unbounded noise of standard deviation ``sigma``, with an
      explicit outlier weight ``outlier``: ``P(d | i) = (1 - outlier) *
      sum_j N(d; dist(i, j), sigma) q(j) + outlier / d_max``.  The outlier
      term is a documented floor that keeps a wrong or wildly noisy range from
      ever collapsing the belief.

Computing the ring never builds an ``N x N`` table on big maps: the ring is a
2-D convolution of ``q`` with a kernel over tile offsets.

* ``method="table"`` (small maps): tile offsets are grouped into classes of
  equal distance; a bounded ring is a contiguous run of classes, so each
  message's ring is the exact 0/1 matrix ``[lo <= class(i, j) < hi]`` applied by
  a matrix product, one product per distinct ring in the batch.  Exact.
* ``method="sparse"`` (default on maps up to ``max_sparse_tiles``) and
  ``method="shift"``: the same exact ring as a sum of copies of ``q``
  shifted by the ring's tile offsets, compiled
  (:func:`massol.cooperation._kernels.ring_sums`, :func:`offset_ring`).  Work
  per message is tiles x ring offsets instead of tiles squared; each tile
  sums its ring partners in ``(d_row, d_col)`` order (the order of a CSR
  row of the 0/1 ring matrix), so a message's ring does not depend on the
  batch it is in.  The two names give the same numbers (session 5 merged
  the sparse product and the per-class slice-adds into the one kernel).
* ``method="fft"``: circular convolution on a ``(2H-1) x (2W-1)`` padded grid
  with ``scipy.fft``; for bounded noise the kernel spectra are prefix sums
  over distance classes, precomputed once when they fit in memory.  Round-off
  below ``fft_tolerance`` (absolute; q sums to one) is set to exactly zero so
  hard constraints stay hard.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import scipy.fft

from massol.cooperation import _kernels
from massol.cooperation._sparse_kernels import ring_sums_at as _ring_sums_at
from massol.core.grid import DIST_TOL, max_tile_distance

NOISE_MODELS = ("bounded", "gaussian")
RING_METHODS = ("auto", "table", "sparse", "shift", "fft")


@dataclass(frozen=True)
class RingGeometry:
    """Distance classes of tile offsets on an ``rows x cols`` grid."""

    rows: int
    cols: int

    @cached_property
    def offset_distance(self) -> np.ndarray:
        """``(2H-1, 2W-1)`` distance of offset ``(dr, dc)`` stored at
        ``[dr % (2H-1), dc % (2W-1)]`` (circular layout for the FFT)."""
        dr = np.fft.ifftshift(np.arange(-(self.rows - 1), self.rows))
        dc = np.fft.ifftshift(np.arange(-(self.cols - 1), self.cols))
        out = np.hypot(dr[:, None], dc[None, :])
        return out

    @cached_property
    def class_distance(self) -> np.ndarray:
        """Sorted distinct tile distances ``(n_classes,)``."""
        sq = np.unique(np.round(self.offset_distance**2).astype(np.int64))
        return np.sqrt(sq.astype(float))

    @cached_property
    def offset_class(self) -> np.ndarray:
        """``(2H-1, 2W-1)`` class index of each offset."""
        sq = np.round(self.offset_distance**2).astype(np.int64)
        return np.searchsorted(np.round(self.class_distance**2).astype(np.int64), sq)

    @cached_property
    def pair_class(self) -> np.ndarray:
        """``(N, N)`` class index of every tile pair (small maps only)."""
        r, c = np.divmod(np.arange(self.rows * self.cols), self.cols)
        sq = (r[:, None] - r[None, :]) ** 2 + (c[:, None] - c[None, :]) ** 2
        return np.searchsorted(np.round(self.class_distance**2).astype(np.int64), sq).astype(np.int32)

    @property
    def n_tiles(self) -> int:
        return self.rows * self.cols

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return (self.rows, self.cols)

    @cached_property
    def class_tile_cumcount(self) -> np.ndarray:
        """``(n_classes + 1, N)`` float: how many tiles lie at a distance class
        below ``c`` from each tile (small maps only; built once from :attr:`pair_class`)."""
        n = len(self.class_distance)
        pc = self.pair_class
        out = np.zeros((n + 1, self.n_tiles))
        for i in range(self.n_tiles):  # once per map, not per step
            out[1:, i] = np.cumsum(np.bincount(pc[i], minlength=n))
        return out

    def ring_counts(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """``(B, H, W)``: how many tiles lie on the class interval ``[lo, hi)`` around each tile.

        Exact integer counts, on a map of any size: from the tabulated
        :attr:`class_tile_cumcount` when it is small (at most
        ``COUNT_TABLE_MAX_ENTRIES`` entries), else
        :func:`massol.cooperation._kernels.interval_ring_counts` per message,
        O((2H - 1) x W) each."""
        lo, hi = np.asarray(lo, dtype=np.int64), np.asarray(hi, dtype=np.int64)
        if self.n_tiles * (len(self.class_distance) + 1) <= COUNT_TABLE_MAX_ENTRIES:
            cum = self.class_tile_cumcount
            # each distinct ring once, then one gather for the batch
            k_lo, k_hi, inverse = ring_groups(lo, hi)
            return (cum[k_hi] - cum[k_lo])[inverse].reshape((len(lo), self.rows, self.cols))
        sq = self.class_squares
        out = np.zeros((len(lo), self.n_tiles))
        on = np.flatnonzero(hi > lo)
        counts = np.empty((len(on), self.n_tiles))
        _kernels.interval_ring_counts(self.rows, self.cols, _kernels.kernel_array(sq[lo[on]], np.int64),
                                      _kernels.kernel_array(sq[hi[on] - 1], np.int64), counts)
        out[on] = counts
        return out.reshape((len(lo), self.rows, self.cols))

    @cached_property
    def class_squares(self) -> np.ndarray:
        """``(n_classes,)`` int64 squared distance of each class."""
        return np.round(self.class_distance**2).astype(np.int64)

    def ring_bounds(self, distance: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
        """Class interval ``[lo, hi)`` of ``|class_distance - distance| <= epsilon``."""
        d = np.asarray(distance, dtype=float)
        lo = self.class_rank(d - epsilon - DIST_TOL, "left")
        hi = self.class_rank(d + epsilon + DIST_TOL, "right")
        return lo, np.maximum(hi, lo)

    def class_rank(self, x: np.ndarray, side: str) -> np.ndarray:
        """``np.searchsorted(class_distance, x, side)``, exactly, in O(1) per value.

        Class distances are square roots of integers, so the rank of ``x`` is
        the number of classes whose squared distance is below ``x**2``,
        tabulated per integer (:attr:`_squares_at_most`); the estimate is off
        by at most one class where ``x**2`` rounds across an integer, and one
        comparison each way against ``class_distance`` makes it exact.  (A
        binary search per value, ``np.searchsorted`` on unsorted values, was
        the larger part of a step's ring bookkeeping.)"""
        x = np.asarray(x, dtype=float)
        cd, table = self.class_distance, self._squares_at_most
        if table is None or not np.isfinite(x).all():
            return np.searchsorted(cd, x, side=side)
        out = np.empty(x.shape, dtype=np.int64)
        _kernels.class_ranks(_kernels.kernel_array(x.reshape(-1)), side == "left", self._class_distance_array, table,
                             out.reshape(-1))
        return out

    @cached_property
    def _class_distance_array(self) -> np.ndarray:
        """:attr:`class_distance` as the kernels' contiguous float64 array."""
        return _kernels.kernel_array(self.class_distance)

    @cached_property
    def _squares_at_most(self) -> np.ndarray | None:
        """``(s_max + 1,)`` int64: how many classes have a squared distance at
        most ``s``, for every integer ``s`` up to the largest; None past
        ``RANK_TABLE_MAX_ENTRIES`` (then :meth:`class_rank` searches)."""
        sq = self.class_squares
        if sq[-1] + 1 > RANK_TABLE_MAX_ENTRIES:
            return None
        return _kernels.kernel_array(np.cumsum(np.bincount(sq, minlength=int(sq[-1]) + 1)), np.int64)

    @cached_property
    def _offsets_by_class(self) -> tuple[np.ndarray, np.ndarray]:
        """All (dr, dc) offsets sorted by class, and each class's start."""
        dr, dc = np.meshgrid(np.arange(-(self.rows - 1), self.rows), np.arange(-(self.cols - 1), self.cols), indexing="ij")
        sq = (dr**2 + dc**2).ravel()
        cls = np.searchsorted(np.round(self.class_distance**2).astype(np.int64), sq)
        order = np.argsort(cls, kind="stable")
        offsets = np.stack([dr.ravel(), dc.ravel()], axis=1)[order]
        starts = np.searchsorted(cls[order], np.arange(len(self.class_distance) + 1))
        return offsets, starts

    def class_offsets(self, c: int) -> np.ndarray:
        """``(n, 2)`` tile offsets at the distance of class ``c``."""
        offsets, starts = self._offsets_by_class
        return offsets[starts[c] : starts[c + 1]]

    @cached_property
    def class_offset_counts_prefix(self) -> np.ndarray:
        """Number of offsets in classes ``< c``, for c in 0..n_classes."""
        return self._offsets_by_class[1]

    @cached_property
    def fft_shape(self) -> tuple[int, int]:
        return (scipy.fft.next_fast_len(2 * self.rows - 1, real=True), scipy.fft.next_fast_len(2 * self.cols - 1, real=True))

    def _embed_kernel(self, kernel: np.ndarray) -> np.ndarray:
        """Place ``(..., 2H-1, 2W-1)`` circular kernels into the FFT grid."""
        L1, L2 = self.fft_shape
        H, W = self.rows, self.cols
        out = np.zeros(kernel.shape[:-2] + (L1, L2))
        # rows: offsets 0..H-1 at the start, negative offsets at the end
        rs = [(slice(0, H), slice(0, H)), (slice(L1 - (H - 1), L1), slice(H, 2 * H - 1))]
        cs = [(slice(0, W), slice(0, W)), (slice(L2 - (W - 1), L2), slice(W, 2 * W - 1))]
        for dst_r, src_r in rs:
            for dst_c, src_c in cs:
                out[..., dst_r, dst_c] = kernel[..., src_r, src_c]
        return out

    @cached_property
    def class_prefix_spectra(self) -> np.ndarray:
        """``(n_classes + 1, L1, L2//2 + 1)`` complex spectra of the kernels
        ``[class(offset) < c]``: a bounded ring's spectrum is a difference of two."""
        n = len(self.class_distance)
        indicator = (self.offset_class[None] < np.arange(n + 1)[:, None, None]).astype(float)
        return scipy.fft.rfft2(self._embed_kernel(indicator), workers=-1)

    def prefix_spectra_bytes(self) -> int:
        L1, L2 = self.fft_shape
        return (len(self.class_distance) + 1) * L1 * (L2 // 2 + 1) * 16


@lru_cache(maxsize=4)
def ring_geometry(rows: int, cols: int) -> RingGeometry:
    """The :class:`RingGeometry` of a map size, shared within a process, so
    its tables (distance classes, ring counts, offsets by class) are built once
    per process rather than once per chunk of runs."""
    return RingGeometry(int(rows), int(cols))


# Largest ``N x (n_classes + 1)`` ring-count table kept (8 bytes each): 40x40 maps and below.
COUNT_TABLE_MAX_ENTRIES = 2**21
# Largest table of class ranks by integer squared distance (8 bytes each): maps up to about 1000 x 1000.
RANK_TABLE_MAX_ENTRIES = 2**21


def ring_groups(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct class intervals among ``[lo, hi)`` ``(B,)``, sorted, and
    which one each message's is: ``(u_lo, u_hi, inverse)`` with
    ``lo == u_lo[inverse]`` and ``hi == u_hi[inverse]`` (``np.unique`` of the
    pairs, by a presence table over the small keys ``(lo, hi - lo)`` instead
    of a sort where the keys are few)."""
    lo, hi = np.asarray(lo, dtype=np.int64).reshape(-1), np.asarray(hi, dtype=np.int64).reshape(-1)
    if len(lo) == 0:
        return lo, hi, np.zeros(0, dtype=np.int64)
    width = hi - lo
    span, base = int(width.max()) + 1, int(lo.min())
    keys = (lo - base) * span + width
    bound = int(keys.max()) + 1
    if bound <= 4 * len(keys) + 4096:
        present = np.zeros(bound, dtype=bool)
        present[keys] = True
        uniq = np.flatnonzero(present)
        inverse = (np.cumsum(present) - 1)[keys]
    else:
        uniq, inverse = np.unique(keys, return_inverse=True)
    u_lo = uniq // span + base
    return u_lo, u_lo + uniq % span, inverse.reshape(-1)


def group_order(inverse: np.ndarray, groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Messages sorted by group, stably, and each group's start ``(groups + 1,)``
    (a radix sort where the group index fits 16 bits)."""
    inverse = np.asarray(inverse).reshape(-1)
    keys = inverse.astype(np.uint16) if groups <= 2**16 else inverse
    order = np.argsort(keys, kind="stable")
    starts = np.zeros(groups + 1, dtype=np.int64)
    np.cumsum(np.bincount(inverse, minlength=groups), out=starts[1:])
    return order, starts


def ring_weights(
    q: np.ndarray,
    distance: np.ndarray,
    geometry: RingGeometry,
    noise: str = "bounded",
    epsilon: float = 0.0,
    sigma: float = 1.0,
    outlier: float = 1e-3,
    method: str = "auto",
    fft_tolerance: float = 1e-12,
    max_table_tiles: int = 256,
    max_spectra_bytes: int = 64 * 2**20,
    source: np.ndarray | None = None,
    max_sparse_tiles: int = 4096,
) -> np.ndarray:
    """Ring weights ``w(i)`` of eq. 3.13 for a batch of messages.

    Parameters
    ----------
    q : (B, H, W) broadcaster tile distributions (each sums to one).
    distance : (B,) measured ranges, tile units.
    geometry : RingGeometry of the map.
    noise : {"bounded", "gaussian"}
    epsilon : ring half-width for bounded noise (tile units, >= 0).
    sigma, outlier : Gaussian noise standard deviation (tile units, > 0) and
        outlier weight in [0, 1).
    method : {"auto", "table", "sparse", "shift", "fft"}; "auto" uses
        "sparse" for bounded noise on maps of at most ``max_sparse_tiles``
        tiles, else, for each message, the cheaper of "shift" and "fft" by an
        operation count (``max_table_tiles`` is no longer used by "auto").
    source : (B,) int or None
        Row of ``q`` each message uses (messages that share a broadcaster
        share its FFT); None means ``q`` has one row per message.

    Returns
    -------
    (B, H, W) non-negative weights (unnormalised likelihood of the range).
    """
    q = np.asarray(q, dtype=float)
    distance = np.asarray(distance, dtype=float)
    Bq, H, W = q.shape
    if source is None:
        source = np.arange(Bq)
    source = np.asarray(source)
    B = len(source)
    if (H, W) != (geometry.rows, geometry.cols):
        raise ValueError(f"messages are {H}x{W}, the ring geometry is {geometry.rows}x{geometry.cols}")
    if distance.shape != (B,):
        raise ValueError(f"need one range per message: {B} messages, distances of shape {distance.shape}")
    if noise not in NOISE_MODELS:
        raise ValueError(f"ranging noise must be one of {NOISE_MODELS}, got {noise!r}")
    if method not in RING_METHODS:
        raise ValueError(f"ring method must be one of {RING_METHODS}, got {method!r}")
    if epsilon < 0:
        raise ValueError(f"epsilon must be >= 0, got {epsilon}")
    if B == 0:
        return np.zeros((0, H, W))
    if noise == "gaussian":
        if not sigma > 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        if not 0 <= outlier < 1:
            raise ValueError(f"outlier weight must lie in [0, 1), got {outlier}")
        d = geometry.offset_distance
        kernel = np.exp(-0.5 * ((distance[:, None, None] - d[None]) / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi))
        w = _fft_ring(q, source, geometry, geometry_kernel_spectra(geometry, kernel))
        w = np.maximum(w, 0.0)
        return (1.0 - outlier) * w + outlier / max_tile_distance(H, W)
    lo, hi = geometry.ring_bounds(distance, epsilon)
    if method == "auto":
        if H * W <= max_sparse_tiles:
            method = "sparse"
        else:
            by_shift = shift_is_cheaper(geometry, lo, hi)
            if by_shift.all() or not by_shift.any():
                method = "shift" if by_shift.all() else "fft"
            else:
                out = np.empty((B, H, W))
                kw = dict(noise=noise, epsilon=epsilon, fft_tolerance=fft_tolerance, max_spectra_bytes=max_spectra_bytes)
                out[by_shift] = ring_weights(q, distance[by_shift], geometry, method="shift", source=source[by_shift], **kw)
                out[~by_shift] = ring_weights(q, distance[~by_shift], geometry, method="fft", source=source[~by_shift], **kw)
                return out
    if method == "table":
        return _table_ring(q[source], geometry, lo, hi)
    if method in ("sparse", "shift"):
        return offset_ring(q, source, geometry, lo, hi)
    if geometry.prefix_spectra_bytes() <= max_spectra_bytes:
        spectra = geometry.class_prefix_spectra
        ks = spectra[hi] - spectra[lo]
    else:
        d = geometry.offset_distance
        kernel = (np.abs(d[None] - distance[:, None, None]) <= epsilon + DIST_TOL).astype(float)
        ks = geometry_kernel_spectra(geometry, kernel)
    w = _fft_ring(q, source, geometry, ks)
    return np.where(w > fft_tolerance, w, 0.0)


def shift_is_cheaper(geometry: RingGeometry, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(B,)`` bool: where a ring's shifted sums (tiles x ring offsets) cost
    less than its FFT, by an operation count; per message, so a message's
    ring never depends on what else is in the batch."""
    H, W = geometry.rows, geometry.cols
    L1, L2 = geometry.fft_shape
    prefix = geometry.class_offset_counts_prefix
    shift_ops = (prefix[hi] - prefix[lo]).astype(float) * H * W
    return shift_ops < 8.0 * L1 * L2 * np.log2(L1 * L2)


def by_offsets(geometry: RingGeometry, lo: np.ndarray, hi: np.ndarray, method: str = "auto",
               max_sparse_tiles: int = 4096) -> np.ndarray:
    """``(B,)`` bool: the bounded rings ``[lo, hi)`` computed as sums over
    their tile offsets (the exact ring of ``"sparse"`` and ``"shift"``, and of
    ``"auto"`` where :func:`ring_weights` would pick one of them); the others
    (``"table"``, ``"fft"``) go through :func:`ring_weights`."""
    if method not in RING_METHODS:
        raise ValueError(f"ring method must be one of {RING_METHODS}, got {method!r}")
    lo = np.asarray(lo)
    if method in ("sparse", "shift") or (method == "auto" and geometry.n_tiles <= max_sparse_tiles):
        return np.ones(lo.shape, dtype=bool)
    if method == "auto":
        return shift_is_cheaper(geometry, lo, np.asarray(hi))
    return np.zeros(lo.shape, dtype=bool)


def ring_offset_table(geometry: RingGeometry, lo: np.ndarray,
                      hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tile offsets of the class intervals ``[lo, hi)`` ``(U,)``, laid end to end.

    Returns ``start`` ``(U + 1,)`` int64 and ``d_row``, ``d_col`` ``(n,)``
    int64: ring ``u``'s offsets are ``[start[u], start[u + 1])``, sorted by
    ``(d_row, d_col)``, the order in which a sorted CSR row of the 0/1 ring
    matrix holds a tile's ring partners (so a sum over them in this order is
    that sparse product's, bitwise; tests/test_ring_kernels.py).  No Python loop over rings."""
    lo, hi = np.asarray(lo, dtype=np.int64), np.asarray(hi, dtype=np.int64)
    offsets, starts = geometry._offsets_by_class
    a, b = starts[lo], starts[np.maximum(hi, lo)]
    counts = (b - a).astype(np.int64)
    start = np.zeros(len(lo) + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    index = np.repeat(a - start[:-1], counts) + np.arange(start[-1])
    dr, dc = offsets[index, 0].astype(np.int64), offsets[index, 1].astype(np.int64)
    # within one class the offsets are already in (d_row, d_col) order; a ring of several classes is sorted
    if ((hi - lo) > 1).any():
        ring = np.repeat(np.arange(len(lo)), counts)
        order = np.lexsort((dc, dr, ring))
        dr, dc = dr[order], dc[order]
    return start, _kernels.kernel_array(dr, np.int64), _kernels.kernel_array(dc, np.int64)


def geometry_kernel_spectra(geometry: RingGeometry, kernel: np.ndarray) -> np.ndarray:
    """rfft2 of ``(B, 2H-1, 2W-1)`` circular offset kernels on the FFT grid."""
    return scipy.fft.rfft2(geometry._embed_kernel(kernel), workers=-1)


def _fft_ring(q: np.ndarray, source: np.ndarray, geometry: RingGeometry, kernel_spectra: np.ndarray) -> np.ndarray:
    H, W = geometry.rows, geometry.cols
    used, inverse = np.unique(source, return_inverse=True)
    qs = scipy.fft.rfft2(q[used], s=geometry.fft_shape, workers=-1)
    return scipy.fft.irfft2(qs[inverse] * kernel_spectra, s=geometry.fft_shape, workers=-1)[..., :H, :W]


def offset_ring(q: np.ndarray, source: np.ndarray, geometry: RingGeometry, lo: np.ndarray,
                hi: np.ndarray) -> np.ndarray:
    """The exact bounded ring of the class intervals ``[lo, hi)`` ``(B,)`` as
    sums of ``q`` ``(Bq, H, W)`` shifted by the ring's tile offsets
    (:func:`massol.cooperation._kernels.ring_sums`; eq. 3.13), ``(B, H, W)``.

    Each tile sums its ring partners in ``(d_row, d_col)`` order, so a
    message's ring does not depend on the batch it is in; work per message
    is tiles x ring offsets."""
    H, W = geometry.rows, geometry.cols
    u_lo, u_hi, ring = ring_groups(lo, hi)
    start, dr, dc = ring_offset_table(geometry, u_lo, u_hi)
    out = np.empty((len(source), H * W))
    _kernels.ring_sums(_kernels.kernel_array(q.reshape(len(q), H * W)), _kernels.kernel_array(source, np.int64), ring,
                       H, W, start, dr, dc, out)
    return out.reshape(len(source), H, W)


def _table_ring(q: np.ndarray, geometry: RingGeometry, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    B, H, W = q.shape
    flat = q.reshape(B, H * W)
    out = np.zeros((B, H * W))
    pair_class = geometry.pair_class
    keys = lo.astype(np.int64) * (len(geometry.class_distance) + 1) + hi
    uniq, inverse = np.unique(keys, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(uniq) + 1))
    # One exact 0/1 ring matrix per distinct ring in the batch (a handful of
    # distance classes), applied to every message that shares it.
    for u, key in enumerate(uniq):
        a, b = divmod(int(key), len(geometry.class_distance) + 1)
        if b <= a:
            continue
        idx = order[bounds[u] : bounds[u + 1]]
        ring = ((pair_class >= a) & (pair_class < b)).astype(float)
        out[idx] = flat[idx] @ ring  # ring is symmetric
    return out.reshape(B, H, W)


def dense_ring_weights(q: np.ndarray, distance: float, epsilon: float) -> np.ndarray:
    """Brute-force eq. 3.13 for one message on a small grid: loop over tile
    pairs with an explicit distance table (a reference for the tests)."""
    H, W = q.shape
    w = np.zeros((H, W))
    for r in range(H):
        for c in range(W):
            for r2 in range(H):
                for c2 in range(W):
                    if abs(np.hypot(r - r2, c - c2) - distance) <= epsilon + DIST_TOL:
                        w[r, c] += q[r2, c2]
    return w


def ring_offsets(distance: float, epsilon: float, rows: int, cols: int) -> np.ndarray:
    """``(n, 2)`` tile offsets ``(d_row, d_col)`` on the bounded ring of eq. 3.13.

    The offsets with ``|dist(offset) - distance| <= epsilon`` (plus
    ``DIST_TOL``) and ``|d_row| < rows``, ``|d_col| < cols``: exactly the
    offsets of the distance classes ``RingGeometry.ring_bounds(distance,
    epsilon)``, found row by row in O(ring) without the geometry's
    ``(2H-1) x (2W-1)`` tables, for maps of any size.
    """
    hi = float(distance) + epsilon + DIST_TOL
    lo = float(distance) - epsilon - DIST_TOL
    if hi < 0:
        return np.zeros((0, 2), dtype=np.int64)
    R = int(min(np.floor(hi), rows - 1))
    dr = np.arange(-R, R + 1)
    # candidate |d_col| per row, a little wider than the ring; the exact test below decides
    cmax = np.minimum(np.floor(np.sqrt(np.maximum(hi * hi - dr * dr, 0.0))).astype(np.int64) + 1, cols - 1)
    cmin = np.maximum(np.ceil(np.sqrt(np.maximum(lo * lo - dr * dr, 0.0))).astype(np.int64) - 1, 0) if lo > 0 \
        else np.zeros_like(dr)
    cmin = np.minimum(cmin, cmax + 1)
    counts = cmax - cmin + 1
    rows_rep = np.repeat(dr, counts)
    dc = np.repeat(cmin, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    rows_rep = np.concatenate([rows_rep, rows_rep[dc > 0]])
    dc = np.concatenate([dc, -dc[dc > 0]])
    # the same float test as the class table: class_distance = sqrt(integer squared distance)
    s = np.sqrt((rows_rep * rows_rep + dc * dc).astype(float))
    keep = (s >= lo) & (s <= hi)
    return np.stack([rows_rep[keep], dc[keep]], axis=1).astype(np.int64)


def ring_weights_at(q: np.ndarray, tile_rows: np.ndarray, tile_cols: np.ndarray, distance: float,
                    epsilon: float) -> np.ndarray:
    """Eq. 3.13 with bounded noise at some listener tiles only: ``w(i) = sum_{j on the ring around i} q(j)``.

    ``q`` ``(H, W)`` the broadcaster's tile distribution; ``tile_rows``,
    ``tile_cols`` ``(n,)`` the listener tiles wanted.  Returns ``(n,)``, the
    values :func:`ring_weights` gives at those tiles (up to the order of
    summation), in O(n x ring) work: no map-sized kernel, no FFT.
    """
    return ring_sums_at(q, tile_rows, tile_cols, distance, epsilon)[0]


def ring_sums_at(q: np.ndarray, tile_rows: np.ndarray, tile_cols: np.ndarray, distance: float,
                 epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ring_weights_at` and, from the same pass, how many tiles of the map lie on each tile's ring.

    Returns ``(weights, counts)``, both ``(n,)`` float: ``counts`` are the
    exact integers :meth:`RingGeometry.ring_counts` gives at those tiles (the
    empty message's ring is ``counts / (H W)``).  Work: the tiles are cut into
    chunks of 8 columns of one row (sorted flat tiles make full chunks), the
    chunks into blocks of rows, and each chunk keeps its 8 sums in registers
    while it adds ``q`` at 64 ring offsets at a time, each tile in offset order
    (:func:`massol.cooperation._sparse_kernels.ring_sums_at`, a deterministic
    ``prange`` over the blocks).
    """
    q = np.ascontiguousarray(q, dtype=float)
    H, W = q.shape
    off = ring_offsets(distance, epsilon, H, W)
    off = np.ascontiguousarray(off[np.lexsort((off[:, 1], off[:, 0]))], dtype=np.int64)  # by row offset: q is reused
    rows = np.ascontiguousarray(tile_rows, dtype=np.int64)
    cols = np.ascontiguousarray(tile_cols, dtype=np.int64)
    weights, counts = np.zeros(len(rows)), np.zeros(len(rows))
    if len(rows) and len(off):
        _ring_sums_at(q, rows, cols, off, weights, counts)
    return weights, counts
