"""Scenario files: TOML, validated before any work (SPEC: fixed interfaces).

A scenario file mirrors the dissertation's knobs.  Top-level keys ``p``,
``agents``, ``runs``, ``steps``, ``seed`` plus ``name`` / ``description``;
sections ``[world]``, ``[motion]``, ``[sensing]``, ``[cooperation]``,
``[filter]``.  Any scalar knob may hold a list of values to sweep it; the
sweep is the Cartesian product, and each result row carries the values of
the swept knobs under their dotted names (``p``, ``cooperation.drop_rate``).

Every problem (unknown key, wrong type, value out of range, inner region that
does not fit, ...) raises :class:`ConfigError` naming the key and the allowed
values, before any simulation starts.
"""

from __future__ import annotations

import itertools
import math
import tomllib
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from massol.errors import MassolError

from massol.agent.guidance import GUIDANCE_POLICIES, VIEW_CHANNELS
from massol.cooperation.messages import BROADCAST_MODES
from massol.cooperation.rings import NOISE_MODELS
from massol.core.filter import CONFLICT_POLICIES
from massol.core.motion import MOTION_KINDS, MOVE_SETS
from massol.sensors.adjacent import MAX_ADJACENT_DEPTH, SCHEDULES

WORLD_KINDS = ("uniform", "correlated", "homogeneous", "semantic")
DESCRIPTOR_CHOICES = ("probs", "embedding", "landcover")
DISTANCE_CHOICES = ("euclidean", "hellinger", "cosine")
LIKELIHOOD_CHOICES = ("inverse", "exponential")


# Upper bounds of the counts (validate_scenario); memory is checked separately, per run (massol.sim.memory).
LIMITS = {"agents": 1000, "runs": 10**7, "steps": 10**6, "world.rows": 10**4, "world.cols": 10**4,
          "sensing.ann_candidates": 10**6}
MAX_TILES = 10**7


class ConfigError(MassolError):
    """A scenario file or option is malformed."""


class ConfigWarning(UserWarning):
    """A scenario is valid but probably not what was meant (e.g. ambiguous rings)."""


ODOMETRY_MODELS = ("reweight", "exact")


def min_distance_gap(rows: int, cols: int) -> float:
    """Smallest gap between two distinct tile distances of an ``rows x cols``
    map (tile units): a bounded ring narrower than it selects one distance."""
    dr, dc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    d = np.sqrt(np.unique(dr**2 + dc**2).astype(float))
    return float(np.diff(d).min()) if len(d) > 1 else float("inf")


@dataclass(frozen=True)
class Scenario:
    """One fully specified simulation point (no lists).  All distances in tiles."""

    name: str = "scenario"
    description: str = ""
    task: str = "localization"
    landing_weights: str = "imagenet1k"
    p: float = 0.8
    agents: int = 1
    runs: int = 100
    steps: int = 100
    seed: int = 0
    # [world]
    world_kind: str = "uniform"
    rows: int = 10
    cols: int = 10
    sets: int = 5
    inner: tuple[int, int] | None = None
    correlation_length: float = 1.5
    world_seed: int | None = None
    semantic_map: str | None = None
    semantic_queries: tuple[str, ...] | None = None
    # [motion]
    motion: str = "free"
    moves: tuple[tuple[int, int], ...] = MOVE_SETS["unicycle6"]
    odometry_accuracy: float | None = None
    odometry_model: str = "reweight"
    # [sensing]
    adjacent_depth: int = 0
    adjacent_schedule: str = "descending"
    descriptor: str = "probs"
    distance: str = "euclidean"
    likelihood: str = "inverse"
    heading_aware: bool = False
    tau: float | None = None
    tau_fit: str = "map"
    ann_candidates: int = 0
    sensor_outlier: float = 0.0
    repeats: str = "once"
    # [cooperation]
    broadcast: str = "sets"
    ranging_noise: str = "bounded"
    epsilon: float = 0.1
    sigma: float = 0.5
    outlier: float = 1e-3
    trust: float = 0.99
    trust_forgetting: float = 0.05
    drop_rate: float = 0.0
    silent_agents: int = 0
    silent_after: float = 0.5
    late_agents: int = 0
    join_after: float = 0.25
    # [filter]
    on_conflict: str = "reset"
    # [truth]: what the world does (None: the same as the filter's model)
    truth_ranging_noise: str | None = None
    truth_epsilon: float | None = None
    truth_sigma: float | None = None
    truth_outlier_rate: float = 0.0
    misleading_agents: int = 0
    # [radio] (live agents, massol swarm; massol simulate reads only cooperation.drop_rate)
    radio_loss: float | None = None
    radio_delay: float = 0.0
    radio_jitter: float = 0.0
    radio_duplicate: float = 0.0
    radio_reorder: float = 0.0
    radio_range_limit: float | None = None
    radio_window: float = 0.01

    # [guidance]
    guidance: str = "random"
    guidance_temperature: float = 1.0
    guidance_view_channel: str = "hard"
    guidance_landing_threshold: float = 0.5  # chosen on seed 0 (docs/guidance.md)

    @property
    def headings(self) -> int:
        return 1 if self.motion == "free" else 8


