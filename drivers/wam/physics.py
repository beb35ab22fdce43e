"""The WAM in MuJoCo: joint torques in, joint angles out, under gravity, with a table, objects and an operator.

:class:`WamPhysics` integrates the model of :mod:`drivers.wam.model` with a
fixed step (``model.TIMESTEP``). The joint torques set by :meth:`set_torque`
are held between calls (the pucks hold their last torque); with none the arm
sags. Two more forces act on the hand, both at the tool site:

* the **operator**: a spring–damper pulling the tool toward a target pose, as
  a person's hand on the arm would (``OPERATOR_STIFFNESS`` N/m,
  ``OPERATOR_ROT_STIFFNESS`` N·m/rad and their dampings). The target is a
  callable ``t → (p (3,), q (4,) [w, x, y, z] or None, hand closure 0..1 or None)``
  or a :class:`~drivers.motion.JointMotion`, whose forward kinematics is the
  target. It guides a gravity-compensated arm the way a demonstrator guides
  a WAM; it cannot lift an arm that is not compensated.
* a **push** (:meth:`push`): a constant force (3,) N, e.g. the compliance test's 10 N.

The hand closure (0 open .. 1 closed) comes from the operator (while it
gives one) or :meth:`set_hand` (the simulator's ``SET M`` to the hand pucks). A **grasp** is a weld constraint between the hand and a free
object (``cup``, ``bowl``): when the hand closes past one half with the
object's centre within ``GRASP_RADIUS`` of the tool site, the object is welded
where it is; it is released when the hand opens. Objects and the table are
bodies, so collisions and a carried object are physical.
"""

from __future__ import annotations

from typing import Callable, Union

import numpy as np

from drivers.motion import JointMotion

from . import model as wam_model
from .ik import rotation_error
from .kinematics import READY7, wam7

OPERATOR_STIFFNESS = 400.0       # N/m
OPERATOR_DAMPING = 40.0          # N·s/m
OPERATOR_ROT_STIFFNESS = 4.0     # N·m/rad
OPERATOR_ROT_DAMPING = 0.4       # N·m·s/rad
GRASP_RADIUS = 0.08              # m

Target = Callable[[float], tuple[np.ndarray, Union[np.ndarray, None], Union[float, None]]]


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ImportError(f"the WAM physics needs the sim extra (pip install 'pft[sim]'): {exc}") from exc
    return mujoco


def motion_target(motion: JointMotion) -> Target:
    """An operator target playing ``motion``: its forward kinematics (the WAM 7's) and its hand closure."""
    chain = wam7().chain

    def target(t: float) -> tuple[np.ndarray, np.ndarray, float]:
        q, hand = motion.at(t)
        p, quat = chain.pose(q)
        return p, quat, hand
    return target


