"""The lockstep schedule, shared by the in-process harness and the lockstep controller node.

In lockstep the plant owns simulated time. The controller asks it to advance one
period per tick: ``step(StepRequest(seq, t, t + T, command))`` returns the
odometry delivered by ``t + T``. The first request (``seq`` 0, ``t = until = 0``,
no command) only samples and returns what is deliverable at time 0.

``step`` is ``YoubotPlant.lockstep_step`` in process, and a Zenoh query carrying
the encoded request over the network. Both run this one function, so the two
produce the same trajectory by construction; the networked shell can only add
encode/decode, which is exact for float64.
"""

from __future__ import annotations

from typing import Callable

from snpid.protocol.messages import StepReply, StepRequest
from snpid.service.loop import ControlLoop
from snpid.service.records import TickRecord

StepFn = Callable[[StepRequest], StepReply]


def run_lockstep(
    loop: ControlLoop,
    steps: int,
    period: float,
    step: StepFn,
    on_tick: Callable[[TickRecord], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> int:
    """Run ``steps`` control ticks at ``t = k * period``; return the ticks done."""
    reply = step(StepRequest(seq=0, t=0.0, until=0.0, command=None))
    odometry = reply.odometry
    for k in range(steps):
        if should_stop is not None and should_stop():
            return k
        t = k * period
        cmd, record = loop.tick(t, odometry)
        if on_tick is not None:
            on_tick(record)
        reply = step(StepRequest(seq=k + 1, t=t, until=(k + 1) * period, command=cmd))
        odometry = reply.odometry
    return steps
