"""The youBot driver semantics (pure): commands, watchdog, odometry, impairment, lockstep."""

from __future__ import annotations

import json
import math

import msgpack
import pytest

from snpid.plant_sim.latency import LatencyModel
from snpid.plant_sim.youbot import YoubotPlant, derive_seeds
from snpid.protocol.messages import FLAG_LIMITED, FLAG_RESET, FLAG_STOPPED, FLAG_TIMEOUT, StepRequest, WheelCommand, decode_step_reply, encode
from snpid.protocol.robot import PRESETS, MecanumKinematics

G = PRESETS["youbot"]
KIN = MecanumKinematics(G)
VX = 0.2
FWD = KIN.wheels_from_twist(VX, 0.0, 0.0)


def cmd(seq: int, sent: float, wheels=FWD, twist=None) -> WheelCommand:
    return WheelCommand(seq=seq, sent=sent, wheels=None if twist is not None else wheels, twist=twist)


def test_watchdog_stops_the_wheels_at_exactly_the_timeout_and_clears_on_the_next_command() -> None:
    p = YoubotPlant(G, watchdog=0.2)
    p.advance(0.013)
    p.receive_command(cmd(0, 0.013), 0.013)
    odom = []
    t = 0.013
    while t < 0.5:  # advance in uneven chunks, as a real-time shell would
        t = min(0.5, t + 0.037)
        p.advance(t)
        odom += p.pop_odometry(t)
    assert p.timed_out and p.flags & FLAG_TIMEOUT
    assert p.true_pose == pytest.approx((VX * 0.2, 0.0, 0.0), abs=1e-12)  # moved for exactly 0.2 s
    assert p.base.setpoints == (0.0,) * 4
    assert p.status()["counters"]["timeouts"] == 1
    by_time = {round(o.sampled, 9): o for o in odom}
    assert not by_time[0.2].flags & FLAG_TIMEOUT and by_time[0.2].wheel_velocities == pytest.approx(FWD)
    assert by_time[0.25].flags & FLAG_TIMEOUT and by_time[0.25].wheel_velocities == (0.0,) * 4
    # a command clears it
    p.receive_command(cmd(1, 0.5), 0.5)
    p.advance(0.6)
    assert not p.timed_out
    assert p.pop_odometry(0.6)[-1].flags & FLAG_TIMEOUT == 0
    assert p.true_pose[0] == pytest.approx(VX * 0.3, abs=1e-12)
    p.advance(0.7)
    assert p.timed_out  # 0.2 s after 0.5
    assert p.true_pose[0] == pytest.approx(VX * 0.4, abs=1e-12)
    assert p.status()["counters"]["timeouts"] == 2


def test_watchdog_is_armed_from_t0_and_can_be_disabled() -> None:
    p = YoubotPlant(G, watchdog=0.2, t0=5.0)
    p.advance(5.19)
    assert not p.timed_out
    p.advance(5.2)
    assert p.timed_out
    q = YoubotPlant(G, watchdog=None)
    q.receive_command(cmd(0, 0.0), 0.0)
    q.advance(10.0)
    assert not q.timed_out and q.true_pose[0] == pytest.approx(VX * 10.0)


def test_zero_delay_command_is_applied_at_its_receive_time_before_integrating() -> None:
    p = YoubotPlant(G)
    p.advance(0.1)
    assert p.pop_odometry(0.1)[-1].sampled == pytest.approx(0.1)
    p.receive_command(cmd(0, 0.1), 0.1)
    p.advance(0.15)
    assert p.true_pose[0] == pytest.approx(VX * 0.05, abs=1e-15)
    (o,) = p.pop_odometry(0.15)  # the sample at 0.15 is deliverable at 0.15
    assert (o.sampled, o.sent, o.cmd_seq, o.cmd_sent, o.cmd_applied) == (0.15, 0.15, 0, 0.1, 0.1)
    assert o.pose == pytest.approx((VX * 0.05, 0.0, 0.0))


def test_a_sample_at_an_instant_is_taken_before_that_instants_command() -> None:
    p = YoubotPlant(G)
    p.receive_command(cmd(0, 0.0), 0.0)
    p.advance(0.05)
    p.receive_command(cmd(1, 0.05, wheels=(0.0,) * 4), 0.05)
    p.advance(0.1)
    samples = p.pop_odometry(0.1)
    assert [o.cmd_seq for o in samples] == [-1, 0, 1]
    assert samples[1].wheel_velocities == pytest.approx(FWD)  # sample at 0.05: before seq 1 applied at 0.05


