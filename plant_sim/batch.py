"""The plant over arrays of cells: N emulated youBots with their impairment, stepped in lockstep at once.

The scalar :class:`~snpid.plant_sim.youbot.YoubotPlant` (with its two
:class:`~snpid.plant_sim.latency.DeliveryQueue` and its
:class:`~snpid.plant_sim.base.KinematicBase`) is the readable oracle; this
module reproduces its lockstep run for N cells, each with its own latency models
and seed, and is equal to it bit for bit with the same elementary functions
(``snpid.protocol.arrays``; ``tests/test_batch_latency.py``).

Why it can be vectorised: in lockstep every random draw of the plant is
independent of the control loop. One command is pushed per tick and one
odometry sample per period, whatever the controller does, so the loss, delay
and duplication of every message, when each command is applied, when the
watchdog fires and when each sample is taken and delivered are fixed by the
seed and the models alone. :func:`plant_schedule` computes that *schedule* up
front; :class:`BatchPlant` then only integrates the N bases between the
scheduled instants, with the wheel speeds of whichever command the schedule
says is applied, and records the odometry samples.

Randomness: each queue's ``random.Random(seed)`` is a Mersenne Twister; its state
is handed to numpy's ``RandomState`` (the same generator, whose ``random_sample``
equals ``random()``), so a cell's draws come in bulk, then are consumed in the
exact order the scalar queue consumes them (loss chain, loss, burst loss, delay
-- Python's ``uniform``, ``gauss`` with its cached second value, ``paretovariate``
-- duplication, the duplicate's delay), vectorised across cells. The base's
odometry noise stream is drawn the same way.

Covered: per-direction constant delay, jitter (uniform, normal, pareto),
Bernoulli and Gilbert-Elliott loss, FIFO or reordering delivery, duplicates, the
command watchdog, wheel limits, odometry noise and the 1 ns sampling snap. Not
covered (:func:`unsupported` says so, the sweep runs such cells on the scalar
engine): motor lag, rpm and encoder quantisation, an odometry period other than
the control period.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from snpid.protocol.arrays import elementary as el
from snpid.protocol.arrays import integrate_twist, take_cells, twist_from_wheels
from snpid.protocol.robot import Geometry, MecanumKinematics

from .latency import JITTER_DISTS, LatencyModel
from .youbot import SAMPLE_SNAP, derive_seeds

TWOPI = 2.0 * math.pi  # random.TWOPI
NO_ACTION, STOP = -1, -2  # instant actions besides "apply command seq >= 0"


# ----------------------------------------------------------------------------- random streams
_MT = np.random.RandomState(0)  # a numpy Mersenne Twister, its state set per stream


def python_random_stream(seed: int | str, n: int) -> np.ndarray:
    """``n`` doubles equal to ``n`` successive ``random.Random(seed).random()`` calls."""
    state = random.Random(seed).getstate()[1]
    rs = _MT if n else np.random.RandomState(0)
    rs.set_state(("MT19937", np.array(state[:624], dtype=np.uint32), int(state[624])))
    return rs.random_sample(n)


def gauss_pairs(u: np.ndarray) -> np.ndarray:
    """Python's ``random.gauss`` values from its uniforms: ``u[..., 2i], u[..., 2i+1]`` give values 2i and 2i+1."""
    x2pi = u[..., 0::2] * TWOPI
    g2rad = np.sqrt(-2.0 * el.log(1.0 - u[..., 1::2]))
    out = np.empty(u.shape[:-1] + (2 * x2pi.shape[-1],))
    out[..., 0::2] = el.cos(x2pi) * g2rad
    out[..., 1::2] = el.sin(x2pi) * g2rad
    return out


@dataclass
class QueueDraws:
    """The fate of ``m`` messages pushed into N queues, in push order: (N, m) arrays."""

    lost: np.ndarray  # bool
    delay: np.ndarray  # the delivered copy's delay, s (NaN if lost)
    dup: np.ndarray  # bool: delivered twice
    delay2: np.ndarray  # the duplicate's delay, s (NaN if none)


