"""Stopping a node process on SIGINT/SIGTERM without taking a lock in the signal handler.

A Python signal handler runs in the main thread between two bytecodes, possibly while that
thread holds a lock. ``threading.Event``'s lock is not reentrant, and a plant's main loop is
inside ``Event.clear``/``Event.wait`` a thousand times a second: an ``Event.set()`` in the
handler then waits for a lock its own thread holds, forever. Seen: a plant SIGTERMed after a
1 kHz run hung until the launcher's SIGKILL and lost its ``--status-out``. Here the handler only
writes the signal's number to a pipe (``os.write``: no Python lock); a watcher thread reads it
and calls ``on_signal``, which may take any lock.
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Callable, Iterable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def stop_on_signals(on_signal: Callable[[int], None], signums: Iterable[int] = STOP_SIGNALS, *, again: Callable[[int], None] | None = None) -> Callable[[], None]:
    """Call ``on_signal(signum)`` on a watcher thread for each of ``signums`` received.

    ``again``, when given, is called in the handler itself (the main thread) for every signal
    after the first, e.g. to raise ``KeyboardInterrupt`` there; it must take no lock. Call from
    the main thread (Python's rule for ``signal.signal``). Returns ``restore``: puts the
    previous handlers back and ends the watcher (signals that came before it are delivered).
    """
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    seen: list[int] = []  # list.append takes no lock

    def handler(signum: int, _frame: object) -> None:
        seen.append(signum)
        try:
            os.write(write_end, bytes([signum]))
        except BlockingIOError:  # the pipe is full: stops are already pending
            pass
        if again is not None and len(seen) > 1:
            again(signum)

    def watch() -> None:
        while True:
            try:
                got = os.read(read_end, 64)
            except OSError:
                return
            if not got:  # restore() closed the write end
                return
            for signum in got:
                on_signal(signum)

    watcher = threading.Thread(target=watch, name="snpid-signals", daemon=True)
    watcher.start()
    previous = {signum: signal.signal(signum, handler) for signum in signums}

    def restore() -> None:
        for signum, old in previous.items():
            signal.signal(signum, old)
        os.close(write_end)
        watcher.join(5.0)
        os.close(read_end)

    return restore


__all__ = ["STOP_SIGNALS", "stop_on_signals"]
