"""A gain-scheduled PID for snpid: an axis controller from outside the package, as a plug-in.

The gains move between a *near* set (small errors: gentle, so a delayed measurement does not
make it ring) and a *far* set (large errors: firm, to catch up), on the error's magnitude::

    s(k)  = min(1, |e(k)| / e_far)                 the schedule, 0 at the reference, 1 from e_far
    K(k)  = K_near + s(k) (K_far - K_near)         for K in (KP, KD); KI is not scheduled
    S(k)  = S(k-1) + e(k)                          unless the last command was clipped and e(k)
                                                   would push it further (conditional integration)
    u(k)  = clip(KP(k) e(k) + KI S(k) + KD(k) (e(k) - e(k-1)), -limit, limit)

Per step, like snpid's built-in laws (no sampling time). It is plain Python with no snpid
import: the contract is duck-typed (docs/plugins.md). snpid finds it by the entry point in this
folder's pyproject.toml (``gs-pid``), or as ``snpid_gs_pid:GainScheduledPid`` when the folder is
on the path.
"""

from __future__ import annotations

import math

__all__ = ["GainScheduledPid"]


class GainScheduledPid:
    """PID whose KP and KD are scheduled on |error| between a near and a far set (conditional-integration anti-windup)."""

    #: the parameters snpid accepts (-p KEY=VALUE) and their defaults; a mapping is per axis
    defaults = {
        "kp_near": {"x": 0.2, "y": 0.2, "theta": 0.15},
        "kp_far": {"x": 0.45, "y": 0.45, "theta": 0.3},
        "ki": {"x": 0.12, "y": 0.12, "theta": 0.06},
        "kd_near": {"x": 0.02, "y": 0.02, "theta": 0.01},
        "kd_far": {"x": 0.1, "y": 0.1, "theta": 0.05},
        "e_far": {"x": 0.1, "y": 0.1, "theta": 0.3},
        "limit": None,
    }
    #: one line per parameter, shown by `snpid controllers gs-pid`
    docs = {
        "kp_near": "proportional gain at zero error (per step)",
        "kp_far": "proportional gain from |e| >= e_far",
        "ki": "integral gain on the per-step error sum (not scheduled)",
        "kd_near": "derivative gain on e(k)-e(k-1) at zero error",
        "kd_far": "derivative gain from |e| >= e_far",
        "e_far": "error magnitude (m or rad) at which the far gains are reached",
        "limit": "output clip |u| <= limit; None = none (a scenario's axis limit is passed here)",
    }

    def __init__(self, *, kp_near: float, kp_far: float, ki: float, kd_near: float, kd_far: float, e_far: float, limit: float | None) -> None:
        for name, value in (("kp_near", kp_near), ("kp_far", kp_far), ("ki", ki), ("kd_near", kd_near), ("kd_far", kd_far)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(e_far, (int, float)) and math.isfinite(e_far) and e_far > 0):
            raise ValueError(f"e_far must be > 0, got {e_far!r}")
        if limit is not None and not (isinstance(limit, (int, float)) and limit > 0):
            raise ValueError(f"limit must be > 0 or None, got {limit!r}")
        self.kp_near, self.kp_far, self.ki = float(kp_near), float(kp_far), float(ki)
        self.kd_near, self.kd_far, self.e_far = float(kd_near), float(kd_far), float(e_far)
        self.limit = None if limit is None else float(limit)
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.e_prev = 0.0
        self.u = 0.0
        self.saturated = False
        self.kp = self.kp_near
        self.kd = self.kd_near

    def update(self, error: float) -> float:
        e = float(error)
        s = min(1.0, abs(e) / self.e_far)
        self.kp = self.kp_near + s * (self.kp_far - self.kp_near)
        self.kd = self.kd_near + s * (self.kd_far - self.kd_near)
        if not (self.saturated and e * self.u > 0):  # do not wind further into a clipped command
            self.integral += e
        u = self.kp * e + self.ki * self.integral + self.kd * (e - self.e_prev)
        self.saturated = self.limit is not None and abs(u) > self.limit
        if self.saturated:
            u = math.copysign(self.limit, u)
        self.e_prev, self.u = e, u
        return u

    def state(self) -> dict[str, float]:
        """The scheduled gains and the integral, for telemetry (snpid adds u, e, saturated)."""
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "integral": self.integral}
