"""The vectorised laws reproduce their scalar oracles (correctness only, no timing).

* With the batch's elementary functions swapped for libm's (``use_libm``: what the scalar path
  calls through ``math``), every error, command, wheel speed, true pose, final weight and metric
  of ``snpid.cli.batch.simulate_batch`` is bit-identical to ``snpid.cli.harness.simulate``, for
  every controller the batch vectorises and every variant;
* with numpy's own (SIMD) exp/expm1/sin/cos, which differ from libm by one ulp for a few percent
  of arguments, trajectories agree to ~1e-12;
* the shared pieces (random streams, delay summaries, distributions, running medians, the
  kinematics) equal the scalar functions they stand for.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snpid.cli.batch import fast_delay_summary, run_batch_cells, simulate_batch
from snpid.cli.harness import simulate
from snpid.plant_sim.batch import gauss_pairs, python_random_stream
from snpid.plant_sim.latency import DeliveryQueue, LatencyModel
from snpid.plant_sim.options import PlantOptions
from snpid.protocol.arrays import integrate_twist, use_libm, wheels_from_world
from snpid.protocol.robot import MecanumKinematics, geometry
from snpid.protocol.robot import integrate_twist as scalar_integrate_twist
from snpid.service.batch import build_cells, make_batch_controller
from snpid.service.batch.loop import _distributions, _running_medians
from snpid.service.controllers import NonFiniteInput
from snpid.protocol.robot import AXES
from snpid.protocol.stats import distribution
from snpid.service.options import ControllerOptions
from snpid.service.scenarios import get_scenario


@pytest.fixture
def libm():
    with use_libm():
        yield


def _scalar(scenario, controller, seed, params=None, duration=None, plant=None):
    sim = simulate(ControllerOptions(scenario=scenario, controller=controller, seed=seed, params=dict(params or {}), duration=duration, mode="inprocess"), plant, keep_records=True)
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


def _check_metrics(res, i, metrics, rel=0.0):
    for name, per_axis in res.metrics.items():
        for axis in AXES:
            ref = metrics[name][axis]
            got = float(per_axis[axis][i])
            if rel == 0.0:
                assert got == ref or (math.isnan(got) and ref is None), (name, axis, got, ref)
            else:
                assert got == pytest.approx(ref, rel=rel, abs=1e-15), (name, axis)


CASES = [
    ("sinusoid", "ekf-snpid", None),
    ("rose", "ekf-snpid", None),  # the paper variant's integral guard fires here
    ("trapezoid", "ekf-snpid", {"variant": "safe"}),
    ("trapezoid", "ekf-snpid", {"backcalc": "linear", "p_max": 30.0}),
    ("exp-rose", "ekf-snpid", None),  # initial pose (2.5, 2.5, 0), wheel limit, u_limit
    ("exp-sinusoid", "ekf-snpid", {"backcalc": "hard", "aw_no_cross": True, "limit": 0.2}),
    ("sinusoid", "ekf-snpid", {"nonneg_gains": True, "alpha": 0.5, "eta": [0.2, 0.02, 0.1]}),
    ("sinusoid", "pid", None),
    ("trapezoid", "pid", None),
    ("trapezoid", "pid-aw", None),
    ("exp-sinusoid", "pid-aw", {"limit": 0.1}),
    ("exp-sinusoid", "pid-aw", {"limit": 0.1, "tt": 0.3}),
]


@pytest.mark.parametrize("scenario,controller,params", CASES)
def test_bit_identical_to_simulate_with_libm(libm, scenario, controller, params):
    seeds = [0, 3]
    duration = 20.0
    res = simulate_batch(scenario, controller, seeds, params, duration=duration, record=True, true_pose=True)
    assert res.errors.shape == (400, 3, 2)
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
    res = simulate_batch(scn, "ekf-snpid", seeds, duration=40.0, record=True)
    for k in range(res.errors.shape[0]):  # replay the recorded errors through the batch and the scalar laws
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


@pytest.mark.parametrize("scenario", ["sinusoid", "exp-rose"])
@pytest.mark.parametrize("controller", ["ekf-snpid", "pid", "pid-aw"])
def test_matches_simulate_with_numpy_functions(scenario, controller):
    """The batch as shipped (numpy's exp/sin/cos) against full-length scalar runs: ~1e-12."""
    seeds = [0, 1]
    res = simulate_batch(scenario, controller, seeds, record=True)
    tol = 5e-12 if controller == "ekf-snpid" else 1e-12  # one-ulp exp differences, carried by the loop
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
        assert res.cell_metrics(i)["rms"]["y"] == ref["metrics"]["rms"]["y"]


def test_wheel_limit_override_clamps_like_the_plant(libm):
    plant = PlantOptions(wheel_limit=4.0)
    res = simulate_batch("trapezoid", "pid", [0], duration=20.0, plant=plant, record=True, true_pose=True)
    ref = _scalar("trapezoid", "pid", 0, None, 20.0, plant)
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
    # dt = 0 leaves a cell unchanged (padding rounds of the batch plant)
    x2, y2, th2, _ = integrate_twist(x, y, th, vx, vy, om, np.zeros(n))
    assert np.array_equal(x2, x) and np.array_equal(y2, y) and np.array_equal(th2, th)


def test_wheels_from_world_is_the_scalar_jacobian(libm):
    kin = MecanumKinematics(geometry("youbot"))
    rng = np.random.default_rng(2)
    th, ux, uy, ut = rng.normal(size=(4, 50))
    w = wheels_from_world(kin, th, ux, uy, ut)
    for i in range(50):
        assert tuple(w[:, i]) == kin.wheels_from_world(th[i], ux[i], uy[i], ut[i])


def test_refuses_what_it_does_not_model():
    with pytest.raises(NotImplementedError, match="no vectorised law"):
        simulate_batch("sinusoid", "bp-pidnn", [0], duration=1.0)
    with pytest.raises(NotImplementedError, match="motor lag"):
        simulate_batch("sinusoid", "pid", [0], duration=1.0, plant=PlantOptions(motor_lag=0.05))
    with pytest.raises(ValueError, match="batches"):
        simulate_batch("sinusoid", "ekf-snpid", [0], [{"backcalc": "paper"}, {"backcalc": "hard"}], duration=1.0)
    with pytest.raises(ValueError, match="no seeds"):
        simulate_batch("sinusoid", "pid", [], duration=1.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        run_batch_cells([(ControllerOptions(controller="pid", params={"kq": 1}, duration=1.0), PlantOptions())])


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


@pytest.mark.parametrize("name", ["ekf-snpid", "pid", "pid-aw"])
def test_update_where_keeps_the_inactive_cells(libm, name):
    """The stale policy: cells not stepped keep their state exactly; the others step as the scalar does."""
    cells, _, _, _ = build_cells(get_scenario("sinusoid"), name, [0, 1, 2], {"limit": 0.05})
    ctrl = make_batch_controller(name, cells)
    rng = np.random.default_rng(9)
    for k in range(40):
        e = rng.normal(scale=0.3, size=(3, 3))
        active = np.array([True, k % 3 != 0, k % 2 == 0])
        u = ctrl.update_where(e, active)
        for i in range(3):
            for a in range(3):
                if active[i]:
                    assert u[a, i] == cells[i][a].update(e[a, i])
                else:
                    assert u[a, i] == 0.0 and not ctrl.saturated[a, i]


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=0, max_value=2**64 - 1), st.integers(min_value=0, max_value=700))
def test_python_random_stream_is_random_random(seed, n):
    rng = random.Random(seed)
    assert python_random_stream(seed, n).tolist() == [rng.random() for _ in range(n)]