# dotted key -> (Scenario field, kind, description of allowed values)
_KEYS: dict[str, tuple[str, str, str]] = {
    "name": ("name", "str", "a string"),
    "description": ("description", "str", "a string"),
    "task": ("task", "str", "one of ('localization', 'landing')"),
    "landing.weights": ("landing_weights", "str", "a built-in weight table (places205, places365, imagenet1k) or a TOML file"),
    "p": ("p", "float", "a number in (0, 1]"),
    "agents": ("agents", "int", "an integer >= 1"),
    "runs": ("runs", "int", "an integer >= 1"),
    "steps": ("steps", "int", "an integer >= 1"),
    "seed": ("seed", "int", "an integer >= 0"),
    "world.kind": ("world_kind", "str", f"one of {WORLD_KINDS}"),
    "world.rows": ("rows", "int", "an integer >= 1"),
    "world.cols": ("cols", "int", "an integer >= 1"),
    "world.sets": ("sets", "int", "an integer in 1..rows*cols"),
    "world.inner": ("inner", "pair", "[rows, cols] of an inner region that fits in the map"),
    "world.correlation_length": ("correlation_length", "float", "a number > 0 (tiles)"),
    "world.seed": ("world_seed", "int", "an integer >= 0 (one fixed world for all runs); omit for a new world per run"),
    "world.map": ("semantic_map", "str", "a dataset name ('longmont': WorldView-3 map, WorldView-2 flights; 'longmont-reverse': WorldView-2 map, WorldView-3 flights) or the path of a semantic map file (.npz)"),
    "world.queries": ("semantic_queries", "paths", "a list of semantic map files of the same grid (the in-flight imagery)"),
    "motion.model": ("motion", "str", f"one of {MOTION_KINDS}"),
    "motion.moves": ("moves", "moves", f"one of {tuple(MOVE_SETS)} or a list of [turn, advance] pairs"),
    "motion.odometry_accuracy": ("odometry_accuracy", "float", "a number in (0, 1]; omit for no odometry"),
    "motion.odometry": ("odometry_model", "str", "one of ('reweight', 'exact'): section 5.6's reweighted "
                        "transition or full Bayes with the report as evidence"),
    "sensing.adjacent_depth": ("adjacent_depth", "int", f"an integer in 0..{MAX_ADJACENT_DEPTH}"),
    "sensing.adjacent_schedule": ("adjacent_schedule", "str", f"one of {SCHEDULES}"),
    "sensing.descriptor": ("descriptor", "str", f"one of {DESCRIPTOR_CHOICES}"),
    "sensing.distance": ("distance", "str", f"one of {DISTANCE_CHOICES}"),
    "sensing.likelihood": ("likelihood", "str", f"one of {LIKELIHOOD_CHOICES}"),
    "sensing.heading_aware": ("heading_aware", "bool", "true or false"),
    "sensing.tau": ("tau", "float", "a number > 0; omit to fit it on the map's own rotated tiles"),
    "sensing.tau_fit": ("tau_fit", "str", "'map' (the exponential's temperature fit on the map's own rotated tiles; "
                        "the inverse keeps eq. 5.2's) or 'held-out' (cross-fitted on the in-flight images of the "
                        "other half of the map)"),
    "sensing.repeats": ("repeats", "str", "one of ('once', 'harmonic', 'full'): how an image seen before counts "
                        "(once: not again; harmonic: the n-th time 1/n; full: every time, as in the dissertation)"),
    "sensing.outlier": ("sensor_outlier", "float", "a number in [0, 1): the probability that an image does not "
                        "look like its tile on the map (the descriptor sensor's floor); 0 when omitted"),
    "sensing.ann_candidates": ("ann_candidates", "int", "0 (exact distances) or the candidates per query of the approximate index"),
    "cooperation.broadcast": ("broadcast", "str", f"one of {BROADCAST_MODES}"),
    "cooperation.ranging_noise": ("ranging_noise", "str", f"one of {NOISE_MODELS}"),
    "cooperation.epsilon": ("epsilon", "float", "a number >= 0 (tiles)"),
    "cooperation.sigma": ("sigma", "float", "a number > 0 (tiles)"),
    "cooperation.outlier": ("outlier", "float", "a number in [0, 1): the floor of every ring's evidence "
                            "(bounded and Gaussian ranging)"),
    "cooperation.trust": ("trust", "float", "a number in (0, 1]: the prior probability that a sender is honest "
                          "(1: always believed)"),
    "cooperation.trust_forgetting": ("trust_forgetting", "float", "a number in [0, 1]: how fast trust returns "
                                     "to its prior per step"),
    "cooperation.drop_rate": ("drop_rate", "float", "a number in [0, 1]"),
    "cooperation.silent_agents": ("silent_agents", "int", "an integer in 0..agents"),
    "cooperation.silent_after": ("silent_after", "float", "a fraction of the flight in [0, 1]"),
    "cooperation.late_agents": ("late_agents", "int", "an integer in 0..agents"),
    "cooperation.join_after": ("join_after", "float", "a fraction of the flight in [0, 1]"),
    "filter.on_conflict": ("on_conflict", "str", f"one of {CONFLICT_POLICIES}"),
    "truth.ranging_noise": ("truth_ranging_noise", "str", f"one of {NOISE_MODELS}; omit for the model's"),
    "truth.epsilon": ("truth_epsilon", "float", "a finite number >= 0 (tiles); omit for the model's"),
    "truth.sigma": ("truth_sigma", "float", "a finite number > 0 (tiles); omit for the model's"),
    "truth.outlier_rate": ("truth_outlier_rate", "float", "a number in [0, 1]: the fraction of ranges that are "
                           "garbage (uniform over the map's distances); 0 when omitted"),
    "truth.misleading_agents": ("misleading_agents", "int", "an integer >= 0: the last N agents broadcast "
                                "confident, wrong messages (at most agents - 1: an agent alone is never misled)"),
    "radio.loss": ("radio_loss", "float", "a probability in [0, 1]; omit to lose messages at cooperation.drop_rate"),
    "radio.delay": ("radio_delay", "float", "a number of seconds >= 0"),
    "radio.jitter": ("radio_jitter", "float", "a number of seconds >= 0"),
    "radio.duplicate": ("radio_duplicate", "float", "a probability in [0, 1]"),
    "radio.reorder": ("radio_reorder", "float", "a probability in [0, 1]"),
    "radio.range_limit": ("radio_range_limit", "float", "a number > 0 (tiles); omit for no limit"),
    "radio.window": ("radio_window", "float", "a number of seconds >= 0 a step stays open for late messages"),

    "guidance.policy": ("guidance", "str", f"one of {GUIDANCE_POLICIES}"),
    "guidance.temperature": ("guidance_temperature", "float", "a number in (0, 1]: the planner's likelihood "
                             "is the filter's raised to this power (1: trust the sensor as the filter does)"),
    "guidance.view_channel": ("guidance_view_channel", "str", f"one of {VIEW_CHANNELS}: how the planner reads a "
                              "descriptor view (best-matching tile, or the filter's own soft likelihood)"),
    "guidance.landing_threshold": ("guidance_landing_threshold", "float", "a probability in (0, 1): policy "
                                   "'landing' heads for a site once P(MAP tile) reaches it"),
}
SECTIONS = sorted({k.split(".")[0] for k in _KEYS if "." in k})


