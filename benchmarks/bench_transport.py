"""Transport: what the Zenoh path adds over the injected delay, and lockstep throughput across two processes.

Added delay
-----------
A real plant process runs in real time with a constant injected delay ``d``
(20 ms) in each direction. This process is the client: it publishes wheel
commands at 20 Hz on a ``DeadlineScheduler`` (as the controller node does:
express, congestion control DROP) and records every odometry message with its
receive time. All stamps are ``time.monotonic()`` of one host, so they compare.

* command, one way: ``cmd_applied - cmd_sent - d`` from the odometry's echo of
  the last applied command. The plant applies a command at exactly (plant
  receive stamp + d) in model time, so this is the publish-to-callback time of
  the Zenoh path (plus, rarely, the plant loop's own delay when a command
  arrives while it advances).
* odometry, one way: ``t_receive - sampled - d``: the plant's publish lag after
  the delivery instant (``sent - sampled - d``, its main loop waking) plus the
  Zenoh path (``t_receive - sent``), both reported.
* round trip: per command, the first odometry acknowledging it:
  ``t_receive - cmd_sent - 2d - (sampled - cmd_applied)`` (the wait for the
  next 20 Hz sampling instant is not transport); equals the sum of the two one-way
  figures of that pair.
* reference: the round trip of a Zenoh query to the plant's ``status``
  queryable (no injected delay; includes building the status reply).

Lockstep throughput
-------------------
Control ticks per second when every tick is a ``sim/step`` query to a lockstep
plant process: (a) ``ControllerNode`` in this process against a plant child,
ticks timed from the first to the last ``on_tick``; (b) ``run_networked``
(controller and plant both child processes), ticks / the controller's wall time
(includes start-up); side by side with (c) ``simulate`` in process.
"""

from __future__ import annotations

import collections
import json
import logging
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import dist

INJECTED = 0.020


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def added_delay(duration: float, log=print, workdir: Path | None = None) -> dict[str, Any]:
    import zenoh

    from snpid.protocol.session import free_port
    from snpid.cli.launch import Child, plant_argv
    from snpid.plant_sim.latency import LatencyModel
    from snpid.plant_sim.options import PlantOptions
    from snpid.protocol import messages as msg
    from snpid.protocol.keys import Keys
    from snpid.protocol.session import SessionConfig
    from snpid.service.scheduler import DeadlineScheduler

    work = Path(workdir or tempfile.mkdtemp(prefix="snpid-bench-transport-"))
    port = free_port()
    lat = LatencyModel(delay=INJECTED)
    popts = PlantOptions(mode="realtime", cmd_latency=lat, odom_latency=lat, log_level="warning", watchdog=0.0)
    keys = Keys(popts.robot)
    plant_log = open(work / "plant-transport.log", "wb")
    plant = Child("plant", plant_argv(popts, port, work / "plant-transport-status.json"), stderr=plant_log)
    odom: collections.deque[tuple[bytes, float]] = collections.deque()
    alive = threading.Event()
    sent: dict[int, float] = {}
    query_rtt: list[float] = []
    try:
        session = zenoh.open(SessionConfig.client(port).to_zenoh())
        try:

            def on_odom(sample: Any) -> None:
                odom.append((sample.payload.to_bytes(), time.monotonic()))

            def on_token(sample: Any) -> None:
                if sample.kind == zenoh.SampleKind.PUT:
                    alive.set()

            watcher = session.liveliness().declare_subscriber(keys.alive_plant, on_token, history=True)
            sub = session.declare_subscriber(keys.odometry, on_odom)
            pub = session.declare_publisher(keys.wheel_cmd, congestion_control=zenoh.CongestionControl.DROP, express=True)
            if not _wait(lambda: alive.is_set() and len(odom) > 0, 30.0):
                raise RuntimeError("plant did not come up within 30 s")
            time.sleep(0.5)  # let the subscriber side settle
            odom.clear()
            sched = DeadlineScheduler(0.05, start=time.monotonic() + 0.05)
            steps = int(round(duration / 0.05))
            while sched.k < steps:
                k, _d, _now = sched.wait()
                if k >= steps:
                    break
                t = time.monotonic()
                pub.put(msg.encode(msg.WheelCommand(seq=k, sent=t, wheels=(0.0, 0.0, 0.0, 0.0))))
                sent[k] = t
            time.sleep(2 * INJECTED + 0.2)
            # query round trip, no injected delay
            for _ in range(50 if duration < 30 else 200):
                t0 = time.monotonic()
                for reply in session.get(keys.status, timeout=2.0):
                    if reply.ok is not None:
                        query_rtt.append(time.monotonic() - t0)
                time.sleep(0.02)
            for ent in (sub, pub, watcher):
                ent.undeclare()
        finally:
            session.close()
    finally:
        plant.stop(timeout=10.0)
        plant_log.close()

    decoded = []
    for payload, t_rx in odom:
        try:
            decoded.append((msg.decode_odometry(payload), t_rx))
        except msg.MessageError:
            pass
    cmd_oneway, odom_oneway, odom_publish, odom_transport, rtt = [], [], [], [], []
    acked: set[int] = set()
    for o, t_rx in decoded:
        extra = t_rx - o.sampled - INJECTED
        odom_oneway.append(extra)
        odom_publish.append(o.sent - o.sampled - INJECTED)
        odom_transport.append(t_rx - o.sent)
        if o.cmd_seq >= 0 and o.cmd_seq not in acked and o.cmd_applied is not None and o.cmd_sent is not None and o.cmd_seq in sent:
            acked.add(o.cmd_seq)
            c = o.cmd_applied - o.cmd_sent - INJECTED
            cmd_oneway.append(c)
            rtt.append(t_rx - o.cmd_sent - 2 * INJECTED - (o.sampled - o.cmd_applied))
    try:
        status = json.loads((work / "plant-transport-status.json").read_text())
        applied = status.get("latency", {})
    except (OSError, ValueError):
        applied = {}
    ms = lambda d: {k: (v * 1e3 if isinstance(v, float) else v) for k, v in d.items()}  # noqa: E731
    return {
        "injected_ms_each_way": INJECTED * 1e3,
        "commands_sent": len(sent),
        "commands_acknowledged": len(acked),
        "odometry_received": len(decoded),
        "command_one_way_added_ms": ms(dist(cmd_oneway)),
        "odometry_one_way_added_ms": ms(dist(odom_oneway)),
        "odometry_plant_publish_lag_ms": ms(dist(odom_publish)),
        "odometry_zenoh_ms": ms(dist(odom_transport)),
        "round_trip_added_ms": ms(dist(rtt)),
        "status_query_rtt_ms": ms(dist(query_rtt)),
        "plant_applied_delays": {k: (v.get("delay") if isinstance(v, dict) else v) for k, v in applied.items()} if isinstance(applied, dict) else applied,
    }


