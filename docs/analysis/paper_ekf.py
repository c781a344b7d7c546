"""EKF-SNPID (and the Sec. 4.2 / 4.3 studies) against the paper, run through the package itself.

    /work/venv/bin/python docs/analysis/paper_ekf.py ekf        # Tables 1-2 EKF-SNPID rows: variants x seeds 0-9
    /work/venv/bin/python docs/analysis/paper_ekf.py init       # initial weights and eta order (input numbering)
    /work/venv/bin/python docs/analysis/paper_ekf.py trapezoid  # Sec. 4.2 / Fig. 17 percent errors (eq. 27)
    /work/venv/bin/python docs/analysis/paper_ekf.py exp        # Tables 3-4 scenarios in simulation (reference only)
    /work/venv/bin/python docs/analysis/paper_ekf.py start      # Sec. 4.3: start at the origin or at the rose centre
    /work/venv/bin/python docs/analysis/paper_ekf.py all

Each run is the package's own in-process lockstep run (``snpid.service.options.build_loop``
+ ``snpid.plant_sim.youbot.YoubotPlant`` ideal plant, no latency, no watchdog +
``snpid.service.driver.run_lockstep``), with the scenario duration overridden; metrics
are ``ControlLoop.metrics()`` (RMS, MAD = mean|e|, heading error wrapped). Seeds
0-9. Failure: see ``run``. Output also goes to
``docs/analysis/results/ekf_<name>.md``.
"""

from __future__ import annotations

import io
import math
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from paper_sim import PUBLISHED  # noqa: E402
from snpid.plant_sim.youbot import YoubotPlant  # noqa: E402
from snpid.protocol.robot import AXES, geometry  # noqa: E402
from snpid.service.controllers import CONTROLLERS  # noqa: E402
from snpid.service.driver import run_lockstep  # noqa: E402
from snpid.service.options import ControllerOptions, build_loop  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
SEEDS = range(10)
# Best-fitting durations (docs/analysis/paper_fit.py duration): theta of the PID rows
FIT_D = {"sinusoid": 82.0, "rose": 76.0}


def run(scenario, controller, seed=0, params=None, duration=None):
    """One package run; returns (rms[3], mad[3], failed, loop).

    failed: a non-finite RMS, a heading RMS > 1 rad (the robot spins: a wrapped error of a
    spinning robot has RMS ~ pi/sqrt(3) = 1.8), or an x/y RMS > 1 m (> 10 m on the
    trapezoid, whose 3 m offset alone gives ~1 m).
    """
    o = ControllerOptions(scenario=scenario, controller=controller, duration=duration, seed=seed, params=params or {}, mode="inprocess")
    loop, s = build_loop(o)
    plant = YoubotPlant(geometry(s.geometry), seed=0, watchdog=None)
    run_lockstep(loop, s.steps, s.period, plant.lockstep_step)
    m = loop.metrics()
    r = np.array([m["rms"][a] for a in AXES], dtype=float)
    d = np.array([m["mad"][a] for a in AXES], dtype=float)
    xy_max = 10.0 if scenario == "trapezoid" else 1.0
    failed = (not np.all(np.isfinite(r))) or bool(r[2] > 1.0) or bool(max(r[0], r[1]) > xy_max)
    return r, d, failed, loop


def supported(controller, params):
    return all(k in CONTROLLERS[controller].defaults for k in params)


EKF_VARIANTS = {
    "paper (default)": {},
    "safe": {"variant": "safe"},
    "paper + aw_no_cross": {"aw_no_cross": True},
    "paper + nonneg_gains": {"nonneg_gains": True},
    "backcalc=hard": {"backcalc": "hard"},
    "backcalc=linear": {"backcalc": "linear"},
}


def seeds_table(scenario, controller, params, duration, seeds=SEEDS):
    rs, ds, fails = [], [], 0
    for sd in seeds:
        r, d, f, _ = run(scenario, controller, sd, params, duration)
        rs.append(r)
        ds.append(d)
        fails += int(f)
    return np.array(rs), np.array(ds), fails


