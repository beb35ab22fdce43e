"""Inverse kinematics with orientation for the 7-DOF WAM, on MuJoCo's Jacobians.

Why MuJoCo: the simulator and the controller already hold the model of
:mod:`drivers.wam.model`, and ``mj_jacSite`` gives the exact site Jacobian
of that model; one model of the arm serves simulation, control and IK.

:meth:`WamIK.solve` runs damped least squares on the 6-D pose error (position
in metres, rotation vector in radians, world frame)::

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e  +  (I − J⁺ J) k_null (q_rest − q)

The second term spends the seventh degree of freedom pulling toward a rest
pose; every iterate is clipped into the joint limits, and a descent that stops
gaining (stuck on a limit) ends early. Starts, in turn: the given one, the rest
pose, the rest pose turned toward the target about joint 1 with the elbow swung
either way about the shoulder–wrist line (joint 3), then a few fixed random
ones. When no descent reaches the tolerances, the few that came closest are
polished by bounded least squares (``scipy.optimize.least_squares``, trust
region reflective, the joint limits as bounds: a clipped descent stalls on a
limit where a bounded solver slides along it) on the position error and the
part of the rotation error beyond half the rotation tolerance, so a pose whose
orientation need only be within a cone is solved as such. When none reaches
the tolerances it raises :class:`IKError` with the smallest errors found.
"""

from __future__ import annotations

import numpy as np

from pft.geometry import unit_quaternions

from . import model as wam_model
from .kinematics import READY7, wam7

LIMIT_MARGIN = 1e-3  # rad kept inside the joint limits
SWINGS = (0.0, -1.2, 1.2)  # rad of joint 3 (the elbow about the shoulder–wrist line) in the turned starts
ROT_SCALE = 0.1  # m per rad: a rotation error weighs as much as this lever's position error in the polish
POLISH_EVALUATIONS = 200  # residual evaluations the bounded least squares may spend per start
STALL_WINDOW, STALL_RATIO = 30, 0.99  # a descent stops when this many iterations gained less than 1 %
POLISHED = 3  # starts polished when no descent reaches the pose: those that came closest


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
    restarts : int
        Fixed random starts after the rest and turned ones.
    polish : bool
        Whether the closest descents are polished by bounded least squares (module docstring).
    """

    def __init__(self, rest: np.ndarray | None = None, *, damping: float = 0.02, null_gain: float = 0.1,
                 iterations: int = 300, tol_p: float = 1e-4, tol_r: float = 1e-3, restarts: int = 8,
                 polish: bool = True):
        mujoco = _mujoco()
        self._mj = mujoco
        self.chain = wam7().chain
        self.rest = READY7.copy() if rest is None else self.chain.check_joints(rest, "rest")
        self.damping, self.null_gain, self.iterations = damping, null_gain, iterations
        self.tol_p, self.tol_r, self.restarts, self.polish = tol_p, tol_r, restarts, polish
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
        starts = self._starts(p, q0)
        ends, best = [], (np.inf, np.inf)
        for start in starts:
            q, ep, er = self._descend(p, quat, start)
            if self._within(ep, er):
                return q
            ends.append((ep + ROT_SCALE * er, q))
            best = min(best, (ep, er))
        for _, q in sorted(ends, key=lambda e: e[0])[:POLISHED if self.polish else 0]:
            q, ep, er = self._polish(p, quat, q)
            if self._within(ep, er):
                return q
            best = min(best, (ep, er))
        raise IKError(f"pose: unreachable within the joint limits (p={np.round(p, 4).tolist()}); best of "
                      f"{len(starts)} starts: position error {best[0]:.4g} m, rotation error "
                      f"{np.degrees(best[1]):.3g} deg")

    def _within(self, ep: float, er: float) -> bool:
        return ep < self.tol_p and er < self.tol_r

    def _starts(self, p: np.ndarray, q0: np.ndarray | None) -> list[np.ndarray]:
        """``q0``, the rest pose, the rest pose turned toward ``p`` at each elbow swing of :data:`SWINGS`, then
        ``restarts`` fixed random starts; all clipped into the limits."""
        base = np.linalg.solve(self.chain.base, np.append(p, 1.0))[:3]
        toward = self.rest.copy()
        toward[0] = np.arctan2(base[1], base[0])
        starts = [] if q0 is None else [self.chain.check_joints(q0, "q0")]
        starts += [self.rest] + [toward + np.array([0, 0, s, 0, 0, 0, 0]) for s in SWINGS]
        rng = np.random.default_rng(0)
        starts += list(rng.uniform(self._lo, self._hi, size=(self.restarts, 7)))
        return [np.clip(s, self._lo, self._hi) for s in starts]

    def _residual(self, q: np.ndarray, p: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Position error (3,) m and the rotation error's part beyond half the tolerance (3,), rad × ROT_SCALE."""
        self.data.qpos[:7] = q
        self._mj.mj_kinematics(self.model, self.data)
        xq = np.empty(4)
        self._mj.mju_mat2Quat(xq, self.data.site_xmat[self._site])
        e = rotation_error(quat, xq)
        n = float(np.linalg.norm(e))
        beyond = e * max(0.0, 1.0 - 0.5 * self.tol_r / n) if n > 0 else e
        return np.concatenate([p - self.data.site_xpos[self._site], ROT_SCALE * beyond])

    def _polish(self, p: np.ndarray, quat: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Bounded least squares (scipy's trust-region reflective) on :meth:`_residual` from ``q``."""
        from scipy.optimize import least_squares
        sol = least_squares(self._residual, q, bounds=(self._lo, self._hi), args=(p, quat), method="trf",
                            x_scale=1.0, xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=POLISH_EVALUATIONS)
        x, xq, _ = self.pose_jacobian(sol.x)
        return sol.x, float(np.linalg.norm(p - x)), float(np.linalg.norm(rotation_error(quat, xq)))

    def continue_from(self, p: np.ndarray, quat: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, bool]:
        """Joint angles (7,) descended from ``q0`` alone toward ``p`` (3,) m, ``quat`` (4,), and whether they reach
        it within the tolerances: the branch of the arm ``q0`` is on, no restart (the polish, if on, from where the
        descent ends)."""
        p, quat = _check_pose(p, quat)
        q, ep, er = self._descend(p, quat, np.clip(self.chain.check_joints(q0, "q0"), self._lo, self._hi))
        if not self._within(ep, er) and self.polish:
            q, ep, er = self._polish(p, quat, q)
        return q, self._within(ep, er)

    def _descend(self, p: np.ndarray, quat: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        lam2 = self.damping ** 2
        ep = er = np.inf
        window = [np.inf] * STALL_WINDOW
        for k in range(self.iterations):
            x, xq, J = self.pose_jacobian(q)
            e = np.concatenate([p - x, rotation_error(quat, xq)])
            ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if ep < self.tol_p and er < self.tol_r:
                break
            cost, window[k % STALL_WINDOW] = ep + ROT_SCALE * er, ep + ROT_SCALE * er
            if cost > STALL_RATIO * window[(k + 1) % STALL_WINDOW]:
                break   # stuck against a limit or in a local minimum: the polish or another start takes over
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
