"""EKF-SNPID 'paper' vs the safeguarded variants on a trivial integrator plant.

    PYTHONPATH=. python benchmarks/controller_variants.py [--seeds 50] [--steps 2000]

Plant, one axis: y(k+1) = y(k) + 0.05 u(k) (the kinematic base, T = 0.05 s,
no saturation beyond the controller's own). Paper parameters (Sec. 4.1),
random initial weights U(0, 1) from seeds 0..N-1. References, per step k:

* ``step``    r = 1.0
* ``offset``  r = 3.0   (far beyond alpha: the neuron saturates for ~200 steps,
  as in the paper's trapezoid test with offsets)
* ``ramp``    r = 0.005 k       (needs u = 0.1, a third of alpha)
* ``sine``    r = 0.2 sin(0.05 k)  (needs |u| <= 0.2)

Per run we flag: ``ki<0`` (the integral weight ever negative; all start >= 0),
``kp<0``, ``no-conv`` (RMS error over the last quarter > 0.05), ``diverged``
(|e| ever > 10 max|r| + 1), ``P-bad`` (P ever non-finite or not positive
definite, checked every 10 steps), ``guard`` (a numerical guard fired: in these
runs always the integral reaching its +-1e15 clip). Prints a markdown table.

``--baselines`` prints instead the same references for all five controllers
with their registry defaults (and the HR-PIDNN / BP-PIDNN parameter choices we
compared), over the same seeds: the evidence for the defaults we chose where
the paper gives none.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from snpid.service.controllers import make_axis_controller

REFS = {
    "step": lambda k: 1.0,
    "offset": lambda k: 3.0,
    "ramp": lambda k: 0.005 * k,
    "sine": lambda k: 0.2 * math.sin(0.05 * k),
}

VARIANTS = {
    "paper": {},
    "paper, eta order (e, de, I)": {"eta": (0.1, 0.1, 0.01)},
    "paper + nonneg_gains": {"nonneg_gains": True},
    "paper + aw_no_cross": {"aw_no_cross": True},
    "paper + p_max=30": {"p_max": 30.0},
    "backcalc=linear only": {"backcalc": "linear"},
    "backcalc=hard only": {"backcalc": "hard"},
    "hard + aw_no_cross": {"backcalc": "hard", "aw_no_cross": True},
    "safe (hard + no_cross + nonneg)": {"variant": "safe"},
    "safe, backcalc=linear": {"variant": "safe", "backcalc": "linear"},
    "safe, backcalc=paper": {"variant": "safe", "backcalc": "paper"},
    "safe + p_max=30": {"variant": "safe", "p_max": 30.0},
}


def pd_ok(p: np.ndarray) -> bool:
    if not np.all(np.isfinite(p)):
        return False
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return False
    return True


def run(params: dict, ref, seed: int, steps: int, check_every: int = 10) -> dict:
    c = make_axis_controller("ekf-snpid", "x", params, seed=seed)
    y = 0.0
    rmax = max(abs(ref(k)) for k in range(1, steps + 1))
    flags = {"ki<0": False, "kp<0": False, "diverged": False, "P-bad": False, "guard": False}
    sq_tail = 0.0
    tail0 = steps - steps // 4
    int_max = 0.0
    ptr_max = 0.0
    for k in range(1, steps + 1):
        e = ref(k) - y
        u = c.update(e)
        y += 0.05 * u
        kp, ki, _ = c.weights
        if ki < 0.0:
            flags["ki<0"] = True
        if kp < 0.0:
            flags["kp<0"] = True
        if abs(e) > 10 * rmax + 1:
            flags["diverged"] = True
        if k > tail0:
            sq_tail += e * e
        if k % check_every == 0 and not flags["P-bad"]:
            if not pd_ok(c.covariance):
                flags["P-bad"] = True
        st = c.state()
        int_max = max(int_max, abs(st["integral"]))
        ptr_max = max(ptr_max, st["p_trace"])
    flags["guard"] = c.guards > 0
    rms_tail = math.sqrt(sq_tail / (steps - tail0))
    flags["no-conv"] = not rms_tail <= 0.05
    return {**flags, "rms_tail": rms_tail, "int_max": int_max, "ptr_max": ptr_max}


BASELINES = {
    "pid": ("pid", {}),
    "pid-aw": ("pid-aw", {}),
    "ekf-snpid paper": ("ekf-snpid", {}),
    "ekf-snpid safe": ("ekf-snpid", {"variant": "safe"}),
    "bp-pidnn (default)": ("bp-pidnn", {}),
    "bp-pidnn jacobian=sign": ("bp-pidnn", {"jacobian": "sign"}),
    "bp-pidnn eta x5": ("bp-pidnn", {"eta_out": 0.01, "eta_hidden": 0.0025}),
    "hr-pidnn (default K=1)": ("hr-pidnn", {}),
    "hr-pidnn K=0.3": ("hr-pidnn", {"k_gain": 0.3}),
    "hr-pidnn K=0.12 (Liu)": ("hr-pidnn", {"k_gain": 0.12}),
}


def baselines(seeds: int, steps: int) -> None:
    print("| controller | ref | diverged | no-conv | median tail RMS | max tail RMS |")
    print("|---|---|---|---|---|---|")
    tail0 = steps - steps // 4
    for label, (name, params) in BASELINES.items():
        for rname, ref in REFS.items():
            rmax = max(abs(ref(k)) for k in range(1, steps + 1))
            tails, div = [], 0
            for seed in range(seeds):
                c = make_axis_controller(name, "x", params, seed=seed)
                y, sq, bad = 0.0, 0.0, False
                for k in range(1, steps + 1):
                    e = ref(k) - y
                    y += 0.05 * c.update(e)
                    bad = bad or abs(e) > 10 * rmax + 1
                    if k > tail0:
                        sq += e * e
                tails.append(math.sqrt(sq / (steps - tail0)))
                div += bad
            nc = sum(not t <= 0.05 for t in tails)
            print(f"| {label} | {rname} | {div}/{seeds} | {nc}/{seeds} | {np.median(tails):.2e} | {max(tails):.2e} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--variants", nargs="*", default=None, help="subset of variant labels")
    ap.add_argument("--baselines", action="store_true", help="all five controllers instead of the variants")
    args = ap.parse_args()
    if args.baselines:
        t0 = time.perf_counter()
        print(f"seeds 0..{args.seeds - 1}, {args.steps} steps, integrator y+=0.05u, registry defaults\n")
        baselines(args.seeds, args.steps)
        print(f"\n({time.perf_counter() - t0:.1f} s)")
        return
    names = args.variants or list(VARIANTS)
    t0 = time.perf_counter()
    print(f"seeds 0..{args.seeds - 1}, {args.steps} steps, integrator y+=0.05u, paper parameters\n")
    print("| variant | ref | ki<0 | kp<0 | no-conv | diverged | P-bad | guard | median tail RMS | max tail RMS | max abs integral | max tr P |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        params = VARIANTS[name]
        for rname, ref in REFS.items():
            res = [run(params, ref, s, args.steps) for s in range(args.seeds)]
            n = len(res)

            def cnt(key: str) -> str:
                return f"{sum(r[key] for r in res)}/{n}"

            tails = [r["rms_tail"] for r in res]
            print(
                f"| {name} | {rname} | {cnt('ki<0')} | {cnt('kp<0')} | {cnt('no-conv')} | {cnt('diverged')} "
                f"| {cnt('P-bad')} | {cnt('guard')} | {np.median(tails):.2e} | {max(tails):.2e} "
                f"| {max(r['int_max'] for r in res):.3g} | {max(r['ptr_max'] for r in res):.3g} |"
            )
    print(f"\n({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
