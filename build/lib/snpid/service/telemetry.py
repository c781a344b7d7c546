"""Telemetry to Rerun: watch the three axis controllers learn, live or from a file.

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
* Each tick becomes a list of ``(entity, kind, payload)`` rows (:func:`tick_rows`). The
  streaming path logs them with ``rr.log`` (about 30-50 µs per entity); when the thread
  has fallen behind (``column_threshold`` ticks pending) and for :meth:`Telemetry.log_batch`
  (lockstep runs, sweeps) the same rows are grouped per entity and sent with
  ``rr.send_columns`` (a fixed ~100-200 µs per entity whatever the number of rows). Both
  paths therefore produce the same entities and one row per tick.
* Timelines: ``step`` (sequence), ``sim_time`` (duration, ``TickRecord.t``) and, when
  ``TickRecord.wall`` is set, ``wall_time`` (timestamp; the monotonic ``wall`` mapped to
  the epoch with one offset taken at start). Rerun's automatic ``log_time``/``log_tick``
  timelines are disabled.

Entity paths are listed in ``docs/telemetry.md``.
"""

from __future__ import annotations

import atexit
import math
import os
import queue
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Sequence

from snpid.service.records import TickRecord

AXES: tuple[str, str, str] = ("x", "y", "theta")
WHEELS: tuple[str, str, str, str] = ("front_left", "front_right", "back_left", "back_right")
WHEEL_SHORT: tuple[str, str, str, str] = ("FL", "FR", "BL", "BR")
DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"
Mode = Literal["auto", "spawn", "connect", "serve", "off"]
MODES: tuple[str, ...] = ("auto", "spawn", "connect", "serve", "off")

# colours (RGB)
_AXIS_COLOR = {"x": (230, 85, 60), "y": (70, 160, 90), "theta": (80, 120, 230)}
_REF_COLOR = (170, 170, 170)
_LIMIT_COLOR = (200, 50, 50)
_WHEEL_COLORS = [(240, 160, 40), (60, 190, 220), (200, 90, 200), (150, 200, 60)]
_GAIN_COLORS = [(230, 85, 60), (70, 160, 90), (80, 120, 230)]

# state keys with a home of their own; the rest go to controller/<key>
_STATE_SKIP = {"u", "e"}  # duplicates of command/* and error


# --------------------------------------------------------------------------- options


@dataclass(slots=True)
class TelemetryOptions:
    """How telemetry is streamed and saved.

    mode
        ``auto``: spawn a viewer when a display is usable, else save an ``.rrd``
        (``rrd``, else ``default_rrd``, else ``./snpid-<time>.rrd``) and say how to open it.
        ``spawn``: spawn a viewer (falls back to a file, with a note, without a display).
        ``connect``: stream to a running viewer/server at ``url`` (default
        ``rerun+http://127.0.0.1:9876/proxy``); if nothing listens there, saves a file instead.
        ``serve``: host a gRPC server on ``bind``:``port`` that viewers connect to
        (``rerun rerun+http://127.0.0.1:PORT/proxy``); it lives as long as the process.
        ``off``: no streaming. With ``rrd`` set, the recording is still saved to that file;
        without, :class:`Telemetry` does nothing at all (no thread, no Rerun object).
    rrd
        Also save the recording to this file, whatever the mode.
    """

    mode: str = "auto"
    url: str | None = None
    rrd: Path | str | None = None
    default_rrd: Path | str | None = None
    application_id: str = "snpid"
    recording_name: str | None = None
    recording_id: str | None = None
    port: int | None = None  # spawn/serve port; None picks a free one
    bind: str = "127.0.0.1"  # serve: address to listen on
    queue_size: int = 1024  # pending messages before log_tick drops
    column_threshold: int = 8  # ticks in hand from which the thread uses send_columns instead of rr.log
    group_ticks: int = 1  # streaming: log ticks in groups of this many (latency group*dt, ~10x cheaper at 10)
    blueprint: bool = True  # send the default dashboard blueprint
    wheel_arrow_scale: float = 0.5  # s: wheel arrow length = rim speed (m/s) * scale
    connect_timeout: float = 0.5  # s, reachability probe for connect mode
    close_timeout: float = 15.0  # s, close() waits at most this long for the thread
    announce: bool = True  # print one line saying where telemetry goes (stderr)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"telemetry mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if self.rrd is not None:
            self.rrd = Path(self.rrd)
        if self.default_rrd is not None:
            self.default_rrd = Path(self.default_rrd)


