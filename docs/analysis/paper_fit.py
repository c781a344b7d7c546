"""How (and whether) the paper's published numbers reproduce: one function per hypothesis, markdown out.

    /work/venv/bin/python docs/analysis/paper_fit.py check        # this loop == the package's run_lockstep
    /work/venv/bin/python docs/analysis/paper_fit.py pid          # readings 1-7 for the PID rows of Tables 1-2
    /work/venv/bin/python docs/analysis/paper_fit.py duration     # score vs duration, base reading
    /work/venv/bin/python docs/analysis/paper_fit.py mad          # MAD definitions x sampling conventions
    /work/venv/bin/python docs/analysis/paper_fit.py diag         # diagnostic only: x/y gains the published numbers imply
    /work/venv/bin/python docs/analysis/paper_fit.py all          # all of the above

Every subcommand prints markdown and also writes it to ``docs/analysis/results/<name>.md``.

Score: mean |log(ours / published)| over the published numbers compared (12 for the
PID rows of Tables 1-2: RMS and MAD of x, y, theta on the sinusoid and the rose);
0.1 is "about 10 % off on average". Durations are fitted on a 1 s grid, 20-120 s.
Published values are the printed ones; no published parameter is tuned (``diag``
alone rescales gains, to characterise the published numbers, and says so).
"""

from __future__ import annotations

import io
import math
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_sim import (  # noqa: E402
    MADS,
    PUBLISHED,
    TABLE_HEAD,
    Cfg,
    errors,
    mad,
    package_triple,
    pid_triple,
    prefix_metrics,
    published_row,
    rms,
    score,
    simulate,
    table_row,
)

OUT = Path(__file__).resolve().parent / "results"
GRID = list(range(20, 121))
SCN = ("sinusoid", "rose")


# ---------------------------------------------------------------------------- hypotheses
def h(name, cfg=None, pid=None, samples="pre", mad_kind="mean_abs", group=""):
    return {"name": name, "cfg": cfg or {}, "pid": pid or {}, "samples": samples, "mad": mad_kind, "group": group}


def hyp_k():
    """1. k read as time in seconds (the package) or as the step index (t = kT, formulas evaluated at k)."""
    return [h("k = t [s] (package)", group="1 k"), h("k = step index", {"kmode": "step"}, group="1 k")]


def hyp_samples():
    """3. Which samples enter the metrics, and y(k) vs y(k+1)."""
    return [
        h("samples k=0..N-1, before the step (package)", group="3 samples"),
        h("samples k=1..N-1 (k=0 dropped)", samples="pre-no0", group="3 samples"),
        h("samples k=1..N, after the plant step", samples="post", group="3 samples"),
        h("samples k=0..N", samples="all", group="3 samples"),
        h("e = r(k) - y(k+1) (one-step offset)", samples="post-rk", group="3 samples"),
    ]


def hyp_plant():
    """4. Plant discretisation and the theta in J."""
    return [
        h("exact constant body twist (package)", group="4 plant"),
        h("ZOH on eq. 15, world velocity held: x+=T*R(theta_k)v", {"plant": "zoh-world"}, group="4 plant"),
        h("J(theta_r) in eq. 23 instead of J(theta)", {"jmode": "theta_r"}, group="4 plant"),
        h("J with eq. 16 row 3 as printed (plant exact)", {"jmode": "printed"}, group="4 plant"),
        h("model linearised at theta=0 (c2d of B = M^+)", {"plant": "lin0"}, group="4 plant"),
        h("J(0) in eq. 23 (rotation ignored by the controller)", {"jmode": "zero"}, group="4 plant"),
    ]


def hyp_gains():
    """5. PID discretisation."""
    return [
        h("per-step gains, sum and difference (package)", group="5 PID law"),
        h("continuous gains: KI*T on the sum, KD/T on the difference", pid={"gains": "ct"}, group="5 PID law"),
        h("KI*T only", pid={"gains": "ki_T"}, group="5 PID law"),
        h("KD/T only", pid={"gains": "kd_T"}, group="5 PID law"),
        h("derivative on measurement", pid={"deriv": "meas"}, group="5 PID law"),
        h("trapezoid integral", pid={"integ": "trap"}, group="5 PID law"),
        h("integral of past errors only (sum_{j<k})", pid={"integ": "prev"}, group="5 PID law"),
        h("no derivative kick (e(-1) = e(0))", pid={"kick": False}, group="5 PID law"),
    ]


