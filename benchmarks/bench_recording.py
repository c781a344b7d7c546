"""Recording size: bytes per tick of a real-time run's ``.rrd``, and the chunking side by side.

Real time
---------
``run_networked`` (a plant and a controller process, EKF-SNPID on ``sinusoid`` stretched to
``duration``, 1 kHz odometry, real time) with ``--rrd``: the file's size over the run's ticks,
and ``rerun rrd stats``-style chunk counts read back with ``rerun.chunk.RrdReader``. The
dashboard is the one a user gets (every entity of ``docs/telemetry.md``).

Side by side
------------
The ticks of one in-process run (``duration_side``), stamped as a real-time run would be
(wall time, lateness, latencies), written twice through ``Telemetry``: as a real-time run
streams them (``log_tick``, the file's chunks of ``file_chunk_ticks``), and with one chunk per
tick (``log_batch`` of one tick each: what ``rr.log`` at 20 Hz amounted to before, a chunk per
tick per entity). Ratio = the two files' sizes.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any


def _chunks(path: Path) -> dict[str, Any]:
    from rerun.chunk import RrdReader

    rows = [c.num_rows for c in RrdReader(path).stream() if not c.is_static]
    return {"chunks": len(rows), "rows_per_chunk_mean": (sum(rows) / len(rows)) if rows else None}


def realtime(duration: float, work: Path, log=print) -> dict[str, Any]:
    from snpid.cli.launch import run_networked
    from snpid.plant_sim.options import PlantOptions
    from snpid.service.options import ControllerOptions

    rrd = work / "realtime.rrd"
    copts = ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="realtime", duration=duration, startup_timeout=30.0)
    with open(work / "realtime.log", "ab") as err:
        results, code = run_networked(copts, PlantOptions(mode="realtime", log_level="warning"), rrd=rrd, workdir=work / "run", handle_signals=False, stderr=err)
    ticks = results.get("timing", {}).get("ticks") or 0
    size = rrd.stat().st_size if rrd.exists() else 0
    out = {"duration_s": duration, "status": results.get("status"), "exit_code": code, "ticks": ticks, "bytes": size, "bytes_per_tick": size / ticks if ticks else None}
    out.update(_chunks(rrd) if size else {})
    log(f"  recording: real-time {duration:g} s run, {ticks} ticks, {size / 1e6:.1f} MB, {out['bytes_per_tick'] or 0:.0f} B/tick")
    return out


def side_by_side(duration: float, work: Path, log=print) -> dict[str, Any]:
    from snpid.cli.harness import simulate
    from snpid.service.options import ControllerOptions
    from snpid.service.telemetry import RunMeta, Telemetry, TelemetryOptions

    recs: list[Any] = []
    simulate(ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="inprocess", duration=duration), on_tick=recs.append)
    wall0 = time.monotonic()
    recs = [dataclasses.replace(r, wall=wall0 + r.t, lateness=1e-5, cmd_latency=4e-4, odom_transport=3e-4) for r in recs]
    meta = RunMeta(scenario="sinusoid", controller="ekf-snpid")
    out: dict[str, Any] = {"ticks": len(recs)}
    for name in ("streamed", "chunk_per_tick"):
        path = work / f"{name}.rrd"
        tele = Telemetry(TelemetryOptions(mode="off", rrd=path, announce=False))
        tele.start(meta)
        tele.wait_ready(60)
        t = time.perf_counter()
        for r in recs:
            if name == "streamed":
                tele.log_tick(r)
                time.sleep(0.0002)  # as a run would: the queue never fills
            else:
                tele.log_batch([r], wait=True)
        summary = tele.close()
        size = path.stat().st_size
        out[name] = {"bytes": size, "bytes_per_tick": size / len(recs), "ticks_logged": summary.ticks_logged, "write_s": time.perf_counter() - t, **_chunks(path)}
        log(f"  recording: {name}, {len(recs)} ticks, {size / len(recs):.0f} B/tick")
    out["ratio_chunk_per_tick_over_streamed"] = out["chunk_per_tick"]["bytes"] / out["streamed"]["bytes"]
    return out


def run(quick: bool = False, log=print, workdir: Path | None = None) -> dict[str, Any]:
    work = Path(workdir or tempfile.mkdtemp(prefix="snpid-bench-rrd-")) / "recording"
    work.mkdir(parents=True, exist_ok=True)
    duration = 60.0 if quick else 600.0
    side = 20.0 if quick else 60.0
    return {"method": {"realtime_duration_s": duration, "side_by_side_duration_s": side}, "realtime": realtime(duration, work, log), "side_by_side": side_by_side(side, work, log)}
