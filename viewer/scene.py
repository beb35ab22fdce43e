"""The viewer's scene: flow tubes, world state and likelihoods as meshcat commands.

Everything here is pure: functions turn pft values (:class:`~pft.FlowTube`,
:class:`~pft.State`, per-task log likelihoods) into lists of meshcat command
objects (``SetObject``, ``SetTransform``,
``SetProperty``, ``Delete``) that lower to plain dicts. :func:`send` is the one
function that touches a transport: anything with ``send(command)``, such as a
meshcat ``ViewerWindow`` or :class:`viewer.static.StaticTransport`.

Layout (scene units are normalized so the camera never needs to move)
----------------------------------------------------------------------
``/meshcat/pft/scene`` holds the world: objects, effector, trail and tubes in
world coordinates (metres, or the 2-D world's units, z = 0 for planar data).
Its transform maps the bounding box of the tubes and the environment onto a
unit box centred at ``SCENE_CENTRE``. ``/meshcat/pft/bars`` holds one
likelihood bar per task plus "unknown", in normalized coordinates to the right
of the scene. In 2-D mode the layout lies in the x–y plane under a top-view
camera and tubes are drawn as flat ellipses; in 3-D mode it lies in the
plane facing a camera at the front-right, above (``VIEW_3D``), and tubes are
1σ ellipsoids. :class:`viewer.view.SceneView` decides which commands a
frame needs.

Colours are 24-bit RGB integers, one per task in sorted label order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
from meshcat import geometry as g
from meshcat.commands import Delete, SetObject, SetProperty, SetTransform
from meshcat.path import Path

from pft import FlowTube, State
from pft.geometry import quat_to_matrix

# The thesis' Fig. 7-2 draws blue, red and green tubes; the rest follow matplotlib's tab10.
PALETTE = (0x1F77B4, 0xD62728, 0x2CA02C, 0xFF7F0E, 0x9467BD, 0x8C564B, 0xE377C2, 0xBCBD22, 0x17BECF)
UNKNOWN = "unknown"
UNKNOWN_COLOR = 0x7F7F7F
EFFECTOR_COLOR = 0x111111
ARM_COLOR = 0x555555
COMMAND_COLOR = 0xE0218A    # the executor's commanded path, beside the tube and the effector's trail
OBJECT_COLOR = 0x8B5A2B
TUBE_OPACITY = 0.2          # ellipsoids overlap, so each one is faint
MAX_ELLIPSOIDS = 60         # per tube; longer tubes are subsampled evenly
TRAIL_CHUNK = 100           # trail points per Line object; only the last chunk is resent
MAX_TRAIL_CHUNKS = 40       # older chunks are deleted so a long episode stays bounded
SCENE_CENTRE = np.array([-0.55, 0.0])   # normalized (right, up) coordinates of the scene box
BAR_ORIGIN = np.array([0.25, 0.42])     # left end of the first bar, normalized (right, up)
BAR_LENGTH = 0.75
BAR_ROW = 0.11
BAR_MIN = 0.03                          # a bar never vanishes, so every label stays visible
BAR_SPAN = 50.0                         # nats below the leader at which a bar is empty

ROOT = Path(("meshcat", "pft"))


def _view_basis(toward_camera: np.ndarray) -> np.ndarray:
    """Columns (right, up, toward camera) of a camera looking along ``-toward_camera`` with z up."""
    c = toward_camera / np.linalg.norm(toward_camera)
    right = np.cross(-c, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(c, right), c])


# 3-D mode looks at the arm from the front-right and above (world +x forward, z up).
VIEW_3D = _view_basis(np.array([1.0, -0.8, 0.6]))
CAMERA_DISTANCE = {"2d": 1.2, "3d": 1.3}


def node_path(*parts: str) -> Path:
    """``/meshcat/pft/<parts…>``; meshcat splits paths on "/", so a part must not contain one."""
    return Path(ROOT.entries + tuple(str(p).replace("/", "_") for p in parts))


class Plane(g.Geometry):
    """A ``width`` × ``height`` rectangle in the local x–y plane, facing +z."""

    def __init__(self, width: float, height: float):
        super().__init__()
        self.width, self.height = float(width), float(height)

    def lower(self, object_data):
        return {"uuid": self.uuid, "type": "PlaneGeometry", "width": self.width, "height": self.height}


class TextTexture(g.Texture):
    """Text drawn by the browser on a 256 × 256 canvas (meshcat's ``_text`` texture)."""

    def __init__(self, text: str, font_size: int = 44, font_face: str = "sans-serif"):
        super().__init__()
        self.text, self.font_size, self.font_face = str(text), int(font_size), font_face

    def lower(self, object_data):
        return {"uuid": self.uuid, "type": "_text", "text": self.text,
                "font_size": self.font_size, "font_face": self.font_face}


def task_colors(labels: Iterable[str]) -> dict[str, int]:
    """Colour per label, in sorted order, with "unknown" grey.

    >>> task_colors(["b", "a", "unknown"])
    {'a': 2062260, 'b': 14034728, 'unknown': 8355711}
    """
    out = {}
    for i, label in enumerate(sorted(label for label in set(labels) if label != UNKNOWN)):
        out[label] = PALETTE[i % len(PALETTE)]
    if UNKNOWN in set(labels):
        out[UNKNOWN] = UNKNOWN_COLOR
    return out


def to3(points: np.ndarray) -> np.ndarray:
    """Pad positions ``(..., 2)`` with z = 0; 3-D positions pass through."""
    points = np.asarray(points, dtype=float)
    if points.shape[-1] == 3:
        return points
    return np.concatenate([points, np.zeros(points.shape[:-1] + (1,))], axis=-1)


def translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = to3(p)
    return T


def ellipsoid_transforms(tube: FlowTube, *, max_count: int = MAX_ELLIPSOIDS,
                         flat: float | None = None) -> np.ndarray:
    """4×4 transforms taking the unit sphere to each step's 1σ position ellipsoid.

    From the eigen-decomposition Σ = V diag(λ) Vᵀ of the step's position
    covariance, the transform is ``[[V diag(√λ), μ], [0, 1]]``. Planar tubes
    get a third axis of half-thickness ``flat`` (an ellipse seen from above).

    Parameters
    ----------
    tube : FlowTube
    max_count : int
        At most this many steps, evenly spaced and always including both ends.
    flat : float, optional
        z half-thickness for 2-D tubes; default 1e-3 of the tube's extent.

    Returns
    -------
    ndarray of shape (n_ellipsoids, 4, 4)
    """
    d = tube.n_dims
    steps = np.unique(np.linspace(0, tube.n_steps - 1, min(max_count, tube.n_steps)).round().astype(int))
    cov = np.asarray(tube.cov)[steps][:, :d, :d]
    w, V = np.linalg.eigh(cov)
    # A reflection would mirror the sphere; flip one axis so V is a rotation.
    V[..., :, 0] *= np.sign(np.linalg.det(V))[:, None]
    A = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]
    T = np.tile(np.eye(4), (len(steps), 1, 1))
    T[:, :d, :d] = A
    if d == 2:
        T[:, 2, 2] = flat if flat is not None else 1e-3 * max(_extent(tube.positions), 1e-9)
    T[:, :3, 3] = to3(tube.positions[steps])
    return T