def hyp_start():
    """6. Initial pose."""
    return [
        h("start at the origin, theta = 0 (package)", group="6 start"),
        h("start on the trajectory (x_r, y_r, theta_r)(0)", {"start": "on-traj"}, group="6 start"),
        h("x, y on the trajectory, theta = 0", {"start": "on-traj-xy"}, group="6 start"),
    ]


def hyp_other():
    """7. Other readings the text suggests."""
    return [
        h("one extra step of command delay", {"delay": 1}, group="7 other"),
        h("PID output clipped at 0.3 (Sec. 4.2's limit) in Sec. 4.1", pid={"limit": 0.3}, group="7 other"),
        h("youBot wheel limit 0.8 m/s rim speed", {"wheel_limit": 0.8 / 0.0475}, group="7 other"),
        h("ZOH world + k=0 dropped", {"plant": "zoh-world"}, samples="pre-no0", group="7 other"),
        h("ZOH world + J(theta_r)", {"plant": "zoh-world", "jmode": "theta_r"}, group="7 other"),
        h("J(theta_r) + e = r(k) - y(k+1)", {"jmode": "theta_r"}, samples="post-rk", group="7 other"),
        h("J(theta_r) + ZOH world + KD/T", {"jmode": "theta_r", "plant": "zoh-world"}, pid={"gains": "kd_T"}, group="7 other"),
        h("no heading wrap (plain difference)", {"wrap": False}, group="7 other"),
    ]


ALL_HYP = (hyp_k, hyp_samples, hyp_plant, hyp_gains, hyp_start, hyp_other)


def evaluate(hy, grid=GRID):
    """Prefix metrics over the duration grid for both scenarios, under one reading."""
    out = {}
    for scn in SCN:
        run = simulate(Cfg(scenario=scn, duration=max(grid) + 1, **hy["cfg"]), pid_triple(**hy["pid"]))
        out[scn] = prefix_metrics(run, hy["samples"], grid, hy["mad"])
    return out


def best_duration(pm_scn, scn, axes):
    """Duration (grid) minimising the score of one scenario over ``axes``; returns (d, score)."""
    best = None
    for d, vals in pm_scn.items():
        if not all(np.all(np.isfinite(v)) for v in vals):
            continue
        s = score({scn: vals}, axes=axes)
        if best is None or s < best[1]:
            best = (d, s)
    return best if best is not None else (math.nan, math.inf)


def summarise(hy, pm):
    row = {"name": hy["name"], "group": hy["group"]}
    row["s80"] = score({s: pm[s][80] for s in SCN})
    dth = {s: best_duration(pm[s], s, (2,)) for s in SCN}
    row["d_theta"] = {s: dth[s][0] for s in SCN}
    row["s_theta_only"] = float(np.mean([dth[s][1] for s in SCN]))
    row["s_at_dtheta"] = score({s: pm[s][dth[s][0]] for s in SCN}) if all(np.isfinite(dth[s][0]) for s in SCN) else math.inf
    dall = {s: best_duration(pm[s], s, (0, 1, 2)) for s in SCN}
    row["d_all"] = {s: dall[s][0] for s in SCN}
    row["s_at_dall"] = float(np.mean([dall[s][1] for s in SCN]))
    # one common duration for both tables
    common = min(GRID, key=lambda d: score({s: pm[s][d] for s in SCN}) if all(np.all(np.isfinite(v)) for s in SCN for v in pm[s][d]) else math.inf)
    row["d_common"] = common
    row["s_common"] = score({s: pm[s][common] for s in SCN})
    row["xy_at_dtheta"] = score({s: pm[s][dth[s][0]] for s in SCN}, axes=(0, 1)) if all(np.isfinite(dth[s][0]) for s in SCN) else math.inf
    return row


def _f(v):
    return "inf" if not np.isfinite(v) else f"{v:.3f}"