def _cell(vals, pub=None):
    v = vals[np.isfinite(vals)]
    if v.size == 0:
        return "nan"
    med, lo, hi = np.median(v), np.percentile(v, 25), np.percentile(v, 75)
    s = f"{med:.2e} [{lo:.1e}, {hi:.1e}]"
    if pub is not None:
        s += f" ({med / pub:.2f})"
    return s


def _ok(rs, ds, xy_max=1.0):
    r = np.nan_to_num(rs, nan=np.inf)
    keep = (r[:, 2] <= 1.0) & (np.max(r[:, :2], axis=1) <= xy_max)
    return rs[keep], ds[keep]


def cmd_ekf():
    print("## EKF-SNPID rows of Tables 1-2 (seeds 0-9; median [p25, p75] over the non-failed seeds, ratio median/published)\n")
    print("Failure = a non-finite RMS, heading RMS > 1 rad (spinning) or x/y RMS > 1 m. Durations: the θ-fitted 82 s / 76 s of the best reading, "
          "and the package's 80 s.\n")
    for scenario in ("sinusoid", "rose"):
        pub = PUBLISHED[scenario]["ekf-snpid"]
        for duration in (FIT_D[scenario], 80.0):
            print(f"### {scenario}, {duration:.0f} s\n")
            print("| controller | fail | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |")
            print("|---|---|---|---|---|---|---|---|")
            print("| published EKF-SNPID | | " + " | ".join(f"{v:.3e}" for v in pub["rms"] + pub["mad"]) + " |")
            ppid = PUBLISHED[scenario]["pid"]
            print("| published PID | | " + " | ".join(f"{v:.3e}" for v in ppid["rms"] + ppid["mad"]) + " |")
            r, d, _, _ = run(scenario, "pid", 0, {}, duration)
            print("| ours PID | 0/1 | " + " | ".join(f"{v:.3e} ({v / p:.2f})" for v, p in zip(list(r) + list(d), ppid["rms"] + ppid["mad"])) + " |")
            for label, params in EKF_VARIANTS.items():
                if not supported("ekf-snpid", params):
                    print(f"| ekf-snpid {label} | (parameter not in the registry) |||||||")
                    continue
                rs, ds, fails = seeds_table(scenario, "ekf-snpid", params, duration)
                rok, dok = _ok(rs, ds)
                cells = [_cell(rok[:, a], pub["rms"][a]) for a in range(3)] + [_cell(dok[:, a], pub["mad"][a]) for a in range(3)]
                print(f"| ekf-snpid {label} | {fails}/10 | " + " | ".join(cells) + " |")
            for name in ("bp-pidnn", "hr-pidnn"):
                pb = PUBLISHED[scenario][name]
                rs, ds, fails = seeds_table(scenario, name, {}, duration)
                rok, dok = _ok(rs, ds)
                cells = [_cell(rok[:, a], pb["rms"][a]) for a in range(3)] + [_cell(dok[:, a], pb["mad"][a]) for a in range(3)]
                print(f"| {name} (ratio vs its own row) | {fails}/10 | " + " | ".join(cells) + " |")
            print()
    # what the failures are
    print("### What a failure looks like (paper variant, rose, 76 s)\n")
    for sd in range(3):
        r, d, f, loop = run("rose", "ekf-snpid", sd, {}, FIT_D["rose"])
        th = np.array(loop.sample_pose).reshape(-1, 3)[:, 2]
        st = loop.controllers[2].state()
        print(f"- seed {sd}: RMS θ {r[2]:.3f}; θ at 10/20/40/76 s = {th[200]:.2f}/{th[400]:.2f}/{th[800]:.2f}/{th[-1]:.2f} rad; "
              f"final θ-axis KP {st['kp']:.3f}, KI {st['ki']:.4f}, KD {st['kd']:.3f}, integral {st['integral']:.3g}, u {st['u']:.3f}")


