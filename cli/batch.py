"""The batch harness: N in-process runs as arrays, the sweep's fast engine.

``snpid.cli.harness.simulate`` composes one ``ControlLoop`` and one
``YoubotPlant`` on the lockstep schedule; :func:`run_batch_cells` composes their
vectorised twins for N cells (``snpid.service.batch`` and
``snpid.plant_sim.batch``) on the same schedule: tick k of every cell, then the
plant of every cell to ``(k + 1) * period``. Each cell is described exactly as
an in-process run is, by a ``(ControllerOptions, PlantOptions)`` pair, and gives
the same results: with the same elementary functions the trajectories are
bit-identical (``snpid.protocol.arrays.use_libm``); with numpy's SIMD functions
they differ by what one-ulp differences of exp/sin/cos/log/pow become in closed
loop (measured <= 1e-12 on the paper's scenarios; the sweep's cross-check
tolerance is 1e-9 relative). ``tests/test_batch_latency.py`` checks every
controller it vectorises and every impairment feature, with hypothesis over specs.

What a batch holds: one scenario (trajectory, duration, period, geometry), one
controller family (and one ``backcalc`` for EKF-SNPID), one predictor setting,
one plant geometry, watchdog and initial pose; every cell its own parameters,
seed, latency models (each direction), stale threshold and odometry noise.
:func:`batch_key` says which cells may share a batch; :func:`unsupported` why a
cell cannot run here (the sweep runs those on the scalar engine).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from snpid.protocol.stats import distribution

from snpid.cli.harness import plant_options_for
from snpid.plant_sim.batch import BatchPlant, plant_schedule
from snpid.plant_sim.batch import unsupported as plant_unsupported
from snpid.plant_sim.options import PlantOptions
from snpid.protocol.robot import MecanumKinematics, geometry as geometry_preset
from snpid.service.batch import BATCH_CONTROLLERS, BatchLoop, loop_schedule, make_batch_controller
from snpid.service.controllers import AXES, EKF_VARIANTS, make_controllers
from snpid.service.metrics import diverged
from snpid.service.options import ControllerOptions
from snpid.service.results import verdict
from snpid.service.scenarios import Scenario, get_scenario

CellSpec = tuple[ControllerOptions, PlantOptions]


def unsupported(copts: ControllerOptions, popts: PlantOptions | None = None) -> str | None:
    """Why the batch engine cannot run this cell (None: it can, and equals ``simulate``)."""
    if copts.controller not in BATCH_CONTROLLERS:
        return f"{copts.controller} has no vectorised law (batch: {', '.join(BATCH_CONTROLLERS)})"
    popts = plant_options_for(copts, popts)
    scn = copts.resolved_scenario()
    return plant_unsupported(motor_lag=popts.motor_lag, quantize_rpm=popts.quantize_rpm, encoder_ticks=popts.encoder_ticks, odom_period=popts.odom_period, period=scn.period)


def batch_key(copts: ControllerOptions, popts: PlantOptions | None = None, params: Mapping[str, Any] | None = None) -> tuple:
    """Cells with equal keys can run in one batch (``params``: ``copts.controller_params()`` if known)."""
    popts = plant_options_for(copts, popts)
    scn = copts.resolved_scenario()
    params = copts.controller_params() if params is None else params
    backcalc = None
    if copts.controller == "ekf-snpid":  # the batch law branches on it: one per batch
        backcalc = params.get("backcalc") or EKF_VARIANTS[params.get("variant", "paper")]["backcalc"]
    return (copts.scenario, scn.duration, scn.period, scn.geometry, copts.controller, backcalc, copts.predictor, popts.geometry, popts.wheel_limit, popts.watchdog, tuple(popts.initial_pose))


@dataclass
class BatchRun:
    """What :func:`run_batch_cells` leaves: per-cell results and, if recorded, the trajectories."""

    results: list[dict[str, Any]]
    wall: float
    steps: int
    errors: np.ndarray | None = None  # (steps, 3, N) the errors the controllers saw (0 on stale ticks)
    poses: np.ndarray | None = None  # (steps, 3, N) the pose they used
    commands: np.ndarray | None = None  # (steps, 3, N)
    wheels: np.ndarray | None = None  # (steps, 4, N) sent
    true_poses: np.ndarray | None = None  # (steps + 1, 3, N)
    guards: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def run_batch_cells(cells: Sequence[CellSpec], *, record: bool = False, true_pose: bool = False) -> BatchRun:
    """Run every cell (``(ControllerOptions, PlantOptions)``, all with one :func:`batch_key`) at once."""
    if not cells:
        raise ValueError("run_batch_cells: no cells")
    t0 = time.perf_counter()
    copts = [c for c, _ in cells]
    popts = [plant_options_for(c, p) for c, p in cells]
    built = _controllers(copts)  # validates each distinct parameter set once
    keys = {batch_key(c, p, built[i][1]) for i, (c, p) in enumerate(zip(copts, popts))}
    if len(keys) != 1:
        raise ValueError(f"run_batch_cells: the cells need {len(keys)} batches (batch_key differs), not one")
    for c, p in zip(copts, popts):
        why = unsupported(c, p)
        if why:
            raise NotImplementedError(f"batch engine: {why}")
    scn = copts[0].resolved_scenario()
    steps, period = scn.steps, scn.period
    name = copts[0].controller
    predictor = copts[0].predictor
    n = len(cells)
    # the controllers, as build_loop makes them: read back into the batch law
    ctrl = make_batch_controller(name, [b[0] for b in built])
    kin = MecanumKinematics(geometry_preset(scn.geometry))
    p0 = popts[0]
    schedules = plant_schedule([p.cmd_latency for p in popts], [p.odom_latency for p in popts], [p.seed for p in popts], steps, period, p0.watchdog)
    plant = BatchPlant(
        p0.resolved_geometry(), schedules, steps, period,
        initial_pose=p0.initial_pose,
        odom_noise_xy=[p.odom_noise for p in popts],
        odom_noise_theta=[p.odom_noise if p.odom_noise_theta is None else p.odom_noise_theta for p in popts],
        seeds=[p.seed for p in popts], keep_wheels=predictor, true_pose=true_pose,
    )
    loops = [loop_schedule(s.odom_sample, s.odom_tick, s.sampled, s.ack, s.applied, steps, period, c.stale_after, c.predictor, c.predict_delay) for s, c in zip(schedules, copts)]
    sampled = np.stack([s.sampled for s in schedules])
    acks = np.stack([s.ack for s in schedules])
    loop = BatchLoop(scn.trajectory, period, steps, kin, ctrl, loops, sampled, acks, predictor=predictor, record=record)
    wheels_sent = np.zeros((steps, 4, n))
    true = np.empty((steps + 1, 3, n)) if true_pose else None
    if true is not None:
        true[0] = plant.true
    for k in range(steps):
        wheels_sent[k] = loop.tick(k, plant.sample_pose, plant.sample_wheels, wheels_sent)
        plant.advance(k, wheels_sent)
        if true is not None:
            true[k + 1] = plant.true
    results = []
    parts = loop.results(plant.sample_pose)
    for i, (c, p) in enumerate(zip(copts, popts)):
        part = parts[i]
        s = schedules[i]
        applied = {
            "cmd": {"sent": steps, "lost": s.cmd_lost, "delivered": int(s.cmd_delays.size), "delay": fast_delay_summary(s.cmd_delays)},
            "odom": {"sent": steps + 1, "lost": s.odom_lost, "delivered": int(s.odom_delays.size), "delay": fast_delay_summary(s.odom_delays)},
        }
        reason = verdict(part["metrics"], part["counters"], part["timing"], period)  # the rule every engine's ok obeys
        part["metrics"]["diverged"] = diverged(part["metrics"])
        results.append(_plain({
            "status": "ok" if reason is None else "failed", "reason": reason, "mode": "batch",
            "controller": {"name": c.controller, "seed": c.seed, "params": built[i][1]},
            "metrics": part["metrics"], "timing": part["timing"], "applied_delays": applied,
            "counters": {"controller": part["counters"], "plant": {"timeouts": s.timeouts, "dropped": s.cmd_lost, "odom_dropped": s.odom_lost}},
        }))
    wall = time.perf_counter() - t0
    run = BatchRun(results, wall, steps, guards=getattr(ctrl, "guards", None))
    if record:
        run.errors, run.poses, run.commands, run.wheels = loop.errors, loop.poses, loop.tick_u, wheels_sent
    run.true_poses = true
    return run


def _controllers(copts: Sequence[ControllerOptions]) -> list[tuple[tuple, dict[str, Any]]]:
    """Each cell's scalar (x, y, theta) controllers and resolved parameters, as ``build_loop`` makes them.

    Built once per distinct (parameters, seed): cells that differ only in their network share them
    (the batch law copies what it needs; the scalar objects are never stepped).
    """
    by_params: dict[str, tuple[dict[str, Any], ControllerOptions]] = {}
    cache: dict[tuple[str, int], tuple] = {}
    out = []
    for c in copts:
        pkey = json.dumps([c.scenario, c.controller, c.duration, c.period, c.geometry, c.params], sort_keys=True, default=repr)
        if pkey not in by_params:
            c.validate()
            by_params[pkey] = (c.controller_params(), c)
        params = by_params[pkey][0]
        key = (pkey, int(c.seed))
        if key not in cache:
            cache[key] = make_controllers(c.controller, params, seed=c.seed)
        out.append((cache[key], params))
    return out


def _plain(obj: Any) -> Any:
    """JSON-safe plain types (NaN and inf as None), for the few types a batch result holds."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    return obj


