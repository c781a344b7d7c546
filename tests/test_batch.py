"""snpid.service.batch: the vectorised batch path reproduces the scalar in-process run (correctness only, no timing).

Two levels of agreement with ``snpid.cli.harness.simulate`` (zero latency, ideal plant):

* with the batch's elementary functions swapped for libm's (``math.exp`` etc.,
  what the scalar path calls), every error, command, wheel speed, true pose and
  final weight is bit-identical: the batch computes the same float operations in
  the same order;
* with numpy's own (SIMD) ``exp``/``expm1``, which differ from libm by at most
  one ulp for a few percent of arguments, trajectories agree to ~1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import snpid.service.batch as batch
from snpid.cli.harness import simulate
from snpid.plant_sim.node import PlantOptions
from snpid.protocol.robot import integrate_twist as scalar_integrate_twist
from snpid.service.batch import BatchKinematicPlant, build_cells, integrate_twist, make_batch_controller, simulate_batch
from snpid.service.controllers import NonFiniteInput
from snpid.service.options import ControllerOptions
from snpid.service.scenarios import get_scenario

AXES = ("x", "y", "theta")


def _libm(fn):
    vec = np.vectorize(fn, otypes=[float])
    return lambda x: vec(np.asarray(x, dtype=float))


@pytest.fixture
def libm(monkeypatch):
    """Make the batch call libm (through ``math``) for exp, expm1, sin and cos, like the scalar path."""
    monkeypatch.setattr(batch, "_exp", _libm(math.exp))
    monkeypatch.setattr(batch, "_expm1", _libm(math.expm1))
    monkeypatch.setattr(batch, "_sin", _libm(math.sin))
    monkeypatch.setattr(batch, "_cos", _libm(math.cos))


def _scalar(scenario, controller, seed, params=None, duration=None, plant=None):
    sim = simulate(ControllerOptions(scenario=scenario, controller=controller, seed=seed, params=dict(params or {}), duration=duration, mode="inprocess"), plant)
    rec = sim.records
    return {
        "errors": np.array([r.error for r in rec]),
        "commands": np.array([r.u for r in rec]),
        "wheels": np.array([r.wheels for r in rec]),
        "poses": np.array([r.pose for r in rec]),
        "true": np.array(sim.true_poses),
        "metrics": sim.results["metrics"],
    }


def _dev(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def _check_metrics(res, i, metrics, rel=1e-12):
    for name, per_axis in res.metrics.items():
        for axis in AXES:
            ref = metrics[name][axis]
            got = float(per_axis[axis][i])
            assert got == pytest.approx(ref, rel=rel, abs=1e-15), (name, axis)


CASES = [
    ("sinusoid", "ekf-snpid", None),
    ("rose", "ekf-snpid", None),  # the paper variant's integral guard fires here
    ("trapezoid", "ekf-snpid", {"variant": "safe"}),
    ("trapezoid", "ekf-snpid", {"backcalc": "linear", "p_max": 30.0}),
    ("exp-rose", "ekf-snpid", None),  # initial pose (2.5, 2.5, 0), wheel limit, u_limit
    ("exp-sinusoid", "ekf-snpid", {"backcalc": "hard", "aw_no_cross": True, "limit": 0.2}),
    ("sinusoid", "pid", None),
    ("trapezoid", "pid", None),
    ("trapezoid", "pid-aw", None),
    ("exp-sinusoid", "pid-aw", {"limit": 0.1}),
]


@pytest.mark.parametrize("scenario,controller,params", CASES)
def test_bit_identical_to_simulate_with_libm(libm, scenario, controller, params):
    seeds = [0, 3]
    duration = 30.0
    res = simulate_batch(scenario, controller, seeds, params, duration=duration, record=True, true_pose=True)
    assert res.errors.shape == (600, 3, 2)
    for i, seed in enumerate(seeds):
        ref = _scalar(scenario, controller, seed, params, duration)
        assert np.array_equal(res.errors[:, :, i], ref["errors"])
        assert np.array_equal(res.commands[:, :, i], ref["commands"])
        assert np.array_equal(res.wheels[:, :, i], ref["wheels"])
        assert np.array_equal(res.poses[:, :, i], ref["poses"])
        assert np.array_equal(res.true_poses[:-1, :, i], ref["true"])
        _check_metrics(res, i, ref["metrics"])
        assert res.seeds[i] == seed


def test_final_state_and_guards_identical(libm):
    """Weights, covariance, integral and guard counts after a run where the paper variant's guard fires."""
    scn = get_scenario("rose").with_overrides(duration=40.0)
    seeds = [0, 1, 2]
    cells, _, _, _ = build_cells(scn, "ekf-snpid", seeds)
    ctrl = make_batch_controller("ekf-snpid", cells)
    res = simulate_batch(scn, "ekf-snpid", seeds, record=True)
    # replay the recorded errors through the batch controller and the scalar ones
    for k in range(res.errors.shape[0]):
        ctrl.update(res.errors[k])
        for i, cell in enumerate(cells):
            for a in range(3):
                cell[a].update(res.errors[k, a, i])
    for i, cell in enumerate(cells):
        for a in range(3):
            c = cell[a]
            assert (ctrl.w1[a, i], ctrl.w2[a, i], ctrl.w3[a, i]) == c.weights
            P = c.covariance
            assert (ctrl.p11[a, i], ctrl.p12[a, i], ctrl.p13[a, i], ctrl.p22[a, i], ctrl.p23[a, i], ctrl.p33[a, i]) == (P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2])
            assert ctrl.s[a, i] == c.state()["sum_e_prime"]
            assert ctrl.guards[a, i] == c.guards
    assert ctrl.guards.sum() > 0  # the S clip guard was exercised
    assert np.array_equal(res.guards, ctrl.guards)


