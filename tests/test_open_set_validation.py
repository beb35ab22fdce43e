"""The open-set validation's offline figures are the bench's online ones (benchmarks/open_set_validation.py)."""

import numpy as np
import pytest

from benchmarks import open_set as bench
from benchmarks.open_set_validation import Data, collect_split, figures, shortfall


def test_offline_figures_equal_the_benchs_online_figures(tmp_path):
    datas = []
    for j, split in enumerate(bench.LOADERS["world2d"](True, 0)):
        np.savez(tmp_path / f"world2d_s0_{j}.npz", **collect_split(split, 0))
        datas.append(Data(tmp_path / f"world2d_s0_{j}.npz"))
    offline = figures(datas, {})["world2d_s0"]
    online = bench.run_dataset("world2d", True, 0)["pft"]
    assert {k: offline[k] for k in online} == pytest.approx(online)   # with the channel and rest-cell tests


def test_shortfall_counts_only_figures_below_their_targets():
    met = {"world2d_s1": {"unknown_at_end": 0.95, "unknown_at_50": 0.8, "known_acc_at_end": 1.0}}
    assert shortfall(met, {"world2d_s1": 1.0}) == 0.0
    short = {"world2d_s1": {"unknown_at_end": 0.8, "unknown_at_50": 0.6, "known_acc_at_end": 0.97}}
    assert shortfall(short, {"world2d_s1": 1.0}) == pytest.approx(0.1 + 0.1 + 3 * 0.02)


def test_known_trials_are_never_unknown_under_bars_far_below_them(tmp_path):
    split = bench.LOADERS["world2d"](True, 0)[0]
    np.savez(tmp_path / "world2d_s0_0.npz", **collect_split(split, 0))
    data = [Data(tmp_path / "world2d_s0_0.npz")]
    share = figures(data, {})["world2d_s0"]["known_unknown_samples"]
    assert 0.0 <= share <= 1.0
    low = figures(data, {"margin_start": 1e6, "margin_end": 1e6, "channel_margin": 1e6})["world2d_s0"]
    assert low["known_unknown_samples"] == 0.0 and low["unknown_at_end"] == 0.0
