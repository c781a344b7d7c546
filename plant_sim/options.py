"""What a plant process is configured with, and the pure plant model built from it.

``PlantOptions`` is the one description of a plant: the node (``snpid.plant_sim.node``) and the
in-process harness (``snpid.cli.harness``) both build their :class:`~snpid.plant_sim.youbot.YoubotPlant`
through :func:`build_plant`, so a lockstep run over Zenoh and an in-process run start from
identical objects. No Zenoh here: the in-process path imports this module, never the shell.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from snpid.protocol.keys import DEFAULT_ROBOT, check_robot_id
from snpid.protocol.robot import PRESETS, Geometry, geometry as geometry_preset
from snpid.protocol.session import DEFAULT_PORT, LOOPBACK, SessionConfig, endpoint

from .latency import LatencyModel, parse_duration
from .youbot import YoubotPlant

MODES = ("realtime", "lockstep")
LOG_LEVELS = ("debug", "info", "warning", "error")


@dataclass(frozen=True)
class PlantOptions:
    """Everything a plant process is configured with. Validated on construction (ValueError).

    Durations are seconds; ``watchdog`` 0 (or None, stored as 0) disables the watchdog;
    ``odom_noise`` is the sigma of the x/y noise (m) and, unless
    ``odom_noise_theta`` is given, of theta (rad); ``wheel_limit`` None keeps the
    preset's limit (``math.inf`` for none).
    """

    robot: str = DEFAULT_ROBOT
    port: int = DEFAULT_PORT
    host: str = LOOPBACK
    zenoh_config: Path | None = None
    geometry: str = "youbot"
    wheel_limit: float | None = None
    motor_lag: float = 0.0
    odom_noise: float = 0.0
    odom_noise_theta: float | None = None
    quantize_rpm: bool = False
    encoder_ticks: bool = False
    watchdog: float | None = 0.2
    odom_rate: float = 20.0
    cmd_latency: LatencyModel = field(default_factory=LatencyModel)
    odom_latency: LatencyModel = field(default_factory=LatencyModel)
    seed: int = 0
    mode: str = "realtime"
    log_level: str = "info"
    status_out: Path | None = None
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        check_robot_id(self.robot)
        endpoint(self.port, self.host)  # validates the port
        if self.geometry not in PRESETS:
            raise ValueError(f"unknown geometry preset {self.geometry!r}; choose one of {', '.join(PRESETS)}")
        if self.wheel_limit is not None and (isinstance(self.wheel_limit, bool) or not (self.wheel_limit > 0.0)):
            raise ValueError(f"wheel limit must be > 0 rad/s (or inf), got {self.wheel_limit!r}")
        for name in ("motor_lag", "odom_noise"):
            _nonneg(name, getattr(self, name))
        if self.odom_noise_theta is not None:
            _nonneg("odom_noise_theta", self.odom_noise_theta)
        if self.watchdog is None:  # one spelling of "disabled"
            object.__setattr__(self, "watchdog", 0.0)
        else:
            if isinstance(self.watchdog, bool) or not isinstance(self.watchdog, (int, float)) or math.isnan(self.watchdog) or self.watchdog < 0.0:
                raise ValueError(f"watchdog must be >= 0 s (0 disables it), got {self.watchdog!r}")
        if isinstance(self.odom_rate, bool) or not isinstance(self.odom_rate, (int, float)) or not (math.isfinite(self.odom_rate) and self.odom_rate > 0.0):
            raise ValueError(f"odometry rate must be a finite number > 0 Hz, got {self.odom_rate!r}")
        for name in ("cmd_latency", "odom_latency"):
            if not isinstance(getattr(self, name), LatencyModel):
                raise ValueError(f"{name} must be a LatencyModel, got {type(getattr(self, name)).__name__}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.log_level not in LOG_LEVELS:
            raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {self.log_level!r}")

    def replace(self, **changes: Any) -> "PlantOptions":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def resolved_geometry(self) -> Geometry:
        """The geometry preset with the wheel limit override applied."""
        g = geometry_preset(self.geometry)
        return g if self.wheel_limit is None else g.with_limit(float(self.wheel_limit))

    @property
    def odom_period(self) -> float:
        return 1.0 / self.odom_rate

    def session_config(self) -> SessionConfig:
        return SessionConfig.plant(self.port, self.host, self.zenoh_config)

    def to_dict(self) -> dict[str, Any]:
        """Plain types (JSON/msgpack), inf as None."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["cmd_latency"] = self.cmd_latency.to_dict()
        d["odom_latency"] = self.odom_latency.to_dict()
        for k in ("zenoh_config", "status_out"):
            d[k] = None if d[k] is None else str(d[k])
        if d["wheel_limit"] is not None and math.isinf(d["wheel_limit"]):
            d["wheel_limit"] = "inf"
        return d

    def to_argv(self) -> list[str]:
        """Command-line flags for ``python -m snpid.plant_sim`` that parse back to exactly these options."""
        argv = ["--robot", self.robot, "--port", str(self.port), "--host", self.host, "--geometry", self.geometry]
        if self.zenoh_config is not None:
            argv += ["--zenoh-config", str(self.zenoh_config)]
        if self.wheel_limit is not None:
            argv += ["--wheel-limit", repr(float(self.wheel_limit))]
        argv += ["--motor-lag", _secs(self.motor_lag)]
        noise = repr(float(self.odom_noise)) + ("" if self.odom_noise_theta is None else "," + repr(float(self.odom_noise_theta)))
        argv += ["--odom-noise", noise]
        if self.quantize_rpm:
            argv.append("--quantize-rpm")
        if self.encoder_ticks:
            argv.append("--encoder-ticks")
        argv += ["--watchdog", _secs(self.watchdog), "--odom-rate", repr(float(self.odom_rate))]
        argv += ["--cmd-impairment", format_impairment(self.cmd_latency), "--odom-impairment", format_impairment(self.odom_latency)]
        argv += ["--seed", str(self.seed), "--mode", self.mode, "--log-level", self.log_level]
        if self.status_out is not None:
            argv += ["--status-out", str(self.status_out)]
        if tuple(self.initial_pose) != (0.0, 0.0, 0.0):
            argv += ["--initial-pose", ",".join(repr(float(v)) for v in self.initial_pose)]
        return argv


