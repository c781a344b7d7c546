"""What-if measurements: possible speed-ups of code this suite does not own, measured side by side.

Each row times the current code and a variant, interleaved (``common.side_by_side``);
the variant is applied by monkeypatching in this process only, or by timing an
equivalent construct. Nothing here changes the project's code: the results
are suggestions with a measured gain (docs/benchmarks.md, "Suggestions").
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import msgpack

from benchmarks.bench_step import recorded_run
from benchmarks.common import side_by_side
from snpid.protocol import messages as M
from snpid.service.options import ControllerOptions, build_loop

perf_ns = time.perf_counter_ns


def _tick_timer(rec: dict[str, Any], patch: str | None):
    loop, _ = build_loop(ControllerOptions(scenario="sinusoid", controller="ekf-snpid", mode="inprocess"))
    times, odoms = rec["times"], rec["odometry"]
    packer = msgpack.Packer(use_bin_type=True)
    original_packb = M.msgpack.packb
    original_state = [c.state for c in loop.controllers]

    def run() -> float:
        loop.reset(0.0)
        if patch == "packer":
            M.msgpack.packb = lambda body, **kw: packer.pack(body)
        elif patch == "lazy_states":
            for c in loop.controllers:
                last = {"saturated": 0.0}
                c.state = lambda last=last: last  # type: ignore[method-assign]
        tick, enc = loop.tick, M.encode
        try:
            t0 = perf_ns()
            for t, od in zip(times, odoms):
                cmd, _r = tick(t, od)
                enc(cmd)
            return (perf_ns() - t0) / len(times)
        finally:
            M.msgpack.packb = original_packb
            for c, st in zip(loop.controllers, original_state):
                c.state = st  # type: ignore[method-assign]

    return run


def _loop(fn, n: int = 2000):
    def run() -> float:
        t0 = perf_ns()
        for _ in range(n):
            fn()
        return (perf_ns() - t0) / n

    return run


@dataclasses.dataclass(slots=True)
class _PlainCommand:
    seq: int
    sent: float
    wheels: Any
    twist: Any = None


def run(quick: bool = False, log=print) -> dict[str, Any]:
    rounds = 6 if quick else 20
    rec = recorded_run(30.0 if quick else None)
    out: dict[str, Any] = {}
    out["tick_encode"] = side_by_side(
        {
            "current": _tick_timer(rec, None),
            "encode with one reused msgpack.Packer": _tick_timer(rec, "packer"),
            "controller state() not built per tick (upper bound)": _tick_timer(rec, "lazy_states"),
        },
        rounds,
        seed=11,
        reference="current",
    )
    w = (1.0, -2.0, 3.0, -4.0)
    isf = math.isfinite
    body = {"v": 1, "type": "wheel_cmd", "seq": 1, "sent": 0.1, "wheels": list(w), "twist": None}
    packer = msgpack.Packer(use_bin_type=True)
    od = rec["odometry"][10][0]
    payload = M.encode(od)
    from collections.abc import Mapping

    params = {"kp": 0.3, "ki": {"x": 0.2, "y": 0.2, "theta": 0.1}}
    out["micro"] = side_by_side(
        {
            "WheelCommand(...) (slots dataclass, its own __init__)": _loop(lambda: M.WheelCommand(seq=1, sent=0.1, wheels=w)),
            "non-frozen slots dataclass, same fields": _loop(lambda: _PlainCommand(1, 0.1, w)),
            "all(math.isfinite(x) for x in wheels)": _loop(lambda: all(math.isfinite(x) for x in w)),
            "math.isfinite(w0 + w1 + w2 + w3)": _loop(lambda: isf(w[0] + w[1] + w[2] + w[3])),
            "msgpack.packb(body) (new Packer per call)": _loop(lambda: msgpack.packb(body, use_bin_type=True)),
            "Packer.pack(body) (reused)": _loop(lambda: packer.pack(body)),
            "decode_odometry(payload) (strict)": _loop(lambda: M.decode_odometry(payload)),
            "msgpack.unpackb(payload) alone": _loop(lambda: msgpack.unpackb(payload, raw=False)),
            "isinstance(v, typing.Mapping) x 2": _loop(lambda: (isinstance(params["kp"], Mapping), isinstance(params["ki"], Mapping))),
            "isinstance(v, dict) x 2": _loop(lambda: (isinstance(params["kp"], dict), isinstance(params["ki"], dict))),
        },
        rounds,
        seed=12,
    )
    log("  what-if done")
    return {"method": {"rounds": rounds, "note": "variants applied by monkeypatching in this process or timed as equivalent constructs; the project's code is unchanged"}, **out}
