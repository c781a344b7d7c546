"""Helpers for the failure-mode tests: real plant/controller processes and a foreign Zenoh client.

Used by tests/test_faults.py, test_bad_input.py, test_security.py and test_cli_errors.py.
Every process is started in its own session with its stderr in a file, and is
killed (whole process group) at teardown whatever happened. Waits are on
observable conditions (liveliness, status counters, process exit), never bare sleeps,
and each has a timeout that fails the test with the processes' stderr.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from conftest import REPO_ROOT
from snpid.protocol import messages as msg
from snpid.protocol.keys import Keys
from snpid.protocol.session import SessionConfig, endpoint

KEYS = Keys("youbot")
PY = sys.executable


def plant_cmd(port: int, *args: str) -> list[str]:
    return [PY, "-m", "snpid.plant_sim", "--port", str(port), *args]


def controller_cmd(port: int, *args: str, scenario: str = "sinusoid") -> list[str]:
    return [PY, "-m", "snpid.cli", "controller", scenario, "--port", str(port), "--controller", "pid", "--rerun", "off", "--quiet", *args]


def snpid_cmd(*args: str) -> list[str]:
    return [PY, "-m", "snpid.cli", *args]


@dataclass
class Proc:
    """A child process with its stderr captured to a file."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    stderr_path: Path
    stdout_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def poll(self) -> int | None:
        return self.popen.poll()

    def signal(self, signum: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signum)

    def wait(self, timeout: float) -> int:
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} (pid {self.pid}) still running after {timeout} s; stderr:\n{self.stderr()[-3000:]}") from None

    def json_stdout(self) -> dict[str, Any]:
        lines = [line for line in self.stdout().splitlines() if line.strip()]
        assert len(lines) == 1, f"{self.name}: stdout must hold exactly one JSON object, got {self.stdout()!r}\nstderr:\n{self.stderr()[-3000:]}"
        return json.loads(lines[0])


class Procs:
    """Starts processes for one test; ``cleanup()`` kills whatever is left (process groups)."""

    def __init__(self, tmp_path: Path, env: dict[str, str]) -> None:
        self.tmp_path, self.env = tmp_path, env
        self.started: list[Proc] = []

    def start(self, name: str, argv: list[str], cwd: Path | None = None) -> Proc:
        err = self.tmp_path / f"{name}-{len(self.started)}.stderr"
        out = self.tmp_path / f"{name}-{len(self.started)}.stdout"
        with open(err, "wb") as fe, open(out, "wb") as fo:
            popen = subprocess.Popen(argv, cwd=cwd or REPO_ROOT, env=self.env, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, start_new_session=True)
        proc = Proc(name, argv, popen, err, out)
        self.started.append(proc)
        return proc

    def stderr_of_all(self) -> str:
        return "\n".join(f"--- {p.name} (pid {p.pid}, exit {p.poll()}):\n{p.stderr()[-2500:]}" for p in self.started)

    def cleanup(self) -> None:
        for p in self.started:
            if p.popen.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    p.popen.kill()
            try:
                p.popen.wait(10)
            except subprocess.TimeoutExpired:  # pragma: no cover - reported, not hidden
                pass


@pytest.fixture
def procs(tmp_path, subprocess_env) -> Iterator[Procs]:
    ps = Procs(tmp_path, subprocess_env)
    try:
        yield ps
    finally:
        ps.cleanup()


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, procs: Procs | None = None, interval: float = 0.02) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail with the processes' stderr otherwise."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            extra = "" if procs is None else "\n" + procs.stderr_of_all()
            raise AssertionError(f"timed out after {timeout} s waiting for {what}{extra}")
        time.sleep(interval)


def children_alive(pids: Iterable[int]) -> list[int]:
    import psutil

    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


