"""The plant links over Zenoh: everything the controller knows of a plant on the other side.

A link owns its session's declarations, the decoding of what arrives (a bad payload is counted
by its error code and logged, rate-limited, never passed on), and the plant's liveness: it
watches the plant's liveliness token and raises :class:`~snpid.service.driver.PlantLost` from
``read``/``write`` when the token drops or the plant falls silent or stops answering. The driver
(``snpid.service.driver.drive``) and the node never judge the plant themselves.

:class:`RealtimeZenohLink`
    The odometry subscriber's callback only appends ``(payload, time.monotonic())`` to a
    bounded inbox; ``read`` drains and decodes it; ``write`` publishes the command
    (congestion control DROP, express: the newest command matters, not a backlog).
:class:`LockstepZenohLink`
    :class:`~snpid.service.driver.LockstepLink` over one ``sim/step`` query per tick: the same
    schedule as the in-process harness, so the same trajectory.

Both declare the controller's liveliness token ``snpid/<robot>/alive/controller`` (the plant
counts controller sessions by it) and watch ``snpid/<robot>/alive/plant``. Identity checks on
the wire (which plant, which controller is in charge) belong here too: the link is where every
message from the plant enters.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any, Callable

import zenoh

from snpid.protocol import messages as msg
from snpid.protocol.keys import Keys
from snpid.protocol.ratelimit import RateLimitedLog
from snpid.protocol.session import wait_for_subscriber
from snpid.service.driver import LockstepLink, PlantLost, Received, StartupTimeout

log = logging.getLogger("snpid.controller")

INBOX = 1024  # odometry messages held between two ticks (20 per tick at 20 Hz and 400 Hz odometry)


class ZenohLink:
    """What both Zenoh links share: the liveliness of both sides, the status query, the declarations.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
        The robot's key expressions.
    where : str or callable
        Where the plant is, for messages (``snpid/youbot at tcp/127.0.0.1:7447``); a callable is
        asked when a message needs it (the endpoints dialled and what became of them).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, *, where: str | Callable[[], str]) -> None:
        self.session = session
        self.keys = keys
        self.where = where
        self.rejected: dict[str, int] = {code: 0 for code in msg.ERROR_CODES}
        self._badlog = RateLimitedLog(log)
        self._alive = threading.Event()
        self._gone = threading.Event()
        self._declared: list[Any] = []
        self.t0 = 0.0

    # ---------------------------------------------------------------- set-up (main thread)
    def open(self) -> "ZenohLink":
        """Declare our liveliness token and watch the plant's (``history``: a plant already up is seen)."""
        self._declared.append(self.session.liveliness().declare_token(self.keys.alive_controller))
        self._declared.append(self.session.liveliness().declare_subscriber(self.keys.alive_plant, self._on_plant_token, history=True))
        return self

    def ready(self) -> bool:
        """The plant can be driven: its token is up (and, in real time, odometry has arrived)."""
        return self._alive.is_set()

    def connect(self, timeout: float, should_stop: Callable[[], bool]) -> None:
        """Wait up to ``timeout`` s until :meth:`ready` (or ``should_stop``); StartupTimeout otherwise."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if should_stop() or self.ready():
                return
            time.sleep(0.01)
        if not self._alive.is_set():
            raise StartupTimeout(f"no plant found ({self.describe()}): liveliness token {self.keys.alive_plant} not seen within {timeout:g} s")
        raise StartupTimeout(f"plant {self.describe()} is alive but sent no odometry within {timeout:g} s")

    def describe(self) -> str:
        """Where the plant is, for a message."""
        return self.where() if callable(self.where) else self.where

    def start(self, t0: float) -> None:
        self.t0 = t0

    # ---------------------------------------------------------------- liveness
    def _on_plant_token(self, sample: zenoh.Sample) -> None:  # a Zenoh thread: no blocking, no Zenoh calls
        if sample.kind == zenoh.SampleKind.PUT:
            self._alive.set()
            self._gone.clear()
        elif self._alive.is_set():
            self._gone.set()

    def check_alive(self, when: str) -> None:
        """PlantLost if the plant's liveliness token has dropped (``when``: for the message)."""
        if self._gone.is_set():
            raise PlantLost(f"plant lost: liveliness token {self.keys.alive_plant} dropped at {when}")

    def _reject(self, what: str, err: msg.MessageError) -> None:
        self.rejected[err.code] = self.rejected.get(err.code, 0) + 1
        self._badlog(f"{what}:{err.code}", f"rejected {what} ({err.code}): {err}")

    # ---------------------------------------------------------------- the end
    def status(self, timeout: float = 1.0) -> dict[str, Any] | None:
        """The plant's status map, or None (logged) if it does not answer well."""
        key = self.keys.status
        try:
            for reply in self.session.get(key, timeout=timeout):
                if reply.ok is not None:
                    return msg.decode_map(reply.ok.payload.to_bytes(), expected_type="status")
                log.warning("plant answered %s with an error: %s", key, reply.err.payload.to_bytes().decode(errors="replace"))
        except (msg.MessageError, zenoh.ZError) as exc:
            log.warning("query %s failed: %s", key, exc)
        return None

    def halt(self) -> None:
        """Stop the wheels now, if this link can (rather than waiting for the plant's watchdog)."""

    def close(self) -> None:
        """Undeclare everything, the newest first (our token last)."""
        while self._declared:
            entity = self._declared.pop()
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass


