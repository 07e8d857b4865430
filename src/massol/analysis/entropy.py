"""Entropy analysis of single- versus multi-agent localization (dissertation chapter 4).

Set environment: a grid of tiles labelled with ``M >= 2`` sets.  Agents observe
their own tile's set with the sensor of eq. 4.2 (fidelity ``p``); a uniform
prior over tiles.

* Single agent, first step (eq. 4.5): ``b(i) ∝ f(S_obs, S(i))``.
* Multi-agent after one message (eqs. 4.4, 4.26-4.30): agent ``k`` multiplies
  its own first-step belief by, for each other agent ``h``, the mass that
  ``h``'s broadcast set probabilities (eq. 4.3) put on the ring of radius
  ``d_kh`` around each tile (ranging exact), and normalises.
* Grouping (eqs. 4.12-4.16, 4.19): ``H(b) = H(P_S1, ..., P_SM) + sum_m P_Sm
  H(b_Sm / P_Sm)``, the between-set and within-set parts.
* Eq. 4.33: ``H_multi - H_single`` split into the between-set difference and
  the within-set difference.

All entropies are in bits (log base 2, eq. 4.6).  Pure functions on arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from massol.cooperation.messages import set_message, spread_set_message
from massol.cooperation.rings import RingGeometry, ring_weights
from massol.core.filter import map_margin
from massol.core.metrics import entropy_bits


@dataclass(frozen=True)
class Grouping:
    """Entropy of a belief split by sets (eq. 4.12): ``total = between + within``."""

    total: float
    between: float
    within: float
    set_probs: np.ndarray


def grouping_decomposition(belief: np.ndarray, labels: np.ndarray, sets: int) -> Grouping:
    """Between-set and within-set entropy of a tile belief (eqs. 4.12-4.16, 4.19).

    ``belief`` and ``labels`` are ``(H, W)`` (or any equal shapes); labels in ``0..sets-1``.
    """
    b = np.asarray(belief, dtype=float).ravel()
    lab = np.asarray(labels).ravel()
    probs = np.array([b[lab == m].sum() for m in range(sets)])
    within = 0.0
    for m in range(sets):
        if probs[m] > 0:
            within += probs[m] * float(entropy_bits(b[lab == m] / probs[m], axes=None))
    return Grouping(total=float(entropy_bits(b, axes=None)), between=float(entropy_bits(probs, axes=None)), within=within, set_probs=probs)


def validate_environment(labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Check a set environment; returns (labels as 0..M-1 ints, M)."""
    lab = np.asarray(labels)
    if lab.ndim != 2 or lab.size == 0:
        raise ValueError(f"a set environment is a non-empty 2-D grid of labels, got shape {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer) or lab.min() < 0:
        raise ValueError("set labels must be integers 0..M-1")
    sets = int(lab.max()) + 1
    if sets < 2 or len(np.unique(lab)) < 2:
        raise ValueError("the environment has a single set; the analysis needs at least 2 sets")
    return lab, sets


def _check_p(p: float) -> None:
    if not 0.5 < p <= 1:
        raise ValueError(f"sensor fidelity p must lie in (0.5, 1], got {p}")


def _check_position(labels: np.ndarray, pos: tuple[int, int], name: str) -> None:
    H, W = labels.shape
    r, c = pos
    if not (0 <= r < H and 0 <= c < W):
        raise ValueError(f"agent {name} at (row {r}, col {c}) (0-based) is outside the {H}x{W} grid")


def single_agent_belief(labels: np.ndarray, sets: int, observed: int, p: float) -> np.ndarray:
    """First-step single-agent belief (eq. 4.5) after observing set ``observed``; ``(H, W)``."""
    f = np.where(labels == observed, p, (1.0 - p) / (sets - 1))
    return f / f.sum()


def multi_agent_belief(labels: np.ndarray, sets: int, agent_k: tuple[int, int], others: list[tuple[int, int]],
                       p: float, observed_k: int | None = None, observed_others: list[int] | None = None) -> np.ndarray:
    """Agent k's belief after one message from each of ``others`` (eqs. 4.4, 4.26-4.30).

    Every agent observes its own tile's set (``observed_*`` overrides that);
    each other agent broadcasts the set probabilities of its own first-step
    belief (eq. 4.3) and k measures its distance exactly.  ``(H, W)``.
    """
    lab = np.asarray(labels)
    obs_k = int(lab[agent_k]) if observed_k is None else observed_k
    b = single_agent_belief(lab, sets, obs_k, p)
    geometry = RingGeometry(*lab.shape)
    for j, pos_h in enumerate(others):
        obs_h = int(lab[pos_h]) if observed_others is None else observed_others[j]
        bh = single_agent_belief(lab, sets, obs_h, p)
        q = spread_set_message(set_message(bh[..., None], lab, sets), lab, sets)  # eqs. 4.3, 3.13
        d = float(np.hypot(agent_k[0] - pos_h[0], agent_k[1] - pos_h[1]))
        w = ring_weights(q[None], np.array([d]), geometry, epsilon=0.0)[0]
        b = b * w
        total = b.sum()
        if total <= 0:
            raise ValueError("the message contradicts agent k's belief everywhere")
        b = b / total
    return b


@dataclass(frozen=True)
class EntropyComparison:
    """Chapter-4 comparison at one p (entropies in bits)."""

    p: float
    entropy_single: float
    entropy_multi: float
    between_term: float  # eq. 4.33, distribution of sets
    within_term: float  # eq. 4.33, distribution within sets
    map_margin_multi: float
    map_correct_multi: bool


def compare(labels: np.ndarray, agent_k: tuple[int, int], agent_h: tuple[int, int] | list[tuple[int, int]],
            p: float) -> EntropyComparison:
    """Single (agent k alone at the same p) versus multi-agent first-step entropy."""
    lab, sets = validate_environment(labels)
    _check_p(p)
    others = [agent_h] if isinstance(agent_h, tuple) else list(agent_h)
    _check_position(lab, agent_k, "k")
    for o in others:
        _check_position(lab, o, "h")
        if tuple(o) == tuple(agent_k):
            raise ValueError(f"agents k and h are on the same tile {tuple(agent_k)}; they must be apart")
    single = grouping_decomposition(single_agent_belief(lab, sets, int(lab[agent_k]), p), lab, sets)
    multi_b = multi_agent_belief(lab, sets, agent_k, others, p)
    multi = grouping_decomposition(multi_b, lab, sets)
    true_index = agent_k[0] * lab.shape[1] + agent_k[1]
    flat = multi_b.ravel()
    correct = bool(flat[true_index] >= flat.max() * (1 - 1e-12) and np.sum(flat >= flat.max() * (1 - 1e-12)) == 1)
    return EntropyComparison(
        p=p,
        entropy_single=single.total,
        entropy_multi=multi.total,
        between_term=multi.between - single.between,
        within_term=multi.within - single.within,
        map_margin_multi=float(map_margin(np.asarray(multi_b)[..., None])),
        map_correct_multi=correct,
    )


def p_curves(labels: np.ndarray, agent_k, agent_h, ps: np.ndarray) -> dict[str, list]:
    """The comparison over a grid of p (SPEC: ``massol entropy`` JSON keys)."""
    rows = [compare(labels, agent_k, agent_h, float(p)) for p in ps]
    lab, sets = validate_environment(labels)
    perfect = compare(labels, agent_k, agent_h, 1.0).entropy_single
    return {
        "p": [r.p for r in rows],
        "entropy_single": [r.entropy_single for r in rows],
        "entropy_multi": [r.entropy_multi for r in rows],
        "between_term": [r.between_term for r in rows],
        "within_term": [r.within_term for r in rows],
        "map_margin_multi": [r.map_margin_multi for r in rows],
        "map_correct_multi": [r.map_correct_multi for r in rows],
        "entropy_single_perfect": perfect,
    }


def summarize_curves(curves: dict[str, list]) -> dict:
    """p-ranges where multi-agent entropy exceeds the single agent's at the same p,
    the smallest p where it falls below a perfect single agent, MAP always right."""
    p = np.asarray(curves["p"])
    above = np.asarray(curves["entropy_multi"]) > np.asarray(curves["entropy_single"]) + 1e-12
    ranges = []
    start = None
    for i, flag in enumerate(above):
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == len(p) - 1):
            end = i if flag else i - 1
            ranges.append((float(p[start]), float(p[end])))
            start = None
    below_perfect = np.asarray(curves["entropy_multi"]) < curves["entropy_single_perfect"] - 1e-12
    first = float(p[np.argmax(below_perfect)]) if below_perfect.any() else None
    return {"multi_above_single": ranges, "smallest_p_below_perfect_single": first,
            "map_correct_everywhere": bool(all(curves["map_correct_multi"]))}


def read_environment(text: str, source: str = "environment") -> np.ndarray:
    """Parse a text grid of set labels (one row per line, labels separated by
    spaces; any tokens, mapped to 0..M-1 in order of first appearance)."""
    rows = [line.split() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"{source}: no rows of set labels")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        bad = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise ValueError(f"{source}: ragged grid: row 1 has {len(rows[0])} labels, row {bad + 1} has {len(rows[bad])}")
    names: dict[str, int] = {}
    for r in rows:
        for tok in r:
            names.setdefault(tok, len(names))
    lab = np.array([[names[t] for t in r] for r in rows], dtype=np.int64)
    if len(names) < 2:
        raise ValueError(f"{source}: the environment has a single set ({next(iter(names))!r}); at least 2 are needed")
    return lab
