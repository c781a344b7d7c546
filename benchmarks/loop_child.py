"""One real-time loop in its own process, for the loop-quality benchmark.

    python -m benchmarks.loop_child --kind deadline --rate 200 --duration 300 --out loop.json

Kinds:

* ``deadline``: ``snpid.service.scheduler.DeadlineScheduler`` as the controller node
  uses it (absolute deadlines, sleep until 1 ms before, then spin).
* ``deadline-nospin``: the same scheduler with ``spin=0`` (sleep to the absolute
  deadline, no spinning): isolates what the spin buys.
* ``naive``: ``while True: work(); time.sleep(period)``.

Every tick does a control tick's worth of work: three EKF-SNPID updates,
J(theta) and encoding the wheel command (~10 us). The garbage collector is off
and its young generation collected every 20 ticks when there is slack, as in the
controller node. Lateness is ``wake - deadline`` for the deadline kinds and
``wake - (sleep start + period)`` (the oversleep) for the naive loop; intervals
are between successive wake-ups; drift is how far the last tick is behind the
ideal schedule (its deadline, relative to the first tick's; for the naive loop
``first + k * period``).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import resource
import time

import numpy as np

from snpid.protocol.messages import WheelCommand, encode
from snpid.protocol.robot import MecanumKinematics, geometry
from snpid.service.controllers import make_controllers
from snpid.protocol.stats import distribution
from snpid.service.scheduler import DeadlineScheduler

PCTS = (50, 90, 99, 99.9)  # lateness tails: p999 too

KINDS = ("deadline", "deadline-nospin", "naive")


def _work_factory():
    cx, cy, cth = make_controllers("ekf-snpid", seed=0)
    kin = MecanumKinematics(geometry("youbot"))
    state = {"k": 0}

    def work(now: float) -> None:
        k = state["k"]
        state["k"] = k + 1
        e = 0.05 * math.sin(0.01 * k)
        ux, uy, uth = cx.update(e), cy.update(-e), cth.update(0.5 * e)
        wheels = kin.wheels_from_world(0.3, ux, uy, uth)
        encode(WheelCommand(seq=k, sent=now, wheels=wheels))

    return work


def run_loop(kind: str, rate: float, duration: float) -> dict:
    period = 1.0 / rate
    work = _work_factory()
    wakes: list[float] = []
    deadlines: list[float] = []
    late: list[float] = []
    missed = 0
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    gc.collect()
    gc.disable()
    t_begin = time.monotonic()
    try:
        if kind in ("deadline", "deadline-nospin"):
            sched = DeadlineScheduler(period, start=time.monotonic() + period, spin=0.001 if kind == "deadline" else 0.0)
            steps = int(round(duration * rate))
            while sched.k < steps:
                k, deadline, now = sched.wait()
                if k >= steps:
                    break
                wakes.append(now)
                deadlines.append(deadline)
                work(now)
                if k % 20 == 0 and sched.time_left() > 0.005:
                    gc.collect(0)
            late = sched.lateness
            missed = sched.missed
        elif kind == "naive":
            end = time.monotonic() + period + duration
            k = 0
            time.sleep(period)
            while True:
                now = time.monotonic()
                if now >= end:
                    break
                wakes.append(now)
                deadlines.append(wakes[0] + k * period)  # the ideal schedule from the first tick
                work(now)
                if k % 20 == 0:
                    gc.collect(0)
                k += 1
                asked = time.monotonic()
                time.sleep(period)
                late.append(time.monotonic() - (asked + period))
        else:
            raise ValueError(f"unknown loop kind {kind!r}")
    finally:
        gc.enable()
    wall = time.monotonic() - t_begin
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    w = np.asarray(wakes)
    iv = np.diff(w)
    n = w.size
    # how far the last tick is behind the ideal schedule (relative to the first tick)
    drift = float((w[-1] - w[0]) - (deadlines[-1] - deadlines[0])) if n > 1 else math.nan
    return {
        "kind": kind,
        "rate_hz": rate,
        "period_s": period,
        "duration_s": duration,
        "ticks": int(n),
        "achieved_rate_hz": float((n - 1) / (w[-1] - w[0])) if n > 1 else math.nan,
        "lateness_s": distribution(late, PCTS),
        "interval_error_s": distribution(iv - period, PCTS),
        "abs_interval_error_s": distribution(np.abs(iv - period), PCTS),
        "intervals_over_1_5_periods": int((iv > 1.5 * period).sum()),
        "deadline_misses": int(missed),
        "drift_s": drift,
        "cpu_fraction": ((cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)) / wall,
        "pid": os.getpid(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.loop_child")
    p.add_argument("--kind", choices=KINDS, required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--out", required=True)
    ns = p.parse_args(argv)
    out = run_loop(ns.kind, ns.rate, ns.duration)
    with open(ns.out, "w") as fh:
        json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
