"""The real-time plant's record of the delays it applied stays bounded however long it runs.

Memory: a delivery queue with the plant node's spilling column keeps at most one spill's worth
in memory. Live status: past ``LIVE_EXACT_MAX`` delays it is answered by a fixed-size histogram
that never reads the recorded delays (so its cost does not depend on how many there are), within
its stated resolution of the exact summary. The exact summary (status-out, results) of spilled
delays is the in-memory one, to the bit. Nothing here measures time: costs are structural.
"""

from __future__ import annotations

import json
import math
import random
from array import array

import jsonschema
import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snpid.cli.batch import fast_delay_summary
from snpid.plant_sim.latency import LIVE_EXACT_MAX, DelayHistogram, DeliveryQueue, LatencyModel, exact_delay_summary
from snpid.plant_sim.node import PlantNode
from snpid.plant_sim.options import PlantOptions
from snpid.protocol import messages as msg
from snpid.protocol import schema as wire
from snpid.protocol.samples import spilling_columns

SMALL_SPILL = 1024  # bytes: 128 delays in memory, the rest in the file


class AppendOnly:
    """Stands in for ``DeliveryQueue.delays``: takes appends, refuses to be read."""

    def __init__(self) -> None:
        self.n = 0

    def append(self, value: float) -> None:
        self.n += 1

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        raise AssertionError("the live summary read the recorded delays")

    def __array__(self, *args, **kwargs):
        raise AssertionError("the live summary read the recorded delays")


def _feed(queue: DeliveryQueue, n: int, spacing: float = 1e-3) -> None:
    for i in range(n):
        queue.push(i, i * spacing)
    queue.pop_due(math.inf)


def test_a_queue_with_a_spilling_column_keeps_bounded_memory() -> None:
    queue: DeliveryQueue[int] = DeliveryQueue(LatencyModel(delay=0.02, jitter=0.01), seed=3)
    queue.delays = spilling_columns(spill_bytes=SMALL_SPILL)("d", 1)
    queue.live = DelayHistogram()
    _feed(queue, 20_000)
    assert len(queue.delays) == queue.delivered == 20_000
    assert len(queue.delays.buf) < SMALL_SPILL // 8 and queue.delays.spilled_rows > 19_000  # what stays in memory is one spill's worth
    assert len(queue.live.counts) == DelayHistogram.BUCKETS  # fixed, whatever was fed
    assert queue.stats()["delay"] == fast_delay_summary(np.asarray(queue.delays.values()))


def test_the_live_summary_never_reads_the_delays_past_the_exact_limit() -> None:
    """Up to LIVE_EXACT_MAX delays the live summary is the exact one; beyond, the histogram's,
    computed from its fixed-size counts alone (the recorded delays are not touched)."""
    queue: DeliveryQueue[int] = DeliveryQueue(LatencyModel(delay=0.05, jitter=0.02), seed=1)
    queue.live = DelayHistogram()
    _feed(queue, LIVE_EXACT_MAX)
    assert queue.stats(exact=False)["delay"] == queue.stats()["delay"] and queue.stats()["delay"]["method"] == "exact"
    exact_so_far = exact_delay_summary(queue.delays)
    queue.delays = AppendOnly()  # from here on, reading it fails the test
    queue.delays.n = queue.delivered
    _feed(queue, 2_000)
    live = queue.stats(exact=False)["delay"]
    assert live["method"] == "histogram" and live["resolution"] == DelayHistogram.RESOLUTION == 1 / 512
    assert live["count"] == live["n"] == queue.delivered == LIVE_EXACT_MAX + 2_000
    assert set(live) == set(exact_so_far) | {"resolution"}
    with pytest.raises(AssertionError, match="read the recorded delays"):
        queue.stats(exact=True)  # the exact summary does read them: the sentinel works


def _bound(exact: float) -> float:
    """What the histogram guarantees for a percentile: relative 1/512, absolute 2**-20 s below 2**-20 s (plus rounding)."""
    return DelayHistogram.RESOLUTION * abs(exact) + 2.0**DelayHistogram.E_MIN + 1e-12 * abs(exact)


delays = st.one_of(st.just(0.0), st.floats(min_value=0.0, max_value=1e4, allow_nan=False), st.floats(min_value=1e-3, max_value=0.2))


@settings(max_examples=80, deadline=None)
@given(st.lists(delays, min_size=1, max_size=400))
def test_the_histogram_summary_is_within_its_resolution_of_the_exact_one(values: list[float]) -> None:
    h = DelayHistogram()
    for v in values:
        h.add(v)
    live, exact = h.summary(), exact_delay_summary(values)
    assert live["n"] == exact["n"] and live["min"] == exact["min"] and live["max"] == exact["max"]  # exact
    for key in ("p50", "p90", "p99"):
        assert abs(live[key] - exact[key]) <= _bound(exact[key]), key
    assert live["mean"] == pytest.approx(exact["mean"], rel=1e-9, abs=1e-12)
    assert live["std"] == pytest.approx(exact["std"], rel=1e-6, abs=1e-9 * max(1.0, exact["max"]))


