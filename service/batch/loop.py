"""The control loop over arrays: N cells of ``ControlLoop`` ticks at once, fed by scheduled odometry.

:class:`~snpid.service.loop.ControlLoop` is the readable oracle. Per tick it
accepts the odometry delivered since the last tick (dropping a sample not newer
than the newest: reordered or duplicated), measures each newly acknowledged
command's latency, commands zero without stepping the controllers while the
odometry is missing or stale, otherwise forms the errors, optionally predicts
the pose over the assumed delay, steps the controllers and maps the commands
through J(theta).

In lockstep, which odometry a tick has and what its sequence numbers,
timestamps and acknowledgements say is fixed by the plant's schedule (see
``snpid.plant_sim.batch``), never by the control law. :func:`loop_schedule`
derives from it, per cell, everything the loop decides without looking at a
pose: the sample each tick uses, the stale ticks, the measured latencies and the
predictor's assumed delay (the running median of the last 50). :class:`BatchLoop`
then does the numeric half for N cells per tick, and :meth:`BatchLoop.results`
gives each cell the ``metrics`` and ``timing`` blocks of ``loop_results`` with
the same functions (``snpid.service.metrics``) on the same samples.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from snpid.protocol.arrays import elementary as el
from snpid.protocol.arrays import integrate_twist, take_cells, twist_from_wheels, wheels_from_world, wrap_angle
from snpid.protocol.robot import MecanumKinematics
from snpid.service.batch.controllers import BatchController
from snpid.protocol.robot import AXES as AXIS_NAMES
from snpid.protocol.stats import distribution
from snpid.service.scenarios import Trajectory

HISTORY = 256  # commands the scalar loop keeps for the predictor (its deque's maxlen)
MEDIAN_OF = 50  # measured latencies the predictor's running median uses


@dataclass
class LoopSchedule:
    """What one cell's loop decides from the odometry's metadata alone (per tick k = 0..steps-1).

    ``current``: the sample the tick uses (-1: none yet); ``stale``: commands zero; ``ages``:
    ``now - sampled`` of every tick with odometry; ``latencies``: the command latencies
    measured, in order; ``accepted``: the samples the loop kept, in order (its metrics'
    samples); ``assumed``: the predictor's assumed delay per tick (None without predictor).
    """

    current: np.ndarray
    stale: np.ndarray
    ages: np.ndarray
    latencies: np.ndarray
    accepted: np.ndarray
    received: int
    reordered: int
    assumed: np.ndarray | None


def _running_medians(values: np.ndarray, window: int) -> np.ndarray:
    """``np.median(values[max(0, i + 1 - window): i + 1])`` for every i, as the scalar loop computes it."""
    m = values.size
    out = np.empty(m)
    if m == 0:
        return out
    head = min(m, window - 1)
    if head:  # the growing windows: each row padded with +inf, sorted; the middle, or the mean of the two
        tri = np.where(np.tri(head, head, dtype=bool), values[None, :head], math.inf)
        tri = np.sort(tri, axis=1)
        n = np.arange(1, head + 1)
        lo, hi = tri[n - 1, (n - 1) // 2], tri[n - 1, n // 2]
        out[:head] = np.where(n % 2 == 1, lo, (lo + hi) / 2.0)
    if m >= window:
        full = np.sort(np.lib.stride_tricks.sliding_window_view(values, window), axis=1)
        h = window // 2
        out[window - 1:] = full[:, h] if window % 2 else (full[:, h - 1] + full[:, h]) / 2.0
    return out


def loop_schedule(
    odom_sample: np.ndarray,
    odom_tick: np.ndarray,
    sampled: np.ndarray,
    ack: np.ndarray,
    applied: np.ndarray,
    steps: int,
    period: float,
    stale_after: float,
    predictor: bool = False,
    predict_delay: float | None = None,
) -> LoopSchedule:
    """One cell's :class:`LoopSchedule` from its odometry entries in delivery order.

    ``odom_sample``/``odom_tick``: each delivered entry's sample index and the tick that receives
    it; ``sampled``/``ack``/``applied``: per sample, when it was taken, the seq of the command it
    acknowledges (-1 none) and when that command was applied (its ``cmd_sent`` is ``seq * period``).
    """
    read = odom_tick < steps  # the last step's odometry is never read
    j, tick = odom_sample[read], odom_tick[read]
    prior = np.concatenate(([-1], np.maximum.accumulate(j)[:-1])) if j.size else j
    keep = j > prior
    acc_j, acc_tick = j[keep], tick[keep]
    a = ack[acc_j]
    prior_ack = np.concatenate(([-1], np.maximum.accumulate(a)[:-1])) if a.size else a
    new = a > prior_ack
    latencies = applied[acc_j[new]] - a[new] * period
    lat_tick = acc_tick[new]
    current = np.full(steps, -1, dtype=np.int64)
    if acc_j.size:
        current[acc_tick] = acc_j  # the last accepted entry of a tick wins (samples increase)
        current = np.maximum.accumulate(current)
    has = current >= 0
    now = np.arange(steps) * period
    age = np.where(has, now - sampled[np.maximum(current, 0)], math.nan)
    stale = ~has | (age > stale_after)
    assumed = None
    if predictor:
        if predict_delay is not None:
            assumed = np.full(steps, float(predict_delay))
        else:
            med = _running_medians(latencies, MEDIAN_OF)
            count = np.searchsorted(lat_tick, np.arange(steps), side="right")  # measured by each tick
            assumed = np.where(count > 0, np.maximum(0.0, med[np.maximum(count - 1, 0)] if med.size else 0.0), 0.0)
    return LoopSchedule(current, stale, age[has], latencies, acc_j, int(j.size), int((~keep).sum()), assumed)


class BatchLoop:
    """N control loops (``ControlLoop``) sharing a trajectory, a period and J(theta), one tick at a time.

    Parameters
    ----------
    trajectory, period, kinematics
        As the scalar loop's (the controller's J(theta)).
    controller : BatchController
        The N cells' controllers (``snpid.service.batch.controllers``).
    schedules : sequence of LoopSchedule
        One per cell (:func:`loop_schedule`).
    sampled, acks : (N, steps + 1) arrays
        When each sample was taken and which command it acknowledges (for the predictor).
    record : bool
        Keep the per-tick errors and poses the controllers saw, (steps, 3, N).
    """

    def __init__(self, trajectory: Trajectory, period: float, steps: int, kinematics: MecanumKinematics, controller: BatchController, schedules: Sequence[LoopSchedule], sampled: np.ndarray, acks: np.ndarray, *, predictor: bool = False, record: bool = False) -> None:
        n = len(schedules)
        self.trajectory, self.period, self.steps, self.kinematics = trajectory, period, steps, kinematics
        self.controller = controller
        self.schedules = list(schedules)
        self.n = n
        self.rows = np.arange(n)
        # the reference at every tick (= every regular sampling instant): one Python call each, shared by all cells
        self.refs = np.array([trajectory(k * period - 0.0) for k in range(steps + 1)], dtype=float).reshape(steps + 1, 3)
        self.current = np.stack([s.current for s in schedules], axis=1) if n else np.zeros((steps, 0), dtype=np.int64)
        self.stale = np.stack([s.stale for s in schedules], axis=1) if n else np.zeros((steps, 0), dtype=bool)
        self.any_stale = self.stale.any(axis=1)
        self.sampled = sampled
        self.predictor = predictor
        if predictor:
            self.assumed = np.stack([s.assumed for s in schedules], axis=1)
            cur = np.maximum(self.current, 0)
            self.cur_ack = np.take_along_axis(acks.T, cur, axis=0)
            self.cur_sampled = np.take_along_axis(sampled.T, cur, axis=0)
        self.tick_u = np.zeros((steps, 3, n))
        self.tick_sat = np.zeros((steps, 3, n), dtype=bool)
        self.nonfinite = np.zeros(n, dtype=np.int64)
        self.record = record
        if record:
            self.errors = np.zeros((steps, 3, n))
            self.poses = np.full((steps, 3, n), math.nan)

    def tick(self, k: int, sample_pose: np.ndarray, sample_wheels: np.ndarray | None, wheels_sent: np.ndarray) -> np.ndarray:
        """Tick ``k`` for every cell; return the (4, N) wheel commands sent (``ControlLoop.tick``)."""
        j = self.current[k]
        active = ~self.stale[k]
        pose = take_cells(sample_pose, np.maximum(j, 0))  # (3, N): the sample each cell uses
        if self.predictor:
            pose = self._predict(k, pose, sample_wheels, wheels_sent, active)
        ref = self.refs[k]
        e = np.empty((3, self.n))
        np.subtract(ref[0], pose[0], out=e[0])
        np.subtract(ref[1], pose[1], out=e[1])
        e[2] = wrap_angle(ref[2] - pose[2])
        ctrl = self.controller
        if self.any_stale[k]:
            e = np.where(active, e, 0.0)
            u = ctrl.update_where(e, active)
        else:
            u = ctrl.update(e)
        wheels = wheels_from_world(self.kinematics, pose[2], u[0], u[1], u[2])
        if not np.isfinite(wheels.sum()):  # never sent (ControlLoop): zero, counted
            bad = ~np.isfinite(wheels).all(axis=0)
            self.nonfinite += bad & active
            wheels = np.where(bad, 0.0, wheels)
        if self.any_stale[k]:
            wheels = np.where(active, wheels, 0.0)
        self.tick_u[k] = u
        self.tick_sat[k] = ctrl.saturated
        if self.record:
            self.errors[k] = np.where(active, e, 0.0)
            self.poses[k] = np.where(j >= 0, pose, math.nan)
        return wheels

    def _predict(self, k: int, pose: np.ndarray, sample_wheels: np.ndarray, wheels_sent: np.ndarray, active: np.ndarray) -> np.ndarray:
        """``ControlLoop._predict`` for every cell: integrate the commands in flight up to ``now + d``."""
        kin = self.kinematics
        lim = kin.geometry.wheel_limit
        T = self.period
        d = self.assumed[k]
        horizon = k * T + d
        t0 = self.cur_sampled[k]
        t = t0.copy()
        x, y, th = pose[0], pose[1], pose[2]
        cur = np.maximum(self.current[k], 0)
        act = take_cells(sample_wheels, cur)  # the wheels acting when the sample was taken
        lo = np.maximum(np.maximum(self.cur_ack[k] + 1, k - HISTORY), 0)
        count = np.where(active, k - lo, 0)
        done = ~active
        for r in range(int(count.max(initial=0)) + 1):
            inflight = r < count
            seq = np.where(inflight, lo + r, 0)
            start = np.where(inflight, np.maximum(t0, seq * T + d), horizon)
            end = np.minimum(start, horizon)
            go = (end > t) & ~done
            if go.any():
                w = np.maximum(-lim, np.minimum(lim, act))
                vx, vy, om = twist_from_wheels(kin, w)
                x, y, th, _ = integrate_twist(x, y, th, vx, vy, om, np.where(go, end - t, 0.0))
                t = np.where(go, end, t)
            done = done | (start >= horizon)
            if inflight.any():
                nxt = take_cells(wheels_sent, seq)
                act = np.where(done | ~inflight, act, nxt)
        return np.stack((x, y, th))

    # ------------------------------------------------------------------ results
    def results(self, sample_pose: np.ndarray) -> list[dict[str, Any]]:
        """Every cell's ``metrics``, ``timing`` and controller ``counters``, as ``loop_results`` builds them.

        The same reductions as ``tracking_metrics`` and ``distribution``, over the rows of cells with
        equally many samples (numpy's pairwise sums along a contiguous row are those of the 1-D
        array: the same bits, ``tests/test_batch.py``).
        """
        n = self.n
        out: list[dict[str, Any]] = [{} for _ in range(n)]
        effort = np.sum(np.abs(np.ascontiguousarray(self.tick_u.transpose(2, 1, 0))), axis=2) * self.period  # (N, 3)
        sat_time = np.mean(np.ascontiguousarray(self.tick_sat.transpose(2, 1, 0)), axis=2)
        counts = np.array([s.accepted.size for s in self.schedules])
        for size in np.unique(counts):
            cells = np.flatnonzero(counts == size)
            acc = np.stack([self.schedules[i].accepted for i in cells])  # (G, size)
            t = self.sampled[cells[:, None], acc] - 0.0
            poses = sample_pose[acc, :, cells[:, None]]  # (G, size, 3)
            refs = self.refs[acc]
            for g, q in zip(*np.nonzero(t != acc * self.period)):  # samples the 1 ns snap took early
                refs[g, q] = self.trajectory(t[g, q])
            errors = refs - poses
            if size:
                errors[:, :, 2] = wrap_angle(errors[:, :, 2])
            per = _metrics_rows(errors, refs, poses, int(size))
            for g, i in enumerate(cells):
                m = {name: {axis: float(v[g, a]) for a, axis in enumerate(AXIS_NAMES)} for name, v in per.items()}
                m["effort"] = {axis: float(effort[i, a]) for a, axis in enumerate(AXIS_NAMES)}
                m["saturation_time"] = {axis: float(sat_time[i, a]) for a, axis in enumerate(AXIS_NAMES)}
                m["samples"] = int(size)  # type: ignore[assignment]
                out[i]["metrics"] = m
        ages = _distributions([s.ages for s in self.schedules])
        lats = _distributions([s.latencies for s in self.schedules])
        for i, s in enumerate(self.schedules):
            out[i]["timing"] = {"odom_age": ages[i], "command_latency": lats[i]}
            out[i]["counters"] = {"ticks": self.steps, "stale_ticks": int(s.stale.sum()), "odom_received": s.received, "odom_reordered": s.reordered, "nonfinite_commands": int(self.nonfinite[i])}
        return out


def _metrics_rows(errors: np.ndarray, refs: np.ndarray, poses: np.ndarray, size: int) -> dict[str, np.ndarray]:
    """``tracking_metrics`` (without effort and saturation) for G cells of ``size`` samples: (G, 3) each."""
    g = errors.shape[0]
    names = ("rms", "mad", "mad_about_mean", "max_abs", "final_abs", "overshoot")
    if size == 0:
        return {name: np.full((g, 3), math.nan) for name in names}
    out = {name: np.empty((g, 3)) for name in names}
    tail = max(1, size // 4)
    for a in range(3):
        e = np.ascontiguousarray(errors[:, :, a])
        ae = np.abs(e)
        out["rms"][:, a] = np.sqrt(np.mean(e * e, axis=1))
        out["mad"][:, a] = np.mean(ae, axis=1)
        out["mad_about_mean"][:, a] = np.mean(np.abs(e - e.mean(axis=1, keepdims=True)), axis=1)
        out["max_abs"][:, a] = np.max(ae, axis=1)
        out["final_abs"][:, a] = np.mean(np.ascontiguousarray(ae[:, -tail:]), axis=1)
        r = np.ascontiguousarray(refs[:, :, a])
        y = np.ascontiguousarray(poses[:, :, a])
        sgn = np.sign(r[:, 0] - y[:, 0])
        top = np.max(sgn[:, None] * (y - r), axis=1)
        out["overshoot"][:, a] = np.where(sgn == 0, 0.0, np.where(top > 0.0, top, 0.0))
    return out


def _distributions(samples: Sequence[np.ndarray]) -> list[dict[str, float]]:
    """``snpid.protocol.stats.distribution`` of each array, rows of equal length at once."""
    out: list[dict[str, float]] = [{} for _ in samples]
    sizes = np.array([a.size for a in samples])
    for size in np.unique(sizes):
        idx = np.flatnonzero(sizes == size)
        if size == 0:
            for i in idx:
                out[i] = distribution([])
            continue
        a = np.stack([samples[i] for i in idx])
        mean = a.mean(axis=1)
        std = a.std(axis=1)
        mn = a.min(axis=1)
        p = np.percentile(a, [50, 90, 99], axis=1)
        mx = a.max(axis=1)
        for g, i in enumerate(idx):
            out[i] = {"n": int(size), "mean": float(mean[g]), "std": float(std[g]), "min": float(mn[g]), "p50": float(p[0, g]), "p90": float(p[1, g]), "p99": float(p[2, g]), "max": float(mx[g])}
    return out


__all__ = ["BatchLoop", "LoopSchedule", "loop_schedule"]
