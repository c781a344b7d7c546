"""Shared test fixtures: free ports, an env for subprocesses.

The suite tests the installed package (``pip install -e '.[test]'``, the README's set-up):
``snpid`` must import from the environment, never from a path the tests add.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
try:
    import snpid  # noqa: F401
except ImportError:  # pragma: no cover - a set-up error, said once
    raise SystemExit("snpid is not installed in this environment: run `pip install -e '.[test]'` first (README)") from None

_handed_out: set[int] = set()


def pick_free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago and not handed out before in this run.

    The OS may give it to someone else before it is used (a shared machine): a
    test that starts a listener on it should fail clearly, not hang, if it is taken.
    """
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((host, 0))
            port = s.getsockname()[1]
        if port not in _handed_out:
            _handed_out.add(port)
            return port
    raise RuntimeError("could not find a free port")


@pytest.fixture
def free_port() -> int:
    """One free TCP port on 127.0.0.1."""
    return pick_free_port()


@pytest.fixture
def free_ports() -> Callable[[int], list[int]]:
    """``free_ports(n)``: n distinct free TCP ports on 127.0.0.1."""
    return lambda n: [pick_free_port() for _ in range(n)]


@pytest.fixture
def subprocess_env() -> dict[str, str]:
    """The environment for ``python -m snpid...`` children: this one, with unbuffered output."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env
