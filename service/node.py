"""The controller process: the control loop behind a Zenoh session (the imperative shell).

Real time (``mode="realtime"``)
    A :class:`~snpid.service.scheduler.DeadlineScheduler` wakes at absolute 20 Hz
    deadlines. Each tick drains the odometry received since the last one
    (Zenoh's callback only appends ``(bytes, t_rx)`` to a deque), decodes it
    strictly (a bad payload is counted by error code and logged, rate-limited),
    steps :class:`~snpid.service.loop.ControlLoop` and publishes the wheel command.
    Telemetry is handed to a queue; nothing else happens in the tick. The
    garbage collector is disabled during the run and collected between ticks
    when there is slack, so it never pauses a tick.
Lockstep (``mode="lockstep"``)
    The plant owns simulated time; each tick is one ``sim/step`` query carrying
    the command, answered with the odometry delivered by the next tick
    (``snpid.service.lockstep.run_lockstep``, the same schedule as the harness).

Start-up waits for the plant's liveliness token and (real time) its first
odometry, up to ``startup_timeout``. If the plant's token disappears or no
odometry arrives for ``plant_timeout``, the run stops with status ``failed`` and
a reason. On every exit the controller publishes a zero command, asks the plant
for its counters and writes its results.
"""

from __future__ import annotations

import gc
import logging
import signal
import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import zenoh

from snpid.protocol import messages as msg
from snpid.protocol import zenoh_log
from snpid.protocol.keys import Keys
from snpid.protocol.session import SessionConfig, endpoint, open_session, wait_for_subscriber
from snpid.service.lockstep import run_lockstep
from snpid.service.loop import ControlLoop
from snpid.service.options import ControllerOptions, build_loop, loop_results
from snpid.service.records import TickRecord
from snpid.service.scheduler import DeadlineScheduler

log = logging.getLogger("snpid.controller")

TickSink = Callable[[TickRecord], None]


class PlantLost(RuntimeError):
    """The plant went away (liveliness token dropped, or silence)."""


class StartupTimeout(RuntimeError):
    """The plant did not show up in time."""


class RateLimitedLog:
    """Log the first few occurrences of each kind of bad input, then one in N, with counts."""

    def __init__(self, logger: logging.Logger, first: int = 5, every: int = 100) -> None:
        self.logger, self.first, self.every = logger, first, every
        self.counts: dict[str, int] = {}

    def __call__(self, code: str, text: str) -> None:
        n = self.counts.get(code, 0) + 1
        self.counts[code] = n
        if n <= self.first or n % self.every == 0:
            self.logger.warning("rejected %s message #%d: %s", code, n, text)