def test_command_delay_and_odometry_delay() -> None:
    p = YoubotPlant(G, cmd_latency=LatencyModel(delay=0.03), odom_latency=LatencyModel(delay=0.02))
    p.receive_command(cmd(0, 0.0), 0.0)
    p.advance(0.2)
    assert p.true_pose[0] == pytest.approx(VX * 0.17, abs=1e-12)
    odom = p.pop_odometry(0.2)
    # samples at 0, 0.05, ..., 0.15 delivered 20 ms later; the one at 0.2 not yet
    assert [round(o.sampled, 9) for o in odom] == [0.0, 0.05, 0.1, 0.15]
    assert all(o.sent == pytest.approx(o.sampled + 0.02) for o in odom)
    assert odom[1].cmd_seq == 0 and odom[1].cmd_applied == pytest.approx(0.03)
    assert p.next_event_time() == pytest.approx(0.22)
    st = p.status()["latency"]
    assert st["cmd"]["delay"]["mean"] == pytest.approx(0.03)
    assert st["odom"]["delay"]["mean"] == pytest.approx(0.02)


def test_duplicate_stale_and_late_commands() -> None:
    p = YoubotPlant(G)
    p.receive_command(cmd(5, 0.0), 0.0)
    assert p.receive_command(cmd(5, 0.0), 0.0) is None
    assert p.receive_command(cmd(3, 0.0), 0.0) is None
    c = p.status()["counters"]
    assert (c["received"], c["accepted"], c["duplicate"], c["stale"]) == (3, 1, 1, 1)
    # late: with reordering, an older command delivered after a newer one is dropped
    q = YoubotPlant(G, cmd_latency=LatencyModel(delay=0.05, jitter=0.05, reorder=True), seed=1)
    for k in range(200):
        q.receive_command(cmd(k, k * 0.005), k * 0.005)
        q.advance(k * 0.005)
    q.advance(2.0)
    c = q.status()["counters"]
    assert c["late"] > 0 and c["applied"] + c["late"] == 200
    assert q.last_command is not None and q.last_command.seq == 199


def test_twist_command_maps_through_the_kinematics() -> None:
    p = YoubotPlant(G, watchdog=None)
    p.receive_command(cmd(0, 0.0, twist=(0.1, 0.2, 0.0)), 0.0)
    p.advance(1.0)
    assert p.true_pose == pytest.approx((0.1, 0.2, 0.0), abs=1e-12)
    assert p.base.setpoints == pytest.approx(KIN.wheels_from_twist(0.1, 0.2, 0.0))


def test_a_stop_by_command_and_a_watchdog_timeout_are_told_apart() -> None:
    """FLAG_STOPPED: the owner's last applied command was all zeros; FLAG_TIMEOUT: the watchdog fired."""
    p = YoubotPlant(G, watchdog=0.2)
    p.receive_command(cmd(0, 0.0), 0.0)
    p.advance(0.05)
    assert not p.pop_odometry(0.05)[-1].flags & (FLAG_STOPPED | FLAG_TIMEOUT)
    p.receive_command(cmd(1, 0.05, wheels=(0.0, 0.0, 0.0, 0.0)), 0.05)  # the owner stops the base
    p.advance(0.1)
    assert p.pop_odometry(0.1)[-1].flags & (FLAG_STOPPED | FLAG_TIMEOUT) == FLAG_STOPPED
    p.advance(0.5)  # then falls silent: the watchdog fires too
    assert p.pop_odometry(0.5)[-1].flags & (FLAG_STOPPED | FLAG_TIMEOUT) == FLAG_STOPPED | FLAG_TIMEOUT
    p.receive_command(cmd(2, 0.5), 0.5)  # moving again: neither
    p.advance(0.55)
    assert not p.pop_odometry(0.55)[-1].flags & (FLAG_STOPPED | FLAG_TIMEOUT)
    p.advance(1.0)  # a lost controller: the watchdog alone
    assert p.pop_odometry(1.0)[-1].flags & (FLAG_STOPPED | FLAG_TIMEOUT) == FLAG_TIMEOUT
    st = p.status()
    assert st["counters"]["stops"] == 1 and st["counters"]["timeouts"] == 2 and st["flag_names"] == ["timeout"]
    p.receive_command(cmd(3, 1.0, twist=(0.0, 0.0, 0.0)), 1.0)  # a zero twist is a stop too
    p.advance(1.05)
    assert p.pop_odometry(1.05)[-1].flags & FLAG_STOPPED and p.status()["flag_names"] == ["stopped"]


