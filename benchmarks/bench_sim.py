"""In-process simulation throughput (``snpid.cli.harness.simulate``) and the vectorised batch path (``snpid.service.batch``).

Scalar: ticks per second of one full in-process run (controller loop + plant
model + lockstep schedule), records off, for each controller; an axis-step is
one axis controller update, so axis-steps/s = 3 x ticks/s.

Batch: ``snpid.cli.batch.simulate_batch`` over N cells (seeds 0..N-1) for N in a
ladder, one process, numpy's element-wise kernels (single-threaded), end to end
(schedule, stepping, metrics; the "stepping" figures equal the end-to-end ones
since the batch engine has no separate set-up half any more). Cells per second
of the three sweep engines side by side: ``benchmarks/bench_sweep.py``.
Scalar and batch passes are interleaved per round.
"""

from __future__ import annotations

import time
from typing import Any

from benchmarks.common import summary
from snpid.cli.harness import simulate
from snpid.cli.batch import simulate_batch
from snpid.service.controllers import CONTROLLERS
from snpid.service.options import ControllerOptions

SCENARIO = "sinusoid"


def _scalar_pass(controller: str, duration: float | None) -> float:
    opts = ControllerOptions(scenario=SCENARIO, controller=controller, mode="inprocess", duration=duration)
    t0 = time.perf_counter()
    sim = simulate(opts, keep_records=False)
    wall = time.perf_counter() - t0
    return sim.results["timing"]["ticks"] / wall


def _batch_pass(controller: str, n: int, duration: float) -> tuple[float, float, int]:
    """(end-to-end seconds, build seconds, axis-steps)."""
    t0 = time.perf_counter()
    res = simulate_batch(SCENARIO, controller, range(n), duration=duration)
    t2 = time.perf_counter()
    return t2 - t0, 0.0, res.axis_steps


def run(quick: bool = False, log=print) -> dict[str, Any]:
    rounds = 2 if quick else 5
    sizes = [1, 10, 100, 1000] if quick else [1, 10, 100, 1000, 4000]
    batch_duration = 10.0 if quick else 20.0
    batch_controllers = ("ekf-snpid", "pid", "pid-aw")
    scalar: dict[str, list[float]] = {c: [] for c in CONTROLLERS}
    batch: dict[tuple[str, int], list[tuple[float, float, int]]] = {(c, n): [] for c in batch_controllers for n in sizes}
    for r in range(rounds):
        for c in CONTROLLERS:
            scalar[c].append(_scalar_pass(c, None))
        for c in batch_controllers:
            for n in sizes:
                if n >= 4000 and r >= 2:  # the largest size costs seconds a pass: three passes are enough
                    continue
                batch[(c, n)].append(_batch_pass(c, n, batch_duration))
        log(f"  simulation round {r + 1}/{rounds} done")

    scalar_out = {}
    for c, rates in scalar.items():
        s = summary(rates)
        scalar_out[c] = {"ticks_per_s": s, "axis_steps_per_s_median": 3 * s["median"]}
    batch_out: dict[str, Any] = {}
    for (c, n), passes in batch.items():
        e2e = [steps / total for total, _b, steps in passes]
        stepping = [steps / max(total - b, 1e-9) for total, b, steps in passes]
        batch_out.setdefault(c, {})[str(n)] = {
            "cells": n,
            "ticks": int(round(batch_duration / 0.05)),
            "axis_steps_per_s_end_to_end": summary(e2e),
            "axis_steps_per_s_stepping": summary(stepping),
            "build_s": summary([b for _t, b, _s in passes]),
        }
    best = max(v["axis_steps_per_s_stepping"]["median"] for v in batch_out["ekf-snpid"].values())
    best_e2e = max(v["axis_steps_per_s_end_to_end"]["median"] for v in batch_out["ekf-snpid"].values())
    ekf_scalar = scalar_out["ekf-snpid"]["axis_steps_per_s_median"]
    return {
        "method": {
            "scenario": SCENARIO,
            "scalar": "simulate(ControllerOptions(scenario, controller, mode='inprocess'), keep_records=False), full scenario",
            "batch": f"prepare_batch + run_batch (= simulate_batch) of seeds range(N) over {batch_duration:g} s ({int(batch_duration / 0.05)} ticks)",
            "rounds": rounds,
            "one_core": "numpy element-wise ufuncs run on one thread; the process runs on one core at a time",
        },
        "scalar": scalar_out,
        "batch": batch_out,
        "target": {
            "what": "batch EKF-SNPID axis-steps/s on one core (best N, stepping; end to end in brackets)",
            "target": 1e6,
            "measured_stepping": best,
            "measured_end_to_end": best_e2e,
            "speedup_vs_scalar": best / ekf_scalar,
            "met": bool(best >= 1e6),
        },
    }
