"""The progress prior: the thesis' (n*+1)/N and the elapsed time's density at n*, same n*, selectable."""

from __future__ import annotations

import numpy as np
import pytest

from pft import FlowTube, Recognizer, Trajectory, progress_prior
from pft.progress_prior import MONOTONE_BACK, PRIORS, back_share, by_path, pace_bound, prior_code


def _tube(n: int, duration: float, direction: np.ndarray) -> FlowTube:
    """A straight 2-D tube of ``n`` steps over ``duration`` seconds, time std 10 % of the elapsed time + 0.05 s."""
    s = np.linspace(0, 1, n)[:, None]
    t = s[:, 0] * duration
    return FlowTube.from_moments(s * direction, np.tile(0.01 * np.eye(2), (n, 1, 1)), t, 0.05 + 0.1 * t,
                                 n_dims=2, has_orientation=False)


def _pair():
    return {"short": _tube(20, 2.0, np.array([1.0, 0.0])), "long": _tube(50, 5.0, np.array([1.0, 0.2]))}


def _run(prior: str, traj: Trajectory):
    return list(Recognizer.from_tubes(_pair(), prior=prior).run(traj))


def _traj() -> Trajectory:
    t = np.arange(30) * 0.1
    p = np.stack([t / 5.0, 0.2 * t / 5.0], axis=1)
    return Trajectory.from_arrays(t, p[:, None, :])


def test_the_priors_differ_by_exactly_their_terms_at_the_same_matched_steps():
    traj, tubes = _traj(), _pair()
    thesis, time = _run("thesis", traj), _run("time", traj)
    for a, b in zip(thesis, time):
        np.testing.assert_array_equal(a.n_star, b.n_star)
        for i, tube in enumerate(tubes.values()):
            n = int(a.n_star[i])
            mu, sd = tube.time_mean[n], tube.time_std[n]
            want = -0.5 * ((a.t - mu) / sd) ** 2 - np.log(sd) - np.log((n + 1) / tube.n_steps)
            assert b.ll[i] - a.ll[i] == pytest.approx(want, abs=1e-9)


def test_the_time_prior_does_not_reward_the_shorter_tube_for_being_further_along():
    # the execution follows the long tube's timing: midway through the short tube's duration, the
    # thesis prior favours the short tube by its larger share matched; the time prior does not
    traj = _traj()
    at = 10   # 1 s elapsed
    thesis, time = _run("thesis", traj)[at], _run("time", traj)[at]
    assert thesis.progress["short"] > thesis.progress["long"]
    assert thesis.best == "short"
    assert time.best == "long"


def test_an_unknown_prior_is_refused_by_name():
    assert prior_code("thesis") == 0 and prior_code("time") == 1 and PRIORS == ("thesis", "time")
    with pytest.raises(ValueError, match="prior: expected one of thesis, time"):
        Recognizer.from_tubes(_pair(), prior="length")


def _loop(s: np.ndarray, lift: float) -> np.ndarray:
    """Points at shares ``s`` of a path along x twice (0 → 1, back to 0, 0 → 1 again), the second
    pass ``lift`` above the first."""
    x = np.interp(s, [0, 1 / 3, 2 / 3, 1], [0.0, 1.0, 0.0, 1.0])
    return np.column_stack([x, np.where(s > 2 / 3, lift, 0.0)])


def _loop_tube(n: int) -> FlowTube:
    """A tube along :func:`_loop` over 4.5 s, its time std 1 s."""
    s = np.linspace(0, 1, n)
    return FlowTube.from_moments(_loop(s, 0.03), np.tile(0.01 * np.eye(2), (n, 1, 1)), s * 4.5, np.full(n, 1.0),
                                 n_dims=2, has_orientation=False)


def _n_stars(progress: str, traj: Trajectory, n: int) -> np.ndarray:
    rec = Recognizer.from_tubes({"loop": _loop_tube(n)}, progress=progress)
    return np.array([int(r.n_star[0]) for r in rec.run(traj)])


def test_paced_and_path_progress_follow_the_passes_in_order():
    # the execution's three passes run over the same points: a free n* jumps between them; a monotone n*,
    # whose furthest point follows it at any pace, keeps a forward jump (the second pass while the hand
    # is in the first); with the pace bound the furthest point does not follow the jump and n* comes back;
    # with the band at the DTW's open end a jump ahead is undone at the next sample and none goes back
    n, samples = 60, 45
    traj = Trajectory.from_arrays(np.arange(samples) * 0.1, _loop(np.linspace(0, 1, samples), 0.0)[:, None, :])
    truth = np.arange(samples) * (n - 1) / (samples - 1)
    band = int(MONOTONE_BACK * n)
    free, mono, paced, path = (_n_stars(p, traj, n) for p in ("free", "monotone", "paced", "path"))
    assert min(np.diff(free[30:])) < -band   # the free n* jumps back to the first pass over the same points
    assert np.any((mono[:15] > n / 2) & (truth[:15] < n / 3))   # the forward jump is kept
    assert np.all(np.abs(paced[15:] - truth[15:]) <= 0.15 * n) and paced[-1] >= n - 1 - band
    ahead = np.flatnonzero(path - truth > band)
    assert len(ahead) and np.all(np.abs(path[ahead + 1] - truth[ahead + 1]) <= band)
    assert np.all(np.abs(path[ahead[-1] + 1:] - truth[ahead[-1] + 1:]) <= band + 1)   # then on the passes
    assert back_share("free") == np.inf and back_share("monotone") == back_share("paced") == MONOTONE_BACK
    assert back_share("path") == MONOTONE_BACK and by_path("path") and not by_path("monotone")
    assert pace_bound("free") == pace_bound("monotone") == pace_bound("path") == np.inf
    assert pace_bound("paced") == progress_prior.PACE


def test_an_unknown_progress_is_refused_by_name():
    with pytest.raises(ValueError, match="progress: expected one of free, monotone"):
        Recognizer.from_tubes(_pair(), progress="forward")