def test_limited_flag() -> None:
    p = YoubotPlant(G)
    p.receive_command(cmd(0, 0.0, wheels=(100.0, 0.0, 0.0, 0.0)), 0.0)
    p.advance(0.05)
    assert p.pop_odometry(0.05)[-1].flags & FLAG_LIMITED
    p.receive_command(cmd(1, 0.05), 0.05)
    p.advance(0.1)
    assert not p.pop_odometry(0.1)[-1].flags & FLAG_LIMITED
    assert p.status()["counters"]["limited"] == 1


def test_reset_odometry_does_not_move_the_base_and_flags_the_next_sample() -> None:
    p = YoubotPlant(G, watchdog=None)
    p.receive_command(cmd(0, 0.0), 0.0)
    p.advance(0.5)
    p.reset_odometry(0.52)
    assert p.true_pose[0] == pytest.approx(VX * 0.52)
    p.advance(0.6)
    odom = p.pop_odometry(0.6)
    assert [bool(o.flags & FLAG_RESET) for o in odom[-3:]] == [False, True, False]
    assert odom[-1].pose[0] == pytest.approx(VX * 0.08)
    assert p.status()["counters"]["resets"] == 1


def test_sampling_instants_are_computed_not_accumulated() -> None:
    t0, period = 12345.678, 0.05
    p = YoubotPlant(G, t0=t0, odom_period=period, watchdog=None)
    p.advance(t0 + 500.0)
    odom = p.pop_odometry(t0 + 500.0)
    assert len(odom) == 10001
    assert all(abs(o.sampled - (t0 + j * period)) <= 1e-9 for j, o in enumerate(odom))
    assert [o.seq for o in odom] == list(range(10001))


def _run_lockstep(seed: int, steps: int = 300):
    p = YoubotPlant(
        G,
        motor_lag=0.02,
        odom_noise_xy=0.001,
        odom_noise_theta=0.001,
        encoder_ticks=True,
        cmd_latency=LatencyModel(delay=0.03, jitter=0.02, jitter_dist="normal", loss=0.05, reorder=True),
        odom_latency=LatencyModel(delay=0.01, jitter=0.01, jitter_dist="pareto", burst_p_enter=0.05, duplicate=0.02),
        seed=seed,
    )
    T = 0.05
    replies = [tuple(p.lockstep_start())]
    for k in range(steps):
        t = k * T
        w = KIN.wheels_from_twist(0.2 * math.sin(t), 0.1, 0.3 * math.cos(t))
        r = p.lockstep_step(StepRequest(k, t, (k + 1) * T, WheelCommand(k, t, w)))  # t is the plant's time: the previous until
        replies.append(r)
    return replies, p.true_pose, p.status()


def test_lockstep_is_deterministic_and_seed_dependent() -> None:
    a, pose_a, st_a = _run_lockstep(7)
    b, pose_b, st_b = _run_lockstep(7)
    assert a == b and pose_a == pose_b and st_a == st_b
    c, pose_c, _ = _run_lockstep(8)
    assert c != a and pose_c != pose_a
    # the encoded replies are bit-identical too, and decode back to the same messages
    assert [encode(r) for r in a[1:]] == [encode(r) for r in b[1:]]
    assert decode_step_reply(encode(a[5])) == a[5]


def test_lockstep_start_equals_a_zero_length_first_step() -> None:
    def run(start: bool):
        p = YoubotPlant(G, cmd_latency=LatencyModel(delay=0.02, jitter=0.01), seed=3)
        first = p.lockstep_start(session=0) if start else list(p.lockstep_step(StepRequest(0, 0.0, 0.0, None)).odometry)
        out = [first]
        for k in range(40):
            out.append(p.lockstep_step(StepRequest(k + 1, k * 0.05, (k + 1) * 0.05, WheelCommand(k, k * 0.05, FWD))).odometry)
        return out, p.true_pose

    assert run(True) == run(False)


def test_lockstep_reply_holds_the_sample_at_until_despite_rounding() -> None:
    p = YoubotPlant(G)
    p.lockstep_start()
    t, T = 0.0, 0.1
    for k in range(100):
        r = p.lockstep_step(StepRequest(k, t, t + T, None))  # t + T accumulates rounding
        t = t + T
        assert len(r.odometry) == 2 and abs(r.odometry[-1].sampled - r.t) <= 1e-9


