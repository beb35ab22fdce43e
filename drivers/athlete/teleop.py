"""A scripted operator for the limb: timed Cartesian setpoints played as ``command`` messages.

:class:`Setpoints` is a sequence of tool setpoints (what a teleoperator, or
an execution of a learned tube, asks of the tool); :class:`ScriptedOperator`
turns it into one :class:`~services.schema.command.CommandMessage` per call,
interpolated at the caller's time (positions linearly, orientations by
sign-invariant slerp, the gripper held from the last sample), so tests and
the benchmark can play the operator at any controller rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pft.geometry import qcontinuous, slerp, unit_quaternions
from services.schema.command import CommandMessage


@dataclass(frozen=True, eq=False)
class Setpoints:
    """``t`` (n,) s from 0, strictly increasing; ``p`` (n, 3) m; ``q`` (n, 4) [w, x, y, z]; ``gripper`` (n,) 0/1."""

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    gripper: np.ndarray

    @classmethod
    def checked(cls, t, p, q, gripper) -> "Setpoints":
        """Validated constructor; ``ValueError`` names the field."""
        t, p, q = (np.asarray(x, dtype=float) for x in (t, p, q))
        gripper = np.asarray(gripper)
        n = t.shape[0] if t.ndim == 1 else -1
        if n < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
            raise ValueError(f"t: expected at least 2 strictly increasing finite times, got shape {t.shape}")
        for name, x, k in (("p", p, 3), ("q", q, 4)):
            if x.shape != (n, k) or not np.all(np.isfinite(x)):
                raise ValueError(f"{name}: expected finite values of shape ({n}, {k}), got {x.shape}")
        q = unit_quaternions(q, "q")
        if gripper.shape != (n,) or not np.all(np.isin(gripper, (0, 1))):
            raise ValueError(f"gripper: expected {n} values 0 (open) or 1 (closed)")
        return cls(t - t[0], p, qcontinuous(q), gripper.astype(np.int64))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, int]:
        """Setpoint ``(p (3,), q (4,), gripper)`` at ``t`` s, held after the end."""
        i = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2))
        w = float(np.clip((t - self.t[i]) / (self.t[i + 1] - self.t[i]), 0.0, 1.0))
        p = (1 - w) * self.p[i] + w * self.p[i + 1]
        q = slerp(self.q[i], self.q[i + 1], w)
        return p, q / np.linalg.norm(q), int(self.gripper[i + 1] if w >= 1.0 else self.gripper[i])


class ScriptedOperator:
    """Plays ``setpoints`` as ``track`` commands of execution ``execution`` for ``robot``, from ``start`` s."""

    def __init__(self, setpoints: Setpoints, *, robot: str = "athlete1", execution: int = 0, start: float = 0.0):
        self.setpoints, self.robot, self.execution, self.start = setpoints, robot, int(execution), float(start)
        self.seq = 0

    def done(self, now: float) -> bool:
        return now - self.start > self.setpoints.duration

    def command(self, now: float) -> CommandMessage:
        """The setpoint for clock time ``now`` s."""
        p, q, grip = self.setpoints.at(now - self.start)
        self.seq += 1
        return CommandMessage(robot=self.robot, execution=self.execution, seq=self.seq, t=float(now),
                              p=p.tolist(), q=q.tolist(), gripper=grip)
