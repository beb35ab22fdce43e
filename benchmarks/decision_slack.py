"""The validation protocol that chooses :data:`pft.decision.SLACK`, apart from the benches' test seed.

``collect DIR`` runs ``pft bench static-env``, ``variable-env``, ``wam`` and ``world3d`` with
``--methods pft`` on the validation seeds 1 and 2 (the benches' figures are seed 0) and keeps, per
split, every fold run the decision rule is calibrated on (:func:`pft.decision.fold_runs`) and every
test run (:func:`pft.decision.record` of the recognizer's results), as JSON lines
``DIR/BENCH-sSEED.jsonl``. The benches run unchanged: :func:`_recording` wraps
:func:`pft.decision.calibrate` and :func:`benchmarks.recognition.evaluate` to keep what passes through
them. A run's decision depends on the margin alone, so ``grid DIR`` then scores any slack without
re-running a recognizer: per bench and seed the share of tests decided and the tests decided wrong,
with the margin each split's folds give times the slack (:func:`pft.decision.calibrate`).

Run: ``python -m benchmarks.decision_slack collect DIR`` (about 15 minutes on 2 cores), then
``python -m benchmarks.decision_slack grid DIR`` (writes ``benchmarks/results/decision-slack.{json,md}``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path
from typing import IO, Iterator
from unittest import mock

import numpy as np

from benchmarks.report import Report, Table, emit
from pft import decision

BENCHES = ("static-env", "variable-env", "wam", "world3d")
SEEDS = (1, 2)
SLACKS = (1.5, 2.0, 2.2, 2.4, 2.5, 2.7, 3.0)
Split = tuple[list[decision.Run], list[decision.Run]]   # (fold runs, test runs)


def _write(out: IO[str], kind: str, run: decision.Run) -> None:
    out.write(json.dumps({"kind": kind, "truth": run.truth, "t": run.t.tolist(), "best": list(run.best),
                          "m": [float(x) if np.isfinite(x) else None for x in run.m], "p": run.p.tolist()}) + "\n")


@contextlib.contextmanager
def _recording(out: IO[str]) -> Iterator[None]:
    """While open, every calibration's runs and every pft test run of the benches go to ``out``."""
    import benchmarks.recognition as recognition
    import benchmarks.world3d  # noqa: F401 - it imports evaluate by name: wrapped below with the module's own
    from pft.recognize import Recognizer
    calibrate, evaluate, update = decision.calibrate, recognition.evaluate, Recognizer.update
    results: list = []

    def calibrating(runs, *args, **kwargs):
        out.write(json.dumps({"kind": "split"}) + "\n")
        for run in runs:
            _write(out, "fold", run)
        return calibrate(runs, *args, **kwargs)

    def evaluating(method, factory, tests, tally):
        for motion, trials in tests.items():
            for traj in trials:
                results.clear()
                evaluate(method, factory, {motion: [traj]}, tally)
                _write(out, "test", decision.record(motion, list(results)))

    def updating(self, state):
        results.append(update(self, state))
        return results[-1]
    users = [m for name, m in list(sys.modules.items())
             if name.startswith("benchmarks.") and getattr(m, "evaluate", None) is evaluate]
    with contextlib.ExitStack() as stack:
        stack.enter_context(mock.patch.object(decision, "calibrate", calibrating))
        stack.enter_context(mock.patch.object(Recognizer, "update", updating))
        for module in users:
            stack.enter_context(mock.patch.object(module, "evaluate", evaluating))
        yield


def collect(directory: Path) -> None:
    """Every bench of :data:`BENCHES` on every seed of :data:`SEEDS`, recorded into ``directory``."""
    from pft_cli.main import main
    directory.mkdir(parents=True, exist_ok=True)
    for bench in BENCHES:
        for seed in SEEDS:
            with open(directory / f"{bench}-s{seed}.jsonl", "w") as out, _recording(out), \
                    tempfile.TemporaryDirectory() as scratch:
                main(["bench", bench, "--methods", "pft", "--seed", str(seed), "--out", scratch])


def load(path: Path) -> list[Split]:
    """The splits of one recorded bench run."""
    splits: list[Split] = []
    for line in path.read_text().splitlines():
        d = json.loads(line)
        if d["kind"] == "split":
            splits.append(([], []))
            continue
        m = np.array([-np.inf if x is None else x for x in d["m"]])
        run = decision.Run(d["truth"], np.array(d["t"]), tuple(d["best"]), m, np.array(d["p"]))
        splits[-1][0 if d["kind"] == "fold" else 1].append(run)
    return splits


def decided(splits: list[Split], slack: float) -> tuple[float, int, int]:
    """Share of the test runs decided (%), those decided wrong and the test runs, at ``slack``."""
    n = done = wrong = 0
    for folds, tests in splits:
        rule = decision.calibrate(folds, slack=slack)
        for run in tests:
            label = decision.decide(run, rule).label
            n += 1
            done += label is not None
            wrong += label is not None and label != run.truth
    return 100.0 * done / n, wrong, n


def grid(directory: Path) -> Report:
    """Decided share and wrong decisions of every recorded bench and seed at every slack of :data:`SLACKS`."""
    table = Table("decision rule on the validation seeds: decided % / decided wrong, per slack "
                  "(the margin: the training folds' largest held wrong margin times the slack)",
                  ["bench", "seed", "tests"] + [f"slack {s:g}" for s in SLACKS])
    results: dict = {}
    for bench in BENCHES:
        for seed in SEEDS:
            splits = load(directory / f"{bench}-s{seed}.jsonl")
            cells = {s: decided(splits, s) for s in SLACKS}
            n = next(iter(cells.values()))[2]
            table.add(bench, seed, n, *(f"{d:.1f} / {w}" for d, w, _ in cells.values()))
            results.setdefault(bench, {})[str(seed)] = {f"{s:g}": {"decided_pct": d, "wrong": w, "n": n}
                                                       for s, (d, w, n) in cells.items()}
    notes = ["Runs of the defaults of pft.progress_prior and pft.tube (the band behind the DTW column's open end, "
             "the velocity floor at the sensor noise, 'still there' at a rest); the recognizer before them (monotone "
             "band, no floor) with slack 1.5 decided 51.4 / 47.0 % of static-env's seeds 1 / 2 with 0 / 1 wrong, "
             "variable-env 73.3 / 63.3 %, wam 94 / 78 %, world3d 26.8 / 32.9 %, none wrong "
             "(benchmarks/results/wam-findings.md, session 13)."]
    return Report("decision-slack", {"results": results}, [table], notes)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.decision_slack", description=__doc__.split("\n")[0])
    parser.add_argument("step", choices=("collect", "grid"))
    parser.add_argument("directory", type=Path)
    args = parser.parse_args(argv)
    if args.step == "collect":
        collect(args.directory)
        return 0
    report = grid(args.directory)
    emit(report, argparse.Namespace(out=Path("benchmarks") / "results", json=None, quick=False),
         f"python -m benchmarks.decision_slack grid {args.directory}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
