import numpy as np
import pytest

from pft import MotionVariable, MotionVariables, Trajectory
from pft.geometry import body_direction
from pft.plan.segmentation import update_using_motion_variables

NAMES = ("effector", "bin", "x")


def _var(kind, mode, name, mean, relevant=True, spread=0.0, threshold=0.2):
    mean = np.asarray(mean, float)
    return MotionVariable(kind, mode, name, mean, np.zeros((len(mean), len(mean))), spread, threshold, relevant)


def _features(*variables, orientation=False):
    return MotionVariables(tuple(variables), 0.05, NAMES, ("bin", "x"), 2, orientation)


def _trial(orientation=None):
    # effector: 0 -> (4, 0) in samples 0..8, still at (4, 0) for samples 8..12, then to (8, 4) by sample 20
    a = np.linspace(0, 4, 9)
    path = np.vstack([np.c_[a, np.zeros(9)], np.tile([4.0, 0.0], (4, 1)), np.c_[4.0 + a[1:], a[1:]]])
    n = len(path)
    P = np.stack([path, np.tile([4.0, -1.0], (n, 1)), np.tile([9.0, 9.0], (n, 1))], axis=1)
    return Trajectory.from_arrays(np.arange(n) * 0.1, P, orientation, NAMES)


def test_relEffEnd_beats_absEnd_and_a_still_sample_is_chosen():
    traj = _trial()
    # "reach": ends 1 unit above the bin (relEffEnd: bin − eff = (0, −1)); absEnd points elsewhere on purpose
    reach = _features(_var("P", "relEffEnd", "bin", [0.0, -1.0]), _var("P", "absEnd", "effector", [0.0, 0.0]))
    lift = _features()
    up = update_using_motion_variables(traj, ["reach", "lift"], {"reach": reach, "lift": lift}, [5])
    assert up.sources == ("P relEffEnd bin of reach",)
    assert 8 <= up.keyframes[0] <= 12             # the still samples 8..12: any of them is the stop
    assert up.confidence == pytest.approx(1.0)    # residual 0 at the chosen sample
    assert up.complete and not up.free.any()


def test_absStart_of_the_next_activity_and_goodness():
    traj = _trial()
    reach, lift = _features(), _features(_var("P", "absStart", "effector", [4.0, -0.2]))
    up = update_using_motion_variables(traj, ["reach", "lift"], {"reach": reach, "lift": lift}, [5])
    assert up.sources == ("P absStart of lift",)
    assert 8 <= up.keyframes[0] <= 12
    # γ = exp(−½ δᵀ (Σ + thr² I)⁻¹ δ) with δ = (0, 0.2), Σ = 0, thr = 0.2
    assert up.confidence == pytest.approx(np.exp(-0.5))


def test_keyframe_without_variables_is_free():
    traj = _trial()
    irrelevant = _features(_var("P", "absEnd", "effector", [4.0, 0.0], relevant=False))
    up = update_using_motion_variables(traj, ["a", "b"], {"a": irrelevant, "b": irrelevant}, [6])
    assert up.keyframes.tolist() == [6] and up.free.tolist() == [True] and up.sources == ("",)
    assert not up.complete and up.confidence == 1.0
    with pytest.raises(ValueError, match="needs 1 keyframes, got 2"):
        update_using_motion_variables(traj, ["a", "b"], {"a": irrelevant, "b": irrelevant}, [4, 6])
    with pytest.raises(ValueError, match=r"no motion variables for \['b'\]"):
        update_using_motion_variables(traj, ["a", "b"], {"a": irrelevant}, [6])


def test_orientation_relEffEnd_ray_to_a_point():
    # no position variable; "face": ends with the ray bin -> effector pointing along +y in the bin's frame
    n = _trial().n_steps
    Q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 3, 1))
    Q[::2, 1] *= -1                                     # the bin's published sign may flip: no matter
    traj = _trial(Q)
    mu = np.array([0.0, 1.0, 0.0])
    face = _features(_var("Q", "relEffEnd", "bin", mu, threshold=0.1), orientation=True)
    up = update_using_motion_variables(traj, ["face", "go"], {"face": face, "go": _features(orientation=True)}, [5])
    assert up.sources == ("Q relEffEnd bin of face",)
    k = int(up.keyframes[0])
    assert 8 <= k <= 12                                # right above the bin: the still samples 8..12
    observed = body_direction(traj.Q[k, 1], traj.P[k, 0] - traj.P[k, 1])
    np.testing.assert_allclose(observed, mu, atol=1e-9)
    assert up.confidence == pytest.approx(1.0)


def test_stop_between_two_minimum_jerk_movements_is_found_within_a_sample():
    from pft.plan.segmentation import _stop

    def quintic(u):
        return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5

    rng = np.random.default_rng(3)
    errors = []
    for _ in range(20):
        n1, n2 = rng.integers(30, 50, size=2)           # a slow reach, then a departure of another speed
        reach = np.outer(quintic(np.linspace(0, 1, n1 + 1)), [4.0, 1.0])
        leave = reach[-1] + np.outer(quintic(np.linspace(0, 1, n2 + 1))[1:], [-1.0, 3.0])
        x = np.vstack([reach, leave]) + rng.normal(0.0, 0.015, size=(n1 + n2 + 1, 2))
        errors.append(_stop(x, int(n1) - 8, int(n1) + 8, 7) - int(n1))
    assert np.mean(np.abs(errors)) <= 1.0 and max(np.abs(errors)) <= 3