def _nonneg(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name.replace('_', ' ')} must be a finite number >= 0, got {value!r}")


def _secs(x: float) -> str:
    return f"{float(x)!r}s"


# ----------------------------------------------------------------------------- impairment specs
_DURATION_FIELDS = ("delay", "jitter")
_SPEC_ALIASES = {"dist": "jitter_dist", "p_enter": "burst_p_enter", "p_exit": "burst_p_exit", "burst_enter": "burst_p_enter", "burst_exit": "burst_p_exit", "shape": "pareto_shape"}


def format_impairment(model: LatencyModel) -> str:
    """``delay=0.05s,jitter=...`` — every field, exact (see :func:`parse_impairment`)."""
    parts = []
    for f in dataclasses.fields(model):
        v = getattr(model, f.name)
        if f.name in _DURATION_FIELDS:
            parts.append(f"{f.name}={_secs(v)}")
        elif isinstance(v, bool):
            parts.append(f"{f.name}={'true' if v else 'false'}")
        elif isinstance(v, str):
            parts.append(f"{f.name}={v}")
        else:
            parts.append(f"{f.name}={float(v)!r}")
    return ",".join(parts)


def parse_impairment(text: str, base: LatencyModel | None = None) -> LatencyModel:
    """A ``key=value,...`` latency spec on top of ``base``: keys are LatencyModel fields
    (aliases ``dist``, ``p_enter``, ``p_exit``, ``shape``); ``delay``/``jitter`` take durations
    (bare number = ms); ``reorder`` true/false. Raises ValueError naming the bad item."""
    values = (base or LatencyModel()).to_dict()
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, raw = item.partition("=")
        key = _SPEC_ALIASES.get(key.strip(), key.strip())
        raw = raw.strip()
        if not sep or key not in values:
            raise ValueError(f"invalid impairment item {item!r}: expected KEY=VALUE with KEY one of {', '.join(values)}")
        if key in _DURATION_FIELDS:
            values[key] = parse_duration(raw)
        elif key == "jitter_dist":
            values[key] = raw
        elif key == "reorder":
            if raw.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(f"invalid impairment item {item!r}: reorder must be true or false")
            values[key] = raw.lower() in ("true", "1", "yes")
        else:
            try:
                values[key] = float(raw)
            except ValueError:
                raise ValueError(f"invalid impairment item {item!r}: {raw!r} is not a number") from None
    return LatencyModel(**values)


# ----------------------------------------------------------------------------- the model
def build_plant(options: PlantOptions, t0: float = 0.0) -> YoubotPlant:
    """The pure plant model for these options (what both the node and the in-process harness run)."""
    theta = options.odom_noise if options.odom_noise_theta is None else options.odom_noise_theta
    return YoubotPlant(
        options.resolved_geometry(),
        motor_lag=options.motor_lag,
        odom_noise_xy=options.odom_noise,
        odom_noise_theta=theta,
        quantize_rpm=options.quantize_rpm,
        encoder_ticks=options.encoder_ticks,
        watchdog=options.watchdog,
        odom_period=options.odom_period,
        initial_pose=tuple(options.initial_pose),
        cmd_latency=options.cmd_latency,
        odom_latency=options.odom_latency,
        seed=options.seed,
        t0=t0,
    )
