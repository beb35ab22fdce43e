import argparse

import numpy as np

from pft import TaskLibrary
from pft.datasets.plans2d import generate_activity, generate_plan
from pft.plan import Proposal, Verdict
from pft.recording import save_demo
from pft_cli.main import build_parser, main
from pft_cli.plan import register, terminal_validator


def _setup(tmp_path):
    demos = tmp_path / "demos"
    for i, t in enumerate(generate_plan("box_x_bin", 5, n_keyed=3, rng=8)):
        save_demo(demos / f"trial{i:02d}.npz", t.traj, label="box_x_bin")
    lib = TaskLibrary()
    for j, a in enumerate(("reach_box", "box_to_bin")):
        lib.learn_activity(a, generate_activity(a, 6, rng=30 + j), n_envs=3, rng=j)
    path = tmp_path / "lib.npz"
    lib.save(path)
    return demos, path


def test_learn_plan_command(tmp_path, capsys):
    demos, path = _setup(tmp_path)
    argv = ["learn-plan", "--label", "box_x_bin", "--demos", str(demos), "--library", str(path), "--n-envs", "3",
            "--seed", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "voted sequence: reach_box -> unknown -> box_to_bin -> unknown" in out
    assert "plan 'box_x_bin': reach_box -> box_x_bin.2 -> box_to_bin -> box_x_bin.4" in out
    assert out.count("keyframed") == 3
    lib = TaskLibrary.load(path)
    assert lib["box_x_bin"].subtasks == ("reach_box", "box_x_bin.2", "box_to_bin", "box_x_bin.4")
    # errors are reported, not raised: an activity's label cannot name a plan
    assert main(["learn-plan", "--label", "reach_box", "--demos", str(demos), "--library", str(path)]) == 2
    assert "is an activity" in capsys.readouterr().err


def test_register_adds_plan_under_an_existing_learn_group():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("learn").add_subparsers(dest="kind").add_parser("activity")
    register(sub)
    tail = ["--label", "p", "--demos", "d", "--library", "l.npz", "--interactive"]
    nested, alias = parser.parse_args(["learn", "plan"] + tail), parser.parse_args(["learn-plan"] + tail)
    assert nested.func is alias.func and nested.label == alias.label == "p" and nested.interactive
    # the real CLI always has the alias
    args = build_parser().parse_args(["learn-plan"] + tail[:-1])
    assert args.library.name == "l.npz" and not args.interactive


def test_terminal_validator_accepts_and_takes_keyframes():
    props = [Proposal(3, np.array([10, 20]), 0.2, "motion_variables"),
             Proposal(4, np.array([12, 25]), 0.3, "motion_variables")]
    answers = iter(["n", "y"])
    lines = []
    v = terminal_validator(ask=lambda prompt: next(answers), out=lines.append)(props)
    assert v == Verdict(accepted=[4])
    assert "trial 3: keyframes [10, 20]" in lines[1]
    answers = iter(["n", "", "1 2 3", "x", "11, 21"])
    v = terminal_validator(ask=lambda prompt: next(answers), out=lines.append)(props)
    assert v.keyframes == {3: [11, 21]}
    assert "expected 2 keyframes, got 3" in lines[-2] and "must be integers" in lines[-1]
    answers = iter(["n", "n", ""])
    assert terminal_validator(ask=lambda prompt: next(answers), out=lines.append)(props) is None
