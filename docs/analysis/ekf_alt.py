"""A second, independent EKF-SNPID (eq. 2-13) to test a reading the package does not offer: u = alpha tanh(v/alpha).

    /work/venv/bin/python docs/analysis/ekf_alt.py

``scaled=False`` is the literal eq. (7) u = alpha tanh(v) with eq. (8)-(9) as printed
(the package's ``variant="paper"``; checked here to agree with it to rounding where
no numerical guard acts). ``scaled=True`` reads the neuron as u = alpha tanh(v / alpha),
so v is in command units, ``|v| > alpha`` means "beyond the amplitude" and
e_s = u - v is the saturated-minus-unsaturated difference a back-calculation
expects (docs/paper-notes-controllers.md E8, listed there as open); H = sech^2(v/alpha) x.
Same causality and order as the package (E2, E3): I(k) = S(k-1) + e(k), u(k) with
w(k), then the EKF update. Output: docs/analysis/results/ekf_alt.md.
"""

from __future__ import annotations

import io
import math
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from paper_sim import PUBLISHED, Cfg, errors, mad, package_triple, rms, simulate  # noqa: E402

S_MAX = 1e15


class EkfAlt:
    def __init__(self, w0, scaled, alpha=0.3, p0=1.0, q=0.1, r=1e-4, eta=(0.1, 0.01, 0.1), limit=None):
        self.w = np.array(w0, dtype=float)
        self.scaled, self.alpha, self.r, self.eta, self.limit = scaled, alpha, r, np.array(eta, float), limit
        self.P = np.eye(3) * p0
        self.Q = np.eye(3) * q
        self.s = 0.0
        self.e_prev = 0.0

    def step(self, ref, y):
        e = ref - y
        a = self.alpha
        x = np.array([e, self.s + e, e - self.e_prev])
        v = float(self.w @ x)
        arg = v / a if self.scaled else v
        u = a * math.tanh(arg)
        if abs(v) > a:
            self.s = x[1] + (u - v)
        else:
            self.s = x[1]
        self.s = max(-S_MAX, min(S_MAX, self.s))
        sech2 = 1.0 - math.tanh(arg) ** 2
        H = (sech2 if self.scaled else a * sech2) * x
        PH = self.P @ H
        den = self.r + float(H @ PH)
        if den > 0 and math.isfinite(den):
            K = PH / den
            self.w = self.w + self.eta * K * e
            self.P = self.P - np.outer(K, PH) + self.Q
        self.e_prev = e
        if self.limit is not None:
            u = max(-self.limit, min(self.limit, u))
        return u


def triple(seed, scaled, eta=(0.1, 0.01, 0.1), limit=None):
    """Same initial weights as the package for this seed: U(0, 1) from default_rng([seed, axis])."""
    out = []
    for i in range(3):
        w0 = np.random.default_rng([seed, i]).uniform(0.0, 1.0, size=3)
        out.append(EkfAlt(w0, scaled, eta=eta, limit=limit))
    return out


def main():
    print("## EKF-SNPID with u = α tanh(v/α) (not in the package), seeds 0-9\n")
    # 1. the literal implementation here agrees with the package
    for scn, d in (("sinusoid", 82.0),):
        diffs = []
        for seed in range(3):
            a = simulate(Cfg(scenario=scn, duration=d), triple(seed, False))["pose"]
            b = simulate(Cfg(scenario=scn, duration=d), package_triple("ekf-snpid", {}, seed))["pose"]
            diffs.append(float(np.max(np.abs(a - b))))
        print(f"Check: this file's literal EKF-SNPID vs the package's `paper` variant, {scn}, seeds 0-2: max |pose diff| = {max(diffs):.1e}\n")
    print("| scenario | reading | fail | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scn, d, limit in (("sinusoid", 82.0, None), ("rose", 76.0, None)):
        pub = PUBLISHED[scn]["ekf-snpid"]
        print(f"| {scn} | published | | " + " | ".join(f"{v:.3e}" for v in pub["rms"] + pub["mad"]) + " |")
        for scaled in (False, True):
            rs, ds, fails = [], [], 0
            for seed in range(10):
                e = errors(simulate(Cfg(scenario=scn, duration=d), triple(seed, scaled, limit=limit)), "pre")
                r, m = rms(e), mad(e)
                if not np.all(np.isfinite(r)) or np.max(r) > 1.0:
                    fails += 1
                    continue
                rs.append(r)
                ds.append(m)
            label = "α tanh(v/α)" if scaled else "α tanh(v) (literal)"
            if rs:
                R, D = np.median(rs, axis=0), np.median(ds, axis=0)
                cells = [f"{R[i]:.2e} ({R[i] / pub['rms'][i]:.2f})" for i in range(3)] + [f"{D[i]:.2e} ({D[i] / pub['mad'][i]:.2f})" for i in range(3)]
            else:
                cells = ["nan"] * 6
            print(f"| {scn} @{d:.0f} s | {label} | {fails}/10 | " + " | ".join(cells) + " |")
    # trapezoid, eq. 27
    print("\n### Trapezoid (u limit 0.3, 60 s): eq. (27) percent errors vs the package's PID and PID-AW, median over seeds\n")
    sys.path.insert(0, str(HERE.parents[1]))
    from snpid.service.scenarios import SCENARIOS

    sc = SCENARIOS["trapezoid"]
    cfg = Cfg(scenario="trapezoid", duration=60.0)
    base = {}
    for c in ("pid", "pid-aw"):
        e = errors(simulate(cfg, package_triple(c, sc.params_for(c, {}), 0)), "pre")
        base[c] = (rms(e), mad(e))
    print("| reading | vs | %RMS x | %RMS y | %RMS θ | %MAD x | %MAD y | %MAD θ | fail |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scaled in (False, True):
        P = {c: [] for c in base}
        fails = 0
        for seed in range(10):
            e = errors(simulate(cfg, triple(seed, scaled, limit=0.3)), "pre")
            r, m = rms(e), mad(e)
            if not np.all(np.isfinite(r)) or np.max(r) > 10:
                fails += 1
                continue
            for c, (rb, mb) in base.items():
                P[c].append(np.concatenate([(rb - r) / rb * 100, (mb - m) / mb * 100]))
        for c in base:
            med = np.median(P[c], axis=0) if P[c] else [math.nan] * 6
            label = "α tanh(v/α)" if scaled else "α tanh(v) (literal)"
            print(f"| {label} | {c} | " + " | ".join(f"{v:+.0f} %" for v in med) + f" | {fails}/10 |")


if __name__ == "__main__":
    buf = io.StringIO()
    with redirect_stdout(buf):
        main()
    text = buf.getvalue()
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "ekf_alt.md").write_text("<!-- /work/venv/bin/python docs/analysis/ekf_alt.py -->\n" + text)
    sys.stdout.write(text)
