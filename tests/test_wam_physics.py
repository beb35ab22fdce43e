"""The WAM's MuJoCo model (libbarrett's parameters), its physics, the simulator in physics mode, and IK."""

import mujoco
import numpy as np
import pytest

from drivers.motion import JointMotion
from drivers.wam import codec, model
from drivers.wam.ik import IKError, WamIK, rotation_error
from drivers.wam.kinematics import READY7, wam7
from drivers.wam.physics import WamPhysics
from drivers.wam.simulator import WamSimulator
from pft.geometry import qangle



def test_mujoco_tool_site_is_the_dh_forward_kinematics():
    m = model.load(table=False)
    d = mujoco.MjData(m)
    chain = wam7().chain
    site = m.site(model.TOOL_SITE).id
    rng = np.random.default_rng(3)
    for q in rng.uniform(chain.lower, chain.upper, size=(50, 7)):
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        T = chain.transform(q)
        np.testing.assert_allclose(d.site_xpos[site], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-12)


def test_model_carries_libbarretts_masses_and_limits():
    m = model.load(table=False)
    links = [m.body(n).id for n in model.LINK_NAMES]
    np.testing.assert_allclose(m.body_mass[links], model.MASS)
    np.testing.assert_allclose(m.jnt_range[:7], np.stack([wam7().chain.lower, wam7().chain.upper], 1))
    # link 3's centre of mass (libbarrett, frame 3) lands where frame 3 puts it in body 3
    com, _ = model.link_inertial(2)
    np.testing.assert_allclose(m.body_ipos[links[2]], com, atol=1e-12)


def test_arm_sags_without_torque():
    ph = WamPhysics()
    p0, _ = ph.tool_pose()
    ph.step(500)
    p1, _ = ph.tool_pose()
    assert p0[2] - p1[2] > 0.02                       # half a second of gravity alone: the tool falls
    assert np.abs(ph.q() - READY7).max() > 0.05


def test_simulator_in_physics_mode_integrates_packed_torques():
    """Gravity torques sent as packed puck torques hold the arm; none and it sags (counts change)."""
    arm = wam7()

    class Clock:
        now = 0.0

        def __call__(self):
            return self.now

    clock = Clock()
    sim = WamSimulator(None, arm, None, physics=WamPhysics(table=False), awake=True, hand_pucks=(), clock=clock,
                       max_lag=10.0)
    start = sim.counts()
    # the gravity torque of the current pose, as the pucks would receive it
    ph = sim.physics
    mujoco.mj_forward(ph.model, ph.data)
    gravity = ph.data.qfrc_bias[:7].copy()
    puck = arm.motor_torque_from_joint(gravity) * 2700
    sim.handle(_torque_frame(codec.GROUP_LOWER_WAM, puck[:4]))
    sim.handle(_torque_frame(codec.GROUP_UPPER_WAM, puck[4:]))
    np.testing.assert_allclose(ph.torque, gravity, atol=0.05)   # 1/2700 N·m per unit at the motor
    clock.now = 0.5
    held = sim.counts()
    assert max(abs(held[p] - start[p]) for p in arm.pucks) < 60  # counts: a fraction of a degree at the joints
    sim.handle(_torque_frame(codec.GROUP_LOWER_WAM, np.zeros(4)))
    sim.handle(_torque_frame(codec.GROUP_UPPER_WAM, np.zeros(3)))
    clock.now = 1.0
    sagged = sim.counts()
    assert max(abs(sagged[p] - held[p]) for p in arm.pucks) > 2000


def test_simulator_drops_lag_beyond_max_lag_and_counts_it():
    class Clock:
        now = 0.0

        def __call__(self):
            return self.now

    clock = Clock()
    sim = WamSimulator(None, wam7(), None, physics=WamPhysics(table=False), awake=True, hand_pucks=(), clock=clock)
    clock.now = 1.0                      # the host stalled for a second
    sim.advance()
    assert sim.physics.t == pytest.approx(sim.max_lag, abs=2e-3)
    assert sim.counters["lag_dropped_ms"] == pytest.approx(1e3 * (1.0 - sim.max_lag), abs=2)


def _torque_frame(group, values):
    import can
    return can.Message(arbitration_id=codec.encode_bus_id(0, group), data=codec.encode_torques(list(values)),
                       is_extended_id=False)