class _Params:
    """Per-cell model parameters as (N,) arrays."""

    def __init__(self, models: Sequence[LatencyModel]) -> None:
        f = lambda name: np.array([float(getattr(m, name)) for m in models])  # noqa: E731
        self.delay, self.jitter, self.loss = f("delay"), f("jitter"), f("loss")
        self.p_enter, self.p_exit, self.p_burst = f("burst_p_enter"), f("burst_p_exit"), f("burst_loss")
        self.dup, self.shape = f("duplicate"), f("pareto_shape")
        self.dist = np.array([JITTER_DISTS.index(m.jitter_dist) for m in models])
        self.reorder = np.array([m.reorder for m in models], dtype=bool)
        jit = self.jitter > 0.0
        self.uniform, self.normal, self.pareto = jit & (self.dist == 0), jit & (self.dist == 1), jit & (self.dist == 2)
        self.neg_inv_shape = -1.0 / self.shape  # paretovariate's exponent, computed as it does
        self.simple = (self.p_enter == 0.0) & (self.loss == 0.0) & (self.dup == 0.0)

    def delay_from(self, r: np.ndarray) -> np.ndarray:
        """``LatencyModel.sample_delay`` for uniform and pareto cells from one uniform each (others: garbage)."""
        j = self.jitter
        uni = self.delay + ((-j) + (j - (-j)) * r)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            par = self.delay + j * (el.pow(1.0 - r, self.neg_inv_shape) - 1.0)
        return np.where(self.pareto, par, uni)


def _clip0(d: np.ndarray, jitter: np.ndarray, delay: np.ndarray) -> np.ndarray:
    return np.where(jitter == 0.0, delay, np.where(d > 0.0, d, 0.0))


