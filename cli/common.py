"""Small shared pieces of the CLI: argument parsing and one-line errors."""

from __future__ import annotations

import json
import math
import sys
from typing import Any, NoReturn

from snpid.plant_sim.latency import parse_duration
from snpid.protocol.options import UsageError


class CliError(UsageError):
    """A bad argument or config value: printed as one line, exit code 2."""


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``snpid: error: message`` to stderr and exit with ``code``."""
    print(f"snpid: error: {message}", file=sys.stderr)
    raise SystemExit(code)


def seconds(text: str | None, what: str, *, bare_unit: str = "s") -> float | None:
    """Parse a duration (``50ms``, ``0.2s``, ``40``); a bare number is in ``bare_unit``."""
    if text is None:
        return None
    raw = str(text).strip()
    try:
        if bare_unit == "s" and _is_number(raw):
            value = float(raw)
        else:
            value = parse_duration(raw)
    except ValueError as exc:
        raise CliError(f"{what}: {exc}") from None
    if not math.isfinite(value) or value < 0:
        raise CliError(f"{what} must be a non-negative duration, got {text!r}")
    return value


def _is_number(raw: str) -> bool:
    try:
        float(raw)
    except ValueError:
        return False
    return True


def parse_params(items: list[str] | None) -> dict[str, Any]:
    """``KEY=VALUE`` pairs; VALUE is JSON (``0.3``, ``[0.1,0.01,0.1]``, ``{"x":1,"y":1,"theta":0.5}``) or a bare string."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise CliError(f"--param expects KEY=VALUE, got {item!r}")
        key, _, raw = item.partition("=")
        key = key.strip()
        if not key:
            raise CliError(f"--param has an empty key in {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key] = value
    return out