@dataclass(slots=True)
class RunMeta:
    """What is known about a run before it starts.

    ``u_limits``: per-axis saturation of the command (x, y, theta), each a float or None;
    a single float applies to all axes; None for none. ``wheel_limit`` in rad/s (inf for
    none). ``reference_path``: the reference as an (N, 2) or (N, 3) array-like
    (x, y[, theta]) when known in advance.
    """

    scenario: str = ""
    controller: str = ""
    u_limits: Any = None
    wheel_limit: float = math.inf
    half_length: float = 0.235
    half_width: float = 0.15
    wheel_radius: float = 0.0475
    reference_path: Any = None
    dt: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def coerce(cls, meta: "RunMeta | Mapping[str, Any] | None") -> "RunMeta":
        """A :class:`RunMeta` from itself, a mapping (unknown keys go to ``extra``) or None.

        A ``geometry`` entry (anything with ``half_length``, ``half_width``,
        ``wheel_radius``, ``wheel_limit``, e.g. ``snpid.protocol.robot.Geometry``) fills the
        geometry fields.
        """
        if meta is None:
            return cls()
        if isinstance(meta, RunMeta):
            return meta
        known = set(cls.__dataclass_fields__)  # type: ignore[attr-defined]
        kwargs: dict[str, Any] = {}
        extra: dict[str, Any] = dict(meta.get("extra", {}) or {})
        for key, value in meta.items():
            if key == "extra":
                continue
            if key == "geometry" and value is not None and not isinstance(value, str):
                for g in ("half_length", "half_width", "wheel_radius", "wheel_limit"):
                    if hasattr(value, g):
                        kwargs.setdefault(g, float(getattr(value, g)))
                extra["geometry"] = getattr(value, "name", str(value))
            elif key in known:
                kwargs[key] = value
            else:
                extra[key] = value
        return cls(**kwargs, extra=extra)

    @classmethod
    def from_scenario(cls, scenario: Any, controller: str, *, geometry: Any = None, duration: float | None = None, period: float | None = None) -> "RunMeta":
        """Meta for a ``snpid.service.scenarios.Scenario`` run: limits, geometry preset, sampled reference path.

        ``geometry``: a ``snpid.protocol.robot.Geometry`` or preset name overriding the scenario's.
        """
        from snpid.protocol.robot import geometry as preset

        g = geometry if geometry is not None else scenario.geometry
        if isinstance(g, str):
            g = preset(g)
        dt = float(period or scenario.period)
        steps = int(round(float(duration or scenario.duration) / dt))
        stride = max(1, steps // 4000)
        path = [tuple(scenario.trajectory(k * dt))[:2] for k in range(0, steps + 1, stride)]
        return cls(
            scenario=scenario.name, controller=controller, u_limits=scenario.u_limit,
            wheel_limit=g.wheel_limit, half_length=g.half_length, half_width=g.half_width, wheel_radius=g.wheel_radius,
            dt=dt, reference_path=path, extra={"geometry": g.name, "source": getattr(scenario, "source", "")},
        )

    def axis_limits(self) -> tuple[float | None, float | None, float | None]:
        lim = self.u_limits
        if lim is None:
            return (None, None, None)
        if isinstance(lim, (int, float)):
            v = _finite_or_none(lim)
            return (v, v, v)
        if isinstance(lim, Mapping):
            return tuple(_finite_or_none(lim.get(a)) for a in AXES)  # type: ignore[return-value]
        vals = list(lim)
        if len(vals) != 3:
            raise ValueError(f"u_limits needs 3 values (x, y, theta), got {lim!r}")
        return tuple(_finite_or_none(v) for v in vals)  # type: ignore[return-value]

    def finite_wheel_limit(self) -> float | None:
        return _finite_or_none(self.wheel_limit)

    def path_xy(self) -> list[tuple[float, float]] | None:
        p = self.reference_path
        if p is None:
            return None
        out = [(float(row[0]), float(row[1])) for row in p]
        return out if len(out) >= 2 else None


def _finite_or_none(v: Any) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) and f > 0 else None


# --------------------------------------------------------------------------- display


def display_available(env: Mapping[str, str] | None = None, timeout: float = 0.3) -> bool:
    """Whether a graphical display is set *and* reachable (cheap, never blocks long).

    Wayland: ``WAYLAND_DISPLAY`` names a socket (absolute, or under ``XDG_RUNTIME_DIR``)
    that exists. X11: ``DISPLAY`` (``[host]:N[.S]``) accepts a connection on its unix
    socket (``/tmp/.X11-unix/XN`` or the abstract one) or on TCP 6000+N.
    """
    env = os.environ if env is None else env
    wl = env.get("WAYLAND_DISPLAY")
    if wl:
        path = Path(wl) if wl.startswith("/") else Path(env.get("XDG_RUNTIME_DIR", "/nonexistent")) / wl
        try:
            if stat.S_ISSOCK(path.stat().st_mode):
                return True
        except OSError:
            pass
    disp = env.get("DISPLAY")
    if not disp or ":" not in disp:
        return False
    host, _, rest = disp.rpartition(":")
    try:
        num = int(rest.split(".")[0])
    except ValueError:
        return False
    if host in ("", "unix") or host.startswith("/"):
        candidates = [f"/tmp/.X11-unix/X{num}", f"\0/tmp/.X11-unix/X{num}"]
        if host.startswith("/"):  # macOS launchd style: the socket path itself
            candidates.insert(0, disp)
        for addr in candidates:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(timeout)
            try:
                s.connect(addr)
                return True
            except OSError:
                continue
            finally:
                s.close()
        if host == "":
            host = "127.0.0.1"
        else:
            return False
    try:
        with socket.create_connection((host, 6000 + num), timeout=timeout):
            return True
    except OSError:
        return False


def _free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _grpc_reachable(url: str, timeout: float) -> bool:
    """TCP probe of a ``rerun+http://host:port/proxy`` URL (a GrpcSink to nothing blocks ~5 s)."""
    rest = url.split("://", 1)[-1]
    hostport = rest.split("/", 1)[0]
    host, _, port_s = hostport.rpartition(":")
    if not host:
        host, port_s = hostport, "443" if url.startswith("rerun+https") else "80"
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        return False
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def rerun_executable() -> str:
    """The Rerun viewer binary: the one shipped in ``rerun_cli`` (no wrapper), else ``rerun``."""
    try:
        import rerun_cli  # type: ignore[import-not-found]

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    except ImportError:  # pragma: no cover
        pass
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("no `rerun` executable found (pip install rerun-sdk)")
    return found


