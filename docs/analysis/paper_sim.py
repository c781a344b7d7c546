"""A small, self-contained re-implementation of the paper's simulation loop with every convention a knob.

Used by ``docs/analysis/paper_fit.py`` (and the other scripts here) to test
readings of Sec. 4 of Hernandez-Barragan et al. (2020) against Tables 1-4. The
package (``service``/``plant_sim``) is *not* modified; with the default knobs this
loop reproduces ``run_lockstep`` of the package to rounding (checked by
``paper_fit.py check``).

Loop (defaults = the package's reading)::

    pose_0 = start pose
    for k = 0 .. N-1:
        e(k)   = r(k) - pose_k                     (the controller's error)
        u(k)   = controller(e(k))                   (world-frame x, y, theta commands)
        wheels = J(theta_used) u(k)                 (eq. 23)
        pose_{k+1} = plant(pose_k, wheels, T)       (exact constant body twist)

Tracking samples are ``(r(j), pose_j)`` for j = 0 .. N; which of them enter the
metrics is the ``samples`` convention of :func:`errors`.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from snpid.protocol.robot import integrate_twist, wrap_angle  # noqa: E402
from snpid.service import scenarios as S  # noqa: E402

T = 0.05

# Published values, exactly as printed: one home, cli/paper.py
from snpid.cli.paper import PUBLISHED  # noqa: E402,F401

TRAJ: dict[str, Callable[[float], tuple[float, float, float]]] = {
    "sinusoid": S.sinusoid,
    "rose": S.rose,
    "trapezoid": S.trapezoid,
    "exp-sinusoid": S.exp_sinusoid,
    "exp-rose": S.exp_rose,
}

# (L, l, r)
GEOM = {"paper-sim": (0.2355, 0.15, 0.0475), "paper-exp": (0.2355, 0.10, 0.0475)}

PID_SIM = {"kp": (0.3, 0.3, 0.2), "ki": (0.2, 0.2, 0.1), "kd": (0.1, 0.1, 0.05)}
PID_EXP = {"kp": (1.5, 1.5, 0.5), "ki": (0.5, 0.5, 0.3), "kd": (0.01, 0.01, 0.01)}


# ---------------------------------------------------------------------------- PID
class Pid:
    """Discrete PID of eq. (20)-(22) with the convention knobs.

    gains : 'perstep' (as printed, per-step sum and difference), 'ct' (continuous
        gains in a discrete law: KI*T on the sum, KD/T on the difference),
        'ki_T' (only KI*T), 'kd_T' (only KD/T)
    deriv : 'error' (e(k) - e(k-1)) or 'meas' (-(y(k) - y(k-1)), derivative on measurement)
    integ : 'rect' (S(k) = sum_{j<=k} e(j)), 'prev' (sum_{j<k}: the current error enters next step),
        'trap' (trapezoid: S(k) = S(k-1) + (e(k) + e(k-1))/2)
    kick : True: e(-1) = 0 (derivative kick at k=0, the package), False: e(-1) = e(0)
    limit : clip |u| <= limit; aw_tt : back-calculation (pid-aw) with per-step gain T/tt
    """

    def __init__(self, kp, ki, kd, gains="perstep", deriv="error", integ="rect", kick=True, limit=None, aw_tt=None):
        if gains in ("ct", "ki_T"):
            ki = ki * T
        if gains in ("ct", "kd_T"):
            kd = kd / T
        self.kp, self.ki, self.kd = kp, ki, kd
        self.deriv, self.integ, self.kick, self.limit, self.aw_tt = deriv, integ, kick, limit, aw_tt
        self.s = 0.0
        self.e_prev = None
        self.y_prev = None

    def step(self, r: float, y: float) -> float:
        e = r - y
        if self.e_prev is None:
            self.e_prev = 0.0 if self.kick else e
            self.y_prev = y if not self.kick else (r if self.deriv == "meas" else y)
        if self.integ == "rect":
            s_use = self.s + e
            self.s = s_use
        elif self.integ == "prev":
            s_use = self.s
            self.s = self.s + e
        else:  # trap
            s_use = self.s + 0.5 * (e + self.e_prev)
            self.s = s_use
        d = (e - self.e_prev) if self.deriv == "error" else -(y - self.y_prev)
        u = self.kp * e + self.ki * s_use + self.kd * d
        us = u
        if self.limit is not None:
            us = max(-self.limit, min(self.limit, u))
            if self.aw_tt is not None and us != u and self.ki != 0.0:
                self.s += (T / self.aw_tt) * (us - u) / self.ki
        self.e_prev = e
        self.y_prev = y
        return us


class Wrapped:
    """A package AxisController as ``step(r, y)``."""

    def __init__(self, c):
        self.c = c

    def step(self, r: float, y: float) -> float:
        return self.c.update(r - y)


def pid_triple(gainset=PID_SIM, **kw):
    return [Pid(gainset["kp"][i], gainset["ki"][i], gainset["kd"][i], **kw) for i in range(3)]


def package_triple(name: str, params: dict | None = None, seed: int = 0):
    from snpid.service.controllers import make_controllers

    return [Wrapped(c) for c in make_controllers(name, params or {}, seed=seed)]


# ---------------------------------------------------------------------------- config
@dataclass
class Cfg:
    """One reading of the paper's simulation. Defaults: the package's reading."""

    scenario: str = "sinusoid"
    duration: float = 80.0  # s; the run length (metrics may use prefixes)
    kmode: str = "time"  # 'time': r(t), t = kT; 'step': the formulas evaluated at the step index k
    start: Any = "origin"  # 'origin', 'on-traj' (x_r(0), y_r(0), theta_r(0)), 'on-traj-xy' (theta = 0), or (x, y, theta)
    plant: str = "exact"  # 'exact' (constant body twist), 'zoh-world' (x += T * world velocity at theta_k),
    #                       'lin0' (body twist taken as world velocity: model linearised at theta = 0)
    jmode: str = "theta"  # J evaluated at: 'theta' (measured), 'theta_r', 'zero', 'printed' (eq. 16 row 3 as printed)
    delay: int = 0  # extra whole steps of command delay (0: u(k) acts on [kT, (k+1)T))
    geometry: str = "paper-sim"
    wheel_limit: float = math.inf  # rad/s, per wheel
    tshift: float = 0.0  # reference evaluated at t + tshift (s)
    wrap: bool = True  # wrap the heading error fed to the controller and in the metrics to [-pi, pi) (the package)


def _traj(cfg: Cfg):
    f = TRAJ[cfg.scenario]
    if cfg.kmode == "time":
        return lambda t: f(t + cfg.tshift)
    if cfg.kmode == "step":
        return lambda t: f((t + cfg.tshift) / T)
    raise ValueError(cfg.kmode)


def _j_rows(theta: float, k: float, printed: bool):
    """Rows of J(theta) (rim speeds per world velocity), eq. (16); ``printed``: row 3 as printed."""
    a = math.sqrt(2.0) * math.sin(theta + math.pi / 4)
    b = math.sqrt(2.0) * math.cos(theta + math.pi / 4)
    return ((a, -b, -k), (b, a, k), ((a if printed else b), a, -k), (a, -b, k))


def simulate(cfg: Cfg, ctrls) -> dict[str, np.ndarray]:
    """Run the loop; return t (N+1), ref (N+1, 3), pose (N+1, 3), u (N, 3)."""
    L, l, r = GEOM[cfg.geometry]
    k = L + l
    traj = _traj(cfg)
    n = int(round(cfg.duration / T))
    ref = np.array([traj(j * T) for j in range(n + 1)], dtype=float)
    if isinstance(cfg.start, (tuple, list)):
        pose = tuple(float(v) for v in cfg.start)
    elif cfg.start == "origin":
        pose = (0.0, 0.0, 0.0)
    elif cfg.start == "on-traj":
        pose = tuple(ref[0])
    elif cfg.start == "on-traj-xy":
        pose = (ref[0, 0], ref[0, 1], 0.0)
    else:
        raise ValueError(cfg.start)
    poses = [pose]
    us = []
    pending = [(0.0, 0.0, 0.0, 0.0)] * cfg.delay
    lim = cfg.wheel_limit
    for j in range(n):
        x, y, th = pose
        rx, ry, rth = ref[j]
        ux = ctrls[0].step(rx, x)
        uy = ctrls[1].step(ry, y)
        uth = ctrls[2].step(th + wrap_angle(rth - th), th) if cfg.wrap else ctrls[2].step(rth, th)
        us.append((ux, uy, uth))
        tj = {"theta": th, "theta_r": rth, "zero": 0.0, "printed": th}[cfg.jmode]
        rows = _j_rows(tj, k, cfg.jmode == "printed")
        rim = tuple(rw[0] * ux + rw[1] * uy + rw[2] * uth for rw in rows)
        wheels = tuple(max(-lim, min(lim, v / r)) for v in rim)
        pending.append(wheels)
        w1, w2, w3, w4 = pending.pop(0)
        vx = 0.25 * r * (w1 + w2 + w3 + w4)
        vy = 0.25 * r * (-w1 + w2 + w3 - w4)
        om = 0.25 * r * (-w1 + w2 - w3 + w4) / k
        if cfg.plant == "exact":
            pose = integrate_twist(x, y, th, vx, vy, om, T)
        elif cfg.plant == "zoh-world":
            c, s = math.cos(th), math.sin(th)
            pose = (x + T * (c * vx - s * vy), y + T * (s * vx + c * vy), th + T * om)
        elif cfg.plant == "lin0":
            pose = (x + T * vx, y + T * vy, th + T * om)
        else:
            raise ValueError(cfg.plant)
        poses.append(pose)
    return {"t": np.arange(n + 1) * T, "ref": ref, "pose": np.array(poses), "u": np.array(us).reshape(-1, 3), "wrap": cfg.wrap}


# ---------------------------------------------------------------------------- metrics
SAMPLES = ("pre", "pre-no0", "post", "all", "post-rk")


def errors(run: dict[str, np.ndarray], samples: str = "pre", steps: int | None = None) -> np.ndarray:
    """Tracking errors (n, 3) under a sampling convention, over the first ``steps`` ticks.

    'pre'     e(k) = r(k) - pose_k, k = 0 .. N-1 (what the controller saw; includes k = 0; the package)
    'pre-no0' the same without k = 0
    'post'    r(k) - pose_k for k = 1 .. N (error after each plant step)
    'all'     k = 0 .. N
    'post-rk' r(k) - pose_{k+1}, k = 0 .. N-1 (y(k+1) against r(k): a one-step offset)
    """
    ref, pose = run["ref"], run["pose"]
    n = len(ref) - 1 if steps is None else steps
    if samples == "pre":
        e = ref[:n] - pose[:n]
    elif samples == "pre-no0":
        e = ref[1:n] - pose[1:n]
    elif samples == "post":
        e = ref[1 : n + 1] - pose[1 : n + 1]
    elif samples == "all":
        e = ref[: n + 1] - pose[: n + 1]
    elif samples == "post-rk":
        e = ref[:n] - pose[1 : n + 1]
    else:
        raise ValueError(samples)
    if run.get("wrap", True):
        e = e.copy()
        e[:, 2] = wrap_angle(e[:, 2])
    return e


MADS = ("mean_abs", "about_mean", "median_abs_dev", "about_median")


def mad(e: np.ndarray, kind: str = "mean_abs") -> np.ndarray:
    """Per-column MAD: 'mean_abs' mean|e|, 'about_mean' mean|e - mean e|,
    'median_abs_dev' median|e - median e|, 'about_median' mean|e - median e|."""
    if kind == "mean_abs":
        return np.mean(np.abs(e), axis=0)
    if kind == "about_mean":
        return np.mean(np.abs(e - e.mean(axis=0)), axis=0)
    if kind == "median_abs_dev":
        return np.median(np.abs(e - np.median(e, axis=0)), axis=0)
    if kind == "about_median":
        return np.mean(np.abs(e - np.median(e, axis=0)), axis=0)
    raise ValueError(kind)


def rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e * e, axis=0))


def prefix_metrics(run, samples="pre", durations=None, mad_kind="mean_abs"):
    """{duration: (rms(3), mad(3))} for each prefix duration (s) of one run."""
    out = {}
    for d in durations:
        e = errors(run, samples, int(round(d / T)))
        out[d] = (rms(e), mad(e, mad_kind))
    return out


def score(ours: dict[str, tuple[np.ndarray, np.ndarray]], controller="pid", which=("rms", "mad"), axes=(0, 1, 2)) -> float:
    """Mean |log(ours / published)| over the given scenarios x measures x axes."""
    terms = []
    for scn, (r, m) in ours.items():
        pub = PUBLISHED[scn][controller]
        for meas, vals in (("rms", r), ("mad", m)):
            if meas not in which:
                continue
            for a in axes:
                v = vals[a]
                terms.append(abs(math.log(v / pub[meas][a])) if (np.isfinite(v) and v > 0) else math.inf)
    return float(np.mean(terms))


def fmt(v: float) -> str:
    return f"{v:.3e}" if np.isfinite(v) else "  nan    "


def table_row(label: str, scn: str, r, m, controller="pid") -> str:
    pub = PUBLISHED[scn][controller]
    cells = []
    for meas, vals in (("rms", r), ("mad", m)):
        for a in range(3):
            cells.append(f"{fmt(vals[a])} ({vals[a] / pub[meas][a]:.2f})")
    return f"| {label} | {scn} | " + " | ".join(cells) + " |"


TABLE_HEAD = (
    "| reading | scenario | RMS x | RMS y | RMS θ | MAD x | MAD y | MAD θ |\n"
    "|---|---|---|---|---|---|---|---|"
)


def published_row(scn: str, controller="pid") -> str:
    pub = PUBLISHED[scn][controller]
    return f"| published | {scn} | " + " | ".join(fmt(v) for v in pub["rms"] + pub["mad"]) + " |"
