"""A sparse belief for big maps: only the states that hold non-negligible mass (eqs. 3.6, 3.7).

On a 1000 x 1000 x 8 map a belief has 8 million states, but after one
sensing step almost all of its mass sits on a few thousand of them.  A
:class:`SparseBelief` keeps those states as sorted flat indices
``(row * W + col) * D + heading`` with their masses, and the filter runs on
them: prediction is a scatter of each state's mass along its legal moves
(the transition of :func:`massol.core.motion.predict`, O(kept states x
moves)), an update multiplies by the likelihood at the kept states only
(through :func:`massol.core.filter.update`, the one Bayes step), and
:func:`truncate` drops the smallest states.  Nothing here is ``N x N``;
only :func:`to_dense` and the prediction's running total are map-sized
(linear in the map).

What truncation drops, and the bound (``SparseBelief.bound``)
    :func:`truncate` drops the smallest states whose total mass is at most
    ``delta``: the renormalised belief is then within total variation
    ``m <= delta`` of the belief before the cut (``m`` the mass dropped:
    ``||b - b~||_1 = 2 m``).  Over many steps the cuts add up through the
    filter, and the bound carried is the a-posteriori one below.

    Claim.  Run the exact filter and the truncated one on the same inputs,
    with every likelihood ``L`` scaled into ``[0, 1]`` on *all* states (the
    set sensor's likelihood divided by its map-wide maximum; ring weights,
    which are sums of a distribution's probabilities, unscaled).  Let
    ``u_t`` and ``v_t`` be their unnormalised beliefs (``u_0 = v_0``),
    ``e_s >= 0`` the part cut at step ``s`` and ``Z_t = |v_t|``.  Then the
    normalised beliefs satisfy ``TV(u_t/|u_t|, v_t/|v_t|) <= sum_s |e_s| /
    Z_t``.

    Proof.  Prediction ``T`` (left-stochastic, every state's legal moves
    carry its whole mass) and the update ``x -> L * x`` are linear and
    non-negative, and ``|L T x| <= |x|`` for ``x >= 0``.  So ``u_t - v_t =
    sum_s Phi_ts e_s >= 0`` with ``Phi_ts`` a product of such maps, hence
    ``0 <= |u_t| - Z_t <= sum_s |e_s|``.  For ``0 <= v <= u``,
    ``TV(u/|u|, v/|v|) <= 1 - |v|/|u| = (|u| - |v|)/|u| <= sum_s |e_s| / Z_t``.

    ``bound`` is that ratio, kept in normalised form: after an update with
    evidence ``E = sum v L`` (of the normalised belief) it is divided by
    ``E``, and a cut of mass ``m`` (of the normalised belief) turns it into
    ``(bound + m) / (1 - m)``.  It stays small while the evidence is not surprising; it is
    what the tests check the truncated filter against (``tests/test_sparse.py``).
    A conflict (evidence exactly zero on every kept state) is handled by the
    filter's policy on the kept states only (``"reset"`` restarts on them),
    and the bound is then infinite: the exact filter may have done otherwise.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np

from massol.core.filter import update, update_linear
from massol.core.grid import FREE_STEPS, HEADING_STEPS, N_HEADINGS
from massol.core._sparse_kernels import TOUCHED_BLOCK, reached_states, scatter_predict, sorted_groups, truncation
from massol.core.motion import MotionModel


class SparseBelief(NamedTuple):
    """``index`` ``(n,)`` int64 sorted flat state indices ``(row * W + col) * D
    + heading`` of the kept states, ``mass`` ``(n,)`` their probabilities
    (summing to one), ``shape`` ``(H, W, D)``, and ``bound``, the total
    variation bound against the untruncated filter (module docstring)."""

    index: np.ndarray
    mass: np.ndarray
    shape: tuple[int, int, int]
    bound: float = 0.0

    @property
    def tiles(self) -> tuple[np.ndarray, np.ndarray]:
        """``(row, col)`` ``(n,)`` of every kept state."""
        H, W, D = self.shape
        return np.divmod(self.index // D, W)

    @property
    def headings(self) -> np.ndarray:
        return self.index % self.shape[2]


class _LastTileMarginal(threading.local):
    """The last :func:`tile_marginal` of this thread: the belief's arrays it was computed from
    (held, so they stay the same objects) and the result, read-only.  A sparse step reads the tile
    marginal of one belief once per message received."""

    index = mass = None
    shape: tuple = ()
    result: tuple = ()


_LAST_TILE_MARGINAL = _LastTileMarginal()


def tile_marginal(sb: "SparseBelief") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The kept tiles ``(n_tiles,)`` (flat ``row * W + col``, ascending), the
    tile of each kept state ``(n,)`` and the belief's tile marginal
    ``(n_tiles,)``, in one pass; read-only arrays.

    A belief's arrays are never modified after it is made (every function
    here returns new ones), so the result for the same ``index`` and
    ``mass`` objects as the last call of this thread is that call's.
    """
    last = _LAST_TILE_MARGINAL
    if last.index is sb.index and last.mass is sb.mass and last.shape == tuple(sb.shape):
        return last.result
    result = sorted_groups(np.ascontiguousarray(sb.index, dtype=np.int64), np.ascontiguousarray(sb.mass, dtype=float),
                           int(sb.shape[2]))
    for a in result:
        a.flags.writeable = False
    last.index, last.mass, last.shape, last.result = sb.index, sb.mass, tuple(sb.shape), result
    return result


