"""The robot description both sides share: geometry presets and mecanum kinematics.

One home for the Jacobian. The controller uses it to turn world-frame velocity
commands into wheel speeds (paper eq. 23); the plant uses its inverse to turn
wheel speeds into motion. A real robot's controller and driver share one robot
description in the same way.

Conventions
-----------
* Wheel order is the youBot driver's joint order: front-left, front-right,
  back-left, back-right (``WHEEL_ORDER``). It is also the row order of the
  paper's eq. (14), which is the standard mecanum model of Taheri et al. (ref. [53]).
* A wheel speed is an angular velocity in rad/s, positive when that wheel alone
  would roll the robot forward (+x of the base). This is the paper's sign
  convention, not the raw motor-joint sign of the youBot driver (whose right-side
  joints are mirrored); a bridge to the real driver flips those signs.
* The body twist is ``(vx, vy, omega)``: longitudinal (forward), transversal
  (left) and angular (counter-clockwise) velocity in the base frame, the order of
  the driver's ``setBaseVelocity(longitudinal, transversal, angular)``.
* World velocities are ``(xdot, ydot, thetadot)`` (paper eq. 15).

Eq. (16) of the paper is derived here from (14) and (15) rather than copied: its
printed third row reads ``[sqrt2 sin, sqrt2 sin, -(L+l)]``, while ``M @ R(theta).T``
gives ``[sqrt2 cos(theta+pi/4), sqrt2 sin(theta+pi/4), -(L+l)]`` (see
``docs/paper-notes.md``).

Everything here is pure: plain floats, no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

WHEEL_ORDER: tuple[str, str, str, str] = ("front_left", "front_right", "back_left", "back_right")
AXES: tuple[str, str, str] = ("x", "y", "theta")  # the pose's and every per-axis quantity's order

# The youBot base's top speed is about 0.8 m/s (KUKA's data sheet); as a wheel
# angular velocity with r = 0.0475 m that is 16.84 rad/s.
YOUBOT_MAX_WHEEL_SPEED = 0.8 / 0.0475

# Driver facts (youbot_driver config): the motor turns GEAR_RATIO^-1 times per
# wheel turn and its encoder gives ENCODER_TICKS per motor turn.
YOUBOT_GEAR_RATIO = 364.0 / 9405.0
YOUBOT_ENCODER_TICKS = 4000


@dataclass(frozen=True, slots=True)
class Geometry:
    """Geometry and wheel limits of a four-mecanum-wheel base.

    Parameters
    ----------
    name : str
        Preset name.
    half_length : float
        ``L`` in the paper: half the distance between front and rear axles, m.
    half_width : float
        ``l`` in the paper: half the distance between left and right wheels, m.
    wheel_radius : float
        ``r``, m.
    wheel_limit : float
        Largest wheel angular speed the base applies, rad/s (``math.inf`` for
        none; the paper's Sec. 4.1 simulations set no limit).
    """

    name: str
    half_length: float
    half_width: float
    wheel_radius: float
    wheel_limit: float = math.inf

    def __post_init__(self) -> None:
        for field in ("half_length", "half_width", "wheel_radius"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"geometry {field} must be a positive finite number, got {value!r}")
        if not (self.wheel_limit > 0.0):  # inf allowed, NaN rejected
            raise ValueError(f"geometry wheel_limit must be > 0 (or inf), got {self.wheel_limit!r}")

    @property
    def lever(self) -> float:
        """``L + l``, the lever arm of the rotation column of eq. (14)."""
        return self.half_length + self.half_width

    def with_limit(self, wheel_limit: float) -> "Geometry":
        """A copy with another wheel speed limit (rad/s)."""
        return replace(self, wheel_limit=wheel_limit)


PRESETS: dict[str, Geometry] = {
    # youbot_driver: 0.47 m between front and rear axles, 0.30 m between the
    # front wheels, r = 0.0475 m; top speed 0.8 m/s.
    "youbot": Geometry("youbot", 0.235, 0.15, 0.0475, YOUBOT_MAX_WHEEL_SPEED),
    # Paper Sec. 4.1/4.2 simulations: L = 0.2355, l = 0.15, r = 0.0475, no limit.
    "paper-sim": Geometry("paper-sim", 0.2355, 0.15, 0.0475, math.inf),
    # Paper Sec. 4.3 experiment: L = 0.2355, l = 0.1, r = 0.0475, on a real youBot.
    "paper-exp": Geometry("paper-exp", 0.2355, 0.10, 0.0475, YOUBOT_MAX_WHEEL_SPEED),
}


def geometry(name: str) -> Geometry:
    """Return the geometry preset ``name`` (one of ``PRESETS``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown geometry preset {name!r}; choose one of {', '.join(PRESETS)}") from None


class MecanumKinematics:
    """Kinematics of a four-mecanum-wheel base (paper eqs. 14-16, 23).

    ``M`` is the 4x3 matrix of eq. (14) mapping the body twist to wheel rim
    speeds (m/s); ``J(theta) = M @ R(theta).T`` maps world velocities to rim
    speeds (eq. 16). Wheel angular speeds are rim speeds divided by ``r``.
    The forward map is the least-squares inverse ``(M^T M)^-1 M^T``, which is
    exact because the columns of ``M`` are orthogonal.

    All methods take and return plain floats/tuples: one call costs about a
    microsecond, which matters in the 20 Hz tick and in sweeps.
    """

    __slots__ = ("geometry", "_k", "_r")

    def __init__(self, geometry: Geometry) -> None:
        self.geometry = geometry
        self._k = geometry.lever
        self._r = geometry.wheel_radius

    # --- matrices, for documentation, tests and vectorised code --------------
    def body_matrix(self) -> np.ndarray:
        """``M`` of eq. (14): body twist -> wheel rim speeds (m/s)."""
        k = self._k
        return np.array([[1.0, -1.0, -k], [1.0, 1.0, k], [1.0, 1.0, -k], [1.0, -1.0, k]])

    def jacobian(self, theta: float) -> np.ndarray:
        """``J(theta)`` of eq. (16): world velocity -> wheel rim speeds (m/s)."""
        c, s = math.cos(theta), math.sin(theta)
        rotation_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return self.body_matrix() @ rotation_t

    # --- inverse kinematics --------------------------------------------------
    def wheels_from_twist(self, vx: float, vy: float, omega: float) -> tuple[float, float, float, float]:
        """Body twist -> wheel angular speeds (rad/s), eq. (14) divided by r."""
        kw = self._k * omega
        r = self._r
        return ((vx - vy - kw) / r, (vx + vy + kw) / r, (vx + vy - kw) / r, (vx - vy + kw) / r)

    def wheels_from_world(self, theta: float, xdot: float, ydot: float, thetadot: float) -> tuple[float, float, float, float]:
        """World velocity -> wheel angular speeds (rad/s): ``J(theta) u / r`` (eq. 23)."""
        c, s = math.cos(theta), math.sin(theta)
        return self.wheels_from_twist(c * xdot + s * ydot, -s * xdot + c * ydot, thetadot)

    # --- forward kinematics --------------------------------------------------
    def twist_from_wheels(self, w1: float, w2: float, w3: float, w4: float) -> tuple[float, float, float]:
        """Wheel angular speeds (rad/s) -> body twist ``(vx, vy, omega)``."""
        r = self._r
        vx = 0.25 * r * (w1 + w2 + w3 + w4)
        vy = 0.25 * r * (-w1 + w2 + w3 - w4)
        omega = 0.25 * r * (-w1 + w2 - w3 + w4) / self._k
        return (vx, vy, omega)

    def world_from_wheels(self, theta: float, w1: float, w2: float, w3: float, w4: float) -> tuple[float, float, float]:
        """Wheel angular speeds (rad/s) -> world velocity (eq. 15 after the forward map)."""
        vx, vy, omega = self.twist_from_wheels(w1, w2, w3, w4)
        c, s = math.cos(theta), math.sin(theta)
        return (c * vx - s * vy, s * vx + c * vy, omega)


def integrate_twist(x: float, y: float, theta: float, vx: float, vy: float, omega: float, dt: float) -> tuple[float, float, float]:
    """Exact pose after holding the body twist ``(vx, vy, omega)`` for ``dt`` seconds.

    With a constant body twist the heading turns linearly and the world velocity
    rotates with it; the closed form below integrates eq. (15) exactly. For a
    tiny rotation it falls back to the midpoint rule, whose error there is
    O((omega dt)^2) relative, far below double precision of the closed form's
    cancellation.
    """
    dtheta = omega * dt
    theta1 = theta + dtheta
    if abs(dtheta) < 1e-6:
        tm = theta + 0.5 * dtheta
        c, s = math.cos(tm), math.sin(tm)
        # second-order correction of the chord (sinc(dtheta/2) ~ 1 - dtheta^2/24)
        f = 1.0 - dtheta * dtheta / 24.0
        return (x + f * (c * vx - s * vy) * dt, y + f * (s * vx + c * vy) * dt, theta1)
    s0, c0 = math.sin(theta), math.cos(theta)
    s1, c1 = math.sin(theta1), math.cos(theta1)
    return (
        x + (vx * (s1 - s0) + vy * (c1 - c0)) / omega,
        y + (vx * (c0 - c1) + vy * (s1 - s0)) / omega,
        theta1,
    )


def limit_wheels(wheels: Sequence[float], limit: float) -> tuple[tuple[float, float, float, float], bool]:
    """Wheel speeds within ``+-limit`` with the direction of travel kept: when any exceeds the limit,
    all four are scaled by the one factor ``limit / max|w|`` (the fastest lands on the limit; the
    clip after the product only catches its last-bit rounding). Returns the speeds and whether they
    were scaled. Clamping each wheel alone would turn the twist: [0.8, 0.4, 0] m/s drives at 18.4
    degrees instead of 26.6 on a youBot (docs/wire.md, "Wheel limit").
    """
    w1, w2, w3, w4 = wheels
    fastest = max(abs(w1), abs(w2), abs(w3), abs(w4))
    if not fastest > limit:
        return (w1, w2, w3, w4), False
    f = limit / fastest
    return (max(-limit, min(limit, w1 * f)), max(-limit, min(limit, w2 * f)), max(-limit, min(limit, w3 * f)), max(-limit, min(limit, w4 * f))), True


def wrap_angle(angle):  # float -> float, ndarray -> ndarray
    """Wrap an angle (a float or a numpy array of them) to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