# --------------------------------------------------------------------------- sink plan


@dataclass(slots=True)
class RerunSink:
    """Where a recording goes, as resolved from :class:`TelemetryOptions` at start.

    ``stream`` is ``"spawn"``, ``"connect"``, ``"serve"`` or None (file only / off);
    ``rrd`` the file being written (or None). ``notes`` explains fallbacks.
    """

    requested: str
    stream: str | None = None
    url: str | None = None  # viewer/server URL for spawn/connect/serve
    port: int | None = None
    rrd: Path | None = None
    notes: list[str] = field(default_factory=list)
    viewer_pid: int | None = None  # spawn: the viewer process (it outlives the run on purpose)

    @property
    def enabled(self) -> bool:
        return self.stream is not None or self.rrd is not None

    def describe(self) -> str:
        """One or two lines for the user: where telemetry goes and how to look at it."""
        parts: list[str] = []
        if self.stream == "spawn":
            parts.append(f"rerun: streaming to a spawned viewer ({self.url})")
        elif self.stream == "connect":
            parts.append(f"rerun: streaming to {self.url}")
        elif self.stream == "serve":
            parts.append(f"rerun: serving on {self.url}; open it with `rerun {self.url}`")
        if self.rrd is not None:
            parts.append(f"rerun: saving the recording to {self.rrd}; open it with `snpid view {self.rrd}`")
        if not parts:
            parts.append("rerun: telemetry off")
        return "\n".join(parts + [f"rerun: note: {n}" for n in self.notes])


def resolve_sink(options: TelemetryOptions, env: Mapping[str, str] | None = None) -> RerunSink:
    """Decide where the recording goes (no side effects besides probing the display)."""
    plan = RerunSink(requested=options.mode, rrd=Path(options.rrd) if options.rrd else None)

    def fallback_file(reason: str) -> None:
        plan.notes.append(reason)
        if plan.rrd is None:
            plan.rrd = _default_rrd(options)

    mode = options.mode
    if mode == "off":
        return plan
    if mode in ("auto", "spawn"):
        if display_available(env):
            plan.stream = "spawn"
            plan.port = options.port
        elif mode == "auto":
            if plan.rrd is None:
                plan.rrd = _default_rrd(options)
        else:
            fallback_file("no usable display (DISPLAY/WAYLAND_DISPLAY): not spawning a viewer, saving a file instead")
        return plan
    if mode == "connect":
        plan.stream = "connect"
        plan.url = options.url or DEFAULT_GRPC_URL
        return plan
    if mode == "serve":
        plan.stream = "serve"
        plan.port = options.port
        return plan
    raise ValueError(mode)  # pragma: no cover (checked in options)


def _default_rrd(options: TelemetryOptions) -> Path:
    if options.default_rrd is not None:
        return Path(options.default_rrd)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path.cwd() / f"snpid-{stamp}.rrd"


# --------------------------------------------------------------------------- rows

# A row: (entity path, kind, payload). Kinds and payloads:
#   "scalars": tuple of floats (fixed length per entity)
#   "points":  list of (x, y)
#   "arrows":  (origins list, vectors list)
#   "strips":  list of strips, each a list of (x, y)
#   "text":    (text, level)
Row = tuple[str, str, Any]