def fast_delay_summary(delays: np.ndarray) -> dict[str, float | int | None]:
    """The plant's applied-delay summary (``DeliveryQueue.stats()["delay"]``) of an array, without a Python loop per value."""
    return {"count": int(delays.size), **distribution(delays)}


# ----------------------------------------------------------------------------- the zero-latency API
@dataclass
class BatchResult:
    """What :func:`simulate_batch` returns. Cell ``i`` ran ``params[param_index[i]]`` with ``seeds[i]``.

    ``metrics[name][axis]`` is an (N,) array of ``snpid.service.metrics.tracking_metrics``; with
    ``record`` the (steps, 3, N) ``errors``, ``poses``, ``commands`` and (steps, 4, N) ``wheels``;
    with ``true_pose`` the (steps + 1, 3, N) ``true_poses``.
    """

    scenario: Scenario
    controller: str
    params: list[dict[str, Any]]
    seeds: np.ndarray
    param_index: np.ndarray
    t: np.ndarray
    metrics: dict[str, dict[str, np.ndarray]]
    results: list[dict[str, Any]]
    wall: float
    errors: np.ndarray | None = None
    poses: np.ndarray | None = None
    commands: np.ndarray | None = None
    wheels: np.ndarray | None = None
    true_poses: np.ndarray | None = None
    guards: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.seeds.size)

    @property
    def axis_steps(self) -> int:
        """Controller axis updates done: 3 x cells x ticks."""
        return 3 * self.n * int(self.t.size)

    def cell_metrics(self, i: int) -> dict[str, dict[str, float]]:
        """Metrics of cell ``i`` as plain floats, shaped like ``results["metrics"]`` of a scalar run."""
        return {name: {axis: float(v[i]) for axis, v in per_axis.items()} for name, per_axis in self.metrics.items()}


