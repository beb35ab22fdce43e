"""An MJCF model of the 7-DOF WAM (with wrist) from libbarrett's published configuration, on a table with objects.

Source: libbarrett ``config/wam7w.conf`` (BarrettTechnology/libbarrett, commit
71aa5cc30ca0ed65a6f66d4ef293e767d6f66dc0): the standard DH rows
``(alpha, a, d)`` of ``kinematics.moving`` and the ``toolplate``, each link's
``mass``, centre of mass ``com`` and inertia ``I`` of ``dynamics.moving``
("inertial specifications Sept 2008", expressed in the link's own DH frame),
``home`` and ``j2mp`` (kept in :mod:`drivers.wam.kinematics`), and the
per-joint ``control_signal_limit`` of ``joint_position_control`` (N·m), which
:mod:`drivers.wam.control` uses as its torque limits.

Construction: body *i* sits at DH frame *i − 1* and carries joint *i* about
its z axis; its child is placed at ``Tz(d_i) Tx(a_i) Rx(alpha_i)``, and its
inertia (given in frame *i*) is moved there too. Link 7 uses libbarrett's
``alpha = −pi/2`` frame for its inertia; the hand body adds the ``+pi/2``
tool plate, and the tool site on it the grasp point's offset, so the site is
the same frame as :func:`drivers.wam.kinematics.wam7`'s forward kinematics
(held by a test).

Ours, not libbarrett's (it publishes no motor dynamics): each joint's
``armature`` (the motor rotor reflected through the cable drive), a small
viscous ``damping`` and Coulomb ``frictionloss`` (the cable drives' friction,
which is what keeps a gravity-compensated arm still), and the hand: a
BarrettHand of 1.2 kg on the tool plate, as collision shapes between the plate
and the grasp point :data:`~drivers.wam.kinematics.TCP7` (where the ``tool``
site is): the palm, a cylinder of :data:`HAND_RADIUS` out to the palm surface
(:data:`PALM_LENGTH`, jhu-lcsr/barrett_model's ``bhand_palm_surface_joint``),
and three fingers, capsules of :data:`FINGER_RADIUS` spaced 120° apart at
:data:`FINGER_SPREAD` from the axis, closed around a grasped object, from the
palm to the grasp point's plane. The finger joints are not modelled; a grasp
is a weld constraint (see :mod:`drivers.wam.physics`), so a grasped object
sits at the tool site. The hand collides with the table, not with the objects
(an object is grasped between the fingers, inside their capsules' reach).

Mount. The arm stands on a pedestal beside the table: its base (the shoulder, DH
frame 0) is at :data:`~drivers.wam.kinematics.MOUNT7` in the table frame, axes
parallel to it; the MuJoCo body ``link1`` sits there, and
:func:`drivers.wam.kinematics.wam7`'s chain carries the same transform as its
``base``, so every pose the drivers, IK and controller read or take is in the
table frame, and that transform is the one place world and base frames meet.
The mount was chosen from the workspace, not from a benchmark: over the
effector poses of every :mod:`pft.datasets.world3d` motion in scenes of seeds
1000–1074 (five poses each), the candidate translations were scored by the
share of motions whose poses IK reaches within the joint limits; raising the
shoulder 0.3–0.45 m above the table and 0.05–0.1 m toward it scored best, and
tilting the base did not help; with the tool point at the hand's grasp point and with the IK of
:mod:`drivers.wam.ik` on every task's planned start and end (``pft bench execution-reach --scenes mount``),
no higher or closer mount reaches more. A scene reaches from about 0.2 m to 1 m from
the base while the WAM's shoulder pitch (±2 rad from vertical) keeps the
upper arm above about 25° below horizontal, so poses near the base at table
height, the farthest ones, and tilted pours beside the base stay out of reach.

Scene, in the table frame of :mod:`pft.datasets.world3d` (z up, table top at
``z = table_z``, workspace in front along +x): a fixed table and the objects of
:data:`OBJECT_GEOMS`, placed by name at ``(x, y)`` on the table or at a given
centre ``(x, y, z)``; the free ones (:data:`FREE_OBJECTS`) can be pushed and
grasped. Arm links collide with the table and the objects, not with each other, the hand with the table; objects collide with
the table and the arm, not with each other: world3d lays objects out 0.13 m apart by centre with no
sizes, closer than these bodies' footprints (the bin's is 24 × 20 cm), and bodies that start
interpenetrating are thrown apart.
"""

