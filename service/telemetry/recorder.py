"""The recorder: one thread owns the Rerun recording; the control loop only puts on a queue.

``log_tick``/``log_event``/``log_batch``/``log_plot`` put a message on a
:class:`queue.SimpleQueue` (implemented in C, reentrant: safe from a signal handler, which a
``queue.Queue`` is not); the telemetry thread opens the sinks (spawning a viewer can take
seconds) and logs, row by row while it keeps up and column-wise (``rr.send_columns``) when it has
fallen behind or for a batch. See the package docstring for the design.
"""

from __future__ import annotations

import atexit
import math
import os
import queue
import stat
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from snpid.protocol.session import free_port
from snpid.service.records import TickRecord
from snpid.service.telemetry.blueprint import default_blueprint
from snpid.service.telemetry.meta import RunMeta
from snpid.service.telemetry.rows import LIMIT_COLOR, REF_COLOR, WHEEL_COLORS, RowBuilder, safe_name, series_style
from snpid.service.telemetry.sinks import DEFAULT_GRPC_URL, RerunSink, TelemetryOptions, default_rrd, grpc_reachable, recording_path, rerun_executable, resolve_sink


@dataclass(slots=True)
class TelemetrySummary:
    """What :meth:`Telemetry.close` reports."""

    ticks_logged: int = 0
    ticks_dropped: int = 0
    events: int = 0
    batches: int = 0
    rrd: Path | None = None
    stream: str | None = None
    url: str | None = None
    errors: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def describe(self) -> str:
        s = f"telemetry: {self.ticks_logged} ticks logged, {self.ticks_dropped} dropped, {self.events} events"
        if self.rrd is not None:
            s += f"; recording {self.rrd} (open with `snpid view {self.rrd}`)"
        for n in self.notes:
            s += f"\ntelemetry: note: {n}"
        for e in self.errors:
            s += f"\ntelemetry: error: {e}"
        return s


_STOP = object()
_LEVELS = {
    "critical": "CRITICAL", "fatal": "CRITICAL", "error": "ERROR", "err": "ERROR",
    "warn": "WARN", "warning": "WARN", "info": "INFO", "debug": "DEBUG", "trace": "TRACE",
}


