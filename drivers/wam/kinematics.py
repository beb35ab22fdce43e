"""WAM kinematics: DH tables, joint limits and the motor↔joint transmission (libbarrett's config).

Standard DH rows ``(alpha, a, d)`` (``config/wam7w.conf``, ``wam4.conf``)::

    base yaw     (-pi/2,  0,      0    )
    base pitch   ( pi/2,  0,      0    )
    twist        (-pi/2,  0.045,  0.55 )
    elbow        ( pi/2, -0.045,  0    )
    wrist yaw    (-pi/2,  0,      0.30 )   7-DOF only
    wrist pitch  ( pi/2,  0,      0    )   7-DOF only
    wrist twist  ( 0,     0,      0.0609)  7-DOF only

libbarrett writes the last 7-DOF row with alpha = -pi/2 followed by a tool
plate with alpha = +pi/2; the product is the same transform as alpha = 0 with
no tool plate, which is what we use. The 4-DOF WAM ends in a tool plate at
d = 0.36 m.

Tool centre point. The 7-DOF WAM carries a BarrettHand on its tool plate, and
its tracked, commanded and published pose is the hand's grasp point, the
centre between the fingertips: :data:`TCP7` along the tool plate's z axis
(``bhand_grasp_joint``, 0.12 m from the hand's base on the plate, in the
BarrettHand model of jhu-lcsr/barrett_model ``models/hand.urdf.xacro``; its
palm surface is 0.08 m out). :func:`wam7`'s chain ends there, and so does the
MuJoCo ``tool`` site of :mod:`drivers.wam.model`, which IK and the controller
use, so one constant moves them all.

Transmission: motor angles ``m = j2mp @ q``; puck counts
``= m * CTS / (2 pi)`` with CTS = 4096 (magnetic) or 40960 (optical
encoders). Joint angles are ``inv(j2mp) @ m``. Torques go the other way:
motor torques ``= inv(j2mp)ᵀ @ joint torques`` and a puck's torque command is
the motor torque times its ``IPNM`` (puck units per N·m).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from drivers.dh import Chain, dh_tool
from drivers.motion import JointMotion, demo

_H = np.pi / 2
_DH7 = np.array([
    [-_H, 0.0, 0.0],
    [_H, 0.0, 0.0],
    [-_H, 0.045, 0.55],
    [_H, -0.045, 0.0],
    [-_H, 0.0, 0.30],
    [_H, 0.0, 0.0],
    [0.0, 0.0, 0.0609],
])
# Joint ranges from Barrett's WAM documentation (radians).
_LOWER7 = np.array([-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])
_UPPER7 = np.array([2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])
_J2MP7 = np.array([
    [-42.0, 0, 0, 0, 0, 0, 0],
    [0, 28.25, -16.8155, 0, 0, 0, 0],
    [0, -28.25, -16.8155, 0, 0, 0, 0],
    [0, 0, 0, -18.0, 0, 0, 0],
    [0, 0, 0, 0, 9.7, -9.7, 0],
    [0, 0, 0, 0, 9.7, 9.7, 0],
    [0, 0, 0, 0, 0, 0, -14.93],
])
_NAMES = ("base_yaw", "base_pitch", "twist", "elbow", "wrist_yaw", "wrist_pitch", "wrist_twist")
HOME7 = np.array([0.0, -1.9, 0.0, 3.14, 0.0, 0.0, 0.0])
HOME4 = np.array([0.0, -1.96, 0.0, 3.15])
TCP7 = 0.12  # m from the tool plate along its z axis to the BarrettHand's grasp point (module docstring)
READY7 = np.array([0.0, 1.10, 0.0, 2.39, 0.0, -0.35, 0.0])  # on MOUNT7: the hand pointing down, its TCP 0.13 m over the table
# m: the 7-DOF WAM's base (its shoulder, DH frame 0) in the table frame of pft.datasets.world3d (z up, table top at
# z = 0, workspace along +x), axes parallel to it: the mount reaching the most mount-choice scenes' poses, kept when
# re-scored with the polished IK (drivers.wam.model, docs/drivers.md)
MOUNT7 = np.array([0.1, 0.0, 0.4])
CTS_MAGNETIC = 4096
CTS_OPTICAL = 40960


@dataclass(frozen=True, eq=False)
class WamModel:
    """A WAM: its kinematic chain, transmission matrix ``j2mp`` (n_joints, n_joints) and home pose."""

    name: str
    chain: Chain
    j2mp: np.ndarray
    home: np.ndarray

    @property
    def dof(self) -> int:
        return self.chain.n_joints

    @property
    def pucks(self) -> tuple[int, ...]:
        return tuple(range(1, self.dof + 1))

    def motor_from_joint(self, q: np.ndarray) -> np.ndarray:
        """Motor angles (..., dof) in radians from joint angles (..., dof)."""
        return np.asarray(q, dtype=float) @ self.j2mp.T

    def joint_from_motor(self, m: np.ndarray) -> np.ndarray:
        """Joint angles (..., dof) from motor angles (..., dof), radians."""
        return np.asarray(m, dtype=float) @ self._m2jp.T

    def motor_torque_from_joint(self, tau: np.ndarray) -> np.ndarray:
        """Motor torques (..., dof) N·m from joint torques (..., dof): libbarrett's ``j2mt = m2jpᵀ``."""
        return np.asarray(tau, dtype=float) @ self._m2jp

    def joint_torque_from_motor(self, tau_m: np.ndarray) -> np.ndarray:
        """Joint torques (..., dof) N·m from motor torques (..., dof): ``j2mpᵀ`` (power is conserved)."""
        return np.asarray(tau_m, dtype=float) @ self.j2mp

    @cached_property
    def _m2jp(self) -> np.ndarray:
        return np.linalg.inv(self.j2mp)

    def counts_from_joint(self, q: np.ndarray, cts: np.ndarray | int) -> np.ndarray:
        """Puck counts (..., dof) as int64, floored like libbarrett's ``rad2counts``."""
        return np.floor(self.motor_from_joint(q) * np.asarray(cts) / (2 * np.pi)).astype(np.int64)

    def joint_from_counts(self, counts: np.ndarray, cts: np.ndarray | int) -> np.ndarray:
        """Joint angles (..., dof) from puck counts (..., dof)."""
        return self.joint_from_motor(np.asarray(counts, dtype=float) * (2 * np.pi) / np.asarray(cts, dtype=float))