class _RowBuilder:
    """Turns TickRecords into rows; keeps the little state a path needs (previous pose)."""

    __slots__ = ("meta", "limits", "wheel_limit", "scale", "prev_xy", "prev_ref", "has_ref_path", "_corners", "_wheel_pos")

    def __init__(self, meta: RunMeta, wheel_arrow_scale: float) -> None:
        self.meta = meta
        self.limits = meta.axis_limits()
        self.wheel_limit = meta.finite_wheel_limit()
        self.scale = wheel_arrow_scale * meta.wheel_radius  # rad/s -> m of arrow
        self.prev_xy: tuple[float, float] | None = None
        self.prev_ref: tuple[float, float] | None = None
        self.has_ref_path = meta.path_xy() is not None
        L, l = meta.half_length, meta.half_width
        bx, by = L + 0.06, l + 0.045
        self._corners = [(bx, by), (bx, -by), (-bx, -by), (-bx, by), (bx, by)]
        self._wheel_pos = [(L, l), (L, -l), (-L, l), (-L, -l)]  # FL FR BL BR, y to the left

    def rows(self, r: TickRecord) -> list[Row]:
        out: list[Row] = []
        add = out.append
        xr, yr, thr = (float(v) for v in r.reference)
        x, y, th = (float(v) for v in r.pose)
        # --- top-down view
        ref_xy = (xr, yr)
        add(("world/reference/point", "points", [ref_xy]))
        if not self.has_ref_path:
            prev = self.prev_ref if self.prev_ref is not None else ref_xy
            add(("world/reference/trail", "strips", [[prev, ref_xy]]))
        self.prev_ref = ref_xy
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(th):
            c, s = math.cos(th), math.sin(th)
            xy = (x, y)
            prev = self.prev_xy if self.prev_xy is not None else xy
            add(("world/robot/path", "strips", [[prev, xy]]))
            self.prev_xy = xy
            add(("world/robot/body", "strips", [[(x + c * px - s * py, y + s * px + c * py) for px, py in self._corners]]))
            hl = 1.6 * self.meta.half_length
            add(("world/robot/heading", "arrows", ([xy], [(c * hl, s * hl)])))
            origins = [(x + c * px - s * py, y + s * px + c * py) for px, py in self._wheel_pos]
            vectors = [(c * w * self.scale, s * w * self.scale) for w in r.wheels]
            add(("world/robot/wheels", "arrows", (origins, vectors)))
        else:
            self.prev_xy = None
        # --- tracking
        for axis, ref, pose in zip(AXES, r.reference, r.pose):
            add((f"tracking/{axis}", "scalars", (float(ref), float(pose))))
        add(("error", "scalars", tuple(float(e) for e in r.error)))
        # --- commands and wheels
        for axis, u, lim in zip(AXES, r.u, self.limits):
            add((f"command/{axis}", "scalars", (float(u),) if lim is None else (float(u), lim, -lim)))
        w = tuple(float(v) for v in r.wheels)
        add(("wheels/speed", "scalars", w if self.wheel_limit is None else w + (self.wheel_limit, -self.wheel_limit)))
        # --- controller internals
        st = r.states
        keys: list[str] = []
        for d in st:
            for k in d:
                if k not in keys:
                    keys.append(k)
        nan = math.nan
        if any(k in keys for k in ("kp", "ki", "kd")):
            for axis, d in zip(AXES, st):
                add((f"gains/{axis}", "scalars", (float(d.get("kp", nan)), float(d.get("ki", nan)), float(d.get("kd", nan)))))
        for k in keys:
            if k in _STATE_SKIP or k in ("kp", "ki", "kd"):
                continue
            if k == "p_trace":
                ent = "ekf/p_trace"
            elif k == "e_s":
                ent = "antiwindup/e_s"
            else:
                ent = f"controller/{k}"
            add((ent, "scalars", tuple(float(d.get(k, nan)) for d in st)))
        # --- timing
        if r.lateness is not None:
            add(("timing/lateness_ms", "scalars", (1e3 * float(r.lateness),)))
        if r.odom_age is not None:
            add(("timing/odom_age_ms", "scalars", (1e3 * float(r.odom_age),)))
        if r.cmd_latency is not None:
            add(("timing/cmd_latency_ms", "scalars", (1e3 * float(r.cmd_latency),)))
        add(("timing/stale", "scalars", (1.0 if r.stale else 0.0,)))
        for k, v in r.extra.items():
            try:
                add((f"extra/{_safe(k)}", "scalars", (float(v),)))
            except (TypeError, ValueError):
                continue
        return out


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "_-." else "_" for ch in str(name)) or "_"


def tick_rows(records: Iterable[TickRecord], meta: RunMeta | Mapping[str, Any] | None = None, wheel_arrow_scale: float = 0.5) -> list[list[Row]]:
    """The rows each record becomes (what :class:`Telemetry` logs), for tests and tools."""
    b = _RowBuilder(RunMeta.coerce(meta), wheel_arrow_scale)
    return [b.rows(r) for r in records]


def _series_style(entity: str, n: int, meta: RunMeta) -> tuple[list[str], list[tuple[int, int, int]], list[float]] | None:
    """SeriesLines names/colours/widths for a scalar entity with n values."""
    head, _, tail = entity.partition("/")
    if head == "tracking":
        sym = {"x": "x", "y": "y", "theta": "θ"}[tail]
        return [f"{sym}_r (reference)", f"{sym} (pose)"], [_REF_COLOR, _AXIS_COLOR[tail]], [2.0, 2.0]
    if entity == "error":
        return ["x_e", "y_e", "θ_e"], [_AXIS_COLOR[a] for a in AXES], [2.0] * 3
    if head == "command":
        sym = {"x": "u_x", "y": "u_y", "theta": "u_θ"}[tail]
        names = [sym, "+limit", "-limit"][:n]
        return names, [_AXIS_COLOR[tail], _LIMIT_COLOR, _LIMIT_COLOR][:n], [2.0, 1.0, 1.0][:n]
    if entity == "wheels/speed":
        names = [f"ω_{w}" for w in WHEEL_SHORT] + ["+limit", "-limit"]
        return names[:n], (_WHEEL_COLORS + [_LIMIT_COLOR, _LIMIT_COLOR])[:n], ([2.0] * 4 + [1.0, 1.0])[:n]
    if head == "gains":
        sym = {"x": "x", "y": "y", "theta": "θ"}[tail]
        return [f"KP_{sym}", f"KI_{sym}", f"KD_{sym}"], _GAIN_COLORS, [2.0] * 3
    if n == 3 and head in ("ekf", "antiwindup", "controller"):
        return [f"{tail}_{s}" for s in ("x", "y", "θ")], [_AXIS_COLOR[a] for a in AXES], [2.0] * 3
    if n == 1:
        return [tail or head], [(90, 160, 230)], [1.5]
    return None


# --------------------------------------------------------------------------- blueprint


TABS: tuple[str, ...] = ("Tracking", "Commands", "Wheels", "Gains", "Timing")