class WamPhysics:
    """One simulated WAM 7 on its table.

    Parameters
    ----------
    objects : dict name → (x, y) or (x, y, z), optional
        Table objects (names of ``model.OBJECT_GEOMS``), m; default ``model.DEFAULT_OBJECTS``.
    q0 : ndarray (7,), optional
        Initial joint angles, radians; default :data:`~drivers.wam.kinematics.READY7`.
    table : bool
        Build the table and objects (False: the arm alone).
    """

    def __init__(self, objects: dict[str, tuple[float, ...]] | None = None, *, q0: np.ndarray | None = None,
                 table_z: float = 0.0, table: bool = True):
        mujoco = _mujoco()
        self._mj = mujoco
        self.model = wam_model.load(objects, table_z=table_z, table=table)
        self.data = mujoco.MjData(self.model)
        self._jnt = np.array([self.model.joint(n).id for n in wam_model.JOINT_NAMES])
        self._qadr = self.model.jnt_qposadr[self._jnt]
        self._vadr = self.model.jnt_dofadr[self._jnt]
        self._site = self.model.site(wam_model.TOOL_SITE).id
        self._hand_body = self.model.body(wam_model.HAND_BODY).id
        self._welds = {self.model.body(self.model.eq_obj2id[i]).name: i for i in range(self.model.neq)}
        q0 = READY7 if q0 is None else wam7().chain.check_joints(q0, "q0")
        self.data.qpos[self._qadr] = q0
        self._mj.mj_forward(self.model, self.data)
        self.torque = np.zeros(7)
        self.force = np.zeros(3)
        self.operator: Target | None = None
        self.hand = 0.0
        self.grasped: str | None = None
        self._qfrc = np.zeros(self.model.nv)

    # -- inputs ------------------------------------------------------------------
    def set_torque(self, tau: np.ndarray) -> None:
        """Joint torques (7,) N·m, held until the next call."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (7,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"tau: expected 7 finite joint torques, got {tau}")
        self.torque = tau

    def push(self, force: np.ndarray | None) -> None:
        """A constant force (3,) N on the tool site, world frame; ``None`` removes it."""
        self.force = np.zeros(3) if force is None else np.asarray(force, dtype=float).reshape(3)

    def set_operator(self, operator: Target | JointMotion | None) -> None:
        """The operator's target (see the module docstring); ``None`` lets go."""
        self.operator = motion_target(operator) if isinstance(operator, JointMotion) else operator

    def set_hand(self, closure: float) -> None:
        """Hand closure 0 (open) .. 1 (closed); grasps or releases (see the module docstring)."""
        self.hand = float(np.clip(closure, 0.0, 1.0))
        if self.hand > 0.5 and self.grasped is None:
            self._try_grasp()
        elif self.hand <= 0.5 and self.grasped is not None:
            self.data.eq_active[self._welds[self.grasped]] = 0
            self.grasped = None

    # -- state --------------------------------------------------------------------
    @property
    def t(self) -> float:
        return float(self.data.time)

    def q(self) -> np.ndarray:
        """Joint angles (7,), radians."""
        return self.data.qpos[self._qadr].copy()

    def qd(self) -> np.ndarray:
        """Joint velocities (7,), rad/s."""
        return self.data.qvel[self._vadr].copy()

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool site position (3,) m and orientation (4,) [w, x, y, z], world frame."""
        quat = np.empty(4)
        self._mj.mju_mat2Quat(quat, self.data.site_xmat[self._site])
        return self.data.site_xpos[self._site].copy(), quat

    def object_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every table object's position (3,) m and orientation (4,) [w, x, y, z]."""
        out = {}
        for name in wam_model.OBJECT_GEOMS:
            try:
                body = self.model.body(name)
            except KeyError:
                continue
            out[name] = (self.data.xpos[body.id].copy(), self.data.xquat[body.id].copy())
        return out

    def tool_velocity(self) -> np.ndarray:
        """Tool site linear velocity (3,) m/s, world frame."""
        vel = np.zeros(6)
        self._mj.mj_objectVelocity(self.model, self.data, self._mj.mjtObj.mjOBJ_SITE, self._site, vel, 0)
        return vel[3:].copy()

    # -- time ---------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """``n`` steps of ``model.TIMESTEP`` seconds."""
        for _ in range(n):
            self._apply()
            self._mj.mj_step(self.model, self.data)

    def step_to(self, t: float) -> int:
        """Steps until the simulated time reaches ``t`` seconds; returns how many."""
        n = int(np.floor((t - self.t) / self.model.opt.timestep + 1e-9))
        self.step(max(n, 0))
        return max(n, 0)

    def _apply(self) -> None:
        self._qfrc[:] = 0.0
        self._qfrc[self._vadr] = self.torque
        force, torque = self.force.copy(), np.zeros(3)
        if self.operator is not None:
            f, tq = self._operator_wrench()
            force += f
            torque += tq
        if force.any() or torque.any():
            self._mj.mj_applyFT(self.model, self.data, force, torque, self.data.site_xpos[self._site],
                                self._hand_body, self._qfrc)
        self.data.qfrc_applied[:] = self._qfrc

    def _operator_wrench(self) -> tuple[np.ndarray, np.ndarray]:
        p_target, q_target, hand = self.operator(self.t)
        if hand is not None and hand != self.hand:
            self.set_hand(hand)
        vel = np.zeros(6)
        self._mj.mj_objectVelocity(self.model, self.data, self._mj.mjtObj.mjOBJ_SITE, self._site, vel, 0)
        p, quat = self.tool_pose()
        force = OPERATOR_STIFFNESS * (np.asarray(p_target) - p) - OPERATOR_DAMPING * vel[3:]
        torque = -OPERATOR_ROT_DAMPING * vel[:3]
        if q_target is not None:
            torque += OPERATOR_ROT_STIFFNESS * rotation_error(np.asarray(q_target, dtype=float), quat)
        return force, torque

    def _try_grasp(self) -> None:
        tool = self.data.site_xpos[self._site]
        for name, eq in self._welds.items():
            body = self.model.body(name).id
            if np.linalg.norm(self.data.xpos[body] - tool) < GRASP_RADIUS:
                self._weld(eq, body)
                self.grasped = name
                return

    def _weld(self, eq: int, body: int) -> None:
        # relpose: the object's pose in the hand's frame now, so the weld holds it where it is
        h = self._hand_body
        R = self.data.xmat[h].reshape(3, 3)
        rel_q, inv = np.empty(4), np.empty(4)
        self._mj.mju_negQuat(inv, self.data.xquat[h])
        self._mj.mju_mulQuat(rel_q, inv, self.data.xquat[body])
        self.model.eq_data[eq, :3] = 0.0
        self.model.eq_data[eq, 3:6] = R.T @ (self.data.xpos[body] - self.data.xpos[h])
        self.model.eq_data[eq, 6:10] = rel_q
        self.model.eq_data[eq, 10] = 1.0
        self.data.eq_active[eq] = 1

