"""The strict decoders and the encoders against bare msgpack on the same bytes (issue 17), side by side.

Targets: ``decode_odometry`` at most 2x ``msgpack.unpackb`` of the same payload, and ``encode`` at
most 2x ``msgpack.packb`` of the same map, with the same strictness as before (every field of
the table checked, unknown fields rejected, limits on the unpacker). The payload is a real
odometry message: a sample of the in-process sinusoid run, stamped as the plant process stamps
it (monotonic times, 64-bit plant and owner ids). The readable reference decoder
(``MessageSpec.reference``, what the fast one is proven equal to) is timed too.

    python -m benchmarks.bench_decode [--quick]      # writes benchmarks/results/decode.{json,md}
    python -m benchmarks --only decode
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

import msgpack

from benchmarks.common import machine, side_by_side
from snpid.protocol import messages as M

# The thread's CPU time, not the wall clock: on a shared machine a wall-clock loop also counts the
# time the thread waited for a core (both candidates of a ratio are timed the same way, interleaved).
cpu_ns = time.thread_time_ns
TARGET = 2.0


def _loop(fn: Callable[[], Any], n: int) -> Callable[[], float]:
    def run() -> float:
        t0 = cpu_ns()
        for _ in range(n):
            fn()
        return (cpu_ns() - t0) / n

    return run


def real_odometry() -> M.Odometry:
    """A sample of a real run, stamped as a plant process stamps it."""
    from benchmarks.bench_step import recorded_run

    od = recorded_run(10.0)["odometry"][40][0]
    now = time.monotonic()
    return dataclasses.replace(od, sent=now, sampled=now - 1e-4, cmd_sent=now - 0.05, cmd_applied=now - 0.049, plant=0xB7E1_51A2_9C3D_4F60, owner=0xE5C0_17A9_44B2_8D13, cmd_seq=max(0, od.cmd_seq))


def run(quick: bool = False, log=print) -> dict[str, Any]:
    rounds, n = (7, 2000) if quick else (25, 5000)
    od = real_odometry()
    odom = M.encode(od)
    odom_map = M.ODOMETRY.to_map(od)
    cmd = M.WheelCommand(1234, time.monotonic(), (1.25, -3.5, 2.75, -0.125), None, 0xE5C0_17A9_44B2_8D13)
    cmd_bytes = M.encode(cmd)
    cmd_map = M.WHEEL_CMD.to_map(cmd)
    reply = M.StepReply(41, 2.05, (od,), od.plant, od.owner)
    reply_bytes = M.encode(reply)
    limits = M._UNPACK_LIMITS
    assert M.decode_odometry(odom) == od and M.decode_wheel_cmd(cmd_bytes) == cmd and M.decode_step_reply(reply_bytes) == reply
    groups = {
        "decode odometry": ({
            "msgpack.unpackb(payload)": _loop(lambda: msgpack.unpackb(odom), n),
            "msgpack.unpackb(payload, the decoder's limits)": _loop(lambda: msgpack.unpackb(odom, **limits), n),
            "decode_odometry(payload) (strict)": _loop(lambda: M.decode_odometry(odom), n),
            "reference decoder (the readable rule, per field)": _loop(lambda: M.decode_reference(odom, "odometry"), n),
        }, "msgpack.unpackb(payload)", "decode_odometry(payload) (strict)"),
        "decode wheel_cmd": ({
            "msgpack.unpackb(payload)": _loop(lambda: msgpack.unpackb(cmd_bytes), n),
            "decode_wheel_cmd(payload) (strict)": _loop(lambda: M.decode_wheel_cmd(cmd_bytes), n),
        }, "msgpack.unpackb(payload)", "decode_wheel_cmd(payload) (strict)"),
        "decode step_reply (one odometry)": ({
            "msgpack.unpackb(payload)": _loop(lambda: msgpack.unpackb(reply_bytes), n),
            "decode_step_reply(payload) (strict)": _loop(lambda: M.decode_step_reply(reply_bytes), n),
        }, "msgpack.unpackb(payload)", "decode_step_reply(payload) (strict)"),
        "encode odometry": ({
            "msgpack.packb(map)": _loop(lambda: msgpack.packb(odom_map), n),
            "encode(Odometry)": _loop(lambda: M.encode(od), n),
        }, "msgpack.packb(map)", "encode(Odometry)"),
        "encode wheel_cmd": ({
            "msgpack.packb(map)": _loop(lambda: msgpack.packb(cmd_map), n),
            "encode(WheelCommand)": _loop(lambda: M.encode(cmd), n),
        }, "msgpack.packb(map)", "encode(WheelCommand)"),
    }
    out: dict[str, Any] = {"method": {"rounds": rounds, "per_round": n, "payload_bytes": {"odometry": len(odom), "wheel_cmd": len(cmd_bytes), "step_reply": len(reply_bytes)}, "target_ratio": TARGET}}
    for i, (name, (candidates, reference, ours)) in enumerate(groups.items()):
        res = side_by_side(candidates, rounds, seed=21 + i, reference=reference)
        for v in res.values():
            v.pop("samples", None)
        ratio = res[ours]["ratio_to_" + reference]["median"]
        out[name] = {"rows": res, "reference": reference, "ours": ours, "ratio": ratio, "met": bool(ratio <= TARGET)}
        log(f"  {name}: {res[ours]['ns']['median'] / 1000:.2f} us, {ratio:.2f}x {reference} ({res[reference]['ns']['median'] / 1000:.2f} us)")
    return out


def render(res: dict[str, Any]) -> str:
    m = res["method"]
    lines = [
        "# Decoders and encoders against bare msgpack (issue 17)",
        "",
        f"Payloads: odometry {m['payload_bytes']['odometry']} B, wheel_cmd {m['payload_bytes']['wheel_cmd']} B, step_reply {m['payload_bytes']['step_reply']} B. "
        f"{m['rounds']} interleaved rounds of {m['per_round']} calls, timed in thread CPU time; the ratio is the median of the per-round ratios (both measured in the same round). Target <= {m['target_ratio']:g}x.",
        "",
        "| group | candidate | median us | ratio to the bare call |",
        "| --- | --- | ---: | ---: |",
    ]
    for name, g in res.items():
        if name in ("method", "machine", "section_wall_s") or not isinstance(g, dict) or "rows" not in g:
            continue
        for cand, v in g["rows"].items():
            r = v.get("ratio_to_" + g["reference"], {}).get("median")
            lines.append(f"| {name} | {cand} | {v['ns']['median'] / 1000:.2f} | {'' if r is None else f'{r:.2f}x'}{' (met)' if cand == g['ours'] and g['met'] else (' (NOT met)' if cand == g['ours'] else '')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    res = run(quick)
    res["machine"] = machine()
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "decode.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    (out / "decode.md").write_text(render(res))
    print(render(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
