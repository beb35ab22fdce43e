"""Activity durations conditioned on how far the activity moves the effector (pft.plan.durations)."""

import json

import numpy as np
import pytest
from scipy import stats

from pft.plan.durations import KEY, Duration, fit_duration, fit_durations, from_extra, to_extra
from pft.trajectory import Trajectory


def _trials(n: int = 300, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Durations ``2 s · (L / 4)^0.5 · E``, E ~ Γ(50, 1/50), for displacements L in 1..9 units."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(1.0, 9.0, n)
    return 2.0 * (L / 4.0) ** 0.5 * stats.gamma.rvs(50.0, scale=1 / 50, size=n, random_state=rng), L


def test_fit_on_lengths_recovers_the_exponent_and_the_residual_spread():
    seconds, L = _trials()
    d = fit_duration(seconds, L)
    assert d.length_exponent == pytest.approx(0.5, abs=0.05)
    for length in (1.5, 4.0, 8.0):
        assert d.at(length).mean == pytest.approx(2.0 * (length / 4.0) ** 0.5, rel=0.05)
    assert 1 / np.sqrt(d.shape) == pytest.approx(1 / np.sqrt(50.0), rel=0.2)   # the CV of E alone
    assert fit_duration(seconds).shape < 0.5 * d.shape   # without lengths the spread of L is in the gamma


def test_exponent_clipped_and_absent_without_distinct_lengths():
    seconds, L = _trials()
    assert fit_duration(seconds, 1.0 / L).length_exponent == 0.0   # shorter takes longer
    assert fit_duration(seconds, np.full_like(L, 2.0)).length_exponent == 0.0
    segments = [[Trajectory.from_arrays(np.arange(n) * 0.1, np.zeros((n, 1, 2))) for n in (30, 40)]] * 3
    assert [d.length_exponent for d in fit_durations(segments)] == [0.0, 0.0]   # no displacement at all
    with pytest.raises(ValueError, match="lengths"):
        fit_duration(seconds, L[:-1])


def test_fitted_from_segments_by_their_displacement():
    seg = []
    for k, n in enumerate((20, 30, 40, 50)):   # longer segments move further
        P = np.zeros((n, 1, 2))
        P[:, 0, 0] = np.linspace(0.0, (n / 20.0) ** 2, n)
        seg.append([Trajectory.from_arrays(np.arange(n) * 0.1, P)])
    (d,) = fit_durations(seg)
    assert d.length_exponent == pytest.approx(0.5, abs=0.05)


def test_length_exponent_saved_and_validated():
    ds = (Duration(40.0, 0.1, 0.3, 4.5), Duration(9.0, 0.3))
    assert from_extra({KEY: json.loads(json.dumps(to_extra(ds)))}, 2, "plan") == ds
    assert set(to_extra(ds)[1]) == {"shape", "scale"}   # no exponent: the plain gamma's JSON
    assert ds[1].at(100.0) is ds[1]
    assert ds[0].at(4.5 * 2 ** (1 / 0.3)).mean == pytest.approx(2 * ds[0].mean)
    with pytest.raises(ValueError, match="length_exponent"):
        Duration(4.0, 1.0, 1.5)
    with pytest.raises(ValueError, match="length_ref"):
        Duration(4.0, 1.0, 0.5, 0.0)
    with pytest.raises(ValueError, match="length"):
        ds[0].at(-1.0)
    with pytest.raises(ValueError, match="length_exponent"):
        Duration.from_dict({"shape": 1.0, "scale": 1.0, "length_exponent": 0.5})


def test_shared_floor_raises_the_narrow_tubes_to_a_quantile_of_the_extents():
    from pft.plan.shared_floor import FLOOR_QUANTILE, shared_floor
    from pft.tube import POSITION_FLOOR, FlowTube

    def still_line(length: float) -> FlowTube:   # a motion along x whose spread is all floor
        mean = np.zeros((5, 2))
        mean[:, 0] = np.linspace(0.0, length, 5)
        return FlowTube.from_moments(mean, np.zeros((5, 2, 2)), np.arange(5.0), np.ones(5), n_dims=2,
                                     has_orientation=False)

    tubes = {"short": still_line(1.0), "mid": still_line(4.0), "long": still_line(8.0)}
    out = shared_floor(tubes, 0.5)
    sd = {k: float(np.sqrt(t.cov[0, 0, 0])) for k, t in out.items()}
    assert sd["short"] == pytest.approx(POSITION_FLOOR * 4.0) == sd["mid"]
    assert sd["long"] == pytest.approx(POSITION_FLOOR * 8.0)   # a wider floor stays
    shared = np.quantile([1.0, 4.0, 8.0], FLOOR_QUANTILE)
    assert np.sqrt(shared_floor(tubes)["short"].cov[0, 1, 1]) == pytest.approx(POSITION_FLOOR * shared)
    assert np.array_equal(out["short"].mean, tubes["short"].mean)
    assert np.array_equal(out["short"].time_std, tubes["short"].time_std)
    with pytest.raises(ValueError, match="q"):
        shared_floor(tubes, 1.5)


def test_pooled_gamma_has_the_mixture_mean_and_variance():
    from pft.plan.durations import pooled

    a, b = Duration(25.0, 0.16), Duration(16.0, 0.3)   # means 4 and 4.8 s
    d = pooled([a, b], [3.0, 1.0])
    assert d.mean == pytest.approx(0.75 * 4.0 + 0.25 * 4.8)
    var = 0.75 * (25 * 0.16 ** 2 + 16.0) + 0.25 * (16 * 0.3 ** 2 + 4.8 ** 2) - d.mean ** 2
    assert d.shape * d.scale ** 2 == pytest.approx(var)
    same = pooled([a, a], [1.0, 2.0])
    assert (same.mean, same.shape) == pytest.approx((a.mean, a.shape))
    with pytest.raises(ValueError, match="weights"):
        pooled([a, b], [1.0, 0.0])