def test_operator_spring_guides_a_compensated_arm_and_the_hand_grasps_the_cup():
    ph = WamPhysics()
    cup, _ = ph.object_poses()["cup"]
    above = cup + np.array([0.0, 0.0, 0.02])
    lift = cup + np.array([0.0, 0.0, 0.15])

    def operator(t):
        if t < 2.0:
            return above, None, 0.0
        return (above, None, 1.0) if t < 2.5 else (lift, None, 1.0)

    ph.set_operator(operator)
    for _ in range(2000):                               # 4 s with gravity compensation, 2 ms per torque update
        mujoco.mj_forward(ph.model, ph.data)
        ph.set_torque(ph.data.qfrc_bias[:7] - 0.5 * ph.qd())
        ph.step(2)
    assert ph.grasped == "cup"
    cup_now, _ = ph.object_poses()["cup"]
    assert cup_now[2] - cup[2] > 0.08                   # carried up with the hand
    ph.set_hand(0.0)
    assert ph.grasped is None


def test_operator_can_be_a_joint_motion():
    ph = WamPhysics(table=False)
    motion = JointMotion.from_arrays([0.0, 1.0], [READY7, READY7 + 0.1])
    ph.set_operator(motion)
    p_target, _, hand = ph.operator(1.0)
    np.testing.assert_allclose(p_target, wam7().chain.pose(READY7 + 0.1)[0])
    assert hand == 0.0


def test_bad_inputs_are_named():
    ph = WamPhysics(table=False)
    with pytest.raises(ValueError, match="tau"):
        ph.set_torque(np.full(7, np.nan))
    with pytest.raises(ValueError, match="q0"):
        WamPhysics(q0=np.zeros(6))
    with pytest.raises(ValueError, match="objects: unknown object 'plate'"):
        model.mjcf({"plate": (0.5, 0.0)})
    with pytest.raises(ValueError, match="motion"):
        WamSimulator(None, wam7(), None)


def test_ik_reaches_random_reachable_poses():
    ik = WamIK()
    chain = wam7().chain
    rng = np.random.default_rng(11)
    for q in rng.uniform(0.8 * chain.lower, 0.8 * chain.upper, size=(25, 7)):
        p, quat = chain.pose(q)
        sol = ik.solve(p, quat)
        assert np.all(sol >= chain.lower) and np.all(sol <= chain.upper)
        p2, quat2 = chain.pose(sol)
        assert np.linalg.norm(p2 - p) < 1e-3
        assert np.degrees(qangle(quat2, quat)) < 0.5


def test_ik_prefers_the_rest_pose_and_names_unreachable_poses():
    ik = WamIK()
    p, quat = wam7().chain.pose(READY7)
    np.testing.assert_allclose(ik.solve(p, quat), READY7, atol=0.02)   # the redundancy resolved toward rest
    with pytest.raises(IKError, match="unreachable"):
        ik.solve(np.array([2.0, 0.0, 0.0]), quat)
    with pytest.raises(ValueError, match="quat: expected a unit quaternion"):
        ik.solve(p, np.array([1.0, 1.0, 0.0, 0.0]))


def test_rotation_error_is_sign_invariant():
    a = np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])
    b = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(rotation_error(a, b), [0.6, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rotation_error(-a, b), rotation_error(a, b), atol=1e-12)
    np.testing.assert_allclose(rotation_error(a, -b), rotation_error(a, b), atol=1e-12)


def test_operator_lets_go_at_the_given_time():
    """``let_go``: the operator's spring acts until then (simulated time), not after."""
    from drivers.wam.lockstep import Clock

    clock = Clock()
    physics = WamPhysics({"bin": (0.4, -0.4)})
    assert set(physics.object_poses()) == {"bin"}                # the table objects placed as given
    motion = JointMotion.from_arrays(np.array([0.0, 1.0]), np.vstack([READY7, READY7]))
    sim = WamSimulator(None, wam7(), motion, physics=physics, awake=True, clock=clock, let_go=0.05)
    clock.now = 0.03
    sim.advance()
    assert physics.operator is not None
    clock.now = 0.08
    sim.advance()
    assert physics.operator is None and abs(physics.t - 0.08) < 2e-3
