"""A simulated tabletop world at WAM scale and a generator of human-like 3-D hybrid demonstrations.

World
-----
Metres, seconds, world frame of the robot base: +z up (gravity is −z), the
table top at z = 0, the workspace about 0.3–0.9 m in front of the base (+x).
The points of interest are, in this order (:data:`NAMES`), the effector
(index 0, the centre of the gripper) and eight objects: ``ball``, ``bin``,
``cup``, ``bowl``, ``box``, ``spool`` (a cable spool), ``post_left`` and
``post_right`` (two rope posts 0.2 m apart). Each object is one tracked point
(its centre, at :data:`OBJECT_HEIGHT` above the table) with a heading (yaw
about +z). Orientations are unit quaternions [w, x, y, z]; the tool points
down by default (:data:`TOOL_DOWN`, 180° about x, whose w is 0), and every
published quaternion is canonical (w ≥ 0), as drivers publish them, so its
sign flips within a demonstration whenever the tool points down. The
gripper is the discrete channel ``D["gripper"]`` (1 = closed). An object
gripped by the effector moves rigidly with it; released, it stays where it
was let go. Objects are observed without noise (the tracker filters them).

An :class:`Environment` is a scene: objects laid out in a scene frame whose
origin (on the table) and yaw about the vertical are the scene's placement
in the world, so the same layout can appear at any heading
(``env="random"``: layout, placement and yaw at random) or always the same
(``env="fixed"``, :func:`fixed_environment`). Motions are defined in the
scene frame, except ``go_home``, whose goal is a fixed pose of the world.

Motions (:data:`MOTIONS`; "holding the cup": it starts gripped 12–15 cm above its place)
-------
Thesis WAM set (Table 7.3, :data:`WAM_MOTIONS`):

``ball_to_bin``   start above the ball, descend, close on it (relEffStart ball),
                  lift, carry it over the bin, lower, open (relEffEnd bin).
``wind_cable``    gripper closed on the cable end: spiral inwards clockwise (seen
                  from above) twice around the spool, 12 → 7 cm (relEff spool).
``unwind_cable``  the reverse: spiral outwards counter-clockwise, 7 → 12 cm.
``anchor_lr``     gripper closed on the rope: from in front of the posts to their
                  midpoint, loop around the left post (counter-clockwise), then
                  the right one (clockwise), end at the midpoint (a figure 8).
``anchor_rl``     the same loops in the other order; locally alike, only the
                  order tells them apart.

Thesis PR2 set (sec. 7.1.4, :data:`PR2_MOTIONS`):

``reach``         gripper open: from 25 cm off the cup to the cup (relEffEnd cup).
``pour_into``     holding the cup: carry it beside the bowl, then tilt the wrist
                  by 100° about the scene's x axis (relEffEnd bowl, Q relInit).
``pour_done``     holding the tilted cup beside the bowl: tilt back, withdraw.
``put_on_table``  holding the cup: lower it onto the table, open, retract.
``shake``         holding the cup: two quick up-down strokes of ±6 cm (relInit).
``stir``          gripper closed on a spoon in the bowl: three counter-clockwise
                  circles of 4 cm radius (relEff bowl).
``move_up_over``  holding the cup: an arc 15 cm up and 25 cm to the left (+y of
                  the scene), back down (relInit).
``move_left``     gripper open, no object: 20 cm to the left (relInit only).
``go_home``       from anywhere, any tilt, to the fixed home pose (absEnd).

Pairs that differ in one thing only (:data:`PAIRS`, :data:`PAIR_MOTIONS`); with
the same ``rng`` seed and environment the two members draw the same numbers:

``grasp``         ``reach`` whose gripper closes on the cup at the end (gripper).
``hold_over``     ``pour_into`` without the tilt (wrist).
``stir_cw``       ``stir`` mirrored: clockwise (sense of rotation).

Human-like variability: see :class:`Variability` (scaled together by
:meth:`Variability.scaled`). Timing is minimum-jerk per segment (the quintic
and time warp of :mod:`pft.datasets.world2d`); demonstrations last about
2–8 s at :data:`SAMPLE_PERIOD`. Everything is seeded through ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..geometry import axis_angle, qcanonical, qinv, qmul, quat_to_matrix
from ..trajectory import Trajectory
from .handpath import ANGLE_LENGTH, Plan, Segment, Variability, mirror, timeline, turn_wander
from .trials import trials

NAMES = ("effector", "ball", "bin", "cup", "bowl", "box", "spool", "post_left", "post_right")
OBJECTS = NAMES[1:]
WAM_MOTIONS = ("ball_to_bin", "wind_cable", "unwind_cable", "anchor_lr", "anchor_rl")
PR2_MOTIONS = ("reach", "pour_into", "pour_done", "put_on_table", "shake", "stir", "move_up_over",
               "move_left", "go_home")
PAIR_MOTIONS = ("grasp", "hold_over", "stir_cw")
MOTIONS = WAM_MOTIONS + PR2_MOTIONS + PAIR_MOTIONS
PAIRS = {"gripper": ("reach", "grasp"), "wrist": ("pour_into", "hold_over"), "sense": ("stir", "stir_cw")}
ENVIRONMENTS = ("random", "fixed")
SAMPLE_PERIOD = 0.02                       # s (50 Hz)
TOOL_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x: the gripper points at the table
HOME = np.array([0.45, 0.0, 0.40])         # m, world frame; home orientation TOOL_DOWN
OBJECT_HEIGHT = {"ball": 0.03, "bin": 0.06, "cup": 0.05, "bowl": 0.03, "box": 0.05, "spool": 0.05,
                 "post_left": 0.08, "post_right": 0.08}   # m, tracked centre above the table
POST_GAP = 0.2                             # m between the rope posts
POUR_TILT = np.deg2rad(100.0)

_THROUGH = 0.7          # speed kept between the segments of a loop or a stroke
_MIN_SEPARATION = 0.13  # m between objects of a random layout
_X, _Z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Environment:
    """A scene: ``layout`` (name → (x, y) in the scene frame, m), ``headings`` (name → rad about +z,
    scene frame), placed with its origin at ``origin`` (x, y) on the table, rotated by ``yaw`` (rad)."""

    origin: np.ndarray
    yaw: float
    layout: Mapping[str, np.ndarray]
    headings: Mapping[str, float]

    def to_world(self, p: np.ndarray) -> np.ndarray:
        """Scene-frame points ``(..., 3)`` to world-frame points, m."""
        return np.asarray(p, float) @ quat_to_matrix(axis_angle(_Z, self.yaw)).T + np.append(self.origin, 0.0)

    def to_scene(self, p: np.ndarray) -> np.ndarray:
        """World-frame points ``(..., 3)`` to scene-frame points, m."""
        return (np.asarray(p, float) - np.append(self.origin, 0.0)) @ quat_to_matrix(axis_angle(_Z, self.yaw))

    def scene_position(self, name: str) -> np.ndarray:
        """Centre of object ``name`` in the scene frame, shape (3,), m."""
        return np.append(self.layout[name], OBJECT_HEIGHT[name])

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(n_objects, 3)`` and canonical quaternions ``(n_objects, 4)`` in :data:`OBJECTS` order."""
        P = self.to_world(np.array([self.scene_position(n) for n in OBJECTS]))
        Q = axis_angle(_Z, np.array([self.yaw + self.headings[n] for n in OBJECTS]))
        return P, qcanonical(Q)


