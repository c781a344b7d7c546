"""The bare round trip's server: a plain Zenoh queryable answering every query with 150 bytes.

``python -m benchmarks.roundtrip_child PORT`` listens on loopback PORT, declares ``bench/rtt``
(the reply sent from Zenoh's callback, nothing else done), prints ``ready`` and runs until its
stdin closes. It is the reference a lockstep step is measured against: one query round trip
between two Python processes with a payload of a step's size, and no work.
"""

from __future__ import annotations

import sys

PAYLOAD = bytes(150)
KEY = "bench/rtt"


def main(port: int) -> None:
    import zenoh

    from snpid.protocol.session import SessionConfig

    with zenoh.open(SessionConfig.plant(port).to_zenoh()) as session:
        queryable = session.declare_queryable(KEY, lambda query: query.reply(KEY, PAYLOAD))
        print("ready", flush=True)
        sys.stdin.read()
        queryable.undeclare()


if __name__ == "__main__":
    main(int(sys.argv[1]))