def default_blueprint(meta: RunMeta | Mapping[str, Any] | None = None, *, active_tab: str | int = "Tracking") -> Any:
    """The dashboard: top-down view and events on the left, tabs of time series on the right.

    ``active_tab``: one of :data:`TABS` (or its index), the tab shown first.
    """
    import rerun.blueprint as rrb

    tab_index = active_tab if isinstance(active_tab, int) else [t.lower() for t in TABS].index(str(active_tab).lower())

    meta = RunMeta.coerce(meta)
    trail = rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(tl, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
            for tl in ("sim_time", "step", "wall_time")
        ]
    )
    top_down = rrb.Spatial2DView(
        name="Top-down (x right, y up)",
        origin="/",
        contents=["/world/**"],
        overrides={"world/robot/path": trail, "world/reference/trail": trail},
    )

    # the whole run on the x axis (not a window around the time cursor)
    whole_run = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())

    def ts(path: str, name: str, contents: Any = None) -> Any:
        if contents is None:
            return rrb.TimeSeriesView(origin=f"/{path}", name=name, axis_x=rrb.TimeAxis(view_range=whole_run))
        return rrb.TimeSeriesView(origin=f"/{path}", contents=contents, name=name, axis_x=rrb.TimeAxis(view_range=whole_run))

    tracking = rrb.Grid(
        ts("tracking/x", "x: reference vs pose [m]"),
        ts("tracking/y", "y: reference vs pose [m]"),
        ts("tracking/theta", "θ: reference vs pose [rad]"),
        ts("error", "tracking error"),
        grid_columns=2,
        name="Tracking",
    )
    commands = rrb.Grid(
        ts("command/x", "u_x [m/s]"),
        ts("command/y", "u_y [m/s]"),
        ts("command/theta", "u_θ [rad/s]"),
        ts("controller", "controller internals"),
        grid_columns=2,
        name="Commands",
    )
    wheels = rrb.Vertical(ts("wheels/speed", "wheel speeds [rad/s] (FL FR BL BR) and limit"), name="Wheels")
    learning = rrb.Grid(
        ts("gains/x", "gains x (KP KI KD)"),
        ts("gains/y", "gains y (KP KI KD)"),
        ts("gains/theta", "gains θ (KP KI KD)"),
        ts("ekf/p_trace", "EKF covariance trace"),
        ts("antiwindup/e_s", "anti-windup e_s"),
        grid_columns=3,
        name="Gains",
    )
    timing = rrb.Grid(
        ts("timing/lateness_ms", "loop lateness [ms]"),
        ts("timing/odom_age_ms", "odometry age [ms]"),
        ts("timing/cmd_latency_ms", "command latency [ms]"),
        ts("", "stale ticks, telemetry drops", ["/timing/stale", "/timing/telemetry_dropped"]),
        ts("extra", "injected delays, drop counters"),
        grid_columns=3,
        name="Timing",
    )
    left = rrb.Vertical(
        top_down,
        rrb.TextLogView(origin="/events", name="Events"),
        row_shares=[3, 1],
    )
    right = rrb.Tabs(tracking, commands, wheels, learning, timing, active_tab=tab_index)
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"),
        collapse_panels=True,
    )


