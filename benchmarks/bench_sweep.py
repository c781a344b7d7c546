"""Sweep cells per second: the scalar in-process engine, the batch engine and lockstep over Zenoh, side by side.

One process, one core (numpy's element-wise kernels are single-threaded; the lockstep cell's
two child processes are the only parallelism, and they alternate). Each round runs, in turn:
``scalar`` cells (``snpid.cli.sweep.run_cell(cell, "inprocess")``), one ``batch`` of N cells
(``run_task(cells, "batch")``: schedule, stepping, results and rows included), and ``lockstep``
cells (plant and controller processes over Zenoh). The cells are the latency study's: the
sinusoid (82 s, 1640 ticks), PID over a KP x KI grid and EKF-SNPID, latency 0-190 ms with and
without 10 ms jitter. Ratios are of medians over rounds measured in the same run.

    python -m benchmarks.bench_sweep            # writes benchmarks/results/cells.json and cells.md
    python -m benchmarks.bench_sweep --quick
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

from snpid.cli import sweep as sw

OUT = Path(__file__).resolve().parent / "results"


def study_cells(n: int, controller: str = "pid", duration: float | None = None) -> list[sw.Cell]:
    """``n`` cells of a study-like grid (gains x latency x jitter), all in one batch key."""
    spec = sw.SweepSpec(
        scenarios=["sinusoid"], controllers=[controller], latency=[0.01 * i for i in range(20)], jitter=[0.0, 0.01], seeds=1, duration=duration,
        grid=["kp[x,y]=" + ",".join(str(round(0.1 + 0.05 * i, 3)) for i in range(40))] if controller == "pid" else ["alpha=" + ",".join(str(round(0.1 + 0.02 * i, 3)) for i in range(40))],
    )
    cells = spec.cells()
    return cells[:n]


def run(quick: bool = False, log=print) -> dict[str, Any]:
    rounds = 2 if quick else 3
    n_batch = 256 if quick else 1024
    n_scalar = 3 if quick else 5
    n_lock = 1 if quick else 2
    out: dict[str, Any] = {"method": __doc__.split("\n\n")[1].replace("\n", " "), "rounds": rounds, "cells": {}}
    for controller in ("pid", "ekf-snpid"):
        cells = study_cells(n_batch, controller)
        rates: dict[str, list[float]] = {"scalar": [], "batch": [], "lockstep": []}
        for r in range(rounds):
            t0 = time.perf_counter()
            for c in cells[:: max(1, len(cells) // n_scalar)][:n_scalar]:
                sw.run_cell(c, "inprocess")
            rates["scalar"].append(n_scalar / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            rows = sw.run_task(cells, "batch")
            rates["batch"].append(len(rows) / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for c in cells[1:: max(1, len(cells) // n_lock)][:n_lock]:
                row = sw.run_cell(c, "lockstep")
                assert row["status"] == "ok", row["reason"]
            rates["lockstep"].append(n_lock / (time.perf_counter() - t0))
            log(f"  {controller} round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.2f} cells/s" for k, v in rates.items()))
        med = {k: statistics.median(v) for k, v in rates.items()}
        out["cells"][controller] = {
            "cells_per_s": {k: {"median": med[k], "all": v} for k, v in rates.items()},
            "batch_cells": len(cells),
            "batch_over_scalar": med["batch"] / med["scalar"],
            "scalar_over_lockstep": med["scalar"] / med["lockstep"],
            "batch_over_lockstep": med["batch"] / med["lockstep"],
        }
    worst = min(v["batch_over_scalar"] for v in out["cells"].values())
    out["target"] = {"what": "batch engine cells/s over the scalar in-process engine, one core", "target": 50.0, "measured": worst, "met": bool(worst >= 50.0)}
    return out


def render(res: dict[str, Any]) -> str:
    lines = ["# Sweep cells per second (scalar, batch, lockstep; one core, side by side)", "", res["method"], "", "| controller | scalar cells/s | batch cells/s (N) | lockstep cells/s | batch / scalar | scalar / lockstep |", "|---|---|---|---|---|---|"]
    for c, v in res["cells"].items():
        r = v["cells_per_s"]
        lines.append(f"| {c} | {r['scalar']['median']:.2f} | {r['batch']['median']:.1f} ({v['batch_cells']}) | {r['lockstep']['median']:.3f} | {v['batch_over_scalar']:.1f}x | {v['scalar_over_lockstep']:.1f}x |")
    t = res["target"]
    lines += ["", f"Target: {t['what']} >= {t['target']:.0f}x: measured {t['measured']:.1f}x ({'met' if t['met'] else 'NOT met'}).", f"Machine load average at the end: {res.get('loadavg')}", ""]
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sweep")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=OUT)
    ns = p.parse_args()
    t0 = time.monotonic()
    res = run(ns.quick)
    res["wall_s"] = time.monotonic() - t0
    res["loadavg"] = os.getloadavg()
    ns.out.mkdir(parents=True, exist_ok=True)
    (ns.out / "cells.json").write_text(json.dumps(res, indent=1) + "\n")
    (ns.out / "cells.md").write_text(render(res))
    print(render(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