class Telemetry:
    """The control loop's handle on telemetry. All methods are cheap and never block on Rerun.

    Call :meth:`start` once, then :meth:`log_tick` per tick (or :meth:`log_batch`),
    :meth:`log_event` for events, and :meth:`close` at the end (idempotent; also run at
    interpreter exit). Not started or mode off without ``rrd``: every call is a no-op.
    """

    def __init__(self, options: TelemetryOptions | None = None) -> None:
        self.options = options or TelemetryOptions(mode="off")
        self.sink: RerunSink | None = None
        self.meta: RunMeta | None = None
        self._active = False
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._cap = self.options.queue_size
        self._thread: threading.Thread | None = None
        self._closing = False
        self._summary: TelemetrySummary | None = None
        self.dropped = 0
        self._stats = TelemetrySummary()
        self._rec: Any = None  # the recording (a _Fanout when it goes live and to a file)
        self._streams: list["_Stream"] = []
        self._wall_offset = time.time() - time.monotonic()
        self._last_index: tuple[int, float, float | None] = (0, 0.0, None)
        self._ready = threading.Event()
        self._batch_slots = threading.Semaphore(self.options.pending_batches)

    # ---- lifecycle -----------------------------------------------------------------
    def start(self, meta: RunMeta | Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None) -> RerunSink:
        """Resolve the sinks and start the telemetry thread; returns where data goes.

        Returns immediately: opening the sinks (spawning a viewer) happens on the thread.
        """
        if self.sink is not None:
            return self.sink
        self.meta = RunMeta.coerce(meta)
        self.sink = resolve_sink(self.options, env)
        if self.sink.stream == "connect" and not grpc_reachable(self.sink.url or DEFAULT_GRPC_URL, self.options.connect_timeout):
            self.sink.notes.append(f"nothing listens at {self.sink.url}: not streaming, saving a file instead")
            self.sink.stream = None
            if self.sink.rrd is None:
                self.sink.rrd = default_rrd(self.options)
        if self.sink.stream in ("spawn", "serve") and self.sink.port is None:
            self.sink.port = free_port()
        if self.sink.rrd is not None:  # never announce a file that cannot be written (OutputError for --rrd)
            explicit = self.options.rrd is not None and Path(self.options.rrd) == self.sink.rrd
            self.sink.rrd, note = recording_path(self.sink.rrd, explicit)
            if note:
                self.sink.notes.append(note)
        if self.sink.stream == "spawn":
            self.sink.url = f"rerun+http://127.0.0.1:{self.sink.port}/proxy"
        elif self.sink.stream == "serve":
            host = "127.0.0.1" if self.options.bind in ("0.0.0.0", "::", "") else self.options.bind
            self.sink.url = f"rerun+http://{host}:{self.sink.port}/proxy"
        if self.sink.rrd is not None:
            self.sink.rrd.parent.mkdir(parents=True, exist_ok=True)
        if not self.sink.enabled:
            return self.sink
        self._active = True
        self._thread = threading.Thread(target=self._run, name="snpid-telemetry", daemon=True)
        self._thread.start()
        atexit.register(self.close)
        if self.options.announce:
            print(self.sink.describe(), file=sys.stderr)
        return self.sink

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Block until the sinks are open (the thread has spawned/connected); for tests/tools."""
        return self._ready.wait(timeout) if self._active else True

    def close(self, timeout: float | None = None) -> TelemetrySummary:
        """Flush everything and close the recording (the .rrd gets its footer).

        Idempotent. Safe from a signal handler: it only puts on a reentrant queue and
        joins the thread. Waits at most ``timeout`` (default ``close_timeout``) seconds.
        """
        if self._summary is not None and (self._thread is None or not self._thread.is_alive()):
            return self._summary
        if not self._active:
            self._summary = TelemetrySummary(stream=None, notes=list(self.sink.notes) if self.sink else [])
            return self._summary
        if not self._closing:
            self._closing = True
            self._q.put(_STOP)
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(self.options.close_timeout if timeout is None else timeout)
        st = self._stats
        summary = TelemetrySummary(
            ticks_logged=st.ticks_logged,
            ticks_dropped=self.dropped,
            events=st.events,
            batches=st.batches,
            rrd=self.sink.rrd if self.sink else None,
            stream=self.sink.stream if self.sink else None,
            url=self.sink.url if self.sink else None,
            errors=list(st.errors),
            notes=list(self.sink.notes) if self.sink else [],
        )
        if th is not None and th.is_alive():
            summary.errors.append("telemetry thread still busy after the close timeout: the recording may be incomplete")
            _let_the_process_exit()
        else:
            if summary.rrd is not None and not summary.errors and not _written(summary.rrd):
                summary.errors.append(f"the recording {summary.rrd} was not written")
            try:
                atexit.unregister(self.close)
            except Exception:  # pragma: no cover
                pass
        self._summary = summary
        return summary

    def __enter__(self) -> "Telemetry":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- the control loop's calls ---------------------------------------------------
    def log_tick(self, record: TickRecord) -> None:
        """Queue one tick (non-blocking, ~1 µs). Dropped and counted when the queue is full."""
        if not self._active or self._closing:
            return
        if self._q.qsize() >= self._cap:
            self.dropped += 1
            return
        self._q.put(record)

    def log_event(self, level: str, text: str, t: float | None = None) -> None:
        """Queue a text event (never dropped). ``t``: control time; default the last tick's."""
        if not self._active or self._closing:
            return
        self._q.put(("event", level, str(text), t, time.time()))

    def log_batch(self, records: Sequence[TickRecord], wait: bool = False) -> None:
        """Queue many ticks at once, sent column-wise with ``rr.send_columns`` (never dropped).

        ``wait``: first wait while ``pending_batches`` waited-for batches are still queued, so a
        producer faster than Rerun (an in-process run) is held back instead of filling memory.
        Not from a signal handler.
        """
        if not self._active or self._closing or not records:
            return
        if wait:
            while not self._batch_slots.acquire(timeout=0.5):
                if self._thread is None or not self._thread.is_alive():  # nobody drains: do not hang the run
                    wait = False
                    break
        self._q.put(("batch", list(records), wait))

    def log_plot(self, name: str, image: bytes | str | Path, *, t: float | None = None, media_type: str | None = None) -> None:
        """Log a figure (PNG/JPEG bytes or a path) as ``plots/<name>``; static unless ``t`` is given."""
        if not self._active or self._closing:
            return
        if isinstance(image, (str, Path)):
            data = Path(image).read_bytes()
            media_type = media_type or ("image/jpeg" if str(image).lower().endswith((".jpg", ".jpeg")) else "image/png")
        else:
            data = bytes(image)
        self._q.put(("plot", safe_name(name), data, media_type or "image/png", t))

    # ---- the telemetry thread -------------------------------------------------------
    def _run(self) -> None:
        import rerun as rr

        st = self._stats
        try:
            self._open(rr)
        except Exception as exc:  # keep draining so callers never notice
            st.errors.append(f"opening the recording failed: {exc!r}")
            self._rec = None
            self._streams = []
        finally:
            self._ready.set()
        builder = RowBuilder(self.meta or RunMeta(), self.options.wheel_arrow_scale)
        styled: set[str] = set()
        reported_drops = 0
        last_drop_report = 0.0
        streams = self._streams

        def flush(stream: "_Stream") -> None:
            ticks, stream.pending, stream.since = stream.pending, [], None
            if not ticks:
                return
            try:
                self._send_columns(rr, stream.rec, ticks)
                if stream.counts:
                    st.ticks_logged += len(ticks)
            except Exception as exc:
                if len(st.errors) < 20:
                    st.errors.append(f"logging failed: {exc!r}")

        def flush_due(now: float, everything: bool = False) -> None:
            for stream in streams:
                if stream.pending and (everything or len(stream.pending) >= stream.max_ticks or now - stream.since >= stream.max_age):  # type: ignore[operator]
                    flush(stream)

        def timeout(now: float) -> float | None:
            due = [stream.since + stream.max_age - now for stream in streams if stream.since is not None]
            return max(0.0, min(due)) if due else None

        while True:
            try:
                msg = self._q.get(timeout=timeout(time.monotonic()))
            except queue.Empty:  # a chunk waited long enough: send it
                flush_due(time.monotonic())
                continue
            if isinstance(msg, TickRecord):
                if self._rec is not None:
                    prepared = self._prepare(rr, builder, msg, styled)
                    now = time.monotonic()
                    for stream in streams:
                        if stream.since is None:
                            stream.since = now
                        stream.pending.append(prepared)
                    flush_due(now)
            else:
                if msg is _STOP:
                    flush_due(0.0, everything=True)
                    break
                try:
                    if msg[0] == "batch":
                        try:
                            if self._rec is not None:
                                flush_due(0.0, everything=True)  # the ticks before it first: chunks stay sorted
                                ticks = [self._prepare(rr, builder, r, styled) for r in msg[1]]
                                for stream in streams:
                                    self._send_columns(rr, stream.rec, ticks)
                                st.ticks_logged += len(msg[1])
                                st.batches += 1
                        finally:
                            if msg[2]:
                                self._batch_slots.release()
                    elif msg[0] == "event":
                        _, level, text, t, wall = msg
                        if self._rec is not None:
                            self._log_event(rr, level, text, t, wall)
                            st.events += 1
                    elif msg[0] == "plot":
                        _, name, data, media_type, t = msg
                        if self._rec is not None:
                            self._set_index(self._last_index[0], self._last_index[1] if t is None else t, None)
                            self._rec.log(f"plots/{name}", rr.EncodedImage(contents=data, media_type=media_type), static=t is None)
                except Exception as exc:
                    if len(st.errors) < 20:
                        st.errors.append(f"logging failed: {exc!r}")
            # drops: say so, at most once a second
            d = self.dropped
            now = time.monotonic()
            if d != reported_drops and now - last_drop_report > 1.0 and self._rec is not None:
                try:
                    self._report_drops(rr, d)
                except Exception as exc:  # pragma: no cover
                    st.errors.append(f"logging failed: {exc!r}")
                reported_drops, last_drop_report = d, now
        # closing: final drop report, flush, footer
        if self._rec is not None:
            try:
                d = self.dropped
                if d != reported_drops:
                    self._report_drops(rr, d)
                text = f"telemetry closed: {st.ticks_logged} ticks logged, {d} dropped"
                self._log_event(rr, "WARN" if d else "INFO", text, None, time.time())
                st.events += 1
                self._rec.flush(timeout_sec=10.0)
            except Exception as exc:
                st.errors.append(f"flush failed: {exc!r}")
            try:
                self._rec.disconnect()
            except Exception as exc:  # pragma: no cover
                st.errors.append(f"closing the recording failed: {exc!r}")

    def _open(self, rr: Any) -> None:
        opts, sink, meta = self.options, self.sink, self.meta or RunMeta()
        assert sink is not None
        rec = rr.RecordingStream(opts.application_id, recording_id=opts.recording_id)
        sinks: list[Any] = []  # the live ones
        if sink.stream == "spawn":
            kwargs = dict(port=int(sink.port or 9876), hide_welcome_screen=True, executable_path=rerun_executable())
            try:
                try:  # the private helper returns the viewer's pid; rr.spawn does the same but drops it
                    from rerun._spawn import _spawn_viewer
                except ImportError:  # pragma: no cover
                    rr.spawn(connect=False, recording=rec, **kwargs)
                else:
                    sink.viewer_pid = _spawn_viewer(**kwargs)  # type: ignore[arg-type]
                sinks.append(rr.GrpcSink(sink.url))
            except Exception as exc:  # no viewer: keep the data in a file
                sink.notes.append(f"spawning the viewer failed ({exc}); saving a file instead")
                sink.stream = None
                if sink.rrd is None:
                    sink.rrd, note = recording_path(default_rrd(opts), explicit=False)
                    sink.notes += [note] if note else []
                    sink.rrd.parent.mkdir(parents=True, exist_ok=True)
        elif sink.stream == "connect":
            sinks.append(rr.GrpcSink(sink.url))
        elif sink.stream == "serve":
            sinks.append(rr.GrpcServerSink(bind_ip=opts.bind, port=int(sink.port or 9876)))
        bp = None
        if opts.blueprint:
            try:
                bp = default_blueprint(meta)
            except Exception as exc:  # a broken layout must not cost the data
                self._stats.errors.append(f"building the blueprint failed: {exc!r}")
        # A live sink and a file get a stream each, of the same recording: a viewer wants small
        # chunks soon, a file few large ones (a chunk costs ~1.5 KB of schema whatever its rows).
        streams: list[_Stream] = []
        if sinks:
            streams.append(_Stream(rec, sinks, opts.live_flush, 4096))
        if sink.rrd is not None:
            file_rec = rec if not sinks else rr.RecordingStream(opts.application_id, recording_id=rec.get_recording_id())
            streams.append(_Stream(file_rec, [rr.FileSink(str(sink.rrd))], opts.file_chunk_seconds, opts.file_chunk_ticks))
        if not streams:
            raise RuntimeError("no sink to record to")
        streams[-1].counts = True  # ticks_logged: what reached the last stream (the file, else the viewer)
        for stream in streams:
            stream.rec.set_log_time_enabled(False)
            stream.rec.set_log_tick_enabled(False)
            # The blueprint goes after the sinks, as the default: Rerun 0.41's set_sinks(default_blueprint=...)
            # onto a FileSink whose disk fills while it writes blocks for ever (measured on a 12 KiB tmpfs, 4 of 5).
            stream.rec.set_sinks(*stream.sinks)
            if bp is not None:
                stream.rec.send_blueprint(bp, make_active=False, make_default=True)
        self._streams = streams
        self._rec = streams[0].rec if len(streams) == 1 else _Fanout([stream.rec for stream in streams])
        name = opts.recording_name or " ".join(p for p in (meta.scenario, meta.controller) if p) or "snpid run"
        rec.send_recording_name(name)
        self._log_meta(rr, meta)

    def _log_meta(self, rr: Any, meta: RunMeta) -> None:
        rec = self._rec
        limits = meta.axis_limits()
        props = {
            "scenario": meta.scenario,
            "controller": meta.controller,
            "u_limit_x": limits[0] if limits[0] is not None else math.nan,
            "u_limit_y": limits[1] if limits[1] is not None else math.nan,
            "u_limit_theta": limits[2] if limits[2] is not None else math.nan,
            "wheel_limit": float(meta.wheel_limit),
            "half_length": meta.half_length,
            "half_width": meta.half_width,
            "wheel_radius": meta.wheel_radius,
        }
        if meta.dt is not None:
            props["dt"] = float(meta.dt)
        rec.send_property("snpid", rr.AnyValues(**props))
        lines = [f"# {meta.scenario or 'snpid run'} — {meta.controller or '?'}", ""]
        lines += [f"- **{k}**: {v}" for k, v in props.items() if k not in ("scenario", "controller")]
        lines += [f"- **{k}**: {v}" for k, v in meta.extra.items()]
        rec.log("run", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
        # Rerun's 2D views have y down (image convention): mirror the world so y points up.
        rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        path = meta.path_xy()
        if path is not None:
            rec.log("world/reference/path", rr.LineStrips2D([path], colors=[REF_COLOR], radii=[0.006]), static=True)
        rec.log("world/reference/point", rr.Points2D.from_fields(colors=[REF_COLOR], radii=[0.025]), static=True)
        rec.log("world/reference/trail", rr.LineStrips2D.from_fields(colors=[REF_COLOR], radii=[0.006]), static=True)
        rec.log("world/robot/path", rr.LineStrips2D.from_fields(colors=[(80, 120, 230)], radii=[0.008]), static=True)
        rec.log("world/robot/body", rr.LineStrips2D.from_fields(colors=[(230, 230, 230)], radii=[0.006]), static=True)
        rec.log("world/robot/heading", rr.Arrows2D.from_fields(colors=[(230, 85, 60)], radii=[0.012]), static=True)
        rec.log("world/robot/wheels", rr.Arrows2D.from_fields(colors=WHEEL_COLORS, radii=[0.008]), static=True)
        rec.log("timing/telemetry_dropped", rr.SeriesLines(names=["telemetry drops"], colors=[LIMIT_COLOR]), static=True)
        self._set_index(0, 0.0, time.time())
        rec.log("events", rr.TextLog(f"start: scenario={meta.scenario!r} controller={meta.controller!r}", level="INFO"))
        self._stats.events += 1

    def _set_index(self, step: int, t: float, wall_epoch: float | None) -> None:
        rec = self._rec
        rec.reset_time()
        rec.set_time("step", sequence=int(step))
        rec.set_time("sim_time", duration=float(t))
        if wall_epoch is not None:
            rec.set_time("wall_time", timestamp=float(wall_epoch))

    def _style(self, rr: Any, entity: str, kind: str, payload: Any, styled: set[str]) -> None:
        styled.add(entity)
        if kind != "scalars":
            return
        style = series_style(entity, len(payload), self.meta or RunMeta())
        if style is not None:
            names, colors, widths = style
            self._rec.log(entity, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)

    def _prepare(self, rr: Any, builder: RowBuilder, r: TickRecord, styled: set[str]) -> "_Tick":
        """A tick as its index and rows, built once whichever streams it goes to (the builder keeps state)."""
        wall = None if r.wall is None else r.wall + self._wall_offset
        rows = builder.rows(r)
        for entity, kind, payload in rows:
            if entity not in styled:
                self._style(rr, entity, kind, payload, styled)
        self._last_index = (r.step, r.t, wall)
        return (int(r.step), float(r.t), wall, rows)

    def _send_columns(self, rr: Any, rec: Any, ticks: Sequence["_Tick"]) -> None:
        """The ticks as one chunk per entity (two if some ticks have a wall time and some not)."""
        import numpy as np

        groups: dict[str, tuple[str, list[int], list[Any]]] = {}
        for i, (_, _, _, rows) in enumerate(ticks):
            for entity, kind, payload in rows:
                g = groups.get(entity)
                if g is None:
                    g = groups[entity] = (kind, [], [])
                g[1].append(i)
                g[2].append(payload)
        step_a = np.asarray([tk[0] for tk in ticks], dtype=np.int64)
        time_a = np.asarray([tk[1] for tk in ticks], dtype=np.float64)
        walls = [tk[2] for tk in ticks]
        for entity, (kind, idx, payloads) in groups.items():
            # rows with and without a wall time go in separate calls (an index column is dense)
            with_wall = [j for j, i in enumerate(idx) if walls[i] is not None]
            parts = [with_wall, [j for j, i in enumerate(idx) if walls[i] is None]] if with_wall and len(with_wall) < len(idx) else [list(range(len(idx)))]
            for part in parts:
                if not part:
                    continue
                rows = [idx[j] for j in part]
                pl = [payloads[j] for j in part]
                indexes = [
                    rr.TimeColumn("step", sequence=step_a[rows]),
                    rr.TimeColumn("sim_time", duration=time_a[rows]),
                ]
                if walls[rows[0]] is not None:
                    indexes.append(rr.TimeColumn("wall_time", timestamp=np.asarray([walls[i] for i in rows], dtype=np.float64)))
                rec.send_columns(entity, indexes=indexes, columns=_columns(rr, np, kind, pl))

    def _log_event(self, rr: Any, level: str, text: str, t: float | None, wall: float) -> None:
        step, last_t, _ = self._last_index
        self._set_index(step, last_t if t is None else t, wall)
        lvl = _LEVELS.get(str(level).lower(), str(level).upper())
        self._rec.log("events", rr.TextLog(text, level=lvl))

    def _report_drops(self, rr: Any, dropped: int) -> None:
        step, t, wall = self._last_index
        self._set_index(step, t, wall)
        self._rec.log("timing/telemetry_dropped", rr.Scalars([float(dropped)]))
        self._log_event(rr, "WARN", f"telemetry fell behind: {dropped} tick records dropped so far (queue full)", None, time.time())
        self._stats.events += 1


_Tick = tuple  # (step, t, wall epoch or None, rows): a tick ready to send


class _Stream:
    """One RecordingStream, its sinks, and the ticks waiting to be its next chunk."""

    __slots__ = ("rec", "sinks", "max_age", "max_ticks", "pending", "since", "counts")

    def __init__(self, rec: Any, sinks: list[Any], max_age: float, max_ticks: int) -> None:
        self.rec = rec
        self.sinks = sinks
        self.max_age = max_age  # s: send the pending ticks once the oldest waited this long
        self.max_ticks = max_ticks
        self.pending: list[_Tick] = []
        self.since: float | None = None  # when the oldest pending tick arrived (monotonic)
        self.counts = False


class _Fanout:
    """Every call made on it is made on each stream (one recording, live and in a file)."""

    def __init__(self, recs: list[Any]) -> None:
        self._recs = recs

    def __getattr__(self, name: str) -> Any:
        methods = [getattr(rec, name) for rec in self._recs]

        def call(*args: Any, **kwargs: Any) -> Any:
            out = None
            for m in methods:
                out = m(*args, **kwargs)
            return out

        return call


class TickBatcher:
    """An ``on_tick`` for runs faster than real time: ticks to telemetry in batches of ``size``.

    Each batch goes with ``log_batch(..., wait=True)``: nothing is dropped (``log_tick`` drops
    when the thread falls behind) and nothing piles up (the run waits while the thread is a few
    batches behind), so an in-process run of any length records every tick in bounded memory.
    Call :meth:`flush` at the end.
    """

    def __init__(self, telemetry: "Telemetry", size: int = 512) -> None:
        self.telemetry = telemetry
        self.size = max(1, int(size))
        self._buf: list[TickRecord] = []

    def __call__(self, record: TickRecord) -> None:
        self._buf.append(record)
        if len(self._buf) >= self.size:
            self.flush()

    def flush(self) -> None:
        if self._buf:
            batch, self._buf = self._buf, []
            self.telemetry.log_batch(batch, wait=True)


def _let_the_process_exit() -> None:
    """Rerun's exit hook waits for its sinks; with our thread stuck inside Rerun it would wait for ever."""
    try:
        import rerun as rr

        rr.unregister_shutdown()
    except Exception:  # pragma: no cover
        pass


def _written(path: Path) -> bool:
    """A regular file with something in it (a device such as /dev/null, or a FIFO, counts as written)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return not stat.S_ISREG(st.st_mode) or st.st_size > 0


def _columns(rr: Any, np: Any, kind: str, payloads: list[Any]) -> Any:
    n = len(payloads)
    if kind == "scalars":
        return rr.Scalars.columns(scalars=np.asarray(payloads, dtype=np.float64).reshape(n, -1))
    if kind == "points":
        flat = [p for pl in payloads for p in pl]
        return rr.Points2D.columns(positions=np.asarray(flat, dtype=np.float32).reshape(-1, 2)).partition([len(pl) for pl in payloads])
    if kind == "arrows":
        origins = [p for pl in payloads for p in pl[0]]
        vectors = [p for pl in payloads for p in pl[1]]
        return rr.Arrows2D.columns(
            origins=np.asarray(origins, dtype=np.float32).reshape(-1, 2),
            vectors=np.asarray(vectors, dtype=np.float32).reshape(-1, 2),
        ).partition([len(pl[0]) for pl in payloads])
    if kind == "strips":
        strips = [np.asarray(s, dtype=np.float32).reshape(-1, 2) for pl in payloads for s in pl]
        return rr.LineStrips2D.columns(strips=strips).partition([len(pl) for pl in payloads])
    raise ValueError(kind)  # pragma: no cover