class RealtimeZenohLink(ZenohLink):
    """A plant in real time: odometry from a subscriber's inbox, commands to a publisher.

    The plant is lost when its token drops, or when no odometry has been received for
    ``stale_after + plant_timeout`` seconds (from ``stale_after`` the loop already commands
    zero; ``plant_timeout`` more and the run stops).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, *, where: str, plant_timeout: float, stale_after: float, inbox: int = INBOX) -> None:
        super().__init__(session, keys, where=where)
        self.plant_timeout = plant_timeout
        self.silence = stale_after + plant_timeout
        self._inbox: deque[tuple[bytes, float]] = deque(maxlen=inbox)
        self._publisher: Any = None
        self._last_rx: float | None = None
        self._last_seq = -1

    def open(self) -> "RealtimeZenohLink":
        super().open()
        self._declared.append(self.session.declare_subscriber(self.keys.odometry, self._on_odometry))
        self._publisher = self.session.declare_publisher(self.keys.wheel_cmd, congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._declared.append(self._publisher)
        return self

    def connect(self, timeout: float, should_stop: Callable[[], bool]) -> None:
        """As :meth:`ZenohLink.connect`, then: our commands have a taker (issue 18).

        A plant declares its command subscriber before its liveliness token, so once the token
        is seen the subscriber is known, unless the plant's access control refused to declare it
        to this session (a certificate allowed to watch, not to command): then every command
        would be dropped unseen and the run would look fine.
        """
        deadline = time.monotonic() + timeout
        super().connect(timeout, should_stop)
        if not should_stop() and not wait_for_subscriber(self._publisher, max(1.0, deadline - time.monotonic())):
            raise StartupTimeout(f"plant found, but nothing takes our commands: no subscriber of {self.keys.wheel_cmd} is declared to this session (does the plant's access control let this certificate only watch?)")

    def _on_odometry(self, sample: zenoh.Sample) -> None:  # a Zenoh thread: store and return
        self._inbox.append((sample.payload.to_bytes(), time.monotonic()))

    def ready(self) -> bool:
        return self._alive.is_set() and bool(self._inbox)

    def read(self, now: float) -> Received:
        self.check_alive(f"t = {now - self.t0:.2f} s")
        odometry: list[msg.Odometry] = []
        received: list[float] = []
        inbox = self._inbox
        while inbox:
            payload, t_rx = inbox.popleft()
            try:
                odometry.append(msg.decode_odometry(payload))
            except msg.MessageError as err:
                self._reject("odometry", err)
                continue
            received.append(t_rx)
            self._last_rx = t_rx
        last = self._last_rx
        if last is not None and now - last > self.silence:
            raise PlantLost(f"plant lost: no odometry for {now - last:.2f} s (plant timeout {self.plant_timeout:g} s) at t = {now - self.t0:.2f} s")
        return odometry, received

    def write(self, command: msg.WheelCommand, until: float) -> None:
        self._publisher.put(msg.encode(command))
        self._last_seq = command.seq

    def halt(self) -> None:
        if self._publisher is not None:
            self._publisher.put(msg.encode(msg.WheelCommand(seq=self._last_seq + 1, sent=time.monotonic(), wheels=(0.0, 0.0, 0.0, 0.0))))

    def close(self) -> None:
        """Undeclare, then count the bad payloads that came after the last tick: nothing received goes unrecorded."""
        super().close()
        while self._inbox:
            payload, _t_rx = self._inbox.popleft()
            try:
                msg.decode_odometry(payload)
            except msg.MessageError as err:
                self._reject("odometry", err)


class LockstepZenohLink(LockstepLink, ZenohLink):
    """A plant in lockstep: one ``sim/step`` query per tick carries the command and returns the odometry.

    The plant is lost when its token drops, when it does not answer a step within ``timeout``
    seconds, when it refuses one, or when it answers another step than the one asked.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, *, where: str, timeout: float) -> None:
        ZenohLink.__init__(self, session, keys, where=where)
        LockstepLink.__init__(self, self._step_over_zenoh)
        self.timeout = timeout
        self._querier: Any = None

    def open(self) -> "LockstepZenohLink":
        ZenohLink.open(self)
        self._querier = self.session.declare_querier(self.keys.step, timeout=self.timeout)
        self._declared.append(self._querier)
        return self

    def _step_over_zenoh(self, request: msg.StepRequest) -> msg.StepReply:
        self.check_alive(f"simulated t = {request.t:.2f} s")
        for reply in self._querier.get(payload=msg.encode(request)):
            if reply.ok is not None:
                try:
                    answer = msg.decode_step_reply(reply.ok.payload.to_bytes())
                except msg.MessageError as err:
                    self._reject("step reply", err)
                    raise PlantLost(f"plant answered step {request.seq} with a bad reply ({err.code}): {err}") from None
                if answer.seq != request.seq:
                    raise PlantLost(f"lockstep out of order: sent step {request.seq}, plant answered {answer.seq}")
                return answer
            raise PlantLost(f"plant refused step {request.seq}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        raise PlantLost(f"plant lost: no reply to lockstep step {request.seq} within {self.timeout:g} s")
