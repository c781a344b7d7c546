"""What one control tick produces for telemetry, results and tests.

A ``TickRecord`` is plain data: the control loop fills one per tick and hands it
off; the telemetry thread, the results writer and the tests read it. Nothing in
it refers back to live objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class TickRecord:
    """One control tick.

    Times are seconds. ``t`` is control time since the run started (simulated in
    lockstep/in-process, ``monotonic - start`` in real time).
    """

    step: int
    t: float
    reference: tuple[float, float, float]  # x_r, y_r, theta_r
    pose: tuple[float, float, float]  # pose the controller used (nan before the first odometry)
    error: tuple[float, float, float]  # x_e, y_e, theta_e (0 when no pose yet)
    u: tuple[float, float, float]  # u_x, u_y, u_theta, world frame
    wheels: tuple[float, float, float, float]  # commanded wheel speeds, rad/s, FL FR BL BR
    cmd_seq: int
    # per axis (x, y, theta) controller state dicts (see AxisController.state)
    states: tuple[dict[str, float], dict[str, float], dict[str, float]]
    stale: bool = False  # no fresh odometry: commanded zero, controllers frozen
    odom_seq: int = -1
    odom_age: float | None = None  # t - odometry.sampled, s
    cmd_latency: float | None = None  # newly acknowledged command: applied - sent, s
    lateness: float | None = None  # real time only: wake-up - deadline, s (from the schedule)
    wall: float | None = None  # monotonic time of the tick (real time only)
    odom_transport: float | None = None  # newest odometry accepted this tick: received - sent, s
    extra: dict[str, float] = field(default_factory=dict)
