"""Inverse kinematics with orientation for the 7-DOF WAM, on MuJoCo's Jacobians.

Why MuJoCo: the simulator and the controller already hold the model of
:mod:`drivers.wam.model`, and ``mj_jacSite`` gives the exact site Jacobian
of that model; one model of the arm serves simulation, control and IK.

:meth:`WamIK.solve` runs damped least squares on the 6-D pose error (position
in metres, rotation vector in radians, world frame)::

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e  +  (I − J⁺ J) k_null (q_rest − q)

The second term spends the seventh degree of freedom pulling toward a rest
pose; every iterate is clipped into the joint limits. From the given start it
tries the rest pose and a few fixed random starts next; when none reaches the
tolerances it raises :class:`IKError` with the smallest errors found.
"""

from __future__ import annotations

import numpy as np

from pft.geometry import unit_quaternions

from . import model as wam_model
from .kinematics import READY7, wam7

LIMIT_MARGIN = 1e-3  # rad kept inside the joint limits


class IKError(ValueError):
    """No joint angles within the limits reach the pose within the tolerances."""


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ImportError(f"WAM IK needs the sim extra (pip install 'pft[sim]'): {exc}") from exc
    return mujoco


def rotation_error(q_target: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad, world frame, turning ``q`` into ``q_target`` ([w, x, y, z]; sign-invariant)."""
    mujoco = _mujoco()
    local, R = np.empty(3), np.empty(9)
    # mju_subQuat wraps the angle into (−π, π], so q and −q give the same error
    mujoco.mju_subQuat(local, np.asarray(q_target, dtype=float), np.asarray(q, dtype=float))
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3) @ local


class WamIK:
    """IK for the WAM 7's tool site (the frame of :func:`drivers.wam.kinematics.wam7`).

    Parameters
    ----------
    rest : ndarray (7,)
        Pose the null space pulls toward, radians.
    damping : float
        λ of the damped least squares (m or rad).
    null_gain : float
        k_null per iteration.
    tol_p, tol_r : float
        Tolerances: position error, m; rotation error, rad.
    """

    def __init__(self, rest: np.ndarray | None = None, *, damping: float = 0.02, null_gain: float = 0.1,
                 iterations: int = 300, tol_p: float = 1e-4, tol_r: float = 1e-3, restarts: int = 8):
        mujoco = _mujoco()
        self._mj = mujoco
        self.chain = wam7().chain
        self.rest = READY7.copy() if rest is None else self.chain.check_joints(rest, "rest")
        self.damping, self.null_gain, self.iterations = damping, null_gain, iterations
        self.tol_p, self.tol_r, self.restarts = tol_p, tol_r, restarts
        self.model = wam_model.load(table=False)
        self.data = mujoco.MjData(self.model)
        self._site = self.model.site(wam_model.TOOL_SITE).id
        self._lo, self._hi = self.chain.lower + LIMIT_MARGIN, self.chain.upper - LIMIT_MARGIN
        self._jac = np.zeros((6, self.model.nv))

    def pose_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool position (3,) m, orientation (4,) [w, x, y, z] and Jacobian (6, 7): rows linear then angular."""
        self.data.qpos[:7] = q
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_comPos(self.model, self.data)
        self._mj.mj_jacSite(self.model, self.data, self._jac[:3], self._jac[3:], self._site)
        quat = np.empty(4)
        self._mj.mju_mat2Quat(quat, self.data.site_xmat[self._site])
        return self.data.site_xpos[self._site].copy(), quat, self._jac[:, :7].copy()

    def solve(self, p: np.ndarray, quat: np.ndarray, q0: np.ndarray | None = None) -> np.ndarray:
        """Joint angles (7,) placing the tool at ``p`` (3,) m with orientation ``quat`` (4,) [w, x, y, z]."""
        p, quat = _check_pose(p, quat)
        starts = [self.rest] if q0 is None else [self.chain.check_joints(q0, "q0"), self.rest]
        rng = np.random.default_rng(0)
        starts += list(rng.uniform(self._lo, self._hi, size=(self.restarts, 7)))
        best = (np.inf, np.inf)
        for start in starts:
            q, ep, er = self._descend(p, quat, np.clip(start, self._lo, self._hi))
            if ep < self.tol_p and er < self.tol_r:
                return q
            best = min(best, (ep, er))
        raise IKError(f"pose: unreachable within the joint limits (p={np.round(p, 4).tolist()}); best of "
                      f"{len(starts)} starts: position error {best[0]:.4g} m, rotation error "
                      f"{np.degrees(best[1]):.3g} deg")

    def _descend(self, p: np.ndarray, quat: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        lam2 = self.damping ** 2
        ep = er = np.inf
        for _ in range(self.iterations):
            x, xq, J = self.pose_jacobian(q)
            e = np.concatenate([p - x, rotation_error(quat, xq)])
            ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if ep < self.tol_p and er < self.tol_r:
                break
            JJt = J @ J.T
            dq = J.T @ np.linalg.solve(JJt + lam2 * np.eye(6), e)
            null = np.eye(7) - np.linalg.pinv(J) @ J
            dq += null @ (self.null_gain * (self.rest - q))
            q = np.clip(q + dq, self._lo, self._hi)
        return q, ep, er


def _check_pose(p: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, quat = np.asarray(p, dtype=float), np.asarray(quat, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"p: expected a finite position (3,) in metres, got {p.tolist()}")
    if quat.shape != (4,) or not np.all(np.isfinite(quat)):
        raise ValueError(f"quat: expected a unit quaternion [w, x, y, z], got {quat.tolist()}")
    return p, unit_quaternions(quat, "quat")
