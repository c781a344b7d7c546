"""The kinematic base (pure): kinematics, limits, motor lag, encoders, odometry."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snpid.plant_sim.base import RAD_PER_TICK, RAD_S_PER_RPM, KinematicBase
from snpid.protocol.robot import PRESETS, MecanumKinematics, integrate_twist

G = PRESETS["youbot"]
UNLIMITED = PRESETS["paper-sim"]
KIN = MecanumKinematics(G)


def _euler_reference(geometry, wheels, duration: float, n: int = 200_000) -> tuple[float, float, float]:
    """Independent check: forward Euler of the world velocity (eq. 15), very fine steps."""
    kin = MecanumKinematics(geometry)
    x = y = th = 0.0
    h = duration / n
    for _ in range(n):
        xd, yd, thd = kin.world_from_wheels(th, *wheels)
        x, y, th = x + h * xd, y + h * yd, th + h * thd
    return x, y, th


@pytest.mark.parametrize(
    "twist, expected",
    [((0.3, 0.0, 0.0), (0.3, 0.0, 0.0)), ((0.0, -0.2, 0.0), (0.0, -0.2, 0.0)), ((0.0, 0.0, 0.5), (0.0, 0.0, 0.5))],
)
def test_pure_motions_move_as_the_kinematics_say(twist, expected) -> None:
    base = KinematicBase(G)
    assert base.set_wheel_setpoints(KIN.wheels_from_twist(*twist)) is False
    base.advance(1.0)
    assert base.pose == pytest.approx(expected, abs=1e-12)
    assert base.twist == pytest.approx(twist, abs=1e-12)
    # each wheel turned by its speed times the time
    assert base.wheel_angles == pytest.approx(KIN.wheels_from_twist(*twist), abs=1e-12)


def test_combined_twist_with_rotation_is_exact() -> None:
    wheels = KIN.wheels_from_twist(0.2, 0.1, 0.6)
    base = KinematicBase(G)
    base.set_wheel_setpoints(wheels)
    base.advance(2.0)
    assert base.pose == pytest.approx(integrate_twist(0, 0, 0, 0.2, 0.1, 0.6, 2.0), abs=1e-12)
    ref = _euler_reference(G, wheels, 2.0, n=100_000)
    assert base.pose == pytest.approx(ref, abs=1e-5)  # Euler's O(h) error


def test_splitting_advance_does_not_change_the_result() -> None:
    wheels = KIN.wheels_from_twist(0.2, -0.1, 0.8)
    a, b = KinematicBase(G), KinematicBase(G)
    a.set_wheel_setpoints(wheels)
    b.set_wheel_setpoints(wheels)
    a.advance(1.0)
    for _ in range(1000):
        b.advance(1e-3)
    assert a.pose == pytest.approx(b.pose, abs=1e-9)
    assert a.odometry_pose == pytest.approx(b.odometry_pose, abs=1e-9)


def test_wheel_limit_scales_all_four_wheels_and_reports_it() -> None:
    base = KinematicBase(G)
    lim = G.wheel_limit
    assert base.set_wheel_setpoints((2 * lim, -3 * lim, lim * 0.5, -lim)) is True
    assert base.setpoints == pytest.approx((lim * 2 / 3, -lim, lim / 6, -lim / 3), rel=1e-15)
    assert max(abs(w) for w in base.setpoints) <= lim
    assert base.set_wheel_setpoints((lim, -lim, 0.0, 0.0)) is False
    free = KinematicBase(UNLIMITED)
    assert free.set_wheel_setpoints((1e4, 0, 0, 0)) is False


def test_invalid_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="motor_lag"):
        KinematicBase(G, motor_lag=-1.0)
    with pytest.raises(ValueError, match="odom_noise_xy"):
        KinematicBase(G, odom_noise_xy=math.nan)
    base = KinematicBase(G)
    with pytest.raises(ValueError, match="finite"):
        base.set_wheel_setpoints((math.nan, 0, 0, 0))
    with pytest.raises(ValueError):
        base.set_wheel_setpoints((0, 0, 0))
    with pytest.raises(ValueError):
        base.advance(-0.1)


def test_motor_lag_is_a_first_order_response() -> None:
    tau, w = 0.05, 10.0
    base = KinematicBase(UNLIMITED, motor_lag=tau)
    base.set_wheel_setpoints((w, w, w, w))
    assert base.wheel_velocities == (0.0, 0.0, 0.0, 0.0)
    base.advance(tau)
    assert base.wheel_velocities[0] == pytest.approx(w * (1 - math.exp(-1)), rel=1e-12)
    base.advance(0.2 - tau)
    t = 0.2
    angle = w * (t - tau * (1 - math.exp(-t / tau)))
    assert base.wheel_angles == pytest.approx((angle,) * 4, rel=1e-12)
    # pure x: the pose is the rim distance
    assert base.pose == pytest.approx((angle * UNLIMITED.wheel_radius, 0.0, 0.0), abs=1e-12)
    # long after, the wheels are at the setpoint exactly (snapped) and the step is exact again
    base.advance(5.0)
    assert base.wheel_velocities == (w, w, w, w)


def test_motor_lag_with_rotation_matches_a_fine_reference() -> None:
    tau = 0.1
    wheels = KIN.wheels_from_twist(0.3, 0.0, 1.0)
    base = KinematicBase(G, motor_lag=tau)
    base.set_wheel_setpoints(wheels)
    base.advance(0.5)
    # reference: 0.05 ms Euler steps with the exact lag
    x = y = th = 0.0
    v = [0.0] * 4
    h = 5e-5
    for k in range(10_000):
        t_mid = (k + 0.5) * h
        v = [s * (1 - math.exp(-t_mid / tau)) for s in wheels]
        xd, yd, thd = KIN.world_from_wheels(th, *v)
        x, y, th = x + h * xd, y + h * yd, th + h * thd
    assert base.pose == pytest.approx((x, y, th), abs=2e-5)


def test_quantized_rpm_setpoints() -> None:
    base = KinematicBase(G, quantize_rpm=True)
    target = (1.234, -2.0, 0.001, 16.84)
    base.set_wheel_setpoints(target)
    for sp, w in zip(base.setpoints, target):
        rpm = sp / RAD_S_PER_RPM
        assert rpm == pytest.approx(round(rpm), abs=1e-9)
        assert abs(sp - min(w, G.wheel_limit)) <= RAD_S_PER_RPM / 2 + 1e-12
        assert abs(sp) <= G.wheel_limit


def test_encoder_ticks_quantize_angles_and_odometry_stays_close() -> None:
    base = KinematicBase(G, encoder_ticks=True)
    base.set_wheel_setpoints(KIN.wheels_from_twist(0.1, 0.05, 0.3))
    for _ in range(100):
        base.advance(0.01)
    for a, true in zip(base.encoder_angles, base.wheel_angles):
        assert a / RAD_PER_TICK == pytest.approx(round(a / RAD_PER_TICK), abs=1e-6)
        assert 0.0 <= true - a < RAD_PER_TICK
    # one tick of wheel is 3 micrometres of rim: the odometry error stays tiny
    assert base.odometry_pose == pytest.approx(base.pose, abs=1e-4)
    assert base.odometry_pose != base.pose


def test_odometry_tracks_the_pose_and_reset_does_not_move_the_base() -> None:
    base = KinematicBase(G)
    base.set_wheel_setpoints(KIN.wheels_from_twist(0.0, 0.0, math.pi / 2))
    base.advance(1.0)  # quarter turn on the spot
    assert base.odometry_pose == pytest.approx(base.pose, abs=1e-12)
    before = base.pose
    base.reset_odometry()
    assert base.pose == before
    assert base.odometry_pose == (0.0, 0.0, 0.0)
    # drive body-forward: the true base moves along world +y, the odometry along its own +x
    base.set_wheel_setpoints(KIN.wheels_from_twist(0.2, 0.0, 0.0))
    base.advance(1.0)
    assert base.pose == pytest.approx((0.0, 0.2, math.pi / 2), abs=1e-12)
    assert base.odometry_pose == pytest.approx((0.2, 0.0, 0.0), abs=1e-12)


def test_odometry_noise_is_white_seeded_and_has_the_given_sigma() -> None:
    sxy, sth = 0.01, 0.002
    a = KinematicBase(G, odom_noise_xy=sxy, odom_noise_theta=sth, seed=3)
    b = KinematicBase(G, odom_noise_xy=sxy, odom_noise_theta=sth, seed=3)
    samples = [a.sample_odometry()[0] for _ in range(5000)]
    assert samples == [b.sample_odometry()[0] for _ in range(5000)]
    n = len(samples)
    for k, sigma in ((0, sxy), (1, sxy), (2, sth)):
        xs = [s[k] for s in samples]
        mean = sum(xs) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in xs) / n)
        assert abs(mean) < 5 * sigma / math.sqrt(n)
        assert abs(std - sigma) < 5 * sigma / math.sqrt(2 * n)
    assert a.odometry_pose == (0.0, 0.0, 0.0)  # noise is on the reading only


@settings(max_examples=200, deadline=None)
@given(vx=st.floats(-3.0, 3.0), vy=st.floats(-3.0, 3.0), om=st.floats(-6.0, 6.0))
def test_the_wheel_limit_keeps_the_direction_of_travel(vx: float, vy: float, om: float) -> None:
    """Scaled wheels drive the same twist direction, slower: the issue's [0.8, 0.4, 0] at 26.6 degrees, not 18.4."""
    base = KinematicBase(G)
    kin = base.kinematics
    base.set_wheel_setpoints(kin.wheels_from_twist(vx, vy, om))
    assert max(abs(w) for w in base.setpoints) <= G.wheel_limit
    got = kin.twist_from_wheels(*base.setpoints)
    norm = math.hypot(vx, vy, om)
    if norm > 1e-6:
        scale = math.hypot(*got) / norm
        assert 0.0 < scale <= 1.0 + 1e-12
        assert got == pytest.approx((vx * scale, vy * scale, om * scale), abs=1e-9)


def test_the_issue_twist_drives_at_its_own_heading() -> None:
    base = KinematicBase(G)
    base.set_wheel_setpoints(base.kinematics.wheels_from_twist(0.8, 0.4, 0.0))
    vx, vy, om = base.twist
    assert math.degrees(math.atan2(vy, vx)) == pytest.approx(26.565, abs=1e-3) and om == pytest.approx(0.0, abs=1e-12)
