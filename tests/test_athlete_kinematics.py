"""The illustrative ATHLETE limb chain: its config file, forward kinematics, and validation of the file."""

import json

import numpy as np
import pytest

from drivers.athlete.kinematics import DEFAULT_CHAIN, chain_from_dict, demo_motion, load_chain


def _reference(doc, q):
    T = np.array(doc["base"], dtype=float)
    for j, theta in zip(doc["joints"], q):
        alpha, a, d = np.pi * j["alpha_pi"], j["a"], j["d"]
        rz = np.array([[np.cos(theta), -np.sin(theta), 0, 0], [np.sin(theta), np.cos(theta), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        tz = np.eye(4)
        tz[2, 3] = d
        tx = np.eye(4)
        tx[0, 3] = a
        rx = np.array([[1, 0, 0, 0], [0, np.cos(alpha), -np.sin(alpha), 0], [0, np.sin(alpha), np.cos(alpha), 0], [0, 0, 0, 1]])
        T = T @ rz @ tz @ tx @ rx
    return T


def test_default_chain_is_six_dof_and_says_it_is_not_jpls():
    doc = json.loads(DEFAULT_CHAIN.read_text())
    assert "NOT JPL" in doc["note"]
    chain = load_chain()
    assert chain.n_joints == 6
    assert chain.names[0] == "hip_yaw"
    assert np.all(chain.lower < chain.upper)


def test_fk_matches_independent_composition():
    doc = json.loads(DEFAULT_CHAIN.read_text())
    chain = load_chain()
    rng = np.random.default_rng(3)
    for q in rng.uniform(chain.lower, chain.upper, size=(100, 6)):
        np.testing.assert_allclose(chain.transform(q), _reference(doc, q), atol=1e-9)


def test_zero_pose_stretches_along_x():
    p, _ = load_chain().pose(np.zeros(6))
    # hip offset 0.25 + thigh 1.55 + shank 1.45 along x; the tool (0.45) points along -y after the ankle
    np.testing.assert_allclose(p, [0.25 + 1.55 + 1.45, 0.45, 0.35], atol=1e-12)


def test_demo_motion_stays_within_limits():
    chain = load_chain()
    motion = demo_motion()
    assert motion.q.shape[1] == 6
    assert chain.within_limits(motion.q).all()


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(joints=[]), r"limb.joints: expected a non-empty list"),
    (lambda d: d["joints"][2].update(a="long"), r"limb.joints\[2\].a: expected a finite number"),
    (lambda d: d.update(base=[[1, 0], [0, 1]]), r"limb.base: expected a 4x4 matrix"),
])
def test_bad_chain_files_name_the_field(edit, match):
    doc = json.loads(DEFAULT_CHAIN.read_text())
    edit(doc)
    with pytest.raises(ValueError, match=match):
        chain_from_dict(doc)