def fixed_environment() -> Environment:
    """The one layout of the fixed-environment (WAM, Table 7.3) experiment, unrotated."""
    layout = {"ball": [-0.05, -0.2], "bin": [0.12, -0.22], "cup": [-0.12, 0.05], "bowl": [0.08, 0.08],
              "box": [0.2, 0.0], "spool": [-0.15, -0.05], "post_left": [0.05, 0.27], "post_right": [0.05, 0.07]}
    return Environment(np.array([0.55, 0.0]), 0.0, {k: np.array(v, float) for k, v in layout.items()},
                       {k: 0.0 for k in OBJECTS})


def random_environment(rng: np.random.Generator | int | None = None) -> Environment:
    """Objects at random in a 0.4 × 0.5 m scene, at least 0.13 m apart, the scene at a random yaw in [−π, π).

    The posts are 0.2 m apart along the scene's y axis (left = +y); the
    origin lies 0.55–0.65 m in front of the base, within ±0.15 m sideways.
    """
    rng = np.random.default_rng(rng)
    origin = rng.uniform([0.55, -0.15], [0.65, 0.15])
    yaw = float(rng.uniform(-np.pi, np.pi))
    mid = rng.uniform([-0.15, -0.15], [0.15, 0.15])
    layout = {"post_left": mid + [0.0, POST_GAP / 2], "post_right": mid - [0.0, POST_GAP / 2]}
    for name in ("ball", "bin", "cup", "bowl", "box", "spool"):   # one at a time, each by rejection
        while True:
            p = rng.uniform([-0.2, -0.25], [0.2, 0.25])
            if min(np.linalg.norm(p - q) for q in layout.values()) >= _MIN_SEPARATION:
                layout[name] = p
                break
    headings = {name: float(rng.uniform(-np.pi, np.pi)) for name in OBJECTS}
    return Environment(origin, yaw, layout, headings)


