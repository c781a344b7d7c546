"""The one summary of a sample of times (or any values): count, mean, spread and percentiles.

Both peers report distributions in the same shape: the controller its loop lateness, odometry
age and command latency (``timing`` in the results), the plant the delays it applied (its
status, ``applied_delays`` in the results), the benchmarks their timings. Percentiles are
numpy's default (linear interpolation); an empty sample gives ``n`` 0 and None elsewhere, which
is what JSON and msgpack carry.

The summary depends on the values, not on their order: they are sorted first, so the mean and
the spread come out to the same bits whatever order a process recorded them in (the plant
records delays in delivery order, the batch engine computes them per message; both must agree
exactly).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

PERCENTILES: tuple[float, ...] = (50.0, 90.0, 99.0)


def percentile_key(q: float) -> str:
    """``50`` -> ``p50``, ``99.9`` -> ``p999``."""
    return "p" + f"{q:g}".replace(".", "")


def distribution(values: Iterable[float | None], percentiles: Sequence[float] = PERCENTILES) -> dict[str, float | int | None]:
    """``n, mean, std, min, p50, p90, p99, max`` of the values that are not None (std: population)."""
    if isinstance(values, np.ndarray):  # an array holds no None: no Python loop over its values
        a = np.sort(np.asarray(values, dtype=float).ravel())
    else:
        a = np.sort(np.asarray([v for v in values if v is not None], dtype=float))
    keys = [percentile_key(q) for q in percentiles]
    if a.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, **{k: None for k in keys}, "max": None}
    qs = np.percentile(a, list(percentiles)) if len(percentiles) else []
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "std": float(a.std()),
        "min": float(a[0]),
        **{k: float(v) for k, v in zip(keys, qs)},
        "max": float(a[-1]),
    }