from __future__ import annotations

import numpy as np

from .kinematics import MOUNT7, TCP7, wam7

# (alpha, a, d) per joint, libbarrett's rows (the last with its own alpha; the tool plate restores it)
_ROWS = np.array([
    [-np.pi / 2, 0.0, 0.0],
    [np.pi / 2, 0.0, 0.0],
    [-np.pi / 2, 0.045, 0.55],
    [np.pi / 2, -0.045, 0.0],
    [-np.pi / 2, 0.0, 0.30],
    [np.pi / 2, 0.0, 0.0],
    [-np.pi / 2, 0.0, 0.0609],
])
TOOLPLATE_ALPHA = np.pi / 2
MASS = np.array([10.7677, 3.8749, 1.8023, 2.17266212, 0.35655692, 0.40915886, 0.07548270])  # kg
COM = np.array([  # m, in each link's DH frame
    [-4.43e-3, 121.89e-3, -0.66e-3],
    [-2.37e-3, 31.06e-3, 15.42e-3],
    [-38.26e-3, 207.51e-3, 0.03e-3],
    [0.00553408, 0.00006822, 0.11927695],
    [0.00005483, 0.02886286, 0.00148493],
    [-0.00005923, -0.01686123, 0.02419052],
    [0.00014836, 0.00007252, -0.00335185],
])
# inertia about the centre of mass, kg·m², (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) in each link's DH frame
INERTIA = np.array([
    [134880.33e-6, 113283.69e-6, 90463.30e-6, -2130.41e-6, -124.85e-6, 685.55e-6],
    [21409.58e-6, 13778.75e-6, 15589.06e-6, 271.72e-6, 24.61e-6, -1819.20e-6],
    [59110.77e-6, 3245.50e-6, 59270.43e-6, -2496.12e-6, 7.38e-6, -17.67e-6],
    [0.01067491, 0.01058659, 0.00282036, 0.00004503, -0.00135557, -0.00011002],
    [0.00037112, 0.00019434, 0.00038209, -0.00000008, -0.00000003, -0.00001613],
    [0.00054889, 0.00023846, 0.00045133, 0.00000019, -0.00000010, -0.00004430],
    [0.00003911, 0.00003877, 0.00007614, 0.00000019, 0.0, 0.0],
])
TORQUE_LIMIT = np.array([25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0])  # N·m, joint_position_control.control_signal_limit
ARMATURE = np.array([0.35, 0.35, 0.12, 0.12, 0.01, 0.01, 0.004])   # kg·m², ours (reflected rotor inertia)
DAMPING = np.array([0.5, 0.5, 0.3, 0.3, 0.02, 0.02, 0.01])          # N·m·s/rad, ours
FRICTION = np.array([0.4, 0.4, 0.2, 0.2, 0.04, 0.04, 0.02])         # N·m, ours (Coulomb)
HAND_MASS = 1.2                     # kg, a BarrettHand BH8-282
HAND_RADIUS, PALM_LENGTH = 0.045, 0.08   # m: the palm's cylinder, from the tool plate to the palm surface
FINGER_RADIUS, FINGER_SPREAD = 0.012, 0.05   # m: each finger's capsule; its axis this far from the hand's axis
JOINT_NAMES = tuple(f"j{i}" for i in range(1, 8))
LINK_NAMES = tuple(f"link{i}" for i in range(1, 8))
COLLIDING_LINKS = 4  # links 1-4 (shoulder to elbow) collide; the forearm, wrist and hand reach the grasp point
PEDESTAL_DEPTH = 0.75  # m below the table top the (visual) pedestal under the mount reaches: the floor
TOOL_SITE = "tool"
HAND_BODY = "hand"
TIMESTEP = 0.001  # s: two substeps per 500 Hz control cycle
FREE_OBJECTS = ("ball", "cup", "bowl")  # bodies with a free joint: they can be pushed and grasped
DEFAULT_OBJECTS = {"cup": (0.55, 0.20), "bowl": (0.60, -0.15), "bin": (0.40, -0.40)}  # (x, y) on the table, m
# name → (geom type, MuJoCo size, m: centre above the table, kg: mass of a free object, rgba); the heights are
# pft.datasets.world3d's OBJECT_HEIGHT, so the tracked centres and the bodies agree
OBJECT_GEOMS = {
    "ball": ("sphere", "0.03", 0.03, 0.05, "0.9 0.2 0.2 1"),
    "cup": ("cylinder", "0.035 0.05", 0.05, 0.2, "0.9 0.5 0.2 1"),
    "bowl": ("cylinder", "0.08 0.03", 0.03, 0.3, "0.3 0.6 0.9 1"),
    "bin": ("box", "0.12 0.1 0.06", 0.06, 0.0, "0.4 0.4 0.4 1"),
    "box": ("box", "0.05 0.05 0.05", 0.05, 0.0, "0.6 0.4 0.2 1"),
    "spool": ("cylinder", "0.04 0.05", 0.05, 0.0, "0.5 0.5 0.2 1"),
    "post_left": ("cylinder", "0.01 0.08", 0.08, 0.0, "0.2 0.2 0.2 1"),
    "post_right": ("cylinder", "0.01 0.08", 0.08, 0.0, "0.2 0.2 0.2 1"),
}