def mount7() -> np.ndarray:
    """The base's pose in the table frame (4, 4): a translation by :data:`MOUNT7` m."""
    T = np.eye(4)
    T[:3, 3] = MOUNT7
    return T


def wam7() -> WamModel:
    """The 7-DOF WAM with wrist (``wam7w``) on its mount, ending at the hand's grasp point (:data:`TCP7`): poses in
    the table frame (:func:`mount7`)."""
    chain = Chain(_DH7, dh_tool(d=TCP7), _LOWER7, _UPPER7, _NAMES, base=mount7())
    return WamModel("wam7", chain, _J2MP7, HOME7)


def wam4() -> WamModel:
    """The 4-DOF WAM: the first four links and a tool plate 0.36 m along the last z axis."""
    chain = Chain(_DH7[:4], dh_tool(d=0.36), _LOWER7[:4], _UPPER7[:4], _NAMES[:4])
    return WamModel("wam4", chain, _J2MP7[:4, :4], HOME4)


def demo_motion(arm: WamModel, **kwargs) -> JointMotion:
    """The simulator's default motion: shoulder forward and elbow bent, then every joint swings out and back."""
    ready = np.zeros(arm.dof)
    ready[1], ready[3] = 0.6, 1.2  # clear of the base
    return demo(ready, np.linspace(0.5, -0.3, arm.dof), **kwargs)


def model(dof: int) -> WamModel:
    """``wam4()`` or ``wam7()`` by number of joints."""
    if dof == 7:
        return wam7()
    if dof == 4:
        return wam4()
    raise ValueError(f"dof: a WAM has 4 or 7 joints, got {dof}")