def test_status_is_plain_and_msgpack_and_json_able() -> None:
    p = YoubotPlant(PRESETS["paper-sim"], cmd_latency=LatencyModel(delay=0.01))
    p.receive_command(cmd(0, 0.0), 0.0)
    p.count_rejected("non_finite")
    p.advance(1.0)
    st = p.status(1.5)
    assert msgpack.unpackb(msgpack.packb(st)) == st
    json.dumps(st, allow_nan=False)
    assert st["uptime"] == 1.5 and st["t"] == 1.0
    assert st["params"]["geometry"]["wheel_limit"] is None  # inf
    assert st["counters"]["rejected"]["non_finite"] == 1 and st["counters"]["rejected_total"] == 1
    assert st["flag_names"] == ["timeout"]
    assert st["last_command"] == {"seq": 0, "sent": 0.0, "applied": 0.01}


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError, match="odom_period"):
        YoubotPlant(G, odom_period=0.0)
    with pytest.raises(ValueError, match="watchdog"):
        YoubotPlant(G, watchdog=-1.0)
    with pytest.raises(ValueError, match="seed"):
        YoubotPlant(G, seed=-3)


def test_derived_seeds_are_independent_and_stable() -> None:
    s = derive_seeds(0, 3)
    assert len(set(s)) == 3 and s == derive_seeds(0, 3) and s != derive_seeds(1, 3)


# ----------------------------------------------------------------------------- properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(chunks=st.lists(st.floats(1e-4, 0.2), min_size=1, max_size=40), seed=st.integers(0, 1000))
def test_how_advance_is_chunked_does_not_change_what_happens(chunks: list[float], seed: int) -> None:
    """A real-time shell advances at arbitrary instants; the events and the motion stay the same."""

    def run(advance_points: list[float]):
        p = YoubotPlant(G, cmd_latency=LatencyModel(delay=0.02, jitter=0.015, reorder=True), odom_latency=LatencyModel(delay=0.01), watchdog=0.12, seed=seed)
        cmds = [(0.0, cmd(0, 0.0)), (0.07, cmd(1, 0.07, twist=(0.1, 0.1, 0.5))), (0.4, cmd(2, 0.4, twist=(-0.1, 0.0, 1.0)))]
        out = []
        for t in sorted(set(advance_points) | {c[0] for c in cmds}):
            for tc, c in cmds:
                if tc == t:
                    p.receive_command(c, t)
            p.advance(t)
            out += p.pop_odometry(t)
        p.advance(1.0)
        out += p.pop_odometry(1.0)
        return out, p.true_pose, p.status()["counters"]

    points, t = [], 0.0
    for c in chunks:
        t += c
        if t < 1.0:
            points.append(t)
    a_odom, a_pose, a_counters = run(points)
    b_odom, b_pose, b_counters = run([])
    assert a_counters == b_counters
    assert a_pose == pytest.approx(b_pose, abs=1e-9)
    assert len(a_odom) == len(b_odom)
    for x, y in zip(a_odom, b_odom):
        assert (x.seq, x.cmd_seq, x.flags) == (y.seq, y.cmd_seq, y.flags)
        assert x.sampled == pytest.approx(y.sampled, abs=1e-12) and x.sent == pytest.approx(y.sent, abs=1e-12)
        assert x.pose == pytest.approx(y.pose, abs=1e-9)


def test_a_delivered_sample_is_a_copy_stamped_with_its_delivery_time_every_field_kept():
    # the plant stamps a copy (a duplicated sample is delivered twice); every other field is kept
    import dataclasses

    from snpid.plant_sim.youbot import _sent_at
    from snpid.protocol.messages import Odometry

    values = {f.name: i + 1.5 if f.type in ("float", "float | None") else i + 1 for i, f in enumerate(dataclasses.fields(Odometry))}
    values.update(pose=(1.0, 2.0, 3.0), wheel_angles=(4.0, 5.0, 6.0, 7.0), wheel_velocities=(8.0, 9.0, 10.0, 11.0))
    o = Odometry(**values)
    copy = _sent_at(o, 99.25)
    assert copy == dataclasses.replace(o, sent=99.25)
    assert copy is not o and o.sent == values["sent"]
