"""pft: probabilistic flow tubes for learning and recognizing manipulation tasks.

Notation (used in every module)
-------------------------------
n_steps
    samples of a trajectory or steps of a flow tube.
n_points
    points of interest; index 0 is always the robot effector.
n_dims
    position dimensions, 2 (planar world) or 3 (arms).
quaternions
    unit, [w, x, y, z]; q and −q are the same orientation.
units
    positions in metres (the 2-D world of the thesis uses its own units),
    time in seconds since the start of the trajectory, angles in radians.

The algorithms follow S. Dong, "Learning and Recognition of Hybrid
Manipulation Tasks in Variable Environments using Probabilistic Flow Tubes",
MIT PhD thesis, 2012 (chapters 3–6).
"""

from .features import MotionVariable, MotionVariables, identify_motion_variables
from .library import TaskEntry, TaskLibrary
from .recognize import RecognitionResult, Recognizer
from .trajectory import State, Trajectory
from .tube import FlowTube

__all__ = [
    "State", "Trajectory", "FlowTube", "MotionVariable", "MotionVariables", "identify_motion_variables",
    "TaskEntry", "TaskLibrary", "Recognizer", "RecognitionResult",
]
__version__ = "0.1.0"
