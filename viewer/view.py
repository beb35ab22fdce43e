"""What the viewer shows, and the commands that bring a browser up to date.

:class:`SceneView` holds the last tubes, world state and likelihoods it was
given and answers each update with the meshcat commands that change the
scene (see :mod:`viewer.scene`): nothing is resent that did not change, so a
frame at 30 Hz costs a handful of small commands. It performs no I/O and
keeps no clock; the caller decides when to render.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from meshcat.commands import Delete

from pft import FlowTube, State

from . import scene as s

MIN_STEP = 1e-3       # trail points closer than this fraction of the scene size are dropped
BAR_EPSILON = 2e-3    # bar length changes below this are not resent


def mode_of(tubes: Mapping[str, FlowTube], state: State | None) -> str:
    """``"3d"`` if any tube or the state is 3-D, else ``"2d"``."""
    dims = {t.n_dims for t in tubes.values()} | ({state.n_dims} if state is not None else set())
    return "3d" if 3 in dims else "2d"


class SceneView:
    """The viewer's scene state; each ``set_*`` returns the commands to send.

    Parameters
    ----------
    max_ellipsoids : int
        Ellipsoids drawn per tube (evenly subsampled).
    arm : viewer.arm.ArmSolver, optional
        Draws the arm from each 3-D effector pose with an orientation.
    """

    def __init__(self, *, max_ellipsoids: int = s.MAX_ELLIPSOIDS, arm=None) -> None:
        self.max_ellipsoids = int(max_ellipsoids)
        self.arm = arm
        self.tubes: dict[str, FlowTube] = {}
        self.colors: dict[str, int] = {}
        self.environment: State | None = None
        self.frame: s.Frame | None = None
        self.leader: str | None = None
        self._labels: list[str] = []
        self._lengths: np.ndarray | None = None
        self._texts: list[str] = []
        self._plan: tuple[list[str], int] | None = None   # plan panel lines and the row they start at
        self._matched: dict[str, int] = {}   # n* drawn per label; a label here has its marker
        self._objects: tuple[str, ...] | None = None
        self._object_poses: np.ndarray | None = None
        self._effector: np.ndarray | None = None
        self._trail = Polyline("trail", s.EFFECTOR_COLOR)
        self._command = Polyline("command", s.COMMAND_COLOR)
        self._execution: int | None = None

    # -- tubes ------------------------------------------------------------------
    def set_tubes(self, tubes: Mapping[str, FlowTube], environment: State | None = None) -> list:
        """Replace every tube (and the environment they were generated for)."""
        self.tubes = dict(tubes)
        if environment is not None:
            self.environment = environment
        self.colors = s.task_colors(list(self.tubes) + [s.UNKNOWN])
        mode = mode_of(self.tubes, self.environment)
        points = [s.to3(t.positions) for t in self.tubes.values()]
        if self.environment is not None:
            points.append(s.to3(self.environment.P))
        cmds = [Delete(s.node_path("scene", "tubes")), Delete(s.node_path("scene", "highlight"))]
        cmds += self._set_frame(s.Frame.around(np.vstack(points), mode) if points else None)
        for layer, (label, tube) in enumerate(sorted(self.tubes.items())):
            cmds += s.tube_commands(label, tube, self.colors[label], self.frame, layer=layer,
                                    max_ellipsoids=self.max_ellipsoids)
        self.leader, self._matched = None, {}
        self._labels, self._lengths, self._texts = [], None, []
        if self.environment is not None:
            self._objects = None
            cmds += self._objects_commands(self.environment)
        return cmds

    def _set_frame(self, frame: s.Frame | None) -> list:
        if frame is None:
            return []
        self.frame = frame
        cmds = s.camera_commands(frame.mode)
        cmds.append(s.SetTransform(frame.scene_matrix(), s.node_path("scene")))
        cmds += s.effector_commands(frame)
        if self._effector is not None:
            cmds.append(s.SetTransform(s.translation(self._effector), s.node_path("scene", "effector")))
        return cmds

    # -- world state ------------------------------------------------------------
    def set_state(self, state: State) -> list:
        """Move the effector and objects, extend the trail."""
        cmds = []
        if self.frame is None:
            extent = float(np.max(np.ptp(state.P, axis=0))) if state.n_points > 1 else 0.0
            cmds += self._set_frame(s.Frame(s.to3(state.P[0]), max(extent * 1.5, 1.0), mode_of({}, state)))
        effector = s.to3(state.P[0])
        if self._effector is None or not np.array_equal(effector, self._effector):
            cmds.append(s.SetTransform(s.translation(effector), s.node_path("scene", "effector")))
            if self.arm is not None and state.n_dims == 3:
                points = self.arm.points(state.P[0], state.Q[0])
                cmds += s.arm_commands(points) if points is not None else []
        self._effector = effector
        cmds += self._objects_commands(state)
        cmds += self._extend_trail(effector)
        return cmds

    def _objects_commands(self, state: State) -> list:
        names = tuple(state.names[1:])
        poses = np.hstack([s.to3(state.P[1:]), state.Q[1:]]) if names else np.zeros((0, 7))
        if names != self._objects:
            self._objects, self._object_poses = names, poses
            return s.objects_commands(state, self.frame)
        moved = np.flatnonzero(np.any(poses != self._object_poses, axis=1))
        self._object_poses = poses
        return [c for i in moved for c in s.object_pose_commands(state, int(i) + 1, self.frame)]

    def _extend_trail(self, p: np.ndarray) -> list:
        return self._trail.extend(p, MIN_STEP * self.frame.size)

    def reset_trail(self) -> list:
        """Forget the trail (a new episode starts)."""
        return self._trail.reset()

    # -- execution --------------------------------------------------------------
    def set_command(self, execution: int, p: np.ndarray) -> list:
        """Extend the commanded path of ``execution`` by the setpoint position ``p`` (3,), m; a new execution's
        path starts afresh."""
        if self.frame is None:
            return []
        cmds = []
        if execution != self._execution:
            self._execution = execution
            cmds += self._command.reset()
        return cmds + self._command.extend(s.to3(np.asarray(p, dtype=float)[None])[0], MIN_STEP * self.frame.size)

    # -- likelihoods ------------------------------------------------------------
    def set_likelihoods(self, loglik: Mapping[str, float], best: str, matched: Mapping[str, int] | None = None,
                        *, update_text: bool = True) -> list:
        """Bars, leader highlight and matched points for one recognition result.

        ``update_text`` false keeps the numbers on the labels as they are
        (text is costlier to redraw than bars).
        """
        if self.frame is None:
            return []
        labels = sorted(k for k in set(loglik) | set(self.tubes) if k != s.UNKNOWN) + [s.UNKNOWN]
        colors = s.task_colors(labels)
        cmds = []
        leader = best if best in loglik else None
        if labels != self._labels or leader != self.leader:
            self._lengths = None
            self._texts = []
            cmds += s.bar_layout_commands(labels, colors, leader, self.frame)
            if leader != self.leader:
                tube = self.tubes.get(leader) if leader is not None else None
                cmds += s.highlight_commands(leader if tube is not None else None, tube,
                                             colors.get(leader, s.UNKNOWN_COLOR), self.frame)
            self._labels, self.leader = labels, leader
        lengths = s.bar_lengths(loglik, labels)
        if self._lengths is None or np.max(np.abs(lengths - self._lengths)) > BAR_EPSILON:
            cmds += s.bar_commands(labels, lengths)
            self._lengths = lengths
        if update_text or not self._texts:
            texts = [s.bar_label_text(label, loglik.get(label), label == leader) for label in labels]
            changed = [i for i, t in enumerate(texts) if i >= len(self._texts) or t != self._texts[i]]
            if changed:
                cmds += _rows(s.bar_label_commands(labels, texts), changed)
            self._texts = texts
        for label, n in (matched or {}).items():
            tube = self.tubes.get(label)
            if tube is not None and self._matched.get(label) != n:
                if label not in self._matched:
                    cmds += s.matched_marker_commands(label, self.colors[label], self.frame)
                layer = sorted(self.tubes).index(label)
                cmds += s.matched_commands(label, tube, n, layer=layer, size=self.frame.size)
                self._matched[label] = n
        return cmds

    def set_plan(self, best: str, plans: Mapping) -> list:
        """The plan panel (current plan, its current and next activity) under the bars, redrawn when
        its text or the number of bars changes."""
        if self.frame is None:
            return []
        lines, row = s.plan_lines(best, plans), len(self._labels) + 1
        if self._plan == (lines, row):
            return []
        self._plan = (lines, row)
        return s.plan_commands(lines, row)

    def legend(self) -> list:
        """Bars at full length naming each task, for a scene without likelihoods (static pages)."""
        if self.frame is None:
            return []
        labels = sorted(self.tubes)
        return (s.bar_layout_commands(labels, self.colors, None, self.frame)
                + s.bar_commands(labels, np.full(len(labels), 0.5))
                + s.bar_label_commands(labels, labels))


class Polyline:
    """A growing polyline under ``scene/{node}``, sent in chunks of :data:`viewer.scene.TRAIL_CHUNK` points:
    only the chunks a new point touches are resent, and the oldest beyond ``MAX_TRAIL_CHUNKS`` are deleted."""

    def __init__(self, node: str, color: int) -> None:
        self.node, self.color = node, color
        self.points: list[np.ndarray] = []
        self.chunk0 = 0    # chunk index of self.points[0]

    def extend(self, p: np.ndarray, min_step: float) -> list:
        """Add ``p`` (3,) unless it is within ``min_step`` of the last point; the commands that draw it."""
        if self.points and np.linalg.norm(p - self.points[-1]) < min_step:
            return []
        self.points.append(p)
        cmds = []
        C = s.TRAIL_CHUNK
        if len(self.points) > s.MAX_TRAIL_CHUNKS * C:
            cmds.append(Delete(s.node_path("scene", self.node, str(self.chunk0))))
            del self.points[:C]
            self.chunk0 += 1
        n = len(self.points)
        # The chunk holding the previous point may need this point to close its line.
        for k in sorted({max(n - 2, 0) // C, (n - 1) // C}):
            seg = np.array(self.points[k * C: k * C + C + 1])
            if len(seg) >= 2:
                cmds += s.trail_commands(seg, self.chunk0 + k, node=self.node, color=self.color)
        return cmds

    def reset(self) -> list:
        """Forget every point."""
        self.points, self.chunk0 = [], 0
        return [Delete(s.node_path("scene", self.node))]


def _rows(commands: list, rows: list[int]) -> list:
    """The commands of the given rows from :func:`scene.bar_label_commands` (two per row)."""
    return [c for i in rows for c in commands[2 * i: 2 * i + 2]]