def cmd_init():
    print("## Initial weights and the input numbering (eta order), paper variant, seeds 0-9\n")
    print("`eta` is given in weight order (KP, KI, KD). The text's numbering (x2 = integral) gives (0.1, 0.01, 0.1) (package); "
          "the equation labels (x2 = difference, eq. 4; x3 = sum, eq. 5) give (0.1, 0.1, 0.01).\n")
    cases = {
        "w0 ~ U(0,1), eta (0.1, 0.01, 0.1) [package]": {},
        "w0 ~ U(0,1), eta (0.1, 0.1, 0.01) [equation labels]": {"eta": [0.1, 0.1, 0.01]},
        "w0 ~ U(-1,1)": {"w0_low": -1.0, "w0_high": 1.0},
        "w0 ~ U(0,0.1)": {"w0_low": 0.0, "w0_high": 0.1},
        "w0 ~ U(0,0.5)": {"w0_low": 0.0, "w0_high": 0.5},
        "w0 = PID gains of Sec. 4.1": {"w0": {"x": [0.3, 0.2, 0.1], "y": [0.3, 0.2, 0.1], "theta": [0.2, 0.1, 0.05]}},
        "safe, w0 ~ U(0,1), eta (0.1, 0.1, 0.01)": {"variant": "safe", "eta": [0.1, 0.1, 0.01]},
    }
    for scenario in ("sinusoid", "rose"):
        pub = PUBLISHED[scenario]["ekf-snpid"]
        duration = FIT_D[scenario]
        print(f"### {scenario}, {duration:.0f} s\n")
        print("| case | fail | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |")
        print("|---|---|---|---|---|---|---|---|")
        print("| published EKF-SNPID | | " + " | ".join(f"{v:.3e}" for v in pub["rms"] + pub["mad"]) + " |")
        for label, params in cases.items():
            if not supported("ekf-snpid", params):
                print(f"| {label} | (parameter not in the registry) |||||||")
                continue
            rs, ds, fails = seeds_table(scenario, "ekf-snpid", params, duration)
            rok, dok = _ok(rs, ds)
            cells = [_cell(rok[:, a], pub["rms"][a]) for a in range(3)] + [_cell(dok[:, a], pub["mad"][a]) for a in range(3)]
            print(f"| {label} | {fails}/10 | " + " | ".join(cells) + " |")
        print()


def pct(base, prop):
    return (base - prop) / base * 100.0 if base != 0 else math.nan


