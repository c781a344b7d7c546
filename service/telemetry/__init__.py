"""Telemetry to Rerun: watch the three axis controllers learn, live or from a file.

A package by job: ``rows`` (a tick as rows, pure), ``blueprint`` (the dashboard), ``sinks``
(options, display probe, where the recording goes), ``recorder`` (the thread that owns the
recording), ``meta`` (what is known before a run). Viewing, screenshots and the command line
are the bench's (``snpid.cli.viewer``, ``snpid view``, ``snpid screenshot``).

The control loop talks to one :class:`Telemetry` object::

    tele = Telemetry(TelemetryOptions(mode="auto", default_rrd=results_dir / "run.rrd"))
    sink = tele.start(RunMeta(scenario="circle", controller="ekf-snpid", u_limits=(0.5, 0.5, 1.0)))
    for ...:                       # 20 Hz
        tele.log_tick(record)      # ~1 µs: a put on an unbounded C queue, bounded by a counter
    tele.log_event("warn", "watchdog: no odometry for 0.25 s")
    summary = tele.close()         # flushes, closes the .rrd (safe twice, safe from a signal handler)

Design
------
* Nothing Rerun-related runs on the caller's thread. ``log_tick``/``log_event``/
  ``log_batch``/``log_plot`` put a message on a :class:`queue.SimpleQueue` (implemented
  in C, reentrant: safe from a signal handler, which a ``queue.Queue`` is not); one
  telemetry thread owns the :class:`rerun.RecordingStream`, opens the sinks (spawning a
  viewer can take seconds) and logs. ``log_tick`` drops (and counts) a record when more
  than ``queue_size`` messages are pending; the drop count is logged as an event and as
  ``timing/telemetry_dropped`` and returned by :meth:`Telemetry.close`.
* Each tick becomes a list of ``(entity, kind, payload)`` rows (:func:`tick_rows`), sent in
  chunks with ``rr.send_columns`` (one chunk per entity per call): to a live viewer what
  arrived every ``live_flush`` s, to a file every ``file_chunk_ticks`` ticks (or
  ``file_chunk_seconds``), each batch of :meth:`Telemetry.log_batch` as it is. A chunk costs
  ~1.5 KB of schema whatever its rows, so large chunks make a file ~10x smaller than a chunk
  per tick (issue 17); a live sink and a file are one recording on two streams.
* Timelines: ``step`` (sequence), ``sim_time`` (duration, ``TickRecord.t``) and, when
  ``TickRecord.wall`` is set, ``wall_time`` (timestamp; the monotonic ``wall`` mapped to
  the epoch with one offset taken at start). Rerun's automatic ``log_time``/``log_tick``
  timelines are disabled.

Entity paths are listed in ``docs/telemetry.md``.
"""

from __future__ import annotations

from snpid.service.telemetry.blueprint import TABS, default_blueprint
from snpid.service.telemetry.meta import RunMeta
from snpid.service.telemetry.recorder import Telemetry, TelemetrySummary, TickBatcher
from snpid.service.telemetry.rows import WHEEL_SHORT, Row, tick_rows
from snpid.service.telemetry.sinks import DEFAULT_GRPC_URL, MODES, RerunSink, TelemetryOptions, display_available, recording_path, rerun_executable, resolve_sink

__all__ = [
    "DEFAULT_GRPC_URL",
    "MODES",
    "TABS",
    "WHEEL_SHORT",
    "RerunSink",
    "Row",
    "RunMeta",
    "Telemetry",
    "TelemetryOptions",
    "TelemetrySummary",
    "TickBatcher",
    "default_blueprint",
    "display_available",
    "recording_path",
    "rerun_executable",
    "resolve_sink",
    "tick_rows",
]
