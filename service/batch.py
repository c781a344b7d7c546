"""The vectorised batch path: many controllers x seeds stepped as numpy arrays, for sweeps.

One scalar run (``snpid.cli.harness.simulate``) costs a few tens of microseconds per
tick in CPython; a sweep of hundreds of cells (parameter sets x seeds) spends
almost all of that in interpreter overhead. This module steps ``N`` cells at
once: every state variable of a controller is one array, so one numpy operation
advances every cell, and the same for a kinematic plant. It computes the same
discrete laws as the scalar code, in the same floating-point order, so with zero
latency a batch run reproduces the scalar trajectories to rounding (tested in
``tests/test_batch.py`` against ``simulate`` to 1e-12).

>>> res = simulate_batch("sinusoid", "ekf-snpid", seeds=range(100))   # doctest: +SKIP
>>> res.metrics["rms"]["y"].shape                                        # doctest: +SKIP
(100,)

Layout
------
Controller state arrays have shape ``(3, N)``: row 0, 1, 2 is the x, y, theta
axis, column ``i`` is cell ``i``. Each weight, each entry of the EKF covariance
(hand-unrolled: ``p11 p12 p13 p22 p23 p33`` as six separate arrays, symmetric by
construction, as in ``EkfSnpid``), each integral state is one such array; per
axis parameters (gains, rates, limits) are ``(3, N)`` arrays too, so every cell
may have its own numeric parameters. Plant arrays have shape ``(N,)`` (pose
``(3, N)``, wheel angles ``(4, N)``).

What is vectorised
------------------
* Controllers: ``ekf-snpid`` (every variant: ``backcalc`` paper/linear/hard,
  ``aw_no_cross``, ``nonneg_gains``, ``p_max``, ``limit``, and the numerical
  guards), ``pid`` and ``pid-aw``. Cells are built by the registry
  (``snpid.service.controllers.make_controllers``) and their resolved parameters and
  seeded initial weights are read back, so a batch cell starts exactly where the
  scalar controller of the same parameters and seed starts. Numeric parameters
  may differ per cell; ``backcalc`` must be the same for all cells of a batch.
* Plant: the ideal kinematic base of ``plant_sim`` (no motor lag, no odometry
  noise, no rpm/encoder quantisation, zero network delay), with each wheel
  clamped to the wheel limit and the pose integrated exactly for a constant
  twist over each period (``snpid.protocol.robot.integrate_twist``, vectorised). The
  odometry is integrated from wheel-angle increments like the scalar plant's, so
  the pose the controller sees is the same float computation.
* Not vectorised: latency, jitter, loss, motor lag, noise and quantisation (the
  scalar plant's event queue has per-message state), the delay predictor and
  the stale-odometry policy (never active at zero delay), ``bp-pidnn`` and
  ``hr-pidnn``. ``simulate_batch`` refuses what it does not model.

This module is pure like the scalar core: no clock, no I/O (the benchmarks in
``benchmarks/`` time it). It imports nothing from ``plant_sim`` (service and
plant_sim are peers); the plant here is built from ``snpid.protocol.robot`` alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from snpid.protocol.robot import Geometry, MecanumKinematics, geometry as geometry_preset
from snpid.service.controllers import AXES, AxisController, NonFiniteInput, make_controllers
from snpid.service.controllers import ekf_snpid as _ekf
from snpid.service.controllers import pid as _pid
from snpid.service.controllers.ekf_snpid import EkfSnpid
from snpid.service.controllers.pid import Pid, PidAw
from snpid.service.scenarios import Scenario, get_scenario

__all__ = [
    "BATCH_CONTROLLERS",
    "BatchController",
    "BatchEkfSnpid",
    "BatchKinematicPlant",
    "BatchPid",
    "BatchPidAw",
    "BatchResult",
    "BatchSetup",
    "build_cells",
    "integrate_twist",
    "make_batch_controller",
    "prepare_batch",
    "run_batch",
    "simulate_batch",
    "wheels_from_world",
]

Cells = Sequence[Sequence[AxisController]]  # N cells, each (x, y, theta) controllers

_INF = math.inf
_TWO_PI = 2.0 * math.pi

# The elementary functions the batch path calls, one place to swap them: numpy's
# SIMD exp/expm1 differ from libm's (which the scalar path calls through
# ``math``) by at most one ulp for a few percent of arguments; a test swaps in
# libm-exact versions to check that everything else is bit-identical.
_exp = np.exp
_expm1 = np.expm1
_sin = np.sin
_cos = np.cos


def _rows(cells: Cells, get: Any) -> np.ndarray:
    """A (3, N) float array of ``get(controller)`` for every cell and axis."""
    return np.array([[float(get(cell[a])) for cell in cells] for a in range(3)], dtype=float)


def _check_cells(cells: Cells, cls: type, name: str) -> list[tuple[AxisController, AxisController, AxisController]]:
    out = []
    for i, cell in enumerate(cells):
        if len(cell) != 3:
            raise ValueError(f"batch {name}: cell {i} has {len(cell)} axis controllers, need 3 (x, y, theta)")
        for c in cell:
            if type(c) is not cls:
                raise TypeError(f"batch {name}: cell {i} holds a {type(c).__name__}, expected {cls.__name__}")
        out.append(tuple(cell))
    if not out:
        raise ValueError(f"batch {name}: no cells")
    return out  # type: ignore[return-value]


class BatchController:
    """Common interface: ``update(e)`` with ``e`` a (3, N) array of axis errors -> (3, N) commands.

    After each update, ``u`` holds the commands, ``saturated`` the (3, N) bool
    flags the scalar controllers report as ``state()["saturated"]``.
    """

    name = ""
    n: int
    u: np.ndarray
    saturated: np.ndarray

    def reset(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def update(self, e: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


def _clip_error(e: np.ndarray, e_max: float, who: str) -> np.ndarray:
    """The scalar guards ``check_finite`` and ``clip(e, +-e_max)``, with a two-op fast path."""
    if not (np.abs(e).max() <= e_max):
        if not np.isfinite(e).all():
            raise NonFiniteInput(f"{who}: non-finite error input in the batch")
        e = np.minimum(np.maximum(e, -e_max), e_max)
    return e


# ----------------------------------------------------------------------------- EKF-SNPID
class BatchEkfSnpid(BatchController):
    """EKF-SNPID (``snpid.service.controllers.ekf_snpid``) for N cells x 3 axes at once.

    Parameters
    ----------
    cells : sequence of (x, y, theta) :class:`EkfSnpid`
        Usually from :func:`build_cells`. Their resolved parameters and initial
        weights are copied; the scalar objects are not used afterwards.

    State (all (3, N) arrays): ``w1 w2 w3`` (KP, KI, KD), ``p11 p12 p13 p22 p23 p33``
    (the covariance's upper triangle), ``s`` (sum of the anti-windup errors),
    ``e_prev``; ``guards`` (int, (3, N)) counts numerical guards firing, as the
    scalar ``state()["guards"]``.
    """

    name = "ekf-snpid"

    def __init__(self, cells: Cells) -> None:
        cells = _check_cells(cells, EkfSnpid, self.name)
        backcalcs = {c.backcalc for cell in cells for c in cell}
        if len(backcalcs) != 1:
            raise ValueError(f"batch ekf-snpid: every cell must use the same backcalc, got {sorted(backcalcs)}")
        self.backcalc: str = backcalcs.pop()
        self.n = len(cells)
        self.alpha = _rows(cells, lambda c: c.alpha)
        self.alpha4 = self.alpha * 4.0  # the scalar computes alpha * 4.0 first: same bits
        self.r = _rows(cells, lambda c: c.r)
        self.eta1, self.eta2, self.eta3 = (_rows(cells, lambda c, i=i: c.eta[i]) for i in range(3))
        self.q1, self.q2, self.q3 = (_rows(cells, lambda c, i=i: c.q[i]) for i in range(3))
        self.p0 = tuple(_rows(cells, lambda c, i=i: c.p0[i]) for i in range(3))
        self.limit = _rows(cells, lambda c: _INF if c.limit is None else c.limit)
        self.has_limit = bool(np.isfinite(self.limit).any())
        self.a_eff = _rows(cells, lambda c: c._a_eff)
        self.p_max = _rows(cells, lambda c: _INF if c.p_max is None else c.p_max)
        self.has_p_max = bool(np.isfinite(self.p_max).any())
        self.aw_no_cross = _rows(cells, lambda c: c.aw_no_cross).astype(bool)
        self.any_no_cross = bool(self.aw_no_cross.any())
        self.nonneg = _rows(cells, lambda c: c.nonneg_gains).astype(bool)
        self.any_nonneg = bool(self.nonneg.any())
        self.w_init = tuple(_rows(cells, lambda c, i=i: c.w_init[i]) for i in range(3))
        self.reset()

    def reset(self) -> None:
        """Back to the initial weights, P = diag(p0), zero integral and previous error."""
        self.w1, self.w2, self.w3 = (w.copy() for w in self.w_init)
        zeros = np.zeros((3, self.n))
        self.p11, self.p22, self.p33 = (p.copy() for p in self.p0)
        self.p12, self.p13, self.p23 = zeros.copy(), zeros.copy(), zeros.copy()
        self.s = zeros.copy()
        self.e_prev = zeros.copy()
        self.guards = np.zeros((3, self.n), dtype=np.int64)
        self.u = zeros.copy()
        self.saturated = np.zeros((3, self.n), dtype=bool)

    @property
    def weights(self) -> np.ndarray:
        """(3, 3, N): [KP, KI, KD] x axis x cell."""
        return np.stack([self.w1, self.w2, self.w3])

    @property
    def p_trace(self) -> np.ndarray:
        return self.p11 + self.p22 + self.p33

    def update(self, e: np.ndarray) -> np.ndarray:
        """One step of every cell and axis: eq. (2)-(13) exactly as ``EkfSnpid.update``."""
        e = _clip_error(np.asarray(e, dtype=float), _ekf.E_MAX, self.name)
        de = e - self.e_prev
        xi = self.s + e
        alpha = self.alpha
        w1, w2, w3 = self.w1, self.w2, self.w3
        v = w1 * e + w2 * xi + w3 * de
        # tanh and sech^2 from one exp, both branches of tanh_sech2 then selected
        a = np.abs(v)
        small = a < 0.5
        m2a = -2.0 * a
        m = _expm1(m2a)
        ex_b = _exp(m2a)
        ex = np.where(small, 1.0 + m, ex_b)
        d = np.where(small, 2.0 + m, 1.0 + ex_b)
        t = np.where(small, -m, 1.0 - ex_b) / d
        t = np.where(v < 0.0, -t, t)
        u = alpha * t
        if self.has_limit:
            lim = self.limit
            ua = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
        else:
            ua = u

        # ---- anti-windup, eq. (8)-(9) or the linear/hard back-calculation
        big_v = a > alpha  # v > alpha or v < -alpha
        bc = self.backcalc
        if bc == "paper":
            es = u - v
            active = big_v
        elif bc == "linear":
            es = ua - alpha * v
            active = None  # always
        else:  # hard
            av = alpha * v
            a_eff = self.a_eff
            hi = av > a_eff
            lo = av < -a_eff
            es = np.where(hi, a_eff - av, np.where(lo, -a_eff - av, 0.0))
            active = hi | lo
        s_new = xi + es if active is None else np.where(active, xi + es, xi)
        if self.any_no_cross:
            cross = self.aw_no_cross & (s_new != 0.0) & ((s_new > 0.0) != (xi > 0.0))
            if active is not None:
                cross &= active
            s_new = np.where(cross, 0.0, s_new)
        if not (np.abs(s_new).max() <= _ekf.S_MAX):
            over = np.abs(s_new) > _ekf.S_MAX
            self.guards += over
            s_new = np.where(over, np.where(s_new > 0.0, _ekf.S_MAX, -_ekf.S_MAX), s_new)

        # ---- EKF training, eq. (10)-(13), hand-unrolled 3x3
        g = self.alpha4 * ex / (d * d)
        h1 = g * e
        h2 = g * xi
        h3 = g * de
        p11, p12, p13, p22, p23, p33 = self.p11, self.p12, self.p13, self.p22, self.p23, self.p33
        ph1 = p11 * h1 + p12 * h2 + p13 * h3
        ph2 = p12 * h1 + p22 * h2 + p23 * h3
        ph3 = p13 * h1 + p23 * h2 + p33 * h3
        s = self.r + h1 * ph1 + h2 * ph2 + h3 * ph3
        ok = None
        if not (s.min() > 0.0 and s.max() < _INF):
            ok = (s > 0.0) & (s < _INF)
            self.guards += ~ok
            s = np.where(ok, s, 1.0)
        inv = 1.0 / s
        k1 = ph1 * inv
        k2 = ph2 * inv
        k3 = ph3 * inv
        nw1 = w1 + self.eta1 * k1 * e
        nw2 = w2 + self.eta2 * k2 * e
        nw3 = w3 + self.eta3 * k3 * e
        n11 = p11 - k1 * ph1 + self.q1
        n12 = p12 - k1 * ph2
        n13 = p13 - k1 * ph3
        n22 = p22 - k2 * ph2 + self.q2
        n23 = p23 - k2 * ph3
        n33 = p33 - k3 * ph3 + self.q3
        if ok is not None:  # skipped updates: weights kept, P += Q
            nw1 = np.where(ok, nw1, w1)
            nw2 = np.where(ok, nw2, w2)
            nw3 = np.where(ok, nw3, w3)
            n11 = np.where(ok, n11, p11 + self.q1)
            n12 = np.where(ok, n12, p12)
            n13 = np.where(ok, n13, p13)
            n22 = np.where(ok, n22, p22 + self.q2)
            n23 = np.where(ok, n23, p23)
            n33 = np.where(ok, n33, p33 + self.q3)
        if self.any_nonneg:
            nn = self.nonneg
            nw1 = np.where(nn & (nw1 < 0.0), 0.0, nw1)
            nw2 = np.where(nn & (nw2 < 0.0), 0.0, nw2)
            nw3 = np.where(nn & (nw3 < 0.0), 0.0, nw3)
        wm = _ekf.W_MAX
        if not (np.abs(nw1).max() <= wm and np.abs(nw2).max() <= wm and np.abs(nw3).max() <= wm):
            bad = ~((np.abs(nw1) <= wm) & (np.abs(nw2) <= wm) & (np.abs(nw3) <= wm))
            self.guards += bad
            nw1 = np.where(np.isnan(nw1), w1, np.clip(nw1, -wm, wm))
            nw2 = np.where(np.isnan(nw2), w2, np.clip(nw2, -wm, wm))
            nw3 = np.where(np.isnan(nw3), w3, np.clip(nw3, -wm, wm))
        tr = n11 + n22 + n33
        capped = tr > self.p_max if self.has_p_max else None
        if (capped is not None and capped.any()) or not (tr.min() > 0.0 and tr.max() <= _ekf.P_MAX):
            n11, n12, n13, n22, n23, n33 = self._trace_guard(tr, capped, (n11, n12, n13, n22, n23, n33))
        self.p11, self.p12, self.p13, self.p22, self.p23, self.p33 = n11, n12, n13, n22, n23, n33
        self.w1, self.w2, self.w3 = nw1, nw2, nw3
        self.s = s_new
        self.e_prev = e
        self.u = ua
        self.saturated = big_v | (ua != u) if self.has_limit else big_v
        return ua

    def _trace_guard(self, tr: np.ndarray, capped: np.ndarray | None, p: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """``p_max`` scaling and the trace(P) numerical guard, per cell (rare path)."""
        if capped is None:
            capped = np.zeros(tr.shape, dtype=bool)
        with np.errstate(divide="ignore", invalid="ignore"):
            bad = ~capped & ~((tr > 0.0) & (tr <= _ekf.P_MAX))
            finite_pos = (tr > 0.0) & (tr < _INF)
            c = np.where(capped, self.p_max / tr, np.where(bad & finite_pos, _ekf.P_MAX / tr, 1.0))
            self.guards += bad
            reset = bad & ~finite_pos
            out = [x * c for x in p]
        a1, a2, a3 = self.p0
        diag = {0: a1, 3: a2, 5: a3}
        for i in range(6):
            out[i] = np.where(reset, diag[i] if i in diag else 0.0, out[i])
        return tuple(out)


# ----------------------------------------------------------------------------- PID, PID-AW
class BatchPid(BatchController):
    """The discrete PID (``snpid.service.controllers.pid.Pid``, eq. 20-22) for N cells x 3 axes.

    State: ``s`` (integral of the error), ``e_prev``; parameters ``kp ki kd limit``, all (3, N).
    """

    name = "pid"
    _cls: type = Pid

    def __init__(self, cells: Cells) -> None:
        cells = _check_cells(cells, self._cls, self.name)
        self.n = len(cells)
        self.kp = _rows(cells, lambda c: c.kp)
        self.ki = _rows(cells, lambda c: c.ki)
        self.kd = _rows(cells, lambda c: c.kd)
        self.limit = _rows(cells, lambda c: _INF if c.limit is None else c.limit)
        self.has_limit = bool(np.isfinite(self.limit).any())
        self._init_extra(cells)
        self.reset()

    def _init_extra(self, cells: Cells) -> None:
        pass

    def reset(self) -> None:
        zeros = np.zeros((3, self.n))
        self.s = zeros.copy()
        self.e_prev = zeros.copy()
        self.u = zeros.copy()
        self.u_raw = zeros.copy()
        self.saturated = np.zeros((3, self.n), dtype=bool)

    def _law(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = _clip_error(np.asarray(e, dtype=float), _pid.E_MAX, self.name)
        s = self.s + e
        if not (np.abs(s).max() <= _pid.S_MAX):
            s = np.minimum(np.maximum(s, -_pid.S_MAX), _pid.S_MAX)
        u = self.kp * e + self.ki * s + self.kd * (e - self.e_prev)
        if not (np.abs(u).max() <= _pid.U_MAX):  # the scalar _finite(): NaN -> 0, clip +-1e300
            u = np.where(np.isnan(u), 0.0, np.minimum(np.maximum(u, -_pid.U_MAX), _pid.U_MAX))
        if self.has_limit:
            lim = self.limit
            us = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
        else:
            us = u
        self.s = s
        self.e_prev = e
        self.u_raw = u
        self.u = us
        self.saturated = us != u
        return u, us

    def update(self, e: np.ndarray) -> np.ndarray:
        """One step of every cell and axis, as ``Pid.update``."""
        return self._law(e)[1]


class BatchPidAw(BatchPid):
    """PID with back-calculation anti-windup (``PidAw``): ``S += (period/tt) (u_sat - u) / KI`` after a clip."""

    name = "pid-aw"
    _cls = PidAw

    def _init_extra(self, cells: Cells) -> None:
        self.kb = _rows(cells, lambda c: c._kb)
        self.ki_safe = np.where(self.ki != 0.0, self.ki, 1.0)

    def update(self, e: np.ndarray) -> np.ndarray:
        """One step of every cell and axis, as ``PidAw.update``."""
        u, us = self._law(e)
        if self.has_limit:
            corr = (us != u) & (self.ki != 0.0)
            if corr.any():
                s = self.s + self.kb * (us - u) / self.ki_safe
                s = np.minimum(np.maximum(s, -_pid.S_MAX), _pid.S_MAX)
                s = np.where(np.isnan(s), 0.0, s)
                self.s = np.where(corr, s, self.s)
        return us


BATCH_CONTROLLERS: dict[str, type[BatchController]] = {"ekf-snpid": BatchEkfSnpid, "pid": BatchPid, "pid-aw": BatchPidAw}


def make_batch_controller(name: str, cells: Cells) -> BatchController:
    """The batch controller ``name`` (``ekf-snpid``, ``pid``, ``pid-aw``) over ``cells``."""
    try:
        cls = BATCH_CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"no batch implementation of {name!r}; batch controllers: {', '.join(BATCH_CONTROLLERS)}") from None
    return cls(cells)


# ----------------------------------------------------------------------------- kinematics
def wheels_from_world(
    kin: MecanumKinematics,
    theta: np.ndarray,
    xdot: np.ndarray,
    ydot: np.ndarray,
    thetadot: np.ndarray,
    sincos: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``MecanumKinematics.wheels_from_world`` for arrays: (4, N) wheel speeds, rad/s (eq. 23).

    ``sincos`` = ``(sin theta, cos theta)`` if already known (the batch plant caches them).
    """
    if sincos is None:
        s, c = _sin(theta), _cos(theta)
    else:
        s, c = sincos
    vx = c * xdot + s * ydot
    vy = -s * xdot + c * ydot
    kw = kin._k * thetadot
    r = kin._r
    a = vx - vy
    b = vx + vy
    out = np.empty((4,) + np.shape(vx))
    np.divide(a - kw, r, out=out[0])
    np.divide(b + kw, r, out=out[1])
    np.divide(b - kw, r, out=out[2])
    np.divide(a + kw, r, out=out[3])
    return out


def twist_from_wheels(kin: MecanumKinematics, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``MecanumKinematics.twist_from_wheels`` for a (4, N) array: (vx, vy, omega)."""
    q = 0.25 * kin._r
    w1, w2, w3, w4 = w[0], w[1], w[2], w[3]
    vx = q * (w1 + w2 + w3 + w4)
    vy = q * (-w1 + w2 + w3 - w4)
    omega = q * (-w1 + w2 - w3 + w4) / kin._k
    return vx, vy, omega


def integrate_twist(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    omega: np.ndarray,
    dt: float,
    sincos0: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """``snpid.protocol.robot.integrate_twist`` for arrays: exact pose after a constant body twist for ``dt``.

    Returns ``(x1, y1, theta1, (sin theta1, cos theta1))``; pass the last item
    back as ``sincos0`` of the next call to save two of the six trig evaluations.
    Both branches of the scalar function (closed form, and the second-order
    midpoint rule where ``|omega dt| < 1e-6``) are computed and selected per cell.
    """
    dtheta = omega * dt
    theta1 = theta + dtheta
    if sincos0 is None:
        s0, c0 = _sin(theta), _cos(theta)
    else:
        s0, c0 = sincos0
    s1 = _sin(theta1)
    c1 = _cos(theta1)
    small = np.abs(dtheta) < 1e-6
    ds = s1 - s0
    with np.errstate(divide="ignore", invalid="ignore"):
        x1 = x + (vx * ds + vy * (c1 - c0)) / omega
        y1 = y + (vx * (c0 - c1) + vy * ds) / omega
    if small.any():
        tm = theta + 0.5 * dtheta
        cm = _cos(tm)
        sm = _sin(tm)
        f = 1.0 - dtheta * dtheta / 24.0
        x1 = np.where(small, x + f * (cm * vx - sm * vy) * dt, x1)
        y1 = np.where(small, y + f * (sm * vx + cm * vy) * dt, y1)
    return x1, y1, theta1, (s1, c1)


class BatchKinematicPlant:
    """N ideal kinematic mecanum bases (``snpid.plant_sim.base.KinematicBase`` without lag, noise or quantisation).

    Parameters
    ----------
    geometry : Geometry
        Dimensions and the wheel limit (rad/s; ``inf`` for none).
    n : int
        Number of bases.
    true_pose : bool
        Also integrate the true pose (``KinematicBase.pose``); the odometry pose
        (what the controller sees) is always integrated.
    initial_pose : (x, y, theta)
        Where every base and its odometry start (the scenario's ``initial_pose``).

    ``ox, oy, oth`` are the (N,) odometry pose arrays (``odometry`` stacks them
    to (3, N)); ``heading_sincos`` caches ``(sin oth, cos oth)``;
    ``wheel_angles`` is (4, N). ``advance(wheels, dt)`` clamps the (4, N)
    setpoints to the limit and holds them for ``dt`` seconds, exactly as
    ``set_wheel_setpoints`` + ``advance`` of the scalar base with ``motor_lag=0``.
    """

    def __init__(self, geometry: Geometry, n: int, *, true_pose: bool = False, initial_pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        if n < 1:
            raise ValueError(f"batch plant needs n >= 1, got {n}")
        if len(initial_pose) != 3 or not all(math.isfinite(float(v)) for v in initial_pose):
            raise ValueError(f"batch plant initial_pose must be three finite numbers, got {initial_pose!r}")
        self.initial_pose = tuple(float(v) for v in initial_pose)
        self.geometry = geometry
        self.kinematics = MecanumKinematics(geometry)
        self.n = n
        self.track_true = bool(true_pose)
        self.reset()

    def reset(self) -> None:
        n = self.n
        x0, y0, th0 = self.initial_pose
        self.ox, self.oy, self.oth = np.full(n, x0), np.full(n, y0), np.full(n, th0)
        self.heading_sincos = (_sin(self.oth), _cos(self.oth))
        self.true = np.stack((self.ox, self.oy, self.oth)) if self.track_true else None
        self.wheel_angles = np.zeros((4, n))
        self.wheel_velocities = np.zeros((4, n))
        self.clamped = np.zeros(n, dtype=bool)
        self.elapsed = 0.0

    @property
    def odometry(self) -> np.ndarray:
        """The (3, N) odometry pose (x, y, theta)."""
        return np.stack((self.ox, self.oy, self.oth))

    def advance(self, wheels: np.ndarray, dt: float) -> None:
        """Apply the (4, N) wheel setpoints (clamped to the limit) and move every base by ``dt`` s."""
        limit = self.geometry.wheel_limit
        w = np.asarray(wheels, dtype=float)
        if limit < _INF:
            self.clamped = (np.abs(w) > limit).any(axis=0)
            w = np.where(w > limit, limit, np.where(w < -limit, -limit, w))
        self.wheel_velocities = w
        if dt == 0.0:
            return
        self.elapsed += dt
        kin = self.kinematics
        dphi = w * dt
        if self.true is not None:
            vx, vy, om = twist_from_wheels(kin, dphi / dt)
            p = self.true
            self.true = np.stack(integrate_twist(p[0], p[1], p[2], vx, vy, om, dt)[:3])
        last = self.wheel_angles
        angles = last + dphi
        d = angles - last  # the encoder increment, as the scalar odometry computes it
        self.wheel_angles = angles
        dx, dy, dth = twist_from_wheels(kin, d)
        self.ox, self.oy, self.oth, self.heading_sincos = integrate_twist(self.ox, self.oy, self.oth, dx, dy, dth, 1.0, self.heading_sincos)


# ----------------------------------------------------------------------------- the batch run
@dataclass
class BatchResult:
    """What :func:`simulate_batch` returns. Cell ``i`` ran ``params[param_index[i]]`` with ``seeds[i]``.

    ``metrics[name][axis]`` is an (N,) array for the names of
    ``snpid.service.metrics.tracking_metrics`` (``rms``, ``mad``, ``max_abs``,
    ``overshoot``, ``effort``, ``saturation_time``; ``mad_about_mean`` only when
    the run was recorded). ``t`` are the sampling instants (s). With ``record``:
    ``errors``, ``poses`` (odometry), ``commands`` (u_x, u_y, u_theta) as
    (steps, 3, N) arrays, ``wheels`` (steps, 4, N); with ``true_pose`` also
    ``true_poses`` (steps + 1, 3, N) from t = 0 to the end.
    """

    scenario: Scenario
    controller: str
    params: list[dict[str, Any]]
    seeds: np.ndarray
    param_index: np.ndarray
    t: np.ndarray
    metrics: dict[str, dict[str, np.ndarray]]
    errors: np.ndarray | None = None
    poses: np.ndarray | None = None
    commands: np.ndarray | None = None
    wheels: np.ndarray | None = None
    true_poses: np.ndarray | None = None
    guards: np.ndarray | None = None
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.seeds.size)

    @property
    def axis_steps(self) -> int:
        """Controller axis updates done: 3 x cells x ticks."""
        return 3 * self.n * int(self.t.size)

    def cell_metrics(self, i: int) -> dict[str, dict[str, float]]:
        """Metrics of cell ``i`` as plain floats, shaped like ``results["metrics"]`` of a scalar run."""
        return {name: {axis: float(v[i]) for axis, v in per_axis.items()} for name, per_axis in self.metrics.items()}


def build_cells(scenario: Scenario, controller: str, seeds: Sequence[int], params: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None) -> tuple[list, list[dict[str, Any]], np.ndarray, np.ndarray]:
    """Scalar controllers of every cell (params outer, seeds inner), as ``build_loop`` makes them.

    Returns ``(cells, params_list, seeds_per_cell, param_index_per_cell)``.
    """
    if params is None:
        plist: list[dict[str, Any]] = [{}]
    elif isinstance(params, Mapping):
        plist = [dict(params)]
    else:
        plist = [dict(p) for p in params]
        if not plist:
            raise ValueError("simulate_batch: params is an empty sequence")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("simulate_batch: no seeds")
    cells, cell_seed, cell_param = [], [], []
    for i, p in enumerate(plist):
        merged = scenario.params_for(controller, p)
        for s in seeds:
            cells.append(make_controllers(controller, merged, seed=s))
            cell_seed.append(s)
            cell_param.append(i)
    return cells, plist, np.array(cell_seed, dtype=np.int64), np.array(cell_param, dtype=np.int64)


def simulate_batch(
    scenario: str | Scenario,
    controller: str,
    seeds: Sequence[int] = (0,),
    params: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    *,
    duration: float | None = None,
    period: float | None = None,
    geometry: str | None = None,
    wheel_limit: float | None = None,
    watchdog: float | None = 0.2,
    initial_pose: Sequence[float] | None = None,
    record: bool = False,
    true_pose: bool = False,
) -> BatchResult:
    """Run one scenario for every (params, seed) cell at once; zero latency, ideal kinematic plant.

    Equivalent, cell by cell, to ``snpid.cli.harness.simulate(ControllerOptions(scenario,
    controller, params=p, seed=s, duration=..., period=..., geometry=...),
    PlantOptions(wheel_limit=..., watchdog=...))`` with the plant's defaults (no
    latency, noise, lag or quantisation, odometry at 20 Hz, the scenario's
    initial pose): same initial weights, same laws, same float operations in the
    same order. The one difference is numpy's SIMD ``exp``/``expm1`` (AVX-512
    builds), which differ from libm's by at most one unit in the last place for
    a few percent of arguments; the closed loop carries that to ~1e-13 on the
    paper's scenarios (up to ~1e-10 in strongly saturated variants). With those
    SIMD kernels disabled (``NPY_DISABLE_CPU_FEATURES``) the errors are
    bit-identical (``tests/test_batch.py`` checks both).

    Parameters
    ----------
    scenario : str or Scenario
        Registry name (``snpid.service.scenarios``) or a scenario object.
    controller : str
        ``ekf-snpid``, ``pid`` or ``pid-aw``.
    seeds : sequence of int
        Seeds of the controllers' initial weights (``make_controllers``).
    params : mapping, sequence of mappings or None
        Controller parameter overrides on top of the scenario's; a sequence
        gives one group of cells per mapping. N = len(params) x len(seeds);
        cell ``i`` has ``param_index[i]``, ``seeds[i]`` (params outer, seeds inner).
    duration, period, geometry
        Scenario overrides, as ``ControllerOptions``. The period must equal the
        plant's odometry period (0.05 s, 20 Hz) as in ``simulate``'s defaults.
    wheel_limit : float or None
        The plant's wheel limit override (rad/s); None = the geometry preset's.
    watchdog : float or None
        The plant's command watchdog (s): it must not fire, i.e. be None, 0 or
        longer than the period.
    initial_pose : (x, y, theta) or None
        Where the bases start; None = the scenario's ``initial_pose``.
    record : bool
        Keep (steps, 3, N) errors, poses and commands (8 bytes x 3 x N x steps each).
    true_pose : bool
        Also integrate and return the true poses.

    Returns
    -------
    BatchResult
        Per-cell metrics (``metrics[name][axis]`` arrays of shape (N,)) and,
        if recorded, the trajectories.
    """
    setup = prepare_batch(
        scenario, controller, seeds, params, duration=duration, period=period, geometry=geometry,
        wheel_limit=wheel_limit, watchdog=watchdog, initial_pose=initial_pose, true_pose=true_pose,
    )
    return run_batch(setup, record=record)


@dataclass
class BatchSetup:
    """A prepared batch run (:func:`prepare_batch`): cells built, controller and plant at their initial state."""

    scenario: Scenario
    controller_name: str
    params: list[dict[str, Any]]
    seeds: np.ndarray
    param_index: np.ndarray
    controller: BatchController
    plant: BatchKinematicPlant
    kinematics: MecanumKinematics

    @property
    def n(self) -> int:
        return self.controller.n


def prepare_batch(
    scenario: str | Scenario,
    controller: str,
    seeds: Sequence[int] = (0,),
    params: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    *,
    duration: float | None = None,
    period: float | None = None,
    geometry: str | None = None,
    wheel_limit: float | None = None,
    watchdog: float | None = 0.2,
    initial_pose: Sequence[float] | None = None,
    true_pose: bool = False,
) -> BatchSetup:
    """The set-up half of :func:`simulate_batch` (same arguments): validate, build the cells, controller and plant."""
    scn = get_scenario(scenario) if isinstance(scenario, str) else scenario
    scn = scn.with_overrides(duration=duration, period=period, geometry=geometry)
    odom_period = 1.0 / 20.0
    if scn.period != odom_period:
        raise NotImplementedError(f"simulate_batch: the period {scn.period} s must equal the plant's odometry period {odom_period} s")
    if watchdog is not None and watchdog != 0.0 and not watchdog > scn.period:
        raise NotImplementedError(f"simulate_batch: a watchdog of {watchdog} s would fire within the {scn.period} s period")
    cells, plist, cell_seed, cell_param = build_cells(scn, controller, seeds, params)
    ctrl = make_batch_controller(controller, cells)
    kin = MecanumKinematics(geometry_preset(scn.geometry))  # the controller's J(theta), as build_loop
    plant_geometry = geometry_preset(scn.geometry)
    if wheel_limit is not None:
        plant_geometry = plant_geometry.with_limit(float(wheel_limit))
    pose0 = scn.initial_pose if initial_pose is None else initial_pose
    plant = BatchKinematicPlant(plant_geometry, ctrl.n, true_pose=true_pose, initial_pose=pose0)
    return BatchSetup(scn, controller, plist, cell_seed, cell_param, ctrl, plant, kin)


def run_batch(setup: BatchSetup, *, record: bool = False) -> BatchResult:
    """The stepping half of :func:`simulate_batch`: reset the prepared controller and plant, run from t = 0 to the end."""
    scn = setup.scenario
    ctrl = setup.controller
    plant = setup.plant
    ctrl.reset()
    plant.reset()
    kin = setup.kinematics
    controller = setup.controller_name
    plist, cell_seed, cell_param = setup.params, setup.seeds, setup.param_index
    n = ctrl.n
    true_pose = plant.track_true

    steps = scn.steps
    T = scn.period
    traj = scn.trajectory
    t_samples = np.array([k * T for k in range(steps)])
    if record:
        rec_e = np.empty((steps, 3, n))
        rec_p = np.empty((steps, 3, n))
        rec_u = np.empty((steps, 3, n))
        rec_w = np.empty((steps, 4, n))
    rec_true = np.empty((steps + 1, 3, n)) if true_pose else None
    if rec_true is not None:
        rec_true[0] = plant.true
    sum_sq = np.zeros((3, n))
    sum_abs = np.zeros((3, n))
    max_abs = np.zeros((3, n))
    effort = np.zeros((3, n))
    sat_count = np.zeros((3, n), dtype=np.int64)
    over_sign = over_max = None
    ref_col = np.empty((3, 1))
    nonfinite = 0
    t_prev = 0.0
    for k in range(steps):
        t = k * T
        ref = traj(t - 0.0)
        ref_col[:, 0] = ref
        e = np.empty((3, n))
        np.subtract(ref[0], plant.ox, out=e[0])
        np.subtract(ref[1], plant.oy, out=e[1])
        np.subtract(ref[2], plant.oth, out=e[2])
        e[2] = np.remainder(e[2] + math.pi, _TWO_PI) - math.pi
        u = ctrl.update(e)
        wheels = wheels_from_world(kin, plant.oth, u[0], u[1], u[2], plant.heading_sincos)
        if not np.isfinite(wheels.sum()):  # ControlLoop never sends a non-finite command
            bad = ~np.isfinite(wheels).all(axis=0)
            nonfinite += int(bad.sum())
            wheels = np.where(bad, 0.0, wheels)
        # metrics (snpid.service.metrics.tracking_metrics, accumulated)
        ae = np.abs(e)
        sum_sq += e * e
        sum_abs += ae
        np.maximum(max_abs, ae, out=max_abs)
        effort += np.abs(u)
        sat_count += ctrl.saturated
        if over_sign is None or record:
            pose = plant.odometry
        if over_sign is None:
            over_sign = np.sign(ref_col - pose)
            over_max = over_sign * (pose - ref_col)
        else:  # s (y - r) with y - r = -(r - y) = -e for x and y; theta from the unwrapped pose
            np.maximum(over_max[0], over_sign[0] * (plant.ox - ref[0]), out=over_max[0])
            np.maximum(over_max[1], over_sign[1] * (plant.oy - ref[1]), out=over_max[1])
            np.maximum(over_max[2], over_sign[2] * (plant.oth - ref[2]), out=over_max[2])
        if record:
            rec_e[k] = e
            rec_p[k] = pose
            rec_u[k] = u
            rec_w[k] = wheels
        until = (k + 1) * T
        plant.advance(wheels, until - t_prev)
        t_prev = until
        if rec_true is not None:
            rec_true[k + 1] = plant.true

    metrics: dict[str, dict[str, np.ndarray]] = {}
    per = {
        "rms": np.sqrt(sum_sq / steps),
        "mad": sum_abs / steps,
        "max_abs": max_abs,
        "overshoot": np.where(over_sign == 0.0, 0.0, np.maximum(0.0, over_max)) if over_max is not None else np.zeros((3, n)),
        "effort": effort * T,
        "saturation_time": sat_count / steps,
    }
    if record:
        per["mad_about_mean"] = np.mean(np.abs(rec_e - rec_e.mean(axis=0)), axis=0)
    for name, arr in per.items():
        metrics[name] = {axis: arr[i].copy() for i, axis in enumerate(AXES)}
    guards = getattr(ctrl, "guards", None)
    return BatchResult(
        scenario=scn,
        controller=controller,
        params=plist,
        seeds=cell_seed,
        param_index=cell_param,
        t=t_samples,
        metrics=metrics,
        errors=rec_e if record else None,
        poses=rec_p if record else None,
        commands=rec_u if record else None,
        wheels=rec_w if record else None,
        true_poses=rec_true,
        guards=None if guards is None else guards.copy(),
        counters={"ticks": steps, "cells": n, "nonfinite_commands": nonfinite},
    )
