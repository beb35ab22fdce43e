"""The WAM's IK: the bounded polish reaches poses the damped descent alone misses; one branch along a path."""

import numpy as np
import pytest

from drivers.wam.ik import IKError, WamIK, rotation_error
from drivers.wam.kinematics import READY7, wam7

# the end of a pour_into execution (scene 900019 of pft bench execution): the cup tilted toward the base
POUR_P = np.array([0.2462, -0.0219, 0.1563])
POUR_Q = np.array([0.7374, -0.6132, 0.1811, -0.2179])
POUR_TURN = 0.1209   # rad, the bench's orientation tolerance there (three of the tube's deviations)


def _errors(ik: WamIK, q: np.ndarray, p: np.ndarray, quat: np.ndarray) -> tuple[float, float]:
    x, xq, _ = ik.pose_jacobian(q)
    return float(np.linalg.norm(p - x)), float(np.linalg.norm(rotation_error(quat, xq)))


def test_the_bounded_polish_reaches_a_pose_the_descent_alone_misses():
    with pytest.raises(IKError, match="unreachable"):
        WamIK(tol_p=1e-3, tol_r=POUR_TURN, polish=False).solve(POUR_P, POUR_Q)
    ik = WamIK(tol_p=1e-3, tol_r=POUR_TURN)
    q = ik.solve(POUR_P, POUR_Q)
    chain = wam7().chain
    assert np.all(q >= chain.lower) and np.all(q <= chain.upper)
    ep, er = _errors(ik, q, POUR_P, POUR_Q)
    assert ep < 1e-3 and er < POUR_TURN


def test_a_pose_out_of_reach_still_names_its_smallest_errors():
    p, quat = wam7().chain.pose(READY7)
    with pytest.raises(IKError, match=r"position error [0-9.]+ m, rotation error"):
        WamIK().solve(p + np.array([1.5, 0.0, 0.0]), quat)


def test_continue_from_stays_on_the_branch_it_starts_on():
    ik = WamIK()
    chain = wam7().chain
    q_prev = READY7 + np.array([0.2, 0.1, 0.3, -0.2, 0.1, 0.1, 0.2])
    p, quat = chain.pose(q_prev + 0.01)
    q, ok = ik.continue_from(p, quat, q_prev)
    assert ok and np.max(np.abs(q - q_prev)) < 0.1
    far, _ = chain.pose(READY7)
    _, ok = ik.continue_from(far + np.array([2.0, 0.0, 0.0]), quat, q_prev)
    assert not ok
    with pytest.raises(ValueError, match="q0"):
        ik.continue_from(p, quat, np.zeros(6))


def test_the_bench_reach_check_follows_one_branch_and_names_what_it_misses():
    from benchmarks.execution_reach import reach_of
    chain = wam7().chain
    qs = READY7 + np.linspace(0.0, 1.0, 4)[:, None] * np.array([0.3, -0.2, 0.2, -0.3, 0.2, 0.2, 0.3])
    P, Q = chain.pose(qs)
    turns = np.full(len(qs), 0.05)
    assert reach_of(P, Q, turns) == {"start": True, "end": True, "along": True, "error": None}
    out = reach_of(P, Q, turns, offset=np.array([1.5, 0.0, 0.0]))
    assert not out["start"] and not out["along"] and "unreachable" in out["error"]