def cmd_trapezoid():
    print("## Sec. 4.2 trapezoid (u limit 0.3): percent errors of eq. (27), EKF-SNPID vs PID and vs PID-AW\n")
    print("Positive = EKF-SNPID better. The paper (Fig. 17): all twelve positive. EKF-SNPID: median over seeds 0-9 of the "
          "percent error, and how many seeds have all six of that comparison positive.\n")
    aw = {"pid-aw tt=0.1 s (per-step 0.5, package)": {}, "pid-aw per-step gain 0.1 (tt=0.5 s)": {"tt": 0.5}, "pid-aw Kb=0.1/s (tt=10 s)": {"tt": 10.0}}
    for duration in (60.0, 40.0, 100.0):
        print(f"### {duration:.0f} s\n")
        rp, dp, fp, _ = run("trapezoid", "pid", 0, {}, duration)
        print("| controller | fail | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |")
        print("|---|---|---|---|---|---|---|---|")
        print(f"| pid | {int(fp)}/1 | " + " | ".join(f"{v:.3e}" for v in list(rp) + list(dp)) + " |")
        awres = {}
        for label, params in aw.items():
            r, d, f, _ = run("trapezoid", "pid-aw", 0, params, duration)
            awres[label] = (r, d)
            print(f"| {label} | {int(f)}/1 | " + " | ".join(f"{v:.3e}" for v in list(r) + list(d)) + " |")
        ekf = {}
        for label, params in (("ekf-snpid paper", {}), ("ekf-snpid safe", {"variant": "safe"})):
            rs, ds, fails = seeds_table("trapezoid", "ekf-snpid", params, duration)
            ekf[label] = (rs, ds, fails)
            print(f"| {label} (median) | {fails}/10 | " + " | ".join(_cell(rs[:, a]) for a in range(3)) + " | " + " | ".join(_cell(ds[:, a]) for a in range(3)) + " |")
        print("\n| comparison | %RMS x | %RMS y | %RMS θ | %MAD x | %MAD y | %MAD θ | seeds with all 6 > 0 | x per seed: %RMS, %MAD range |")
        print("|---|---|---|---|---|---|---|---|---|")
        bases = {"PID": (rp, dp)}
        bases.update({k.split(" (")[0] + (" [" + k.split("(")[1].rstrip(")") + "]" if "(" in k else ""): v for k, v in awres.items()})
        for elabel, (rs, ds, _) in ekf.items():
            for blabel, (rb, db) in bases.items():
                P = np.array([[pct(rb[a], rs[i, a]) for a in range(3)] + [pct(db[a], ds[i, a]) for a in range(3)] for i in range(len(rs))])
                allpos = int(np.sum(np.all(P > 0, axis=1)))
                med = np.nanmedian(P, axis=0)
                rng_ = f"[{P[:, 0].min():+.0f}, {P[:, 0].max():+.0f}] %, [{P[:, 3].min():+.0f}, {P[:, 3].max():+.0f}] %"
                print(f"| {elabel} vs {blabel} | " + " | ".join(f"{v:+.0f} %" for v in med) + f" | {allpos}/10 | {rng_} |")
        print()


def cmd_exp():
    print("## Sec. 4.3 scenarios in simulation (reference only: Tables 3-4 are real-robot runs)\n")
    print("Ideal plant (no latency, noise or lag), youBot wheel limit, u limit 0.3, experiment gains (PID-AW KP 1.5/1.5/0.5, "
          "KI 0.5/0.5/0.3, KD 0.01; EKF eta (0.2, 0.01, 0.2)). 40 s is the package's duration.\n")
    for scenario in ("exp-sinusoid", "exp-rose"):
        for duration in (40.0, 60.0):
            print(f"### {scenario}, {duration:.0f} s\n")
            print("| controller | fail | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |")
            print("|---|---|---|---|---|---|---|---|")
            for c in ("pid-aw", "ekf-snpid"):
                pb = PUBLISHED[scenario][c]
                print(f"| published {c} | | " + " | ".join(f"{v:.3e}" for v in pb["rms"] + pb["mad"]) + " |")
            pb = PUBLISHED[scenario]["pid-aw"]
            r, d, f, _ = run(scenario, "pid-aw", 0, {}, duration)
            print(f"| pid-aw | {int(f)}/1 | " + " | ".join(f"{v:.3e} ({v / p:.2f})" for v, p in zip(list(r) + list(d), pb["rms"] + pb["mad"])) + " |")
            pe = PUBLISHED[scenario]["ekf-snpid"]
            for label, params in (("ekf-snpid paper", {}), ("ekf-snpid safe", {"variant": "safe"})):
                rs, ds, fails = seeds_table(scenario, "ekf-snpid", params, duration)
                rok, dok = _ok(rs, ds)
                print(f"| {label} | {fails}/10 | " + " | ".join(_cell(rok[:, a], pe["rms"][a]) for a in range(3)) + " | " + " | ".join(_cell(dok[:, a], pe["mad"][a]) for a in range(3)) + " |")
            print()
    # theta of pid-aw is decoupled: the duration its theta numbers imply
    print("Duration implied by the PID-AW θ numbers alone (θ decoupled; grid 10-120 s):\n")
    for scenario in ("exp-sinusoid", "exp-rose"):
        o = ControllerOptions(scenario=scenario, controller="pid-aw", duration=121.0, seed=0, params={}, mode="inprocess")
        loop, s = build_loop(o)
        plant = YoubotPlant(geometry(s.geometry), seed=0, watchdog=None)
        run_lockstep(loop, s.steps, s.period, plant.lockstep_step)
        pb = PUBLISHED[scenario]["pid-aw"]
        best = None
        for dd in range(10, 121):
            m = loop.metrics(duration=dd - 1e-6)
            sc = (abs(math.log(m["rms"]["theta"] / pb["rms"][2])) + abs(math.log(m["mad"]["theta"] / pb["mad"][2]))) / 2
            if best is None or sc < best[1]:
                best = (dd, sc, m["rms"]["theta"], m["mad"]["theta"])
        print(f"- {scenario}: {best[0]} s (score {best[1]:.3f}; θ RMS {best[2]:.3e} vs {pb['rms'][2]:.3e}, MAD {best[3]:.3e} vs {pb['mad'][2]:.3e})")