def draw_queues(models: Sequence[LatencyModel], seeds: Sequence[int], m: int) -> QueueDraws:
    """What ``DeliveryQueue(model, seed)`` decides for ``m`` pushes, for every (model, seed) cell."""
    p = _Params(models)
    n = len(models)
    lost = np.zeros((n, m), dtype=bool)
    dup = np.zeros((n, m), dtype=bool)
    delay = np.repeat(p.delay[:, None], m, axis=1)
    delay2 = np.full((n, m), math.nan)
    # cells whose every message costs the same draws (no loss, no bursts, no duplicates): in bulk
    normal = np.flatnonzero(p.simple & p.normal)
    if normal.size:
        u = np.stack([python_random_stream(seeds[i], 2 * ((m + 1) // 2)) for i in normal])
        d = p.delay[normal, None] + (0.0 + gauss_pairs(u)[:, :m] * p.jitter[normal, None])
        delay[normal] = np.where(d > 0.0, d, 0.0)
    one = np.flatnonzero(p.simple & (p.uniform | p.pareto))
    if one.size:
        r = np.stack([python_random_stream(seeds[i], m) for i in one])
        j, d0 = p.jitter[one, None], p.delay[one, None]
        uni = d0 + ((-j) + (j - (-j)) * r)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            par = d0 + j * (el.pow(1.0 - r, p.neg_inv_shape[one, None]) - 1.0)
        d = np.where(p.pareto[one, None], par, uni)
        delay[one] = np.where(d > 0.0, d, 0.0)
    rest = np.flatnonzero(~p.simple)
    if rest.size:
        sub_models = [models[i] for i in rest]
        lo, de, du, de2 = _draw_machine(_Params(sub_models), [seeds[i] for i in rest], m)
        lost[rest], delay[rest], dup[rest], delay2[rest] = lo, de, du, de2
    delay = np.where(lost, math.nan, delay)
    return QueueDraws(lost, delay, dup, delay2)


def _draw_machine(p: _Params, seeds: Sequence[int], m: int) -> tuple[np.ndarray, ...]:
    """The general case: consume each cell's stream message by message, vectorised across cells."""
    n = len(seeds)
    on = lambda mask: mask.astype(np.int64)  # noqa: E731  (bool + bool is "or" in numpy)
    jit = on(p.jitter > 0.0)
    per_msg = on(p.p_enter > 0.0) + on(p.loss > 0.0) + on((p.p_enter > 0.0) & (p.p_burst > 0.0)) + 2 * jit + on(p.dup > 0.0) * (1 + 2 * jit)
    width = int(per_msg.max()) * m + 4
    u = np.empty((n, width))
    for i, s in enumerate(seeds):
        u[i] = python_random_stream(s, width)
    rows = np.arange(n)
    ptr = np.zeros(n, dtype=np.int64)
    bad = np.zeros(n, dtype=bool)
    g_next = np.zeros(n)
    has_g = np.zeros(n, dtype=bool)
    ge, lz, dz = p.p_enter > 0.0, p.loss > 0.0, p.dup > 0.0
    out_lost = np.zeros((n, m), dtype=bool)
    out_dup = np.zeros((n, m), dtype=bool)
    out_d = np.full((n, m), math.nan)
    out_d2 = np.full((n, m), math.nan)

    def draw(mask: np.ndarray) -> np.ndarray:
        nonlocal ptr
        r = u[rows, ptr]
        ptr = ptr + mask
        return r

    def delay(mask: np.ndarray) -> np.ndarray:
        nonlocal ptr, g_next, has_g
        one = mask & (p.uniform | p.pareto)
        d = p.delay_from(draw(one))
        gm = mask & p.normal
        if gm.any():
            fresh = gm & ~has_g
            u1, u2 = u[rows, ptr], u[rows, ptr + 1]
            ptr = ptr + 2 * fresh
            x2pi = u1 * TWOPI
            with np.errstate(divide="ignore", invalid="ignore"):
                g2rad = np.sqrt(-2.0 * el.log(1.0 - u2))
                z = np.where(has_g, g_next, el.cos(x2pi) * g2rad)
                g_next = np.where(fresh, el.sin(x2pi) * g2rad, g_next)
            has_g = np.where(gm, ~has_g, has_g)
            d = np.where(gm, p.delay + (0.0 + z * p.jitter), d)
        return _clip0(d, p.jitter, p.delay)

    for k in range(m):
        chain = ge | bad
        r = draw(chain)
        bad = np.where(chain, np.where(bad, ~(r < p.p_exit), r < p.p_enter), bad)
        r = draw(lz)
        lost = lz & (r < p.loss)
        bz = bad & (p.p_burst > 0.0)
        r = draw(bz)
        lost = lost | (bz & (r < p.p_burst))
        keep = ~lost
        out_lost[:, k] = lost
        out_d[:, k] = delay(keep)
        dm = keep & dz
        r = draw(dm)
        twice = dm & (r < p.dup)
        out_dup[:, k] = twice
        if twice.any():
            out_d2[:, k] = np.where(twice, delay(twice), math.nan)
    return out_lost, out_d, out_dup, out_d2


# ----------------------------------------------------------------------------- deliveries
@dataclass
class Deliveries:
    """One cell's queue entries in delivery order: ``when`` (s), ``index`` (message), ``pushed`` (s)."""

    when: np.ndarray
    index: np.ndarray
    pushed: np.ndarray
    lost: int


def deliveries(draws: QueueDraws, pushed: np.ndarray, reorder: np.ndarray) -> list[Deliveries]:
    """Every cell's entries in ``DeliveryQueue.pop_due`` order (by delivery time, then push order).

    ``pushed``: (N, m) push times; ``reorder``: (N,) bool. FIFO delivery is the running maximum of
    the raw times over the entries in push order (a copy right after its original).
    """
    n, m = pushed.shape
    raw = np.empty((n, 2 * m))
    raw[:, 0::2] = pushed + draws.delay
    raw[:, 1::2] = pushed + draws.delay2
    present = ~np.isnan(raw)
    fifo = np.maximum.accumulate(np.where(present, raw, -math.inf), axis=1)
    when = np.where(present, np.where(reorder[:, None], raw, fifo), math.inf)
    order = np.argsort(when, axis=1, kind="stable")
    when = np.take_along_axis(when, order, axis=1)
    index = order // 2
    t_push = np.take_along_axis(np.repeat(pushed, 2, axis=1), order, axis=1)
    counts = present.sum(axis=1)
    lost = draws.lost.sum(axis=1)
    return [Deliveries(when[i, :c], index[i, :c], t_push[i, :c], int(lost[i])) for i, c in enumerate(counts)]


# ----------------------------------------------------------------------------- the schedule
@dataclass
class CellSchedule:
    """Everything the impairment decides for one cell's lockstep run (see :func:`plant_schedule`).

    ``instants``: sorted instants (s) at which the plant's discrete events happen (deliveries, the
    watchdog), ``action``: what each does to the setpoints (command seq applied, ``STOP`` or
    ``NO_ACTION``), ``early``: the sample taken at that instant by the 1 ns snap (-1 none).
    Per sample j = 0..steps: ``sampled`` (s), ``ack`` (seq of the last command applied before it,
    -1 none), ``applied`` (when that command was applied, s), ``source`` (what drives the wheels
    then: a seq, or ``STOP``/``NO_ACTION`` = standing). ``odom``: the odometry entries in delivery
    order with the tick that receives each (``tick``; ``steps`` = delivered by the last step,
    never read; larger = never delivered).
    """

    instants: np.ndarray
    action: np.ndarray
    early: np.ndarray
    sampled: np.ndarray
    ack: np.ndarray
    applied: np.ndarray
    source: np.ndarray
    odom_sample: np.ndarray
    odom_when: np.ndarray
    odom_tick: np.ndarray
    cmd_delays: np.ndarray
    odom_delays: np.ndarray
    cmd_lost: int
    odom_lost: int
    timeouts: int


def plant_schedule(
    cmd_models: Sequence[LatencyModel],
    odom_models: Sequence[LatencyModel],
    seeds: Sequence[int],
    steps: int,
    period: float,
    watchdog: float | None,
) -> list[CellSchedule]:
    """The lockstep schedule of N plants (``YoubotPlant(..., seed=seeds[i], t0=0)``) over ``steps`` ticks.

    Tick k sends command k at ``k * period``; the plant samples at ``j * period`` (its odometry
    period equals the control period), j = 0..steps.
    """
    n = len(seeds)
    derived = [derive_seeds(int(s), 3) for s in seeds]
    t_cmd = np.arange(steps) * period
    t_end = steps * period
    cmd_draws = draw_queues(cmd_models, [d[0] for d in derived], steps)
    wd = None if (watchdog is None or watchdog == 0.0 or math.isinf(watchdog)) else float(watchdog)
    reorder_cmd = np.array([m.reorder for m in cmd_models], dtype=bool)
    pre = [_cell_commands(dl, t_end, wd, steps, period) for dl in deliveries(cmd_draws, np.broadcast_to(t_cmd, (n, steps)), reorder_cmd)]
    # the odometry queue: samples pushed when taken
    sampled = np.stack([p["sampled"] for p in pre]) if n else np.zeros((0, steps + 1))
    odom_draws = draw_queues(odom_models, [d[1] for d in derived], steps + 1)
    out = []
    tick_times = np.arange(steps + 2) * period
    odom = deliveries(odom_draws, sampled, np.array([m.reorder for m in odom_models], dtype=bool))
    for i in range(n):
        c = pre[i]
        od = odom[i]
        tick = np.searchsorted(tick_times, od.when, side="left")  # first k with when <= k * period
        popped = tick <= steps
        out.append(
            CellSchedule(
                instants=c["instants"], action=c["action"], early=c["early"], sampled=c["sampled"], ack=c["ack"], applied=c["applied"], source=c["source"],
                odom_sample=od.index, odom_when=od.when, odom_tick=tick,
                cmd_delays=c["cmd_delays"], odom_delays=(od.when - od.pushed)[popped], cmd_lost=c["cmd_lost"], odom_lost=od.lost, timeouts=c["timeouts"],
            )
        )
    return out


def _cell_commands(dl: Deliveries, t_end: float, watchdog: float | None, steps: int, period: float) -> dict:
    """Applications, watchdog, instants and the samples' view of them, for one cell."""
    due = dl.when <= t_end  # popped by the end of the run
    when, seq = dl.when[due], dl.index[due]
    prior = np.concatenate(([-1], np.maximum.accumulate(seq)[:-1])) if seq.size else seq
    applied = seq > prior  # newer than every earlier delivery: applied; else late or a duplicate
    a_t, a_seq = when[applied], seq[applied]
    # the watchdog: after each application (and from t0) a deadline; it fires if nothing is applied by then
    fires = np.zeros(0)
    if watchdog is not None:
        deadlines = np.concatenate(([0.0 + watchdog], a_t + watchdog))
        nxt = np.concatenate((a_t, [math.inf]))
        hit = (deadlines < nxt) & (deadlines <= t_end)
        fires = deadlines[hit]
    inst = np.unique(np.concatenate((when, fires)))
    action = np.full(inst.size, NO_ACTION, dtype=np.int64)
    if fires.size:
        action[np.searchsorted(inst, fires)] = STOP
    if a_t.size:  # the last command applied at an instant wins (an application resets the watchdog first)
        pos = np.searchsorted(inst, a_t)
        action[pos] = a_seq  # numpy assigns in order: the last duplicate index wins
    # samples: at j * period, or at an instant up to 1 ns before it (the plant's snap)
    j = np.arange(steps + 1)
    sampled = j * period
    if inst.size:
        base = np.floor(inst / period).astype(np.int64)
        early = np.full(inst.size, -1, dtype=np.int64)
        for cand in (base, base + 1):
            ts = cand * period
            ok = (ts > inst) & (ts <= inst + SAMPLE_SNAP) & (cand >= 1) & (cand <= steps) & (early < 0)
            early = np.where(ok, cand, early)
        hit = np.flatnonzero(early >= 0)
        js, first = np.unique(early[hit], return_index=True)  # the first such instant takes the sample
        early = np.full(inst.size, -1, dtype=np.int64)
        early[hit[first]] = js
        sampled[js] = inst[hit[first]]
    else:
        early = np.zeros(0, dtype=np.int64)
    # what a sample reports: the state just before its instant's events
    before = np.searchsorted(inst, sampled, side="left")  # instants strictly earlier
    acted = action >= 0
    a_idx = np.concatenate(([-1], np.maximum.accumulate(np.where(acted, np.arange(inst.size), -1)))) if inst.size else np.array([-1])
    last_app = a_idx[before]
    ack = np.where(last_app >= 0, action[np.maximum(last_app, 0)] if inst.size else -1, -1)
    applied_at = np.where(last_app >= 0, inst[np.maximum(last_app, 0)] if inst.size else math.nan, math.nan)
    changed = action != NO_ACTION
    s_idx = np.concatenate(([-1], np.maximum.accumulate(np.where(changed, np.arange(inst.size), -1)))) if inst.size else np.array([-1])
    last_change = s_idx[before]
    source = np.where(last_change >= 0, action[np.maximum(last_change, 0)] if inst.size else NO_ACTION, NO_ACTION)
    return {
        "instants": inst, "action": action, "early": early, "sampled": sampled, "ack": ack.astype(np.int64), "applied": applied_at, "source": source.astype(np.int64),
        "cmd_delays": dl.when[due] - dl.pushed[due], "cmd_lost": dl.lost, "timeouts": int(fires.size),
    }


def unsupported(*, motor_lag: float = 0.0, quantize_rpm: bool = False, encoder_ticks: bool = False, odom_period: float = 0.05, period: float = 0.05) -> str | None:
    """Why the batch plant cannot run these plant options (None: it can)."""
    if motor_lag:
        return "motor lag is not vectorised"
    if quantize_rpm or encoder_ticks:
        return "rpm and encoder quantisation are not vectorised"
    if odom_period != period:
        return f"the odometry period {odom_period} s must equal the control period {period} s"
    return None


# ----------------------------------------------------------------------------- the bases
class BatchPlant:
    """N ideal kinematic bases stepped through their schedules, one control period per :meth:`advance`.

    ``KinematicBase`` with ``motor_lag=0`` and no quantisation: each wheel is clamped to the limit
    when a command is applied and held until the next scheduled change; between scheduled instants
    the odometry is integrated from the wheel-angle increments exactly as the scalar base does
    (``_move`` then ``_update_odometry``). Samples (pose with noise, and the wheel speeds when
    ``keep_wheels``) go into ``sample_pose`` (steps + 1, 3, N) and ``sample_wheels``.
    """

    def __init__(
        self,
        geometry: Geometry,
        schedules: Sequence[CellSchedule],
        steps: int,
        period: float,
        *,
        initial_pose: Sequence[float],
        odom_noise_xy: Sequence[float] | None = None,
        odom_noise_theta: Sequence[float] | None = None,
        seeds: Sequence[int] | None = None,
        keep_wheels: bool = False,
        true_pose: bool = False,
    ) -> None:
        n = len(schedules)
        self.n, self.steps, self.period = n, steps, period
        self.kinematics = MecanumKinematics(geometry)
        self.limit = geometry.wheel_limit
        width = max([s.instants.size for s in schedules] + [1])
        self.inst = np.full((n, width + 1), math.inf)
        self.act = np.full((n, width + 1), NO_ACTION, dtype=np.int64)
        self.early = np.full((n, width + 1), -1, dtype=np.int64)
        ticks = np.arange(steps + 1) * period
        self.ptr = np.empty((steps + 1, n), dtype=np.int64)
        for i, s in enumerate(schedules):
            k = s.instants.size
            self.inst[i, :k], self.act[i, :k], self.early[i, :k] = s.instants, s.action, s.early
            self.ptr[:, i] = np.searchsorted(s.instants, ticks, side="left")
        self.rounds = (self.ptr[1:] - self.ptr[:-1]).max(axis=1) if n else np.zeros(steps, dtype=np.int64)
        self.rows = np.arange(n)
        self.row_base = self.rows * (width + 1)
        self.inst_flat, self.act_flat, self.early_flat = self.inst.ravel(), self.act.ravel(), self.early.ravel()
        self.any_early = bool((self.early >= 0).any())
        x0, y0, th0 = (float(v) for v in initial_pose)
        self.ox, self.oy, self.oth = np.full(n, x0), np.full(n, y0), np.full(n, th0)
        self.sincos = (el.sin(self.oth), el.cos(self.oth))
        self.true = np.stack((self.ox.copy(), self.oy.copy(), self.oth.copy())) if true_pose else None
        self.angles = np.zeros((4, n))
        self.setpoint = np.zeros((4, n))
        self.t = np.zeros(n)
        self.sample_pose = np.empty((steps + 1, 3, n))
        self.sample_wheels = np.zeros((steps + 1, 4, n)) if keep_wheels else None
        self.noise = self._noise(odom_noise_xy, odom_noise_theta, seeds)
        self._sample(0, np.ones(n, dtype=bool))

    def _noise(self, xy: Sequence[float] | None, th: Sequence[float] | None, seeds: Sequence[int] | None) -> np.ndarray | None:
        """The base's noise stream (``KinematicBase.sample_odometry``), drawn in bulk: (steps + 1, 3, N)."""
        xy = np.zeros(self.n) if xy is None else np.asarray(xy, dtype=float)
        th = np.zeros(self.n) if th is None else np.asarray(th, dtype=float)
        if not (xy > 0.0).any() and not (th > 0.0).any():
            return None
        assert seeds is not None
        out = np.zeros((self.steps + 1, 3, self.n))
        for i, s in enumerate(seeds):
            axes = ([0, 1] if xy[i] > 0.0 else []) + ([2] if th[i] > 0.0 else [])
            if not axes:
                continue
            count = len(axes) * (self.steps + 1)
            z = gauss_pairs(python_random_stream(derive_seeds(int(s), 3)[2], 2 * ((count + 1) // 2)))[:count].reshape(self.steps + 1, len(axes))
            sigma = np.array([xy[i] if a < 2 else th[i] for a in axes])
            out[:, axes, i] = 0.0 + z * sigma
        return out

    def _sample(self, j: int | np.ndarray, mask: np.ndarray) -> None:
        """Record the odometry sample ``j`` (an int, or per cell) of the cells in ``mask``."""
        if isinstance(j, (int, np.integer)):
            pose = self.sample_pose[j]
            if mask.all():
                pose[0], pose[1], pose[2] = self.ox, self.oy, self.oth
                if self.noise is not None:
                    pose += self.noise[j]
                if self.sample_wheels is not None:
                    self.sample_wheels[j] = self.setpoint
                return
            js = np.full(self.n, j)
        else:
            js = j
        cells = np.flatnonzero(mask)
        jj = js[cells]
        for a, v in enumerate((self.ox, self.oy, self.oth)):
            val = v[cells]
            if self.noise is not None:
                val = val + self.noise[jj, a, cells]
            self.sample_pose[jj, a, cells] = val
        if self.sample_wheels is not None:
            for w in range(4):
                self.sample_wheels[jj, w, cells] = self.setpoint[w, cells]

    def _move(self, dt: np.ndarray) -> None:
        """Hold the setpoints for ``dt`` (per cell, 0 = unchanged): ``KinematicBase._move``."""
        kin = self.kinematics
        w = self.setpoint
        dphi = w * dt
        if self.true is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                vx, vy, om = twist_from_wheels(kin, dphi / dt)
            p = self.true
            moved = dt > 0.0
            x1, y1, t1, _ = integrate_twist(p[0], p[1], p[2], vx, vy, om, dt)
            self.true = np.where(moved, np.stack((x1, y1, t1)), p)
        last = self.angles
        angles = last + dphi
        d = angles - last  # the encoder increment, as the scalar odometry computes it
        self.angles = angles
        dx, dy, dth = twist_from_wheels(kin, d)
        self.ox, self.oy, self.oth, self.sincos = integrate_twist(self.ox, self.oy, self.oth, dx, dy, dth, 1.0, self.sincos)

    def _act(self, action: np.ndarray, wheels: np.ndarray) -> None:
        """Apply the instants' actions: a command's wheels (clamped), STOP, or nothing."""
        apply = action >= 0
        if apply.any():
            w = take_cells(wheels, np.maximum(action, 0))  # (4, N): each cell's own command
            lim = self.limit
            if lim < math.inf:
                w = np.where(w > lim, lim, np.where(w < -lim, -lim, w))
            self.setpoint = np.where(apply, w, self.setpoint)
        stop = action == STOP
        if stop.any():
            self.setpoint = np.where(stop, 0.0, self.setpoint)

    def advance(self, k: int, wheels: np.ndarray) -> None:
        """From ``k * period`` to ``(k + 1) * period``; ``wheels`` (ticks, 4, N) holds every command sent so far.

        At each scheduled instant: integrate up to it, take a sample the snap brings forward to it,
        then apply its action (``YoubotPlant.advance``: sample, then discrete events). The actions
        at ``(k + 1) * period`` itself wait for the next call: the sample there is taken first.
        """
        until = (k + 1) * self.period
        lo, hi = self.ptr[k], self.ptr[k + 1]
        taken = None
        width = self.inst.shape[1]
        for r in range(int(self.rounds[k])):
            idx = lo + r
            valid = idx < hi
            flat = self.row_base + np.where(valid, idx, width - 1)  # the last column is padding
            tau = np.where(valid, self.inst_flat.take(flat), self.t)
            dt = tau - self.t
            if dt.any():
                self._move(dt)
            self.t = tau
            if self.any_early:
                early = self.early_flat.take(flat)
                if (early >= 0).any():
                    self._sample(early, early >= 0)
                    taken = (early == k + 1) if taken is None else taken | (early == k + 1)
            self._act(self.act_flat.take(flat), wheels)
        self._move(until - self.t)
        self.t = np.full(self.n, until)
        self._sample(k + 1, np.ones(self.n, dtype=bool) if taken is None else ~taken)


__all__ = ["BatchPlant", "CellSchedule", "NO_ACTION", "STOP", "QueueDraws", "deliveries", "draw_queues", "gauss_pairs", "plant_schedule", "python_random_stream", "unsupported"]
