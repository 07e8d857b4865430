"""The ``fly`` scenario: a small validated schema of its own (``massol fly --config FILE``).

A fly scenario is a TOML file with top-level ``name``, ``description``, ``agents`` (a list of team
sizes), ``runs``, ``steps``, ``seed`` and the sections below; every key is optional except
``[world] map``.  An unknown or ill-typed key is a :class:`~massol.sim.scenario.ConfigError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from massol.sim.scenario import ConfigError, read_toml

FLIGHT_IMAGES = ("wv2_mul", "wv2_pan")
DESCRIPTORS = ("probs", "embedding")
DISTANCES = ("euclidean", "hellinger", "cosine")
LIKELIHOODS = ("inverse", "exponential")
CALIBRATIONS = ("map_frames", "map_tiles")
FLY_GUIDANCE = ("random", "information", "cooperative")  # no landing guidance in flight (docs/guidance.md)
VIEW_CHANNELS = ("hard", "soft")
ODOMETRY_MOTIONS = ("report", "dwell")


@dataclass(frozen=True)
class FlyConfig:
    """Every knob of a fly scenario (units in the names: m, s, deg)."""

    name: str = "fly"
    description: str = ""
    agents: tuple[int, ...] = (1, 4)
    runs: int = 8
    steps: int = 400
    seed: int = 0
    # [world]
    map: str = "longmont"
    rows: int = 10
    cols: int = 10
    flight_image: str = "wv2_mul"
    # [flight]
    dt_s: float = 1.0
    airspeed_m_s: float = 10.0
    glide_ratio: float = 5.0
    start_altitude_m: float = 900.0
    min_altitude_m: float = 60.0
    max_turn_rate_deg_s: float = 6.0
    turn_noise_deg_s: float = 1.5
    edge_margin_m: float = 150.0
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    roll_sd_deg: float = 3.0
    pitch_sd_deg: float = 3.0
    yaw_sd_deg: float = 2.0
    # [camera]
    fov_deg: float = 60.0
    frame_px: int = 320
    crop_px: int = 64
    # [odometry]
    heading_sd_deg: float = 1.0
    distance_sd: float = 0.05
    odometry_accuracy: float = 0.9
    odometry_motion: str = "report"  # "report": predict on grid-move reports; "dwell": every step (truth.dwell_odometry)
    # [sensing]
    descriptor: str = "embedding"
    distance: str = "cosine"
    likelihood: str = "exponential"
    heading_aware: bool = True
    max_depth: int = 3
    frame_weight: float = 0.1
    frame_every: int = 1
    evidence_weight: float = 1.0
    calibration: str = "map_frames"
    calibration_frames: int = 150
    # [radio]
    ranging_sd_m: float = 10.0
    drop_rate: float = 0.0
    outlier: float = 1e-3
    # [guidance] (docs/guidance.md, fly_longmont): policy, how the planner reads a view, its temperature
    guidance: str = "random"
    guidance_view_channel: str = "hard"  # chosen on seed 0 (docs/guidance.md, fly_longmont)
    guidance_temperature: float = 1.0
    guidance_autopilot: bool = False

    @property
    def sink_rate_m_s(self) -> float:
        """Vertical speed: airspeed over glide ratio."""
        return self.airspeed_m_s / self.glide_ratio

    def to_json(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["agents"], out["wind_m_s"] = list(self.agents), list(self.wind_m_s)
        return out


# (section, key) -> field name; top level is section "".
_SECTIONS = {
    "": ("name", "description", "agents", "runs", "steps", "seed"),
    "world": ("map", "rows", "cols", "flight_image"),
    "flight": ("dt_s", "airspeed_m_s", "glide_ratio", "start_altitude_m", "min_altitude_m", "max_turn_rate_deg_s",
               "turn_noise_deg_s", "edge_margin_m", "wind_m_s", "roll_sd_deg", "pitch_sd_deg", "yaw_sd_deg"),
    "camera": ("fov_deg", "frame_px", "crop_px"),
    "odometry": ("heading_sd_deg", "distance_sd", "odometry_accuracy", "motion"),
    "sensing": ("descriptor", "distance", "likelihood", "heading_aware", "max_depth", "frame_weight", "frame_every",
                "evidence_weight", "calibration", "calibration_frames"),
    "radio": ("ranging_sd_m", "drop_rate", "outlier"),
    "guidance": ("policy", "view_channel", "temperature", "autopilot"),
}
# (section, key) -> FlyConfig field where the two differ
_FIELDS = {("odometry", "motion"): "odometry_motion", ("guidance", "policy"): "guidance",
           ("guidance", "view_channel"): "guidance_view_channel",
           ("guidance", "temperature"): "guidance_temperature", ("guidance", "autopilot"): "guidance_autopilot"}
_POSITIVE = {"runs", "steps", "rows", "cols", "dt_s", "airspeed_m_s", "glide_ratio", "start_altitude_m",
             "min_altitude_m", "fov_deg", "frame_px", "crop_px",
             "frame_every", "calibration_frames"}
_NON_NEGATIVE = {"seed", "max_turn_rate_deg_s", "turn_noise_deg_s", "edge_margin_m", "roll_sd_deg", "pitch_sd_deg",
                 "yaw_sd_deg", "heading_sd_deg", "distance_sd", "ranging_sd_m"}
_CHOICES = {"flight_image": FLIGHT_IMAGES, "descriptor": DESCRIPTORS, "distance": DISTANCES,
            "likelihood": LIKELIHOODS, "calibration": CALIBRATIONS, "guidance": FLY_GUIDANCE,
            "guidance_view_channel": VIEW_CHANNELS}


def _key(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def _check(section: str, key: str, value: Any, default: Any, field: str | None = None) -> Any:
    where = _key(section, key)
    key = field or key
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"key {where!r} must be true or false, got {value!r}")
        return value
    if key == "agents":
        vals = value if isinstance(value, list) else [value]
        if not vals or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in vals):
            raise ConfigError(f"key 'agents' must be an integer >= 1 or a list of them, got {value!r}")
        return tuple(sorted(set(vals)))
    if key == "wind_m_s":
        if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)):
            raise ConfigError(f"key {where!r} must be [east, north] in m/s, got {value!r}")
        return (float(value[0]), float(value[1]))
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"key {where!r} must be a string, got {value!r}")
        if key in _CHOICES and value not in _CHOICES[key]:
            raise ConfigError(f"key {where!r} must be one of {', '.join(_CHOICES[key])}, got {value!r}")
        return value
    if isinstance(default, int):
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"key {where!r} must be an integer, got {value!r}")
    elif not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ConfigError(f"key {where!r} must be a number, got {value!r}")
    value = type(default)(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ConfigError(f"key {where!r} must be finite, got {value!r}")
    if key in _POSITIVE and not value > 0:
        raise ConfigError(f"key {where!r} must be > 0, got {value!r}")
    if key in _NON_NEGATIVE and value < 0:
        raise ConfigError(f"key {where!r} must be >= 0, got {value!r}")
    return value


def parse_fly(raw: dict[str, Any]) -> FlyConfig:
    """A :class:`FlyConfig` from a parsed TOML document; ConfigError names a bad key."""
    defaults = FlyConfig()
    values: dict[str, Any] = {}
    for key, value in raw.items():
        if isinstance(value, dict):
            if key not in _SECTIONS or not key:
                raise ConfigError(f"unknown section [{key}] (fly sections: "
                                  f"{', '.join(s for s in _SECTIONS if s)})")
            for sub, v in value.items():
                if sub not in _SECTIONS[key]:
                    raise ConfigError(f"unknown key {key + '.' + sub!r} (section [{key}] has: "
                                      f"{', '.join(_SECTIONS[key])})")
                name = _FIELDS.get((key, sub), sub)
                values[name] = _check(key, sub, v, getattr(defaults, name), name)
        elif key in _SECTIONS[""]:
            values[key] = _check("", key, value, getattr(defaults, key))
        else:
            raise ConfigError(f"unknown key {key!r} (top-level keys: {', '.join(_SECTIONS[''])})")
    cfg = replace(defaults, **values)
    _check_together(cfg)
    return cfg


def _check_together(cfg: FlyConfig) -> None:
    if not 0 < cfg.odometry_accuracy <= 1:
        raise ConfigError(f"key 'odometry.odometry_accuracy' must lie in (0, 1], got {cfg.odometry_accuracy}")
    if cfg.odometry_motion not in ODOMETRY_MOTIONS:
        raise ConfigError(f"key 'odometry.motion' must be one of {', '.join(ODOMETRY_MOTIONS)}, "
                          f"got {cfg.odometry_motion!r}")
    if not 0 <= cfg.drop_rate < 1:
        raise ConfigError(f"key 'radio.drop_rate' must lie in [0, 1), got {cfg.drop_rate}")
    if not 0 <= cfg.outlier < 1:
        raise ConfigError(f"key 'radio.outlier' must lie in [0, 1), got {cfg.outlier}")
    if not 0 < cfg.frame_weight <= 1:
        raise ConfigError(f"key 'sensing.frame_weight' must lie in (0, 1], got {cfg.frame_weight}")
    if not 0 < cfg.evidence_weight <= 1:
        raise ConfigError(f"key 'sensing.evidence_weight' must lie in (0, 1], got {cfg.evidence_weight}")
    if not 0 < cfg.guidance_temperature <= 1:
        raise ConfigError(f"key 'guidance.temperature' must lie in (0, 1], got {cfg.guidance_temperature}")
    if not 0 <= cfg.max_depth <= 3:
        raise ConfigError(f"key 'sensing.max_depth' must lie in 0..3, got {cfg.max_depth}")
    if not cfg.fov_deg < 170:
        raise ConfigError(f"key 'camera.fov_deg' must be < 170 degrees, got {cfg.fov_deg}")
    if cfg.min_altitude_m > cfg.start_altitude_m:
        raise ConfigError(f"key 'flight.min_altitude_m' ({cfg.min_altitude_m}) is above "
                          f"'flight.start_altitude_m' ({cfg.start_altitude_m})")
    if cfg.crop_px < 16:
        raise ConfigError(f"key 'camera.crop_px' must be >= 16, got {cfg.crop_px}")


BUILTIN = resources.files("massol") / "data" / "configs"


def load_fly(name: str | Path, overrides: dict[str, Any] | None = None,
             guidance: dict[str, Any] | None = None) -> FlyConfig:
    """Read a fly scenario file or a built-in name (``fly_longmont``); ``overrides`` are top-level keys,
    ``guidance`` keys of ``[guidance]`` (checked as the file's)."""
    path = Path(name)
    if not path.exists():
        text = str(name)
        builtin = BUILTIN / (text if text.endswith(".toml") else text + ".toml")
        if not builtin.is_file():
            raise ConfigError(f"{name}: no such fly scenario file (built-in: fly_longmont)")
        path = Path(str(builtin))
    raw = read_toml(path, "fly scenario file", "docs/fly.md")
    raw.update({k: v for k, v in (overrides or {}).items() if v is not None})
    if guidance:
        section = raw.get("guidance", {})
        if not isinstance(section, dict):
            raise ConfigError("key 'guidance' must be a [guidance] section")
        raw["guidance"] = {**section, **guidance}
    return parse_fly(raw)
