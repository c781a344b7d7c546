"""Tracking metrics of the paper (RMS, MAD, percent error) and a few more.

Errors are the tracking errors at the odometry sampling instants,
``e(t_s) = y_r(t_s) - y(t_s)``, which with zero latency are exactly the paper's
``e(k)`` of eq. (19); with latency they are still the true tracking error (the
reference is known at the sampling instant), not the error the delayed
controller believed.

MAD
---
The paper reports "mean absolute deviation" without a formula. Two readings
exist: the mean absolute error ``mean(|e|)`` (``mad``) and the mean absolute
deviation about the mean ``mean(|e - mean(e)|)`` (``mad_about_mean``); both are
computed. On the PID heading errors the two cannot be told apart; on the
EKF-SNPID numbers ``mad_about_mean`` fits the published values better, and it is
what ``snpid paper`` compares (``docs/paper-notes.md``, MAD). The median absolute
deviation is ruled out.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from snpid.protocol.robot import AXES
from snpid.protocol.samples import LEAF_ROWS, leaf_sum, pairwise_sum

# A run still this far off on any axis (mean |e| over its last quarter, m or rad) has diverged:
# large transients (the trapezoid's 3 m offset) are not divergence, not settling is.
DIVERGED_FINAL = 0.5  # "diverged" in rows and tables: blew up, or never settled


def diverged(metrics: dict) -> bool:
    """True when any axis' RMS is missing or not finite, or its ``final_abs`` exceeds ``DIVERGED_FINAL``."""
    rms_, final = metrics.get("rms") or {}, metrics.get("final_abs") or {}
    for a in AXES:
        r, f = rms_.get(a), final.get(a)
        if r is None or not math.isfinite(r) or f is None or not math.isfinite(f) or f > DIVERGED_FINAL:
            return True
    return False


