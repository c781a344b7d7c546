"""The one driver (read -> update -> write) over the pure links and schedules.

The Zenoh links are exercised against real plant processes (test_run, test_faults,
test_bad_input); here the driver's contract is checked with the in-process link, which is
the real plant model, and with a pure link that records what the driver asked of it.
"""

from __future__ import annotations

import pytest

from snpid.cli.harness import InProcessLink, plant_options_for, simulate
from snpid.plant_sim.options import PlantOptions, build_plant
from snpid.plant_sim.latency import LatencyModel
from snpid.protocol.messages import Odometry, WheelCommand
from snpid.protocol.robot import MecanumKinematics, geometry
from snpid.service.controllers import make_controllers
from snpid.service.driver import LockstepLink, PlantLost, drive, run_lockstep
from snpid.service.loop import ControlLoop, LoopConfig
from snpid.service.options import ControllerOptions, build_loop
from snpid.service.scheduler import DeadlineScheduler, LockstepSchedule, Tick


def make_loop() -> ControlLoop:
    return ControlLoop(lambda t: (0.3, 0.2, 0.1), make_controllers("pid", seed=0), MecanumKinematics(geometry("paper-sim")), LoopConfig())


def odom(seq: int, t: float) -> Odometry:
    return Odometry(seq=seq, sent=t, sampled=t, pose=(0.0, 0.0, 0.0), wheel_angles=(0.0,) * 4, wheel_velocities=(0.0,) * 4)


class Recording:
    """A pure link that hands out one odometry per read, received 1 ms after it was sent, and records every call."""

    def __init__(self, fail_write_at: int | None = None) -> None:
        self.calls: list[tuple] = []
        self.fail_write_at = fail_write_at

    def start(self, t0: float) -> None:
        self.calls.append(("start", t0))

    def read(self, now: float, behind: float = 0.0) -> tuple[list[Odometry], list[float]]:
        self.calls.append(("read", now) if behind == 0.0 else ("read", now, behind))
        k = sum(1 for c in self.calls if c[0] == "read") - 1
        return [odom(k, now)], [now + 0.001]

    def write(self, command: WheelCommand, until: float) -> None:
        self.calls.append(("write", command.seq, command.sent, until))
        if command.seq == self.fail_write_at:
            raise PlantLost("plant lost: test")


def test_the_cycle_is_read_update_write_with_the_schedules_times() -> None:
    link = Recording()
    ticks = [Tick(0, 10.0, 10.05, 0.0002, 10.0), Tick(1, 10.05, 10.10, 0.0001, 10.05), Tick(3, 10.15, 10.20, 0.0003, 10.15, 0.0503)]
    records = []
    assert drive(make_loop(), link, ticks, on_tick=records.append) == 3
    assert link.calls == [
        ("start", 10.0),
        ("read", 10.0), ("write", 0, 10.0, 10.05),
        ("read", 10.05), ("write", 1, 10.05, 10.10),
        ("read", 10.15, 0.0503), ("write", 2, 10.15, 10.20),  # a tick after a skipped deadline: how far behind it woke
    ]
    # the schedule's lateness and wake-up and the link's receive times are in the records as the loop made them
    assert [r.lateness for r in records] == [0.0002, 0.0001, 0.0003]
    assert [r.wall for r in records] == [10.0, 10.05, 10.15]
    assert [r.odom_transport for r in records] == pytest.approx([0.001] * 3)


def test_a_failed_write_still_delivers_the_ticks_record_and_propagates() -> None:
    link = Recording(fail_write_at=1)
    records = []
    with pytest.raises(PlantLost):
        drive(make_loop(), link, LockstepSchedule(0.05, 10), on_tick=records.append)
    assert [r.step for r in records] == [0, 1]


def test_should_stop_is_asked_before_each_tick() -> None:
    link = Recording()
    calls = []
    done = drive(make_loop(), link, LockstepSchedule(0.05, 10), should_stop=lambda: len(calls.append(1) or calls) > 3)
    assert done == 3 and sum(c[0] == "read" for c in link.calls) == 3


def test_lockstep_link_is_the_old_schedule_step_for_step() -> None:
    """Step 0 samples at t0 with no command; step k+1 carries tick k's command up to the next tick."""
    seen = []
    model = build_plant(PlantOptions(mode="lockstep"))

    def step(request):
        seen.append((request.seq, request.t, request.until, None if request.command is None else request.command.seq))
        return model.lockstep_step(request)

    run_lockstep(make_loop(), 4, 0.05, step)
    assert seen == [(0, 0.0, 0.0, None), (1, 0.0, 0.05, 0), (2, 0.05, 0.1, 1), (3, 0.1, 0.15000000000000002, 2), (4, 0.15000000000000002, 0.2, 3)]


def test_in_process_link_gives_receive_time_equal_to_delivery_and_the_true_pose_at_each_tick() -> None:
    copts = ControllerOptions(scenario="sinusoid", controller="pid", duration=1.0)
    popts = plant_options_for(copts, PlantOptions(cmd_latency=LatencyModel(delay=0.03), odom_latency=LatencyModel(delay=0.02)), in_process=True)
    loop, scenario = build_loop(copts)
    poses = []
    model = build_plant(popts)
    link = InProcessLink(model, poses)
    records = []
    drive(loop, link, LockstepSchedule(scenario.period, scenario.steps), on_tick=records.append)
    assert len(poses) == len(records) == scenario.steps
    assert all(r.odom_transport in (None, 0.0) for r in records) and any(r.odom_transport == 0.0 for r in records)
    assert loop.timing()["odom_transport"]["max"] == 0.0
    # the harness is this driver over this link: the same records, bit for bit
    sim = simulate(copts, popts, keep_records=True)
    assert [r.wheels for r in sim.records] == [r.wheels for r in records]
    assert sim.true_poses == poses


def test_the_real_time_schedule_hands_out_lateness() -> None:
    class Clock:
        now = 100.0

    clock = Clock()

    def sleep(dt: float) -> None:
        clock.now += dt + 0.0005  # wakes half a millisecond late

    sched = DeadlineScheduler(0.05, start=100.05, spin=0.0, clock=lambda: clock.now, sleep=sleep)
    ticks = list(sched.run(4))
    assert [t.k for t in ticks] == [0, 1, 2, 3]
    assert [t.lateness for t in ticks] == pytest.approx([0.0005] * 4)
    assert [t.until for t in ticks] == pytest.approx([100.10, 100.15, 100.20, 100.25])
    assert all(t.wall == t.now for t in ticks)
    assert sched.report()["ticks"] == 4


def test_a_lockstep_link_over_a_step_function_is_a_plant_link() -> None:
    model = build_plant(PlantOptions(mode="lockstep"))
    link = LockstepLink(model.lockstep_step)
    link.start(0.0)
    odometry, received = link.read(0.0)
    assert len(odometry) == 1 and received == [odometry[0].sent] == [0.0]
    assert link.read(0.0) == ((), [])  # what was read is gone
