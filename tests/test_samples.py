"""A long run keeps its results in bounded memory, with the same numbers (issue 12, memory).

``snpid.protocol.samples``: columns that spill to anonymous temporary files, and numpy's own
reductions over them chunk by chunk (pairwise sums on numpy's tree, exact order statistics).
The spilled path must give the in-memory path's metrics and timing bit for bit, and an
in-process run must keep no tick records nobody asked for. Speed and peak RSS against duration
are measured in ``benchmarks/bench_memory.py``, not here.
"""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from snpid.cli.harness import simulate
from snpid.plant_sim.latency import LatencyModel
from snpid.plant_sim.options import PlantOptions
from snpid.protocol.messages import Odometry
from snpid.protocol.samples import Column, TempFileSpill, leaf_sum, linear_percentiles, memory_columns, pairwise_sum, spilling_columns
from snpid.protocol.stats import distribution
from snpid.service.metrics import tracking_metrics, tracking_metrics_chunked
from snpid.service.options import ControllerOptions, build_loop

FINITE = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False)


def spilled(values, spill_bytes: int = 64) -> Column:
    col = Column("d", 1, spill=TempFileSpill, spill_bytes=spill_bytes)
    for v in values:
        col.append(float(v))
    return col


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 5000), limit=st.integers(128, 700), seed=st.integers(0, 2**32 - 1))
def test_pairwise_sum_over_leaf_ranges_is_numpys_sum_bit_for_bit(n: int, limit: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n) * 10 ** rng.uniform(-8, 8, n)  # magnitudes that make the order of summation show
    got = pairwise_sum(lambda a, b: [leaf_sum(x[a:b]), leaf_sum(np.abs(x[a:b]))], n, limit)
    assert got[0] == np.add.reduce(x) and got[1] == np.sum(np.abs(x))


@settings(max_examples=60, deadline=None)
@given(values=st.lists(FINITE, min_size=1, max_size=400) | st.lists(st.sampled_from([0.0, 1.5, -2.0, 1e-9]), min_size=1, max_size=400), spill_bytes=st.integers(8, 2000))
def test_distribution_of_a_spilled_column_is_that_of_the_array(values: list[float], spill_bytes: int) -> None:
    col = spilled(values, spill_bytes)
    assert not col.in_memory or len(values) * 8 < spill_bytes
    assert distribution(col) == distribution(np.asarray(values)) == distribution(spilled(values, 1 << 20))


def test_exact_percentiles_over_many_chunks() -> None:
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.exponential(0.02, 200_000), np.full(1000, 0.05), [0.0, 1e-300, 3.0]])
    rng.shuffle(x)
    chunks = lambda: (x[i : i + 7919] for i in range(0, x.size, 7919))  # noqa: E731 - odd chunks on purpose
    qs = [0.0, 1.0, 25.0, 50.0, 90.0, 99.0, 99.9, 100.0]
    assert linear_percentiles(chunks, x.size, qs) == [float(v) for v in np.percentile(x, qs)]
    col = spilled(x, 1 << 16)
    assert col.spilled_rows > 0 and distribution(col) == distribution(x)


def test_a_column_behaves_as_the_array_it_replaces_across_spills() -> None:
    col = Column("d", 3, spill=TempFileSpill, spill_bytes=48)
    rows = [(i, -i, i * 0.5) for i in range(40)]
    for r in rows:
        col.buf.extend(r)
        col.settle()
    flat = [v for r in rows for v in r]
    assert col.spilled_rows >= 36 and len(col) == 120 and col.rows == 40
    assert list(col) == flat and np.array_equal(np.asarray(col), np.asarray(flat))
    assert np.array_equal(col.read(3, 38), np.asarray(rows[3:38], dtype=float))
    assert list(col.tail(7)) == flat[-7:]
    sat = Column("b", 3, spill=TempFileSpill, spill_bytes=6)
    sat.extend((1, 0, 1, 0, 0, 1, 1, 1, 1))
    assert list(sat) == [1, 0, 1, 0, 0, 1, 1, 1, 1] and sat.read(1, 3).dtype == np.int8


def test_spill_files_leave_nothing_on_disk(tmp_path: Path) -> None:
    make = spilling_columns(folder=str(tmp_path), spill_bytes=64)
    col = make("d", 1)
    col.extend([float(i) for i in range(1000)])
    assert col.spilled_rows > 0 and list(col) == [float(i) for i in range(1000)]
    assert list(tmp_path.iterdir()) == []  # anonymous (unlinked) temporary files
    col.close()


def test_a_spill_that_cannot_be_written_keeps_the_samples_in_memory() -> None:
    def full() -> TempFileSpill:
        raise OSError(28, "No space left on device")

    col = Column("d", 1, spill=full, spill_bytes=16)
    col.extend([1.0, 2.0, 3.0, 4.0, 5.0])
    col.append(6.0)
    assert list(col) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0] and col.in_memory and "No space left" in (col.note or "")


