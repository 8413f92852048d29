"""One typed configuration for the in-process simulator, the training pipeline and the ROS nodes.

Defaults are the paper's (``../shared/reference/paper.tex``); each carries its source.  Load a TOML
file with :func:`load_config`; an unknown key, a wrong type or an out-of-range value raises
:class:`ConfigError` naming the key path and the value.
"""
from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value is unknown, mistyped or out of range."""


def _f(default, source: str, lo=None, hi=None, choices=None, lo_open=False):
    return field(default=default, metadata=dict(source=source, lo=lo, hi=hi, choices=choices,
                                                lo_open=lo_open))


@dataclass(frozen=True)
class WorldConfig:
    size_m: float = _f(1024.0, "paper, Environment setup: square side 1024 m", lo=1.0, lo_open=True)
    resolution_m_per_px: float = _f(1.0, "paper, Environment setup: 1 m per pixel", lo=0.0, lo_open=True)

    @property
    def size_px(self) -> int:
        return int(round(self.size_m / self.resolution_m_per_px))


@dataclass(frozen=True)
class FieldsConfig:
    num_fields: int = _f(4, "paper, Experiments: M = 4 IDFs", lo=1, hi=64)
    gaussians_per_field: int = _f(8, "choice (paper silent): 4 x 8 = 32, the single-field training count", lo=1)
    sigma_min_m: float = _f(40.0, "paper, Environment setup: sigma in [40, 60]", lo=0.0, lo_open=True)
    sigma_max_m: float = _f(60.0, "paper, Environment setup: sigma in [40, 60]", lo=0.0, lo_open=True)
    truncation_sigmas: float = _f(3.0, "paper, Environment setup: limit of 3 standard deviations", lo=0.0,
                                  lo_open=True)
    scale_min: float = _f(0.05, "paper, Environment setup: scale factor in [0.05, 1.00]", lo=0.0)
    scale_max: float = _f(1.0, "paper, Environment setup: scale factor in [0.05, 1.00]", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class RobotsConfig:
    num_robots: int = _f(32, "paper, Experiments: 32 robots", lo=1, hi=1024)
    # In-process only (world_sim/position_noise.py); world_sim and the launcher refuse a non-zero value.
    position_noise_std_m: float = _f(0.0, "choice (issue 18, experiment 7, beyond the paper; the LPAC work claims "
                                     "robustness to it): std per axis of the Gaussian error of the positions the "
                                     "robots and their maps see, drawn afresh each step; 0 = exact positions "
                                     "(the paper's setting)", lo=0.0, hi=1e6)


@dataclass(frozen=True)
class SensingConfig:
    sensor_window_px: int = _f(64, "paper, Environment setup: 64 x 64 observation window", lo=2)
    local_map_px: int = _f(256, "paper, Perception: 256 x 256 local region", lo=2)
    cnn_map_px: int = _f(32, "paper, Perception: scaled down to 32 x 32", lo=1)
    fine_map_px: int = _f(0, "choice (issue 19, beyond the paper): side of a full-resolution crop around the robot "
                          "given to the CNN as two extra channels (importance, boundary), area-downsampled to "
                          "cnn_map_px; 0 = the paper's 4 channels", lo=0)


@dataclass(frozen=True)
class CommConfig:
    comm_radius_m: float = _f(256.0, "paper, Fig. comm_radius: 256 of the studied 192/256/320", lo=0.0,
                              lo_open=True)


@dataclass(frozen=True)
class DynamicsConfig:
    max_speed_m_per_s: float = _f(1.0, "paper, Environment setup: maximum speed 1 m/s", lo=0.0, lo_open=True)
    dt_s: float = _f(0.5, "paper, Fig. ablation caption: time steps of 0.5 s", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class EpisodeConfig:
    # hi: num_steps travels as uint32 (StepTick.num_steps); the seed as uint64 (WorldInfo.seed) and an
    # int64 ROS parameter, and seeds numpy's default_rng
    num_steps: int = _f(500, "paper, Fig. ablation caption: 500 time steps", lo=1, hi=2**32 - 1)
    seed: int = _f(0, "choice: environment seed", lo=0, hi=2**63 - 1)


@dataclass(frozen=True)
class DualConfig:
    formulation: str = _f("fair", "paper, eq. FMCP / CMCP", choices=("fair", "constrained"))
    period_steps: int = _f(25, "paper, Fig. ablation caption: dual updates every 25 steps", lo=1)
    # Slack is J_m / J_ref with J_ref = mean_m J_m(t=0), so eta is free of world size and units.
    step_size_fair: float = _f(0.5, "choice (paper silent): eta for the simplex-projected fair dual", lo=0.0)
    step_size_constrained: float = _f(1.0, "choice (paper silent): eta for the constrained dual", lo=0.0)
    constraint_mu: float = _f(0.5, "paper, Constrained Coverage: alpha_m ~ N(mu, 0.1), mu in 0.3..0.9", lo=0.0)
    constraint_std: float = _f(0.1, "paper, Constrained Coverage: alpha_m ~ N(mu, 0.1)", lo=0.0)
    objective_field: bool = _f(False, "paper, CMCP: phi_0 is optional (Experiments use phi_0 = 0)")


@dataclass(frozen=True)
class ModelConfig:
    cnn_layers: int = _f(3, "paper, Perception: three conv sequences", lo=1)
    cnn_channels: int = _f(32, "paper, Perception: 32 output channels", lo=1)
    cnn_kernel_px: int = _f(3, "paper, Perception: 3 x 3 kernel, stride 1, zero padding", lo=1)
    cnn_feature_dim: int = _f(32, "paper, Perception: 32-dimensional feature vector", lo=1)
    gnn_layers: int = _f(5, "paper, Communication: 5 graph convolution filters", lo=1)
    gnn_hops: int = _f(3, "paper, Communication: K = 3 hops", lo=0)
    gnn_hidden_dim: int = _f(512, "paper, Communication: 512 hidden units", lo=1)
    mlp_hidden_dim: int = _f(32, "paper, Action: two layers with 32 units", lo=1)
    mlp_layers: int = _f(2, "paper, Action: two layers", lo=1)


@dataclass(frozen=True)
class CvtConfig:
    """The CVT-family controllers: the clairvoyant expert (DAgger's labels) and the baselines C-CVT, D-CVT, SFCC."""
    # Where a robot's Voronoi cell has no importance mass (the paper is silent): stay = keep its
    # position (the cost's gradient there is zero: Lloyd's step); geometric_centroid = go to the
    # cell's area centroid (CoverageControl 1.3.1).  Measured by scripts/empty_cells.py on 20 fair
    # environments at 32 and at 64 robots (docs/lpac_diagnosis.md).
    expert_empty_cell_rule: str = _f("stay", "measured: geometric_centroid is no better an expert (final max cost "
                                     "x0.998 at 32 robots, x1.004 at 64), so the labels keep stay",
                                     choices=("stay", "geometric_centroid"))
    empty_cell_rule: str = _f("stay", "choice: the same rule as the expert (issue 19); geometric_centroid makes "
                              "the baselines stronger (C-CVT final max cost x0.889 at 32 robots, x0.955 at 64)",
                              choices=("stay", "geometric_centroid"))


@dataclass(frozen=True)
class RuntimeConfig:
    """How the ROS nodes run (not what the world is): stepping, timeouts, the GNN transport.

    Every node reads these as ROS parameters ``runtime.<key>`` (``--ros-args -p`` or
    ``--params-file``); the launcher's flags are thin overrides of the same keys."""
    lockstep: bool = _f(True, "choice: world_sim waits for every live robot's command (bit-exact runs)")
    rate_hz: float = _f(2.0, "paper, Fig. ablation caption: 0.5 s steps, so 2 Hz in real time", lo=0.0,
                        lo_open=True, hi=1000.0)
    max_rate_hz: float = _f(0.0, "choice: lockstep steps no faster than this; 0 = as fast as the robots answer",
                            lo=0.0, hi=1000.0)
    step_timeout_s: float = _f(20.0, "choice: a live robot silent this long in a step is marked dead", lo=0.0,
                               lo_open=True, hi=86400.0)
    first_step_timeout_s: float = _f(120.0, "choice: step 0 includes model warm-up and first subscriptions",
                                     lo=0.0, lo_open=True, hi=86400.0)
    round_timeout_s: float = _f(5.0, "choice: a quarter of step_timeout_s, so a robot gives up on a silent "
                                "peer before world_sim gives up on the robot", lo=0.0, lo_open=True, hi=86400.0)
    first_round_timeout_s: float = _f(120.0, "choice: a first round or an unmatched link waits for discovery",
                                      lo=0.0, lo_open=True, hi=86400.0)
    packet_timeout_s: float = _f(5.0, "choice: a GNN round waits this long for a packet, then goes on without "
                                 "that link (default: round_timeout_s)", lo=0.0, lo_open=True, hi=86400.0)
    renew_after_s: float = _f(10.0, "choice: a subscription still missing a writer the tick says is there is "
                              "re-created after this long, then after 3x, 7x, ... (doubling gaps, so a slow match "
                              "is not restarted over and over; a first step starts at 3x); 0 = never",
                              lo=0.0, hi=86400.0)
    gnn_silent_rounds: int = _f(2, "choice: a neighbour that missed this many exact-GNN rounds in a row is not "
                                "waited for in the step's later rounds, so a dead robot costs its neighbours "
                                "2 packet timeouts, not L x K (15 x 5 s would outlast the 20 s step timeout and "
                                "get them marked dead too); 0 = wait every round", lo=0, hi=1000)
    dual_wait_s: float = _f(5.0, "choice: a due dual update not received this long keeps the last weights",
                            lo=0.0, lo_open=True, hi=86400.0)
    start_timeout_s: float = _f(300.0, "choice: the launcher gives up when step 0 has not come by then",
                                lo=0.0, lo_open=True, hi=86400.0)
    gnn_mode: str = _f("exact", "paper, Communication: exact L x K rounds; delayed = one packet per step",
                       choices=("exact", "delayed"))
    gnn_loss: float = _f(0.0, "choice: injected GNN packet loss at the sender (tests, experiments)", lo=0.0,
                         hi=0.999999)
    loss_seed: int = _f(0, "choice: seed of the injected loss", lo=0, hi=2**63 - 1)
    cmd_vel_type: str = _f("twist_stamped", "pac-ws: TwistStamped cmd_vel; plain Twist for simple drivers",
                           choices=("twist_stamped", "twist"))
    external_robots: tuple = _f((), "choice: robots driven by their own driver on /<ns>/pose (real robots)")
    external_timeout_s: float = _f(2.0, "choice: an external robot whose driver is silent this long is dead",
                                   lo=0.0, lo_open=True, hi=86400.0)
    run_id: int = _f(0, "choice: the launch's random run identity; 0 = bound at the first valid WorldInfo",
                     lo=0, hi=2**63 - 1)
    subscription_lead_steps: int = _f(3, "choice (issue 16, measured): a robot subscribes to a peer's GNN topic "
                                      "this many steps of closing at full speed before the peer can be in range, "
                                      "so DDS has matched the pair (up to the GNN writers' 1 s heartbeat period, "
                                      "config/fastdds_loopback.xml) before its first packet is needed; 1 = the "
                                      "least that stays exact (docs/ros_stack.md, 'Subscription lead')", lo=1)
    beacon_mode: str = _f("cells", "choice: beacons on the topic of the sender's cell, heard by the 3 x 3 block "
                          "around it (world_sim/beacon_cells.py); all = one topic for every robot",
                          choices=("cells", "all"))
    packet_path: str = _f("lean", "measured (docs/ros_stack.md, 'The lean packet path'): GNN packets as raw CDR "
                          "(world_sim/wire.py) and every node spinning in the executor's own loop; typed = "
                          "generated message objects and one spin_once per callback, as before",
                          choices=("lean", "typed"))
    viz_rate_hz: float = _f(1.0, "choice: world_sim's latched RViz/Foxglove topics (/viz/*) at most this often; "
                            "0 = none", lo=0.0, hi=100.0)
    viz_cell_m: float = _f(8.0, "choice: cell side of the /viz OccupancyGrids (1024 m world: 128 x 128 cells)",
                           lo=0.0, lo_open=True, hi=1e6)
    node_services: bool = _f(True, "choice: every node offers ROS's parameter and type-description services and "
                             "logs to /rosout (ros2 param, ros2 service); false halves the endpoints discovery "
                             "exchanges (docs/ros_stack.md, 'Participants per host'); read from --config")
    record: bool = _f(False, "choice: a bag recorder writes every topic of the run to a rosbag2 (MCAP); world_sim "
                      "waits for it before step 0")
    record_max_mib: float = _f(4096.0, "choice: the bag stops growing past this size (later messages are "
                               "counted as bag_full)", lo=0.0, lo_open=True)

    def __post_init__(self):
        bad = [i for i in self.external_robots if not (isinstance(i, int) and not isinstance(i, bool)) or i < 0]
        if bad:
            raise ConfigError(f"config key 'runtime.external_robots' must be robot indices >= 0, got {bad!r}")
        if len(set(self.external_robots)) != len(self.external_robots):
            raise ConfigError(f"config key 'runtime.external_robots' repeats an index: "
                              f"{list(self.external_robots)}")


@dataclass(frozen=True)
class Config:
    world: WorldConfig = field(default_factory=WorldConfig)
    fields: FieldsConfig = field(default_factory=FieldsConfig)
    robots: RobotsConfig = field(default_factory=RobotsConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    dual: DualConfig = field(default_factory=DualConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    cvt: CvtConfig = field(default_factory=CvtConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def __post_init__(self):
        _check_cross(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **overrides: Any) -> "Config":
        """Copy with dotted-path overrides, e.g. ``cfg.replace(**{"robots.num_robots": 8})``."""
        data = self.to_dict()
        for path, value in overrides.items():
            section, _, key = path.partition(".")
            if section not in data or not key:
                raise ConfigError(f"unknown config key '{path}'")
            data[section][key] = value
        return config_from_dict(data)


def subscription_margin_m(cfg: Config) -> float:
    """How far beyond r_c a robot holds GNN subscriptions (and the beacon cells reach): lead steps of two
    robots closing at full speed (2 v_max dt each), so a peer beyond it cannot be in range sooner."""
    return cfg.runtime.subscription_lead_steps * 2.0 * cfg.dynamics.max_speed_m_per_s * cfg.dynamics.dt_s


def _type_ok(expected: type, value: Any) -> bool:
    if expected is bool:
        return isinstance(value, bool)
    if expected is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if expected is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if expected is tuple:
        return isinstance(value, (list, tuple)) and all(_type_ok(int, v) for v in value)
    return isinstance(value, expected)


def _build_section(cls, data: Mapping[str, Any], prefix: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"config section '{prefix}' must be a table, got {data!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ConfigError(f"unknown config key '{prefix}.{key}' (known: {', '.join(sorted(known))})")
    kwargs = {}
    types = {"float": float, "int": int, "bool": bool, "str": str, "tuple": tuple}
    for name, f in known.items():
        if name not in data:
            continue
        value, path = data[name], f"{prefix}.{name}"
        expected = types[f.type] if isinstance(f.type, str) else f.type
        if not _type_ok(expected, value):
            kind = "a finite float" if expected is float else expected.__name__
            raise ConfigError(f"config key '{path}' must be {kind}, got {value!r}")
        meta = f.metadata
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"config key '{path}' must be one of {meta['choices']}, got {value!r}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            op = ">" if meta.get("lo_open") else ">="
            raise ConfigError(f"config key '{path}' must be {op} {lo}, got {value!r}")
        if hi is not None and value > hi:
            raise ConfigError(f"config key '{path}' must be <= {hi}, got {value!r}")
        kwargs[name] = float(value) if expected is float else tuple(value) if expected is tuple else value
    return cls(**kwargs)


def _check_cross(cfg: Config) -> None:
    """Constraints between keys, reported with the key that breaks them."""
    f, s, w = cfg.fields, cfg.sensing, cfg.world
    if f.sigma_min_m > f.sigma_max_m:
        raise ConfigError(f"config key 'fields.sigma_min_m' ({f.sigma_min_m}) exceeds 'fields.sigma_max_m' "
                          f"({f.sigma_max_m})")
    if f.scale_min > f.scale_max:
        raise ConfigError(f"config key 'fields.scale_min' ({f.scale_min}) exceeds 'fields.scale_max' "
                          f"({f.scale_max})")
    if abs(w.size_m / w.resolution_m_per_px - w.size_px) > 1e-9:
        raise ConfigError(f"config key 'world.size_m' ({w.size_m}) is not a whole number of pixels at "
                          f"'world.resolution_m_per_px' = {w.resolution_m_per_px}")
    if s.local_map_px % s.cnn_map_px:
        raise ConfigError(f"config key 'sensing.local_map_px' ({s.local_map_px}) must be a multiple of "
                          f"'sensing.cnn_map_px' ({s.cnn_map_px}) for area downsampling")
    if cfg.runtime.max_rate_hz and not cfg.runtime.lockstep:
        raise ConfigError(f"config key 'runtime.max_rate_hz' ({cfg.runtime.max_rate_hz}) caps lockstep stepping; "
                          f"with 'runtime.lockstep' false the rate is 'runtime.rate_hz'")
    bad = [i for i in cfg.runtime.external_robots if i >= cfg.robots.num_robots]
    if bad:
        raise ConfigError(f"config key 'runtime.external_robots' ({bad}) not in 0..{cfg.robots.num_robots - 1}")
    if s.fine_map_px and (s.fine_map_px % s.cnn_map_px or s.fine_map_px > s.local_map_px or s.fine_map_px % 2):
        raise ConfigError(f"config key 'sensing.fine_map_px' ({s.fine_map_px}) must be 0 or a multiple of "
                          f"'sensing.cnn_map_px' ({s.cnn_map_px}) that is even (a robot-centred crop) and at most "
                          f"'sensing.local_map_px' ({s.local_map_px})")
    if s.sensor_window_px % 2 or s.local_map_px % 2:
        raise ConfigError(f"config keys 'sensing.sensor_window_px' ({s.sensor_window_px}) and "
                          f"'sensing.local_map_px' ({s.local_map_px}) must be even (robot-centred windows)")


_SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}


def config_from_dict(data: Mapping[str, Any]) -> Config:
    if not isinstance(data, Mapping):
        raise ConfigError(f"config must be a table, got {data!r}")
    sections = {}
    for key, value in data.items():
        if key not in _SECTIONS:
            raise ConfigError(f"unknown config section '{key}' (known: {', '.join(_SECTIONS)})")
        cls = globals()[_SECTIONS[key]] if isinstance(_SECTIONS[key], str) else _SECTIONS[key]
        sections[key] = _build_section(cls, value, key)
    return Config(**sections)


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Load a TOML config (defaults when ``path`` is None), then apply dotted-path overrides."""
    cfg = config_from_dict({} if path is None else read_toml(path))
    return cfg.replace(**overrides) if overrides else cfg


def read_toml(path: str | Path) -> dict:
    """The tables of a TOML file; a missing, unreadable, binary or non-UTF-8 file is a ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"config file '{path}' is unreadable: {exc.strerror}") from None
    if b"\0" in raw:
        raise ConfigError(f"config file '{path}' is binary, not a TOML text file")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}' is not valid TOML: {exc}") from None


def dump_toml(cfg: Config) -> str:
    """Serialise a config to TOML (tomllib reads it back to an equal Config)."""
    lines = []
    for section, values in cfg.to_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            if isinstance(value, bool):
                text = "true" if value else "false"
            elif isinstance(value, str):
                text = json.dumps(value)
            elif isinstance(value, (list, tuple)):
                text = "[" + ", ".join(repr(v) for v in value) + "]"
            else:
                text = repr(value)
            lines.append(f"{key} = {text}")
        lines.append("")
    return "\n".join(lines)


# -- the schema as flat "section.key" values: what the nodes declare as ROS parameters ----------
@dataclass(frozen=True)
class KeySpec:
    name: str              # "section.key"
    type: type             # float, int, bool, str or tuple (of ints)
    default: Any
    source: str
    lo: Any = None
    hi: Any = None
    lo_open: bool = False
    choices: tuple | None = None


def key_specs() -> list[KeySpec]:
    """Every config key with its type, default, source and range, in schema order."""
    types = {"float": float, "int": int, "bool": bool, "str": str, "tuple": tuple}
    out = []
    for sec in dataclasses.fields(Config):
        cls = globals()[sec.type] if isinstance(sec.type, str) else sec.type
        for f in dataclasses.fields(cls):
            m = f.metadata
            out.append(KeySpec(f"{sec.name}.{f.name}", types[f.type] if isinstance(f.type, str) else f.type,
                               f.default, m.get("source", ""), m.get("lo"), m.get("hi"), bool(m.get("lo_open")),
                               m.get("choices")))
    return out


def flatten(cfg: Config) -> dict[str, Any]:
    """{"section.key": value} for every key (tuples as lists), the layout of a ROS params file."""
    return {f"{sec}.{k}": (list(v) if isinstance(v, tuple) else v)
            for sec, values in cfg.to_dict().items() for k, v in values.items()}


def config_from_flat(flat: Mapping[str, Any]) -> Config:
    """Inverse of :func:`flatten`, checked like a TOML file (unknown keys, types, ranges)."""
    data: dict = {}
    for path, value in flat.items():
        section, _, key = str(path).partition(".")
        if not key:
            raise ConfigError(f"unknown config key '{path}'")
        data.setdefault(section, {})[key] = value
    return config_from_dict(data)
