"""Flood: the largest garbage rate the plant sustains with its odometry on time.

A real plant process runs in real time (20 Hz odometry, port 0, its endpoint read from
``--endpoint-out``). Flooder processes (plain Zenoh sessions, like a foreign client) publish
``\\xc1`` (never msgpack) on ``snpid/<robot>/base/wheel_cmd`` at a paced offered rate, split over
``FLOODERS`` processes, for ``seconds`` per step of a ladder of rates, the last step unpaced (as
fast as they can). Meanwhile this process receives the odometry and records each message's
receive time (one host's monotonic clock, the plant's ``sampled`` is comparable).

Per rate: offered (what the flooders' ``put`` returned from; DROP congestion control may shed
some before the wire), taken (the plant's ``rejected.malformed`` plus what its bounded inbox
dropped, from ``status``), the odometry received against the expected ``20 x seconds``, the
gaps between consecutive odometry messages (p99, max) and the publish lateness
``received - sampled`` (p99, max), the plant's RSS growth and CPU. **On time** means: at least
95 % of the expected odometry received, no gap over two periods (100 ms), lateness p99 under one
period (50 ms). The result is the largest offered rate on time. The flooders and the plant share
the machine's two cores, so this measures the plant under a local attack, the worst case.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from benchmarks.common import child_env, dist

FLOODERS = 2
PERIOD = 0.05

_FLOODER = textwrap.dedent(
    """
    import sys, time, zenoh
    from snpid.protocol.session import SessionConfig
    endpoint, key, rate, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    with zenoh.open(SessionConfig(connect=(endpoint,)).to_zenoh()) as session:
        pub = session.declare_publisher(key)
        while not pub.matching_status.matching:
            time.sleep(0.01)
        print("ready", flush=True)
        sys.stdin.readline()  # go
        n, batch = 0, 100
        t0 = time.monotonic()
        end = t0 + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if rate > 0 and n > rate * (now - t0):  # ahead of the pace: wait for it
                time.sleep(min(0.001, n / rate - (now - t0)))
                continue
            for _ in range(batch):
                pub.put(b"\\xc1")
            n += batch
        print(n, time.monotonic() - t0, flush=True)
    """
)


def _status(session: Any, key: str) -> dict[str, Any]:
    from snpid.protocol import messages as msg

    for reply in session.get(key, timeout=5.0):
        if reply.ok is not None:
            return msg.decode_map(reply.ok.payload.to_bytes(), "status")
    raise RuntimeError("the plant did not answer status")


def run(quick: bool, log: Callable[[str], None], work: Path | None = None) -> dict[str, Any]:
    import psutil
    import zenoh

    from snpid.protocol import messages as msg
    from snpid.protocol.keys import Keys
    from snpid.protocol.session import SessionConfig

    seconds = 3.0 if quick else 6.0
    ladder = [10_000, 30_000, 60_000, 100_000, 150_000, 0] if not quick else [20_000, 80_000, 0]  # 0: unpaced
    work = Path(work or tempfile.mkdtemp(prefix="snpid-flood-"))
    work.mkdir(parents=True, exist_ok=True)
    endpoint_file = work / "flood-plant-endpoint.json"
    endpoint_file.unlink(missing_ok=True)
    script = work / "flooder.py"
    script.write_text(_FLOODER)
    keys = Keys("youbot")
    env = child_env()
    plant = subprocess.Popen([sys.executable, "-m", "snpid.plant_sim", "--port", "0", "--endpoint-out", str(endpoint_file), "--log-level", "error"], env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out: dict[str, Any] = {"method": {"seconds_per_rate": seconds, "flooders": FLOODERS, "on_time": "received >= 95 % of 20 Hz, no gap > 100 ms, lateness p99 < 50 ms"}, "rates": []}
    try:
        deadline = time.monotonic() + 30
        while not endpoint_file.exists():
            if time.monotonic() > deadline or plant.poll() is not None:
                raise RuntimeError("the plant did not start")
            time.sleep(0.05)
        endpoint = json.loads(endpoint_file.read_text())["endpoint"]
        proc = psutil.Process(plant.pid)
        received: list[tuple[float, float]] = []
        lock = threading.Lock()

        def on_odom(sample: Any) -> None:
            t_rx = time.monotonic()
            o = msg.decode_odometry(sample.payload.to_bytes())
            with lock:
                received.append((t_rx, o.sampled))

        with zenoh.open(SessionConfig(connect=(endpoint,)).to_zenoh()) as session:
            sub = session.declare_subscriber(keys.odometry, on_odom)
            time.sleep(1.0)
            for rate in ladder:
                flooders = [subprocess.Popen([sys.executable, str(script), endpoint, keys.wheel_cmd, str(rate / FLOODERS), str(seconds)], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) for _ in range(FLOODERS)]
                for f in flooders:
                    assert f.stdout is not None and f.stdout.readline().strip() == "ready"
                before = _status(session, keys.status)
                rss0, cpu0 = proc.memory_info().rss, sum(proc.cpu_times()[:2])
                with lock:
                    received.clear()
                t0 = time.monotonic()
                for f in flooders:
                    assert f.stdin is not None
                    f.stdin.write("\n")
                    f.stdin.flush()
                offered = 0
                for f in flooders:
                    n, _ = f.communicate(timeout=seconds + 60)[0].split()
                    offered += int(n)
                t1 = time.monotonic()
                time.sleep(0.3)  # what is still in flight
                after = _status(session, keys.status)
                rss1, cpu1 = proc.memory_info().rss, sum(proc.cpu_times()[:2])
                with lock:
                    rx = [r for r in received if t0 <= r[0] <= t1]
                times = np.array([r[0] for r in rx])
                late = np.array([r[0] - r[1] for r in rx])
                gaps = np.diff(times) if times.size > 1 else np.zeros(0)
                took = (after["counters"]["rejected"]["malformed"] - before["counters"]["rejected"]["malformed"]) + sum(after["node"]["inbox_dropped"].values()) - sum(before["node"]["inbox_dropped"].values())
                expected = (t1 - t0) / PERIOD
                row = {
                    "offered_per_s": offered / (t1 - t0),
                    "paced_at_per_s": rate or None,
                    "taken_per_s": took / (t1 - t0),
                    "inbox_dropped": sum(after["node"]["inbox_dropped"].values()) - sum(before["node"]["inbox_dropped"].values()),
                    "odometry_received": int(times.size),
                    "odometry_expected": expected,
                    "gap_ms": dist(gaps * 1e3),
                    "lateness_ms": dist(late * 1e3),
                    "plant_rss_growth_mb": (rss1 - rss0) / 1e6,
                    "plant_cpu_share": (cpu1 - cpu0) / (t1 - t0),
                }
                row["on_time"] = bool(times.size >= 0.95 * expected and gaps.size and gaps.max() <= 2 * PERIOD and np.percentile(late, 99) < PERIOD)
                out["rates"].append(row)
                log(f"  offered {row['offered_per_s']:>9,.0f}/s (taken {row['taken_per_s']:>9,.0f}/s): odometry {row['odometry_received']}/{expected:.0f}, gap max {row['gap_ms']['max']:.1f} ms, lateness p99 {row['lateness_ms']['p99']:.2f} ms, RSS {row['plant_rss_growth_mb']:+.1f} MB, plant CPU {100 * row['plant_cpu_share']:.0f} %: {'on time' if row['on_time'] else 'LATE'}")
            sub.undeclare()
    finally:
        plant.terminate()
        try:
            plant.wait(10)
        except subprocess.TimeoutExpired:
            plant.kill()
    on_time = [r["offered_per_s"] for r in out["rates"] if r["on_time"]]
    out["largest_on_time_per_s"] = max(on_time) if on_time else None
    return out


if __name__ == "__main__":  # python -m benchmarks.bench_flood [--quick]
    print(json.dumps(run("--quick" in sys.argv, print), indent=1, default=str))