@dataclass(frozen=True)
class Sweep:
    """A base scenario and the knobs it sweeps (dotted key -> values)."""

    base: Scenario
    axes: dict[str, tuple[Any, ...]] = field(default_factory=dict)

    def points(self) -> list[tuple[dict[str, Any], Scenario]]:
        """Every sweep point: (values of swept knobs, scenario)."""
        keys = list(self.axes)
        out = []
        for combo in itertools.product(*(self.axes[k] for k in keys)):
            values = dict(zip(keys, combo))
            sc = replace(self.base, **{_KEYS[k][0]: v for k, v in values.items()})
            validate_scenario(sc)
            out.append((values, sc))
        return out

    def config_dict(self) -> dict[str, Any]:
        d = {}
        for key, (attr, _, _) in _KEYS.items():
            d[key] = list(self.axes[key]) if key in self.axes else getattr(self.base, attr)
        return d


def read_toml(path: Path, what: str, docs: str) -> dict[str, Any]:
    """The table of a TOML file (a scenario, a fly scenario), or :class:`ConfigError` naming the
    file: missing, unreadable, not UTF-8, not TOML, or empty (``docs`` lists the keys)."""
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text (UTF-8) {what}: {e.reason} at byte {e.start}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    if not raw:
        raise ConfigError(f"{path}: the {what} is empty (no keys; {docs} lists them)")
    return raw


