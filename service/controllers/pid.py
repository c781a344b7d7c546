"""The conventional discrete PID of the paper (eq. 20-22) and its back-calculation variant.

``pid``, eq. (20)-(22), per step k and per axis (no sampling time: the integral is
the plain sum of the per-step errors, the derivative the plain difference)::

    S(k) = S(k-1) + e(k)                      (S(0) = 0, e(0) = 0)
    u(k) = KP e(k) + KI S(k) + KD (e(k) - e(k-1))
    u_sat(k) = clip(u(k), -limit, limit)      (limit=None: no clip; the integral winds up)

``pid-aw``, back-calculation anti-windup (Astrom & Murray, *Feedback Systems*,
2008, Sec. 10.4, the paper's ref. [29]). The continuous law is
``dI/dt = ki e + (u_sat - u)/Tt`` for the integral *term* I = ki * int(e).
Their discrete implementation (Sec. 10.5) updates ``I += ki h e + (h/Tt)(u_sat - u)``,
so the tracking constant enters a per-step law only through the ratio h/Tt. The
paper's laws keep the integral of the *error* S with a per-step KI, so we write
the same correction on S, divided by KI::

    u(k)     = KP e(k) + KI S(k) + KD (e(k) - e(k-1))       with S(k) as for pid
    S(k)    <- S(k) + (period / tt) * (u_sat(k) - u(k)) / KI  after the output
               (acts from step k+1; skipped when KI == 0, where there is no integral)

with ``tt`` the paper's "Ts = 0.1" (s) and ``period`` the sampling time (0.05 s,
Sec. 4.1), per-step gain h/Tt = 0.5. This ratio is the only place a time enters
the per-step laws. When the output is not clipped the correction is exactly 0.0,
so pid-aw is bit-identical to pid.

Numerical guards (never active in ordinary operation): the error is clipped to
+-1e9, the integral to +-1e15, and a non-finite result (only possible with
absurd gains) is clipped to +-1e300.
"""

from __future__ import annotations

import math

from snpid.service.controllers.base import AxisController, check_finite, check_limit as _limit

E_MAX = 1e9
S_MAX = 1e15
U_MAX = 1e300


def _finite(u: float) -> float:
    if u != u:
        return 0.0
    if u > U_MAX:
        return U_MAX
    if u < -U_MAX:
        return -U_MAX
    return u


def _gain(value: float, what: str, who: str) -> float:
    g = float(value)
    if not math.isfinite(g):
        raise ValueError(f"{who}: {what} must be finite, got {value!r}")
    return g




class Pid(AxisController):
    """Discrete PID, eq. (20)-(22), with an optional output clip and no anti-windup.

    Parameters: ``kp``, ``ki``, ``kd`` (per-step gains), ``limit`` (``None``).
    The paper's Sec. 4.1 values (x, y, theta): KP 0.3/0.3/0.2, KI 0.2/0.2/0.1,
    KD 0.1/0.1/0.05 (set by the registry).
    """

    name = "pid"
    __slots__ = ("kp", "ki", "kd", "limit", "_s", "_e_prev", "_u", "_u_raw", "_e", "_xi")

    def __init__(
        self,
        *,
        kp: float,
        ki: float,
        kd: float,
        limit: float | None = None,
        rng: object = None,  # accepted for a uniform constructor; PID is deterministic
    ) -> None:
        self.kp = _gain(kp, "kp", self.name)
        self.ki = _gain(ki, "ki", self.name)
        self.kd = _gain(kd, "kd", self.name)
        self.limit = _limit(limit, self.name)
        self.reset()

    def reset(self) -> None:
        self._s = 0.0
        self._e_prev = 0.0
        self._u = 0.0
        self._u_raw = 0.0
        self._e = 0.0
        self._xi = 0.0

    def _law(self, error: float) -> tuple[float, float]:
        """Shared by pid and pid-aw: integrate, compute (u_raw, u_sat)."""
        e = check_finite(error, self.name)
        if e > E_MAX:
            e = E_MAX
        elif e < -E_MAX:
            e = -E_MAX
        s = self._s + e
        if s > S_MAX:
            s = S_MAX
        elif s < -S_MAX:
            s = -S_MAX
        u = _finite(self.kp * e + self.ki * s + self.kd * (e - self._e_prev))
        us = u
        lim = self.limit
        if lim is not None:
            if us > lim:
                us = lim
            elif us < -lim:
                us = -lim
        self._s = s
        self._xi = s
        self._e_prev = e
        self._e = e
        self._u_raw = u
        self._u = us
        return u, us

    def update(self, error: float) -> float:
        return self._law(error)[1]

    @property
    def saturated(self) -> bool:
        return self._u != self._u_raw

    def state(self) -> dict[str, float]:
        return {
            "u": self._u,
            "e": self._e,
            "kp": self.kp,
            "ki": self.ki,
            "kd": self.kd,
            "integral": self._xi,
            "saturated": 1.0 if self._u != self._u_raw else 0.0,
            "u_unsat": self._u_raw,
        }


class PidAw(Pid):
    """PID with back-calculation anti-windup (Astrom & Murray), see the module doc.

    Parameters: ``kp``, ``ki``, ``kd``, ``limit`` (``None``: then identical to pid),
    ``tt`` tracking time constant in s (0.1, the paper's "Ts"), ``period`` the
    sampling time in s (0.05); the per-step correction gain is ``period / tt``.
    """

    name = "pid-aw"
    __slots__ = ("tt", "period", "_kb")

    def __init__(
        self,
        *,
        kp: float,
        ki: float,
        kd: float,
        limit: float | None = None,
        tt: float = 0.1,
        period: float = 0.05,
        rng: object = None,
    ) -> None:
        self.tt = float(tt)
        self.period = float(period)
        if not (math.isfinite(self.tt) and self.tt > 0.0):
            raise ValueError(f"pid-aw: tt must be a positive finite number, got {tt!r}")
        if not (math.isfinite(self.period) and self.period > 0.0):
            raise ValueError(f"pid-aw: period must be a positive finite number, got {period!r}")
        self._kb = self.period / self.tt
        super().__init__(kp=kp, ki=ki, kd=kd, limit=limit)

    @property
    def correction_gain(self) -> float:
        """The per-step back-calculation gain ``period / tt`` (read-only)."""
        return self._kb

    def update(self, error: float) -> float:
        u, us = self._law(error)
        if us != u and self.ki != 0.0:
            s = self._s + self._kb * (us - u) / self.ki
            if s > S_MAX:
                s = S_MAX
            elif s < -S_MAX:
                s = -S_MAX
            self._s = s if s == s else 0.0
        return us

    def state(self) -> dict[str, float]:
        st = super().state()
        st["integral_next"] = self._s
        return st
