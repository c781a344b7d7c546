"""Zenoh key expressions: everything lives under ``snpid/<robot>/``.

=============================  ==========  =====================================
key                            kind        payload
=============================  ==========  =====================================
``snpid/<robot>/base/wheel_cmd``  pub/sub  ``wheel_cmd`` (controller -> plant)
``snpid/<robot>/base/odometry``   pub/sub  ``odometry`` (plant -> controller)
``snpid/<robot>/base/status``     query    reply: ``status`` map (params, counters, flags)
``snpid/<robot>/base/reset``      query    zero the odometry (driver's setBasePosition)
``snpid/<robot>/sim/step``        query    lockstep ``step`` -> ``step_reply``
``snpid/<robot>/alive/plant``     liveliness token of the plant process
``snpid/<robot>/alive/controller`` liveliness token of the controller process
=============================  ==========  =====================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_ROBOT = "youbot"
_ROBOT_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_robot_id(robot: str) -> str:
    """Return ``robot`` if it is a valid robot id (one key chunk, no wildcards)."""
    if not isinstance(robot, str) or not _ROBOT_ID.match(robot):
        raise ValueError(f"invalid robot id {robot!r}: use 1-64 letters, digits, '_' or '-'")
    return robot


@dataclass(frozen=True, slots=True)
class Keys:
    """All key expressions of one robot."""

    robot: str = DEFAULT_ROBOT

    def __post_init__(self) -> None:
        check_robot_id(self.robot)

    @property
    def prefix(self) -> str:
        return f"snpid/{self.robot}"

    @property
    def wheel_cmd(self) -> str:
        return f"{self.prefix}/base/wheel_cmd"

    @property
    def odometry(self) -> str:
        return f"{self.prefix}/base/odometry"

    @property
    def status(self) -> str:
        return f"{self.prefix}/base/status"

    @property
    def reset(self) -> str:
        return f"{self.prefix}/base/reset"

    @property
    def step(self) -> str:
        return f"{self.prefix}/sim/step"

    @property
    def alive_plant(self) -> str:
        return f"{self.prefix}/alive/plant"

    @property
    def alive_controller(self) -> str:
        return f"{self.prefix}/alive/controller"