def load_sweep(path: str | Path, overrides: dict[str, Any] | None = None) -> Sweep:
    """Read and validate a scenario file; ``overrides`` (dotted keys) win."""
    path = Path(path)
    raw = read_toml(path, "scenario file", "docs/scenarios.md")
    _resolve_relative_paths(raw, path.parent)
    try:
        return parse_sweep(raw, overrides)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


DATASET_NAMES = ("longmont", "longmont-reverse")  # massol.vision.datasets.LONGMONT_LAYOUTS


def _resolve_relative_paths(raw: dict[str, Any], folder: Path) -> None:
    """Map and query paths in a scenario file (``world.map``, ``world.queries``) are
    relative to the file's folder, not to the current one; dataset names stay."""
    world = raw.get("world")
    if not isinstance(world, dict):
        return

    def fix(v: Any) -> Any:
        if isinstance(v, list):
            return [fix(x) for x in v]
        if isinstance(v, str) and v and v not in DATASET_NAMES:
            p = Path(v).expanduser()
            return str(p if p.is_absolute() else folder / p)
        return v

    for key in ("map", "queries"):
        if key in world:
            world[key] = fix(world[key])


def parse_sweep(raw: dict[str, Any], overrides: dict[str, Any] | None = None) -> Sweep:
    flat: dict[str, Any] = {}
    for key, value in raw.items():
        if isinstance(value, dict):
            if key not in SECTIONS:
                raise ConfigError(f"unknown section [{key}]; allowed sections: {', '.join(SECTIONS)}")
            for sub, v in value.items():
                if isinstance(v, dict):
                    raise ConfigError(f"unknown section [{key}.{sub}]; sections do not nest")
                flat[f"{key}.{sub}"] = v
        else:
            flat[key] = value
    flat.update(overrides or {})
    values: dict[str, Any] = {}
    axes: dict[str, tuple[Any, ...]] = {}
    for key, value in flat.items():
        if key not in _KEYS:
            section = key.split(".")[0] if "." in key else None
            allowed = [k for k in _KEYS if (k.split(".")[0] == section if section else "." not in k)]
            where = f"in [{section}]" if section in SECTIONS else "at top level"
            raise ConfigError(f"unknown key '{key}' {where}; allowed keys: {', '.join(allowed)}")
        attr, kind, allowed = _KEYS[key]
        if _is_sweep(kind, value):
            if len(value) == 0:
                raise ConfigError(f"key '{key}' sweeps an empty list; give at least one value ({allowed})")
            axes[key] = tuple(_coerce(key, kind, allowed, v) for v in value)
        else:
            values[attr] = _coerce(key, kind, allowed, value)
    base = Scenario(**values)
    # Validate every sweep point now, so nothing runs on a bad combination.
    sweep = Sweep(base, axes)
    if axes:
        sweep.points()
    else:
        validate_scenario(base)
    return sweep


