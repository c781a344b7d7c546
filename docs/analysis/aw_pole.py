"""The literal anti-windup's integral recursion: its two unstable ranges of w_I (paper-notes section 19).

    .venv/bin/python docs/analysis/aw_pole.py

While the test |v| > alpha of eq. (8) holds, S(k) = S(k-1) + e + (u - v) with
v = w_P e + w_I (S(k-1) + e) + w_D de, i.e.

    S(k) = (1 - w_I) S(k-1) + (1 - w_P - w_I) e(k) - w_D de(k) + u(k),   |u| < alpha

so the integral's pole is 1 - w_I: stable for 0 < w_I < 2. Below 0 it runs away
(controllers note E9); above 2 it alternates in sign and grows. The test switches off
when |v| falls below alpha, which can confine the growth to a chatter. This script
measures what happens with the package's EKF-SNPID, the weights held (eta = 0), w_P = 0.3,
w_D = 0, a constant error e, 400 steps; the statistics are over steps 200-399. Writes
``docs/analysis/results/aw_pole.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from snpid.service.controllers.ekf_snpid import S_MAX, EkfSnpid  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "aw_pole.md"


def main():
    lines = ["## The literal anti-windup with the weights held: w_I against the integral", ""]
    lines.append("w_P = 0.3, w_D = 0, eta = 0 (no learning), constant error e, 400 steps; u and S over steps 200-399. "
                 f"'guard' = the integral reached the ±{S_MAX:.0e} numerical guard.\n")
    lines.append("| e | w_I | pole 1 − w_I | literal: mean u | std u | max \\|S\\| | with aw_no_cross: mean u | std u | max \\|S\\| |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for e in (0.05, 0.5, 5.0):
        for wi in (1.0, 1.9, 2.1, 3.0, 5.0):
            cells = []
            for kw in ({}, {"aw_no_cross": True}):
                c = EkfSnpid(w0=(0.3, wi, 0.0), eta=(0.0, 0.0, 0.0), **kw)
                u, s = [], []
                for _ in range(400):
                    u.append(c.update(e))
                    s.append(c.state()["sum_e_prime"])
                u_, s_ = np.array(u[200:]), np.abs(np.array(s[200:]))
                smax = "guard" if s_.max() >= S_MAX else f"{s_.max():.3g}"
                cells += [f"{u_.mean():+.3f}", f"{u_.std():.3f}", smax]
            lines.append(f"| {e:g} | {wi:g} | {1 - wi:+.1f} | " + " | ".join(cells) + " |")
    out = "\n".join(lines) + "\n"
    OUT.write_text(out)
    print(out)


if __name__ == "__main__":
    main()