def _quat_x(alpha: float) -> np.ndarray:
    return np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0])


def _rot_x(alpha: float) -> np.ndarray:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def link_inertial(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Link ``i`` (0-based)'s centre of mass (3,) m and full inertia (3, 3) kg·m² in its *body* frame.

    The body frame is DH frame ``i − 1`` turned by joint ``i``; libbarrett gives them in frame ``i``,
    which is ``Tz(d) Tx(a) Rx(alpha)`` from there.
    """
    alpha, a, d = _ROWS[i]
    R = _rot_x(alpha)
    xx, yy, zz, xy, xz, yz = INERTIA[i]
    inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    return np.array([a, 0.0, d]) + R @ COM[i], R @ inertia @ R.T


def _f(v) -> str:
    return " ".join(f"{x:.10g}" for x in np.ravel(v))


def _link_xml(i: int, inner: str) -> str:
    alpha, a, d = _ROWS[i]
    arm = wam7()
    com, inertia = link_inertial(i)
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    length = float(np.hypot(a, d))
    cls = "link" if i < COLLIDING_LINKS else "visual"
    geom = (f'<geom class="{cls}" type="capsule" fromto="0 0 0 {a:.6g} 0 {d:.6g}" size="0.045"/>' if length > 1e-6
            else f'<geom class="{cls}" type="sphere" size="0.06"/>')
    child = f'<body name="{LINK_NAMES[i + 1]}" pos="{a:.6g} 0 {d:.6g}" quat="{_f(_quat_x(alpha))}">' if i < 6 else ""
    return (f'<inertial pos="{_f(com)}" mass="{MASS[i]:.10g}" fullinertia="{_f(full)}"/>'
            f'<joint name="{JOINT_NAMES[i]}" axis="0 0 1" range="{arm.chain.lower[i]:.6g} {arm.chain.upper[i]:.6g}" '
            f'armature="{ARMATURE[i]:.6g}" damping="{DAMPING[i]:.6g}" frictionloss="{FRICTION[i]:.6g}"/>'
            f'{geom}{child}{inner}{"</body>" if i < 6 else ""}')


def _fingers_xml() -> str:
    out = []
    for angle in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
        x, y = FINGER_SPREAD * np.cos(angle), FINGER_SPREAD * np.sin(angle)
        # the capsule's rounded end touches the grasp point's plane
        out.append(f'<geom class="hand" type="capsule" fromto="{x:.6g} {y:.6g} {PALM_LENGTH:.6g} {x:.6g} {y:.6g} '
                   f'{TCP7 - FINGER_RADIUS:.6g}" size="{FINGER_RADIUS}"/>')
    return "".join(out)


def _tool_xml() -> str:
    alpha, a, d = _ROWS[6]
    # hand frame = Tz(d) Tx(a) Rx(alpha) Rx(toolplate): the tool plate, kinematics.wam7's last row (alpha 0)
    quat = _quat_x(alpha + TOOLPLATE_ALPHA)
    return (f'<body name="{HAND_BODY}" pos="{a:.6g} 0 {d:.6g}" quat="{_f(quat)}">'
            f'<inertial pos="0 0 {PALM_LENGTH / 2:.6g}" mass="{HAND_MASS}" diaginertia="0.004 0.004 0.002"/>'
            f'<geom class="hand" type="cylinder" fromto="0 0 0 0 0 {PALM_LENGTH:.6g}" size="{HAND_RADIUS}"/>'
            f'{_fingers_xml()}<site name="{TOOL_SITE}" pos="0 0 {TCP7:.6g}" size="0.01"/>'
            '</body>')


def _arm_xml() -> str:
    xml = ""
    for i in reversed(range(7)):
        xml = _link_xml(i, _tool_xml() if i == 6 else xml)
    return f'<body name="{LINK_NAMES[0]}" pos="{_f(MOUNT7)}">{xml}</body>'


def _objects_xml(objects: dict[str, tuple[float, ...]], table_z: float) -> str:
    parts = []
    for name, where in objects.items():
        if name not in OBJECT_GEOMS:
            raise ValueError(f"objects: unknown object {name!r}; known: {', '.join(OBJECT_GEOMS)}")
        if len(where) not in (2, 3) or not np.all(np.isfinite(where)):
            raise ValueError(f"objects.{name}: expected a finite (x, y) or (x, y, z) in m, got {where!r}")
        kind, size, height, mass, rgba = OBJECT_GEOMS[name]
        z = where[2] if len(where) == 3 else table_z + height
        free = f'<freejoint name="{name}"/>' if name in FREE_OBJECTS else ""
        mass_attr = f' mass="{mass}"' if name in FREE_OBJECTS else ""
        parts.append(f'<body name="{name}" pos="{where[0]:.6g} {where[1]:.6g} {z:.6g}">{free}'
                     f'<geom class="object" type="{kind}" size="{size}"{mass_attr} rgba="{rgba}"/></body>')
    return "".join(parts)


def mjcf(objects: dict[str, tuple[float, ...]] | None = None, *, table_z: float = 0.0,
         table: bool = True) -> str:
    """The MJCF document: the WAM, and (``table``) the table at ``table_z`` m with ``objects`` name → (x, y)
    or (x, y, z) m (a centre given with z may be off the table, e.g. a cup in the hand)."""
    objects = DEFAULT_OBJECTS if objects is None else objects
    scene, welds = "", ""
    if table:
        scene = (f'<body name="table" pos="0.65 0 {table_z - 0.02:.6g}">'
                 '<geom class="table" type="box" size="0.4 0.7 0.02" rgba="0.7 0.6 0.5 1"/></body>'
                 + _objects_xml(objects, table_z))
        welds = "".join(f'<weld name="grasp_{n}" body1="{HAND_BODY}" body2="{n}" active="false"/>'
                        for n in objects if n in FREE_OBJECTS)
    return f"""<mujoco model="wam7w">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <default class="link"><geom contype="1" conaffinity="2" rgba="0.85 0.85 0.85 1" density="0"/></default>
    <default class="visual"><geom contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1" density="0"/></default>
    <default class="hand"><geom contype="4" conaffinity="0" rgba="0.3 0.3 0.3 1" density="0"/></default>
    <default class="object"><geom contype="2" conaffinity="1" friction="1 0.01 0.001"/></default>
    <default class="table"><geom contype="1" conaffinity="7" friction="1 0.01 0.001"/></default>
  </default>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="base" type="cylinder" fromto="{_f(MOUNT7 - [0, 0, MOUNT7[2] + PEDESTAL_DEPTH])} {_f(MOUNT7 - [0, 0, 0.12])}" size="0.1" contype="0" conaffinity="0"/>
    {_arm_xml()}
    {scene}
  </worldbody>
  <equality>{welds}</equality>
</mujoco>"""


def load(objects: dict[str, tuple[float, ...]] | None = None, **kwargs):
    """The compiled ``mujoco.MjModel`` of :func:`mjcf`; needs the ``sim`` extra (``pip install 'pft[sim]'``)."""
    try:
        import mujoco
    except ImportError as exc:  # the physics is an optional extra; say which
        raise ImportError(f"the WAM physics needs the sim extra (pip install 'pft[sim]'): {exc}") from exc
    return mujoco.MjModel.from_xml_string(mjcf(objects, **kwargs))
