"""Logging bad input without flooding the log: every occurrence counted, only some written.

Both peers reject malformed messages (a counter per error code, never a crash); under an
attack or a broken peer a line per message would drown everything else. The rule, per key
(e.g. ``"wheel_cmd:malformed"``): the first ``first`` occurrences are logged, then every
``every``-th, each line carrying the running count. No clock: the same input gives the same
lines, and the counts (``counts``) are exact whatever was written.
"""

from __future__ import annotations

import logging
from typing import Callable


class RateLimitedLog:
    """Warn about the first ``first`` occurrences of each key, then every ``every``-th, with their count."""

    def __init__(self, logger: logging.Logger, first: int = 5, every: int = 100) -> None:
        if first < 0 or every < 1:
            raise ValueError(f"first must be >= 0 and every >= 1, got {first}, {every}")
        self.logger, self.first, self.every = logger, first, every
        self.counts: dict[str, int] = {}

    def logs(self, n: int) -> bool:
        """Whether the ``n``-th occurrence (from 1) of a key is written."""
        return n <= self.first or n % self.every == 0

    def __call__(self, key: str, text: str | Callable[[], str]) -> bool:
        """Count one occurrence of ``key``; log ``text`` if the rule says so. Returns whether it was logged.

        ``text`` may be a callable, called only for the lines written: under a flood, formatting
        every message would cost more than rejecting it.
        """
        n = self.counts.get(key, 0) + 1
        self.counts[key] = n
        if not self.logs(n):
            return False
        if callable(text):
            text = text()
        more = f"; from now on one in {self.every} is logged" if n == self.first else ""
        self.logger.warning("%s (#%d%s)", text, n, more)
        return True