@settings(max_examples=20, deadline=None)
@given(st.integers(min_value=0, max_value=2**64 - 1))
def test_gauss_pairs_are_random_gauss(seed):
    with use_libm():
        z = gauss_pairs(python_random_stream(seed, 40))
    rng = random.Random(seed)
    assert z.tolist() == [rng.gauss(0.0, 1.0) for _ in range(40)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=10.0), max_size=300))
def test_fast_delay_summary_is_the_plants_delay_summary(values):
    """The array path equals what a plant's DeliveryQueue reports for the same applied delays."""
    queue = DeliveryQueue(LatencyModel())
    queue.delays.extend(values)
    fast, ref = fast_delay_summary(np.array(values, dtype=float)), queue.stats()["delay"]
    assert fast == ref


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(min_value=-1e3, max_value=1e3), max_size=40), min_size=1, max_size=6))
def test_distributions_are_distribution(samples):
    arrays = [np.array(s, dtype=float) for s in samples]
    got = _distributions(arrays)
    for a, g in zip(samples, got):
        ref = distribution(a)
        assert g == ref


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=1.0), max_size=130), st.integers(min_value=1, max_value=60))
def test_running_medians_are_np_median(values, window):
    v = np.array(values, dtype=float)
    got = _running_medians(v, window)
    for i in range(v.size):
        assert got[i] == float(np.median(v[max(0, i + 1 - window): i + 1]))


