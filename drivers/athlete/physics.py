"""The limb in MuJoCo: the chain of ``limb.json`` as bodies, a gripper, a box (free body) and a platform.

Frame: the limb's base frame (the hip mount on the chassis), +z up, gravity
−z; the ground, box and platform are those of :mod:`pft.datasets.athlete`
(one definition of the scene). Each DH row
``Rz(θ) Tz(d) Tx(a) Rx(α)`` becomes a body whose hinge turns about its own z
axis and whose child sits at ``(a, 0, d)`` turned by ``Rx(α)``, so MuJoCo's
forward kinematics is the chain's (a test holds them together).

Masses (illustrative, like the chain): a link weighs
:data:`LINK_KG_PER_M` kg per metre of length plus :data:`JOINT_KG` for its
joint housing; the hand weighs :data:`HAND_KG`, the box :data:`BOX_KG`; every
joint has :data:`ARMATURE` kg·m² of reflected gear inertia. The limb's bodies
are gravity-compensated (``gravcomp``): ATHLETE's
high-ratio drives hold the limb's own weight, so the servos carry only the
payload. The servos are MuJoCo position actuators (stiffness :data:`KP`
N·m/rad, critically damped, torque limited to ±:data:`TORQUE_LIMIT` N·m)
with their ranges at the joint limits.

Gripper and grasp: the gripper is one closure value 0 (open) .. 1 (closed)
(no fingers are simulated). When, within :data:`JAW_CLOSING` s of the closure
rising above :data:`GRIPPER_CLOSED`, the tool point is within
:data:`GRASP_RADIUS` of the box's top centre, a weld constraint between the
hand and the box is switched on at their current relative pose (no jump); when it opens below, the weld is switched
off and the box falls under gravity. The limb's geoms do not collide; the
box collides with the ground and the platform.
"""

from __future__ import annotations

import mujoco
import numpy as np

from drivers.dh import Chain
from pft.datasets.athlete import BOX_SIZE, GROUND, PLATFORM_SIZE, Placement
from pft.geometry import matrix_to_quat

LINK_KG_PER_M = 12.0
JOINT_KG = 4.0
ARMATURE = 5.0           # kg·m²
KP = 5.0e4               # N·m/rad
TORQUE_LIMIT = 4.0e3     # N·m per joint
TIMESTEP = 0.002         # s
GRIPPER_CLOSED = 0.5
GRASP_RADIUS = 0.08      # m from the box's top centre
JAW_CLOSING = 1.0        # s the jaws take to close: the box is gripped if the tool reaches it meanwhile
BOX_KG = 10.0
HAND_KG = 3.0
ON_PLATFORM_HEIGHT = 0.02   # m: the box's bottom within this of the platform top counts as resting on it
UPRIGHT_TILT = np.deg2rad(10.0)


def _quat(R: np.ndarray) -> str:
    return " ".join(f"{v:.12g}" for v in matrix_to_quat(R))