def from_dense(belief: np.ndarray, delta: float = 0.0) -> SparseBelief:
    """The states of an ``(H, W, D)`` belief with mass > 0, truncated by ``delta``."""
    belief = np.asarray(belief, dtype=float)
    if belief.ndim != 3:
        raise ValueError(f"a sparse belief starts from one (H, W, D) belief, got shape {belief.shape}")
    flat = belief.ravel()
    index = np.flatnonzero(flat > 0)
    return truncate(SparseBelief(index, flat[index] / flat[index].sum(), belief.shape), delta)


def to_dense(sb: SparseBelief) -> np.ndarray:
    """The ``(H, W, D)`` belief (zero off the kept states)."""
    out = np.zeros(int(np.prod(sb.shape)))
    out[sb.index] = sb.mass
    return out.reshape(sb.shape)


def truncate(sb: SparseBelief, delta: float) -> SparseBelief:
    """Drop the smallest states whose total mass is at most ``delta`` (in [0, 1)), renormalise.

    The result is within total variation ``delta`` of ``sb``; ``bound``
    grows as the module docstring says.
    """
    if not 0 <= delta < 1:
        raise ValueError(f"truncation delta must lie in [0, 1), got {delta}")
    index, kept, dropped = truncation(np.ascontiguousarray(sb.index, dtype=np.int64),
                                      np.ascontiguousarray(sb.mass, dtype=float), float(delta))
    if dropped >= 1.0 or len(index) == 0:
        raise ValueError("truncation would drop every state")
    kept /= kept.sum()  # truncation's own copy
    return SparseBelief(index, kept, sb.shape, (sb.bound + dropped) / (1.0 - dropped) if dropped else sb.bound)


def _smallest_within(mass: np.ndarray, delta: float) -> np.ndarray:
    """Positions of the smallest states whose total mass is at most ``delta``
    (those :func:`truncate` drops besides the states of mass zero, by
    :func:`massol.core._sparse_kernels.truncation`: the states a stable sort
    by mass would drop while the running total stays within ``delta``, in
    O(n): bins of 16 per octave, only the bin where the budget runs out is
    sorted; equal to the global sort up to round-off in the running total,
    and the total dropped never exceeds ``delta``)."""
    mass = np.ascontiguousarray(mass, dtype=float)
    positions = np.arange(len(mass), dtype=np.int64)
    kept = truncation(positions, mass, float(delta))[0]
    return np.setdiff1d(positions[mass > 0], kept, assume_unique=True)


def _move_tables(model: MotionModel) -> tuple[np.ndarray, np.ndarray]:
    """``(M, D, 2)`` tile offset and ``(M, D)`` new heading of move ``m`` from heading ``h``."""
    D = model.headings
    if model.kind == "free":
        off = np.broadcast_to(FREE_STEPS[:, None, :], (len(FREE_STEPS), D, 2))
        return np.ascontiguousarray(off, dtype=np.int64), np.zeros((len(FREE_STEPS), D), dtype=np.int64)
    mv = np.asarray(model.moves)
    new_h = (np.arange(D)[None, :] + mv[:, 0, None]) % N_HEADINGS
    off = mv[:, 1, None, None] * HEADING_STEPS[new_h]
    return off.astype(np.int64), new_h.astype(np.int64)


class _Workspace(threading.local):
    """The prediction's map-sized running total and reached flags, and the flags of the blocks of
    states it reached, kept between calls (per thread): allocating and zeroing 72 MB per step on a
    1000 x 1000 x 8 map cost more than the scatter.  ``clean``: all zeros (:func:`reached_states`
    zeros what it reads)."""

    size = -1
    total: np.ndarray
    reached: np.ndarray
    touched: np.ndarray
    clean = False


_WORKSPACE = _Workspace()


