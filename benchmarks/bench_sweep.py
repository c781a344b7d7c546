"""Sweep cells per second: the scalar in-process engine, the batch engine and lockstep over Zenoh, side by side.

One process, one core (numpy's element-wise kernels are single-threaded; the lockstep cell's
two child processes are the only parallelism, and they alternate). Each round runs, in turn:
``scalar`` cells (``snpid.cli.sweep.run_cell(cell, "inprocess")``, spread over the batch), one
``batch`` of N cells (``run_task(cells, "batch")``: schedule, stepping, results and rows
included), the same N cells with every cell given its own seed (``batch_own_seeds``: no two cells
share a network, so every cell's schedule is computed: the batch engine's worst case; not the
study's), and ``lockstep`` cells (plant and controller processes over Zenoh). The cells are the
latency study's: the sinusoid (82 s, 1640 ticks), PID over a KP x KI grid and EKF-SNPID over
alpha, latency 0-190 ms with and without 10 ms jitter (40 networks: the cells of a grid share
them). Ratios are of medians over rounds measured in the same run.

    python -m benchmarks.bench_sweep            # writes benchmarks/results/cells.json and cells.md
    python -m benchmarks.bench_sweep --quick
    python -m benchmarks.bench_sweep --batch 1600   # another batch size (the study's whole grid)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

from snpid.cli import sweep as sw

OUT = Path(__file__).resolve().parent / "results"


def study_cells(n: int, controller: str = "pid", duration: float | None = None) -> list[sw.Cell]:
    """``n`` cells of a study-like grid (40 gains x 20 latencies x 2 jitters, more seeds past 1600 cells), all in one batch key."""
    spec = sw.SweepSpec(
        scenarios=["sinusoid"], controllers=[controller], latency=[0.01 * i for i in range(20)], jitter=[0.0, 0.01], seeds=max(1, -(-n // 1600)), duration=duration,
        grid=["kp[x,y]=" + ",".join(str(round(0.1 + 0.05 * i, 3)) for i in range(40))] if controller == "pid" else ["alpha=" + ",".join(str(round(0.1 + 0.02 * i, 3)) for i in range(40))],
    )
    cells = spec.cells()
    return cells[:n]


def run(quick: bool = False, log=print, n_batch: int | None = None) -> dict[str, Any]:
    rounds = 2 if quick else 5
    n_batch = n_batch or (256 if quick else 1024)
    n_scalar = 3 if quick else 5
    n_lock = 1
    out: dict[str, Any] = {"method": __doc__.split("\n\n")[1].replace("\n", " "), "rounds": rounds, "cells": {}}
    for controller in ("pid", "ekf-snpid"):
        cells = study_cells(n_batch, controller)
        own = [dataclasses.replace(c, seed=i) for i, c in enumerate(cells)]  # no shared networks
        networks = len({(c.latency, c.jitter, c.seed) for c in cells})
        rates: dict[str, list[float]] = {"scalar": [], "batch": [], "batch_own_seeds": [], "lockstep": []}
        for r in range(rounds):
            t0 = time.perf_counter()
            for c in cells[:: max(1, len(cells) // n_scalar)][:n_scalar]:
                sw.run_cell(c, "inprocess")
            rates["scalar"].append(n_scalar / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            rows = sw.run_task(cells, "batch")
            rates["batch"].append(len(rows) / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            rows = sw.run_task(own, "batch")
            rates["batch_own_seeds"].append(len(rows) / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for c in cells[1 + r:: max(1, len(cells) // n_lock)][:n_lock]:
                row = sw.run_cell(c, "lockstep")
                assert row["status"] == "ok", row["reason"]
            rates["lockstep"].append(n_lock / (time.perf_counter() - t0))
            log(f"  {controller} round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.2f} cells/s" for k, v in rates.items()))
        med = {k: statistics.median(v) for k, v in rates.items()}
        per_round = [b / s for b, s in zip(rates["batch"], rates["scalar"])]
        out["cells"][controller] = {
            "cells_per_s": {k: {"median": med[k], "all": v} for k, v in rates.items()},
            "batch_cells": len(cells),
            "batch_networks": networks,
            "batch_over_scalar": med["batch"] / med["scalar"],
            "batch_over_scalar_per_round": per_round,
            "batch_own_seeds_over_scalar": med["batch_own_seeds"] / med["scalar"],
            "scalar_over_lockstep": med["scalar"] / med["lockstep"],
            "batch_over_lockstep": med["batch"] / med["lockstep"],
        }
    worst = min(v["batch_over_scalar"] for v in out["cells"].values())
    out["target"] = {"what": "batch engine cells/s over the scalar in-process engine, one core", "target": 50.0, "measured": worst, "met": bool(worst >= 50.0)}
    return out


def render(res: dict[str, Any]) -> str:
    lines = [
        "# Sweep cells per second (scalar, batch, lockstep; one core, side by side)", "", res["method"], "",
        "| controller | scalar cells/s | batch cells/s (N cells, networks) | batch / scalar (per round) | batch, own seeds: cells/s (x scalar) | lockstep cells/s | scalar / lockstep |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, v in res["cells"].items():
        r = v["cells_per_s"]
        rounds = ", ".join(f"{x:.0f}" for x in v.get("batch_over_scalar_per_round", []))
        own = r.get("batch_own_seeds")
        own_txt = f"{own['median']:.1f} ({v['batch_own_seeds_over_scalar']:.0f}x)" if own else "-"
        lines.append(
            f"| {c} | {r['scalar']['median']:.2f} | {r['batch']['median']:.1f} ({v['batch_cells']}, {v.get('batch_networks', '?')}) | **{v['batch_over_scalar']:.1f}x** ({rounds}) "
            f"| {own_txt} | {r['lockstep']['median']:.3f} | {v['scalar_over_lockstep']:.1f}x |"
        )
    t = res["target"]
    lines += ["", f"Target: {t['what']} >= {t['target']:.0f}x: measured {t['measured']:.1f}x ({'met' if t['met'] else 'NOT met'}).", f"Machine load average at the end: {res.get('loadavg')}", ""]
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sweep")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--batch", type=int, default=None, help="cells per batch (default 1024, the sweep's --batch-size)")
    p.add_argument("--out", type=Path, default=OUT)
    ns = p.parse_args()
    t0 = time.monotonic()
    res = run(ns.quick, n_batch=ns.batch)
    res["wall_s"] = time.monotonic() - t0
    res["loadavg"] = os.getloadavg()
    ns.out.mkdir(parents=True, exist_ok=True)
    stem = "cells" if ns.batch in (None, 1024) else f"cells_batch{ns.batch}"
    (ns.out / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    (ns.out / f"{stem}.md").write_text(render(res))
    print(render(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