def simulate_batch(
    scenario: str | Scenario,
    controller: str,
    seeds: Sequence[int] = (0,),
    params: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    *,
    duration: float | None = None,
    plant: PlantOptions | Sequence[PlantOptions] | None = None,
    predictor: bool = False,
    stale_after: float = 0.5,
    record: bool = False,
    true_pose: bool = False,
) -> BatchResult:
    """Every (params, seed) cell of one scenario at once: ``simulate(ControllerOptions(scenario, controller,
    params=p, seed=s, duration=..., predictor=..., stale_after=...), plant)`` cell by cell.

    ``params``: one mapping or a sequence of them (params outer, seeds inner); ``plant``: the plant
    options of every cell, or one per (params, seed) cell in that order.
    """
    name = scenario.name if isinstance(scenario, Scenario) else scenario
    plist = [{}] if params is None else ([dict(params)] if isinstance(params, Mapping) else [dict(p) for p in params])
    seeds = [int(s) for s in seeds]
    if not seeds or not plist:
        raise ValueError("simulate_batch: no seeds" if not seeds else "simulate_batch: params is an empty sequence")
    cells, cell_seed, cell_param = [], [], []
    for pi, p in enumerate(plist):
        for s in seeds:
            cells.append(ControllerOptions(scenario=name, controller=controller, params=p, seed=s, duration=duration, predictor=predictor, stale_after=stale_after, mode="inprocess"))
            cell_seed.append(s)
            cell_param.append(pi)
    plants = list(plant) if isinstance(plant, Sequence) else [plant] * len(cells)
    if len(plants) != len(cells):
        raise ValueError(f"simulate_batch: {len(plants)} plant options for {len(cells)} cells")
    run = run_batch_cells(list(zip(cells, plants)), record=record, true_pose=true_pose)
    scn = get_scenario(name).with_overrides(duration=duration)
    metrics: dict[str, dict[str, np.ndarray]] = {}
    for m in ("rms", "mad", "mad_about_mean", "max_abs", "final_abs", "overshoot", "effort", "saturation_time"):
        metrics[m] = {a: np.array([np.nan if r["metrics"][m][a] is None else r["metrics"][m][a] for r in run.results]) for a in AXES}
    return BatchResult(
        scenario=scn, controller=controller, params=plist, seeds=np.array(cell_seed), param_index=np.array(cell_param),
        t=np.arange(scn.steps) * scn.period, metrics=metrics, results=run.results, wall=run.wall,
        errors=run.errors, poses=run.poses, commands=run.commands, wheels=run.wheels, true_poses=run.true_poses, guards=run.guards,
    )


__all__ = ["BatchResult", "BatchRun", "batch_key", "fast_delay_summary", "run_batch_cells", "simulate_batch", "unsupported"]