def _extent(points: np.ndarray) -> float:
    return float(np.max(np.ptp(points, axis=0))) if len(points) else 0.0


@dataclass(frozen=True)
class Frame:
    """Maps world coordinates into the normalized layout.

    ``centre (3,)`` and ``size`` (largest side, world units) of the box that
    is shown; ``mode`` is ``"2d"`` or ``"3d"``.
    """

    centre: np.ndarray
    size: float
    mode: str

    @classmethod
    def around(cls, points: np.ndarray, mode: str) -> "Frame":
        """The frame of ``points (n, 2 or 3)`` with a 10 % margin."""
        points = to3(np.asarray(points, dtype=float).reshape(-1, np.asarray(points).shape[-1]))
        lo, hi = points.min(axis=0), points.max(axis=0)
        size = max(float(np.max(hi - lo)) * 1.1, 1e-6)
        return cls(centre=0.5 * (lo + hi), size=size, mode=mode)

    @property
    def basis(self) -> np.ndarray:
        """Rotation whose columns are the layout's (right, up, toward-camera) axes in world."""
        return np.eye(3) if self.mode == "2d" else VIEW_3D

    def layout_point(self, right_up: np.ndarray) -> np.ndarray:
        """World-of-the-browser point of normalized (right, up) coordinates."""
        return self.basis[:, :2] @ np.asarray(right_up, dtype=float)

    def scene_matrix(self) -> np.ndarray:
        """Transform of ``/meshcat/pft/scene``: world → normalized unit box at ``SCENE_CENTRE``."""
        T = np.eye(4)
        T[:3, :3] = np.eye(3) / self.size
        T[:3, 3] = self.layout_point(SCENE_CENTRE) - self.centre / self.size
        return T

    def bars_matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.basis
        return T

    @property
    def marker(self) -> float:
        """Radius of point markers in world units."""
        return 0.015 * self.size