@settings(max_examples=40, deadline=None)
@given(
    errors=arrays(np.float64, st.tuples(st.integers(0, 900), st.just(3)), elements=st.floats(-50, 50, allow_nan=False)),
    m=st.integers(0, 900),
    limit=st.integers(128, 400),
    seed=st.integers(0, 2**32 - 1),
)
def test_chunked_tracking_metrics_are_tracking_metrics_bit_for_bit(errors: np.ndarray, m: int, limit: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = errors.shape[0]
    refs = rng.standard_normal((n, 3))
    poses = refs - errors
    u = rng.standard_normal((m, 3)) * 10 ** rng.uniform(-3, 3, (m, 1))
    sat = rng.random((m, 3)) < 0.3
    want = tracking_metrics(refs - poses, refs, poses, u, sat, 0.05)
    got = tracking_metrics_chunked(lambda a, b: (refs[a:b] - poses[a:b], refs[a:b], poses[a:b]), n, lambda a, b: (u[a:b], sat[a:b]), m, 0.05, limit)
    assert _same(got, want)


def _same(a: dict, b: dict) -> bool:
    """Equal, NaN equal to NaN (an empty run's metrics)."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, dict):
            if not _same(x, y):
                return False
        elif not (x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


@pytest.mark.parametrize("controller,predictor", [("ekf-snpid", False), ("pid", True)])
def test_an_in_process_run_spilled_to_files_reports_what_it_reports_in_memory(controller: str, predictor: bool) -> None:
    opts = ControllerOptions(scenario="rose", controller=controller, predictor=predictor, duration=30.0, mode="inprocess")
    plant = PlantOptions(cmd_latency=LatencyModel(delay=0.03, jitter=0.01), odom_latency=LatencyModel(delay=0.02, loss=0.05))
    in_memory = simulate(opts, plant, columns=memory_columns, series=True)
    make = spilling_columns(spill_bytes=256)
    on_disk = simulate(opts, plant, columns=make, series=True)
    loop = on_disk.loop
    assert all(c.spilled_rows > 0 for c in (loop.sample_t, loop.sample_pose, loop.tick_u, loop.tick_sat, loop.odom_ages))
    for key in ("metrics", "timing", "counters", "applied_delays", "series"):
        if key == "timing":
            for k in ("odom_age", "odom_transport", "command_latency"):
                assert on_disk.results[key][k] == in_memory.results[key][k], k
        else:
            assert on_disk.results[key] == in_memory.results[key], key


def test_metrics_of_samples_whose_time_goes_back_are_the_in_memory_ones() -> None:
    """Kept samples that are not one run of rows (a plant clock that went back): copied out, same numbers."""
    results = []
    for columns in (memory_columns, spilling_columns(spill_bytes=64)):
        loop, _ = build_loop(ControllerOptions(scenario="sinusoid", controller="pid", mode="inprocess"), columns=columns)
        sampled = [-0.2, -0.1, 0.0, 0.05, 0.1, -0.05, 0.15, 0.2] + [0.25 + 0.05 * k for k in range(200)]
        for k, ts in enumerate(sampled):
            odom = Odometry(seq=k, sent=ts, sampled=ts, pose=(0.01 * k, 0.0, 0.1), wheel_angles=(0.0,) * 4, wheel_velocities=(0.0,) * 4, cmd_seq=k - 1, cmd_sent=None, cmd_applied=None)
            loop.tick(0.05 * k, [odom])
            if k % 16 == 0:
                loop.settle()
        results.append((loop.metrics(), loop.metrics(duration=3.0), loop.timing()))
    assert results[0] == results[1] and results[0][0]["samples"] == len(sampled) - 3  # the three before t = 0


def test_no_tick_records_are_kept_without_a_consumer() -> None:
    opts = ControllerOptions(scenario="sinusoid", controller="pid", duration=5.0, mode="inprocess")
    plain = simulate(opts)
    assert plain.records == [] and plain.true_poses == []
    kept = simulate(opts, keep_records=True)
    assert len(kept.records) == len(kept.true_poses) == kept.scenario.steps
    seen = []
    streamed = simulate(opts, on_tick=seen.append)
    assert streamed.records == [] and len(seen) == kept.scenario.steps
    assert plain.results["metrics"] == kept.results["metrics"] == streamed.results["metrics"]


def _held_per_tick(columns, first: int = 1025, ticks: int = 2048) -> float:
    """Bytes a run holds on to per tick, by tracemalloc over ticks ``[first, first + ticks)``.

    Traced only in that window (tracing every allocation is slow), and read just after the
    driver settles the columns (every 256 ticks), so their half-full buffers are not noise.
    """
    opts = ControllerOptions(scenario="sinusoid", controller="pid", duration=(first + ticks + 10) * 0.05, mode="inprocess")
    held: list[int] = []

    def on_tick(record) -> None:
        if record.step == first:
            tracemalloc.start()
            held.append(tracemalloc.get_traced_memory()[0])
        elif record.step == first + ticks:
            held.append(tracemalloc.get_traced_memory()[0])
            tracemalloc.stop()

    try:
        sim = simulate(opts, columns=columns, on_tick=on_tick)
    finally:
        tracemalloc.stop()
    if columns is not memory_columns:  # each store's memory part: at most its spill size plus 256 ticks (settled every 256)
        stores = [sim.loop.sample_t, sim.loop.sample_pose, sim.loop.tick_u, sim.loop.tick_sat, sim.loop.odom_ages, sim.loop.cmd_latencies]
        assert all(len(c.buf) * c.buf.itemsize <= 1024 + 256 * 24 for c in stores), [len(c.buf) for c in stores]
    return (held[1] - held[0]) / ticks


def test_the_memory_a_run_holds_does_not_grow_with_its_length() -> None:
    assert (1025 - 1) % 256 == 0  # the window starts and ends just after a settle
    flat = _held_per_tick(spilling_columns(spill_bytes=1024))
    grows = _held_per_tick(memory_columns)
    # in memory the columns hold ~90 B a tick (plus the plant's delays, 16 B, and the arrays' spare room: ~150
    # measured); spilled, nothing per tick. What the window does show is bounded state replaced inside it (the
    # loop's 256-command history: ~12 KB, 6 B a tick over 2048 ticks), hence the loose bound.
    assert grows > 60, grows
    assert flat < 12, f"{flat:.1f} B per tick still held with spilling columns ({grows:.1f} in memory)"