@given(st.one_of(st.floats(min_value=0.0, allow_nan=False), st.sampled_from([0.0, 2.0**-21, 2.0**-20, 2.0**-19, 0.05, 2.0**13, 2.0**14, 2.0**15, math.inf])))
def test_every_delay_is_counted_in_the_bucket_whose_edges_hold_it(d: float) -> None:
    h = DelayHistogram()
    h.add(d)
    [b] = [i for i, c in enumerate(h.counts) if c]
    assert b == DelayHistogram.bucket(d)  # add() inlines bucket()
    lo, hi = DelayHistogram.edges(b)
    assert lo <= d < hi or d == lo == hi == 0.0 or (b == DelayHistogram.BUCKETS - 1 and d == hi == math.inf)
    if 2 <= b < DelayHistogram.BUCKETS - 1:
        assert (hi - lo) <= DelayHistogram.RESOLUTION * d  # the stated resolution


def test_a_constant_delay_is_reported_exactly_by_the_histogram() -> None:
    h = DelayHistogram()
    for _ in range(1000):
        h.add(0.05)
    s = h.summary()
    assert s["min"] == s["p50"] == s["p90"] == s["p99"] == s["max"] == 0.05 and s["std"] == 0.0
    zero = DelayHistogram()
    zero.add(0.0)
    assert zero.summary()["p99"] == 0.0 and DelayHistogram().summary()["p50"] is None


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), max_size=3000), st.randoms(use_true_random=False))
def test_the_exact_summary_of_spilled_delays_is_the_summary_of_all_of_them(values: list[float], rnd: random.Random) -> None:
    """What status-out and the results report: a spilled column, in delivery order, gives the bits
    the batch engine's summary of the same delays gives (sorted first, so order does not matter)."""
    shuffled = list(values)
    rnd.shuffle(shuffled)
    column = spilling_columns(spill_bytes=SMALL_SPILL)("d", 1)
    column.extend(shuffled)
    assert exact_delay_summary(column) == fast_delay_summary(np.array(values)) == exact_delay_summary(array("d", values))


def _node_with(n: int) -> PlantNode:
    """A real-time plant node (no session opened) whose odometry queue delivered ``n`` messages."""
    node = PlantNode(PlantOptions(odom_latency=LatencyModel(delay=0.003, jitter=0.001), cmd_latency=LatencyModel(delay=0.01)))
    queue = node.plant.odom_queue
    t0 = node.plant.t
    for i in range(n):
        queue.push(None, t0 + i * 1e-3)
    queue.pop_due(t0 + n * 1e-3 + 1.0)
    return node


def test_the_node_keeps_applied_delays_in_bounded_memory_and_status_out_does_not_grow() -> None:
    short, long = _node_with(100), _node_with(40_000)
    queue = long.plant.odom_queue
    assert queue.delays.spilled_rows > 0 and len(queue.delays.buf) <= (1 << 18) // 8  # 256 KiB in memory at most
    status = long._status(publish=False)
    live = status["latency"]["odom"]["delay"]
    assert live["method"] == "histogram" and live["n"] == 40_000
    sent = msgpack.unpackb(msg.encode_map({"type": "status", **status}))  # what a status query replies, as the schema says
    schema = json.loads(wire.shipped_schema_text())
    jsonschema.Draft202012Validator({"$ref": "#/$defs/status", "$defs": schema["$defs"]}).validate(sent)
    assert sent["latency"]["odom"]["delay"] == live
    final_short, final_long = short.final_status(), long.final_status()
    assert "delays" not in final_long
    exact = final_long["latency"]["odom"]["delay"]
    assert exact["method"] == "exact" and exact == exact_delay_summary(queue.delays)
    for key in ("p50", "p90", "p99"):
        assert abs(live[key] - exact[key]) <= _bound(exact[key])
    size_short, size_long = (len(json.dumps(s, default=str)) for s in (final_short, final_long))
    assert abs(size_long - size_short) < 200, (size_short, size_long)  # 400 times the deliveries, the same few KB


def test_the_launcher_gives_a_long_running_plant_time_to_write_its_exact_summaries():
    # the exact summaries are made at exit from every spilled delay; a fixed 5 s before SIGKILL
    # would lose them (and the plant's final counters) after a day at 1 kHz
    from snpid.cli.launch import plant_stop_timeout

    assert plant_stop_timeout(0.0, 1000.0) == 5.0
    assert plant_stop_timeout(-1.0, 1000.0) == 5.0  # a clock that went nowhere
    day = plant_stop_timeout(86_400.0, 1000.0)
    deliveries = 86_400.0 * 2000.0  # odometry at 1 kHz and commands at up to 1 kHz
    assert day - 5.0 >= deliveries * 52e-9  # the measured read-back-and-sort cost a delay, with margin
    assert plant_stop_timeout(600.0, 20.0) < plant_stop_timeout(600.0, 1000.0) < plant_stop_timeout(6000.0, 1000.0)