def _is_sweep(kind: str, value: Any) -> bool:
    if not isinstance(value, list):
        return False
    if kind == "pair":
        return bool(value) and isinstance(value[0], list)
    if kind == "paths":
        return bool(value) and isinstance(value[0], list)
    if kind == "moves":
        return bool(value) and (isinstance(value[0], str) or (isinstance(value[0], list) and value[0] and isinstance(value[0][0], list)))
    return True


def _coerce(key: str, kind: str, allowed: str, v: Any) -> Any:
    bad = ConfigError(f"key '{key}' must be {allowed}, got {v!r}")
    if kind == "str":
        if not isinstance(v, str):
            raise bad
        return v
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad
        return v
    if kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise bad  # NaN and infinity are never a meaningful knob (inf would also slip past range checks)
        return float(v)
    if kind == "bool":
        if not isinstance(v, bool):
            raise bad
        return v
    if kind == "paths":
        if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
            raise bad
        return tuple(v)
    if kind == "pair":
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
            raise bad
        return (v[0], v[1])
    if kind == "moves":
        if isinstance(v, str):
            if v not in MOVE_SETS:
                raise bad
            return MOVE_SETS[v]
        if isinstance(v, list) and all(isinstance(m, list) and len(m) == 2 and all(isinstance(x, int) for x in m) for m in v):
            return tuple((m[0], m[1]) for m in v)
        raise bad
    raise AssertionError(kind)  # pragma: no cover


def _fail(key: str, value: Any) -> None:
    raise ConfigError(f"key '{key}' must be {_KEYS[key][2]}, got {value!r}")


