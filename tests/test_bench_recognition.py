import json

import pytest

from pft_cli.main import main

MOTIONS = {
    "variable-env": ["to_bin", "left", "to_x"],
    "static-env": ["to_bin", "left", "to_x", "cw", "ccw", "xo", "ox"],
}


def _check(doc, methods, motions, n_per_motion):
    assert set(doc["results"]) == set(methods)
    for method in methods:
        rows = doc["results"][method]
        assert set(rows) == set(motions) | {"total"}
        for motion, row in rows.items():
            assert set(row) == {"correct", "n", "pct_time", "acc@25", "acc@50", "acc@75", "acc@100", "t_update_s",
                                "settle", "decided", "dec_early", "dec_acc", "dec_err"}
            assert 0.0 <= row["settle"] <= 100.0
            if method in ("hmm", "hmm_cv", "gmm", "oracle"):
                assert row["decided"] is row["dec_early"] is row["dec_acc"] is row["dec_err"] is None
            else:
                assert 0.0 <= row["dec_err"] <= row["decided"] <= 100.0
            assert row["acc@100"] == pytest.approx(100.0 * row["correct"] / row["n"])
            assert type(row["correct"]) is int and type(row["n"]) is int
            assert isinstance(row["pct_time"], float) and isinstance(row["t_update_s"], float)
            assert 0 <= row["correct"] <= row["n"]
            assert 0.0 <= row["pct_time"] <= 100.0
            assert 0.0 < row["t_update_s"] < 1.0
            assert row["n"] == (n_per_motion * len(motions) if motion == "total" else n_per_motion)
        assert rows["total"]["correct"] == sum(rows[m]["correct"] for m in motions)


@pytest.mark.parametrize("bench, methods, n_per_motion", [
    ("variable-env", ["pft", "hmm", "hmm_cv", "gmm", "oracle"], 4),
    ("static-env", ["pft", "hmm", "teaser"], 5),
])
def test_quick_bench_writes_every_field(tmp_path, capsys, bench, methods, n_per_motion):
    path = tmp_path / "out.json"
    argv = ["bench", bench, "--quick", "--seed", "3", "--json", str(path), "--out", str(tmp_path)]
    argv += ["--methods", ",".join(methods)]
    assert main(argv) == 0
    doc = json.loads(path.read_text())
    _check(doc, methods, MOTIONS[bench], n_per_motion)
    printed = capsys.readouterr()
    assert "total" in printed.out and "N_pft" in printed.out and "settle %" in printed.out
    assert "pft: trained" in printed.err  # progress goes to stderr


def test_unknown_method_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="--methods"):
        main(["bench", "variable-env", "--quick", "--methods", "pft,svm", "--out", str(tmp_path)])