def camera_commands(mode: str) -> list:
    """Camera, grid and background for a mode: top view in 2-D, the ``VIEW_3D`` direction in 3-D.

    The camera position is in three.js coordinates (y up) of ``/Cameras/default/rotated``.
    """
    c = CAMERA_DISTANCE[mode] * (np.array([0.0, -1e-4, 1.0]) if mode == "2d" else VIEW_3D[:, 2])
    position = [float(c[0]), float(c[2]), float(-c[1])]   # world z-up → three.js y-up
    return [
        SetProperty("position", position, Path(("Cameras", "default", "rotated", "<object>"))),
        SetProperty("visible", False, Path(("Grid",))),
        SetProperty("visible", False, Path(("Axes",))),
        SetProperty("top_color", [1.0, 1.0, 1.0], Path(("Background",))),
        SetProperty("bottom_color", [0.93, 0.94, 0.96], Path(("Background",))),
    ]


def _text(text: str, width: float, *, font_size: int = 44) -> g.Mesh:
    # Text planes overlap their neighbours; writing depth would let one plane's clear pixels hide the next.
    material = g.MeshBasicMaterial(map=TextTexture(text, font_size), transparent=True, depthWrite=False)
    return g.Mesh(Plane(width, width), material)


def _facing(frame: Frame, position: np.ndarray) -> np.ndarray:
    """Transform placing a text plane at ``position`` (world) turned toward the camera."""
    T = np.eye(4)
    T[:3, :3] = frame.basis
    T[:3, 3] = to3(position)
    return T


def tube_commands(label: str, tube: FlowTube, color: int, frame: Frame, *, layer: int = 0,
                  max_ellipsoids: int = MAX_ELLIPSOIDS) -> list:
    """Mean line, 1σ ellipsoids and name of one tube (the matched-point marker comes with the first n*).

    ``layer`` lifts planar tubes by a hair each so coplanar ellipses do not z-fight.
    """
    lift = np.array([0.0, 0.0, 2e-3 * frame.size * layer]) if tube.n_dims == 2 else np.zeros(3)
    mean = to3(tube.positions) + lift
    cmds = [Delete(node_path("scene", "tubes", label)),
            SetObject(g.Line(g.PointsGeometry(mean.T.astype(np.float32)),
                             g.LineBasicMaterial(color=color)), path=node_path("scene", "tubes", label, "mean"))]
    material = (g.MeshBasicMaterial if tube.n_dims == 2 else g.MeshLambertMaterial)(
        color=color, opacity=TUBE_OPACITY, depthWrite=False)
    for i, T in enumerate(ellipsoid_transforms(tube, max_count=max_ellipsoids, flat=1e-3 * frame.size)):
        T[:3, 3] += lift
        p = node_path("scene", "tubes", label, "sigma", str(i))
        cmds += [SetObject(g.Sphere(1.0), material, p), SetTransform(T, p)]
    p = node_path("scene", "tubes", label, "name")
    cmds += [SetObject(_text(label, 0.3 * frame.size, font_size=36), path=p),
             SetTransform(_facing(frame, mean[-1] + frame.layout_point([0.0, 0.05 * frame.size])), p)]
    return cmds


def matched_marker_commands(label: str, color: int, frame: Frame) -> list:
    """The sphere marking the matched point n* of ``label``'s tube (placed by :func:`matched_commands`)."""
    return [SetObject(g.Sphere(1.6 * frame.marker), g.MeshLambertMaterial(color=color),
                      node_path("scene", "tubes", label, "matched"))]


def matched_commands(label: str, tube: FlowTube, n_star: int, *, layer: int = 0, size: float = 1.0) -> list:
    """Move the matched-point marker of ``label`` to step ``n_star`` (clipped to the tube)."""
    n = int(np.clip(n_star, 0, tube.n_steps - 1))
    p = to3(tube.positions[n])
    if tube.n_dims == 2:
        p = p + np.array([0.0, 0.0, 2e-3 * size * layer])
    return [SetTransform(translation(p), node_path("scene", "tubes", label, "matched"))]


def highlight_commands(label: str | None, tube: FlowTube | None, color: int, frame: Frame) -> list:
    """An opaque core along the leader's mean (replaces the previous highlight)."""
    p = node_path("scene", "highlight")
    if label is None or tube is None:
        return [Delete(p)]
    vertices, faces = tube_mesh(to3(tube.positions), 0.6 * frame.marker,
                                up=np.array([0.0, 0, 1]) if tube.n_dims == 2 else None)
    return [SetObject(g.TriangularMeshGeometry(vertices, faces), g.MeshLambertMaterial(color=color), p)]


