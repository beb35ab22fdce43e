"""Setpoints from the executor to a driver on ``pft/robots/{robot}/command`` (README "command")."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import msgspec

from pft.sample import Quaternion, check_quaternion

from .base import Count, Point, RobotMessage, numbers

Stiffness = numbers(9, Annotated[float, msgspec.Meta(ge=-1e5, le=1e5)])
AxisStiffness = numbers(3, Annotated[float, msgspec.Meta(ge=0, le=1e3)])


class CommandMessage(RobotMessage, frozen=True):
    """One Cartesian setpoint for the effector, in the frame of the robot's ``state`` samples.

    ``p`` (3,) metres; ``q`` (4,) unit quaternion [w, x, y, z]; ``velocity`` (3,) feed-forward velocity, m/s;
    ``stiffness`` (9,) translational stiffness, N/m, a symmetric positive semi-definite 3 × 3 matrix row-major;
    ``rotational_stiffness`` (3,) N·m/rad about the effector's axes; ``gripper`` the discrete gripper channel
    (``None``: leave it). ``mode``: ``track`` follows the setpoint, ``hold`` keeps the current pose, ``stop``
    ends the execution (the driver holds and reports it on ``status``). ``execution`` numbers the execution
    the setpoint belongs to; a driver ignores setpoints of an older execution.
    """

    what: ClassVar[str] = "command"
    execution: Count
    seq: Count
    t: float
    p: Point
    q: Quaternion
    velocity: Point = msgspec.field(default_factory=lambda: [0.0] * 3)
    stiffness: Stiffness = msgspec.field(default_factory=lambda: [0.0] * 9)
    rotational_stiffness: AxisStiffness = msgspec.field(default_factory=lambda: [0.0] * 3)
    gripper: int | None = None
    mode: Literal["track", "hold", "stop"] = "track"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_quaternion(self.q, ".q")
        k = self.stiffness
        if any(abs(k[3 * i + j] - k[3 * j + i]) > 1e-6 * (1.0 + abs(k[3 * i + j])) for i in range(3) for j in range(i)):
            raise ValueError(".stiffness: expected a symmetric 3 x 3 matrix (row-major)")
