"""What a controller run is made of, and how the control loop is built from it.

``ControllerOptions`` is the one description of the controller side of a run.
The controller process, the in-process harness and the sweep all build their
``ControlLoop`` through :func:`build_loop`, so a lockstep run over Zenoh and an
in-process run start from identical objects.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from snpid.protocol.keys import DEFAULT_ROBOT, check_robot_id
from snpid.protocol.robot import MecanumKinematics, geometry as geometry_preset
from snpid.service.controllers import CONTROLLERS, make_controllers
from snpid.protocol.samples import memory_columns
from snpid.service.loop import ColumnFactory, ControlLoop, LoopConfig
from snpid.service.scenarios import Scenario, get_scenario

MODES = ("realtime", "lockstep", "inprocess")
# The longest run accepted. Memory does not grow with a run (its samples spill to a temporary
# file, ~90 B a tick, plus 16 B a tick of applied delays in process), so the bound is the disk
# and patience: 1e6 s (11.6 days, 20 million ticks at 20 Hz, ~2 GB of temporary samples).
MAX_DURATION = 1e6  # s
MAX_TICKS = 20_000_000


@dataclass
class ControllerOptions:
    """The controller side of a run.

    Parameters
    ----------
    scenario : str
        Registry name or a ``t,x,y,theta`` CSV path.
    controller : str
        ``ekf-snpid``, ``pid``, ``pid-aw``, ``bp-pidnn`` or ``hr-pidnn``.
    params : dict
        Controller parameter overrides (on top of the scenario's).
    seed : int
        Seeds the adaptive controllers' initial weights.
    duration, period : float or None
        Override the scenario's (s).
    geometry : str or None
        Override the scenario's geometry preset (the controller's J(theta)).
    stale_after, predictor, predict_delay
        See :class:`snpid.service.loop.LoopConfig`.
    mode : str
        ``realtime``, ``lockstep`` or ``inprocess``.
    robot, port, host, listen_port, zenoh_config
        Where the plant is (see ``snpid.protocol.session``).
    startup_timeout : float
        Seconds to wait for the plant and its first odometry.
    plant_timeout : float
        No odometry for this long (s, real time) and the plant is declared lost.
    series : bool
        Put the tracking samples (time and pose) into the results.
    """

    scenario: str = "sinusoid"
    controller: str = "ekf-snpid"
    params: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    duration: float | None = None
    period: float | None = None
    geometry: str | None = None
    stale_after: float = 0.5
    predictor: bool = False
    predict_delay: float | None = None
    mode: str = "realtime"
    robot: str = DEFAULT_ROBOT
    port: int = 7447
    host: str = "127.0.0.1"
    listen_port: int | None = None
    zenoh_config: str | None = None
    startup_timeout: float = 10.0
    plant_timeout: float = 1.0
    series: bool = False

    def validate(self) -> "ControllerOptions":
        """Raise ValueError naming the first bad value."""
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; choose one of {', '.join(CONTROLLERS)}")
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        for name in ("duration", "period", "predict_delay"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0 and (value > 0 or name == "predict_delay")):
                raise ValueError(f"--{name.replace('_', '-')} must be a positive number of seconds, got {value}")
        for name in ("stale_after", "startup_timeout", "plant_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be > 0 seconds, got {value}")
        check_robot_id(self.robot)
        if not (0 < self.port < 65536):
            raise ValueError(f"--port must be 1-65535, got {self.port}")
        if self.listen_port is not None and not (isinstance(self.listen_port, int) and 0 < self.listen_port < 65536):
            raise ValueError(f"--listen-port must be 1-65535, got {self.listen_port}")
        check_run_length(self.resolved_scenario())  # raises for an unknown name or a bad CSV, or a run too long
        if self.geometry is not None:
            geometry_preset(self.geometry)
        self._check_params()
        return self

    def _check_params(self) -> None:
        """Build the controllers once, so a bad parameter is an error here, naming it, not later in a process."""
        try:
            make_controllers(self.controller, self.controller_params(), seed=self.seed)
        except (ValueError, TypeError) as exc:
            culprit = ""
            for key, value in self.params.items():  # name the offending --param if one alone fails
                try:
                    make_controllers(self.controller, {**CONTROLLERS[self.controller].defaults, **self.resolved_scenario().params_for(self.controller, {key: value})}, seed=self.seed)
                except (ValueError, TypeError):
                    culprit = f" {key}={json.dumps(value)}"
                    break
            raise ValueError(f"--param{culprit}: {exc}") from None

    def resolved_scenario(self) -> Scenario:
        """The scenario with this run's duration/period/geometry overrides."""
        return get_scenario(self.scenario).with_overrides(duration=self.duration, period=self.period, geometry=self.geometry)

    def controller_params(self) -> dict[str, Any]:
        """Every parameter as the controllers use it: registry defaults, then the scenario's, then this run's overrides."""
        scenario = self.resolved_scenario()
        params = {**CONTROLLERS[self.controller].defaults, **scenario.params_for(self.controller, self.params)}
        if "period" in params and "period" not in self.params:  # pid-aw's discrete back-calculation needs T
            params["period"] = scenario.period
        return params

    def loop_config(self, record_states: bool = True) -> LoopConfig:
        return LoopConfig(
            period=self.resolved_scenario().period,
            stale_after=self.stale_after,
            predictor=self.predictor,
            predict_delay=self.predict_delay,
            record_states=record_states,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_argv(self) -> list[str]:
        """``snpid controller`` arguments that rebuild these options (port and outputs excluded).

        Seconds are written as ``repr`` of the float with no unit, so the child
        parses back exactly the same number.
        """
        argv = [self.scenario, "--controller", self.controller, "--mode", self.mode, "--seed", str(self.seed), "--robot", self.robot, "--host", self.host]
        if self.duration is not None:
            argv += ["--duration", repr(float(self.duration))]
        for key, value in sorted(self.params.items()):
            argv += ["--param", f"{key}={json.dumps(value)}"]
        if self.geometry is not None:
            argv += ["--geometry", self.geometry]
        argv += ["--stale-after", repr(float(self.stale_after)), "--predictor" if self.predictor else "--no-predictor"]
        if self.predict_delay is not None:
            argv += ["--predict-delay", repr(float(self.predict_delay))]
        argv += ["--startup-timeout", repr(float(self.startup_timeout)), "--plant-timeout", repr(float(self.plant_timeout))]
        if self.listen_port is not None:
            argv += ["--listen-port", str(self.listen_port)]
        if self.zenoh_config:
            argv += ["--zenoh-config", self.zenoh_config]
        if self.series:
            argv += ["--series"]
        return argv

    def params_json(self) -> str:
        return json.dumps(self.params, sort_keys=True)


def check_run_length(scenario: Scenario) -> Scenario:
    """Raise ValueError (one line) if a run of ``scenario`` is longer than :data:`MAX_DURATION` or :data:`MAX_TICKS`."""
    if not scenario.duration <= MAX_DURATION:
        raise ValueError(f"--duration {scenario.duration:g} s is longer than the longest run accepted, {MAX_DURATION:g} s (11.6 days)")
    if scenario.steps > MAX_TICKS:
        raise ValueError(f"--duration {scenario.duration:g} s at T = {scenario.period:g} s is {scenario.steps:,} ticks, more than the {MAX_TICKS:,} a run may have")
    return scenario


def build_loop(options: ControllerOptions, t_start: float = 0.0, record_states: bool = True, columns: ColumnFactory = memory_columns) -> tuple[ControlLoop, Scenario]:
    """The control loop for ``options``, and the resolved scenario (``record_states``: see LoopConfig; ``columns``: see ControlLoop)."""
    scenario = options.resolved_scenario()
    controllers = make_controllers(options.controller, options.controller_params(), seed=options.seed)
    kinematics = MecanumKinematics(geometry_preset(scenario.geometry))
    loop = ControlLoop(scenario.trajectory, controllers, kinematics, options.loop_config(record_states), t_start=t_start, u_limit=scenario.u_limit, columns=columns)
    return loop, scenario


def scenario_summary(scenario: Scenario) -> dict[str, Any]:
    """The ``scenario`` block of the results."""
    return {
        "name": scenario.name,
        "source": scenario.source,
        "description": scenario.description,
        "duration": scenario.duration,
        "period": scenario.period,
        "steps": scenario.steps,
        "geometry": scenario.geometry,
        "u_limit": scenario.u_limit,
    }


def loop_summary(options: ControllerOptions) -> dict[str, Any]:
    """The ``loop`` block of the results."""
    cfg = options.loop_config()
    return {"period": cfg.period, "stale_after": cfg.stale_after, "predictor": cfg.predictor, "predict_delay": cfg.predict_delay, "wrap_theta": cfg.wrap_theta}


def loop_results(
    options: ControllerOptions,
    loop: ControlLoop,
    scenario: Scenario,
    *,
    latency: dict[str, Any] | None,
    plant_status: dict[str, Any] | None,
    timing: dict[str, Any],
    counters: dict[str, Any] | None = None,
    status: str = "ok",
    reason: str | None = None,
    series: bool = False,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The results object of a run from its loop, in any mode (schema ``snpid.results``)."""
    from snpid.service.results import build_results

    all_timing = loop.timing()
    all_timing.update(timing)
    ctrl_counters = dict(loop.counters)
    ctrl_counters.update(counters or {})
    plant_status = plant_status or {}
    if latency is None:  # the injected models, as the plant reports them
        params = plant_status.get("params", {})
        latency = {"command": params.get("cmd_latency"), "odometry": params.get("odom_latency")}
    return build_results(
        mode=options.mode,
        scenario=scenario_summary(scenario),
        controller={"name": options.controller, "seed": options.seed, "params": options.controller_params()},
        loop=loop_summary(options),
        latency=latency,
        metrics=loop.metrics(),
        timing=all_timing,
        counters={"controller": ctrl_counters, "plant": plant_status.get("counters", {"unavailable": True})},
        applied_delays=plant_status.get("latency", {}),
        status=status,
        reason=reason,
        series=loop.series() if (series or options.series) else None,
        extra=extra,
    )