def validate_scenario(sc: Scenario) -> Scenario:
    """Range checks across keys; raises ConfigError naming the key."""
    if not 0 < sc.p <= 1:
        _fail("p", sc.p)
    if sc.task not in ("localization", "landing"):
        _fail("task", sc.task)
    if sc.task == "landing" and sc.world_kind != "semantic":
        raise ConfigError("task = 'landing' needs world.kind = 'semantic' (landing scores come from imagery)")
    if sc.task == "landing" and sc.ranging_noise != "bounded":
        raise ConfigError("task = 'landing' needs cooperation.ranging_noise = 'bounded' (Algorithm 2 fills the "
                          "tiles on a hard ring of half-width epsilon)")
    for key, attr, low in [("agents", "agents", 1), ("runs", "runs", 1), ("steps", "steps", 1), ("seed", "seed", 0),
                           ("world.rows", "rows", 1), ("world.cols", "cols", 1)]:
        if getattr(sc, attr) < low:
            _fail(key, getattr(sc, attr))
    if sc.world_kind not in WORLD_KINDS:
        _fail("world.kind", sc.world_kind)
    if not 1 <= sc.sets <= sc.rows * sc.cols:
        _fail("world.sets", sc.sets)
    if sc.world_kind == "semantic":
        if sc.semantic_map is None:
            raise ConfigError("world.kind = 'semantic' needs key 'world.map' (a dataset name such as 'longmont' or a map file)")
        if sc.semantic_map not in DATASET_NAMES and not sc.semantic_queries:
            raise ConfigError("key 'world.queries' is needed when 'world.map' is a file: list the query map files")
        if sc.broadcast != "raw":
            raise ConfigError("key 'cooperation.broadcast' must be 'raw' in a semantic world (there are no sets to broadcast)")
        if sc.heading_aware and sc.motion == "free":
            raise ConfigError("key 'sensing.heading_aware' needs motion.model = 'nonholonomic' (the heading state)")
    for key, attr, allowed in [("sensing.descriptor", "descriptor", DESCRIPTOR_CHOICES),
                               ("sensing.distance", "distance", DISTANCE_CHOICES),
                               ("sensing.likelihood", "likelihood", LIKELIHOOD_CHOICES)]:
        if getattr(sc, attr) not in allowed:
            _fail(key, getattr(sc, attr))
    if sc.distance == "hellinger" and sc.descriptor != "probs":
        raise ConfigError("key 'sensing.distance' = 'hellinger' needs sensing.descriptor = 'probs' (probability vectors)")
    if sc.repeats not in ("once", "harmonic", "full"):
        _fail("sensing.repeats", sc.repeats)
    if not 0 <= sc.sensor_outlier < 1:
        _fail("sensing.outlier", sc.sensor_outlier)
    if sc.ann_candidates < 0:
        _fail("sensing.ann_candidates", sc.ann_candidates)
    if sc.tau_fit not in ("map", "held-out"):
        _fail("sensing.tau_fit", sc.tau_fit)
    if sc.tau is not None and not sc.tau > 0:
        _fail("sensing.tau", sc.tau)
    if sc.world_kind == "homogeneous" and sc.sets != 1:
        raise ConfigError(f"key 'world.sets' must be 1 for world.kind = 'homogeneous', got {sc.sets}")
    if sc.inner is not None:
        ih, iw = sc.inner
        if not (1 <= ih <= sc.rows and 1 <= iw <= sc.cols):
            raise ConfigError(f"key 'world.inner' {[ih, iw]} does not fit in the {sc.rows}x{sc.cols} map; "
                              f"allowed: [rows, cols] with 1 <= rows <= {sc.rows}, 1 <= cols <= {sc.cols}")
    if not sc.correlation_length > 0:
        _fail("world.correlation_length", sc.correlation_length)
    if sc.world_seed is not None and sc.world_seed < 0:
        _fail("world.seed", sc.world_seed)
    if sc.motion not in MOTION_KINDS:
        _fail("motion.model", sc.motion)
    for turn, adv in sc.moves:
        if adv not in (0, 1) or not -3 <= turn <= 4:
            raise ConfigError(f"key 'motion.moves' has move {[turn, adv]}; a move is [turn in -3..4, advance 0 or 1]")
    if sc.odometry_accuracy is not None:
        if not 0 < sc.odometry_accuracy <= 1:
            _fail("motion.odometry_accuracy", sc.odometry_accuracy)
        if sc.motion == "free":
            raise ConfigError("key 'motion.odometry_accuracy' needs motion.model = 'nonholonomic' "
                              "(body-frame odometry is defined on the heading state)")
    if not 0 <= sc.adjacent_depth <= MAX_ADJACENT_DEPTH:
        _fail("sensing.adjacent_depth", sc.adjacent_depth)
    if sc.adjacent_depth > 0 and sc.motion == "free":
        raise ConfigError("key 'sensing.adjacent_depth' > 0 needs motion.model = 'nonholonomic' "
                          "(adjacent tiles are seen ahead of the heading)")
    if sc.adjacent_schedule not in SCHEDULES:
        _fail("sensing.adjacent_schedule", sc.adjacent_schedule)
    if sc.broadcast not in BROADCAST_MODES:
        _fail("cooperation.broadcast", sc.broadcast)
    if sc.ranging_noise not in NOISE_MODELS:
        _fail("cooperation.ranging_noise", sc.ranging_noise)
    if sc.epsilon < 0:
        _fail("cooperation.epsilon", sc.epsilon)
    if not sc.sigma > 0:
        _fail("cooperation.sigma", sc.sigma)
    if not 0 <= sc.outlier < 1:
        _fail("cooperation.outlier", sc.outlier)
    if not 0 < sc.trust <= 1:
        _fail("cooperation.trust", sc.trust)
    if not 0 <= sc.trust_forgetting <= 1:
        _fail("cooperation.trust_forgetting", sc.trust_forgetting)
    if not 0 <= sc.drop_rate <= 1:
        _fail("cooperation.drop_rate", sc.drop_rate)
    for key, attr in [("cooperation.silent_agents", "silent_agents"), ("cooperation.late_agents", "late_agents")]:
        if not 0 <= getattr(sc, attr) <= sc.agents:
            raise ConfigError(f"key '{key}' must be an integer in 0..agents (= {sc.agents}), got {getattr(sc, attr)}")
    if sc.silent_agents + sc.late_agents > sc.agents:
        raise ConfigError(f"keys 'cooperation.silent_agents' ({sc.silent_agents}) + 'cooperation.late_agents' "
                          f"({sc.late_agents}) exceed agents (= {sc.agents}); an agent is silent or late, not both")
    for key, limit in LIMITS.items():  # upper bounds: beyond these a run is a typo, not an experiment
        if getattr(sc, _KEYS[key][0]) > limit:
            raise ConfigError(f"key '{key}' must be at most {limit}, got {getattr(sc, _KEYS[key][0])}")
    if sc.correlation_length > max(sc.rows, sc.cols):
        raise ConfigError(f"key 'world.correlation_length' must be at most the map's longer side "
                          f"({max(sc.rows, sc.cols)} tiles; longer gives one patch), got {sc.correlation_length}")
    if sc.rows * sc.cols > MAX_TILES:
        raise ConfigError(f"keys 'world.rows' x 'world.cols' = {sc.rows * sc.cols} tiles; at most {MAX_TILES}")
    for key, attr in [("cooperation.silent_after", "silent_after"), ("cooperation.join_after", "join_after")]:
        if not 0 <= getattr(sc, attr) <= 1:
            _fail(key, getattr(sc, attr))
    if sc.on_conflict not in CONFLICT_POLICIES:
        _fail("filter.on_conflict", sc.on_conflict)
    if sc.odometry_model not in ODOMETRY_MODELS:
        _fail("motion.odometry", sc.odometry_model)
    if sc.truth_ranging_noise is not None and sc.truth_ranging_noise not in NOISE_MODELS:
        _fail("truth.ranging_noise", sc.truth_ranging_noise)
    if sc.truth_epsilon is not None and not (math.isfinite(sc.truth_epsilon) and sc.truth_epsilon >= 0):
        _fail("truth.epsilon", sc.truth_epsilon)
    if sc.truth_sigma is not None and not (math.isfinite(sc.truth_sigma) and sc.truth_sigma > 0):
        _fail("truth.sigma", sc.truth_sigma)
    if not 0 <= sc.truth_outlier_rate <= 1:
        _fail("truth.outlier_rate", sc.truth_outlier_rate)
    if sc.misleading_agents < 0:
        _fail("truth.misleading_agents", sc.misleading_agents)
    if sc.misleading_agents and sc.world_kind == "semantic" and sc.task == "landing":
        raise ConfigError("key 'truth.misleading_agents' applies to localization, not task = 'landing'")
    if sc.ranging_noise == "bounded" and sc.epsilon > 0:
        gap = min_distance_gap(sc.rows, sc.cols)
        if 2 * sc.epsilon >= gap:
            warnings.warn(f"cooperation.epsilon = {sc.epsilon} makes rings ambiguous on a {sc.rows}x{sc.cols} map: "
                          f"a ring 2 epsilon wide can span two tile distances {gap:.4f} apart (section 3.6.1 asks "
                          f"for epsilon < {gap / 2:.4f})", ConfigWarning, stacklevel=2)
    for key in ("radio.loss", "radio.duplicate", "radio.reorder"):
        if getattr(sc, _KEYS[key][0]) is not None and not 0 <= getattr(sc, _KEYS[key][0]) <= 1:
            _fail(key, getattr(sc, _KEYS[key][0]))
    for key in ("radio.delay", "radio.jitter", "radio.window"):
        if not 0 <= getattr(sc, _KEYS[key][0]) < float("inf"):
            _fail(key, getattr(sc, _KEYS[key][0]))
    if sc.radio_range_limit is not None and not sc.radio_range_limit > 0:
        _fail("radio.range_limit", sc.radio_range_limit)

    if sc.guidance not in GUIDANCE_POLICIES:
        _fail("guidance.policy", sc.guidance)
    if not 0 < sc.guidance_temperature <= 1:
        _fail("guidance.temperature", sc.guidance_temperature)
    if sc.guidance_view_channel not in VIEW_CHANNELS:
        _fail("guidance.view_channel", sc.guidance_view_channel)
    if not 0 < sc.guidance_landing_threshold < 1:
        _fail("guidance.landing_threshold", sc.guidance_landing_threshold)
    if sc.guidance != "random" and sc.task != "localization":
        raise ConfigError(f"key 'guidance.policy' = {sc.guidance!r} needs task = 'localization' "
                          "(the policy flies on the agents' beliefs; the landing task keeps none)")
    return sc


def scenario_fields() -> list[str]:
    return [f.name for f in fields(Scenario)]