def cmd_pid():
    print("## PID rows of Tables 1-2 under each reading\n")
    print("Score = mean |log(ours/published)|. *D_θ*: per-table duration fitted to the θ RMS and MAD only "
          "(θ is decoupled from x/y in the paper's equations, so it pins the run length); "
          "*D_all*: per-table duration fitted to all six numbers; *common*: one duration for both tables, all 12 numbers.\n")
    print("| group | reading | score @80 s | D_θ sin/rose | θ-only score @D_θ | score @D_θ (12) | x/y score @D_θ (8) | D_all sin/rose | score @D_all | common D | score @common |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    details = []
    for fn in ALL_HYP:
        for hy in fn():
            pm = evaluate(hy)
            r = summarise(hy, pm)
            print(f"| {r['group']} | {r['name']} | {_f(r['s80'])} | {r['d_theta']['sinusoid']}/{r['d_theta']['rose']} | {_f(r['s_theta_only'])} | "
                  f"{_f(r['s_at_dtheta'])} | {_f(r['xy_at_dtheta'])} | {r['d_all']['sinusoid']}/{r['d_all']['rose']} | {_f(r['s_at_dall'])} | {r['d_common']} | {_f(r['s_common'])} |")
            details.append((hy, pm, r))
    print("\n### Per-axis values at the θ-fitted durations (ratio ours/published in brackets)\n")
    print(TABLE_HEAD)
    for s in SCN:
        print(published_row(s))
    for hy, pm, r in details:
        for s in SCN:
            d = r["d_theta"][s]
            if not np.isfinite(d):
                continue
            rr, mm = pm[s][d]
            print(table_row(f"{hy['name']} @{d} s", s, rr, mm))
    print("\n### Per-axis values at 80 s (the package's durations)\n")
    print(TABLE_HEAD)
    for s in SCN:
        print(published_row(s))
    for hy, pm, r in details:
        for s in SCN:
            rr, mm = pm[s][80]
            print(table_row(f"{hy['name']} @80 s", s, rr, mm))


def cmd_duration():
    hy = h("package reading")
    pm = evaluate(hy)
    print("## Score vs duration, package reading (k = t, exact plant, samples k=0..N-1, MAD = mean|e|)\n")
    print("| D [s] | sin θ-only | rose θ-only | sin all 6 | rose all 6 | both θ (4) | all 12 | sin RMS θ | sin MAD θ | rose RMS θ | rose MAD θ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for d in sorted(set(list(range(20, 121, 5)) + [74, 76, 78, 82, 84, 86])):
        s_t = score({"sinusoid": pm["sinusoid"][d]}, axes=(2,))
        r_t = score({"rose": pm["rose"][d]}, axes=(2,))
        print(f"| {d} | {s_t:.3f} | {r_t:.3f} | {score({'sinusoid': pm['sinusoid'][d]}):.3f} | {score({'rose': pm['rose'][d]}):.3f} | "
              f"{score({s: pm[s][d] for s in SCN}, axes=(2,)):.3f} | {score({s: pm[s][d] for s in SCN}):.3f} | "
              f"{pm['sinusoid'][d][0][2]:.4e} | {pm['sinusoid'][d][1][2]:.4e} | {pm['rose'][d][0][2]:.4e} | {pm['rose'][d][1][2]:.4e} |")
    pub = PUBLISHED
    print(f"\npublished θ: sinusoid RMS {pub['sinusoid']['pid']['rms'][2]:.4e} MAD {pub['sinusoid']['pid']['mad'][2]:.4e}; "
          f"rose RMS {pub['rose']['pid']['rms'][2]:.4e} MAD {pub['rose']['pid']['mad'][2]:.4e}\n")
    # where each θ number alone is matched exactly
    print("Duration at which each published θ number is matched on its own (linear interpolation on the 1 s grid):\n")
    for s in SCN:
        for mi, meas in enumerate(("rms", "mad")):
            target = pub[s]["pid"][meas][2]
            vals = [(d, pm[s][d][mi][2]) for d in GRID]
            hit = None
            for (d0, v0), (d1, v1) in zip(vals, vals[1:]):
                if (v0 - target) * (v1 - target) <= 0:
                    hit = d0 + (target - v0) / (v1 - v0) * (d1 - d0)
                    break
            print(f"- {s} θ {meas.upper()}: {('%.1f s' % hit) if hit else 'not on the grid'}")
    for s in SCN:
        d, sc = best_duration(pm[s], s, (2,))
        print(f"- {s}: best θ-only duration {d} s (score {sc:.4f}); all-axes best {best_duration(pm[s], s, (0, 1, 2))}")


def cmd_mad():
    print("## MAD definitions x sampling conventions (package reading otherwise)\n")
    print("Each cell: score of the 12 PID numbers (RMS + that MAD) at the θ-fitted durations for that cell; "
          "then the θ-only score and the durations. MAD kinds: mean|e| (`mean_abs`), mean|e - mean e| (`about_mean`), "
          "median|e - median e| (`median_abs_dev`), mean|e - median e| (`about_median`).\n")
    print("| samples | MAD | score 12 @D_θ | θ-only score | D_θ sin/rose | θ MAD sin (pub 3.0477e-2) | θ MAD rose (pub 6.6001e-2) | MAD x,y sin (pub 3.04e-3, 1.64e-2) | MAD x,y rose (pub 1.03e-2, 6.63e-3) |")
    print("|---|---|---|---|---|---|---|---|---|")
    runs = {s: simulate(Cfg(scenario=s, duration=121), pid_triple()) for s in SCN}
    for samples in ("pre", "pre-no0", "post", "all", "post-rk"):
        for kind in MADS:
            pm = {s: prefix_metrics(runs[s], samples, GRID, kind) for s in SCN}
            dth = {s: best_duration(pm[s], s, (2,)) for s in SCN}
            sc = score({s: pm[s][dth[s][0]] for s in SCN})
            st = float(np.mean([dth[s][1] for s in SCN]))
            ms, mr = pm["sinusoid"][dth["sinusoid"][0]][1], pm["rose"][dth["rose"][0]][1]
            print(f"| {samples} | {kind} | {sc:.3f} | {st:.4f} | {dth['sinusoid'][0]}/{dth['rose'][0]} | {ms[2]:.4e} | {mr[2]:.4e} | {ms[0]:.2e}, {ms[1]:.2e} | {mr[0]:.2e}, {mr[1]:.2e} |")
    print("\nShape check on the published numbers: MAD/RMS of a steady sinusoid is 2√2/π = 0.9003.\n")
    for s in SCN:
        for ctrl, rows in PUBLISHED[s].items():
            ratios = [rows["mad"][a] / rows["rms"][a] for a in range(3)]
            print(f"- {s} {ctrl}: MAD/RMS x {ratios[0]:.4f}, y {ratios[1]:.4f}, θ {ratios[2]:.4f}")


def cmd_diag():
    print("## Diagnostic (not a reading): which x/y PID gains would the published x/y numbers imply?\n")
    print("The x and y gains (KP, KI; KD kept) are scaled by (a, b), θ as printed, durations fixed at the θ-fitted "
          "82 s (sinusoid) and 76 s (rose); cell = score of the eight x/y numbers of Tables 1-2. This rescales published "
          "parameters and is **only** a characterisation of the published x/y numbers, never a setting.\n")
    dur = {"sinusoid": 82, "rose": 76}
    A = np.logspace(-0.5, 1.3, 13)
    B = np.logspace(-2.3, 0.5, 13)
    print("| b \\ a | " + " | ".join(f"{a:.2f}" for a in A) + " |")
    print("|---|" + "---|" * len(A))
    best = (math.inf, None)
    for b in B:
        cells = []
        for a in A:
            gs = {"kp": (0.3 * a, 0.3 * a, 0.2), "ki": (0.2 * b, 0.2 * b, 0.1), "kd": (0.1, 0.1, 0.05)}
            vals = {}
            for s in SCN:
                e = errors(simulate(Cfg(scenario=s, duration=dur[s]), pid_triple(gs)), "pre")
                vals[s] = (rms(e), mad(e))
            sc = score(vals, axes=(0, 1))
            cells.append(f"{sc:.3f}")
            if sc < best[0]:
                best = (sc, (a, b, vals))
        print(f"| {b:.4f} | " + " | ".join(cells) + " |")
    sc, (a, b, vals) = best
    printed = {}
    for s in SCN:
        e = errors(simulate(Cfg(scenario=s, duration=dur[s]), pid_triple()), "pre")
        printed[s] = (rms(e), mad(e))
    print(f"\nBest cell: a = {a:.2f}, b = {b:.4f}, i.e. KP_xy = {0.3 * a:.2f}, KI_xy = {0.2 * b:.4f} per step "
          f"(continuous equivalent KP = {0.3 * a:.2f} 1/s, KI = {0.2 * b / 0.05:.3f} 1/s²), x/y score {sc:.3f} "
          f"(the printed gains a = b = 1 score {score(printed, axes=(0, 1)):.3f}).\n")
    print(TABLE_HEAD)
    for s in SCN:
        print(published_row(s))
        print(table_row(f"diag a={a:.2f} b={b:.4f} @{dur[s]} s", s, *vals[s]))
    print("\nThe printed x/y gains are a = b = 1; a uniform loop-gain error (a = b, the diagonal) stays far from the valley.")
    # steady-state check: the sinusoid y error of the printed loop vs the published one
    T = 0.05
    w = 0.1 * math.pi
    z = complex(math.cos(w * T), math.sin(w * T))
    for label, kp, ki, kd in (("printed (0.3, 0.2, 0.1)", 0.3, 0.2, 0.1), (f"diag ({0.3 * a:.2f}, {0.2 * b:.4f}, 0.1)", 0.3 * a, 0.2 * b, 0.1)):
        C = kp + ki * z / (z - 1) + kd * (z - 1) / z
        P = T / (z - 1)
        S = 1 / (1 + P * C)
        print(f"- |S(e^(jωT))| at ω = 0.1π rad/s (the sinusoid's y frequency), {label}: {abs(S):.4f} -> steady y error amplitude {0.2 * abs(S):.2e} m")
    print("\nθ channel, same idea: scale KI_θ by b (KP_θ, KD_θ as printed), fit each table's duration to its θ RMS and MAD:\n")
    print("| b (KI_θ = 0.1 b) | D_θ sin/rose | θ-only score |")
    print("|---|---|---|")
    for bt in (0.02, 0.1, 0.5, 1.0, 2.0, 5.0):
        gs = {"kp": (0.3, 0.3, 0.2), "ki": (0.2, 0.2, 0.1 * bt), "kd": (0.1, 0.1, 0.05)}
        res = {}
        for s_ in SCN:
            pm = prefix_metrics(simulate(Cfg(scenario=s_, duration=121), pid_triple(gs)), "pre", GRID)
            res[s_] = best_duration(pm, s_, (2,))
        print(f"| {bt} | {res['sinusoid'][0]}/{res['rose'][0]} | {np.mean([res[s_][1] for s_ in SCN]):.4f} |")
    pub = PUBLISHED["sinusoid"]["pid"]
    print(f"\n- published sinusoid PID y: MAD/RMS = {pub['mad'][1] / pub['rms'][1]:.4f} (a steady sine gives 0.9003), "
          f"i.e. a steady error of amplitude √2·RMS = {math.sqrt(2) * pub['rms'][1]:.2e} m = {math.sqrt(2) * pub['rms'][1] / 0.2:.3f} of the reference amplitude")


def cmd_check():
    print("## Check: this loop vs the package's run_lockstep (80 s)\n")
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from snpid.plant_sim.youbot import YoubotPlant
    from snpid.protocol.robot import geometry
    from snpid.service.driver import run_lockstep
    from snpid.service.options import ControllerOptions, build_loop

    for scn in SCN:
        for ctrl, seed in (("pid", 0), ("ekf-snpid", 0), ("ekf-snpid", 3)):
            o = ControllerOptions(scenario=scn, controller=ctrl, duration=80, seed=seed, params={}, mode="inprocess")
            loop, s = build_loop(o)
            p = YoubotPlant(geometry(s.geometry), seed=0, watchdog=None)
            run_lockstep(loop, s.steps, s.period, p.lockstep_step)
            pkg = np.array(loop.sample_pose).reshape(-1, 3)
            trip = pid_triple() if ctrl == "pid" else package_triple(ctrl, {}, seed)
            ours = simulate(Cfg(scenario=scn, duration=80), trip)["pose"][: len(pkg)]
            m = loop.metrics()
            e = errors(simulate(Cfg(scenario=scn, duration=80), pid_triple() if ctrl == "pid" else package_triple(ctrl, {}, seed)), "pre")
            print(f"- {scn} {ctrl} seed {seed}: max |pose diff| = {np.max(np.abs(ours - pkg)):.2e} over {len(pkg)} samples; "
                  f"package RMS {[round(m['rms'][a], 6) for a in ('x', 'y', 'theta')]}, ours {np.round(rms(e), 6).tolist()}")


COMMANDS = {"check": cmd_check, "pid": cmd_pid, "duration": cmd_duration, "mad": cmd_mad, "diag": cmd_diag}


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
        (OUT / f"{name}.md").write_text(f"<!-- /work/venv/bin/python docs/analysis/paper_fit.py {name} -->\n" + text)
        sys.stdout.write(text + "\n")


if __name__ == "__main__":
    main(sys.argv)
