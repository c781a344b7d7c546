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
from typing import Sequence

import numpy as np

from snpid.protocol.robot import AXES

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
