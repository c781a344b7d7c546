"""Controller step cost per axis and per 3-axis tick, against peers, measured side by side.

Candidates per axis: the five registry controllers, ``simple_pid.PID`` set up
for the same discrete PID law as ``pid``, and a straightforward numpy EKF-SNPID
(3x3 arrays, written below). Per 3-axis tick: the same, three axes in a row;
then the full control tick ``ControlLoop.tick`` (errors, three controllers,
J(theta), the tick record) plus ``snpid.protocol.messages.encode`` of the command, and
that plus decoding the odometry (what the controller node does per tick).

Inputs are the errors and odometry of a real closed-loop run (EKF-SNPID on the
``sinusoid`` scenario, in process), so branches are taken as in operation.
Each timed pass feeds the whole sequence once after a ``reset()`` (outside the
timed region) and returns ns per call; passes of every candidate are
interleaved in shuffled order, ``rounds`` times (``common.side_by_side``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks.common import side_by_side
from snpid.cli.harness import plant_options_for
from snpid.plant_sim.options import build_plant
from snpid.protocol.messages import StepRequest, WheelCommand, decode_odometry, encode
from snpid.protocol.robot import AXES
from snpid.service.controllers import CONTROLLERS, make_axis_controller, make_controllers
from snpid.service.options import ControllerOptions, build_loop

perf_ns = time.perf_counter_ns


# ----------------------------------------------------------------------------- the numpy peer
class NumpyEkfSnpid:
    """EKF-SNPID as one would first write it with numpy: 3-vectors and 3x3 matrices (paper eq. 2-13).

    The paper variant without a limit and without numerical guards: x = [e, I, de],
    I(k) = S(k-1) + e(k), u = alpha tanh(w.x), e' = e + (u - v) if |v| > alpha,
    H = alpha sech^2(v) x, K = P H / (R + H^T P H), w += eta K e, P = P - K H^T P + Q.
    """

    def __init__(self, w0: tuple[float, float, float], alpha: float = 0.3, p0: float = 1.0, q: float = 0.1, r: float = 1e-4, eta: tuple[float, float, float] = (0.1, 0.01, 0.1)) -> None:
        self.w0 = np.array(w0, dtype=float)
        self.alpha = alpha
        self.p0 = p0
        self.Q = np.eye(3) * q
        self.r = r
        self.eta = np.array(eta, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.w = self.w0.copy()
        self.P = np.eye(3) * self.p0
        self.S = 0.0
        self.e_prev = 0.0

    def update(self, e: float) -> float:
        x = np.array([e, self.S + e, e - self.e_prev])
        v = float(self.w @ x)
        t = np.tanh(v)
        u = self.alpha * t
        ep = e + (u - v) if abs(v) > self.alpha else e
        H = self.alpha * (1.0 - t * t) * x
        PH = self.P @ H
        K = PH / (self.r + H @ PH)
        self.w = self.w + self.eta * K * e
        self.P = self.P - np.outer(K, H) @ self.P + self.Q
        self.S += ep
        self.e_prev = e
        return float(u)


def simple_pid_for(kp: float, ki: float, kd: float):
    """``simple_pid.PID`` computing our per-step law: setpoint 0, input -e, dt = 1 step, no sample time, no limits.

    Differences that remain: simple-pid differentiates the measurement (here
    -(-e) = e, the same as our e(k) - e(k-1) for a constant setpoint) but starts
    with a zero difference, where ours takes e(0) = 0 (first step differs by
    KD e(1)); it accumulates ``KI e dt`` where ours multiplies KI by the sum
    (rounding); and it calls its ``time_fn`` (``time.monotonic``) every update.
    """
    from simple_pid import PID

    return PID(Kp=kp, Ki=ki, Kd=kd, setpoint=0.0, sample_time=None, output_limits=(None, None))


# ----------------------------------------------------------------------------- inputs
def recorded_run(duration: float | None = None) -> dict[str, Any]:
    """Errors, odometry, times and commands of a closed-loop EKF-SNPID run on ``sinusoid`` (in process)."""
    copts = ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="inprocess", duration=duration)
    loop, scenario = build_loop(copts, t_start=0.0)
    model = build_plant(plant_options_for(copts), t0=0.0)
    odoms, errors, times, cmds, thetas, us = [], [], [], [], [], []
    reply = model.lockstep_step(StepRequest(seq=0, t=0.0, until=0.0, command=None))
    for k in range(scenario.steps):
        t = k * scenario.period
        odoms.append(tuple(reply.odometry))
        cmd, rec = loop.tick(t, reply.odometry)
        times.append(t)
        errors.append(rec.error)
        cmds.append(cmd)
        thetas.append(rec.pose[2])
        us.append(rec.u)
        reply = model.lockstep_step(StepRequest(seq=k + 1, t=t, until=(k + 1) * scenario.period, command=cmd))
    return {"odometry": odoms, "errors": errors, "times": times, "commands": cmds, "thetas": thetas, "u": us, "scenario": scenario}


# ----------------------------------------------------------------------------- timers
def _axis_timer(ctrl: Any, errs: list[float], call: str = "update"):
    def run() -> float:
        ctrl.reset()
        upd = getattr(ctrl, call)
        t0 = perf_ns()
        for e in errs:
            upd(e)
        return (perf_ns() - t0) / len(errs)

    return run


def _simple_pid_timer(pid: Any, errs: list[float]):
    neg = [-e for e in errs]

    def run() -> float:
        pid.reset()
        t0 = perf_ns()
        for y in neg:
            pid(y, 1.0)
        return (perf_ns() - t0) / len(neg)

    return run


def _tick3_timer(ctrls: tuple[Any, Any, Any], errs3: list[tuple[float, float, float]], simple: bool = False):
    cx, cy, cth = ctrls
    if simple:
        seq = [(-a, -b, -c) for a, b, c in errs3]

        def run() -> float:
            for c in ctrls:
                c.reset()
            t0 = perf_ns()
            for ex, ey, eth in seq:
                cx(ex, 1.0)
                cy(ey, 1.0)
                cth(eth, 1.0)
            return (perf_ns() - t0) / len(seq)

        return run
    ux, uy, uth = cx.update, cy.update, cth.update

    def run() -> float:
        for c in ctrls:
            c.reset()
        t0 = perf_ns()
        for ex, ey, eth in errs3:
            ux(ex)
            uy(ey)
            uth(eth)
        return (perf_ns() - t0) / len(errs3)

    return run


def _loop_timer(controller: str, rec: dict[str, Any], n: int, with_encode: bool = True, with_decode: bool = False, record_states: bool = True):
    copts = ControllerOptions(scenario="sinusoid", controller=controller, mode="inprocess")
    loop, _ = build_loop(copts, t_start=0.0, record_states=record_states)
    times = rec["times"][:n]
    odoms = rec["odometry"][:n]
    payloads = [[encode(o) for o in batch] for batch in odoms]
    enc = encode
    dec = decode_odometry

    if with_decode:

        def run() -> float:
            loop.reset(0.0)
            tick = loop.tick
            t0 = perf_ns()
            for t, raw in zip(times, payloads):
                cmd, _r = tick(t, [dec(p) for p in raw])
                enc(cmd)
            return (perf_ns() - t0) / len(times)

    elif with_encode:

        def run() -> float:
            loop.reset(0.0)
            tick = loop.tick
            t0 = perf_ns()
            for t, od in zip(times, odoms):
                cmd, _r = tick(t, od)
                enc(cmd)
            return (perf_ns() - t0) / len(times)

    else:

        def run() -> float:
            loop.reset(0.0)
            tick = loop.tick
            t0 = perf_ns()
            for t, od in zip(times, odoms):
                tick(t, od)
            return (perf_ns() - t0) / len(times)

    return run


def _jacobian_timer(rec: dict[str, Any], n: int):
    copts = ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="inprocess")
    loop, _ = build_loop(copts)
    w = loop.kinematics.wheels_from_world
    args = [(th, *u) for th, u in zip(rec["thetas"][:n], rec["u"][:n])]

    def run() -> float:
        t0 = perf_ns()
        for th, a, b, c in args:
            w(th, a, b, c)
        return (perf_ns() - t0) / len(args)

    return run


def _encode_timer(rec: dict[str, Any], n: int):
    cmds: list[WheelCommand] = rec["commands"][:n]

    def run() -> float:
        t0 = perf_ns()
        for c in cmds:
            encode(c)
        return (perf_ns() - t0) / len(cmds)

    return run


def _noop_timer(errs: list[float]):
    def f(e: float) -> float:
        return e

    def run() -> float:
        t0 = perf_ns()
        for e in errs:
            f(e)
        return (perf_ns() - t0) / len(errs)

    return run


# ----------------------------------------------------------------------------- peer checks
def check_peers(rec: dict[str, Any]) -> dict[str, Any]:
    """The peers compute what they stand in for: numpy EKF-SNPID to 1e-12, simple-pid after its first step."""
    out: dict[str, Any] = {}
    # numpy EKF-SNPID against ours, on the recorded closed-loop errors and on random errors
    # that take both branches of eq. (8)
    rng = np.random.default_rng(1)
    runs = {
        "closed_loop_x_200": [e[0] for e in rec["errors"][:200]],
        "random_120": list(rng.normal(0.0, 0.4, size=120)),
    }
    for label, errs in runs.items():
        ours = make_axis_controller("ekf-snpid", "x", seed=0)
        peer = NumpyEkfSnpid(ours.w_init)
        du = dw = 0.0
        n_aw = 0
        for e in errs:
            a = ours.update(e)
            b = peer.update(e)
            du = max(du, abs(a - b))
            dw = max(dw, float(np.max(np.abs(np.array(ours.weights) - peer.w))))
            n_aw += ours.state()["aw_active"] > 0
        out[f"numpy_ekf_{label}"] = {"steps": len(errs), "max_abs_du": du, "max_abs_dweights": dw, "anti_windup_steps": int(n_aw), "ok_1e-12": du <= 1e-12 and dw <= 1e-12}
    # simple-pid against our pid, x-axis gains
    g = CONTROLLERS["pid"].defaults
    kp, ki, kd = g["kp"]["x"], g["ki"]["x"], g["kd"]["x"]
    ours = make_axis_controller("pid", "x")
    peer = simple_pid_for(kp, ki, kd)
    errs = [e[0] for e in rec["errors"]]
    diffs = [abs(ours.update(e) - peer(-e, 1.0)) for e in errs]
    out["simple_pid"] = {
        "steps": len(errs),
        "first_step_abs_diff": diffs[0],
        "first_step_expected": abs(kd * errs[0]),
        "max_abs_diff_after_first": max(diffs[1:]),
        "note": "simple-pid starts with a zero difference term (ours: e(0) = 0, so KD e(1)); after that the same law up to rounding of KI*sum(e) vs sum(KI*e)",
    }
    return out


# ----------------------------------------------------------------------------- the benchmark
def run(quick: bool = False, log=print) -> dict[str, Any]:
    rounds = 6 if quick else 30
    n = 600 if quick else 1640
    rec = recorded_run()
    n = min(n, len(rec["errors"]))
    errs = [e[0] for e in rec["errors"][:n]]
    errs3 = [tuple(e) for e in rec["errors"][:n]]
    log(f"  step cost: {rounds} rounds x {n} calls per candidate")
    g = CONTROLLERS["pid"].defaults

    # --- per axis
    axis: dict[str, Any] = {}
    for name in CONTROLLERS:
        axis[name] = _axis_timer(make_axis_controller(name, "x", seed=0), errs)
    axis["simple_pid.PID"] = _simple_pid_timer(simple_pid_for(g["kp"]["x"], g["ki"]["x"], g["kd"]["x"]), errs)
    axis["numpy EKF-SNPID (3x3)"] = _axis_timer(NumpyEkfSnpid(make_axis_controller("ekf-snpid", "x", seed=0).w_init), errs)
    axis["call overhead (f(e) = e)"] = _noop_timer(errs)
    per_axis = side_by_side(axis, rounds, seed=1, reference="ekf-snpid")
    log("  per axis done")

    # --- three axes
    tick3: dict[str, Any] = {}
    for name in CONTROLLERS:
        tick3[name] = _tick3_timer(make_controllers(name, seed=0), errs3)
    tick3["simple_pid.PID"] = _tick3_timer(tuple(simple_pid_for(g["kp"][a], g["ki"][a], g["kd"][a]) for a in AXES), errs3, simple=True)  # type: ignore[arg-type]
    tick3["numpy EKF-SNPID (3x3)"] = _tick3_timer(tuple(NumpyEkfSnpid(c.w_init) for c in make_controllers("ekf-snpid", seed=0)), errs3)  # type: ignore[arg-type]
    per_tick3 = side_by_side(tick3, rounds, seed=2, reference="ekf-snpid")
    log("  three axes done")

    # --- the full control tick
    full: dict[str, Any] = {}
    for name in CONTROLLERS:
        full[f"{name}: tick + encode"] = _loop_timer(name, rec, n)
    full["ekf-snpid: tick + encode, no telemetry (the node's tick without a consumer: no state dicts)"] = _loop_timer("ekf-snpid", rec, n, record_states=False)
    full["ekf-snpid: tick only"] = _loop_timer("ekf-snpid", rec, n, with_encode=False)
    full["ekf-snpid: decode odometry + tick + encode"] = _loop_timer("ekf-snpid", rec, n, with_decode=True)
    full["J(theta): wheels_from_world"] = _jacobian_timer(rec, n)
    full["encode(WheelCommand)"] = _encode_timer(rec, n)
    per_full = side_by_side(full, rounds, seed=3, reference="ekf-snpid: tick + encode")
    log("  full tick done")

    target = per_full["ekf-snpid: tick + encode"]["ns"]["median"]
    return {
        "method": {
            "rounds": rounds,
            "calls_per_pass": n,
            "inputs": "errors and odometry of a closed-loop EKF-SNPID run on 'sinusoid' (in process)",
            "timer": "time.perf_counter_ns around the whole pass; ns per call = pass time / calls; the for-loop overhead is included (see the f(e) = e row)",
            "interleaving": "each round runs every candidate once in shuffled order; ratios are per round, then the median",
            "gc": "disabled during each pass",
        },
        "peer_checks": check_peers(rec),
        "per_axis": per_axis,
        "per_3axis": per_tick3,
        "full_tick": per_full,
        "target": {"what": "EKF-SNPID ControlLoop.tick + encode, median", "target_us": 20.0, "measured_us": target / 1000.0, "met": bool(target / 1000.0 < 20.0)},
    }


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps({k: v for k, v in run(quick=True).items()}, indent=1, default=lambda o: None)[:4000])