# -- motions as plans in the scene frame (poses as in pft.datasets.handpath) -----

def _pose(p: np.ndarray, tilt: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return np.append(np.asarray(p, float), [tilt, yaw])


def _poses(P: np.ndarray, tilt: float = 0.0) -> np.ndarray:
    P = np.atleast_2d(np.asarray(P, float))
    return np.hstack([P, np.full((len(P), 1), tilt), np.zeros((len(P), 1))])


def _spiral(center: np.ndarray, r0: float, r1: float, phi0: float, turns: float, clockwise: bool,
            z: float) -> np.ndarray:
    """Points (n, 3) of a horizontal spiral about ``center`` from radius r0 to r1, start excluded."""
    n = max(int(np.ceil(64 * turns)), 8)
    u = np.arange(1, n + 1) / n
    phi = phi0 + (-1.0 if clockwise else 1.0) * 2 * np.pi * turns * u
    r = r0 + (r1 - r0) * u
    return np.stack([center[0] + r * np.cos(phi), center[1] + r * np.sin(phi), np.full(n, z)], axis=1)


def _anchor(env: Environment, first: str) -> Plan:
    left, right = env.scene_position("post_left"), env.scene_position("post_right")
    mid = (left + right) / 2
    loops = {"left": _spiral(left, POST_GAP / 2, POST_GAP / 2, -np.pi / 2, 1.0, False, mid[2]),
             "right": _spiral(right, POST_GAP / 2, POST_GAP / 2, np.pi / 2, 1.0, True, mid[2])}
    second = "right" if first == "left" else "left"
    return Plan(_pose(mid + [-0.1, 0.0, 0.02]),
                (Segment(_poses(mid), 1, _THROUGH), Segment(_poses(loops[first]), 1, _THROUGH),
                 Segment(_poses(loops[second]), 1)))


def _cable(env: Environment, wind: bool) -> Plan:
    spool = env.scene_position("spool")
    r0, r1 = (0.12, 0.07) if wind else (0.07, 0.12)
    z = spool[2] + 0.03
    return Plan(_pose(spool + [r0, 0.0, 0.03]), (Segment(_poses(_spiral(spool, r0, r1, 0.0, 2.0, wind, z)), 1),))


def _reach(env: Environment, close: bool) -> Plan:
    cup = env.scene_position("cup")
    hold = Segment(_poses(cup), int(close), still=True)
    return Plan(_pose(cup + [-0.25, 0.05, 0.2]),
                (Segment(_poses(cup + [-0.06, 0.0, 0.06]), 0, 0.4), Segment(_poses(cup), 0), hold), held="cup")


def _pour(env: Environment, tilt: bool) -> Plan:
    cup, bowl = env.scene_position("cup"), env.scene_position("bowl")
    beside = bowl + [-0.07, 0.0, 0.12]
    return Plan(_pose(cup + [0.0, 0.0, 0.12]),
                (Segment(_poses(beside), 1), Segment(_poses(beside, POUR_TILT if tilt else 0.0), 1,
                                                     extra=ANGLE_LENGTH * POUR_TILT, still=True)), held="cup")


def _stir(env: Environment, clockwise: bool) -> Plan:
    bowl = env.scene_position("bowl")
    z = bowl[2] + 0.04
    circles = _spiral(bowl, 0.04, 0.04, 0.0, 3.0, False, z)
    return Plan(_pose([bowl[0] + 0.04, bowl[1], z]), (Segment(_poses(circles), 1),), tempo=0.8,
                mirror_y=float(bowl[1]) if clockwise else None)


def _holding(env: Environment, kind: str) -> Plan:
    """The cup-in-hand motions pour_done, put_on_table, shake and move_up_over."""
    cup, bowl = env.scene_position("cup"), env.scene_position("bowl")
    if kind == "pour_done":
        beside = bowl + [-0.07, 0.0, 0.12]
        return Plan(_pose(beside, POUR_TILT), (Segment(_poses(beside), 1, extra=ANGLE_LENGTH * POUR_TILT, still=True),
                                               Segment(_poses(bowl + [-0.25, 0.0, 0.2]), 1)), held="cup")
    above = cup + [0.0, 0.0, 0.15]
    if kind == "put_on_table":
        return Plan(_pose(above), (Segment(_poses(cup), 1), Segment(_poses(cup), 0, still=True),
                                   Segment(_poses(cup + [0.0, 0.0, 0.1]), 0)), held="cup")
    if kind == "shake":
        strokes = [above + [0, 0, dz] for dz in (0.06, -0.06, 0.06, -0.06)] + [above]
        segs = tuple(Segment(_poses(p), 1, _THROUGH if i < 4 else 0.0) for i, p in enumerate(strokes))
        return Plan(_pose(above), segs, held="cup", tempo=0.45)
    phi = np.linspace(0.0, np.pi, 33)[1:]   # move_up_over: half an ellipse in the scene's y–z plane
    arc = above + np.stack([np.zeros_like(phi), 0.125 * (1 - np.cos(phi)), 0.15 * np.sin(phi)], axis=1)
    return Plan(_pose(above), (Segment(_poses(arc), 1),), held="cup")


def _free(env: Environment, kind: str, rng: np.random.Generator) -> Plan:
    """move_left and go_home: start anywhere above the scene (drawn from ``rng``)."""
    start = rng.uniform([-0.15, -0.15, 0.15], [0.15, 0.15, 0.3])
    tilt, yaw = rng.normal(0.0, 0.3), rng.uniform(-0.5, 0.5)
    if kind == "move_left":
        return Plan(_pose(start), (Segment(_poses(start + [0.0, 0.2, 0.0]), 0),))
    home_yaw = float(np.angle(np.exp(1j * (-env.yaw - yaw)))) + yaw   # world yaw 0, nearest turn
    end = _pose(env.to_scene(HOME), 0.0, home_yaw)
    return Plan(_pose(start, tilt, yaw), (Segment(end[None], 0, extra=ANGLE_LENGTH * abs(home_yaw - yaw)),))


def motion_plan(motion: str, env: Environment, rng: np.random.Generator | int | None = None) -> Plan:
    """The nominal :class:`Plan` of ``motion`` in ``env`` (``rng`` places the free starts)."""
    check_motion(motion)
    rng = np.random.default_rng(rng)
    builders = {
        "ball_to_bin": lambda: _ball_to_bin(env),
        "wind_cable": lambda: _cable(env, True), "unwind_cable": lambda: _cable(env, False),
        "anchor_lr": lambda: _anchor(env, "left"), "anchor_rl": lambda: _anchor(env, "right"),
        "reach": lambda: _reach(env, False), "grasp": lambda: _reach(env, True),
        "pour_into": lambda: _pour(env, True), "hold_over": lambda: _pour(env, False),
        "stir": lambda: _stir(env, False), "stir_cw": lambda: _stir(env, True),
        "move_left": lambda: _free(env, "move_left", rng), "go_home": lambda: _free(env, "go_home", rng),
    }
    return builders[motion]() if motion in builders else _holding(env, motion)


def _ball_to_bin(env: Environment) -> Plan:
    ball, bin_ = env.scene_position("ball"), env.scene_position("bin")
    over = bin_ + [0, 0, 0.12]
    return Plan(_pose(ball + [-0.05, 0.0, 0.15]),
                (Segment(_poses(ball), 0), Segment(_poses(ball), 1, still=True),
                 Segment(_poses(ball + [0, 0, 0.2]), 1, _THROUGH), Segment(_poses(bin_ + [0, 0, 0.22]), 1, _THROUGH),
                 Segment(_poses(over), 1), Segment(_poses(over), 0, still=True)), held="ball")


def check_motion(motion: str) -> str:
    if motion not in MOTIONS:
        raise ValueError(f"motion: expected one of {MOTIONS}, got {motion!r}")
    return motion


# -- rendering an execution in the world ------------------------------------------

def _rotvec(w: np.ndarray) -> np.ndarray:
    return axis_angle(w, np.linalg.norm(w, axis=-1))


def _carry(P_eff: np.ndarray, Q_eff: np.ndarray, grip: np.ndarray, p0: np.ndarray,
           q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses (n, 3), (n, 4) of an object at (p0, q0) gripped while ``grip`` is 1 (once, at most)."""
    n = len(grip)
    P, Q = np.repeat(p0[None], n, axis=0), np.repeat(q0[None], n, axis=0)
    held = np.flatnonzero(grip == 1)
    if len(held) == 0:
        return P, Q
    k0, k1 = held[0], held[-1]
    R0 = quat_to_matrix(Q_eff[k0])
    offset, q_rel = R0.T @ (p0 - P_eff[k0]), qmul(qinv(Q_eff[k0]), q0)
    span = slice(k0, k1 + 1)
    P[span] = P_eff[span] + np.einsum("nij,j->ni", quat_to_matrix(Q_eff[span]), offset)
    Q[span] = qmul(Q_eff[span], q_rel)
    P[k1 + 1:], Q[k1 + 1:] = P[k1], Q[k1]
    return P, Q


def _render(plan: Plan, env: Environment, var: Variability, rng: np.random.Generator,
            dt: float) -> Trajectory:
    """Sample ``plan`` in ``env``: the world-frame trajectory with noise and carried objects."""
    X, grip = timeline(plan, var, rng, dt)
    turn = turn_wander(len(X), var.turn, rng)
    if plan.mirror_y is not None:
        X, turn = mirror(X, turn, plan.mirror_y)
    yaw = axis_angle(_Z, env.yaw + X[:, 4])
    q_scene = qmul(_rotvec(turn), qmul(yaw, axis_angle(_X, np.pi + X[:, 3])))
    P_eff, Q_eff = env.to_world(X[:, :3]), q_scene
    P_obj, Q_obj = env.poses()
    n = len(X)
    P = np.concatenate([P_eff[:, None], np.repeat(P_obj[None], n, axis=0)], axis=1)
    Q = np.concatenate([Q_eff[:, None], np.repeat(Q_obj[None], n, axis=0)], axis=1)
    grasp = rng.normal(0.0, var.grasp, size=3)
    if plan.held is not None:
        b = NAMES.index(plan.held)
        p0, q0 = P[0, b], Q[0, b]
        if grip[0] == 1:   # the demonstration starts with the object in the hand
            p0 = P_eff[0] + grasp
        P[:, b], Q[:, b] = _carry(P_eff, Q_eff, grip, p0, q0)
    P[:, 0] += rng.normal(0.0, var.sensor, size=(n, 3))
    Q[:, 0] = qmul(Q[:, 0], _rotvec(rng.normal(0.0, var.orientation, size=(n, 3))))
    return Trajectory.from_arrays(np.arange(n) * dt, P, qcanonical(Q), names=NAMES, D={"gripper": grip})


# -- demonstrations ---------------------------------------------------------------

def demonstrate(motion: str, env: Environment, *, variability: Variability = Variability(),
                rng: np.random.Generator | int | None = None, dt: float = SAMPLE_PERIOD) -> Trajectory:
    """One human-like demonstration of ``motion`` in ``env``.

    Returns
    -------
    Trajectory
        Points :data:`NAMES`; ``P (n_steps, 9, 3)`` world frame, m; ``Q (n_steps, 9, 4)``
        canonical (w ≥ 0); ``D["gripper"]`` 0 open / 1 closed; sampled every ``dt`` s.

    Raises
    ------
    ValueError
        If ``motion`` is not one of :data:`MOTIONS` or ``dt`` is not positive.
    """
    check_motion(motion)
    if not isinstance(variability, Variability):
        raise TypeError(f"variability: expected a Variability, got {type(variability).__name__}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive sample period in s, got {dt}")
    rng = np.random.default_rng(rng)
    return _render(motion_plan(motion, env, rng), env, variability, rng, float(dt))


def generate(motion: str, n: int, *, env: str = "random", noise: float = 1.0,
             rng: np.random.Generator | int | None = None) -> list[Trajectory]:
    """``n`` (>= 0) demonstrations of ``motion`` (one of :data:`MOTIONS`), each in its own random scene
    (``env="random"``) or all in the fixed one (``"fixed"``), with ``Variability().scaled(noise)``; the same
    ``rng`` seed gives identical trajectories."""
    check_motion(motion)
    variability = Variability().scaled(noise)
    scenes = dict(zip(ENVIRONMENTS, (random_environment, lambda _rng: fixed_environment())))
    return trials(n, "env", env, scenes,
                  lambda scene, r: demonstrate(motion, scene, variability=variability, rng=r), rng)
