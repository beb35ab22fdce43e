"""Joint-space motions the simulators play back: a recorded file, a Cartesian path through IK, or a demo.

A motion samples joint angles ``q`` (n_samples, dof) and a hand closure
``hand`` (n_samples,) in 0..1 (the WAM's fingers, the limb's gripper) at strictly increasing times ``t``
(n_samples,) in seconds; :meth:`JointMotion.at` interpolates linearly and
holds the last sample after the end (or wraps with ``loop``).

Joint files are ``.npz`` with arrays ``t``, ``q`` and optionally ``hand``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pft.trajectory import Trajectory

from .dh import Chain


@dataclass(frozen=True, eq=False)
class JointMotion:
    t: np.ndarray
    q: np.ndarray
    hand: np.ndarray
    loop: bool = False

    @classmethod
    def from_arrays(cls, t, q, hand=None, *, loop: bool = False) -> "JointMotion":
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float)
        if t.ndim != 1 or t.shape[0] < 2 or np.any(np.diff(t) <= 0):
            raise ValueError(f"t: expected at least 2 strictly increasing times, got shape {t.shape}")
        if q.ndim != 2 or q.shape[0] != t.shape[0]:
            raise ValueError(f"q: expected shape ({t.shape[0]}, dof), got {q.shape}")
        hand = np.zeros(t.shape) if hand is None else np.clip(np.asarray(hand, dtype=float), 0.0, 1.0)
        if hand.shape != t.shape:
            raise ValueError(f"hand: expected shape {t.shape}, got {hand.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
            raise ValueError("q: joint angles and times must be finite")
        return cls(t - t[0], q, hand, loop)

    @classmethod
    def load(cls, path: str | Path, *, loop: bool = False) -> "JointMotion":
        with np.load(path, allow_pickle=False) as data:
            return cls.from_arrays(data["t"], data["q"], data["hand"] if "hand" in data else None, loop=loop)

    def save(self, path: str | Path) -> None:
        np.savez(path, t=self.t, q=self.q, hand=self.hand)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """Joint angles (dof,) and hand closure at time ``t`` seconds."""
        if self.loop:
            t = t % self.duration
        i = min(max(int(np.searchsorted(self.t, t, side="right")) - 1, 0), self.t.shape[0] - 2)
        t0, t1 = float(self.t[i]), float(self.t[i + 1])
        w = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        q = (1 - w) * self.q[i] + w * self.q[i + 1]
        return q, float((1 - w) * self.hand[i] + w * self.hand[i + 1])


def from_trajectory(chain: Chain, traj: Trajectory, q0: np.ndarray, *, loop: bool = False) -> JointMotion:
    """Joint motion tracing the effector path of ``traj`` (3-D, metres, base frame) by numerical IK.

    Each sample's IK starts from the previous solution, so the arm moves
    smoothly; ``D["gripper"]`` (if present) drives the hand.
    """
    if traj.n_dims != 3:
        raise ValueError(f"traj: a 3-D effector path is needed, got n_dims={traj.n_dims}")
    q = chain.check_joints(q0, "q0")
    out = np.empty((traj.n_steps, chain.n_joints))
    for i, p in enumerate(traj.P[:, 0, :]):
        q = chain.inverse_position(p, q)
        out[i] = q
    hand = traj.D.get("gripper")
    return JointMotion.from_arrays(traj.t, out, None if hand is None else np.asarray(hand, dtype=float), loop=loop)


def demo(ready: np.ndarray, swing: np.ndarray, *, duration: float = 4.0, rate: float = 100.0,
         loop: bool = True) -> JointMotion:
    """A smooth out-and-back swing ``ready + s(t) · swing`` (raised cosine ``s`` 0 → 1 → 0); the hand closes mid-way."""
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    ready, swing = np.asarray(ready, dtype=float), np.asarray(swing, dtype=float)
    s = 0.5 - 0.5 * np.cos(2 * np.pi * t / duration)
    q = ready + s[:, None] * swing
    hand = ((t > 0.4 * duration) & (t < 0.8 * duration)).astype(float)
    return JointMotion.from_arrays(t, q, hand, loop=loop)
