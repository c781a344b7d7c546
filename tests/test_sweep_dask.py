"""`snpid sweep --cluster`: a real Dask scheduler and two real workers on loopback, one killed mid-sweep.

Skipped (with the reason) where Dask distributed is not installed: it is the optional extra
``snpid[dask]``, which CI installs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from snpid.cli import sweep as sw

pytestmark = pytest.mark.integration
distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed (pip install 'snpid[dask]')")

VOLATILE = ("wall",)


def _start(argv, log: Path) -> subprocess.Popen:
    handle = log.open("w")
    return subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.fixture
def cluster(tmp_path, free_port):
    """``dask scheduler`` and two ``dask worker --nthreads 1 --no-nanny`` processes on 127.0.0.1."""
    address = f"tcp://127.0.0.1:{free_port}"
    procs = [_start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(free_port), "--no-dashboard"], tmp_path / "scheduler.log")]
    for i in range(2):
        procs.append(_start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}"], tmp_path / f"worker{i}.log"))
    try:
        client = distributed.Client(address, timeout="60s", set_as_default=False)
        client.wait_for_workers(2, timeout=120)
        yield address, client, procs
    finally:
        try:
            client.close()
        except Exception:  # noqa: BLE001 - the fixture must stop the processes whatever happened
            pass
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


def _strip(rows):
    return {r["key"]: {k: v for k, v in r.items() if k not in VOLATILE} for r in rows}


def test_sweep_on_a_dask_cluster_survives_a_lost_worker_and_resumes(tmp_path, cluster) -> None:
    address, client, procs = cluster
    spec = sw.SweepSpec(scenarios=["sinusoid"], controllers=["pid", "hr-pidnn"], latency=[0.0, 0.02, 0.04, 0.06], seeds=1, duration=25.0, engine="inprocess", workers=1)
    local = sw.run_sweep(spec, tmp_path / "local", progress=False)

    out = tmp_path / "cluster"
    result: dict = {}

    def run() -> None:
        try:
            result["rows"] = sw.run_sweep(spec, out, progress=False, cluster=client)
        except BaseException as exc:  # noqa: BLE001 - reported by the test below
            result["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    # kill a worker while it is running a cell: the scheduler must run that cell again elsewhere
    victim, key = None, None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and victim is None:
        for worker, keys in client.processing().items():
            if keys:
                info = client.scheduler_info()["workers"][worker]
                victim, key = info["name"], keys[0]
                break
        time.sleep(0.05)
    assert victim is not None, "no task was ever processing"
    procs[1 + int(str(victim)[1:])].send_signal(signal.SIGKILL)
    thread.join(300)
    assert not thread.is_alive() and "error" not in result, result.get("error")
    rows = result["rows"]
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8 and all(r["status"] == "ok" for r in rows)
    assert _strip(rows) == _strip(local)  # identical to the local run, the re-run cell included
    assert len(client.scheduler_info()["workers"]) == 1  # the victim is gone: the work finished on the other

    # resume through the cluster: nothing left to run, nothing counted twice
    again = sw.run_sweep(spec, out, progress=False, cluster=client)
    assert _strip(again) == _strip(local)
    assert len((out / "runs.jsonl").read_text().splitlines()) == 8


def test_batch_engine_on_the_cluster(tmp_path, cluster) -> None:
    address, client, _procs = cluster
    spec = sw.SweepSpec(scenarios=["sinusoid"], controllers=["pid", "ekf-snpid", "bp-pidnn"], latency=[0.0, 0.03], jitter=[0.0, 0.01], seeds=2, duration=3.0, engine="batch", batch_size=4, grid=["kp[x,y]=0.2,0.3"])
    local = sw.run_sweep(spec, tmp_path / "local", progress=False)
    remote = sw.run_sweep(spec, tmp_path / "cluster", progress=False, cluster=client)
    assert _strip(remote) == _strip(local)
    assert {r["engine"] for r in remote} == {"batch", "inprocess"}


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path, free_port, subprocess_env) -> None:
    proc = subprocess.run([sys.executable, "-m", "snpid.cli", "sweep", "--out", str(tmp_path), "--controllers", "pid", "--cluster", f"tcp://127.0.0.1:{free_port}"], env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0] and "Traceback" not in proc.stderr