def _vec(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def _link_xml(chain: Chain, i: int, inner: str) -> str:
    alpha, a, d = chain.dh[i]
    name = chain.names[i]
    length = float(np.hypot(a, d))
    mass = LINK_KG_PER_M * length + JOINT_KG
    geom = (f'<geom type="capsule" fromto="0 0 0 {a:.12g} 0 {d:.12g}" size="0.06" mass="{mass:.6g}"/>'
            if length > 1e-9 else f'<geom type="sphere" size="0.07" mass="{mass:.6g}"/>')
    ca, sa = np.cos(alpha / 2), np.sin(alpha / 2)
    child = f'<body name="after_{name}" pos="{a:.12g} 0 {d:.12g}" quat="{ca:.12g} {sa:.12g} 0 0">{inner}</body>'
    return (f'<body name="link_{name}" gravcomp="1"><joint name="{name}" type="hinge" axis="0 0 1" '
            f'range="{chain.lower[i]:.12g} {chain.upper[i]:.12g}" armature="{ARMATURE}"/>{geom}{child}</body>')


def model_xml(chain: Chain) -> str:
    """The MJCF document of the limb, box and platform (see the module docstring)."""
    T = chain.tool
    tool = (f'<body name="hand" pos="{_vec(T[:3, 3])}" quat="{_quat(T[:3, :3])}" gravcomp="1">'
            f'<site name="tool" size="0.03"/><geom type="box" size="0.08 0.08 0.03" mass="{HAND_KG}"/></body>')
    inner = tool
    for i in reversed(range(chain.n_joints)):
        inner = _link_xml(chain, i, inner)
    B = chain.base
    bx, by, bz = (s / 2 for s in BOX_SIZE)
    px, py, pz = (s / 2 for s in PLATFORM_SIZE)
    actuators = "".join(f'<position name="servo_{n}" joint="{n}" kp="{KP}" dampratio="1" '
                        f'forcerange="{-TORQUE_LIMIT} {TORQUE_LIMIT}" ctrlrange="{lo:.12g} {hi:.12g}"/>'
                        for n, lo, hi in zip(chain.names, chain.lower, chain.upper))
    return f"""<mujoco model="athlete-limb">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default><geom contype="0" conaffinity="0" friction="1 0.01 0.001"/></default>
  <worldbody>
    <geom name="ground" type="plane" size="6 6 0.1" pos="0 0 {GROUND}" contype="1" conaffinity="1"/>
    <body name="base" pos="{_vec(B[:3, 3])}" quat="{_quat(B[:3, :3])}">{inner}</body>
    <body name="platform" mocap="true" pos="2 1 {GROUND + pz}">
      <geom name="platform" type="box" size="{px} {py} {pz}" contype="1" conaffinity="1"/>
    </body>
    <body name="box" pos="2 0 {GROUND + bz}">
      <freejoint name="box"/>
      <geom name="box" type="box" size="{bx} {by} {bz}" mass="{BOX_KG}" contype="1" conaffinity="1"/>
      <site name="box_top" pos="0 0 {bz}" size="0.02"/>
    </body>
  </worldbody>
  <equality><weld name="grasp" body1="hand" body2="box" active="false"/></equality>
  <actuator>{actuators}</actuator>
</mujoco>"""


class LimbPhysics:
    """The MuJoCo limb: joint targets and a gripper closure in, joints, tool, box and platform poses out."""

    def __init__(self, chain: Chain):
        self.chain = chain
        self.model = mujoco.MjModel.from_xml_string(model_xml(chain))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in chain.names])
        self._box_q = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "box")]
        self._box_v = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "box")]
        self._weld = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
        self._tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
        self._box_top = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "box_top")
        self._mocap = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "platform")]
        self.closure = 0.0
        self.time = 0.0
        self._closed_at = -np.inf

    def reset(self, q: np.ndarray, placement: Placement) -> None:
        """Joints at ``q`` (radians, held by the servos), box and platform on the ground at ``placement``."""
        q = self.chain.check_joints(q, "q")
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        d.qpos[self._qadr] = q
        d.ctrl[:] = q
        box, platform = placement.centres()
        d.mocap_pos[self._mocap] = platform
        d.eq_active[self._weld] = 0
        self.closure, self.time, self._closed_at = 0.0, 0.0, -np.inf
        self.put_box(box)

    def put_box(self, p: np.ndarray) -> None:
        """Place the box's centre at ``p`` (3,) m, upright and at rest (it falls from there)."""
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"p: expected 3 finite numbers (m), got {p.tolist()}")
        self.data.qpos[self._box_q:self._box_q + 7] = [*p, 1.0, 0.0, 0.0, 0.0]
        self.data.qvel[self._box_v:self._box_v + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def command(self, q_target: np.ndarray, closure: float) -> None:
        """Servo targets (n_joints,) radians, clipped to the limits, and the gripper closure 0..1."""
        self.data.ctrl[:] = np.clip(self.chain.check_joints(q_target, "q_target"), self.chain.lower, self.chain.upper)
        if not 0.0 <= closure <= 1.0:
            raise ValueError(f"closure: expected a gripper closure in [0, 1], got {closure}")
        if closure > GRIPPER_CLOSED >= self.closure:
            self._closed_at = float(self.data.time)
        self.closure = float(closure)

    def step_to(self, t: float) -> None:
        """Advance in whole time steps until the simulated time reaches ``t`` s, grasping or releasing on the way."""
        for _ in range(int(np.floor((t - self.data.time) / TIMESTEP + 1e-6))):
            self._grasp()
            mujoco.mj_step(self.model, self.data)
        self.time = float(self.data.time)

    def _grasp(self) -> None:
        d, m = self.data, self.model
        closed = self.closure > GRIPPER_CLOSED
        if not closed:
            d.eq_active[self._weld] = 0
            return
        if d.eq_active[self._weld] or d.time - self._closed_at > JAW_CLOSING:
            return
        if np.linalg.norm(d.site_xpos[self._tool] - d.site_xpos[self._box_top]) <= GRASP_RADIUS:
            R = d.xmat[self._hand].reshape(3, 3)
            rel_p = R.T @ (d.xpos[self._box] - d.xpos[self._hand])
            rel_q = np.empty(4)
            mujoco.mju_mulQuat(rel_q, _conj(d.xquat[self._hand]), d.xquat[self._box])
            # weld data: anchor (3), box pose in the hand's frame (3 + 4), torque scale
            m.eq_data[self._weld, 3:6] = rel_p
            m.eq_data[self._weld, 6:10] = rel_q
            m.eq_data[self._weld, 10] = 1.0
            d.eq_active[self._weld] = 1

    @property
    def joints(self) -> np.ndarray:
        """Joint angles (n_joints,), radians."""
        return self.data.qpos[self._qadr].copy()

    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._weld])

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool point (3,) m and orientation (4,) [w, x, y, z], base frame."""
        R = self.data.site_xmat[self._tool].reshape(3, 3)
        return self.data.site_xpos[self._tool].copy(), matrix_to_quat(R)

    def box_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Box centre (3,) m and orientation (4,) [w, x, y, z]."""
        return self.data.xpos[self._box].copy(), self.data.xquat[self._box].copy()

    def platform_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Platform centre (3,) m and orientation (4,)."""
        return self.data.mocap_pos[self._mocap].copy(), self.data.mocap_quat[self._mocap].copy()

    def box_speed(self) -> float:
        """Linear speed of the box, m/s."""
        return float(np.linalg.norm(self.data.qvel[self._box_v:self._box_v + 3]))

    def box_on_platform(self) -> bool:
        """The box rests on the platform: released, upright (tilt ≤ 10°), its bottom within
        :data:`ON_PLATFORM_HEIGHT` of the platform top and its centre over the platform's top face."""
        p, q = self.box_pose()
        c, _ = self.platform_pose()
        top = c[2] + PLATFORM_SIZE[2] / 2
        over = np.all(np.abs(p[:2] - c[:2]) <= np.array(PLATFORM_SIZE[:2]) / 2)
        resting = abs(p[2] - BOX_SIZE[2] / 2 - top) <= ON_PLATFORM_HEIGHT
        upright = _tilt(q) <= UPRIGHT_TILT
        return bool(over and resting and upright and not self.grasped)


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _tilt(q: np.ndarray) -> float:
    """Angle between the box's z axis and the vertical, radians (a turn about the vertical is no tilt)."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    return float(np.arccos(np.clip(R[8], -1.0, 1.0)))
