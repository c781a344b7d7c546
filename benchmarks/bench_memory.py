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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory", description=__doc__.split("\n\n")[0])
    ap.add_argument("--durations", default="100,1000,10000", help="Run lengths, s, comma-separated.")
    ap.add_argument("--long", action="store_true", help="Also 1e5 s (2 million ticks) without records.")
    ns = ap.parse_args(argv)
    report = run([float(x) for x in ns.durations.split(",") if x.strip()], ns.long)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "memory.json").write_text(json.dumps(report, indent=2) + "\n")
    (RESULTS / "memory.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
