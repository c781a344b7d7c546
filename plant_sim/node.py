"""The plant process: the emulated youBot base behind real Zenoh sessions.

``python -m snpid.plant_sim --port 7447 --latency 50ms --jitter 10ms --seed 1`` (or
``snpid plant ...``) runs it; :func:`run_plant` runs it from Python.

Zenoh I/O (keys from ``snpid.protocol.keys``, robot id ``--robot``)
--------------------------------------------------------------
* subscribes ``snpid/<robot>/base/wheel_cmd``; the callback only stores
  ``(payload bytes, time.monotonic())`` and wakes the main thread;
* publishes ``snpid/<robot>/base/odometry`` (real-time mode);
* queryables ``.../base/status`` (reply: ``status`` map), ``.../base/reset``
  (zero the odometry; reply: ``reset`` map) and, in lockstep,
  ``snpid/<robot>/sim/step`` (a ``step`` request -> ``step_reply``). Their
  callbacks only enqueue the query; the main thread decodes and replies;
* the liveliness token ``snpid/<robot>/alive/plant`` is declared last, so a
  client that sees it can use everything above.

Real time (``mode="realtime"``): the model clock is ``time.monotonic()``. The
main loop drains received commands (strict decoding; a bad payload is counted
by its error code and logged: the first 5 of each code, then one in 100), advances the model to now,
publishes the odometry due (``sent`` is the actual publish time) and sleeps
until the next model event or a new message.

Lockstep (``mode="lockstep"``): the plant owns simulated time, starting at 0.
Only ``step`` queries advance it, through ``YoubotPlant.lockstep_step`` — the
same call the in-process harness makes, so the trajectories are bit-identical.
Wheel commands published on the topic are counted (``ignored_cmd``) and
ignored; odometry is returned in the step reply, not published.

SIGINT/SIGTERM (or ``stop_event``) stop it cleanly: tokens and declarations
are undeclared, ``status_out`` is written (status plus the raw applied delays),
the session is closed, exit code 0.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from snpid.protocol import messages as msg
from snpid.protocol import zenoh_log
from snpid.protocol.keys import Keys
from snpid.protocol.options import UsageError, one_line, run_cli, with_options
from snpid.protocol.outputs import OutputError, write_or_keep
from snpid.protocol.ratelimit import RateLimitedLog
from snpid.protocol.session import endpoint

from .options import PLANT_OPTIONS, PLANT_PROCESS_OPTIONS, PLANT_SESSION_OPTIONS, PlantOptions, build_plant, plant_options

log = logging.getLogger("snpid.plant")

# Longest simulated time one lockstep step may advance: a step to t = 1e7 s would keep the
# plant integrating for hours, deaf to everything (a controller steps one period, 0.05 s).
MAX_STEP_SPAN = 10.0  # s


# ----------------------------------------------------------------------------- the node
_CMD, _STATUS, _RESET, _STEP, _CONTROLLER = "cmd", "status", "reset", "step", "controller"


class PlantNode:
    """One plant process's Zenoh shell around a :class:`YoubotPlant`."""

    def __init__(self, options: PlantOptions, stop_event: threading.Event | None = None) -> None:
        self.options = options
        self.keys = Keys(options.robot)
        self.stop_event = stop_event
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._inbox: collections.deque[tuple[str, Any, float]] = collections.deque()
        self._badlog = RateLimitedLog(log)
        self.started = time.monotonic()
        self.plant = build_plant(options, t0=self.started if options.mode == "realtime" else 0.0)
        self.counters: collections.Counter[str] = collections.Counter()
        self.step_rejected: collections.Counter[str] = collections.Counter()
        self.query_rejected: collections.Counter[str] = collections.Counter()
        self.stop_reason: str | None = None

    # ---------------------------------------------------------------- callbacks (Zenoh threads)
    def _on_cmd(self, sample: Any) -> None:
        self._inbox.append((_CMD, sample.payload.to_bytes(), time.monotonic()))
        self._wake.set()

    def _on_controller_token(self, sample: Any) -> None:
        if str(sample.kind).endswith("PUT"):
            self._inbox.append((_CONTROLLER, str(sample.key_expr), time.monotonic()))
            self._wake.set()

    def _queue_query(self, kind: str):
        def callback(query: Any) -> None:
            self._inbox.append((kind, query, time.monotonic()))
            self._wake.set()

        return callback

    def request_stop(self, reason: str) -> None:
        """Ask the main loop to stop (signal-handler safe)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop.set()
        self._wake.set()

    def _stopping(self) -> bool:
        if self.stop_event is not None and self.stop_event.is_set():
            self.request_stop("stop event")
        return self._stop.is_set()

    # ---------------------------------------------------------------- main thread
    def _now(self) -> float:
        return time.monotonic() if self.options.mode == "realtime" else self.plant.t

    def _handle_cmd(self, payload: bytes, t_rx: float) -> None:
        if self.options.mode == "lockstep":
            self.counters["ignored_cmd"] += 1
            if self.counters["ignored_cmd"] == 1:
                log.warning("lockstep mode: ignoring wheel commands on %s (send them in %s steps)", self.keys.wheel_cmd, self.keys.step)
            return
        try:
            cmd = msg.decode_wheel_cmd(payload)
        except msg.MessageError as err:
            self.plant.count_rejected(err.code)
            self._badlog(f"wheel_cmd:{err.code}", f"rejected wheel command ({err.code}): {err}")
            return
        self.plant.receive_command(cmd, t_rx)

    def _status(self, publish: bool = True) -> dict[str, Any]:
        now = self._now()
        if self.options.mode == "realtime":
            if publish:
                self._advance(now)
            else:
                self.plant.advance(now)
        st = self.plant.status(now)
        st["robot"] = self.options.robot
        st["mode"] = self.options.mode
        st["node"] = {
            "pid": os.getpid(),
            "endpoint": endpoint(self.options.port, self.options.host) if self.options.zenoh_config is None else None,
            "wall_uptime": time.monotonic() - self.started,
            "counters": dict(self.counters),
            "step_rejected": dict(self.step_rejected),
            "query_rejected": dict(self.query_rejected),
            "security": zenoh_log.status(),  # refused TLS handshakes, access-control denials (issue 18)
        }
        return st

    def _answer(self, query: Any, send: Any, what: str) -> None:
        """Send one reply and drop the query; a querier that went away must not stop the plant."""
        try:
            send()
        except Exception as exc:  # noqa: BLE001
            log.warning("could not send %s: %s", what, exc)
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                pass

    def _reply(self, query: Any, key: str, payload: bytes) -> None:
        self._answer(query, lambda: query.reply(key, payload), f"a reply on {key}")

    def _reply_err(self, query: Any, text: str) -> None:
        self._answer(query, lambda: query.reply_err(text.encode()), "an error reply")

    def _handle_query(self, kind: str, query: Any) -> None:
        self.counters[f"{kind}_queries"] += 1
        if kind in (_STATUS, _RESET) and query.payload is not None and len(query.payload.to_bytes()) > 0:
            # these take no request: a payload is someone else's message or garbage; never act on it
            self.query_rejected[kind] += 1
            self._badlog(f"query:{kind}", f"rejected {kind} query with a {len(query.payload.to_bytes())}-byte payload ({kind} takes none)")
            self._reply_err(query, f"malformed: {kind} takes no payload")
            return
        if kind == _STATUS:
            self._reply(query, self.keys.status, msg.encode_map({"type": "status", **self._status()}))
        elif kind == _RESET:
            now = self._now()
            self.plant.reset_odometry(now)
            log.info("odometry reset at t = %.6f", now)
            self._reply(query, self.keys.reset, msg.encode_map({"type": "reset", "t": self.plant.t, "resets": self.plant.counters["resets"]}))
        elif kind == _STEP:
            if self.options.mode != "lockstep":
                self.step_rejected["not_lockstep"] += 1
                self._reply_err(query, "not_lockstep: this plant runs in real time; start it with --mode lockstep")
                return
            payload = query.payload
            try:
                request = msg.decode_step_request(b"" if payload is None else payload.to_bytes())
                if request.until - self.plant.t > MAX_STEP_SPAN:
                    raise msg.OutOfRange(f"step to until = {request.until:g} s spans more than {MAX_STEP_SPAN:g} s from plant time {self.plant.t:g} s")
                reply = self.plant.lockstep_step(request)
            except msg.MessageError as err:
                self.step_rejected[err.code] += 1
                self._badlog(f"step:{err.code}", f"rejected step request ({err.code}): {err}")
                self._reply_err(query, f"{err.code}: {err}")
                return
            except ValueError as err:
                self.step_rejected["invalid"] += 1
                self._reply_err(query, f"invalid: {err}")
                return
            self.counters["steps"] += 1
            self._reply(query, self.keys.step, msg.encode(reply))

    def _drain(self) -> None:
        inbox = self._inbox
        while inbox:
            kind, obj, t_rx = inbox.popleft()
            if kind == _CMD:
                self._handle_cmd(obj, t_rx)
            elif kind == _CONTROLLER:
                self._handle_new_controller(obj)
            else:
                self._handle_query(kind, obj)

    def _handle_new_controller(self, key: str) -> None:
        """A controller's liveliness token appeared: accept its numbering from 0 (real time only).

        In lockstep the plant serves one run: restart it for another.
        """
        if self.options.mode != "realtime":
            return
        self._advance(time.monotonic())  # what was due before the newcomer arrived happens first
        self.plant.new_controller()
        log.info("controller session %d (%s): command numbering starts over", self.plant.counters["controller_sessions"], key)

    def _advance(self, now: float) -> None:
        self.plant.advance(now)
        for o in self.plant.pop_odometry(now):
            o = dataclasses.replace(o, sent=time.monotonic())
            self._publisher.put(msg.encode(o))
            self.counters["odom_published"] += 1

    def _wait(self, deadline: float | None) -> None:
        """Sleep until ``deadline`` (monotonic) or a wake-up: Event wait to ~1 ms before, then spin."""
        cap = 0.1 if self.stop_event is not None else 1.0
        while not self._wake.is_set():
            if self._stopping():
                return
            if deadline is None:
                self._wake.wait(cap)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            if remaining > 0.0015:
                self._wake.wait(min(cap, remaining - 0.001))
            else:
                time.sleep(0)

    def serve(self, session: Any) -> None:
        """Declare everything, run the loop until stopped, undeclare."""
        keys = self.keys
        declared: list[Any] = []
        try:
            self._publisher = session.declare_publisher(keys.odometry)
            declared.append(self._publisher)
            declared.append(session.declare_subscriber(keys.wheel_cmd, self._on_cmd))
            declared.append(session.declare_queryable(keys.status, self._queue_query(_STATUS)))
            declared.append(session.declare_queryable(keys.reset, self._queue_query(_RESET)))
            declared.append(session.liveliness().declare_subscriber(keys.alive_controller, self._on_controller_token, history=True))
            if self.options.mode == "lockstep":
                declared.append(session.declare_queryable(keys.step, self._queue_query(_STEP)))
            token = session.liveliness().declare_token(keys.alive_plant)
            declared.append(token)
            where = zenoh_log.endpoint_summary(self.options.zenoh_config, [endpoint(self.options.port, self.options.host)])
            log.info("plant %r ready (%s, %s, seed %d) on %s", self.options.robot, self.options.mode, self.options.geometry, self.options.seed, where)
            realtime = self.options.mode == "realtime"
            if realtime:  # the model's clock starts now, not when the session began opening
                self.plant = build_plant(self.options, t0=time.monotonic())
            while not self._stopping():
                self._wake.clear()
                self._drain()
                if realtime:
                    self._advance(time.monotonic())
                    self._wait(self.plant.next_event_time())
                else:
                    self._wait(None)
            log.info("stopping (%s)", self.stop_reason)
        finally:
            for obj in reversed(declared):  # the token first
                try:
                    obj.undeclare()
                except Exception as exc:  # noqa: BLE001
                    log.debug("undeclare failed: %s", exc)
            self._inbox.clear()

    def final_status(self) -> dict[str, Any]:
        """The status with the raw applied delays of both directions (s), for ``status_out``."""
        st = self._status(publish=False)
        st["stop_reason"] = self.stop_reason
        st["delays"] = {"cmd": list(self.plant.cmd_queue.delays), "odom": list(self.plant.odom_queue.delays)}
        return st


def write_status(path: Path, status: dict[str, Any]) -> Path:
    """Write ``status`` as JSON by ``snpid.protocol.outputs``' rule; if that fails, to a fallback file.

    Returns where it is; raises OutputError (one line, naming the fallback file) when not at ``path``.
    """
    text = json.dumps(status, indent=1, allow_nan=False, default=str) + "\n"
    kept, problem = write_or_keep(path, text, what="--status-out")
    if problem:
        raise OutputError(problem)
    return kept


def run_plant(options: PlantOptions, stop_event: threading.Event | None = None) -> int:
    """Run a plant until SIGINT/SIGTERM (main thread) or ``stop_event``; return the exit code.

    0 after a clean stop, 1 if the Zenoh session could not be opened or the loop failed, 3 if the status could not be written.
    """
    node = PlantNode(options, stop_event)
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum: int, _frame: Any) -> None:
            node.request_stop(f"{signal.Signals(signum).name} received")

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    code = 0
    try:
        try:
            import zenoh

            session = zenoh.open(options.session_config().to_zenoh())
        except Exception as exc:  # noqa: BLE001 - a bad config or a taken port: one clear line
            log.error("cannot open the Zenoh session (%s): %s", options.zenoh_config or endpoint(options.port, options.host), exc)
            return 1
        try:
            node.serve(session)
        except Exception:  # noqa: BLE001
            log.exception("plant loop failed")
            code = 1
        finally:
            if options.status_out is not None:
                try:
                    write_status(options.status_out, node.final_status())
                except OSError as exc:  # not written where asked (kept in a fallback file if possible, which the line names)
                    log.error("status not written: %s", exc)
                    code = 3
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


# ----------------------------------------------------------------------------- command line
@with_options(session=PLANT_SESSION_OPTIONS, plant=PLANT_OPTIONS, process=PLANT_PROCESS_OPTIONS)
def plant_command(*, session: dict[str, Any], plant: dict[str, Any], process: dict[str, Any]) -> None:
    """Run the emulated youBot base: wheel commands in, odometry out, over Zenoh.

    Listens on tcp/HOST:PORT (loopback by default; --zenoh-config replaces the whole session configuration), takes wheel commands on snpid/ROBOT/base/wheel_cmd with the driver's limits and command watchdog, publishes odometry on snpid/ROBOT/base/odometry, answers the status and reset queries, and injects the network impairment into both directions. In lockstep mode the plant owns simulated time: only sim/step queries advance it.

    Durations take a unit (50ms, 0.2s, 250us); a bare number is milliseconds.

    Exit codes: 0 after SIGINT/SIGTERM, 1 if the Zenoh session cannot be opened, 2 bad arguments (a --status-out that cannot be written too: nothing starts), 3 the status could not be written to --status-out (it is kept in a fallback file the log names).
    """
    options = parse_values(session, plant, process)
    logging.basicConfig(level=options.log_level.upper(), stream=sys.stderr, format="%(asctime)s plant[%(process)d] %(levelname)s %(message)s")
    zenoh_log.install(options.zenoh_config)  # RUST_LOG, and Zenoh's refusals and denials counted (issue 18)
    raise SystemExit(run_plant(options))


def parse_values(session: dict[str, Any], plant: dict[str, Any], process: dict[str, Any]) -> PlantOptions:
    """The plant command's values as :class:`PlantOptions`; a bad combination is a :class:`UsageError`."""
    try:
        return plant_options(plant, **session, **process)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _app(prog: str) -> Any:
    import typer

    app = typer.Typer(name=prog, add_completion=False, pretty_exceptions_enable=False)
    app.command()(plant_command)
    return app


def parse_args(argv: list[str]) -> PlantOptions:
    """The options ``python -m snpid.plant_sim ARGV`` would run with (nothing is started); UsageError when bad."""
    command = _command()
    try:
        ctx = command.make_context("plant", list(argv))
    except Exception as exc:  # typer's usage errors
        if not hasattr(exc, "format_message"):
            raise
        raise UsageError(one_line(exc)) from None
    p = ctx.params
    return parse_values(*({o.name: p[o.name] for o in table} for table in (PLANT_SESSION_OPTIONS, PLANT_OPTIONS, PLANT_PROCESS_OPTIONS)))


def _command() -> Any:
    import typer

    return typer.main.get_command(_app("plant"))


def main(argv: list[str] | None = None, prog: str = "python -m snpid.plant_sim") -> int:
    """``python -m snpid.plant_sim`` (``snpid plant``): one-line usage errors with exit code 2, else run."""
    return run_cli(_app(prog), prog=prog, args=argv)
