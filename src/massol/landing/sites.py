"""Landing-site identification (dissertation section 3.5 and chapter 6).

Goodness (eq. 6.1): ``g = d_z . w``, the category probabilities of an image
dotted with a weight per category name.  Weights follow section 6.1: every
category starts at a default weight, "good" categories (roads, fields) are
raised and "bad" ones (water, mountains) lowered, all within [0, 1], so that
``g`` lies in [0, 1] for any probability vector.

Optimality (eq. 3.8): ``G = w1 g + w2 g_surround + w3 D``, with the mean
goodness of the neighbouring tiles as ``g_surround`` and reachability (eq. 3.9)

    D_y = (1 / K) sum_k  d_go,k / (d(y, x_k) + d_go,k),

``d_go`` the horizontal distance an agent can still glide (altitude x glide
ratio of the parafoil model).  ``D_y`` lies in (0, 1]; for one agent it is
below 1/2 exactly when ``y`` is beyond its glide range.

Algorithm 2 (section 6.3.1): each agent keeps a database of tile scores in
its own odometric frame.  Its own observations overwrite; a score broadcast
by another agent at measured range ``d`` fills every still-unscored tile of
its database at distance ``d`` (within ``epsilon``) from itself; the first
value wins.  Only distances from the agent's own position are used, so the
algorithm is the same in any rigid frame: the simulator may hold databases
in map coordinates and the result is that of each agent's own frame.

The normalised distance of eq. 6.2, ``||L~ - L|| / ||L||``, compares an
agent's scores (unscored tiles count as 0) with the satellite map's.
"""

from __future__ import annotations

from massol.core.grid import DIST_TOL
from massol.errors import MassolError

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

BUILTIN_TABLES = ("places205", "places365", "imagenet1k", "landcover")


class LandingError(MassolError):
    """Bad landing weights, parafoil parameters or database."""


def _norm(name: str) -> str:
    n = name.strip().lower()
    if len(n) > 3 and n[0] == "/" and n[2] == "/":  # Places205 "/c/canyon" folder prefix
        n = n[3:]
    return n.replace(" ", "_").replace("/", "_").strip("_")


@dataclass(frozen=True)
class WeightTable:
    """Landing weights keyed by category name (section 6.1)."""

    name: str
    weights: dict[str, float]
    default: float = 0.5

    def vector(self, categories: tuple[str, ...], strict: bool = True) -> tuple[np.ndarray, list[str], list[str]]:
        """``(w, matched, unknown)``: weights aligned with ``categories``, the
        table names that matched, and those that match no category (an error
        when ``strict``: a weight nobody can use is reported, not ignored)."""
        index = {_norm(c): i for i, c in enumerate(categories)}
        w = np.full(len(categories), self.default)
        matched, unknown = [], []
        for name, value in self.weights.items():
            i = index.get(_norm(name))
            if i is None:
                unknown.append(name)
            else:
                w[i] = value
                matched.append(name)
        if strict and unknown:
            raise LandingError(f"weight table {self.name!r} names {len(unknown)} categories the classifier does not "
                               f"have: {', '.join(unknown[:8])}{' ...' if len(unknown) > 8 else ''}")
        return w, matched, unknown


