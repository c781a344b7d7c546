"""Shared pieces of the benchmark suite: machine description, statistics, side-by-side timing."""

from __future__ import annotations

import gc
import math
import os
import platform
import random
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from snpid.protocol.stats import distribution

REPO_ROOT = Path(__file__).resolve().parent.parent
BLAS_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NPY_DISABLE_CPU_FEATURES")


def child_env() -> dict[str, str]:
    """Environment for benchmark child processes: the repository on PYTHONPATH, unbuffered output."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:  # noqa: BLE001
        return None


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__

        simd = {"baseline": list(__cpu_baseline__), "dispatch_found": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]}
    except Exception:  # noqa: BLE001
        simd = None
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]  # type: ignore[index]
        blas = {k: blas.get(k) for k in ("name", "version")}
    except Exception:  # noqa: BLE001
        blas = None
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": model,
        "memory": mem,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "python_impl": platform.python_implementation(),
        "numpy": np.__version__,
        "numpy_simd": simd,
        "blas": blas,
        "blas_env": {k: os.environ.get(k) for k in BLAS_ENV},
        "packages": {p: _version(p) for p in ("eclipse-zenoh", "msgpack", "simple-pid", "psutil")},
        "loadavg_start": os.getloadavg(),
    }


def pct(values: Sequence[float], q: float) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else math.nan


def summary(values: Sequence[float]) -> dict[str, float]:
    """n, median, p90, min, max of a sample: the results' distribution, the median by its name."""
    d = distribution(values, (50, 90))
    return {"n": d["n"], "median": d["p50"], "p90": d["p90"], "min": d["min"], "max": d["max"]}


def dist(values: Sequence[float]) -> dict[str, float]:
    """The summary the results use (``snpid.protocol.stats.distribution``)."""
    return distribution(values)


Timer = Callable[[], float]  # one timed pass; returns ns per operation


def side_by_side(candidates: dict[str, Timer], rounds: int, seed: int = 0, reference: str | None = None) -> dict[str, Any]:
    """Run every candidate once per round, in a shuffled order, for ``rounds`` rounds.

    Each timer does its own setup outside its timed region and returns ns per
    operation. Returns per candidate the summary over rounds (median, p90) and,
    against ``reference``, the median over rounds of the per-round ratio (both
    measured within the same round, so under the same machine conditions).
    The garbage collector is off during each timed pass (collected between), as
    in the controller node's real-time loop.
    """
    rng = random.Random(seed)
    names = list(candidates)
    samples: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(rounds):
        order = names[:]
        rng.shuffle(order)
        for name in order:
            gc.collect()
            gc.disable()
            try:
                samples[name].append(candidates[name]())
            finally:
                gc.enable()
    out: dict[str, Any] = {}
    for name in names:
        s = summary(samples[name])
        entry: dict[str, Any] = {"ns": s, "samples": samples[name]}
        if reference is not None and reference in samples:
            ratios = [a / b for a, b in zip(samples[name], samples[reference])]
            entry["ratio_to_" + reference] = summary(ratios)
        out[name] = entry
    return out


def now_ns() -> int:
    return time.perf_counter_ns()


STEAL_QUIET = 0.01  # a window whose CPU time the hypervisor took < 1 % of counts as an idle host


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from ``/proc/stat``; None where there is none.

    Steal is the time this virtual machine's CPUs were ready but the host ran something else:
    on this shared machine it came and went in spells (0 % idle, 20-36 % seen within a minute)
    and is what made the transport tails swing 5-10x from hour to hour."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return None
    ticks = [int(x) for x in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest time is inside user)
    return ticks[7], sum(ticks)


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time the host took between two :func:`cpu_ticks` readings (None without both or with no time between)."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


class StealSampler:
    """``cpu_ticks`` every ``every`` seconds on a thread, with the monotonic time of each reading.

    ``windows()`` gives (start, end, steal share) per interval between readings."""

    def __init__(self, every: float = 1.0) -> None:
        import threading

        self.every = every
        self.readings: list[tuple[float, int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="steal-sampler", daemon=True)

    def _read(self) -> None:
        got = cpu_ticks()
        if got is not None:
            self.readings.append((time.monotonic(), *got))

    def _run(self) -> None:
        self._read()
        while not self._stop.wait(self.every):
            self._read()

    def __enter__(self) -> "StealSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join()
        self._read()

    def windows(self) -> list[tuple[float, float, float]]:
        r = self.readings
        return [(a[0], b[0], steal_share(a[1:], b[1:]) or 0.0) for a, b in zip(r, r[1:])]


def quiet_mask(times: Sequence[float], windows: Sequence[tuple[float, float, float]], quiet: float = STEAL_QUIET) -> np.ndarray:
    """True for each time that falls in a window with steal share below ``quiet`` (False outside all windows)."""
    t = np.asarray(times, dtype=float)
    if not windows or t.size == 0:
        return np.zeros(t.size, bool)
    starts = np.array([w[0] for w in windows])
    ends = np.array([w[1] for w in windows])
    ok = np.array([w[2] < quiet for w in windows])
    i = np.searchsorted(starts, t, side="right") - 1
    inside = (i >= 0) & (t < ends[np.clip(i, 0, None)])
    return inside & ok[np.clip(i, 0, None)]
