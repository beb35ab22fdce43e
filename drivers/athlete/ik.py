"""Inverse kinematics with orientation for the limb: MuJoCo's site Jacobians, damped least squares, joint limits.

The limb model is :func:`drivers.athlete.physics.model_xml` of the chain, so
the IK's forward kinematics and Jacobians are the simulator's own (MuJoCo
computes both; nothing kinematic is written here). One iteration solves

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e,    e = [p* − p ; w · r],   J = [J_p ; w · J_r]

where ``r`` is the rotation vector from the current to the target
orientation (world frame, the target's sign aligned first: q and −q are one
rotation), ``w`` = :data:`ORIENTATION_WEIGHT` m/rad trades metres against
radians, and λ = ``damping`` keeps the step bounded near singularities. Each
step is capped at :data:`MAX_STEP` rad per joint and the result is clipped to
the joint limits, so an unreachable target ends at the nearest reachable
pose found, reported as not converged rather than raised.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from drivers.dh import Chain
from pft.geometry import unit_quaternions

from .physics import model_xml

ORIENTATION_WEIGHT = 0.5   # m per rad
MAX_STEP = 0.3             # rad per joint and iteration
POSITION_TOLERANCE = 1e-4  # m
ORIENTATION_TOLERANCE = 1e-3   # rad


@dataclass(frozen=True)
class Solution:
    """``q`` (n_joints,) radians; the remaining ``position_error`` (m) and ``orientation_error`` (rad)."""

    q: np.ndarray
    position_error: float
    orientation_error: float
    converged: bool
    iterations: int


class LimbIK:
    """IK for ``chain`` on a kinematics-only MuJoCo copy of the limb (its own ``MjData``)."""

    def __init__(self, chain: Chain, *, damping: float = 0.02, iterations: int = 100):
        if not (np.isfinite(damping) and damping > 0):
            raise ValueError(f"damping: expected a positive number, got {damping}")
        self.chain, self.damping, self.iterations = chain, float(damping), int(iterations)
        self.model = mujoco.MjModel.from_xml_string(model_xml(chain))
        self.data = mujoco.MjData(self.model)
        m = self.model
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in chain.names]
        self._qadr, self._dof = m.jnt_qposadr[ids], m.jnt_dofadr[ids]
        self._site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
        self._jacp, self._jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool point (3,) m and orientation (4,) [w, x, y, z] at joints ``q``, base frame."""
        self._kinematics(self.chain.check_joints(q, "q"))
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._site])
        return self.data.site_xpos[self._site].copy(), quat

    def _kinematics(self, q: np.ndarray) -> None:
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def _error(self, p_target: np.ndarray, q_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position error (3,) m and rotation vector (3,) rad, world frame, from the tool to the target."""
        d = self.data
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._site])
        target = q_target if float(q_target @ quat) >= 0 else -q_target
        r_local = np.empty(3)
        mujoco.mju_subQuat(r_local, target, quat)
        return p_target - d.site_xpos[self._site], d.site_xmat[self._site].reshape(3, 3) @ r_local

    def solve(self, p: np.ndarray, quat: np.ndarray, q0: np.ndarray) -> Solution:
        """Joints placing the tool at ``p`` (3,) m with orientation ``quat`` (4,) [w, x, y, z], from ``q0``."""
        p = _finite(p, (3,), "p")
        quat = _finite(quat, (4,), "quat")
        quat = unit_quaternions(quat, "quat")
        q = np.clip(self.chain.check_joints(q0, "q0"), self.chain.lower, self.chain.upper)
        w, lam2 = ORIENTATION_WEIGHT, self.damping ** 2
        for it in range(self.iterations + 1):
            self._kinematics(q)
            e_p, e_r = self._error(p, quat)
            ep, er = float(np.linalg.norm(e_p)), float(np.linalg.norm(e_r))
            if (ep <= POSITION_TOLERANCE and er <= ORIENTATION_TOLERANCE) or it == self.iterations:
                break
            mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
            J = np.vstack([self._jacp[:, self._dof], w * self._jacr[:, self._dof]])
            e = np.concatenate([e_p, w * e_r])
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            q = np.clip(q + np.clip(dq, -MAX_STEP, MAX_STEP), self.chain.lower, self.chain.upper)
        return Solution(q, ep, er, ep <= POSITION_TOLERANCE and er <= ORIENTATION_TOLERANCE, it)


def _finite(x, shape: tuple[int, ...], name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != shape or not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: expected {shape[0]} finite numbers, got {x.tolist()}")
    return x
