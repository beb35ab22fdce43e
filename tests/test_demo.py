"""`pft demo --offline`: the core library learns and recognizes the 2-D world's seven motions."""

from pft_cli.main import main


def test_offline_demo_recognizes_every_motion(capsys):
    assert main(["demo", "--offline", "--train", "4"]) == 0
    out = capsys.readouterr().out
    assert "7/7 motions recognized correctly at the end" in out
    assert out.count("-> recognized as") == 7
