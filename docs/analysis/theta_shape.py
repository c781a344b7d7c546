"""What the EKF-SNPID heading numbers say about the shape of the heading approach.

    .venv/bin/python docs/analysis/theta_shape.py

Writes ``docs/analysis/results/theta_shape.md``. Pure arithmetic on sampled shapes, no
simulation; our numbers are the ones ``snpid paper`` prints (docs/paper-results.txt).

With theta_r = pi/8 (Table 1) or pi/4 (Table 2) and the robot starting at theta = 0, the
EKF-SNPID heading error is a one-signed approach from A = theta_r to ~0. Its command is
bounded by alpha = 0.3 rad/s, so the fastest approach is a ramp lasting tau_min = A/alpha.
For a linear ramp of duration tau (e = A (1 - t/tau), then 0) or an exponential
A exp(-t/tau), sampled every T over D s, RMS grows as sqrt(tau), mean|e| as tau, and
mean|e - mean(e)| ~ 2 mean|e| for tau << D.

Each published number, on its own, implies a tau; if the published RMS and MAD come from
one such approach, the two taus agree. The tables show which MAD reading makes them agree.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "theta_shape.md"
T = 0.05
ALPHA = 0.3
PUBLISHED = {"Table 1 (sinusoid, 82 s)": (math.pi / 8, 82.0, 5.0092e-2, 1.9203e-2), "Table 2 (rose, 76 s)": (math.pi / 4, 76.0, 1.2650e-1, 3.4104e-2)}
# ours, EKF-SNPID with only w >= 0 (docs/paper-results.txt): RMS, mean|e|, mean|e - mean(e)|
OURS = {"Table 1 (sinusoid, 82 s)": (4.431e-2, 8.432e-3, 1.552e-2), "Table 2 (rose, 76 s)": (8.723e-2, 1.461e-2, 2.788e-2)}


def ramp(a, tau, d):
    t = np.arange(int(round(d / T))) * T
    return np.where(t < tau, a * (1 - t / tau), 0.0)


def expo(a, tau, d):
    t = np.arange(int(round(d / T))) * T
    return a * np.exp(-t / tau)


SHAPES = {"linear ramp (the rate-limited shape)": ramp, "exponential A exp(-t/tau) (a linear loop)": expo}


def measures(e):
    return math.sqrt(float(np.mean(e * e))), float(np.mean(np.abs(e))), float(np.mean(np.abs(e - e.mean())))


def tau_for(a, d, target, which, shape=ramp):
    """Time constant (s) of ``shape`` whose measure ``which`` (0 RMS, 1 mean|e|, 2 mean|e-mean|) equals ``target``."""
    lo, hi = 1e-3, d
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if measures(shape(a, mid, d))[which] < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def main():
    lines = ["## The EKF-SNPID heading approach: the time constant tau each number implies", ""]
    lines.append("tau_min = theta_r / alpha, the fastest ramp alpha = 0.3 rad/s allows. Each cell: tau (s) and tau/tau_min. "
                 "If the published RMS and MAD come from one approach of that shape, their taus agree; "
                 "the MAD column that agrees with the RMS column is the reading the shape supports.\n")
    for shape_name, shape in SHAPES.items():
        lines.append(f"**{shape_name}**\n")
        lines.append("| table | tau_min | published RMS | published MAD as mean\\|e\\| | published MAD as mean\\|e − ē\\| | ours RMS | ours mean\\|e\\| | ours mean\\|e − ē\\| |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for name, (a, d, rms, mad) in PUBLISHED.items():
            tmin = a / ALPHA
            cells = [tau_for(a, d, rms, 0, shape), tau_for(a, d, mad, 1, shape), tau_for(a, d, mad, 2, shape)] + [tau_for(a, d, v, i, shape) for i, v in enumerate(OURS[name])]
            lines.append(f"| {name} | {tmin:.2f} s | " + " | ".join(f"{c:.2f} s ({c / tmin:.1f}×)" for c in cells) + " |")
        lines.append("")
    lines.append("Rate-bound ramp (tau = tau_min): " + "; ".join(
        f"{name}: RMS {measures(ramp(a, a / ALPHA, d))[0]:.3e}, mean|e| {measures(ramp(a, a / ALPHA, d))[1]:.3e}, mean|e − ē| {measures(ramp(a, a / ALPHA, d))[2]:.3e}"
        for name, (a, d, _r, _m) in PUBLISHED.items()) + ".")
    out = "\n".join(lines) + "\n"
    OUT.write_text(out)
    print(out)


if __name__ == "__main__":
    main()