# --------------------------------------------------------------------------- telemetry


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
        self._rec: Any = None
        self._wall_offset = time.time() - time.monotonic()
        self._last_index: tuple[int, float, float | None] = (0, 0.0, None)
        self._ready = threading.Event()

    # ---- lifecycle -----------------------------------------------------------------
    def start(self, meta: RunMeta | Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None) -> RerunSink:
        """Resolve the sinks and start the telemetry thread; returns where data goes.

        Returns immediately: opening the sinks (spawning a viewer) happens on the thread.
        """
        if self.sink is not None:
            return self.sink
        self.meta = RunMeta.coerce(meta)
        self.sink = resolve_sink(self.options, env)
        if self.sink.stream == "connect" and not _grpc_reachable(self.sink.url or DEFAULT_GRPC_URL, self.options.connect_timeout):
            self.sink.notes.append(f"nothing listens at {self.sink.url}: not streaming, saving a file instead")
            self.sink.stream = None
            if self.sink.rrd is None:
                self.sink.rrd = _default_rrd(self.options)
        if self.sink.stream in ("spawn", "serve") and self.sink.port is None:
            self.sink.port = _free_port()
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
        else:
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

    def log_batch(self, records: Sequence[TickRecord]) -> None:
        """Queue many ticks at once, sent column-wise with ``rr.send_columns`` (never dropped)."""
        if not self._active or self._closing or not records:
            return
        self._q.put(("batch", list(records)))

    def log_plot(self, name: str, image: bytes | str | Path, *, t: float | None = None, media_type: str | None = None) -> None:
        """Log a figure (PNG/JPEG bytes or a path) as ``plots/<name>``; static unless ``t`` is given."""
        if not self._active or self._closing:
            return
        if isinstance(image, (str, Path)):
            data = Path(image).read_bytes()
            media_type = media_type or ("image/jpeg" if str(image).lower().endswith((".jpg", ".jpeg")) else "image/png")
        else:
            data = bytes(image)
        self._q.put(("plot", _safe(name), data, media_type or "image/png", t))

    # ---- the telemetry thread -------------------------------------------------------
    def _run(self) -> None:
        import rerun as rr

        st = self._stats
        try:
            self._open(rr)
        except Exception as exc:  # keep draining so callers never notice
            st.errors.append(f"opening the recording failed: {exc!r}")
            self._rec = None
        finally:
            self._ready.set()
        builder = _RowBuilder(self.meta or RunMeta(), self.options.wheel_arrow_scale)
        styled: set[str] = set()
        reported_drops = 0
        last_drop_report = 0.0
        pending: Any = None
        buf: list[TickRecord] = []
        group = max(1, int(self.options.group_ticks))

        def flush_ticks() -> None:
            if not buf:
                return
            try:
                if self._rec is not None:
                    if len(buf) >= self.options.column_threshold:
                        self._send_columns(rr, builder, buf, styled)
                    else:
                        for tk in buf:
                            self._log_rows(rr, builder, tk, styled)
                    st.ticks_logged += len(buf)
            except Exception as exc:
                if len(st.errors) < 20:
                    st.errors.append(f"logging failed: {exc!r}")
            buf.clear()

        while True:
            if pending is not None:
                msg, pending = pending, None
            else:
                try:
                    msg = self._q.get(timeout=0.25) if buf else self._q.get()
                except queue.Empty:  # a held group waited long enough: log it
                    flush_ticks()
                    continue
            if isinstance(msg, TickRecord):
                buf.append(msg)
                # take whatever else is pending (catch up column-wise when behind)
                while self._q.qsize() > 0 and len(buf) < 4096:
                    nxt = self._q.get_nowait()
                    if isinstance(nxt, TickRecord):
                        buf.append(nxt)
                    else:
                        pending = nxt
                        break
                if len(buf) >= group or pending is not None:
                    flush_ticks()
            else:
                flush_ticks()  # keep the order of ticks and other messages
                if msg is _STOP:
                    break
                try:
                    if msg[0] == "batch":
                        if self._rec is not None:
                            self._send_columns(rr, builder, msg[1], styled)
                            st.ticks_logged += len(msg[1])
                            st.batches += 1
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
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        sinks: list[Any] = []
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
                    sink.rrd = _default_rrd(opts)
                    sink.rrd.parent.mkdir(parents=True, exist_ok=True)
        elif sink.stream == "connect":
            sinks.append(rr.GrpcSink(sink.url))
        elif sink.stream == "serve":
            sinks.append(rr.GrpcServerSink(bind_ip=opts.bind, port=int(sink.port or 9876)))
        if sink.rrd is not None:
            sinks.append(rr.FileSink(str(sink.rrd)))
        bp = None
        if opts.blueprint:
            try:
                bp = default_blueprint(meta)
            except Exception as exc:  # a broken layout must not cost the data
                self._stats.errors.append(f"building the blueprint failed: {exc!r}")
        rec.set_sinks(*sinks, default_blueprint=bp)
        self._rec = rec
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
            rec.log("world/reference/path", rr.LineStrips2D([path], colors=[_REF_COLOR], radii=[0.006]), static=True)
        rec.log("world/reference/point", rr.Points2D.from_fields(colors=[_REF_COLOR], radii=[0.025]), static=True)
        rec.log("world/reference/trail", rr.LineStrips2D.from_fields(colors=[_REF_COLOR], radii=[0.006]), static=True)
        rec.log("world/robot/path", rr.LineStrips2D.from_fields(colors=[(80, 120, 230)], radii=[0.008]), static=True)
        rec.log("world/robot/body", rr.LineStrips2D.from_fields(colors=[(230, 230, 230)], radii=[0.006]), static=True)
        rec.log("world/robot/heading", rr.Arrows2D.from_fields(colors=[(230, 85, 60)], radii=[0.012]), static=True)
        rec.log("world/robot/wheels", rr.Arrows2D.from_fields(colors=_WHEEL_COLORS, radii=[0.008]), static=True)
        rec.log("timing/telemetry_dropped", rr.SeriesLines(names=["telemetry drops"], colors=[_LIMIT_COLOR]), static=True)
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
        style = _series_style(entity, len(payload), self.meta or RunMeta())
        if style is not None:
            names, colors, widths = style
            self._rec.log(entity, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)

    def _log_rows(self, rr: Any, builder: _RowBuilder, r: TickRecord, styled: set[str]) -> None:
        rec = self._rec
        wall = None if r.wall is None else r.wall + self._wall_offset
        self._set_index(r.step, r.t, wall)
        self._last_index = (r.step, r.t, wall)
        for entity, kind, payload in builder.rows(r):
            if entity not in styled:
                self._style(rr, entity, kind, payload, styled)
            if kind == "scalars":
                rec.log(entity, rr.Scalars(payload))
            elif kind == "points":
                rec.log(entity, rr.Points2D.from_fields(positions=payload))
            elif kind == "arrows":
                rec.log(entity, rr.Arrows2D.from_fields(origins=payload[0], vectors=payload[1]))
            elif kind == "strips":
                rec.log(entity, rr.LineStrips2D.from_fields(strips=payload))

    def _send_columns(self, rr: Any, builder: _RowBuilder, records: Sequence[TickRecord], styled: set[str]) -> None:
        import numpy as np

        rec = self._rec
        groups: dict[str, tuple[str, list[int], list[Any]]] = {}
        steps: list[int] = []
        times: list[float] = []
        walls: list[float | None] = []
        for i, r in enumerate(records):
            steps.append(int(r.step))
            times.append(float(r.t))
            walls.append(None if r.wall is None else r.wall + self._wall_offset)
            for entity, kind, payload in builder.rows(r):
                g = groups.get(entity)
                if g is None:
                    g = groups[entity] = (kind, [], [])
                    if entity not in styled:
                        self._style(rr, entity, kind, payload, styled)
                g[1].append(i)
                g[2].append(payload)
        last = records[-1]
        self._last_index = (last.step, last.t, walls[-1])
        step_a = np.asarray(steps, dtype=np.int64)
        time_a = np.asarray(times, dtype=np.float64)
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


# --------------------------------------------------------------------------- viewing