@pytest.mark.parametrize("scenario", ["sinusoid", "rose", "trapezoid", "exp-sinusoid", "exp-rose"])
@pytest.mark.parametrize("controller", ["ekf-snpid", "pid", "pid-aw"])
def test_matches_simulate_with_numpy_functions(scenario, controller):
    """The batch as shipped (numpy's exp/sin/cos) against full-length scalar runs: ~1e-12."""
    seeds = [0, 1]
    res = simulate_batch(scenario, controller, seeds, record=True)
    # EKF-SNPID: one-ulp differences of numpy's SIMD exp, carried by the closed loop
    # (largest measured on the paper's scenarios: 1.3e-12, exp-rose); PID has no exp.
    tol = 5e-12 if controller == "ekf-snpid" else 1e-12
    for i, seed in enumerate(seeds):
        ref = _scalar(scenario, controller, seed)
        assert res.errors.shape[0] == ref["errors"].shape[0] == res.scenario.steps
        assert _dev(res.errors[:, :, i], ref["errors"]) <= tol
        assert _dev(res.commands[:, :, i], ref["commands"]) <= tol
        _check_metrics(res, i, ref["metrics"], rel=1e-9)


def test_cells_params_outer_seeds_inner(libm):
    params = [{"eta": [0.1, 0.01, 0.1]}, {"eta": [0.2, 0.01, 0.2], "alpha": 0.25}]
    seeds = [5, 7, 11]
    res = simulate_batch("sinusoid", "ekf-snpid", seeds, params, duration=10.0, record=True)
    assert res.n == 6 and res.axis_steps == 3 * 6 * 200
    assert list(res.param_index) == [0, 0, 0, 1, 1, 1]
    assert list(res.seeds) == seeds * 2
    for i in (1, 5):
        ref = _scalar("sinusoid", "ekf-snpid", int(res.seeds[i]), params[res.param_index[i]], 10.0)
        assert np.array_equal(res.errors[:, :, i], ref["errors"])
        assert res.cell_metrics(i)["rms"]["y"] == pytest.approx(ref["metrics"]["rms"]["y"], rel=1e-12)


