"""The open-set speed A/B (benchmarks/open_set_speed.py) times both rules on the same samples."""

from benchmarks.open_set_speed import main, measure


def test_the_ab_times_both_rules_and_reports_their_ratio(capsys):
    got = measure(2, 20, False, rounds=2, elapsed=5, n_timed=6)
    assert got["thesis_s"] > 0 and got["pft_s"] > 0
    assert got["ratio"] == got["pft_s"] / got["thesis_s"] and got["round_ratio"] > 0
    main(["--labels", "2", "--tube-len", "20", "--rounds", "1", "--elapsed", "3", "--timed", "3", "--channels"])
    assert "ratio" in capsys.readouterr().out
