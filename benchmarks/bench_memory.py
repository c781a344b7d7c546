"""Peak memory of an in-process run against its length (issue 12): measured here, never asserted in tests.

Each point is a fresh child process; its peak resident set (``ru_maxrss`` from ``os.wait4``) and
its wall time are read by this process. At each duration the configurations run one after the
other (interleaved per duration, so they share the machine's state):

* ``snpid run``: ``snpid run sinusoid --mode inprocess --rerun off --out FILE``, as a user runs it
  (no tick records, results samples in columns that spill to a temporary file every 256 KiB);
* ``records kept``: ``simulate(keep_records=True, columns=memory_columns)``, what every in-process run
  held before issue 12 (every ``TickRecord``, ~2.7 KB a tick, and the results arrays in memory);
* ``arrays in memory``: ``simulate(columns=memory_columns)``, no records but the loop's ~90 B a tick
  and the plant's 16 B a tick of applied delays in memory.

``python -m benchmarks.bench_memory [--durations 100,1000,10000] [--long]`` writes
``benchmarks/results/memory.json`` and ``memory.md``; ``--long`` adds 1e5 s for the two
configurations that do not keep records (1e5 s with records took 5.4 GB).

``python -m benchmarks.bench_memory --plant-delays [--sizes 10000,600000]`` measures, in this
process, the real-time plant's record of its applied delays (issue 17 follow-up), side by side:

* ``before``: what the plant node kept until then, an ``array('d')`` in the delivery queue, and a
  status query that sorts every delay (``DeliveryQueue.stats()``, the exact path);
* ``after``: the node's queue now, a spilling column (256 KiB in memory) and a
  ``DelayHistogram``, and the live status (``stats(exact=False)``: the histogram past 16,384).

Per size: the memory that stays allocated per applied delay (tracemalloc, the queue fed
through ``pop_due`` as the plant does), the median cost of one status summary (interleaved
repetitions), the per-delivery cost of ``pop_due``, and for ``after`` the one exact summary at
exit (the spilled delays read back and sorted). Writes ``benchmarks/results/plant-delays.json``
and ``plant-delays.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import REPO_ROOT, child_env, machine

RESULTS = REPO_ROOT / "benchmarks" / "results"
CONFIGS = ("snpid run", "records kept", "arrays in memory")
_SIMULATE = (
    "import sys\n"
    "from snpid.cli.harness import simulate\n"
    "from snpid.protocol.samples import memory_columns\n"
    "from snpid.service.options import ControllerOptions\n"
    "sim = simulate(ControllerOptions(scenario='sinusoid', controller='ekf-snpid', mode='inprocess', duration=float(sys.argv[1])), keep_records=sys.argv[2] == 'keep', columns=memory_columns)\n"
    "print(sim.results['metrics']['rms']['x'])\n"
)


def _argv(config: str, duration: float, out: Path) -> list[str]:
    if config == "snpid run":
        return [sys.executable, "-m", "snpid.cli", "run", "sinusoid", "--mode", "inprocess", "--rerun", "off", "--duration", repr(duration), "--out", str(out)]
    return [sys.executable, "-c", _SIMULATE, repr(duration), "keep" if config == "records kept" else "no"]


def measure(config: str, duration: float) -> dict[str, Any]:
    """One child: peak RSS (MiB), wall time, ticks a second, and its rms x (the same in every configuration)."""
    with tempfile.TemporaryDirectory(prefix="snpid-bench-mem-") as tmp:
        out = Path(tmp) / "r.json"
        t0 = time.perf_counter()
        proc = subprocess.Popen(_argv(config, duration, out), env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        stdout = proc.stdout.read() if proc.stdout else ""
        _pid, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        rms_x = json.loads(out.read_text())["metrics"]["rms"]["x"] if config == "snpid run" and out.exists() else (float(stdout.strip() or "nan"))
    ticks = round(duration / 0.05)
    return {"config": config, "duration_s": duration, "ticks": ticks, "exit": proc.returncode, "peak_rss_mib": usage.ru_maxrss / 1024.0, "wall_s": wall, "ticks_per_s": ticks / wall, "rms_x": rms_x}


def run(durations: list[float], long: bool) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    for d in durations + ([1e5] if long else []):
        for config in CONFIGS:
            if config == "records kept" and d > 2e4:
                continue  # ~2.7 KB a tick: 1e5 s is 5.4 GB
            row = measure(config, d)
            rows.append(row)
            print(f"{config:18} {d:>9g} s  {row['ticks']:>9,} ticks  peak RSS {row['peak_rss_mib']:8.1f} MiB  {row['ticks_per_s']:8.0f} ticks/s (wall, start-up included)  exit {row['exit']}", file=sys.stderr)
    per_tick: dict[str, float | None] = {}
    for config in CONFIGS:
        pts = sorted((r["ticks"], r["peak_rss_mib"]) for r in rows if r["config"] == config)
        per_tick[config] = (pts[-1][1] - pts[0][1]) * 2**20 / (pts[-1][0] - pts[0][0]) if len(pts) > 1 else None
    return {"machine": machine(), "rows": rows, "peak_rss_bytes_per_tick": per_tick}


def markdown(report: dict[str, Any]) -> str:
    lines = ["| configuration | duration | ticks | peak RSS | ticks/s (wall, start-up included) |", "|---|---:|---:|---:|---:|"]
    for r in report["rows"]:
        lines.append(f"| {r['config']} | {r['duration_s']:g} s | {r['ticks']:,} | {r['peak_rss_mib']:.1f} MiB | {r['ticks_per_s']:,.0f} |")
    lines.append("")
    lines.append("Peak RSS growth per tick, first to last duration: " + ", ".join(f"{k}: {v:.1f} B" for k, v in report["peak_rss_bytes_per_tick"].items() if v is not None))
    return "\n".join(lines) + "\n"


def _plant_queue(config: str) -> Any:
    from snpid.plant_sim.latency import DelayHistogram, DeliveryQueue, LatencyModel
    from snpid.protocol.samples import spilling_columns

    queue = DeliveryQueue(LatencyModel(delay=0.04, jitter=0.01), seed=1)
    if config == "after":  # what PlantNode._model does
        queue.delays = spilling_columns()("d", 1)
        queue.live = DelayHistogram()
    return queue


def _fill(queue: Any, n: int) -> float:
    """Push and deliver ``n`` messages 1 ms apart (the 1 kHz odometry), in blocks; returns the wall time of the pop_due calls."""
    popped = 0.0
    for start in range(0, n, 1000):
        for i in range(start, min(n, start + 1000)):
            queue.push(None, i * 1e-3)
        t0 = time.perf_counter()
        queue.pop_due(min(n, start + 1000) * 1e-3 - 0.06)
        popped += time.perf_counter() - t0
    t0 = time.perf_counter()
    queue.pop_due(float("inf"))
    return popped + time.perf_counter() - t0


def plant_delays(sizes: list[int], reps: int = 7) -> dict[str, Any]:
    """The before/after table of the module docstring, measured side by side per size."""
    import tracemalloc

    rows: list[dict[str, Any]] = []
    for n in sizes:
        queues, row = {}, {}
        for config in ("before", "after"):
            tracemalloc.start()
            base = tracemalloc.get_traced_memory()[0]
            queue = _plant_queue(config)
            _fill(queue, n)
            queue._heap.clear()
            kept = tracemalloc.get_traced_memory()[0] - base
            tracemalloc.stop()
            queues[config] = queue
            per_delivery = _fill(_plant_queue(config), min(n, 100_000)) / min(n, 100_000)  # without tracemalloc
            row[config] = {"memory_bytes": kept, "bytes_per_delay": kept / n, "pop_due_us_per_delivery": per_delivery * 1e6}
        times: dict[str, list[float]] = {"before": [], "after": []}
        for _ in range(reps):  # interleaved: both see the same machine
            for config, exact in (("before", True), ("after", False)):
                t0 = time.perf_counter()
                summary = queues[config].stats(exact=exact)["delay"]
                times[config].append(time.perf_counter() - t0)
                row[config]["method"] = summary["method"]
        for config in times:
            row[config]["status_summary_ms"] = float(np.median(times[config])) * 1e3
        t0 = time.perf_counter()
        exact = queues["after"].stats(exact=True)["delay"]
        row["after"]["exact_at_exit_ms"] = (time.perf_counter() - t0) * 1e3
        assert exact == queues["before"].stats()["delay"]  # the same delays, the same exact bits
        rows.append({"delays": n, **row})
        print(f"{n:>9,} delays  before: {row['before']['bytes_per_delay']:.2f} B/delay, status {row['before']['status_summary_ms']:.3f} ms  "
              f"after: {row['after']['bytes_per_delay']:.2f} B/delay, status {row['after']['status_summary_ms']:.3f} ms ({row['after']['method']}), exact at exit {row['after']['exact_at_exit_ms']:.1f} ms", file=sys.stderr)
    first, last = rows[0], rows[-1]
    growth = {c: last[c]["status_summary_ms"] / first[c]["status_summary_ms"] for c in ("before", "after")}
    slope = {c: (last[c]["memory_bytes"] - first[c]["memory_bytes"]) / (last["delays"] - first["delays"]) for c in ("before", "after")} if len(rows) > 1 else {}
    return {"machine": machine(), "rows": rows, "status_cost_growth": growth, "memory_bytes_per_extra_delay": slope}


def plant_delays_markdown(report: dict[str, Any]) -> str:
    lines = ["| applied delays | config | memory kept | per delay | status summary (median) | method | pop_due per delivery | exact summary at exit |", "|---:|---|---:|---:|---:|---|---:|---:|"]
    for r in report["rows"]:
        for c in ("before", "after"):
            x = r[c]
            at_exit = f"{x['exact_at_exit_ms']:.1f} ms" if "exact_at_exit_ms" in x else "(every status query)"
            lines.append(f"| {r['delays']:,} | {c} | {x['memory_bytes'] / 2**20:.2f} MiB | {x['bytes_per_delay']:.2f} B | {x['status_summary_ms']:.3f} ms | {x['method']} | {x['pop_due_us_per_delivery']:.2f} µs | {at_exit} |")
    lines.append("")
    g, s = report["status_cost_growth"], report["memory_bytes_per_extra_delay"]
    lines.append(f"Status summary cost, largest over smallest size: before {g['before']:.1f}x, after {g['after']:.1f}x.")
    if s:
        lines.append(f"Memory kept per extra applied delay: before {s['before']:.2f} B, after {s['after']:.3f} B.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory", description=__doc__.split("\n\n")[0])
    ap.add_argument("--durations", default="100,1000,10000", help="Run lengths, s, comma-separated.")
    ap.add_argument("--long", action="store_true", help="Also 1e5 s (2 million ticks) without records.")
    ap.add_argument("--plant-delays", action="store_true", help="Measure the plant's applied-delay record instead (before/after issue 17's follow-up).")
    ap.add_argument("--sizes", default="10000,600000", help="With --plant-delays: numbers of applied delays, comma-separated.")
    ns = ap.parse_args(argv)
    if ns.plant_delays:
        pd = plant_delays([int(float(x)) for x in ns.sizes.split(",") if x.strip()])
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "plant-delays.json").write_text(json.dumps(pd, indent=2) + "\n")
        (RESULTS / "plant-delays.md").write_text(plant_delays_markdown(pd))
        print(plant_delays_markdown(pd))
        return 0
    report = run([float(x) for x in ns.durations.split(",") if x.strip()], ns.long)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "memory.json").write_text(json.dumps(report, indent=2) + "\n")
    (RESULTS / "memory.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