def test_wheel_limit_override_clamps_like_the_plant(libm):
    res = simulate_batch("trapezoid", "pid", [0], duration=20.0, wheel_limit=4.0, record=True, true_pose=True)
    ref = _scalar("trapezoid", "pid", 0, None, 20.0, PlantOptions(wheel_limit=4.0))
    assert np.abs(res.wheels).max() > 4.0  # commands exceed the limit: the clamp acts
    assert np.array_equal(res.errors[:, :, 0], ref["errors"])
    assert np.array_equal(res.true_poses[:-1, :, 0], ref["true"])


def test_integrate_twist_matches_scalar_both_branches(libm):
    rng = np.random.default_rng(4)
    n = 400
    x, y, th = rng.normal(size=(3, n))
    vx, vy = rng.normal(size=(2, n))
    om = rng.normal(size=n)
    om[::4] = rng.normal(scale=1e-9, size=om[::4].size)  # the midpoint branch
    om[1::8] = 0.0
    x1, y1, th1, (s1, c1) = integrate_twist(x, y, th, vx, vy, om, 0.05)
    for i in range(n):
        assert (x1[i], y1[i], th1[i]) == scalar_integrate_twist(x[i], y[i], th[i], vx[i], vy[i], om[i], 0.05)
        assert (s1[i], c1[i]) == (math.sin(th1[i]), math.cos(th1[i]))


def test_plant_starts_at_initial_pose_and_stays_without_command():
    from snpid.protocol.robot import geometry

    p = BatchKinematicPlant(geometry("youbot"), 3, true_pose=True, initial_pose=(1.0, -2.0, 0.5))
    p.advance(np.zeros((4, 3)), 0.05)
    assert np.array_equal(p.odometry, np.array([[1.0] * 3, [-2.0] * 3, [0.5] * 3]))
    assert np.array_equal(p.true, p.odometry)


def test_refuses_what_it_does_not_model():
    with pytest.raises(ValueError, match="no batch implementation"):
        simulate_batch("sinusoid", "bp-pidnn", [0], duration=1.0)
    with pytest.raises(NotImplementedError, match="odometry period"):
        simulate_batch("sinusoid", "pid", [0], duration=1.0, period=0.01)
    with pytest.raises(NotImplementedError, match="watchdog"):
        simulate_batch("sinusoid", "pid", [0], duration=1.0, watchdog=0.05)
    with pytest.raises(ValueError, match="same backcalc"):
        simulate_batch("sinusoid", "ekf-snpid", [0], [{"backcalc": "paper"}, {"backcalc": "hard"}], duration=1.0)
    with pytest.raises(ValueError, match="no seeds"):
        simulate_batch("sinusoid", "pid", [], duration=1.0)


def test_nonfinite_error_raises_like_the_scalar():
    cells, _, _, _ = build_cells(get_scenario("sinusoid"), "ekf-snpid", [0, 1])
    ctrl = make_batch_controller("ekf-snpid", cells)
    e = np.zeros((3, 2))
    e[1, 1] = math.nan
    with pytest.raises(NonFiniteInput):
        ctrl.update(e)
    cells, _, _, _ = build_cells(get_scenario("sinusoid"), "pid", [0])
    with pytest.raises(NonFiniteInput):
        make_batch_controller("pid", cells).update(np.full((3, 1), math.inf))


def test_huge_error_is_clipped_like_the_scalar(libm):
    cells, _, _, _ = build_cells(get_scenario("sinusoid"), "ekf-snpid", [0])
    ctrl = make_batch_controller("ekf-snpid", cells)
    for e in (1e12, -3e10, 0.5):
        u = ctrl.update(np.full((3, 1), e))
        for a in range(3):
            assert u[a, 0] == cells[0][a].update(e)