def cmd_start():
    print("## Sec. 4.3 start pose: where did the robot start? (simulation, 40 s, seeds 0-9 for EKF-SNPID safe)\n")
    print("The package starts every run at the origin. The experiment rose is centred at (2.5, 2.5). Same loop as the "
          "package (docs/analysis/paper_sim.py, checked equal to run_lockstep), paper-exp geometry, youBot wheel limit, "
          "u limit 0.3, experiment gains. *sat until*: last tick with |u| = 0.3 on any axis (PID-AW; the paper: "
          "\"reached the saturation limits in the first 4 seconds\").\n")
    from paper_sim import Cfg, errors, mad as _mad, package_triple, rms as _rms, simulate
    from snpid.service.scenarios import SCENARIOS

    print("| scenario | start | controller | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ | sat until |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scenario in ("exp-rose", "exp-sinusoid"):
        sc = SCENARIOS[scenario]
        for c in ("pid-aw", "ekf-snpid"):
            pb = PUBLISHED[scenario][c]
            print(f"| {scenario} | published | {c} | " + " | ".join(f"{v:.3e}" for v in pb["rms"] + pb["mad"]) + " | |")
        for start in (("origin", (2.5, 2.5, 0.0)) if scenario == "exp-rose" else ("origin",)):
            cfg = Cfg(scenario=scenario, duration=40.0, geometry="paper-exp", wheel_limit=0.8 / 0.0475, start=start)
            for c, params, seeds in (("pid-aw", {}, [0]), ("ekf-snpid safe", {"variant": "safe"}, list(SEEDS))):
                name = c.split()[0]
                rs, ds, sat = [], [], None
                for sd in seeds:
                    out = simulate(cfg, package_triple(name, sc.params_for(name, params), sd))
                    e = errors(out, "pre")
                    rs.append(_rms(e))
                    ds.append(_mad(e))
                    if name == "pid-aw":
                        hit = np.nonzero(np.any(np.abs(out["u"]) >= 0.3 - 1e-9, axis=1))[0]
                        sat = f"{hit.max() * 0.05:.1f} s" if hit.size else "never"
                r, d = np.median(rs, axis=0), np.median(ds, axis=0)
                print(f"| {scenario} | {start} | {c} | " + " | ".join(f"{v:.3e}" for v in list(r) + list(d)) + f" | {sat or ''} |")


COMMANDS = {"ekf": cmd_ekf, "init": cmd_init, "trapezoid": cmd_trapezoid, "exp": cmd_exp, "start": cmd_start}


def main(argv):
    names = argv[1:] or ["all"]
    if names == ["all"]:
        names = list(COMMANDS)
    OUT.mkdir(exist_ok=True)
    for name in names:
        buf = io.StringIO()
        with redirect_stdout(buf):
            COMMANDS[name]()
        text = buf.getvalue()
        (OUT / f"ekf_{name}.md").write_text(f"<!-- /work/venv/bin/python docs/analysis/paper_ekf.py {name} -->\n" + text)
        sys.stdout.write(text + "\n")


if __name__ == "__main__":
    main(sys.argv)
