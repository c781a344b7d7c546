"""Zenoh session configuration: loopback-only peers unless the user says otherwise.

The default is deliberately closed (see ``../shared/dependency-notes.md``): peer
mode, no multicast scouting, no gossip, explicit ``tcp/127.0.0.1`` endpoints. The
plant listens on ``port``; the controller connects to it (and may listen on its
own port so third-party tools can reach it too). Connect retry starts at 100 ms
so start order does not matter. A user JSON5 file replaces all of this, for a
router, another host or TLS (see README, "Security").

:data:`SESSION_OPTIONS` declares the flags that say where a process's session goes
(``--robot``, ``--port``, ``--host``, ``--zenoh-config``, ``--listen-port``) once, for every
command that offers them; :func:`check_config_file` is the one check of a ``--zenoh-config`` file.
"""

from __future__ import annotations

import json
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from snpid.protocol.keys import DEFAULT_ROBOT, check_robot_id
from snpid.protocol.options import Option, OptionTable, port

if TYPE_CHECKING:  # Zenoh is imported by the functions that need it: the in-process path never loads it
    import zenoh

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 7447  # the plant's Zenoh TCP port unless told otherwise
# Both peers decode what arrives on Zenoh's callback threads, holding the GIL (under a flood: all
# the time); the thread that publishes the odometry or runs the control tick gets it back within
# Python's switch interval. Each process sets it to this, not Python's 5 ms
# (benchmarks/bench_flood.py: odometry lateness p99 under an unpaced flood 57 -> 13 ms, one run each).
SWITCH_INTERVAL = 0.001  # s (sys.setswitchinterval)


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """Where a process listens and what it connects to.

    Parameters
    ----------
    listen : list of str
        Zenoh endpoints to listen on, e.g. ``["tcp/127.0.0.1:7447"]``.
    connect : list of str
        Endpoints to connect to.
    config_file : Path or None
        A Zenoh JSON5 configuration that replaces the default entirely.
    adminspace : bool
        Open Zenoh's admin space, read-only: the one place Zenoh 1.10's Python API tells the
        port a listener on port 0 was given (:func:`bound_endpoints`). A plant on ``--port 0``
        needs it; on loopback it shows nothing a local process could not see anyway.
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    adminspace: bool = False

    @classmethod
    def plant(cls, port: int, host: str = LOOPBACK, config_file: Path | None = None) -> "SessionConfig":
        """The plant's default: listen on ``tcp/host:port`` (port 0: any free one, see :func:`bound_endpoints`)."""
        return cls(listen=(endpoint(port, host, listen=True),), config_file=config_file, adminspace=port == 0)

    @classmethod
    def client(cls, port: int, host: str = LOOPBACK, listen_port: int | None = None, config_file: Path | None = None) -> "SessionConfig":
        """A controller or tool: connect to the plant at ``tcp/host:port``."""
        listen = () if listen_port is None else (endpoint(listen_port, LOOPBACK),)
        return cls(listen=listen, connect=(endpoint(port, host),), config_file=config_file)

    def to_zenoh(self) -> "zenoh.Config":
        """Build the ``zenoh.Config``."""
        import zenoh

        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise FileNotFoundError(f"Zenoh config file not found: {path}")
            return zenoh.Config.from_file(str(path))
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        # Fast reconnect: the default back-off delays the first message by ~2.5 s
        # when the connecting side starts first.
        conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}))
        # connect/timeout_ms stays at Zenoh's default: with 0 a peer whose
        # endpoint is not up yet at open() never retries (measured with 1.10.2:
        # a client started before the plant never connected). open() still
        # returns in ~0.5 s without the peer; start-up is gated on liveliness.
        conf.insert_json5("connect/exit_on_failure", "false")
        if self.adminspace:
            conf.insert_json5("adminspace", json.dumps({"enabled": True, "permissions": {"read": True, "write": False}}))
        return conf


def endpoint(port: int, host: str = LOOPBACK, *, listen: bool = False) -> str:
    """``tcp/host:port``, validating the port (0, any free one, only to ``listen`` on)."""
    if not isinstance(port, int) or isinstance(port, bool) or not ((0 if listen else 1) <= port < 65536):
        raise ValueError(f"invalid port {port!r}: must be {'0 (any) or ' if listen else ''}1-65535")
    return f"tcp/{host}:{port}"


def bound_endpoints(session: "zenoh.Session", timeout: float = 2.0) -> list[str]:
    """The endpoints ``session`` really listens on (a port 0 resolved), from its own admin space.

    Needs the session opened with ``SessionConfig(adminspace=True)``; [] if the admin space
    does not answer.
    """
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/**", timeout=timeout):
        if reply.ok is None or not str(reply.ok.key_expr).endswith(f"{zid}/peer") and not str(reply.ok.key_expr).endswith(f"{zid}/router"):
            continue
        try:
            return [str(loc) for loc in json.loads(reply.ok.payload.to_bytes()).get("locators", [])]
        except (ValueError, AttributeError):
            return []
    return []


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that was free on ``host`` a moment ago (bind to 0 and read it back)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def open_session(config: SessionConfig) -> "zenoh.Session":
    """Open a Zenoh session. Close it (``with`` or ``.close()``): an open session can hang exit."""
    import zenoh

    return zenoh.open(config.to_zenoh())


def wait_for_subscriber(publisher: "zenoh.Publisher", timeout: float, poll: float = 0.01) -> bool:
    """Whether a subscriber matches ``publisher`` within ``timeout`` s.

    A plant declares its command subscriber before its liveliness token, so once the token is
    seen the subscriber is known, unless the plant's access control refused to declare it to
    this session (a certificate allowed to watch, not to command): then every command would
    be dropped unseen. (Issue 18.)
    """
    end = time.monotonic() + timeout
    while True:
        status = publisher.matching_status
        if getattr(status, "matching", status):  # a MatchingStatus in 1.10 (the stub says bool)
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(poll)


def check_config_file(path: str | Path) -> Path:
    """A Zenoh JSON5 configuration file that exists and parses; ValueError (one line, naming it) otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"file not found: {str(p)!r}")
    import zenoh

    try:
        zenoh.Config.from_file(str(p))
    except Exception as exc:  # noqa: BLE001 - Zenoh's parse errors are multi-line ZErrors: keep one line
        raise ValueError(f"{str(p)!r} is not a valid Zenoh configuration: {' '.join(str(exc).split())[:300]}") from None
    return p


SESSION_PANEL = "Session (where the Zenoh session goes)"
SESSION_OPTIONS = OptionTable(
    [
        Option("robot", "--robot", DEFAULT_ROBOT, "Robot id: every key lives under snpid/<robot>/.", parse=check_robot_id, metavar="ID", panel=SESSION_PANEL),
        Option("port", "--port", DEFAULT_PORT, "The plant's Zenoh TCP port: the plant listens on it, a controller connects to it.", parse=port, metavar="PORT", panel=SESSION_PANEL),
        Option("host", "--host", LOOPBACK, "The plant's address: where the plant listens, where a controller connects (loopback unless you say otherwise).", metavar="ADDR", panel=SESSION_PANEL),
        Option("zenoh_config", "--zenoh-config", None, "A Zenoh JSON5 configuration file that replaces the loopback default (a router, another host, TLS); checked before anything starts.", parse=check_config_file, metavar="FILE", panel=SESSION_PANEL),
        Option("listen_port", "--listen-port", None, "A controller also listens on 127.0.0.1:PORT, so tools can reach it.", parse=port, metavar="PORT", panel=SESSION_PANEL),
    ]
)