@dataclass
class Client:
    """A foreign Zenoh client (a test's own session) connected to one or more loopback ports."""

    session: Any
    odometry: list[tuple[bytes, float]] = field(default_factory=list)
    plant_alive: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    _declared: list[Any] = field(default_factory=list)

    @classmethod
    def open(cls, *ports: int, config: zenoh.Config | None = None, watch: bool = True) -> "Client":
        conf = config if config is not None else SessionConfig(connect=tuple(endpoint(p) for p in ports)).to_zenoh()
        client = cls(zenoh.open(conf))
        if watch:
            client._declared.append(client.session.declare_subscriber(KEYS.odometry, client._on_odom))
            client._declared.append(client.session.liveliness().declare_subscriber(KEYS.alive_plant, client._on_token, history=True))
        return client

    def _on_odom(self, sample: Any) -> None:
        with self.lock:
            self.odometry.append((sample.payload.to_bytes(), time.monotonic()))

    def _on_token(self, sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.plant_alive.set()
        else:
            self.plant_alive.clear()

    def odom_count(self) -> int:
        with self.lock:
            return len(self.odometry)

    def put(self, key: str, payload: bytes) -> None:
        # BLOCK: a burst of puts must not shed messages in the client's own queue (DROP would)
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def wait_subscribed(self, key: str, timeout: float = 20.0) -> None:
        """Until a remote subscriber on ``key`` is known to this session (a put before that goes nowhere)."""
        pub = self.session.declare_publisher(key)
        try:
            wait_for(lambda: pub.matching_status.matching, timeout, f"a subscriber on {key}")
        finally:
            pub.undeclare()

    def query(self, key: str, payload: bytes | None = None, timeout: float = 3.0) -> tuple[str, bytes] | None:
        """The first reply as ``("ok" | "err", bytes)``, None if nobody answered."""
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return "ok", reply.ok.payload.to_bytes()
            return "err", reply.err.payload.to_bytes()
        return None

    def status(self, timeout: float = 3.0) -> dict[str, Any] | None:
        answer = self.query(KEYS.status, timeout=timeout)
        if answer is None or answer[0] != "ok":
            return None
        return msg.decode_map(answer[1], "status")

    def close(self) -> None:
        for obj in reversed(self._declared):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._declared.clear()
        self.session.close()


@pytest.fixture
def clients() -> Iterator[Callable[..., Client]]:
    opened: list[Client] = []

    def open_client(*ports: int, **kw: Any) -> Client:
        c = Client.open(*ports, **kw)
        opened.append(c)
        return c

    yield open_client
    for c in opened:
        try:
            c.close()
        except Exception:  # noqa: BLE001
            pass


def command(seq: int, wheels: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> bytes:
    return msg.encode(msg.WheelCommand(seq=seq, sent=time.monotonic(), wheels=wheels))


def rerun_verify(path: Path) -> subprocess.CompletedProcess:
    """``rerun rrd verify PATH`` with the venv's rerun CLI."""
    from snpid.service.telemetry import rerun_executable

    return subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)


def one_line_usage_errors(cases: list[tuple[list[str], str]], env: dict[str, str], cwd: Path, batch: int = 4) -> list[str]:
    """Run ``snpid ARGS`` for each ``(ARGS, needle)``, a few at a time; what is wrong with each.

    Each must exit 2 with one line on stderr that says error and names the needle, no traceback,
    nothing on stdout, within 60 s (a usage error is found before anything runs).
    """
    failures = []
    for start in range(0, len(cases), batch):  # a few at a time on 2 cores: interpreter start-up dominates
        running = [(args, needle, subprocess.Popen(snpid_cmd(*args), cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)) for args, needle in cases[start : start + batch]]
        for args, needle, proc in running:
            try:
                out, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
                failures.append(f"snpid {' '.join(args)}: still running after 60 s (it started a run?)")
                continue
            lines = [line for line in err.splitlines() if line.strip()]
            problems = []
            if proc.returncode != 2:
                problems.append(f"exit code {proc.returncode}")
            if "Traceback" in err:
                problems.append("a traceback")
            if len(lines) != 1:
                problems.append(f"{len(lines)} lines on stderr")
            elif needle not in lines[0] or "error" not in lines[0]:
                problems.append(f"the line does not name {needle!r}")
            if out.strip():
                problems.append(f"stdout not empty: {out[:200]!r}")
            if problems:
                failures.append(f"snpid {' '.join(args)}: {', '.join(problems)}\n    stderr: {err[-600:]!r}")
    return failures
