"""``snpid paper``: rerun the paper's studies in process and put our numbers beside theirs.

Tables 1-2 (Sec. 4.1 simulations), the anti-windup test of Fig. 17 (Sec. 4.2)
and, for reference, the experiments of Tables 3-4 (Sec. 4.3) re-run in
simulation with the experiment's parameters. Published values are kept exactly
as printed; where ours differ, ``docs/paper-notes.md`` says what we found.
Seeded (adaptive) controllers report the median and the interquartile range over
seeds; PID is deterministic.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from snpid.plant_sim.node import PlantOptions
from snpid.service.metrics import diverged, percent_error, summarize
from snpid.service.options import ControllerOptions

AXES = ("x", "y", "theta")

# Published values, exactly as printed: {table: {controller: {measure: (x_e, y_e, theta_e)}}}
PUBLISHED: dict[str, dict[str, dict[str, tuple[float, float, float]]]] = {
    "sinusoid": {  # Table 1
        "pid": {"rms": (4.6702e-3, 1.8181e-2, 6.6922e-2), "mad": (3.0401e-3, 1.6364e-2, 3.0477e-2)},
        "bp-pidnn": {"rms": (5.0489e-3, 1.7526e-2, 6.7741e-2), "mad": (3.1118e-3, 1.5772e-2, 3.1253e-2)},
        "hr-pidnn": {"rms": (9.4373e-3, 3.9668e-2, 8.5651e-2), "mad": (6.2210e-3, 3.5599e-2, 4.7817e-2)},
        "ekf-snpid": {"rms": (4.1447e-3, 5.0465e-3, 5.0092e-2), "mad": (1.2864e-3, 2.6786e-3, 1.9203e-2)},
    },
    "rose": {  # Table 2
        "pid": {"rms": (2.0057e-2, 8.5850e-3, 1.4285e-1), "mad": (1.0300e-2, 6.6289e-3, 6.6001e-2)},
        "bp-pidnn": {"rms": (1.8210e-2, 9.6169e-3, 1.5274e-1), "mad": (9.6779e-3, 7.4597e-3, 7.7155e-2)},
        "hr-pidnn": {"rms": (2.7587e-2, 1.8114e-2, 1.3674e-1), "mad": (1.8695e-2, 1.4109e-2, 5.9445e-2)},
        "ekf-snpid": {"rms": (1.8662e-2, 3.7495e-3, 1.2650e-1), "mad": (4.9995e-3, 5.7139e-3, 3.4104e-2)},
    },
    "exp-sinusoid": {  # Table 3 (real youBot)
        "pid-aw": {"rms": (1.0232e-2, 2.4106e-2, 1.3638e-1), "mad": (4.8462e-3, 2.1612e-2, 5.3743e-2)},
        "ekf-snpid": {"rms": (8.6468e-3, 7.8939e-3, 1.1402e-1), "mad": (2.9027e-3, 5.6546e-3, 3.7291e-2)},
    },
    "exp-rose": {  # Table 4 (real youBot)
        "pid-aw": {"rms": (3.8207e-2, 3.4422e-2, 1.3833e-1), "mad": (2.9415e-2, 2.7517e-2, 5.4825e-2)},
        "ekf-snpid": {"rms": (2.6344e-2, 2.0574e-2, 1.1510e-1), "mad": (1.2798e-2, 1.3251e-2, 3.8303e-2)},
    },
}
TABLE_NAMES = {"sinusoid": "Table 1", "rose": "Table 2", "trapezoid": "Fig. 17", "exp-sinusoid": "Table 3 (experiment)", "exp-rose": "Table 4 (experiment)"}
STUDIES: dict[str, tuple[str, ...]] = {
    "sinusoid": ("pid", "bp-pidnn", "hr-pidnn", "ekf-snpid"),
    "rose": ("pid", "bp-pidnn", "hr-pidnn", "ekf-snpid"),
    "trapezoid": ("pid", "pid-aw", "ekf-snpid"),
    "exp-sinusoid": ("pid-aw", "ekf-snpid"),
    "exp-rose": ("pid-aw", "ekf-snpid"),
}
DETERMINISTIC = {"pid", "pid-aw"}


def _one(args: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    from snpid.cli.harness import simulate

    scenario, controller, seed, params = args
    sim = simulate(ControllerOptions(scenario=scenario, controller=controller, seed=seed, params=params, mode="inprocess"), PlantOptions(), keep_records=False)
    m = sim.results["metrics"]
    finite = all(m["rms"][a] is not None and math.isfinite(m["rms"][a]) for a in AXES)
    return {"scenario": scenario, "controller": controller, "seed": seed, "rms": m["rms"], "mad": m["mad"], "overshoot": m["overshoot"], "finite": finite, "diverged": diverged(m)}


def run_study(scenarios: list[str], seeds: int = 10, variants: dict[str, dict[str, Any]] | None = None, workers: int = 1) -> dict[str, Any]:
    """Run every (scenario, controller[, variant], seed) of the paper's studies in process.

    ``variants`` maps a label to EKF-SNPID parameter overrides, e.g.
    ``{"ekf-snpid[safe]": {"variant": "safe"}}``; each is run like another controller.
    """
    jobs: list[tuple[str, str, str, int, dict[str, Any]]] = []
    for scenario in scenarios:
        for controller in STUDIES[scenario]:
            labels = [(controller, controller, {})]
            if controller == "ekf-snpid":
                labels += [(label, "ekf-snpid", params) for label, params in (variants or {}).items()]
            for label, name, params in labels:
                for seed in range(1 if name in DETERMINISTIC else seeds):
                    jobs.append((scenario, label, name, seed, params))
    args = [(s, n, seed, p) for s, _l, n, seed, p in jobs]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            runs = list(pool.map(_one, args, chunksize=4))
    else:
        runs = [_one(a) for a in args]
    for (s, label, _n, _seed, _p), run in zip(jobs, runs):
        run["label"] = label
    out: dict[str, Any] = {"seeds": seeds, "studies": {}}
    for scenario in scenarios:
        rows: dict[str, Any] = {}
        for label in dict.fromkeys(r["label"] for r in runs if r["scenario"] == scenario):
            mine = [r for r in runs if r["scenario"] == scenario and r["label"] == label]
            row: dict[str, Any] = {"runs": len(mine), "failures": sum(1 for r in mine if r["diverged"])}
            for measure in ("rms", "mad", "overshoot"):
                row[measure] = {a: summarize([r[measure][a] for r in mine if r["finite"]]) for a in AXES}
            published = PUBLISHED.get(scenario, {}).get(label)
            if published:
                row["published"] = {m: dict(zip(AXES, v)) for m, v in published.items()}
            rows[label] = row
        study: dict[str, Any] = {"table": TABLE_NAMES[scenario], "controllers": rows}
        # eq. (27) percent errors of each EKF-SNPID variant against each baseline, on medians
        study["percent_error"] = {
            f"{ekf} vs {base}": {m: {a: percent_error(rows[base][m][a]["median"], rows[ekf][m][a]["median"]) for a in AXES} for m in ("rms", "mad")}
            for ekf in rows
            if ekf.startswith("ekf-snpid")
            for base in rows
            if not base.startswith("ekf-snpid")
        }
        out["studies"][scenario] = study
    return out


def format_study(study: dict[str, Any]) -> str:
    """Human table: ours (median [IQR]) beside the paper's."""
    lines = []
    for scenario, s in study["studies"].items():
        lines.append(f"\n{s['table']} - {scenario} (ours: median over {study['seeds']} seeds for adaptive controllers, [p25, p75]; paper in parentheses)")
        lines.append(f"  {'':5}{'controller':17}{'x_e':>36}{'y_e':>36}{'theta_e':>36}  not settled")
        for label, row in s["controllers"].items():
            for measure in ("rms", "mad"):
                cells = []
                for i, a in enumerate(AXES):
                    st = row[measure][a]
                    pub = row.get("published", {}).get(measure, {}).get(a)
                    spread = "" if st["n"] <= 1 else f" [{st['p25']:.2e},{st['p75']:.2e}]"
                    cell = f"{st['median']:.3e}{spread}"
                    if pub is not None:
                        cell += f" ({pub:.3e})"
                    cells.append(f"{cell:>36}")
                lines.append(f"  {measure:5}{label:17}" + "".join(cells) + f"  {row['failures']}/{row['runs']}")
        for pair, pe in s.get("percent_error", {}).items():
            lines.append(f"  eq. (27) % error, {pair:28} RMS " + " ".join(f"{a}:{pe['rms'][a]:+.1f}%" for a in AXES) + "   MAD " + " ".join(f"{a}:{pe['mad'][a]:+.1f}%" for a in AXES))
    return "\n".join(lines)
