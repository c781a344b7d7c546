"""The contract: mecanum kinematics (eqs. 14-16) and the strict message decoders."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from snpid.protocol import messages as m
from snpid.protocol.keys import Keys, check_robot_id
from snpid.protocol.robot import PRESETS, Geometry, MecanumKinematics, geometry, integrate_twist, wrap_angle

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
angles = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("name", list(PRESETS))
def test_jacobian_is_body_matrix_times_rotation_transpose(name: str) -> None:
    kin = MecanumKinematics(PRESETS[name])
    k = PRESETS[name].lever
    for theta in (0.0, 0.3, -1.2, math.pi):
        J = kin.jacobian(theta)
        s2, c2 = math.sqrt(2) * math.sin(theta + math.pi / 4), math.sqrt(2) * math.cos(theta + math.pi / 4)
        # rows 1, 2, 4 exactly as printed in eq. (16); row 3 derived (printed row 3 is inconsistent)
        assert J[0] == pytest.approx([s2, -c2, -k])
        assert J[1] == pytest.approx([c2, s2, k])
        assert J[2] == pytest.approx([c2, s2, -k])
        assert J[3] == pytest.approx([s2, -c2, k])


def test_eq14_rows_are_front_left_front_right_back_left_back_right() -> None:
    kin = MecanumKinematics(geometry("youbot"))
    r = kin.geometry.wheel_radius
    # pure forward: all wheels forward at vx/r
    assert kin.wheels_from_twist(0.1, 0, 0) == pytest.approx((0.1 / r,) * 4)
    # pure left strafe: FL and BR backwards, FR and BL forwards (eq. 14 column 2: -1, 1, 1, -1)
    assert np.sign(kin.wheels_from_twist(0, 0.1, 0)).tolist() == [-1, 1, 1, -1]
    # counter-clockwise rotation: left wheels backwards, right wheels forwards
    assert np.sign(kin.wheels_from_twist(0, 0, 0.5)).tolist() == [-1, 1, -1, 1]


@SETTINGS
@given(theta=angles, xd=finite, yd=finite, td=finite)
def test_forward_after_inverse_is_identity(theta: float, xd: float, yd: float, td: float) -> None:
    kin = MecanumKinematics(geometry("paper-sim"))
    wheels = kin.wheels_from_world(theta, xd, yd, td)
    back = kin.world_from_wheels(theta, *wheels)
    assert back == pytest.approx((xd, yd, td), abs=1e-9 * (1 + abs(xd) + abs(yd) + abs(td)))


@SETTINGS
@given(theta=angles, xd=finite, yd=finite, td=finite)
def test_wheels_from_world_equals_jacobian_over_r(theta: float, xd: float, yd: float, td: float) -> None:
    kin = MecanumKinematics(geometry("paper-exp"))
    expected = kin.jacobian(theta) @ np.array([xd, yd, td]) / kin.geometry.wheel_radius
    assert kin.wheels_from_world(theta, xd, yd, td) == pytest.approx(tuple(expected), rel=1e-9, abs=1e-6)


@SETTINGS
@given(x=finite, y=finite, theta=angles, vx=st.floats(-2, 2), vy=st.floats(-2, 2), om=st.floats(-3, 3), dt=st.floats(1e-4, 0.2))
def test_integrate_twist_matches_fine_rk4(x, y, theta, vx, vy, om, dt) -> None:
    exact = integrate_twist(x, y, theta, vx, vy, om, dt)
    n = 400
    px, py, pt = x, y, theta
    h = dt / n

    def f(th: float) -> tuple[float, float]:  # eq. (15); theta(t) is linear, so RK4 is exact up to O(h^5)
        return (math.cos(th) * vx - math.sin(th) * vy, math.sin(th) * vx + math.cos(th) * vy)

    for _ in range(n):
        k1, k2, k4 = f(pt), f(pt + 0.5 * om * h), f(pt + om * h)
        px += h / 6 * (k1[0] + 4 * k2[0] + k4[0])
        py += h / 6 * (k1[1] + 4 * k2[1] + k4[1])
        pt += om * h
    assert exact == pytest.approx((px, py, pt), abs=1e-9)


def test_wrap_angle_range() -> None:
    for a in (-10.0, -math.pi, 0.0, math.pi, 3 * math.pi + 0.1):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)


def test_geometry_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="wheel_radius"):
        Geometry("bad", 0.2, 0.15, -1.0)
    with pytest.raises(ValueError, match="wheel_limit"):
        Geometry("bad", 0.2, 0.15, 0.05, float("nan"))
    with pytest.raises(ValueError, match="unknown geometry preset 'nope'"):
        geometry("nope")


# --------------------------------------------------------------------------- keys
def test_keys_are_namespaced_and_robot_ids_checked() -> None:
    k = Keys("bot-1")
    assert k.wheel_cmd == "snpid/bot-1/base/wheel_cmd"
    assert k.odometry == "snpid/bot-1/base/odometry"
    assert k.alive_plant == "snpid/bot-1/alive/plant"
    for bad in ("", "a/b", "*", "x" * 65, "sp ace"):
        with pytest.raises(ValueError, match="invalid robot id"):
            check_robot_id(bad)


# --------------------------------------------------------------------------- messages
vec = lambda n: st.tuples(*([finite] * n))  # noqa: E731


@SETTINGS
@given(seq=st.integers(0, 2**62), sent=finite, wheels=vec(4), twist=st.none() | vec(3))
def test_wheel_cmd_round_trip_is_exact(seq, sent, wheels, twist) -> None:
    cmd = m.WheelCommand(seq=seq, sent=sent, wheels=wheels, twist=twist)
    assert m.decode_wheel_cmd(m.encode(cmd)) == cmd


@SETTINGS
@given(seq=st.integers(0, 2**62), t=finite, pose=vec(3), ang=vec(4), vel=vec(4), cmd_seq=st.integers(-1, 1000), flags=st.integers(0, 7))
def test_odometry_and_step_reply_round_trip(seq, t, pose, ang, vel, cmd_seq, flags) -> None:
    o = m.Odometry(seq=seq, sent=t, sampled=t, pose=pose, wheel_angles=ang, wheel_velocities=vel, cmd_seq=cmd_seq, cmd_sent=None if cmd_seq < 0 else t, cmd_applied=None if cmd_seq < 0 else t, flags=flags)
    assert m.decode_odometry(m.encode(o)) == o
    reply = m.StepReply(seq=seq, t=t, odometry=(o, o))
    assert m.decode_step_reply(m.encode(reply)) == reply
    req = m.StepRequest(seq=seq, t=t, until=t + 0.05, command=m.WheelCommand(seq, t, (1.0, 2.0, 3.0, 4.0)))
    assert m.decode_step_request(m.encode(req)) == req


def _cmd_map(**over):
    base = {"v": 1, "type": "wheel_cmd", "seq": 3, "sent": 1.5, "wheels": [1.0, 2.0, 3.0, 4.0], "twist": None}
    base.update(over)
    return msgpack.packb({k: v for k, v in base.items() if v is not ...}, use_bin_type=True)


@pytest.mark.parametrize(
    "payload, code",
    [
        (b"", "malformed"),
        (b"\xc1", "malformed"),
        (msgpack.packb([1, 2, 3]), "malformed"),
        (_cmd_map()[:-3], "malformed"),
        (_cmd_map() + b"\x00", "malformed"),
        (_cmd_map(v=2), "version"),
        (_cmd_map(v=True), "version"),
        (_cmd_map(v=...), "version"),
        (_cmd_map(type="odometry"), "wrong_type"),
        (_cmd_map(seq=-1), "out_of_range"),
        (_cmd_map(seq=1.5), "field"),
        (_cmd_map(seq=...), "field"),
        (_cmd_map(sent="now"), "field"),
        (_cmd_map(wheels=[1.0, 2.0, 3.0]), "field"),
        (_cmd_map(wheels=[1.0, 2.0, 3.0, "4"]), "field"),
        (_cmd_map(wheels=[1.0, 2.0, 3.0, True]), "field"),
        (_cmd_map(wheels=None, twist=None), "field"),
        (_cmd_map(wheels=[1.0, float("nan"), 3.0, 4.0]), "non_finite"),
        (_cmd_map(wheels=[1.0, float("inf"), 3.0, 4.0]), "non_finite"),
        (_cmd_map(sent=float("-inf")), "non_finite"),
        (_cmd_map(twist=[0.0, float("nan"), 0.0]), "non_finite"),
        (_cmd_map(wheels=[0.0] * 1000), "oversized"),
        (b"\x00" * (m.MAX_PAYLOAD_BYTES + 1), "oversized"),
    ],
)
def test_bad_wheel_commands_raise_specific_errors(payload: bytes, code: str) -> None:
    with pytest.raises(m.MessageError) as info:
        m.decode_wheel_cmd(payload)
    assert info.value.code == code


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_a_decoder(data: bytes) -> None:
    for decode in (m.decode_wheel_cmd, m.decode_odometry, m.decode_step_request, m.decode_step_reply):
        try:
            decode(data)
        except m.MessageError as err:
            assert err.code in m.ERROR_CODES


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=8) | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=8), children, max_size=6),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "type", "seq", "sent", "wheels", "twist", "sampled", "pose", "wheel_angles", "wheel_velocities", "cmd_seq", "flags", "t", "until", "command", "odometry"]), json_like, max_size=12))
def test_structured_garbage_is_rejected_or_valid_and_finite(obj) -> None:
    """Maps with the right field names and arbitrary values: a decoder either rejects them or returns only finite numbers."""
    obj = {**obj}
    if obj.get("v") is None:
        obj["v"] = 1
    payload = msgpack.packb(obj, use_bin_type=True)
    for decode in (m.decode_wheel_cmd, m.decode_odometry):
        try:
            out = decode(payload)
        except m.MessageError as err:
            assert err.code in m.ERROR_CODES
            continue
        numbers = [v for f in out.__slots__ for v in np.atleast_1d(np.asarray(getattr(out, f) if getattr(out, f) is not None else 0.0, dtype=float))]
        assert all(math.isfinite(v) for v in numbers)


def test_step_request_until_before_t_is_out_of_range() -> None:
    bad = msgpack.packb({"v": 1, "type": "step", "seq": 1, "t": 1.0, "until": 0.5, "command": None})
    with pytest.raises(m.OutOfRange):
        m.decode_step_request(bad)


# --------------------------------------------------------------------------- the rate-limited bad-input log
@SETTINGS
@given(keys=st.lists(st.sampled_from(["a", "b", "c"]), max_size=400), first=st.integers(0, 6), every=st.integers(1, 50))
def test_rate_limited_log_writes_the_first_n_then_one_in_every_and_counts_all(keys, first, every) -> None:
    import logging

    from snpid.protocol.ratelimit import RateLimitedLog

    class Lines(logging.Handler):
        def __init__(self) -> None:
            super().__init__()
            self.lines: list[str] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.lines.append(record.getMessage())

    logger = logging.getLogger(f"test.ratelimit.{first}.{every}")
    logger.propagate = False
    handler = Lines()
    logger.handlers[:] = [handler]
    rl = RateLimitedLog(logger, first=first, every=every)
    seen: dict[str, int] = {}
    expected = []
    for key in keys:
        seen[key] = seen.get(key, 0) + 1
        n = seen[key]
        logged = rl(key, f"bad {key}")
        assert logged == (n <= first or n % every == 0)
        if logged:
            expected.append(f"bad {key} (#{n}" + (f"; from now on one in {every} is logged)" if n == first else ")"))
    assert handler.lines == expected
    assert rl.counts == seen  # every occurrence counted, whatever was written


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), max_size=200), st.randoms(use_true_random=False))
def test_distribution_depends_on_the_values_not_their_order(values, rnd) -> None:
    """The plant records delays in delivery order, the batch engine per message: the same bits either way."""
    from snpid.protocol.stats import distribution

    shuffled = list(values)
    rnd.shuffle(shuffled)
    assert distribution(values) == distribution(shuffled) == distribution(np.array(shuffled))