def load_weights(spec: str | Path) -> WeightTable:
    """A built-in table (``places205`` = table 6.1, ``places365``, ``imagenet1k``) or a TOML file with
    ``default``, ``good = [...]``, ``bad = [...]`` (and ``good_weight``, ``bad_weight``), and/or a
    ``[weights]`` table of ``name = value``."""
    spec = str(spec)
    if spec in BUILTIN_TABLES:
        text = (resources.files("massol") / "data" / "landing" / f"{spec}.toml").read_text()
        source = spec
    else:
        path = Path(spec)
        if not path.is_file():
            raise LandingError(f"{path}: no such weight table (built-in tables: {', '.join(BUILTIN_TABLES)})")
        try:
            text, source = path.read_text(), str(path)
        except (OSError, UnicodeDecodeError) as e:
            raise LandingError(f"{path}: cannot read the weight table ({e})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LandingError(f"{source}: not valid TOML: {e}") from None
    allowed = {"name", "default", "good", "bad", "good_weight", "bad_weight", "weights"}
    extra = set(raw) - allowed
    if extra:
        raise LandingError(f"{source}: unknown key(s) {sorted(extra)}; allowed: {sorted(allowed)}")
    def number(key: str, value, fallback: float) -> float:
        value = raw.get(key, fallback) if value is None else value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise LandingError(f"{source}: {key} must be a finite number in [0, 1], got {value!r}")
        return float(value)

    def names(key: str) -> list[str]:
        value = raw.get(key, [])
        if not isinstance(value, list) or not all(isinstance(n, str) for n in value):
            raise LandingError(f"{source}: '{key}' must be a list of category names (strings), got {value!r}")
        return value

    if "name" in raw and not isinstance(raw["name"], str):
        raise LandingError(f"{source}: 'name' must be a string, got {raw['name']!r}")
    default = number("default", None, 0.5)
    good_w, bad_w = number("good_weight", None, 1.0), number("bad_weight", None, 0.0)
    weights: dict[str, float] = {}
    for listed, value in ((names("good"), good_w), (names("bad"), bad_w)):
        for n in listed:
            weights[n] = value
    table = raw.get("weights", {})
    if not isinstance(table, dict):
        raise LandingError(f"{source}: [weights] must be a table of name = weight, got {table!r}")
    for n, v in table.items():
        weights[str(n)] = number(f"weights.{n}", v, 0.0)
    for n, v in [("default", default), *weights.items()]:
        if not 0.0 <= v <= 1.0:
            raise LandingError(f"{source}: weight of {n!r} is {v}; weights must lie in [0, 1] (section 6.1)")
    return WeightTable(name=str(raw.get("name", source)), weights=weights, default=default)


def goodness(probs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Eq. 6.1: ``g = d_z . w`` over the last axis; ``(..., C) -> (...)``."""
    return np.asarray(probs, dtype=float) @ np.asarray(weights, dtype=float)


def surroundings(g: np.ndarray) -> np.ndarray:
    """Mean goodness of each tile's (up to 8) neighbours on the map; ``(H, W)``."""
    from scipy.ndimage import convolve

    g = np.asarray(g, dtype=float)
    k = np.ones((3, 3))
    k[1, 1] = 0
    total = convolve(g, k, mode="constant", cval=0.0)
    count = convolve(np.ones_like(g), k, mode="constant", cval=0.0)
    return total / np.maximum(count, 1)


@dataclass(frozen=True)
class Parafoil:
    """A parafoil's glide: ``altitude`` (m above ground), ``sink_rate``
    (m/s) and ``glide_ratio`` (horizontal / vertical speed).  Defaults are
    typical of guided cargo parafoils (glide ratio about 3, sink about 4 m/s);
    wind is ignored."""

    altitude: float
    sink_rate: float = 4.0
    glide_ratio: float = 3.0

    def __post_init__(self):
        for what, v in (("altitude", self.altitude), ("sink rate", self.sink_rate), ("glide ratio", self.glide_ratio)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise LandingError(f"{what} must be a finite number, got {v!r}")
        if not self.altitude >= 0:
            raise LandingError(f"altitude must be >= 0 m, got {self.altitude}")
        if not self.sink_rate > 0:
            raise LandingError(f"sink rate must be > 0 m/s, got {self.sink_rate}")
        if not self.glide_ratio > 0:
            raise LandingError(f"glide ratio must be > 0, got {self.glide_ratio}")

    @property
    def time_left_s(self) -> float:
        return self.altitude / self.sink_rate

    @property
    def glide_distance_m(self) -> float:
        """``d_go``: remaining horizontal distance (section 3.5)."""
        return self.altitude * self.glide_ratio


def reachability(distances: np.ndarray, d_go: np.ndarray) -> np.ndarray:
    """Eq. 3.9 ``D_y``.  ``distances`` ``(K, ...)`` from each agent to the
    site(s), ``d_go`` ``(K,)``; returns ``(...)`` in (0, 1]."""
    d = np.asarray(distances, dtype=float)
    go = np.asarray(d_go, dtype=float).reshape((-1,) + (1,) * (d.ndim - 1))
    if (d < 0).any():
        raise LandingError("distances must be >= 0")
    if (go <= 0).any():
        raise LandingError("every agent needs a positive glide distance d_go")
    return np.mean(go / (d + go), axis=0)


def optimality(g: np.ndarray, g_surround: np.ndarray, reach: np.ndarray, w=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Eq. 3.8 ``G = w1 g + w2 g_surround + w3 D`` with non-negative weights summing to one."""
    w = np.asarray(w, dtype=float)
    if w.shape != (3,) or (w < 0).any() or not np.isclose(w.sum(), 1.0):
        raise LandingError(f"the weights of eq. 3.8 must be 3 non-negative numbers summing to 1, got {tuple(w)}")
    return w[0] * np.asarray(g) + w[1] * np.asarray(g_surround) + w[2] * np.asarray(reach)


def normalized_distance(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Eq. 6.2 ``||L~ - L|| / ||L||`` over the last two axes; NaN in the estimate counts as 0."""
    est = np.nan_to_num(np.asarray(estimate, dtype=float), nan=0.0)
    truth = np.asarray(truth, dtype=float)
    return np.linalg.norm((est - truth).reshape(est.shape[:-2] + (-1,)), axis=-1) / np.linalg.norm(truth)


# --- Algorithm 2 -------------------------------------------------------------------------------


def observe_scores(db: np.ndarray, rows: np.ndarray, cols: np.ndarray, scores: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Own observations overwrite (Algorithm 2).  ``db`` ``(..., H, W)`` with
    NaN for unscored tiles; ``rows``, ``cols``, ``scores``, ``seen`` ``(..., n)``.
    Returns a new database."""
    out = np.array(db, dtype=float)
    lead = np.indices(rows.shape[:-1])
    idx = tuple(np.broadcast_to(i[..., None], rows.shape)[seen] for i in lead)
    out[idx + (rows[seen], cols[seen])] = scores[seen]
    return out


def fill_from_broadcast(db: np.ndarray, own_r: np.ndarray, own_c: np.ndarray, distance: np.ndarray, score: np.ndarray,
                        epsilon: float, received: np.ndarray | None = None) -> np.ndarray:
    """A received score fills every unscored tile on the ring of radius
    ``distance`` (+- ``epsilon``) around the listener; scored tiles keep their
    value (first value wins).  ``db`` ``(..., H, W)``; the rest ``(...)``."""
    db = np.asarray(db, dtype=float)
    H, W = db.shape[-2:]
    rr, cc = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    d = np.hypot(rr - np.asarray(own_r)[..., None, None], cc - np.asarray(own_c)[..., None, None])
    ring = np.abs(d - np.asarray(distance)[..., None, None]) <= epsilon + DIST_TOL
    if received is not None:
        ring &= np.asarray(received)[..., None, None]
    return np.where(ring & np.isnan(db), np.asarray(score, dtype=float)[..., None, None], db)


@dataclass(frozen=True)
class Site:
    row: int
    col: int
    score: float
    goodness: float
    reachability: float
    distance_m: float
    reachable: bool
    reasons: tuple[tuple[str, float], ...]


def choose_site(g: np.ndarray, position: tuple[int, int], tile_m: float, parafoil: Parafoil,
                probs: np.ndarray | None = None, categories: tuple[str, ...] | None = None,
                weights: np.ndarray | None = None, w=(0.7, 0.0, 0.3), good_enough: float = 0.5) -> tuple[Site | None, str]:
    """Best reachable site on a score grid, in the grid's own frame (map tiles
    when localized; the agent's odometric database when not).

    ``g`` ``(H, W)`` goodness with NaN for unscored tiles; ``position`` the
    agent's tile.  Returns (site or None, a sentence saying why).
    """
    g = np.asarray(g, dtype=float)
    if g.ndim != 2 or np.isnan(g).all():
        raise LandingError("the score database is empty: no tile has been scored")
    H, W = g.shape
    rr, cc = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    dist_m = np.hypot(rr - position[0], cc - position[1]) * tile_m
    d_go = max(parafoil.glide_distance_m, 1e-9)
    reach = reachability(dist_m[None], np.array([d_go]))
    G = optimality(np.nan_to_num(g, nan=0.0), surroundings(np.nan_to_num(g, nan=0.0)), reach, w)
    G = np.where(np.isnan(g), -np.inf, G)
    reachable = dist_m <= d_go
    candidates = np.where(reachable, G, -np.inf)
    if not np.isfinite(candidates).any():
        return None, f"no scored tile lies within the glide range of {d_go:.0f} m"
    r, c = np.unravel_index(np.argmax(candidates), G.shape)
    reasons: tuple[tuple[str, float], ...] = ()
    if probs is not None and categories is not None and weights is not None:
        contrib = probs[r, c] * (weights - weights.mean())
        order = np.argsort(-np.abs(contrib))[:3]
        reasons = tuple((categories[i], float(probs[r, c, i])) for i in order)
    site = Site(int(r), int(c), float(G[r, c]), float(g[r, c]), float(reach[r, c]), float(dist_m[r, c]), True, reasons)
    if g[r, c] < good_enough:
        return site, (f"no reachable site is good: the best reachable tile ({r}, {c}) has goodness {g[r, c]:.2f} "
                      f"< {good_enough}")
    return site, f"tile ({r}, {c}), {dist_m[r, c]:.0f} m away, goodness {g[r, c]:.2f}, optimality {G[r, c]:.2f}"
