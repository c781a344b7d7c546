"""The paper's two neural-PID baselines (Sec. 4.1): BP-PIDNN [4] and HR-PIDNN [19].

The paper gives neither controller's equations nor parameters, only that their
weights are initialised randomly and that no output limits are set. We implement
the standard forms from the literature; every parameter below is *our* choice
(docs/paper-notes-controllers.md). Both are per step, no sampling time.

BP-PIDNN -- the PID neural network (PIDNN) of Shu & Pi, "PID neural networks for
time-delay systems", Comput. Chem. Eng. 24 (2000) 859-862 (the paper's ref. [22]),
as used decentralised, one network per axis, by Chen, He & Zhou, "Decentralized
PID neural network control for a quadrotor helicopter subjected to wind
disturbance", J. Cent. South Univ. 22 (2015) 168-179 (ref. [4]). A 2-3-1 net::

    inputs         r(k), y(k)
    hidden nets    n_j(k) = w_rj r(k) + w_yj y(k),      j in {P, I, D}
    hidden outs    h_P(k) = n_P(k)
                   h_I(k) = h_I(k-1) + n_I(k)
                   h_D(k) = n_D(k) - n_D(k-1)
                   (each optionally clipped to +-neuron_limit, Shu & Pi use 1)
    output         u(k) = sum_j w_j h_j(k)

trained online by backpropagation of J = e(k)^2/2, e(k) = r(k) - y(k), which is
the consequence of u(k-1), so step k's gradients use step k-1's activations::

    delta   = e(k) * J_p,  J_p = 1 ("one") or sign((y(k)-y(k-1)) / (u(k-1)-u(k-2))) ("sign")
    w_j    += eta_out    * delta * h_j(k-1)
    w_ij   += eta_hidden * delta * w_j * x_i(k-1)      (dh_j/dn_j = 1, exact for P, I, D)

``step(r, y)`` feeds r and y; ``update(e)`` feeds the reference frame moved to
the reference, ``(r, y) = (0, -e)``, so Delta y = -Delta e (exact for a constant
reference). Initial weights: input layer ``w_r = +1, w_y = -1`` (Shu & Pi's
initialisation: the hidden neurons then see the error), output layer (the
gains) random U(w0_low, w0_high).

HR-PIDNN -- the single-neuron adaptive PID with the supervised Hebb rule
(Rivera-Mejia, Leon-Rubio, Arzabala-Contreras, "PID based on a single artificial
neural network algorithm for intelligent sensors", J. Appl. Res. Technol. 10
(2012) 262-282, ref. [19]; the classic incremental form, e.g. Liu Jinkun,
*Advanced PID control and MATLAB simulation*)::

    x(k)  = [ e(k)-e(k-1),  e(k),  e(k)-2e(k-1)+e(k-2) ]      (P, I, D of the incremental law)
    w_i  += eta_i * e(k) * u(k-1) * x_i(k-1)                   supervised Hebb, eta = (eta_P, eta_I, eta_D)
    u(k)  = u(k-1) + K * sum_i w_i x_i(k) / sum_i |w_i|

The stored ``u(k-1)`` is the applied (clipped) command when ``limit`` is set
(velocity form). Effective gains: KP = K w_1/sum|w|, KI = K w_2/sum|w|, KD = K w_3/sum|w|.

Numerical guards (never active in ordinary operation): inputs clipped to +-1e9,
states and weights to +-1e15/+-1e9, output to +-1e15; counted in ``guards``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from snpid.service.controllers.base import AxisController, check_finite, check_limit as _limit, check_triple as _triple

E_MAX = 1e9
H_MAX = 1e15  # hidden-state / command clip
W_MAX = 1e9


def _clip(x: float, m: float) -> float:
    if x > m:
        return m
    if x < -m:
        return -m
    return x




def _init_weights(w0, low, high, rng, who):
    if w0 is not None:
        return _triple(w0, "w0", who)
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise ValueError(f"{who}: bad w0 bounds ({low!r}, {high!r})")
    if rng is None:
        rng = np.random.default_rng(0)
    return tuple(float(v) for v in rng.uniform(low, high, size=3))


class BpPidnn(AxisController):
    """BP-PIDNN: Shu & Pi's 2-3-1 PID neural network trained by backpropagation (module doc).

    Parameters (our choices; the paper gives none)
    ----------
    eta_out : output-layer (gain) learning rate (0.002)
    eta_hidden : input-layer learning rate (0.0005)
    jacobian : ``"one"`` (plant sign +1, default) or ``"sign"`` (sign(Dy/Du), Shu & Pi)
    w0 : initial output weights (KP, KI, KD); ``None`` draws U(w0_low, w0_high)
    w0_low, w0_high : (0.0, 0.5)
    w_in0 : initial input weights ((w_rP, w_rI, w_rD), (w_yP, w_yI, w_yD)), default +1 / -1
    neuron_limit : clip of the hidden outputs (``None``; Shu & Pi use 1.0)
    limit : output clip (``None``, the paper sets none for this comparison)
    """

    name = "bp-pidnn"

    def __init__(
        self,
        *,
        eta_out: float = 0.002,
        eta_hidden: float = 0.0005,
        jacobian: str = "one",
        w0: Sequence[float] | None = None,
        w0_low: float = 0.0,
        w0_high: float = 0.5,
        w_in0: Sequence[Sequence[float]] | None = None,
        neuron_limit: float | None = None,
        limit: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        who = self.name
        self.eta_out = float(eta_out)
        self.eta_hidden = float(eta_hidden)
        if not (math.isfinite(self.eta_out) and math.isfinite(self.eta_hidden)):
            raise ValueError(f"{who}: learning rates must be finite")
        if jacobian not in ("one", "sign"):
            raise ValueError(f"{who}: jacobian must be 'one' or 'sign', got {jacobian!r}")
        self.jacobian = jacobian
        self.limit = _limit(limit, who)
        self.neuron_limit = _limit(neuron_limit, who)
        self.w_out_init = _init_weights(w0, w0_low, w0_high, rng, who)
        if w_in0 is None:
            self.w_in_init = ((1.0, 1.0, 1.0), (-1.0, -1.0, -1.0))
        else:
            rows = tuple(w_in0)
            if len(rows) != 2:
                raise ValueError(f"{who}: w_in0 needs two rows (from r, from y)")
            self.w_in_init = (_triple(rows[0], "w_in0[0]", who), _triple(rows[1], "w_in0[1]", who))
        self.reset()

    def reset(self) -> None:
        self._wo = list(self.w_out_init)
        self._wr = list(self.w_in_init[0])
        self._wy = list(self.w_in_init[1])
        self._h = [0.0, 0.0, 0.0]  # h_P, h_I, h_D at k-1
        self._nd_prev = 0.0
        self._r_prev = 0.0
        self._y_prev = 0.0
        self._u_prev = 0.0
        self._u_prev2 = 0.0
        self._jac = 1.0
        self._k = 0
        self.guards = 0
        self._u = 0.0
        self._u_raw = 0.0
        self._e = 0.0

    def update(self, error: float) -> float:
        e = check_finite(error, self.name)
        return self._step(0.0, -e)

    def step(self, reference: float, measurement: float) -> float:
        r = check_finite(reference, self.name)
        y = check_finite(measurement, self.name)
        return self._step(r, y)

    def _step(self, r: float, y: float) -> float:
        r = _clip(r, E_MAX)
        y = _clip(y, E_MAX)
        e = _clip(r - y, E_MAX)
        wo, wr, wy, h = self._wo, self._wr, self._wy, self._h
        # ---- learn from e(k) with the activations of step k-1
        if self._k > 0:
            if self.jacobian == "sign":
                du = self._u_prev - self._u_prev2
                dy = y - self._y_prev
                if du != 0.0 and dy != 0.0:
                    self._jac = 1.0 if (dy > 0.0) == (du > 0.0) else -1.0
            delta = e * self._jac
            rp, yp = self._r_prev, self._y_prev
            g_out = self.eta_out * delta
            g_hid = self.eta_hidden * delta
            for j in range(3):
                wj = wo[j]
                wo[j] = _clip(wj + g_out * h[j], W_MAX)
                wr[j] = _clip(wr[j] + g_hid * wj * rp, W_MAX)
                wy[j] = _clip(wy[j] + g_hid * wj * yp, W_MAX)
        # ---- forward
        n_p = wr[0] * r + wy[0] * y
        n_i = wr[1] * r + wy[1] * y
        n_d = wr[2] * r + wy[2] * y
        h_p = n_p
        h_i = h[1] + n_i
        h_d = n_d - self._nd_prev
        nl = self.neuron_limit
        if nl is not None:
            h_p, h_i, h_d = _clip(h_p, nl), _clip(h_i, nl), _clip(h_d, nl)
        h_p, h_i, h_d = _clip(h_p, H_MAX), _clip(h_i, H_MAX), _clip(h_d, H_MAX)
        u = wo[0] * h_p + wo[1] * h_i + wo[2] * h_d
        if not -H_MAX <= u <= H_MAX:
            self.guards += 1
            u = 0.0 if u != u else _clip(u, H_MAX)
        ua = u if self.limit is None else _clip(u, self.limit)
        h[0], h[1], h[2] = h_p, h_i, h_d
        self._nd_prev = n_d
        self._r_prev, self._y_prev = r, y
        self._u_prev2, self._u_prev = self._u_prev, ua
        self._k += 1
        self._u, self._u_raw, self._e = ua, u, e
        return ua

    @property
    def saturated(self) -> bool:
        return self._u != self._u_raw

    def state(self) -> dict[str, float]:
        wo = self._wo
        return {
            "u": self._u,
            "e": self._e,
            "kp": wo[0],
            "ki": wo[1],
            "kd": wo[2],
            "integral": self._h[1],
            "saturated": 1.0 if self._u != self._u_raw else 0.0,
            "h_p": self._h[0],
            "h_d": self._h[2],
            "jacobian": self._jac,
            "guards": float(self.guards),
        }


class HrPidnn(AxisController):
    """HR-PIDNN: single-neuron incremental PID with the supervised Hebb rule (module doc).

    Parameters (our choices; the paper gives none)
    ----------
    k_gain : neuron gain K (1.0)
    eta : Hebb rates (eta_P, eta_I, eta_D) (0.4, 0.35, 0.4), Liu's textbook values
    w0 : initial raw weights; ``None`` draws U(w0_low, w0_high) = U(0, 1)
    limit : output clip (``None``, the paper sets none for this comparison)
    """

    name = "hr-pidnn"

    def __init__(
        self,
        *,
        k_gain: float = 1.0,
        eta: Sequence[float] = (0.4, 0.35, 0.4),
        w0: Sequence[float] | None = None,
        w0_low: float = 0.0,
        w0_high: float = 1.0,
        limit: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        who = self.name
        self.k_gain = float(k_gain)
        if not math.isfinite(self.k_gain):
            raise ValueError(f"{who}: k_gain must be finite, got {k_gain!r}")
        self.eta = _triple(eta, "eta", who)
        self.limit = _limit(limit, who)
        self.w_init = _init_weights(w0, w0_low, w0_high, rng, who)
        self.reset()

    def reset(self) -> None:
        self._w1, self._w2, self._w3 = self.w_init
        self._e1 = 0.0
        self._e2 = 0.0
        self._x = (0.0, 0.0, 0.0)
        self._u_prev = 0.0
        self._sum_e = 0.0
        self.guards = 0
        self._u = 0.0
        self._u_raw = 0.0
        self._e = 0.0

    def update(self, error: float) -> float:
        e = _clip(check_finite(error, self.name), E_MAX)
        up = self._u_prev
        x1p, x2p, x3p = self._x
        c = e * up
        eta1, eta2, eta3 = self.eta
        w1 = self._w1 + eta1 * c * x1p
        w2 = self._w2 + eta2 * c * x2p
        w3 = self._w3 + eta3 * c * x3p
        if not (-W_MAX <= w1 <= W_MAX and -W_MAX <= w2 <= W_MAX and -W_MAX <= w3 <= W_MAX):
            self.guards += 1
            w1, w2, w3 = _clip(w1, W_MAX), _clip(w2, W_MAX), _clip(w3, W_MAX)
        e1 = self._e1
        x1 = e - e1
        x2 = e
        x3 = e - 2.0 * e1 + self._e2
        n = abs(w1) + abs(w2) + abs(w3)
        if n > 0.0:
            du = self.k_gain * (w1 * x1 + w2 * x2 + w3 * x3) / n
        else:
            du = 0.0
        u = up + du
        if not -H_MAX <= u <= H_MAX:
            self.guards += 1
            u = up if u != u else _clip(u, H_MAX)
        ua = u if self.limit is None else _clip(u, self.limit)
        self._w1, self._w2, self._w3 = w1, w2, w3
        self._x = (x1, x2, x3)
        self._e2 = e1
        self._e1 = e
        self._u_prev = ua
        self._sum_e = _clip(self._sum_e + e, H_MAX)
        self._u, self._u_raw, self._e = ua, u, e
        return ua

    def gains(self) -> tuple[float, float, float]:
        """Effective (KP, KI, KD) = K w / sum|w|."""
        n = abs(self._w1) + abs(self._w2) + abs(self._w3)
        if n == 0.0:
            return (0.0, 0.0, 0.0)
        k = self.k_gain / n
        return (k * self._w1, k * self._w2, k * self._w3)

    @property
    def saturated(self) -> bool:
        return self._u != self._u_raw

    def state(self) -> dict[str, float]:
        kp, ki, kd = self.gains()
        return {
            "u": self._u,
            "e": self._e,
            "kp": kp,
            "ki": ki,
            "kd": kd,
            "integral": self._sum_e,
            "saturated": 1.0 if self._u != self._u_raw else 0.0,
            "w1": self._w1,
            "w2": self._w2,
            "w3": self._w3,
            "guards": float(self.guards),
        }