def test_latency_models_per_cell_in_one_batch(libm):
    """One batch, cells with different delays, jitters and seeds: each equals its own scalar run."""
    models = [LatencyModel(), LatencyModel(delay=0.03), LatencyModel(delay=0.02, jitter=0.015)]
    plants = [PlantOptions(cmd_latency=m, odom_latency=m) for m in models]
    res = simulate_batch("sinusoid", "ekf-snpid", [0], [{}, {}, {}], duration=4.0, plant=plants, record=True)
    for i, p in enumerate(plants):
        ref = _scalar("sinusoid", "ekf-snpid", 0, None, 4.0, p)
        assert np.array_equal(res.commands[:, :, i], ref["commands"])
        _check_metrics(res, i, ref["metrics"])


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6) | st.sampled_from([math.pi, -math.pi, math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 0.0, -0.0, 2 * math.pi]), min_size=1, max_size=40))
def test_wrap_angle_is_the_scalar_remainder(values):
    """Both paths of the array wrap (every angle + pi in [0, 2 pi): no remainder; else np.remainder) give Python's bits."""
    from snpid.protocol.arrays import wrap_angle
    from snpid.protocol.robot import wrap_angle as scalar_wrap

    got = wrap_angle(np.array(values, dtype=float))
    assert [g.hex() for g in got.tolist()] == [scalar_wrap(v).hex() for v in values]  # the bits, the zero's sign too
    inside = [v for v in values if -math.pi <= v < math.pi] or [0.0]  # the path without the remainder
    assert [g.hex() for g in wrap_angle(np.array(inside)).tolist()] == [scalar_wrap(v).hex() for v in inside]


def test_delay_summaries_rows_of_different_lengths():
    from snpid.cli.batch import delay_summaries

    rng = np.random.default_rng(5)
    rows = [rng.random(k) * 0.1 for k in (0, 1, 2, 7, 40)]
    padded = np.full((len(rows), 40), np.nan)
    for i, r in enumerate(rows):
        padded[i, : r.size] = r[::-1]  # any order
    got = delay_summaries(padded, np.array([r.size for r in rows]))
    for g, r in zip(got, rows):
        queue = DeliveryQueue(LatencyModel())
        queue.delays.extend(r.tolist())  # the plant's order: delivery order
        assert g == queue.stats()["delay"]


def test_cells_sharing_networks_share_a_schedule_row(libm):
    """A gain grid's cells share the network rows of the schedule; cells of other networks and seeds
    in the same batch keep theirs: each equals its own in-process run."""
    from snpid.plant_sim.latency import LatencyModel as L

    nets = [(L(), L()), (L(delay=0.03, jitter=0.02), L(delay=0.01)), (L(delay=0.02, loss=0.2), L(delay=0.02, jitter=0.01, jitter_dist="normal"))]
    cells = []
    for seed in (0, 4):
        for cmd, odom in nets:
            for kp in (0.5, 1.5):
                c = ControllerOptions(scenario="sinusoid", controller="pid", params={"kp": kp}, seed=seed, duration=3.0, mode="inprocess")
                cells.append((c, PlantOptions(cmd_latency=cmd, odom_latency=odom)))
    run = run_batch_cells(cells, record=True)
    for i, (c, p) in enumerate(cells):
        sim = simulate(c, p, keep_records=True)
        assert np.array_equal(run.commands[:, :, i], np.array([r.u for r in sim.records])), i
        assert run.results[i]["metrics"]["rms"] == sim.results["metrics"]["rms"], i
        assert run.results[i]["applied_delays"]["cmd"]["delay"] == sim.results["applied_delays"]["cmd"]["delay"], i
    # cells of one network and seed share their timing block's values, and differ from other networks'
    assert run.results[0]["timing"] == run.results[1]["timing"]
    assert run.results[0]["timing"] is not run.results[1]["timing"]  # (copies: a caller may edit one)
