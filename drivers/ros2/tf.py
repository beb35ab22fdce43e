"""A tf tree: static and dynamic transforms between named frames, looked up at the latest time.

A transform ``T_parent_child`` (4×4, metres) maps points of ``child`` into ``parent``; every frame has at most
one parent, as in tf2. :meth:`TfTree.lookup` composes the path through the common ancestor.
"""

from __future__ import annotations

import numpy as np

from pft.geometry import matrix_to_quat, quat_to_matrix


def pose_matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """4×4 transform of position ``p`` (3,) metres and unit quaternion ``q`` (4,) [w, x, y, z]."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(q, dtype=float))
    T[:3, 3] = p
    return T


def matrix_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and quaternion (4,) [w, x, y, z] of a 4×4 transform."""
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


class TfTree:
    """The latest transform of every frame to its parent; static ones are kept apart so a dynamic
    message never overwrites them silently."""

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, np.ndarray]] = {}
        self._static: set[str] = set()

    def set(self, parent: str, child: str, T: np.ndarray, *, static: bool = False) -> None:
        """Record ``T_parent_child``; ``ValueError`` if ``child`` would become its own ancestor."""
        if not parent or not child or parent == child:
            raise ValueError(f"tf: frame names must be non-empty and differ, got {parent!r} → {child!r}")
        if child in self.ancestors(parent):
            raise ValueError(f"tf: {parent!r} → {child!r} would close a loop")
        self._parent[child] = (parent, T)
        if static:
            self._static.add(child)

    def ancestors(self, frame: str) -> list[str]:
        """``frame``, its parent, … up to its root."""
        chain = [frame]
        while frame in self._parent:
            frame = self._parent[frame][0]
            chain.append(frame)
        return chain

    def _to_root(self, frame: str) -> tuple[list[str], np.ndarray]:
        chain, T = [frame], np.eye(4)
        while frame in self._parent:
            frame, T_pc = self._parent[frame]
            T = T_pc @ T
            chain.append(frame)
        return chain, T

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``T_target_source`` (4×4): ``source``'s pose in ``target``; None while they are not connected."""
        if target == source:
            return np.eye(4)
        src_chain, T_root_src = self._to_root(source)
        tgt_chain, T_root_tgt = self._to_root(target)
        if src_chain[-1] != tgt_chain[-1]:
            return None
        return np.linalg.solve(T_root_tgt, T_root_src)
