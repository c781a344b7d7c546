"""The five axis controllers and their registry (service/controllers/)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snpid.service.controllers import (
    AXES,
    CONTROLLERS,
    BpPidnn,
    EkfSnpid,
    HrPidnn,
    NonFiniteInput,
    Pid,
    PidAw,
    make_axis_controller,
    make_controllers,
)
from snpid.service.controllers.ekf_snpid import tanh_sech2

NAMES = list(CONTROLLERS)
SEEDED = [n for n, s in CONTROLLERS.items() if s.seeded]
FAST = settings(max_examples=30, deadline=None)

any_finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False)
sequences = st.lists(any_finite, min_size=1, max_size=40)
mixed = st.lists(st.one_of(moderate, any_finite), min_size=1, max_size=60)


def run(c, errors):
    return [c.update(e) for e in errors]


def integrator(c, ref, steps, gain=0.05):
    """Closed loop on y(k+1) = y(k) + gain u(k); returns the error sequence."""
    y = 0.0
    errs = []
    for k in range(1, steps + 1):
        e = ref(k) - y
        errs.append(e)
        y += gain * c.update(e)
    return errs


# --------------------------------------------------------------- registry
def test_registry_names_and_docs():
    assert set(CONTROLLERS) == {"ekf-snpid", "pid", "pid-aw", "bp-pidnn", "hr-pidnn"}
    for name, spec in CONTROLLERS.items():
        assert spec.name == name
        assert spec.cls.name == name
        assert spec.description and "\n" not in spec.description
        assert set(spec.docs) == set(spec.defaults)
        assert all(isinstance(d, str) and d for d in spec.docs.values())
        assert [row[0] for row in spec.table()] == list(spec.defaults)
        assert "limit" in spec.defaults and spec.defaults["limit"] is None


def test_paper_defaults():
    ekf = CONTROLLERS["ekf-snpid"].defaults
    assert (ekf["alpha"], ekf["p0"], ekf["q"], ekf["r"]) == (0.3, 1.0, 0.1, 1e-4)
    assert tuple(ekf["eta"]) == (0.1, 0.01, 0.1)  # (eta_P, eta_I, eta_D): eta2 = 0.01 on KI
    assert ekf["variant"] == "paper"
    for name in ("pid", "pid-aw"):
        d = CONTROLLERS[name].defaults
        assert d["kp"] == {"x": 0.3, "y": 0.3, "theta": 0.2}
        assert d["ki"] == {"x": 0.2, "y": 0.2, "theta": 0.1}
        assert d["kd"] == {"x": 0.1, "y": 0.1, "theta": 0.05}
    assert CONTROLLERS["pid-aw"].defaults["tt"] == 0.1
    cx, cy, cth = make_controllers("pid")
    assert (cx.kp, cx.ki, cx.kd) == (0.3, 0.2, 0.1)
    assert (cy.kp, cy.ki, cy.kd) == (0.3, 0.2, 0.1)
    assert (cth.kp, cth.ki, cth.kd) == (0.2, 0.1, 0.05)


def test_unknown_name_and_parameter():
    with pytest.raises(ValueError, match="nope"):
        make_axis_controller("nope", "x")
    with pytest.raises(ValueError, match="gamma"):
        make_axis_controller("ekf-snpid", "x", {"gamma": 1.0})
    with pytest.raises(ValueError, match="tt"):
        make_controllers("pid", {"tt": 0.1})  # pid has no tt; pid-aw does
    with pytest.raises(ValueError, match="axis"):
        make_axis_controller("pid", "z")
    with pytest.raises(ValueError, match="theta"):
        make_controllers("pid", {"kp": {"x": 1.0, "y": 1.0}})
    with pytest.raises(ValueError, match="variant"):
        make_axis_controller("ekf-snpid", "x", {"variant": "magic"})
    with pytest.raises(ValueError):
        make_axis_controller("ekf-snpid", "x", {"eta": (0.1, 0.1)})


def test_params_scalar_and_per_axis():
    cx, cy, cth = make_controllers("pid-aw", {"kp": {"x": 1.0, "y": 2.0, "theta": 3.0}, "limit": 0.3})
    assert (cx.kp, cy.kp, cth.kp) == (1.0, 2.0, 3.0)
    assert cx.limit == cy.limit == cth.limit == 0.3
    assert cx.ki == 0.2 and cth.ki == 0.1  # untouched defaults stay per-axis
    ex, _, _ = make_controllers("ekf-snpid", {"variant": "safe", "alpha": {"x": 0.5, "y": 0.3, "theta": 0.2}})
    assert ex.alpha == 0.5 and ex.backcalc == "hard" and ex.aw_no_cross and ex.nonneg_gains
    e2 = make_axis_controller("ekf-snpid", "x", {"variant": "safe", "backcalc": "paper"})
    assert e2.backcalc == "paper" and e2.aw_no_cross  # explicit safeguard overrides the variant


@pytest.mark.parametrize("name", SEEDED)
def test_seeding(name):
    errs = [0.3 * math.sin(0.1 * k) for k in range(50)]
    a = make_axis_controller(name, "x", seed=7)
    b = make_axis_controller(name, "x", seed=7)
    c = make_axis_controller(name, "x", seed=8)
    assert run(a, errs) == run(b, errs)
    assert _init(a) == _init(b)
    assert _init(a) != _init(c)
    cx, cy, cth = make_controllers(name, seed=7)
    assert len({_init(cx), _init(cy), _init(cth)}) == 3  # each axis has its own stream
    assert _init(cx) == _init(a)


def _init(c):
    return c.w_out_init if isinstance(c, BpPidnn) else c.w_init


def test_initial_weights_distribution():
    ws = np.array([make_axis_controller("ekf-snpid", "x", seed=s).w_init for s in range(200)])
    assert ws.min() >= 0.0 and ws.max() < 1.0  # U(0, 1)
    assert 0.4 < ws.mean() < 0.6
    fixed = make_axis_controller("ekf-snpid", "x", {"w0": (0.5, 0.2, 0.1)}, seed=123)
    assert fixed.weights == (0.5, 0.2, 0.1)


# ---------------------------------------------------------- EKF-SNPID laws
ALPHA, R, Q = 0.3, 1e-4, 0.1
ETA = np.array([0.1, 0.01, 0.1])


def ekf_reference(errors, w0, alpha=ALPHA, p0=1.0, q=Q, r=R, eta=ETA):
    """Eq. (2)-(13) with numpy matrices, literally, x = [e, I, de], I(k) = S(k-1) + e(k)."""
    w = np.array(w0, dtype=float)
    P = np.eye(3) * p0
    Qm = np.eye(3) * q
    S = 0.0
    e_prev = 0.0
    out = []
    for e in errors:
        x = np.array([e, S + e, e - e_prev])
        v = float(w @ x)
        u = alpha * math.tanh(v)
        e_s = u - v
        e_prime = e + e_s if abs(v) > alpha else e
        H = alpha * (1.0 / math.cosh(v)) ** 2 * x
        K = P @ H / (r + H @ P @ H)
        w = w + eta * K * e
        P = P - np.outer(K, H) @ P + Qm
        S += e_prime
        e_prev = e
        out.append((u, w.copy(), P.copy(), S, e_prime, v))
    return out


def test_tanh_sech2():
    for v in (-800.0, -20.0, -1.3, -1e-9, 0.0, 0.08, 2.5, 30.0, 1e300):
        t, s2 = tanh_sech2(v)
        assert t == pytest.approx(math.tanh(v), rel=1e-14, abs=1e-300)
        ref = 0.0 if abs(v) > 700 else 1.0 / math.cosh(v) ** 2
        assert s2 == pytest.approx(ref, rel=1e-12, abs=1e-300)


def test_ekf_first_step_by_hand():
    w0 = (0.5, 0.2, 0.1)
    c = EkfSnpid(w0=w0)
    u = c.update(0.1)
    # x = [0.1, 0.1, 0.1], v = 0.08 <= alpha: no anti-windup
    v = 0.08
    assert c.state()["v"] == pytest.approx(v, rel=1e-15)
    assert u == pytest.approx(0.3 * math.tanh(0.08), rel=1e-15)
    g = 0.3 / math.cosh(0.08) ** 2
    h = g * 0.1  # all three H entries
    s = R + 3 * h * h  # P0 = I
    k = h / s
    kp, ki, kd = c.weights
    assert kp == pytest.approx(0.5 + 0.1 * k * 0.1, rel=1e-13)
    assert ki == pytest.approx(0.2 + 0.01 * k * 0.1, rel=1e-13)
    assert kd == pytest.approx(0.1 + 0.1 * k * 0.1, rel=1e-13)
    P = c.covariance
    assert P[0, 0] == pytest.approx(1.0 - k * h + 0.1, rel=1e-12)
    assert P[0, 1] == pytest.approx(-k * h, rel=1e-12)
    assert np.array_equal(P, P.T)
    st_ = c.state()
    assert st_["e_prime"] == 0.1 and st_["aw_active"] == 0.0 and st_["integral"] == 0.1
    assert st_["sum_e_prime"] == 0.1
    assert st_["p_trace"] == pytest.approx(np.trace(P))


def test_ekf_second_step_anti_windup_by_hand():
    c = EkfSnpid(w0=(0.5, 0.2, 0.1))
    c.update(0.1)
    w = np.array(c.weights)
    c.update(0.5)
    x = np.array([0.5, 0.1 + 0.5, 0.5 - 0.1])
    v = float(w @ x)
    assert v > ALPHA  # the anti-windup branch of eq. (8)
    st_ = c.state()
    assert st_["v"] == pytest.approx(v, rel=1e-14)
    assert st_["integral"] == pytest.approx(0.6, rel=1e-15)
    u = 0.3 * math.tanh(v)
    assert st_["u"] == pytest.approx(u, rel=1e-14)
    assert st_["e_s"] == pytest.approx(u - v, rel=1e-13)
    assert st_["e_prime"] == pytest.approx(0.5 + u - v, rel=1e-13)
    assert st_["sum_e_prime"] == pytest.approx(0.1 + 0.5 + u - v, rel=1e-13)
    assert st_["saturated"] == 1.0
    # the corrected sum enters the integral input of the next step (causality choice)
    c.update(0.2)
    assert c.state()["integral"] == pytest.approx(0.1 + 0.5 + u - v + 0.2, rel=1e-13)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    errors = list(rng.normal(0.0, 0.4, size=120))
    w0 = tuple(rng.uniform(0, 1, size=3))
    c = EkfSnpid(w0=w0)
    ref = ekf_reference(errors, w0)
    n_aw = 0
    for e, (u, w, P, S, e_prime, v) in zip(errors, ref):
        assert c.update(e) == pytest.approx(u, rel=1e-9, abs=1e-12)
        assert np.allclose(c.weights, w, rtol=1e-9, atol=1e-12)
        assert np.allclose(c.covariance, P, rtol=1e-9, atol=1e-12)
        assert c.state()["sum_e_prime"] == pytest.approx(S, rel=1e-9, abs=1e-12)
        n_aw += abs(v) > ALPHA
    assert 0 < n_aw < len(errors)  # both branches of eq. (8) exercised


def test_ekf_input_order_p_i_d():
    """w = (KP, KI, KD) multiply (e, sum e, de); eta2 = 0.01 acts on KI only."""
    c = EkfSnpid(w0=(0.0, 1.0, 0.0), eta=(0.0, 0.0, 0.0))
    for k, e in enumerate([0.05, 0.05, 0.05], start=1):
        c.update(e)
        assert c.state()["v"] == pytest.approx(0.05 * k)  # v = KI * integral
    c = EkfSnpid(w0=(0.0, 0.0, 1.0), eta=(0.0, 0.0, 0.0))
    c.update(0.05)
    c.update(0.15)
    assert c.state()["v"] == pytest.approx(0.1)  # v = KD * (e(k) - e(k-1))
    c = EkfSnpid(w0=(0.2, 0.2, 0.2), eta=(0.0, 0.01, 0.0))
    c.update(0.1)
    kp, ki, kd = c.weights
    assert kp == 0.2 and kd == 0.2 and ki != 0.2
    st_ = c.state()
    assert (st_["kp"], st_["ki"], st_["kd"]) == c.weights


@FAST
@given(sequences, st.sampled_from(["paper", "safe"]), st.sampled_from([None, 0.2]))
def test_ekf_output_bounded(errors, variant, limit):
    c = EkfSnpid(variant=variant, limit=limit, rng=np.random.default_rng(1))
    bound = ALPHA if limit is None else limit
    for e in errors:
        u = c.update(e)
        assert math.isfinite(u) and abs(u) <= bound
    assert all(math.isfinite(v) for v in c.state().values())


@FAST
@given(mixed)
def test_ekf_paper_anti_windup_only_when_v_exceeds_alpha(errors):
    c = EkfSnpid(rng=np.random.default_rng(2))
    s_prev = 0.0
    for e in errors:
        u = c.update(e)
        st_ = c.state()
        ec = max(min(e, 1e9), -1e9)
        assert st_["integral"] == s_prev + ec or st_["integral"] in (1e15, -1e15)
        if abs(st_["v"]) > ALPHA:
            assert st_["aw_active"] == 1.0
            assert st_["e_s"] == u - st_["v"]
            assert st_["e_prime"] == ec + (u - st_["v"])
        else:
            assert st_["aw_active"] == 0.0
            assert st_["e_prime"] == ec
            assert st_["sum_e_prime"] == st_["integral"]
        s_prev = st_["sum_e_prime"]


def test_ekf_safe_backcalc_modes():
    # hard: zero inside the linear range, sat(alpha v) - alpha v outside
    c = EkfSnpid(w0=(2.0, 0.0, 0.0), eta=(0.0, 0.0, 0.0), backcalc="hard")
    c.update(0.4)  # v = 0.8 > alpha but alpha v = 0.24 < alpha
    assert c.state()["e_s"] == 0.0 and c.state()["e_prime"] == 0.4
    c.reset()
    c.update(2.0)  # v = 4, alpha v = 1.2
    assert c.state()["e_s"] == pytest.approx(0.3 - 1.2)
    c = EkfSnpid(w0=(2.0, 0.0, 0.0), eta=(0.0, 0.0, 0.0), backcalc="hard", limit=0.1)
    c.update(0.4)  # alpha v = 0.24 beyond the limit 0.1
    assert c.state()["e_s"] == pytest.approx(0.1 - 0.24)
    assert c.state()["u"] == 0.1 and c.state()["saturated"] == 1.0
    c = EkfSnpid(w0=(2.0, 0.0, 0.0), eta=(0.0, 0.0, 0.0), backcalc="linear")
    c.update(0.4)
    assert c.state()["e_s"] == pytest.approx(0.3 * math.tanh(0.8) - 0.24)


def test_ekf_no_cross_and_nonneg():
    # a huge v with a small integral: the paper's e' would flip the integral's sign
    c = EkfSnpid(w0=(10.0, 0.1, 0.0), eta=(0.0, 0.0, 0.0))
    c.update(1.0)
    assert c.state()["sum_e_prime"] < 0.0  # literal: through zero
    c = EkfSnpid(w0=(10.0, 0.1, 0.0), eta=(0.0, 0.0, 0.0), aw_no_cross=True)
    c.update(1.0)
    assert c.state()["sum_e_prime"] == 0.0 and c.state()["e_prime"] == 0.0
    c = EkfSnpid(w0=(0.0, 0.0, 0.0), nonneg_gains=True)
    for e in (1.0, -1.0, 0.5, -2.0, 3.0):
        c.update(e)
        assert min(c.weights) >= 0.0


def test_ekf_paper_variant_failure_is_reproduced_and_safe_fixes_it():
    """The documented failure of the literal law: 1 m step, seed 0 (notes, benchmark)."""
    paper = make_axis_controller("ekf-snpid", "x", seed=0)
    errs = integrator(paper, lambda k: 1.0, 400)
    assert paper.weights[1] < 0.0  # KI flipped sign ...
    assert abs(errs[-1]) > 3.0  # ... and the loop ran away
    safe = make_axis_controller("ekf-snpid", "x", {"variant": "safe"}, seed=0)
    errs = integrator(safe, lambda k: 1.0, 400)
    assert min(safe.weights) >= 0.0 and abs(errs[-1]) < 1e-3


def test_ekf_p_max():
    c = EkfSnpid(p_max=5.0, rng=np.random.default_rng(0))
    for _ in range(100):
        c.update(0.0)  # H = 0: P grows by Q every step
    assert c.state()["p_trace"] == pytest.approx(5.0)
    c = EkfSnpid(rng=np.random.default_rng(0))
    for _ in range(100):
        c.update(0.0)
    assert c.state()["p_trace"] == pytest.approx(3.0 + 100 * 0.3)


def test_ekf_validation():
    for bad in ({"alpha": 0.0}, {"r": 0.0}, {"p0": -1.0}, {"q": -0.1}, {"limit": 0.0},
                {"backcalc": "x"}, {"eta": (1.0, math.nan, 1.0)}, {"p_max": 0.0}):
        with pytest.raises(ValueError):
            EkfSnpid(**bad)


# -------------------------------------------------------------- PID laws
def test_pid_by_hand():
    c = Pid(kp=0.3, ki=0.2, kd=0.1)
    assert c.update(1.0) == pytest.approx(0.6)
    assert c.update(0.5) == pytest.approx(0.4)
    assert c.update(-0.25) == pytest.approx(0.1)
    assert c.state()["integral"] == pytest.approx(1.25)
    c = Pid(kp=0.3, ki=0.2, kd=0.1, limit=0.5)
    assert c.update(1.0) == 0.5
    assert c.state()["saturated"] == 1.0 and c.state()["u_unsat"] == pytest.approx(0.6)
    assert c.update(-5.0) == -0.5


def test_pid_aw_by_hand():
    c = PidAw(kp=0.3, ki=0.2, kd=0.1, limit=0.5, tt=0.1, period=0.05)
    assert c.update(1.0) == 0.5  # u = 0.6, clipped
    assert c.state()["integral"] == pytest.approx(1.0)  # the sum used at this step
    assert c.state()["integral_next"] == pytest.approx(1.0 + 0.5 * (0.5 - 0.6) / 0.2)
    # S = 0.75 + 0.5: u = 0.15 + 0.25 - 0.05 (pid would give 0.4)
    assert c.update(0.5) == pytest.approx(0.35)


@FAST
@given(st.lists(moderate, min_size=1, max_size=60), st.sampled_from([None, 1e6]))
def test_pid_aw_equals_pid_without_saturation(errors, limit):
    a = Pid(kp=0.3, ki=0.2, kd=0.1, limit=limit)
    b = PidAw(kp=0.3, ki=0.2, kd=0.1, limit=limit)
    for e in errors:
        assert a.update(e) == b.update(e)  # bit-identical
        assert a.state()["integral"] == b.state()["integral"]


def test_pid_aw_integral_bounded_where_pid_winds_up():
    a = make_axis_controller("pid", "x", {"limit": 0.3})
    b = make_axis_controller("pid-aw", "x", {"limit": 0.3})
    for _ in range(2000):
        a.update(1.0)
        b.update(1.0)
    assert a.state()["integral"] == pytest.approx(2000.0)
    # equilibrium: e = (h/Tt)(u - u_sat)/KI -> u = 0.7, S(k) = (0.7 - 0.3) / 0.2 = 2
    assert b.state()["integral"] == pytest.approx(2.0, rel=1e-9)
    assert b.state()["integral_next"] == pytest.approx(1.0, rel=1e-9)  # minus this step's e
    # and in closed loop the anti-windup overshoots less
    a = make_axis_controller("pid", "x", {"limit": 0.3})
    b = make_axis_controller("pid-aw", "x", {"limit": 0.3})
    ea = integrator(a, lambda k: 3.0, 1500)
    eb = integrator(b, lambda k: 3.0, 1500)
    assert -min(eb) < 0.5 * -min(ea)


def test_pid_aw_ki_zero():
    c = PidAw(kp=1.0, ki=0.0, kd=0.0, limit=0.1)
    assert c.update(1.0) == 0.1 and math.isfinite(c.state()["integral_next"])


# ------------------------------------------------------ BP-PIDNN, HR-PIDNN
def test_bp_pidnn_by_hand():
    c = BpPidnn(w0=(0.3, 0.2, 0.1), eta_out=0.1, eta_hidden=0.05)
    assert c.update(1.0) == pytest.approx(0.6)  # r = 0, y = -1: every net = 1
    u = c.update(0.5)
    # delta = 0.5: w_out += 0.05 h(k-1) = +0.05; w_y -= 0.025 w_out_old (y(k-1) = -1)
    wy = np.array([-1.0075, -1.005, -1.0025])
    n = wy * -0.5
    h = np.array([n[0], 1.0 + n[1], n[2] - 1.0])
    assert u == pytest.approx(float(np.array([0.35, 0.25, 0.15]) @ h), rel=1e-12)
    st_ = c.state()
    assert (st_["kp"], st_["ki"], st_["kd"]) == pytest.approx((0.35, 0.25, 0.15))
    assert st_["integral"] == pytest.approx(h[1])


def test_bp_pidnn_update_is_step_in_reference_frame():
    a = BpPidnn(w0=(0.3, 0.2, 0.1), jacobian="sign")
    b = BpPidnn(w0=(0.3, 0.2, 0.1), jacobian="sign")
    for k in range(100):
        e = 0.3 * math.sin(0.2 * k)
        assert a.update(e) == b.step(0.0, -e)


def test_bp_pidnn_jacobian_sign():
    c = BpPidnn(w0=(0.3, 0.2, 0.1), jacobian="sign")
    u1 = c.step(1.0, 0.0)
    assert u1 > 0
    c.step(1.0, -0.1)  # y went down while u went up: sign(dy/du) = -1
    assert c.state()["jacobian"] == -1.0
    c = BpPidnn(w0=(0.3, 0.2, 0.1))
    c.step(1.0, 0.0)
    c.step(1.0, -0.1)
    assert c.state()["jacobian"] == 1.0  # "one"


def test_bp_pidnn_neuron_limit():
    c = BpPidnn(w0=(1.0, 1.0, 1.0), neuron_limit=1.0, eta_out=0.0, eta_hidden=0.0)
    assert c.update(5.0) == pytest.approx(3.0)


def test_hr_pidnn_by_hand():
    c = HrPidnn(w0=(0.2, 0.5, 0.3), k_gain=1.0, eta=(0.4, 0.35, 0.4))
    assert c.update(1.0) == pytest.approx(1.0)  # x = [1, 1, 1], u(0) = 0: no Hebb step yet
    u = c.update(0.5)
    w = np.array([0.2 + 0.4 * 0.5, 0.5 + 0.35 * 0.5, 0.3 + 0.4 * 0.5])  # e u(k-1) x(k-1)
    x = np.array([-0.5, 0.5, -1.5])
    assert u == pytest.approx(1.0 + float(w @ x) / w.sum(), rel=1e-12)
    st_ = c.state()
    assert (st_["kp"], st_["ki"], st_["kd"]) == pytest.approx(tuple(w / w.sum()))


def test_hr_pidnn_limit_stores_applied_command():
    c = HrPidnn(w0=(0.0, 1.0, 0.0), eta=(0.0, 0.0, 0.0), limit=0.3)
    assert c.update(1.0) == 0.3
    assert c.update(-0.1) == pytest.approx(0.2)  # from the applied 0.3, not 1.0


# -------------------------------------------------- all five: properties
def make(name, seed=0):
    return make_axis_controller(name, "x", seed=seed)


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(errors=mixed)
def test_finite_for_any_finite_input(name, errors):
    c = make(name)
    for e in errors:
        assert math.isfinite(c.update(e))
    assert all(math.isfinite(v) for v in c.state().values())
    if isinstance(c, BpPidnn):
        for e in errors:
            assert math.isfinite(c.step(e, -e))


@pytest.mark.parametrize("name", NAMES)
def test_finite_long_and_huge(name):
    rng = np.random.default_rng(5)
    heavy = rng.standard_cauchy(20000) * 10.0 ** rng.integers(-3, 30, 20000)
    for params in ({}, {"limit": 0.3}):
        c = make_axis_controller(name, "x", params, seed=1)
        for e in heavy:
            assert math.isfinite(c.update(float(e)))
        for e in [1e300] * 500 + [-1e300] * 500 + [1.7976931348623157e308, -5e-324]:
            assert math.isfinite(c.update(e))
        assert all(math.isfinite(v) for v in c.state().values())


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_input_raises_and_changes_nothing(name):
    a, b = make(name), make(name)
    errs = [0.1, -0.2, 0.3, 0.05]
    out_a = []
    for e in errs:
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(NonFiniteInput):
                a.update(bad)
            with pytest.raises(NonFiniteInput):
                a.step(bad, 0.0)
            with pytest.raises(NonFiniteInput):
                a.step(0.0, bad)
        out_a.append(a.update(e))
    assert out_a == run(b, errs)
    assert issubclass(NonFiniteInput, ValueError)


@pytest.mark.parametrize("name", NAMES)
def test_reset_reproduces(name):
    c = make(name, seed=3)
    errs = [0.5 * math.cos(0.07 * k) + 0.2 for k in range(300)]
    first = run(c, errs)
    s1 = c.state()
    c.reset()
    assert run(c, errs) == first
    assert c.state() == s1


@pytest.mark.parametrize("name", NAMES)
def test_state_keys(name):
    c = make(name)
    c.update(0.1)
    st_ = c.state()
    for key in ("u", "e", "kp", "ki", "kd", "integral", "saturated"):
        assert isinstance(st_[key], float)
    if name == "ekf-snpid":
        for key in ("v", "e_s", "p_trace", "e_prime"):
            assert isinstance(st_[key], float)


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_integrator_step(name):
    """Every controller, defaults and seed 0, drives a 0.2 m step on y += 0.05 u."""
    c = make(name)
    errs = integrator(c, lambda k: 0.2, 800)
    first = sum(abs(e) for e in errs[:100]) / 100
    last = sum(abs(e) for e in errs[-100:]) / 100
    assert last < 0.25 * first
    assert abs(errs[-1]) < 0.05


@pytest.mark.parametrize("step", [1.0, 3.0])
def test_closed_loop_safe_variant_large_steps(step):
    for seed in range(3):
        c = make_axis_controller("ekf-snpid", "x", {"variant": "safe"}, seed=seed)
        errs = integrator(c, lambda k: step, 1200)
        assert abs(errs[-1]) < 1e-3 and min(errs) > -0.1 * step


def test_axes_constant():
    assert AXES == ("x", "y", "theta")