def rms(e: np.ndarray) -> float:
    """Root mean square."""
    e = np.asarray(e, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def mad(e: np.ndarray) -> float:
    """Mean absolute error ``mean(|e|)``."""
    e = np.asarray(e, dtype=float)
    return float(np.mean(np.abs(e))) if e.size else math.nan


def mad_about_mean(e: np.ndarray) -> float:
    """Mean absolute deviation about the mean ``mean(|e - mean(e)|)``."""
    e = np.asarray(e, dtype=float)
    return float(np.mean(np.abs(e - e.mean()))) if e.size else math.nan


def percent_error(baseline: float, proposed: float) -> float:
    """Eq. (27): ``(baseline - proposed) / baseline * 100``; positive = proposed better."""
    if baseline == 0.0:
        return math.nan
    return (baseline - proposed) / baseline * 100.0


def overshoot(reference: np.ndarray, output: np.ndarray) -> float:
    """Largest excursion of ``output`` past ``reference`` on the far side of the initial error.

    With ``s = sign(reference[0] - output[0])``, the overshoot is
    ``max(0, max_t s (output(t) - reference(t)))``: how far the output crossed
    over the reference after approaching it from the start side. In the axis'
    units (m or rad). Zero when the initial error is zero.
    """
    r = np.asarray(reference, dtype=float)
    y = np.asarray(output, dtype=float)
    if r.size == 0:
        return math.nan
    s = np.sign(r[0] - y[0])
    if s == 0:
        return 0.0
    return float(max(0.0, np.max(s * (y - r))))


def tracking_metrics(
    errors: np.ndarray,
    references: np.ndarray,
    outputs: np.ndarray,
    commands: np.ndarray,
    saturated: np.ndarray,
    period: float,
) -> dict[str, dict[str, float]]:
    """All per-axis metrics.

    Parameters
    ----------
    errors, references, outputs : (n, 3) arrays
        Tracking error, reference and pose at the sampling instants.
    commands : (m, 3) array
        ``u_x, u_y, u_theta`` of every control tick.
    saturated : (m, 3) bool array
        Whether each axis command was at its limit.
    period : float
        Control period, for the effort integral.

    Returns
    -------
    dict
        ``rms``, ``mad``, ``mad_about_mean``, ``max_abs``, ``final_abs`` (mean
        ``|e|`` over the last quarter of the samples), ``overshoot``,
        ``effort`` (integral of ``|u|`` over the run, m or rad),
        ``saturation_time`` (fraction of ticks at the limit), each keyed x/y/theta.
    """
    errors = np.asarray(errors, dtype=float).reshape(-1, 3)
    references = np.asarray(references, dtype=float).reshape(-1, 3)
    outputs = np.asarray(outputs, dtype=float).reshape(-1, 3)
    commands = np.asarray(commands, dtype=float).reshape(-1, 3)
    saturated = np.asarray(saturated, dtype=bool).reshape(-1, 3)
    out: dict[str, dict[str, float]] = {k: {} for k in ("rms", "mad", "mad_about_mean", "max_abs", "final_abs", "overshoot", "effort", "saturation_time")}
    tail = errors[-max(1, errors.shape[0] // 4) :] if errors.shape[0] else errors
    for i, axis in enumerate(AXES):
        e = errors[:, i]
        out["rms"][axis] = rms(e)
        out["mad"][axis] = mad(e)
        out["mad_about_mean"][axis] = mad_about_mean(e)
        out["max_abs"][axis] = float(np.max(np.abs(e))) if e.size else math.nan
        out["final_abs"][axis] = float(np.mean(np.abs(tail[:, i]))) if tail.size else math.nan
        out["overshoot"][axis] = overshoot(references[:, i], outputs[:, i])
        out["effort"][axis] = float(np.sum(np.abs(commands[:, i])) * period)
        out["saturation_time"][axis] = float(np.mean(saturated[:, i])) if saturated.size else 0.0
    return out


# (start, stop) -> rows of a run's samples, for runs kept out of memory (snpid.protocol.samples)
SampleRows = Callable[[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]  # errors, references, outputs: (k, 3) each
TickRows = Callable[[int, int], tuple[np.ndarray, np.ndarray]]  # commands (k, 3), saturated (k, 3) bool


def tracking_metrics_chunked(samples: SampleRows, n: int, ticks: TickRows, m: int, period: float, limit: int = LEAF_ROWS) -> dict[str, dict[str, float]]:
    """:func:`tracking_metrics` of ``n`` samples and ``m`` ticks read ``limit`` rows at a time, to the same bits.

    The sums are numpy's pairwise sums of the whole columns (``snpid.protocol.samples.pairwise_sum``
    walks numpy's tree over row ranges); maxima and counts do not depend on order. Three passes
    over the samples (sums and maxima; ``|e - mean(e)|`` once the mean is known; the last quarter
    for ``final_abs``) and one over the ticks.
    """
    out: dict[str, dict[str, float]] = {k: {} for k in ("rms", "mad", "mad_about_mean", "max_abs", "final_abs", "overshoot", "effort", "saturation_time")}
    if n:
        e0, r0, y0 = samples(0, 1)
        side = np.sign(r0[0] - y0[0])  # per axis: the side the output starts from (overshoot)
        peaks: list[np.ndarray] = []  # per leaf: max |e| and max side * (y - r), per axis

        def first(a: int, b: int) -> list[float]:
            e, r, y = samples(a, b)
            peaks.append(np.concatenate([np.max(np.abs(e), axis=0), np.max(side * (y - r), axis=0)]))
            return [leaf_sum(v) for i in range(3) for v in (e[:, i] * e[:, i], np.abs(e[:, i]), e[:, i])]

        sums = pairwise_sum(first, n, limit).reshape(3, 3)  # axis x (e^2, |e|, e)
        peak = np.maximum.reduce(peaks)  # NaN anywhere stays NaN, as np.max
        means = [float(sums[i, 2]) / n for i in range(3)]
        dev = pairwise_sum(lambda a, b: [leaf_sum(np.abs(samples(a, b)[0][:, i] - means[i])) for i in range(3)], n, limit)
        tail_n = max(1, n // 4)
        tail = pairwise_sum(lambda a, b: [leaf_sum(np.abs(samples(n - tail_n + a, n - tail_n + b)[0][:, i])) for i in range(3)], tail_n, limit)
    effort = np.zeros(3)
    saturated = np.zeros(3, dtype=np.int64)
    if m:
        counts: list[np.ndarray] = []

        def ticks_leaf(a: int, b: int) -> list[float]:
            u, sat = ticks(a, b)
            counts.append(np.count_nonzero(sat, axis=0))
            return [leaf_sum(np.abs(u[:, i])) for i in range(3)]

        effort = pairwise_sum(ticks_leaf, m, limit)
        saturated = np.sum(counts, axis=0)
    for i, axis in enumerate(AXES):
        if n:
            out["rms"][axis] = float(np.sqrt(sums[i, 0] / n))
            out["mad"][axis] = float(sums[i, 1] / n)
            out["mad_about_mean"][axis] = float(dev[i] / n)
            out["max_abs"][axis] = float(peak[i])
            out["final_abs"][axis] = float(tail[i] / tail_n)
            out["overshoot"][axis] = 0.0 if side[i] == 0 else float(max(0.0, peak[3 + i]))
        else:
            for key in ("rms", "mad", "mad_about_mean", "max_abs", "final_abs", "overshoot"):
                out[key][axis] = math.nan
        out["effort"][axis] = float(effort[i] * period)
        out["saturation_time"][axis] = float(saturated[i] / m) if m else 0.0
    return out


def summarize(values: Sequence[float]) -> dict[str, float]:
    """Median and spread of a sample (for seeds): median, p25, p75, min, max, n."""
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "median": math.nan, "p25": math.nan, "p75": math.nan, "min": math.nan, "max": math.nan}
    return {
        "n": int(a.size),
        "median": float(np.median(a)),
        "p25": float(np.percentile(a, 25)),
        "p75": float(np.percentile(a, 75)),
        "min": float(a.min()),
        "max": float(a.max()),
    }
