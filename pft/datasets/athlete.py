"""The ATHLETE "move box to platform" task (thesis sec. 7, Fig. 7-8 to 7-10): scene and teleoperator.

World
-----
Metres, seconds, the limb's base frame (its hip mount on the chassis): +z
up, the ground at z = :data:`GROUND`. A box (:data:`BOX_SIZE`) stands on the
ground and a platform (:data:`PLATFORM_SIZE`) beside it; a
:class:`Placement` says where, and :func:`random_placement` draws one in
the areas :data:`BOX_AREA` and :data:`PLATFORM_AREA` (the thesis moved both
"to slightly different locations" between demonstrations). The tracked
points are :data:`NAMES`: the effector (the tool point between the gripper's
jaws), the box's centre and the platform's centre.

Task
----
Tool pointing down (:data:`TOOL_DOWN`) all along: from the start
(:func:`start_pose`, :data:`APPROACH` above the box's top: the operator has
brought the tool there) down onto the box's top, close the gripper, lift the box
clear of the platform, carry it over the platform, lower it until it sits on
the platform's top (:data:`PLACE_CLEARANCE` above), open, withdraw upward.

The teleoperator
----------------
:func:`operator_path` is what a person commanding the limb's tool would
send: the task as pose segments executed with the human-like variability of
:class:`pft.datasets.handpath.Variability` at ATHLETE scale
(:data:`ATHLETE_VARIABILITY`: a larger wander than at WAM scale, no sensor
noise and no grasp offset: the recording comes from the limb's joints and
the box's physics). The demonstrations themselves come from driving the simulated limb
with this path (``drivers.athlete``), so they carry the limb's own lag and
the physics of the box; this module stays pure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import axis_angle, qmul
from .handpath import Plan, Segment, Variability, timeline, turn_wander

NAMES = ("effector", "box", "platform")
GROUND = -1.0                        # m below the hip mount
BOX_SIZE = (0.3, 0.3, 0.3)           # m, full edge lengths
PLATFORM_SIZE = (0.6, 0.6, 0.4)      # m, full edge lengths
BOX_AREA = ((1.85, -0.6), (2.15, -0.3))         # (x, y) low and high corners of the box's centre, m
PLATFORM_AREA = ((1.85, 0.75), (2.15, 1.05))    # the same for the platform's centre
TOOL_DOWN = np.array([0.0, 1.0, 0.0, 0.0])      # 180° about x: the tool's z axis points at the ground
APPROACH = 0.25                      # m above the box top where the task starts
CARRY = 0.3                          # m the box's bottom clears the platform top while carried
PLACE_CLEARANCE = 0.03               # m between the box's bottom and the platform top at release
RETRACT = 0.3                        # m the tool withdraws upward after release
TEMPO = 1.3                          # the limb is slow: segment durations × this
ATHLETE_VARIABILITY = Variability(start=0.02, endpoint=0.008, wander=0.03, grasp=0.0, yaw=0.05,
                                  turn=0.02, sensor=0.0, orientation=0.0)
_Z = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class Placement:
    """Where the box and the platform stand: centres ``box`` and ``platform`` (2,) (x, y), m, base frame."""

    box: np.ndarray
    platform: np.ndarray

    def __post_init__(self) -> None:
        for name in ("box", "platform"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (2,) or not np.all(np.isfinite(value)):
                raise ValueError(f"Placement.{name}: expected 2 finite numbers (x, y) in m, got {value.tolist()}")
            object.__setattr__(self, name, value)

    def centres(self) -> np.ndarray:
        """Centres of the box and the platform standing on the ground, shape (2, 3), m."""
        return np.array([[*self.box, GROUND + BOX_SIZE[2] / 2], [*self.platform, GROUND + PLATFORM_SIZE[2] / 2]])


def random_placement(rng: np.random.Generator | int | None = None) -> Placement:
    """Box and platform centres drawn uniformly in :data:`BOX_AREA` and :data:`PLATFORM_AREA`."""
    rng = np.random.default_rng(rng)
    return Placement(rng.uniform(*BOX_AREA), rng.uniform(*PLATFORM_AREA))


def _pose(p: np.ndarray) -> np.ndarray:
    return np.append(np.asarray(p, float), [0.0, 0.0])[None]


def start_pose(placement: Placement) -> np.ndarray:
    """Where the task starts: the tool point (3,) m, :data:`APPROACH` above the box's top centre."""
    return placement.centres()[0] + [0.0, 0.0, BOX_SIZE[2] / 2 + APPROACH]


def task_plan(placement: Placement) -> Plan:
    """The nominal "move box to platform" in the base frame (poses as in :mod:`pft.datasets.handpath`)."""
    box, platform = placement.centres()
    top = box + [0.0, 0.0, BOX_SIZE[2] / 2]
    platform_top = platform[2] + PLATFORM_SIZE[2] / 2
    carry_z = platform_top + CARRY + BOX_SIZE[2]
    place = np.array([*platform[:2], platform_top + PLACE_CLEARANCE + BOX_SIZE[2]])
    segments = (Segment(_pose(top), 0),
                Segment(_pose(top), 1, still=True, extra=0.1),
                Segment(_pose([*top[:2], carry_z]), 1, 0.5), Segment(_pose([*platform[:2], carry_z]), 1, 0.5),
                Segment(_pose(place), 1), Segment(_pose(place), 0, still=True, extra=0.1),
                Segment(_pose(place + [0.0, 0.0, RETRACT]), 0))
    return Plan(np.append(start_pose(placement), [0.0, 0.0]), segments, held="box", tempo=TEMPO)


def operator_path(placement: Placement, *, variability: Variability = ATHLETE_VARIABILITY,
                  rng: np.random.Generator | int | None = None, dt: float = 0.01
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One teleoperator's tool setpoints for the task in ``placement``.

    Returns
    -------
    t : ndarray of shape (n_steps,), s from 0 every ``dt``
    P : ndarray of shape (n_steps, 3), tool point, m, base frame
    Q : ndarray of shape (n_steps, 4), tool orientation [w, x, y, z] (about :data:`TOOL_DOWN`)
    grip : ndarray of shape (n_steps,), int, 1 = gripper closed
    """
    if not isinstance(variability, Variability):
        raise TypeError(f"variability: expected a Variability, got {type(variability).__name__}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive sample period in s, got {dt}")
    rng = np.random.default_rng(rng)
    X, grip = timeline(task_plan(placement), variability, rng, float(dt))
    turn = turn_wander(len(X), variability.turn, rng)
    Q = qmul(_rotvec(turn), qmul(axis_angle(_Z, X[:, 4]), axis_angle(_X, np.pi + X[:, 3])))
    return np.arange(len(X)) * dt, X[:, :3], Q, grip


def _rotvec(w: np.ndarray) -> np.ndarray:
    return axis_angle(w, np.linalg.norm(w, axis=-1))
