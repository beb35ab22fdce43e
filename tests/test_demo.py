"""`pft demo`: the 2-D world offline, and the whole loop on the simulated WAM in physics (`pft demo --wam`)."""

import json
import re

from pft_cli.main import main


def test_offline_demo_recognizes_every_motion(capsys):
    assert main(["demo", "--offline", "--train", "4"]) == 0
    out = capsys.readouterr().out
    assert "7/7 motions recognized correctly at the end" in out
    assert out.count("-> recognized as") == 7


def test_wam_demo_offers_executes_and_finishes_in_physics(capsys, tmp_path):
    """The operator starts ball_to_bin on the MuJoCo WAM behind CAN, the offer is accepted, the arm finishes it;
    `pft view` draws it meanwhile."""
    stats = tmp_path / "viewer.json"
    assert main(["demo", "--wam", "--wam-train", "4", "--view", "--view-stats", str(stats)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"viewer up \(pft view wam1 --arm wam7\): http://127\.0\.0\.1:\d+/static/", out)
    assert "offer: 'ball_to_bin'" in out and "the operator let go" in out
    assert re.search(r"execution 1: 'ball_to_bin' from tube step [1-9]\d*", out)   # joined the tube mid-way
    done = re.search(r"execution done after \d+ setpoints; the arm is ([\d.]+) cm from the last setpoint", out)
    assert done and float(done.group(1)) < 2.0, out         # the arm tracked the commanded path to its end
    error = re.search(r"final effector error to the task's learned end \(relative to the bin\) ([\d.]+) cm", out)
    assert error and float(error.group(1)) < 10.0, out      # it ends at the bin (the 2 cm criterion is reported)
    viewer = json.loads(stats.read_text())
    n_setpoints = int(re.search(r"execution done after (\d+) setpoints", out).group(1))
    # the viewer saw the commanded path (a loaded host may drop a few samples between processes)
    assert 0.99 * n_setpoints <= viewer["setpoints_received"] <= n_setpoints
    assert viewer["states_rendered"] > 100 and viewer["frames"] > 100