def lockstep_throughput(duration: float, log=print, workdir: Path | None = None) -> dict[str, Any]:
    from snpid.protocol.session import free_port
    from snpid.cli.harness import simulate
    from snpid.cli.launch import Child, plant_argv, run_networked
    from snpid.plant_sim.options import PlantOptions
    from snpid.service.node import ControllerNode
    from snpid.service.options import ControllerOptions

    work = Path(workdir or tempfile.mkdtemp(prefix="snpid-bench-lockstep-"))
    out: dict[str, Any] = {}
    # (a) ControllerNode here, plant child
    port = free_port()
    popts = PlantOptions(mode="lockstep", geometry="paper-sim", log_level="warning")
    plant_log = open(work / "plant-lockstep.log", "wb")
    plant = Child("plant", plant_argv(popts, port), stderr=plant_log)
    stamps: list[float] = []
    logging.getLogger("snpid.controller").setLevel(logging.WARNING)
    try:
        copts = ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="lockstep", duration=duration, port=port, startup_timeout=30.0)
        node = ControllerNode(copts, on_tick=lambda rec: stamps.append(time.perf_counter()))
        res = node.run()
    finally:
        plant.stop(timeout=10.0)
        plant_log.close()
    iv = np.diff(stamps) if len(stamps) > 1 else np.array([])
    out["node_in_this_process"] = {
        "status": res.get("status"),
        "ticks": len(stamps),
        "ticks_per_s": (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else None,
        "ticks_per_s_median_interval": 1.0 / float(np.median(iv)) if iv.size else None,
        "tick_interval_us": {k: (v * 1e6 if isinstance(v, float) else v) for k, v in dist(iv).items()},
    }
    log("  lockstep (a) done")
    # (b) both processes spawned by the launcher
    copts = ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="lockstep", duration=duration, startup_timeout=30.0)
    t0 = time.perf_counter()
    with open(work / "networked.log", "wb") as err:
        results, code = run_networked(copts, PlantOptions(mode="lockstep", log_level="warning"), workdir=work / "networked", handle_signals=False, stderr=err)
    launcher_wall = time.perf_counter() - t0
    ticks = results.get("timing", {}).get("ticks")
    wall = results.get("timing", {}).get("wall_duration")
    out["run_networked"] = {
        "status": results.get("status"),
        "exit_code": code,
        "ticks": ticks,
        "controller_wall_s": wall,
        "launcher_wall_s": launcher_wall,
        "ticks_per_s_controller_wall": (ticks / wall) if ticks and wall else None,
        "note": "controller_wall_s is the controller's timing.wall_duration (its run(): session open, waiting for the plant, the ticks, the final status query)",
    }
    log("  lockstep (b) done")
    # (c) in process
    t0 = time.perf_counter()
    sim = simulate(ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="inprocess", duration=duration), keep_records=False)
    wall_c = time.perf_counter() - t0
    out["simulate_in_process"] = {"ticks": sim.results["timing"]["ticks"], "ticks_per_s": sim.results["timing"]["ticks"] / wall_c}
    a = out["node_in_this_process"]["ticks_per_s_median_interval"]
    c = out["simulate_in_process"]["ticks_per_s"]
    out["zenoh_step_cost_per_tick_us"] = (1e6 / a - 1e6 / c) if a and c else None
    return out


def run(quick: bool = False, log=print, workdir: Path | None = None) -> dict[str, Any]:
    duration = 10.0 if quick else 60.0
    log(f"  transport: plant with {INJECTED * 1e3:g} ms each way, commands at 20 Hz for {duration:g} s")
    added = added_delay(duration, log, workdir)
    log("  transport added delay done")
    lock = lockstep_throughput(40.0 if quick else 200.0, log, workdir)
    return {"method": {"added_delay_duration_s": duration, "lockstep_duration_s": 40.0 if quick else 200.0}, "added_delay": added, "lockstep": lock}
