"""Motion models: the Markov transition ``x(t+1) = T x(t)`` (eqs. 3.11, 5.3).

Two models, both left-stochastic and applied in O(states x moves) by a
compiled gather (each state reads the states its moves come from,
:mod:`massol.core._kernels`), never as a dense ``states x states`` matrix:

* **free** (section 3.6.1): stay, or move to one of the 8 neighbouring tiles,
  uniformly over the legal moves (moves that stay on the map).  ``D = 1``.
* **nonholonomic** (section 5.5, figure 5-5): the state is (tile, heading);
  a move is a rotation by ``turn`` heading steps (|turn| <= 1 in the default
  move set) followed by an optional advance of one tile along the *new*
  heading.  A move that would leave the map is illegal.  ``D = 8``.

The move set is data.  ``"unicycle6"`` (default) is {-1, 0, +1} turns x
{stay, advance}.  ``"dissertation8"`` is the "at most 8 legal moves" reading
of figure 5-5: the three advancing moves, the three in-place turns, and two
sharp in-place turns of +-2 steps.  Any list of ``(turn, advance)`` pairs is
accepted.

Odometry (section 5.6): the agent reports which body-frame move it made,
correct with probability ``accuracy`` and otherwise uniformly one of the other
moves.  The transition becomes ``T(x' | x, m_obs) = sum_m P(m | x, m_obs)
[x' = x + m]`` with ``P(m | x, m_obs) ∝ P(m_obs | m) P(m | x)``: the weights of
T move toward the reported motion while every column still sums to one (the
agent knows what it did, not what it could have done, so odometry alone never
says "I am at an edge").  When ``accuracy = 1`` and the reported move is
illegal at ``x`` the weights are all zero; that state then falls back to the
uniform legal-move prior, an explicit policy tested in ``tests/test_motion.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from massol.core import _kernels, confusion
from massol.core.grid import FREE_STEPS, HEADING_STEPS, N_HEADINGS

MOVE_SETS: dict[str, tuple[tuple[int, int], ...]] = {
    "unicycle6": ((0, 0), (-1, 0), (1, 0), (0, 1), (-1, 1), (1, 1)),
    "dissertation8": ((0, 0), (-1, 0), (1, 0), (-2, 0), (2, 0), (0, 1), (-1, 1), (1, 1)),
}
MOTION_KINDS = ("free", "nonholonomic")


@dataclass(frozen=True)
class MotionModel:
    """A motion model on an ``rows x cols`` grid.

    Parameters
    ----------
    rows, cols : int
        Grid size in tiles.
    kind : {"free", "nonholonomic"}
    moves : tuple of (turn, advance)
        Nonholonomic move set (ignored by the free model, whose moves are the
        9 offsets stay/N/NE/.../NW).
    """

    rows: int
    cols: int
    kind: str = "free"
    moves: tuple[tuple[int, int], ...] = MOVE_SETS["unicycle6"]

    def __post_init__(self):
        if self.kind not in MOTION_KINDS:
            raise ValueError(f"motion model must be one of {MOTION_KINDS}, got {self.kind!r}")
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"grid must be at least 1x1, got {self.rows}x{self.cols}")
        if self.kind == "nonholonomic":
            if len(self.moves) == 0:
                raise ValueError("the nonholonomic move set is empty")
            for m in self.moves:
                if len(m) != 2 or m[1] not in (0, 1) or not (-3 <= m[0] <= 4):
                    raise ValueError(f"a move is (turn in -3..4, advance in {{0, 1}}), got {m}")
            if len(set(map(tuple, self.moves))) != len(self.moves):
                raise ValueError(f"the move set has duplicate moves: {self.moves}")

    @property
    def headings(self) -> int:
        """Size ``D`` of the heading axis of a belief under this model."""
        return 1 if self.kind == "free" else N_HEADINGS

    @property
    def n_moves(self) -> int:
        return len(FREE_STEPS) if self.kind == "free" else len(self.moves)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.rows, self.cols, self.headings)

    def legal(self, region: np.ndarray | None = None) -> np.ndarray:
        """``(H, W, D, n_moves)`` bool: move legal from the state, i.e. the
        destination lies on the map (and inside ``region``, an ``(H, W)`` bool
        mask, if given: used for the true walk of the edge-free setup)."""
        H, W, D = self.shape
        allowed = np.ones((H, W), bool) if region is None else np.asarray(region, bool)
        rr, cc = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        out = np.zeros((H, W, D, self.n_moves), dtype=bool)
        for m in range(self.n_moves):
            for h in range(D):
                dr, dc = self.move_offset(m, h)
                r2, c2 = rr + dr, cc + dc
                inside = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W)
                ok = np.zeros((H, W), bool)
                ok[inside] = allowed[r2[inside], c2[inside]]
                out[:, :, h, m] = ok & allowed
        return out

    def move_offset(self, m: int, h: int) -> tuple[int, int]:
        """Tile offset of move ``m`` from heading ``h``."""
        if self.kind == "free":
            return int(FREE_STEPS[m, 0]), int(FREE_STEPS[m, 1])
        turn, adv = self.moves[m]
        h2 = (h + turn) % N_HEADINGS
        return int(adv * HEADING_STEPS[h2, 0]), int(adv * HEADING_STEPS[h2, 1])

    def move_turn(self, m: int) -> int:
        return 0 if self.kind == "free" else int(self.moves[m][0])

    @cached_property
    def legal_table(self) -> np.ndarray:
        return self.legal()

    @cached_property
    def legal_count(self) -> np.ndarray:
        """``(H, W, D)`` float: how many moves are legal from each state."""
        return self.legal_table.sum(axis=-1).astype(float)

    @cached_property
    def uniform_weights(self) -> np.ndarray:
        """``(H, W, D, n_moves)`` P(m | x) uniform over legal moves."""
        legal = self.legal_table.astype(float)
        return legal / legal.sum(axis=-1, keepdims=True)

    @cached_property
    def _gather_tables(self) -> tuple[np.ndarray, ...]:
        """The tables of :func:`massol.core._kernels.predict_moves`: the legal
        moves ``(n_moves, H * W * D)`` and their count ``(H * W * D,)`` as floats, and
        per move and arriving heading ``h'`` ``(n_moves, D)`` the tile offset
        (rows, columns) and the heading it leaves from."""
        D = self.headings
        dr = np.zeros((self.n_moves, D), dtype=np.int64)
        dc = np.zeros((self.n_moves, D), dtype=np.int64)
        source = np.zeros((self.n_moves, D), dtype=np.int64)
        for m in range(self.n_moves):
            for h in range(D):
                turn = self.move_turn(m)
                h0 = (h - turn) % D
                dr[m, h], dc[m, h] = self.move_offset(m, h0)
                source[m, h] = h0
        legal = np.ascontiguousarray(self.legal_table.reshape(-1, self.n_moves).T, dtype=float)
        return legal, np.ascontiguousarray(self.legal_count.reshape(-1)), dr, dc, source


def odometry_likelihood(reported: np.ndarray, n_moves: int, accuracy: float) -> np.ndarray:
    """``P(m_obs | m)`` for every true move ``m`` (section 5.6).

    Parameters
    ----------
    reported : int array, shape (...)
        Reported body-frame move index.
    accuracy : float in (0, 1]
        Probability the report is the true move; errors are uniform over the
        other ``n_moves - 1`` moves (the channel of :mod:`massol.core.confusion`).

    Returns
    -------
    (..., n_moves) float array.
    """
    if not 0 < accuracy <= 1:
        raise ValueError(f"odometry accuracy must lie in (0, 1], got {accuracy}")
    return confusion.confusion_matrix(n_moves, accuracy)[np.asarray(reported)]


def predict(belief: np.ndarray, model: MotionModel, odometry: np.ndarray | None = None,
            exact: bool = False) -> np.ndarray:
    """Prediction step (eq. 3.7): ``b'(x') = sum_x T(x' | x) b(x)``.

    With ``exact``, the odometry report is evidence instead (full Bayes):
    ``b'(x') ∝ sum_x b(x) sum_m P(m | x) P(m_obs | m) [x' = x + m]`` with
    ``P(m | x)`` uniform over the legal moves, normalised over states; the
    default is section 5.6's reweighted transition, which renormalises per
    state and so drops ``P(m_obs | x)``.

    Parameters
    ----------
    belief : (..., H, W, D) float array
        Distribution over states; leading axes batch runs and agents.
    model : MotionModel
    odometry : (..., n_moves) float array or None
        ``P(m_obs | m)`` from :func:`odometry_likelihood` for each batch
        element, or None for the uniform random-walk prior.

    Returns
    -------
    (..., H, W, D) array; mass is conserved (T is left-stochastic).

    Notes
    -----
    ``T(x + m | x) = P(m_obs | m) [m legal at x] / s(x)`` with
    ``s(x) = sum_m P(m_obs | m) [m legal at x]``.  Only the normaliser needs
    the legal-move table: an illegal move is one whose advance leaves the
    map, and reading the source from a zero border drops exactly that mass.
    One compiled pass per batch element (:func:`massol.core._kernels.predict_moves`):
    each destination state gathers its ``n_moves`` sources.
    """
    H, W, D = model.shape
    belief = np.asarray(belief, dtype=float)
    if belief.shape[-3:] != (H, W, D):
        raise ValueError(f"belief has state shape {belief.shape[-3:]}, the motion model needs {(H, W, D)}")
    if odometry is None:
        return _apply_moves(belief, model, None, _kernels.UNIFORM)
    odometry = np.asarray(odometry, dtype=float)
    if odometry.shape[-1] != model.n_moves:
        raise ValueError(f"odometry has {odometry.shape[-1]} moves, the model has {model.n_moves}")
    if not exact:
        # s(x) = sum_m P(m_obs | m) [m legal at x] per state (section 5.6); a state where
        # it is zero (exact odometry naming a move illegal there) takes the uniform legal moves
        return _apply_moves(belief, model, odometry, _kernels.REWEIGHT)
    out = _apply_moves(belief, model, odometry, _kernels.EXACT)
    total = out.sum(axis=(-3, -2, -1), keepdims=True)
    if (total > 0).all():
        return out / total
    # a report impossible everywhere the belief has mass (exact odometry): the random-walk prior
    fallback = _apply_moves(belief, model, None, _kernels.UNIFORM)
    return np.where(total > 0, out / np.where(total > 0, total, 1.0), fallback)


def _apply_moves(belief: np.ndarray, model: MotionModel, odometry: np.ndarray | None, mode: int) -> np.ndarray:
    """The moves of ``model`` applied to ``belief`` ``(..., H, W, D)`` with the
    weights of ``mode`` (see :func:`massol.core._kernels.predict_moves`);
    ``odometry`` ``(..., n_moves)`` broadcasts against the belief's batch axes."""
    src, weights, lead = _move_inputs(belief, model, odometry)
    out = np.empty(src.shape)
    if model.kind == "free" and mode == _kernels.UNIFORM:
        H, W = model.rows, model.cols
        _kernels.predict_box(src.reshape(-1, H, W), model._gather_tables[1].reshape(H, W), out.reshape(-1, H, W))
    else:
        legal, count, dr, dc, source = model._gather_tables
        _kernels.predict_moves(src, weights, legal, count, dr, dc, source, mode, out)
    return out.reshape(lead + belief.shape[-3:])


def _move_inputs(belief: np.ndarray, model: MotionModel, odometry: np.ndarray | None):
    """The belief ``(B, H, W, D)`` and the move weights ``(B or 1, n_moves)`` as
    the kernels take them, contiguous, and the broadcast batch axes ``lead``."""
    state = belief.shape[-3:]
    lead = belief.shape[:-3]
    if odometry is None:
        weights = np.ones((1, model.n_moves))
    else:
        lead = np.broadcast_shapes(lead, odometry.shape[:-1])
        weights = odometry.reshape(-1, model.n_moves) if odometry.shape[:-1] == lead else \
            np.broadcast_to(odometry, lead + (model.n_moves,)).reshape(-1, model.n_moves)
        weights = np.ascontiguousarray(weights)
    src = belief if belief.shape == lead + state and belief.flags.c_contiguous else \
        np.ascontiguousarray(np.broadcast_to(belief, lead + state))  # no broadcast view where none is needed
    src = src.reshape((-1,) + state)
    return src, weights, lead


def gather_prediction(belief: np.ndarray, model: MotionModel, odometry: np.ndarray | None = None,
                      exact: bool = False):
    """What :func:`predict` hands its gather kernel, for a caller that fuses
    the prediction with the next step (:func:`massol.core.filter.predict_update`):
    ``(belief (B, H, W, D), weights (B or 1, n_moves), mode, tables, lead)``,
    ``tables`` the model's gather tables (``legal, count, dr, dc, source``).
    None where the prediction is not one gather (the free random walk's box,
    exact odometry's normalisation over states): call :func:`predict` there.
    """
    H, W, D = model.shape
    belief = np.asarray(belief, dtype=float)
    if belief.shape[-3:] != (H, W, D) or exact or (odometry is None and model.kind == "free"):
        return None
    if odometry is not None:
        odometry = np.asarray(odometry, dtype=float)
        if odometry.shape[-1] != model.n_moves:
            return None  # predict says why
    src, weights, lead = _move_inputs(belief, model, odometry)
    mode = _kernels.UNIFORM if odometry is None else _kernels.REWEIGHT
    return src, weights, mode, model._gather_tables, lead


def box_prediction(belief: np.ndarray, model: MotionModel, odometry: np.ndarray | None = None,
                   exact: bool = False):
    """What :func:`predict` hands its box kernel (the free random walk without
    odometry), for a caller that fuses the prediction with the next step
    (:func:`massol.core.filter.predict_update_linear`): ``(belief (B, H, W),
    legal_count (H, W), lead)``; None for any other prediction."""
    H, W, D = model.shape
    belief = np.asarray(belief, dtype=float)
    if model.kind != "free" or odometry is not None or exact or D != 1 or belief.shape[-3:] != (H, W, D):
        return None
    src, _, lead = _move_inputs(belief, model, None)
    return src.reshape(-1, H, W), model._gather_tables[1].reshape(H, W), lead


def dense_transition(model: MotionModel, odometry: np.ndarray | None = None) -> np.ndarray:
    """The explicit ``(S, S)`` left-stochastic matrix T for a small grid.

    Built by a plain loop over states; a reference for tests, never used in
    the filter.  ``T[j, i] = P(x(t+1) = j | x(t) = i)``, state index
    ``(row * W + col) * D + heading``.
    """
    H, W, D = model.shape
    S = H * W * D
    T = np.zeros((S, S))
    legal = model.legal_table
    for r in range(H):
        for c in range(W):
            for h in range(D):
                i = (r * W + c) * D + h
                ms = [m for m in range(model.n_moves) if legal[r, c, h, m]]
                w = np.array([1.0 if odometry is None else odometry[m] for m in ms])
                if w.sum() <= 0:
                    w = np.ones(len(ms))
                w = w / w.sum()
                for m, wm in zip(ms, w):
                    dr, dc = model.move_offset(m, h)
                    h2 = (h + model.move_turn(m)) % D if D > 1 else 0
                    j = ((r + dr) * W + (c + dc)) * D + h2
                    T[j, i] += wm
    return T


def sample_moves(legal: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pick a move uniformly among the legal ones.

    Parameters
    ----------
    legal : (..., n_moves) bool, legal moves at each walker's current state.
    u : (...) uniforms in [0, 1).

    Returns
    -------
    (...) int move indices.
    """
    counts = legal.sum(axis=-1)
    k = np.minimum((u * counts).astype(np.int64), counts - 1)
    return np.argmax(np.cumsum(legal, axis=-1) > k[..., None], axis=-1)


def apply_moves(model: MotionModel, rows, cols, headings, moves):
    """Advance walkers: returns new (rows, cols, headings) int arrays."""
    rows, cols, headings, moves = map(np.asarray, (rows, cols, headings, moves))
    if model.kind == "free":
        return rows + FREE_STEPS[moves, 0], cols + FREE_STEPS[moves, 1], headings
    mv = np.asarray(model.moves)
    new_h = (headings + mv[moves, 0]) % N_HEADINGS
    adv = mv[moves, 1]
    return rows + adv * HEADING_STEPS[new_h, 0], cols + adv * HEADING_STEPS[new_h, 1], new_h


def report_odometry(true_moves: np.ndarray, n_moves: int, accuracy: float, u_ok: np.ndarray, u_which: np.ndarray):
    """Noisy odometry reports: the true move with probability ``accuracy``,
    else uniformly one of the other moves.  ``u_ok``, ``u_which`` uniforms."""
    return confusion.draw(true_moves, n_moves, accuracy, u_ok, u_which)