def _workspace(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A zeroed ``(size,)`` float64 total, uint8 reached flags and ``(ceil(size / TOUCHED_BLOCK),)``
    uint8 block flags (the one workspace of this thread)."""
    ws = _WORKSPACE
    if ws.size != size:
        ws.total, ws.reached, ws.size = np.zeros(size), np.zeros(size, dtype=np.uint8), size
        ws.touched = np.zeros(-(-size // TOUCHED_BLOCK), dtype=np.uint8)
    elif not ws.clean:  # a call that stopped half-way left it dirty
        ws.total[:] = 0.0
        ws.reached[:] = 0
        ws.touched[:] = 0
    ws.clean = False
    return ws.total, ws.reached, ws.touched


def predict(sb: SparseBelief, model: MotionModel, odometry: np.ndarray | None = None) -> SparseBelief:
    """Prediction (eq. 3.7, with odometry as in section 5.6) of a sparse belief.

    ``odometry`` ``(n_moves,)`` is ``P(m_obs | m)`` or None.  The transition
    is :func:`massol.core.motion.predict`'s: ``T(x + m | x) = P(m_obs | m)
    [m legal at x] / s(x)``, falling back to uniform legal moves where
    ``s(x) = 0``.  O(n x moves) for ``n`` kept states
    (:func:`massol.core._sparse_kernels.scatter_predict`) plus one pass over a
    map-sized total (linear in the map, never ``N x N``).  Mass is conserved;
    ``bound`` is unchanged.
    """
    H, W, D = model.shape
    if tuple(sb.shape) != (H, W, D):
        raise ValueError(f"belief has state shape {tuple(sb.shape)}, the motion model needs {(H, W, D)}")
    off, new_h = _move_tables(model)  # (M, D, 2), (M, D)
    if odometry is not None:
        odometry = np.asarray(odometry, dtype=float)
        if odometry.shape != (model.n_moves,):
            raise ValueError(f"odometry must be ({model.n_moves},), got {odometry.shape}")
    # one scatter into a map-sized total (linear in the map; the same sums, in the order states then moves)
    total, reached, touched = _workspace(H * W * D)
    scatter_predict(np.ascontiguousarray(sb.index, dtype=np.int64), np.ascontiguousarray(sb.mass, dtype=float),
                    H, W, D, off, new_h, np.ones(model.n_moves) if odometry is None else odometry,
                    odometry is not None, total, reached, touched)
    index, mass, mass_sum = reached_states(total, reached, touched)  # and zeros the workspace again
    _WORKSPACE.clean = True
    mass /= mass_sum
    return SparseBelief(index, mass, sb.shape, sb.bound)


class SparseUpdate(NamedTuple):
    """The posterior, ``log`` of the evidence ``sum b L`` (with ``L`` as scaled
    for the bound), and whether the update hit the conflict policy."""

    belief: SparseBelief
    log_evidence: float
    conflict: bool


def update_log(sb: SparseBelief, log_likelihood: np.ndarray, log_scale: float = 0.0,
               on_conflict: str = "reset", delta: float | None = None) -> SparseUpdate:
    """Measurement update (eq. 3.6) at the kept states.

    ``log_likelihood`` ``(n,)`` at ``sb.index``; ``log_scale`` its maximum
    over *all* states (so ``exp(log_likelihood - log_scale) <= 1``, as the
    bound needs; 0 when the likelihood is already at most one).  With
    ``delta``, the posterior is then truncated by it: the belief
    ``truncate(update_log(...).belief, delta)``, without the copy of the
    states of posterior mass above zero in between.
    """
    res = update(sb.mass[None, None, :], np.asarray(log_likelihood, dtype=float)[None, None, :], on_conflict)
    return _finish(sb, res, float(res.log_evidence) - log_scale, delta)


def update_weights(sb: SparseBelief, likelihood: np.ndarray, on_conflict: str = "reset",
                   delta: float | None = None) -> SparseUpdate:
    """:func:`update_log` for a linear-scale likelihood ``(n,)`` at most one on
    every state (ring weights, eq. 3.14)."""
    likelihood = np.asarray(likelihood, dtype=float)
    res = update_linear(sb.mass[None, None, :], likelihood[None, None, :], on_conflict)
    return _finish(sb, res, float(res.log_evidence), delta)


def _finish(sb: SparseBelief, res, log_evidence: float, delta: float | None) -> SparseUpdate:
    conflict = bool(res.conflict)
    posterior = res.posterior[0, 0]
    bound = np.inf if conflict else sb.bound * float(np.exp(-log_evidence))
    if delta is not None:  # truncate skips and removes the states of mass zero as the copy below does
        return SparseUpdate(truncate(SparseBelief(sb.index, posterior, sb.shape, bound), delta), log_evidence, conflict)
    keep = posterior > 0
    return SparseUpdate(SparseBelief(sb.index[keep], posterior[keep], sb.shape, bound), log_evidence, conflict)
