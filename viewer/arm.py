"""The arm drawn from the effector pose, for robots whose state carries no joint angles (the WAM's).

A state sample has the effector's pose, not the joints, so :class:`ArmSolver` solves the WAM 7's inverse
kinematics (:class:`drivers.wam.ik.WamIK`, warm-started from the previous frame's solution so the drawn arm
moves smoothly) and returns the origins of the DH frames, base to tool. The tool is where the effector is; the
elbow is the IK's choice (redundancy resolved toward the rest pose), which can differ from the real arm's.
"""

from __future__ import annotations

import numpy as np

ARMS = ("wam7",)


class ArmSolver:
    """Joint positions of a WAM 7 placing its tool at a given pose."""

    def __init__(self, model: str = "wam7") -> None:
        if model not in ARMS:
            raise ValueError(f"arm: expected one of {list(ARMS)}, got {model!r}")
        from drivers.wam.ik import WamIK
        from drivers.wam.kinematics import READY7, wam7

        # a frame's cost stays bounded: warm-started, no random starts, no polish
        self.ik = WamIK(iterations=100, restarts=0, polish=False)
        self.chain, self.q = wam7().chain, READY7.copy()

    def points(self, p: np.ndarray, quat: np.ndarray) -> np.ndarray | None:
        """Origins ``(n_joints + 2, 3)`` m of the base, every link frame and the tool for the tool at ``p`` (3,)
        m with orientation ``quat`` (4,) [w, x, y, z]; None when no joint angles within the limits reach it."""
        from drivers.dh import link_transforms
        from drivers.wam.ik import IKError

        try:
            self.q = self.ik.solve(p, quat, self.q)
        except IKError:
            return None
        T, out = self.chain.base, [self.chain.base[:3, 3]]
        for A in link_transforms(self.chain.dh, self.q):
            T = T @ A
            out.append(T[:3, 3])
        out.append((T @ self.chain.tool)[:3, 3])
        return np.array(out)
