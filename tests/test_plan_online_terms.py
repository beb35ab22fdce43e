"""The plan recognizer's per-sample terms (pft/plan/_hsmm.py) against their definitions."""

import numpy as np
import pytest

from pft import Recognizer
from pft.plan import _hsmm
from pft.trajectory import Trajectory
from pft.tube import FlowTube

N_STEPS = 12


def _tube(rng: np.random.Generator) -> FlowTube:
    """A planar tube with velocity channels (4 channels) and random full covariances."""
    mean = np.cumsum(rng.normal(0.0, 0.3, size=(N_STEPS, 4)), axis=0)
    a = rng.normal(0.0, 0.3, size=(N_STEPS, 4, 4))
    cov = a @ np.swapaxes(a, 1, 2) + 0.05 * np.eye(4)
    t = np.arange(N_STEPS) * 0.1
    return FlowTube.from_moments(mean, cov, t, np.full(N_STEPS, 0.05), n_dims=2, has_orientation=False,
                                 has_velocity=True, regularized=True)


def _observed(tube: FlowTube, position: np.ndarray):
    rec = Recognizer.from_tubes({"a": tube})
    state = next(Trajectory.from_arrays(np.array([0.0, 0.1]), np.repeat(position[None, None, :], 2, axis=0)).states())
    return rec.observed(state)


def test_observed_is_the_observation_minus_the_tubes_origin():
    tube = _tube(np.random.default_rng(0))
    stack, x, slots = _observed(tube, np.array([0.4, -0.2]))
    assert np.allclose(x + stack.origin, [0.4, -0.2, 0.0, 0.0])   # the first sample has no velocity yet
    assert stack.mean.shape == (1, 4, N_STEPS) and slots.shape == (0,)


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.3, -0.5)])
def test_conditioned_density_is_the_moved_tubes(offset):
    tube = _tube(np.random.default_rng(1))
    stack, x, slots = _observed(tube, np.array([0.4, -0.2]))
    scratch, G, Gc = np.empty((4 + 5, N_STEPS)), np.empty(N_STEPS), np.empty(N_STEPS)
    _hsmm._local(stack, 0, x, slots, scratch, G)
    _hsmm._conditioned(stack, 0, scratch, np.array(offset), Gc)
    w = 1.0 - np.arange(N_STEPS) / (N_STEPS - 1)   # all of the offset at step 0, none at the end
    moved = np.concatenate([np.asarray(offset), [0.0, 0.0]])
    x_abs = x + stack.origin
    want = tube.log_density(x_abs[None, :] - w[:, None] * moved[None, :])
    assert np.allclose(G, tube.log_density(np.tile(x_abs, (N_STEPS, 1))), rtol=1e-5, atol=1e-4)
    assert np.allclose(Gc, want, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("pace", [0.5, 1.0, 2.0, 2.6])
def test_jumps_are_a_normalized_pace(pace):
    lj = np.empty(_hsmm.JUMP + 1)
    _hsmm._jumps(pace * 0.1, 0.1, lj)
    assert np.exp(lj).sum() == pytest.approx(1.0)
    assert int(np.argmax(lj)) == min(int(round(pace)), _hsmm.JUMP)
    j = np.arange(_hsmm.JUMP + 1)
    assert np.allclose(lj - lj[0], -0.5 * (((j - pace) ** 2 - pace ** 2) / _hsmm.JUMP_SPREAD ** 2))


def _model(stack) -> _hsmm.Model:
    T = stack.mean.shape[0]
    return _hsmm.Model(np.ones(T, dtype=np.bool_), np.full(T, 10.0), np.zeros((T, 8)), np.zeros((T, 8)), 0.1,
                       np.full(T, 0.1))


def test_ending_pays_the_advance_past_the_last_step():
    stack, _, _ = _observed(_tube(np.random.default_rng(2)), np.zeros(2))
    beam = _hsmm.new_beam(stack, 2)
    V = np.linspace(-3.0, 0.0, N_STEPS)
    V[N_STEPS - 3] = 1.0   # the best of the last steps, two short of the end
    beam.cols[0, 0, :N_STEPS] = V
    beam.rows[0, 0, _hsmm.NSTAR] = -1.0
    lp = np.empty((N_STEPS, _hsmm.JUMP + 1))
    _hsmm._paces(stack.time_b[0], stack.time_a[0], N_STEPS, 0.1, 0.1, lp)
    _hsmm._score(stack, _model(stack), 0, 0, 0.5, N_STEPS, beam.rows, beam.cols, lp)
    want = max(V[n] + lp[n, N_STEPS - n] for n in range(N_STEPS - _hsmm.JUMP, N_STEPS))
    assert beam.rows[0, 0, _hsmm.END] == pytest.approx(want)
    assert beam.rows[0, 0, _hsmm.END] < V[N_STEPS - 3]   # two steps short of the end is not free


def test_tempo_is_the_time_to_the_matched_step_over_the_tubes():
    tube = _tube(np.random.default_rng(3))
    stack, _, _ = _observed(tube, np.zeros(2))
    beam, model = _hsmm.new_beam(stack, 2), _model(stack)
    lp = np.zeros((N_STEPS, _hsmm.JUMP + 1))
    n = 6
    beam.cols[0, 0, :N_STEPS] = -np.abs(np.arange(N_STEPS) - n)   # matched at step n
    beam.rows[0, 0, _hsmm.NSTAR] = -1.0
    _hsmm._score(stack, model, 0, 0, 0.9, N_STEPS, beam.rows, beam.cols, lp)   # reached step n at 0.9 s
    p = _hsmm.TEMPO_PRIOR
    want = (0.9 + p) / (tube.time_mean[n] + p)
    assert beam.rows[0, 0, _hsmm.ARRIVE] == pytest.approx(0.9)
    assert beam.rows[0, 0, _hsmm.TEMPO] == pytest.approx(want, rel=1e-6)
    # still at step n a second later: the tempo is that of the arrival, so the age over it keeps growing
    _hsmm._score(stack, model, 0, 0, 1.9, N_STEPS, beam.rows, beam.cols, lp)
    assert beam.rows[0, 0, _hsmm.ARRIVE] == pytest.approx(0.9)
    assert beam.rows[0, 0, _hsmm.TEMPO] == pytest.approx(want, rel=1e-6)


def test_paces_follow_the_tubes_own_step_times():
    uniform = _tube(np.random.default_rng(4))   # steps 0.1 s apart
    stack, _, _ = _observed(uniform, np.zeros(2))
    lp, lj = np.empty((N_STEPS, _hsmm.JUMP + 1)), np.empty(_hsmm.JUMP + 1)
    _hsmm._jumps(0.1, 0.1, lj)
    _hsmm._paces(stack.time_b[0], stack.time_a[0], N_STEPS, 0.1, 0.1, lp)
    assert np.allclose(lp, lj[None, :])   # uniform steps: the pace of the step period everywhere
    t = np.concatenate([np.arange(6) * 0.04, 0.2 + np.arange(1, N_STEPS - 5) * 0.1])   # dense first steps
    dense = FlowTube.from_moments(uniform.mean, uniform.cov, t, np.full(N_STEPS, 0.05), n_dims=2,
                                  has_orientation=False, has_velocity=True, regularized=True)
    stack, _, _ = _observed(dense, np.zeros(2))
    _hsmm._paces(stack.time_b[0], stack.time_a[0], N_STEPS, 0.1, 0.1, lp)
    assert np.allclose(np.exp(lp).sum(axis=1), 1.0)
    assert np.argmax(lp[0]) == 2 and np.argmax(lp[8]) == 1   # 0.1 s covers two dense steps, one later
