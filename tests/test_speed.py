"""recognition-speed's band A/B (benchmarks/speed.py) times both progress options on the same tubes and samples."""

import numpy as np

from benchmarks.speed import progress_ab, time_updates


def test_the_band_ab_times_both_and_reports_their_ratio():
    got = progress_ab(np.random.default_rng(0), n_timed=5, rounds=2)
    assert got["default_s"] > 0 and got["monotone_s"] > 0 and got["rounds"] == 2
    assert got["ratio_min"] <= got["ratio"] <= got["ratio_max"]


def test_time_updates_gives_a_median_below_its_p99():
    med, p99 = time_updates(2, 50, 20, np.random.default_rng(0), 20)
    assert 0 < med <= p99
