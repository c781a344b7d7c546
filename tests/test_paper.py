"""``snpid paper`` (cli/paper.py): what it computes, on short runs and few seeds.

The assertions are relationships the command guarantees (its medians are over the
seeds that settled, its ratios and eq. (27) percent errors are computed from those
medians, both MAD readings are the metrics of the same runs, the variant with only
w >= 0 never has a negative KI, the windup run ends when the saturation does), not
the published numbers, which live in docs/paper-results.txt.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from snpid.cli.harness import simulate
from snpid.cli.paper import (
    AXES,
    COMPARED_MAD,
    MAD_DEFINITIONS,
    MEASURES,
    PUBLISHED,
    VARIANTS,
    _approach,
    aggregate,
    format_study,
    published_checks,
    run_study,
    windup,
)
from snpid.plant_sim.options import PlantOptions
from snpid.service.metrics import percent_error
from snpid.service.options import ControllerOptions


@pytest.fixture(scope="module")
def sinusoid() -> dict:
    return run_study(["sinusoid", "rose"], seeds=2, variants=VARIANTS, durations={"sinusoid": 6.0, "rose": 6.0})


@pytest.fixture(scope="module")
def trapezoid() -> dict:
    return run_study(["trapezoid"], seeds=2, variants=VARIANTS, durations={"trapezoid": 20.0}, windup_duration=None)


def _run(metrics: dict, diverged: bool, finite: bool = True) -> dict:
    return {"finite": finite, "diverged": diverged, **{m: {a: metrics[m] for a in AXES} for m in MEASURES}, "overshoot": {a: 0.0 for a in AXES}, "final_abs": {a: 0.0 for a in AXES}, "saturation_time": {a: 0.0 for a in AXES}}


def test_medians_are_over_the_settled_seeds_and_flagged_when_none_settled() -> None:
    runs = [_run({"rms": 1.0, "mad": 0.5, "mad_about_mean": 0.4}, False), _run({"rms": 3.0, "mad": 1.5, "mad_about_mean": 1.2}, False), _run({"rms": 100.0, "mad": 90.0, "mad_about_mean": 80.0}, True)]
    row = aggregate(runs)
    assert row["runs"] == 3 and row["failures"] == 1 and row["median_over"] == "settled"
    assert row["rms"]["x"]["median"] == 2.0 and row["rms"]["x"]["n"] == 2  # the diverged run is not in it
    assert row["mad_about_mean"]["theta"]["median"] == pytest.approx(0.8)
    none = aggregate([runs[2], _run({"rms": 50.0, "mad": 1.0, "mad_about_mean": 1.0}, True), _run({"rms": math.nan, "mad": math.nan, "mad_about_mean": math.nan}, True, finite=False)])
    assert none["median_over"] == "all (none settled)" and none["failures"] == 3
    assert none["rms"]["y"]["median"] == 75.0 and none["rms"]["y"]["n"] == 2  # the finite runs only


def test_both_mad_readings_are_the_metrics_of_the_same_runs(sinusoid: dict) -> None:
    assert set(MAD_DEFINITIONS) == {"mad", "mad_about_mean"} and sinusoid["compared_mad"] == COMPARED_MAD in MAD_DEFINITIONS
    row = sinusoid["studies"]["sinusoid"]["controllers"]["pid"]
    m = simulate(ControllerOptions(scenario="sinusoid", controller="pid", duration=6.0, mode="inprocess"), PlantOptions(), keep_records=False).results["metrics"]
    for measure in MEASURES:
        for a in AXES:
            assert row[measure][a]["median"] == m[measure][a]
    # the two readings are different numbers (x is a one-signed transient here)
    assert row["mad"]["x"]["median"] != row["mad_about_mean"]["x"]["median"]


def test_ratios_compare_each_reading_with_the_published_mad(sinusoid: dict) -> None:
    for scenario in ("sinusoid", "rose"):
        rows = sinusoid["studies"][scenario]["controllers"]
        assert list(rows) == ["pid", "bp-pidnn", "hr-pidnn", "ekf-snpid", *VARIANTS]
        for label, row in rows.items():
            pub = PUBLISHED[scenario][label.split("[")[0]]  # every EKF-SNPID variant is set beside the paper's one row
            for i, a in enumerate(AXES):
                assert row["ratio"]["rms"][a] == pytest.approx(row["rms"][a]["median"] / pub["rms"][i])
                for measure in ("mad", "mad_about_mean"):
                    assert row["ratio"][measure][a] == pytest.approx(row[measure][a]["median"] / pub["mad"][i])


def test_mad_evidence_is_the_mean_abs_log_ratio(sinusoid: dict) -> None:
    ev = sinusoid["mad_evidence"]["pid"]
    assert ev["tables"] == ["sinusoid", "rose"] and ev["all"]["numbers"] == 6 and ev["theta"]["numbers"] == 2
    for m in ("mad", "mad_about_mean"):
        terms = [abs(math.log(sinusoid["studies"][s]["controllers"]["pid"]["ratio"][m][a])) for s in ("sinusoid", "rose") for a in AXES]
        assert ev["all"][m] == pytest.approx(sum(terms) / 6)


def test_percent_errors_are_eq27_on_the_medians(sinusoid: dict) -> None:
    study = sinusoid["studies"]["sinusoid"]
    rows = study["controllers"]
    assert set(study["percent_error"]) == {f"{e} vs {b}" for e in ("ekf-snpid", *VARIANTS) for b in ("pid", "bp-pidnn", "hr-pidnn")}
    for pair, pe in study["percent_error"].items():
        ekf, base = pair.split(" vs ")
        for m in MEASURES:
            for a in AXES:
                assert pe[m][a] == pytest.approx(percent_error(rows[base][m][a]["median"], rows[ekf][m][a]["median"]))
        # seeds beating a deterministic baseline everywhere are counted; a seeded baseline has no pairing
        assert (pe["seeds_all_positive"] is None) == (base != "pid")
        if base == "pid":
            assert 0 <= pe["seeds_all_positive"] <= pe["seeds"] == 2


def test_fig17_variants_side_by_side_and_the_cause_of_x(trapezoid: dict) -> None:
    s = trapezoid["studies"]["trapezoid"]
    assert {"ekf-snpid vs pid-aw", "ekf-snpid[w>=0] vs pid-aw", "ekf-snpid[safe] vs pid-aw"} <= set(s["percent_error"])
    ramp = s["ramp"]
    assert ramp["u_x"] == pytest.approx(0.1) and ramp["v_needed"] == pytest.approx(math.atanh(1 / 3)) and ramp["v_needed"] > ramp["alpha"]
    rows = s["controllers"]
    lit, nonneg, safe = (rows[k]["ekf"] for k in ("ekf-snpid", "ekf-snpid[w>=0]", "ekf-snpid[safe]"))
    # the literal test |v| > alpha acts on the x ramp with the command far below the limit, and bleeds (e_s < 0)
    for d in (lit, nonneg):
        assert d["aw_share_small_u"]["x"]["median"] > 0.3 and d["e_s_mean"]["x"]["median"] < -0.2
    assert nonneg["ki_min"]["x"]["min"] >= 0.0 and nonneg["ki_min"]["y"]["min"] >= 0.0
    # the hard back-calculation does not act at v = 0.35 (alpha v < alpha)
    assert safe["aw_share"]["x"]["max"] == 0.0
    # every controller's y approach is the same saturated one
    approach = [rows[k]["approach"]["y"]["median"] for k in rows]
    assert max(approach) - min(approach) < 1.0 and min(approach) > 5.0


def test_windup_settles_after_the_saturation_ends() -> None:
    w = windup("trapezoid", 130.0)
    aw = w["pid-aw"]
    assert 5.0 < aw["last_saturated"]["y"] <= aw["settled_from"]["y"] < 130.0 - w["tail"]
    sim = simulate(ControllerOptions(scenario="trapezoid", controller="pid-aw", duration=130.0, mode="inprocess"), PlantOptions(), keep_records=True)
    tail = [abs(r.error[1]) for r in sim.records if r.t >= 130.0 - w["tail"]]
    assert aw["band"]["y"] == max(tail)
    after = [abs(r.error[1]) for r in sim.records if r.t >= aw["settled_from"]["y"]]
    assert max(after) <= aw["band"]["y"] * w["tolerance"] + 1e-12
    # PID without anti-windup still saturates in the tail (it does until ~317 s): no steady state to settle to
    assert w["pid"]["last_saturated"]["y"] > 130.0 - w["tail"] and math.isnan(w["pid"]["settled_from"]["y"])
    with pytest.raises(ValueError, match="duration must exceed"):
        windup("trapezoid", 100.0)


def test_approach_time() -> None:
    assert _approach([0.0, 1.0, 2.0], [3.0, 0.04, 0.0]) == 1.0
    assert _approach([0.0, 1.0], [0.0, 1.0]) == 0.0
    assert math.isnan(_approach([0.0, 1.0], [1.0, 1.0]))


def test_published_check_finds_the_impossible_table2_entry() -> None:
    notes = published_checks()
    assert len(notes) == 1 and "Table 2, ekf-snpid, y_e" in notes[0]


def test_text_shows_both_readings_and_marks_the_compared_one(sinusoid: dict, trapezoid: dict) -> None:
    text = format_study(sinusoid)
    assert "*mad |e-mean|" in text and " mad mean|e|" in text and "MAD definition:" in text
    t = format_study(trapezoid)
    for label in ("ekf-snpid[w>=0] vs pid-aw", "ekf-snpid[safe] vs pid-aw", "anti-windup acts"):
        assert label in t


@pytest.mark.integration
def test_cli_paper_json(subprocess_env: dict) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "snpid.cli", "paper", "--scenarios", "trapezoid", "--seeds", "1", "--json"],
        capture_output=True, text=True, env=subprocess_env, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    s = out["studies"]["trapezoid"]
    assert out["compared_mad"] == COMPARED_MAD and set(s["controllers"]) == {"pid", "pid-aw", "ekf-snpid", *VARIANTS}
    assert s["windup"]["duration"] == 600.0 and s["windup"]["pid"]["settled_from"]["y"] > s["windup"]["pid"]["last_saturated"]["y"]
    assert "Fig. 17 - trapezoid" in proc.stderr
