"""The kinematic mecanum base: wheel setpoints in, motion and wheel odometry out.

Pure: no clock, no I/O; ``advance(dt)`` moves the model forward by ``dt`` seconds.

* **Setpoints** are wheel angular velocities in rad/s (FL, FR, BL, BR, the paper's
  sign convention, see ``snpid.protocol.robot``) kept within ``+-geometry.wheel_limit``
  with the direction of travel kept: when any exceeds it, all four are scaled by one factor
  (``snpid.protocol.robot.limit_wheels``; the youBot's own driver clamps each joint alone,
  docs/wire.md says why this plant does not). With ``quantize_rpm``
  a setpoint is first rounded to whole motor rpm, as the youBot driver sends
  them (one motor rpm is ``2 pi/60 * GEAR_RATIO`` = 0.00405 rad/s of wheel).
* **Motor lag** (optional): each wheel follows its setpoint as a first-order lag
  of time constant ``motor_lag`` (s), solved exactly per step. The pose is then
  integrated in steps of at most ``cycle`` (1 ms, the youBot's EtherCAT cycle),
  each with the step's mean wheel speed held constant; wheel angles are exact.
  Without lag the wheel speed is the setpoint and ``advance`` is exact for
  constant wheel speeds (``snpid.protocol.robot.integrate_twist``).
* **Odometry** is integrated from wheel angle increments like the youBot
  driver's: after every integration step the increment of the (optionally
  encoder-quantised) wheel angles is mapped through the forward kinematics to a
  body displacement and added to the odometry pose along an arc. Encoder
  quantisation reads wheel angles as whole ticks of ``2 pi GEAR_RATIO / 4000``
  rad (``floor``). Without quantisation the odometry pose equals the true pose
  (to rounding) until it is reset. ``odom_noise_xy``/``odom_noise_theta`` add
  zero-mean Gaussian noise (sigma in m and rad, seeded) to each *reported*
  sample (:meth:`sample_odometry`), not to the integrated pose: white
  measurement noise, no drift.
* :meth:`reset_odometry` zeroes the odometry pose (the driver's
  ``setBasePosition``); the base does not move.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

from snpid.protocol.robot import YOUBOT_ENCODER_TICKS, YOUBOT_GEAR_RATIO, Geometry, MecanumKinematics, integrate_twist, limit_wheels

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

EtherCAT_CYCLE = 1e-3  # s, the youBot's 1 kHz cycle
# Wheel radians per encoder tick, and wheel rad/s per motor rpm.
RAD_PER_TICK = 2.0 * math.pi * YOUBOT_GEAR_RATIO / YOUBOT_ENCODER_TICKS
RAD_S_PER_RPM = 2.0 * math.pi / 60.0 * YOUBOT_GEAR_RATIO
_SETTLED = 1e-12  # rad/s: a lagging wheel this close to its setpoint is snapped to it


class KinematicBase:
    """A four-mecanum-wheel base driven by wheel speed setpoints.

    Parameters
    ----------
    geometry : Geometry
        Dimensions and the wheel limit (rad/s).
    motor_lag : float
        First-order motor time constant, s (0: the wheel speed is the setpoint).
    odom_noise_xy, odom_noise_theta : float
        Sigma of the white noise on each reported odometry pose, m and rad.
    quantize_rpm : bool
        Round setpoints to whole motor rpm.
    encoder_ticks : bool
        Read wheel angles (and so the odometry) in whole encoder ticks.
    seed : int or str
        Seed of the odometry noise stream.
    cycle : float
        Largest integration step while a wheel lags its setpoint, s.
    initial_pose : (x, y, theta)
        Where the base (and its odometry) starts, m and rad.
    """

    def __init__(
        self,
        geometry: Geometry,
        *,
        motor_lag: float = 0.0,
        odom_noise_xy: float = 0.0,
        odom_noise_theta: float = 0.0,
        quantize_rpm: bool = False,
        encoder_ticks: bool = False,
        seed: int | str = 0,
        cycle: float = EtherCAT_CYCLE,
        initial_pose: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        for name, value in (("motor_lag", motor_lag), ("odom_noise_xy", odom_noise_xy), ("odom_noise_theta", odom_noise_theta)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0.0:
                raise ValueError(f"base {name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(cycle, (int, float)) and math.isfinite(cycle) and cycle > 0.0):
            raise ValueError(f"base cycle must be a finite number > 0, got {cycle!r}")
        self.geometry = geometry
        self.kinematics = MecanumKinematics(geometry)
        self.motor_lag = float(motor_lag)
        self.odom_noise_xy = float(odom_noise_xy)
        self.odom_noise_theta = float(odom_noise_theta)
        self.quantize_rpm = bool(quantize_rpm)
        self.encoder_ticks = bool(encoder_ticks)
        self.cycle = float(cycle)
        self._rng = random.Random(seed)
        if len(initial_pose) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in initial_pose):
            raise ValueError(f"base initial_pose must be three finite numbers (x, y, theta), got {initial_pose!r}")
        # The base starts here; its odometry starts here too (as if setBasePosition had set it).
        self._pose: list[float] = [float(v) for v in initial_pose]
        self._angles: list[float] = [0.0, 0.0, 0.0, 0.0]
        self._vel: list[float] = [0.0, 0.0, 0.0, 0.0]
        self._sp: list[float] = [0.0, 0.0, 0.0, 0.0]
        self._odom: list[float] = [float(v) for v in initial_pose]
        self._odom_angles: list[float] = [0.0, 0.0, 0.0, 0.0]  # measured angles at the last odometry update
        self._decay_cache: tuple[float, float] = (-1.0, 0.0)
        self.elapsed = 0.0

    # ------------------------------------------------------------------ commands
    def set_wheel_setpoints(self, wheels: Sequence[float]) -> bool:
        """Set the four wheel speed setpoints (rad/s); return True if they were scaled to the limit."""
        if len(wheels) != 4:
            raise ValueError(f"need 4 wheel speeds, got {len(wheels)}")
        limit = self.geometry.wheel_limit
        wheels = [float(w) for w in wheels]
        for w in wheels:
            if not math.isfinite(w):
                raise ValueError(f"wheel speed must be finite, got {w!r}")
        scaled, clamped = limit_wheels(wheels, limit)
        out = []
        for w in scaled:
            if self.quantize_rpm:
                rpm = round(w / RAD_S_PER_RPM)
                if abs(rpm * RAD_S_PER_RPM) > limit:  # rounding must not exceed the limit
                    rpm -= 1 if rpm > 0 else -1
                w = rpm * RAD_S_PER_RPM
            out.append(w)
        self._sp = out
        if self.motor_lag == 0.0:
            self._vel = list(out)
        return clamped

    def stop(self) -> None:
        """Zero the setpoints (a lagging wheel then decays to rest)."""
        self.set_wheel_setpoints((0.0, 0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ integration
    def _decay(self, h: float) -> float:
        cached_h, a = self._decay_cache
        if cached_h != h:
            a = math.exp(-h / self.motor_lag)
            self._decay_cache = (h, a)
        return a

    def _settled(self) -> bool:
        return all(abs(v - s) <= _SETTLED for v, s in zip(self._vel, self._sp))

    def _move(self, dphi: Sequence[float], dt: float) -> None:
        """Hold the mean wheel speeds ``dphi/dt`` for ``dt``: pose, angles, odometry."""
        kin = self.kinematics
        vx, vy, om = kin.twist_from_wheels(dphi[0] / dt, dphi[1] / dt, dphi[2] / dt, dphi[3] / dt)
        p = self._pose
        p[0], p[1], p[2] = integrate_twist(p[0], p[1], p[2], vx, vy, om, dt)
        a = self._angles
        for i in range(4):
            a[i] += dphi[i]
        self._update_odometry()

    def _update_odometry(self) -> None:
        measured = self.encoder_angles
        last = self._odom_angles
        d = [measured[i] - last[i] for i in range(4)]
        if d[0] == 0.0 and d[1] == 0.0 and d[2] == 0.0 and d[3] == 0.0:
            return
        self._odom_angles = list(measured)
        dx, dy, dth = self.kinematics.twist_from_wheels(d[0], d[1], d[2], d[3])  # linear: a displacement
        o = self._odom
        o[0], o[1], o[2] = integrate_twist(o[0], o[1], o[2], dx, dy, dth, 1.0)

    def advance(self, dt: float) -> None:
        """Move the base forward by ``dt`` seconds under the current setpoints."""
        if not (dt >= 0.0) or math.isinf(dt):
            raise ValueError(f"advance needs a finite dt >= 0, got {dt!r}")
        if dt == 0.0:
            return
        self.elapsed += dt
        if self.motor_lag == 0.0 or self._settled():
            self._vel = list(self._sp)
            self._move([w * dt for w in self._vel], dt)
            return
        n = max(1, math.ceil(dt / self.cycle - 1e-9))
        h = dt / n
        a = self._decay(h)
        tau = self.motor_lag
        gain = tau * (1.0 - a)
        sp = self._sp
        for k in range(n):
            vel = self._vel
            dphi = [sp[i] * h + (vel[i] - sp[i]) * gain for i in range(4)]
            self._vel = [sp[i] + (vel[i] - sp[i]) * a for i in range(4)]
            self._move(dphi, h)
            if self._settled():
                self._vel = list(sp)
                rest = (n - 1 - k) * h
                if rest > 0.0:
                    self._move([w * rest for w in sp], rest)
                return

    # ------------------------------------------------------------------ readings
    @property
    def pose(self) -> Vec3:
        """True pose (x, y, theta) in the world frame."""
        p = self._pose
        return (p[0], p[1], p[2])

    @property
    def wheel_angles(self) -> Vec4:
        """True wheel angles, rad."""
        a = self._angles
        return (a[0], a[1], a[2], a[3])

    @property
    def encoder_angles(self) -> Vec4:
        """Wheel angles as the encoders read them (whole ticks when ``encoder_ticks``)."""
        a = self._angles
        if not self.encoder_ticks:
            return (a[0], a[1], a[2], a[3])
        q = RAD_PER_TICK
        return tuple(math.floor(x / q) * q for x in a)  # type: ignore[return-value]

    @property
    def wheel_velocities(self) -> Vec4:
        """Actual wheel angular velocities, rad/s."""
        v = self._vel
        return (v[0], v[1], v[2], v[3])

    @property
    def setpoints(self) -> Vec4:
        """Current (clamped, quantised) setpoints, rad/s."""
        s = self._sp
        return (s[0], s[1], s[2], s[3])

    @property
    def twist(self) -> Vec3:
        """Body twist (vx, vy, omega) of the current wheel velocities."""
        return self.kinematics.twist_from_wheels(*self._vel)

    @property
    def odometry_pose(self) -> Vec3:
        """The integrated odometry pose, without the measurement noise."""
        o = self._odom
        return (o[0], o[1], o[2])

    def sample_odometry(self) -> tuple[Vec3, Vec4, Vec4]:
        """One odometry reading: (pose with noise, measured wheel angles, wheel velocities).

        Draws from the noise stream when noise is on, so call it once per sample.
        """
        x, y, th = self._odom
        if self.odom_noise_xy > 0.0:
            x += self._rng.gauss(0.0, self.odom_noise_xy)
            y += self._rng.gauss(0.0, self.odom_noise_xy)
        if self.odom_noise_theta > 0.0:
            th += self._rng.gauss(0.0, self.odom_noise_theta)
        return (x, y, th), self.encoder_angles, self.wheel_velocities

    def reset_odometry(self) -> None:
        """Zero the odometry pose; the base does not move."""
        self._odom = [0.0, 0.0, 0.0]