class ControllerNode:
    """Run one scenario against a plant over Zenoh.

    Parameters
    ----------
    options : ControllerOptions
    on_tick : callable or None
        Gets every :class:`TickRecord` (e.g. ``Telemetry.log_tick``); must not block.
    on_event : callable or None
        ``(level, text)`` for start/stop/plant-lost events (telemetry's text log).
    stop : threading.Event or None
        Set it to stop the run early (signal handlers do).
    """

    def __init__(
        self,
        options: ControllerOptions,
        on_tick: TickSink | None = None,
        on_event: Callable[[str, str], None] | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        self.options = options.validate()
        self.keys = Keys(options.robot)
        self.on_tick = on_tick
        self.on_event = on_event or (lambda level, text: None)
        self.stop = stop or threading.Event()
        self.stop_reason: str | None = None
        self._odom: deque[tuple[bytes, float]] = deque(maxlen=1024)
        self._plant_alive = threading.Event()
        self._plant_gone = threading.Event()
        self.rejected: dict[str, int] = {code: 0 for code in msg.ERROR_CODES}
        self._scheduler: DeadlineScheduler | None = None
        self._next_progress = 0.0
        self._duration = 0.0

    def _progress(self, record: TickRecord) -> None:
        """A line every 10 s of control time, so a long run shows it is alive (off the control path)."""
        if record.t >= self._next_progress:
            self._next_progress += 10.0
            if record.t > 0:
                e = record.error
                log.info("t = %5.1f / %.0f s (%3.0f%%)  error x %+.4f y %+.4f theta %+.4f%s", record.t, self._duration, 100 * record.t / max(self._duration, 1e-9), e[0], e[1], e[2], "  (stale)" if record.stale else "")
        self._badlog = RateLimitedLog(log)

    # ---------------------------------------------------------------- zenoh callbacks (no blocking, no zenoh calls)
    def _on_odometry(self, sample: zenoh.Sample) -> None:
        self._odom.append((sample.payload.to_bytes(), time.monotonic()))

    def _on_plant_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._plant_alive.set()
            self._plant_gone.clear()
        elif self._plant_alive.is_set():
            self._plant_gone.set()

    # ---------------------------------------------------------------- helpers
    def _event(self, level: str, text: str) -> None:
        getattr(log, level if level in ("info", "warning", "error") else "info")(text)
        try:
            self.on_event(level, text)
        except Exception:  # noqa: BLE001 - telemetry must never break control
            log.exception("event sink failed")

    def _drain(self) -> list[msg.Odometry]:
        out = []
        while self._odom:
            payload, _t_rx = self._odom.popleft()
            try:
                out.append(msg.decode_odometry(payload))
            except msg.MessageError as err:
                self.rejected[err.code] = self.rejected.get(err.code, 0) + 1
                self._badlog(err.code, str(err))
        return out

    def _query_plant(self, session: zenoh.Session, key: str, payload: bytes | None = None, timeout: float = 2.0) -> dict[str, Any] | None:
        try:
            replies = session.get(key, payload=payload, timeout=timeout)
            for reply in replies:
                if reply.ok is not None:
                    return msg.decode_map(reply.ok.payload.to_bytes(), expected_type=key.rsplit("/", 1)[-1])
                log.warning("plant answered %s with an error: %s", key, reply.err.payload.to_bytes().decode(errors="replace"))
        except (msg.MessageError, zenoh.ZError) as exc:
            log.warning("query %s failed: %s", key, exc)
        return None

    def _wait_for_plant(self, deadline: float, need_odometry: bool) -> None:
        where = f"snpid/{self.options.robot} at {zenoh_log.dial_report(self.options.zenoh_config, [endpoint(self.options.port, self.options.host)])}"
        while time.monotonic() < deadline:
            if self.stop.is_set():
                return
            if self._plant_alive.is_set() and (not need_odometry or self._odom):
                return
            time.sleep(0.01)
        if not self._plant_alive.is_set():
            raise StartupTimeout(f"no plant found ({where}): liveliness token {self.keys.alive_plant} not seen within {self.options.startup_timeout:g} s")
        raise StartupTimeout(f"plant {where} is alive but sent no odometry within {self.options.startup_timeout:g} s")

    # ---------------------------------------------------------------- run
    def run(self) -> dict[str, Any]:
        """Run to the end (or a stop/failure) and return the results object. Never raises for run-time failures."""
        opts = self.options
        loop, scenario = build_loop(opts, record_states=self.on_tick is not None)  # states only for a telemetry consumer
        self._duration = scenario.duration
        status, reason = "ok", None
        timing: dict[str, Any] = {}
        counters: dict[str, Any] = {}
        plant_status = None
        wall0 = time.monotonic()
        config = SessionConfig.client(opts.port, opts.host, listen_port=opts.listen_port, config_file=Path(opts.zenoh_config) if opts.zenoh_config else None)
        try:
            session = open_session(config)
        except Exception as exc:  # noqa: BLE001 - a taken port, a bad config, missing TLS files: a result, not a traceback
            reason = f"cannot open the Zenoh session: {' '.join(str(exc).split())[:300]}"
            self._event("error", f"run failed: {reason}")
            counters["rejected"] = dict(self.rejected)
            counters["security"] = zenoh_log.status()  # issue 18
            return loop_results(opts, loop, scenario, latency=None, plant_status=None, timing={"wall_duration": time.monotonic() - wall0}, counters=counters, status="failed", reason=reason)
        try:
            token = session.liveliness().declare_token(self.keys.alive_controller)
            watcher = session.liveliness().declare_subscriber(self.keys.alive_plant, self._on_plant_token, history=True)
            sub = publisher = None
            try:
                deadline = time.monotonic() + opts.startup_timeout
                if opts.mode == "realtime":
                    sub = session.declare_subscriber(self.keys.odometry, self._on_odometry)
                    publisher = session.declare_publisher(self.keys.wheel_cmd, congestion_control=zenoh.CongestionControl.DROP, express=True)
                    self._wait_for_plant(deadline, need_odometry=True)
                    if not self.stop.is_set() and not wait_for_subscriber(publisher, max(1.0, deadline - time.monotonic())):  # issue 18
                        raise StartupTimeout(f"plant found, but nothing takes our commands: no subscriber of {self.keys.wheel_cmd} is declared to this session (does the plant's access control let this certificate only watch?)")
                    if not self.stop.is_set():
                        self._event("info", f"plant found; running {scenario.name} with {opts.controller} for {scenario.duration:g} s at {1 / scenario.period:g} Hz (real time)")
                        timing = self._run_realtime(loop, scenario.steps, scenario.period, publisher)
                else:
                    self._wait_for_plant(deadline, need_odometry=False)
                    if not self.stop.is_set():
                        self._event("info", f"plant found; running {scenario.name} with {opts.controller} for {scenario.steps} lockstep ticks")
                        timing = self._run_lockstep(session, loop, scenario.steps, scenario.period)
                if self.stop.is_set():
                    status, reason = "interrupted", self.stop_reason or "stopped"
            except StartupTimeout as exc:
                status, reason = "failed", str(exc)
            except PlantLost as exc:
                status, reason = "failed", str(exc)
                if self._scheduler is not None:  # the timing up to the loss is still the run's
                    timing = self._scheduler.report()
                if self.stop.is_set():  # stopped by a signal, and the plant went down with it (a killed launcher TERMs both)
                    status, reason = "interrupted", f"{self.stop_reason or 'stopped'} (then {exc})"
            finally:
                if publisher is not None:
                    # stop the wheels now rather than waiting for the plant's watchdog
                    publisher.put(msg.encode(msg.WheelCommand(seq=loop.step, sent=time.monotonic(), wheels=(0.0, 0.0, 0.0, 0.0))))
                if status != "failed" or "lost" not in (reason or ""):
                    plant_status = self._query_plant(session, self.keys.status, timeout=1.0)
                for entity in (sub, publisher, watcher, token):
                    if entity is not None:
                        try:
                            entity.undeclare()
                        except zenoh.ZError:
                            pass
        finally:
            session.close()
        if status != "ok":
            self._event("error" if status == "failed" else "warning", f"run {status}: {reason}")
        timing["wall_duration"] = time.monotonic() - wall0
        counters["rejected"] = dict(self.rejected)
        counters["security"] = zenoh_log.status()  # refused dials and why, TLS refusals (issue 18)
        return loop_results(
            opts,
            loop,
            scenario,
            latency=None,
            plant_status=plant_status,
            timing=timing,
            counters=counters,
            status=status,
            reason=reason,
        )

    def _check_plant(self, loop: ControlLoop, now: float) -> None:
        if self._plant_gone.is_set():
            raise PlantLost(f"plant lost: liveliness token {self.keys.alive_plant} dropped at t = {now - loop.t_start:.2f} s")
        last = loop.last_odom
        if last is not None and now - last.sampled > self.options.plant_timeout + self.options.stale_after:
            raise PlantLost(f"plant lost: no odometry for {now - last.sampled:.2f} s (plant timeout {self.options.plant_timeout:g} s) at t = {now - loop.t_start:.2f} s")

    def _run_realtime(self, loop: ControlLoop, steps: int, period: float, publisher: zenoh.Publisher) -> dict[str, Any]:
        sched = self._scheduler = DeadlineScheduler(period, start=time.monotonic() + period)
        loop.reset(t_start=sched.start)
        encode = msg.encode
        on_tick = self.on_tick
        gc.collect()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            while not self.stop.is_set() and sched.k < steps:
                k, _deadline, now = sched.wait()
                if k >= steps:  # a stall skipped past the end
                    break
                cmd, record = loop.tick(now, self._drain())
                publisher.put(encode(cmd))
                record.lateness = sched.lateness[-1]
                record.wall = now
                if on_tick is not None:
                    on_tick(record)
                self._check_plant(loop, now)
                self._progress(record)
                if k % 20 == 0 and sched.time_left() > 0.005:
                    gc.collect(0)  # young generation only, in the slack after a tick
        finally:
            if gc_was_enabled:
                gc.enable()
        return sched.report()

    def _run_lockstep(self, session: zenoh.Session, loop: ControlLoop, steps: int, period: float) -> dict[str, Any]:
        key = self.keys.step
        timeout = max(2.0, self.options.plant_timeout)
        querier = session.declare_querier(key, timeout=timeout)

        def step(request: msg.StepRequest) -> msg.StepReply:
            if self._plant_gone.is_set():
                raise PlantLost(f"plant lost: liveliness token {self.keys.alive_plant} dropped at simulated t = {request.t:.2f} s")
            for reply in querier.get(payload=msg.encode(request)):
                if reply.ok is not None:
                    answer = msg.decode_step_reply(reply.ok.payload.to_bytes())
                    if answer.seq != request.seq:
                        raise PlantLost(f"lockstep out of order: sent step {request.seq}, plant answered {answer.seq}")
                    return answer
                raise PlantLost(f"plant refused step {request.seq}: {reply.err.payload.to_bytes().decode(errors='replace')}")
            raise PlantLost(f"plant lost: no reply to lockstep step {request.seq} within {timeout:g} s")

        def on_tick(record: TickRecord) -> None:
            if self.on_tick is not None:
                self.on_tick(record)
            self._progress(record)

        try:
            ticks = run_lockstep(loop, steps, period, step, on_tick=on_tick, should_stop=self.stop.is_set)
        finally:
            querier.undeclare()
        return {"loop_lateness": None, "deadline_misses": 0, "ticks": ticks}


def install_signal_handlers(node: ControllerNode) -> None:
    """SIGINT/SIGTERM stop the run at the next tick; results are still written.

    Also wires Zenoh's log (``RUST_LOG``, refusals counted): this is the controller process's start.
    """
    zenoh_log.install(node.options.zenoh_config)  # issue 18

    def handler(signum: int, _frame: Any) -> None:
        node.stop_reason = f"{signal.Signals(signum).name} received"
        node.stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def exit_code(results: dict[str, Any]) -> int:
    """0 ok, 1 failed, 130 interrupted."""
    return {"ok": 0, "failed": 1, "interrupted": 130}.get(results.get("status", "failed"), 1)


__all__ = ["ControllerNode", "PlantLost", "StartupTimeout", "install_signal_handlers", "exit_code", "replace"]