def _kill_group(proc: subprocess.Popen[Any], grace: float = 3.0) -> None:
    """Signal the process group we started (the viewer and any child it started)."""
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 2.0)):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def open_viewer(path: str | Path, *, wait: bool = True, env: Mapping[str, str] | None = None) -> int:
    """Open a recording in the Rerun viewer (``snpid view FILE.rrd``).

    Without a usable display prints how to open it elsewhere and returns 3 at once;
    a missing file returns 2. Otherwise runs the viewer in its own process group and
    returns its exit code (0 when ``wait`` is False); on Ctrl-C/SIGTERM the whole group
    is terminated, so no viewer is left behind.
    """
    p = Path(path)
    if not p.is_file():
        print(f"snpid view: no such recording: {p}", file=sys.stderr)
        return 2
    if not display_available(env):
        print(
            f"snpid view: no usable display (DISPLAY/WAYLAND_DISPLAY unset or unreachable), not starting the viewer.\n"
            f"  On a machine with a display:  snpid view {p}   (or: rerun {p})\n"
            f"  Check the file here:          rerun rrd verify {p}\n"
            f"  Headless screenshot:          python -m snpid.service.telemetry screenshot {p} dashboard.png",
            file=sys.stderr,
        )
        return 3
    proc = subprocess.Popen([rerun_executable(), str(p)], start_new_session=True, env=None if env is None else dict(env))
    if not wait:
        return 0
    old = None
    if threading.current_thread() is threading.main_thread():
        def _term(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt

        old = signal.signal(signal.SIGTERM, _term)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        _kill_group(proc)
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def screenshot(
    rrd: str | Path,
    png: str | Path,
    *,
    size: tuple[int, int] = (1600, 1000),
    tab: str | None = None,
    application_id: str = "snpid",
    max_width: int | None = 1800,
    timeout: float = 180.0,
) -> Path:
    """Screenshot the dashboard of a recording with the real viewer (``--screenshot-to``).

    Uses the display when there is one, else ``xvfb-run`` with Mesa's software Vulkan
    (lavapipe; ``apt-get install xvfb mesa-vulkan-drivers``). ``tab`` (one of
    :data:`TABS`) shows that tab, by loading the default blueprint with it active as an
    ``.rbl`` beside the recording. Raises RuntimeError when neither a display nor
    xvfb-run is available or the viewer fails.
    """
    import tempfile

    rrd, png = Path(rrd), Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    w, h = size
    cmd = [rerun_executable(), str(rrd)]
    tmpdir = tempfile.TemporaryDirectory(prefix="snpid-shot-")
    if tab is not None:
        rbl = Path(tmpdir.name) / "dashboard.rbl"
        default_blueprint(active_tab=tab).save(application_id, rbl)
        cmd.append(str(rbl))
    cmd += ["--screenshot-to", str(png), "--window-size", f"{w}x{h}", "--port", str(_free_port()), "--hide-welcome-screen"]
    env = dict(os.environ)
    env.setdefault("RERUN_APP_ONLY", "true")  # no analytics banner
    if not display_available():
        xvfb = shutil.which("xvfb-run")
        if xvfb is None:
            raise RuntimeError("no display and no xvfb-run: apt-get install -y xvfb mesa-vulkan-drivers")
        cmd = [xvfb, "-a", "-s", f"-screen 0 {w}x{h}x24"] + cmd
        env.setdefault("WGPU_BACKEND", "vulkan")
        env.setdefault("XDG_RUNTIME_DIR", "/tmp")
    if png.exists():
        png.unlink()
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        raise RuntimeError(f"viewer did not finish the screenshot within {timeout} s") from None
    finally:
        _kill_group(proc)
        tmpdir.cleanup()
    if not png.is_file():
        tail = out.decode(errors="replace")[-2000:] if out else ""
        raise RuntimeError(f"viewer wrote no screenshot (exit {proc.returncode}):\n{tail}")
    if max_width is not None:
        from PIL import Image

        with Image.open(png) as im:
            if im.width > max_width:
                im2 = im.resize((max_width, round(im.height * max_width / im.width)), Image.LANCZOS)
                im2.save(png, optimize=True)
    return png


# --------------------------------------------------------------------------- demo


def demo_records(n: int = 600, dt: float = 0.05, seed: int = 1) -> tuple[RunMeta, list[TickRecord]]:
    """A synthetic but physically consistent run, for trying the dashboard without a robot.

    A kinematic mecanum base (first-order velocity lag) follows a circle of radius 1 m
    with a heading sweep; each axis runs a saturated PI-D whose gains drift like a
    learning neuron's. Not a controller from ``snpid.service.controllers``: a demo only.
    """
    import random

    rng = random.Random(seed)
    L, l, r_w = 0.235, 0.15, 0.0475
    limit_u = (0.5, 0.5, 1.0)
    wheel_limit = 0.8 / r_w
    T = n * dt
    ref = lambda t: (math.cos(2 * math.pi * t / T), math.sin(2 * math.pi * t / T), 0.6 * math.sin(2 * math.pi * t / T))  # noqa: E731
    meta = RunMeta(
        scenario="demo-circle", controller="demo-adaptive-pid", u_limits=limit_u, wheel_limit=wheel_limit,
        half_length=L, half_width=l, wheel_radius=r_w, dt=dt,
        reference_path=[ref(i * dt)[:2] for i in range(n + 1)],
    )
    pose = [0.0, 0.0, 0.0]
    vel = [0.0, 0.0, 0.0]
    integ = [0.0, 0.0, 0.0]
    prev_e = [0.0, 0.0, 0.0]
    kp = [0.8, 0.8, 0.8]
    ki = [0.05, 0.05, 0.05]
    kd = [0.01, 0.01, 0.01]
    ptr = [3.0, 3.0, 3.0]
    out: list[TickRecord] = []
    wall0 = time.monotonic()
    for k in range(n):
        t = k * dt
        rr_ = ref(t)
        e = [rr_[i] - pose[i] for i in range(3)]
        e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
        states = []
        u = []
        for i in range(3):
            integ[i] += e[i] * dt
            raw = kp[i] * e[i] + ki[i] * integ[i] + kd[i] * (e[i] - prev_e[i]) / dt
            sat = abs(raw) > limit_u[i]
            ui = max(-limit_u[i], min(limit_u[i], raw))
            e_s = raw - ui
            # "learning": gains move with the error, covariance shrinks
            kp[i] += 0.6 * abs(e[i]) * dt
            ki[i] += 0.05 * abs(e[i]) * dt
            kd[i] += 0.01 * abs(e[i] - prev_e[i])
            ptr[i] = 0.05 + (ptr[i] - 0.05) * 0.985
            states.append({"u": ui, "e": e[i], "kp": kp[i], "ki": ki[i], "kd": kd[i], "integral": integ[i],
                           "saturated": 1.0 if sat else 0.0, "v": raw, "e_s": e_s, "p_trace": ptr[i], "e_prime": e[i] - e_s})
            u.append(ui)
            prev_e[i] = e[i]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        vx, vy = c * u[0] + s * u[1], -s * u[0] + c * u[1]
        kw = (L + l) * u[2]
        wheels = tuple(max(-wheel_limit, min(wheel_limit, w / r_w)) for w in (vx - vy - kw, vx + vy + kw, vx + vy - kw, vx - vy + kw))
        lat = abs(rng.gauss(0.00015, 0.0001)) + (0.03 if rng.random() < 0.01 else 0.0)
        out.append(TickRecord(
            step=k, t=t, reference=rr_, pose=tuple(pose), error=tuple(e), u=tuple(u), wheels=wheels,  # type: ignore[arg-type]
            cmd_seq=k, states=tuple(states), stale=False, odom_seq=k, odom_age=0.0005 + abs(rng.gauss(0.0, 0.0002)),  # type: ignore[arg-type]
            cmd_latency=0.0006 + abs(rng.gauss(0.0, 0.0002)), lateness=lat, wall=wall0 + t + lat,
            extra={"injected_delay_ms": 0.0 if t < T / 2 else 20.0, "cmd_dropped": float(k // 150)},
        ))
        for i in range(3):  # plant: first-order lag towards the command, then integrate
            vel[i] += (u[i] - vel[i]) * min(1.0, dt / 0.1)
            pose[i] += vel[i] * dt
    return meta, out


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m snpid.service.telemetry", description="snpid telemetry tools")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="record a synthetic demo run (not a real controller)")
    d.add_argument("rrd", type=Path)
    d.add_argument("--ticks", type=int, default=600)
    d.add_argument("--rerun", default="off", choices=MODES, help="also stream (default off: file only)")
    s = sub.add_parser("screenshot", help="screenshot a recording's dashboard with the real viewer (xvfb when headless)")
    s.add_argument("rrd", type=Path)
    s.add_argument("png", type=Path)
    s.add_argument("--size", default="1600x1000")
    s.add_argument("--tab", default=None, choices=TABS, help="tab to show (default: the recording's blueprint)")
    r = sub.add_parser("inprocess", help="record an in-process lockstep run (snpid.cli.harness.simulate) to an .rrd")
    r.add_argument("scenario")
    r.add_argument("controller")
    r.add_argument("rrd", type=Path)
    v = sub.add_parser("view", help="open a recording (what `snpid view` does)")
    v.add_argument("rrd", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "demo":
        meta, recs = demo_records(a.ticks)
        tele = Telemetry(TelemetryOptions(mode=a.rerun, rrd=a.rrd, recording_name="demo (synthetic)"))
        tele.start(meta)
        tele.log_event("info", "demo: synthetic run, not a real controller", t=0.0)
        tele.log_batch(recs)
        tele.log_event("info", "stop", t=recs[-1].t)
        print(tele.close().describe())
        return 0
    if a.cmd == "inprocess":  # a tool for docs/screenshots until `snpid run --mode inprocess --rrd` is wired
        from snpid.cli.harness import simulate
        from snpid.service.options import ControllerOptions

        opts = ControllerOptions(scenario=a.scenario, controller=a.controller, mode="inprocess")
        sim = simulate(opts)
        tele = Telemetry(TelemetryOptions(mode="off", rrd=a.rrd, recording_name=f"{a.scenario} {a.controller} (in-process lockstep)"))
        tele.start(RunMeta.from_scenario(sim.scenario, a.controller))
        tele.log_event("info", f"in-process lockstep run: {a.scenario}, {a.controller}, {len(sim.records)} ticks", t=0.0)
        tele.log_batch(sim.records)
        tele.log_event("info", "stop", t=sim.records[-1].t if sim.records else 0.0)
        print(tele.close().describe())
        return 0
    if a.cmd == "screenshot":
        w, h = (int(x) for x in a.size.lower().split("x"))
        print(screenshot(a.rrd, a.png, size=(w, h), tab=a.tab))
        return 0
    return open_viewer(a.rrd)


if __name__ == "__main__":
    sys.exit(_main())