def tube_mesh(points: np.ndarray, radius: float, *, sides: int = 8,
              up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A closed-side tube mesh of ``radius`` around the polyline ``points (n, 3)``.

    Returns ``vertices (n · sides, 3)`` and triangle ``faces (2 (n−1) sides, 3)``.
    A fixed ``up`` keeps the cross-sections of a planar path level.
    """
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        points = np.vstack([points, points + 1e-9])
    tangent = np.gradient(points, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    ref = np.tile(up if up is not None else np.array([0.0, 0, 1]), (len(points), 1))
    parallel = np.abs(np.sum(ref * tangent, axis=1)) > 0.99
    ref[parallel] = np.array([1.0, 0, 0]) if up is None else np.array([0.0, 1, 0])
    n1 = np.cross(tangent, ref)
    n1 /= np.maximum(np.linalg.norm(n1, axis=1, keepdims=True), 1e-12)
    n2 = np.cross(tangent, n1)
    angles = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(angles)[None, :, None] * n1[:, None] + np.sin(angles)[None, :, None] * n2[:, None]
    vertices = (points[:, None] + radius * ring).reshape(-1, 3)
    i = np.arange(len(points) - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    a, b = i + j, i + (j + 1) % sides
    c, d = a + sides, b + sides
    faces = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)], axis=1).reshape(-1, 3)
    return vertices, faces


def objects_commands(state: State, frame: Frame) -> list:
    """A cube and a name per object of ``state`` (points 1 … n_points − 1), replacing the previous ones."""
    cmds = [Delete(node_path("scene", "objects"))]
    side = 4 * frame.marker
    for b in range(1, state.n_points):
        name = state.names[b]
        cmds += [SetObject(g.Box([side, side, side]), g.MeshLambertMaterial(color=OBJECT_COLOR),
                           node_path("scene", "objects", name, "body")),
                 SetObject(_text(name, 0.25 * frame.size, font_size=34), path=node_path("scene", "objects", name, "name"))]
        cmds += object_pose_commands(state, b, frame)
    return cmds


def object_pose_commands(state: State, b: int, frame: Frame) -> list:
    """Move object ``b``'s cube to its pose (planar points get z = 0) and its name just below it."""
    T = translation(state.P[b])
    T[:3, :3] = quat_to_matrix(state.Q[b])
    name = state.names[b]
    below = to3(state.P[b]) + frame.layout_point([0.0, -4 * frame.marker])
    return [SetTransform(T, node_path("scene", "objects", name, "body")),
            SetTransform(_facing(frame, below), node_path("scene", "objects", name, "name"))]


def effector_commands(frame: Frame) -> list:
    p = node_path("scene", "effector")
    return [SetObject(g.Sphere(1.3 * frame.marker), g.MeshLambertMaterial(color=EFFECTOR_COLOR), p)]


def arm_commands(points: np.ndarray) -> list:
    """The arm as a line through its joints, ``points (n, 3)`` base to tool, world frame (:mod:`viewer.arm`)."""
    return [SetObject(g.Line(g.PointsGeometry(np.asarray(points, dtype=np.float32).T),
                             g.LineBasicMaterial(color=ARM_COLOR, linewidth=4)), path=node_path("scene", "arm"))]


def trail_commands(points: np.ndarray, first_chunk: int, *, node: str = "trail",
                   color: int = EFFECTOR_COLOR) -> list:
    """Lines for chunks of the path ``scene/{node}`` from ``first_chunk`` on; ``points (n, 3)`` start at that
    chunk (``trail``: the effector's path; ``command``: the executor's setpoints, :data:`COMMAND_COLOR`)."""
    cmds = []
    for k in range(0, max(len(points) - 1, 0), TRAIL_CHUNK):
        # Each chunk repeats the next one's first point so the line has no gaps.
        seg = points[k: k + TRAIL_CHUNK + 1]
        p = node_path("scene", node, str(first_chunk + k // TRAIL_CHUNK))
        cmds.append(SetObject(g.Line(g.PointsGeometry(seg.T.astype(np.float32)),
                                     g.LineBasicMaterial(color=color)), path=p))
    return cmds


def bar_lengths(loglik: Mapping[str, float], labels: Sequence[str], *, span: float = BAR_SPAN) -> np.ndarray:
    """Normalized bar lengths in [BAR_MIN, 1]: the leader is 1, ``span`` nats below it is empty.

    ``length = max(BAR_MIN, 1 − (ll_max − ll) / span)``, so the bars show how
    far each task trails the leader (the numbers on the labels give the log
    likelihoods themselves). Non-finite or missing values get BAR_MIN.

    >>> bar_lengths({"a": -10.0, "b": -20.0, "unknown": -1000.0}, ["a", "b", "unknown"]).tolist()
    [1.0, 0.8, 0.03]
    """
    v = np.array([float(loglik.get(label, -np.inf)) for label in labels])
    finite = np.isfinite(v)
    if not finite.any():
        return np.full(len(labels), BAR_MIN)
    rel = np.where(finite, 1.0 - (v[finite].max() - np.where(finite, v, 0.0)) / span, 0.0)
    return np.maximum(rel, BAR_MIN)


def bar_layout_commands(labels: Sequence[str], colors: Mapping[str, int], leader: str | None,
                        frame: Frame) -> list:
    """Bar objects (unit boxes, scaled by :func:`bar_commands`); the leader's is opaque, others faint."""
    cmds = [SetTransform(frame.bars_matrix(), node_path("bars"))]
    for label in labels:
        opacity = 1.0 if label == leader or leader is None else 0.35
        cmds.append(SetObject(g.Box([1.0, 1.0, 1.0]),
                              g.MeshBasicMaterial(color=colors.get(label, UNKNOWN_COLOR), opacity=opacity),
                              node_path("bars", label, "bar")))
    return cmds


def bar_commands(labels: Sequence[str], lengths: np.ndarray) -> list:
    """Place and scale each bar: row i of the bar area, length ``lengths[i]`` × BAR_LENGTH."""
    cmds = []
    for i, (label, length) in enumerate(zip(labels, lengths)):
        L = BAR_LENGTH * float(length)
        T = np.diag([L, 0.7 * BAR_ROW, 0.01, 1.0])
        T[:3, 3] = [BAR_ORIGIN[0] + L / 2, BAR_ORIGIN[1] - i * BAR_ROW, 0.0]
        cmds.append(SetTransform(T, node_path("bars", label, "bar")))
    return cmds


def bar_label_text(label: str, value: float | None, leader: bool) -> str:
    """``"▶ label −12.3"`` for the leader; the value is omitted when unknown.

    >>> bar_label_text("move to bin", -12.34, True)
    '▶ move to bin  -12.3'
    """
    text = ("▶ " if leader else "") + label
    if value is not None:
        text += "  " + (f"{value:.1f}" if np.isfinite(value) else str(value))
    return text


def bar_label_commands(labels: Sequence[str], texts: Sequence[str]) -> list:
    """Text planes to the left of the bars, one per row."""
    cmds = []
    for i, (label, text) in enumerate(zip(labels, texts)):
        p = node_path("bars", label, "text")
        T = np.eye(4)
        T[:3, 3] = [BAR_ORIGIN[0] - 0.13, BAR_ORIGIN[1] - i * BAR_ROW, 0.0]
        cmds += [SetObject(_text(text, 0.26, font_size=38), path=p), SetTransform(T, p)]
    return cmds


def plan_lines(best: str, plans: Mapping) -> list[str]:
    """The plan panel's lines for a plan message's ``best`` and ``plans`` (PlanBeliefMessage values).

    >>> plan_lines("unknown", {})
    ['plan: unknown']
    """
    if best not in plans:
        return [f"plan: {best}"]
    b = plans[best]
    return [f"plan: {best} {b.probability * 100:.0f}%", f"now: {b.current}", f"next: {b.next or '(end)'}"]


def plan_commands(lines: Sequence[str], first_row: int) -> list:
    """Text planes of the plan panel under the bars, from bar row ``first_row``; rows beyond the lines
    are cleared."""
    cmds = []
    for i in range(3):
        p = node_path("bars", "_plan", str(i))
        if i >= len(lines):
            cmds.append(Delete(p))
            continue
        T = np.eye(4)
        T[:3, 3] = [BAR_ORIGIN[0] + 0.1, BAR_ORIGIN[1] - (first_row + i) * BAR_ROW, 0.0]
        cmds += [SetObject(_text(lines[i], 0.5, font_size=30), path=p), SetTransform(T, p)]
    return cmds


def send(commands: Iterable, transport) -> int:
    """Send ``commands`` in order through ``transport.send``; returns how many were sent.

    This is the only function of the viewer that performs I/O.
    """
    n = 0
    for command in commands:
        transport.send(command)
        n += 1
    return n
