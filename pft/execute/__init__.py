"""Execution (thesis sec. 4.4, 7.1.4, 8.1.1, 8.1.2): from a tube in the current scene to the
time-parametrized path, stiffness and gripper commands a robot follows. Pure: no I/O."""

from .compliance import SIGMA_STIFF, SIGMA_STIFF_ROTATION
from .execution import GRIPPER, Current, Execution, Report
from .limits import DEFAULT_LIMITS, ExecutionLimits
from .bindings import bind, end_target, mirror_quaternion, mirror_state, mirror_tube, tube_for
from .obstacles import Obstacle, obstacles_from_state
from .plan import plan_execution

__all__ = ["DEFAULT_LIMITS", "GRIPPER", "SIGMA_STIFF", "SIGMA_STIFF_ROTATION", "Current", "Execution",
           "ExecutionLimits", "Obstacle", "Report", "bind", "end_target", "mirror_quaternion", "mirror_state",
           "mirror_tube", "obstacles_from_state", "plan_execution", "tube_for"]
