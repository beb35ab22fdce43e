"""The calibrated open-set rule's update cost against the thesis' rule, measured in one process, alternating.

``python -m benchmarks.open_set_speed [--labels 10] [--tube-len 200] [--rounds 40] [--channels]``: two
recognizers over the same :func:`benchmarks.speed.synthetic_tube` tubes, one with ``rule="thesis"``, one with
``rule="pft"`` and a calibration for every task (score and channel-group bars; their values do not change
the work an update does), each fed the same observations. A round resets both, warms them on ``--elapsed`` samples and times their
updates on ``--timed`` more, the two taking each sample in turn (which goes first alternates), so the host's
load falls on both alike; the ratio is of the medians over all rounds' updates.
(``pft bench recognition-speed`` builds its recognizers without calibrations, where both rules are the thesis'.)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.speed import _observations, synthetic_tube


def _recognizer(rule: str, n_labels: int, tube_len: int, channels: bool, seed: int):
    from pft import Recognizer
    from pft.channel_evidence import channel_groups
    from pft.open_set import N_BINS, Calibration
    rng = np.random.default_rng(seed)
    tubes = {f"task{i}": synthetic_tube(tube_len, rng, channels=channels) for i in range(n_labels)}
    names = [name for name, _ in channel_groups(next(iter(tubes.values())))]
    cal = {lb: Calibration(np.full(N_BINS, -50.0), {n: np.full(N_BINS, -60.0) for n in names}) for lb in tubes}
    return Recognizer.from_tubes(tubes, rule=rule, calibrations=cal), next(iter(tubes.values()))


def _round(recs: dict, warm: list, timed: list) -> dict[str, np.ndarray]:
    """Seconds of each of ``timed``'s updates by rule, after a reset and ``warm``: the recognizers take each
    sample in turn, the first of them alternating, so a disturbance of the host falls on both alike."""
    for rec in recs.values():
        rec.reset()
    for s in warm:
        for rec in recs.values():
            rec.update(s)
    out = {rule: np.empty(len(timed)) for rule in recs}
    order = list(recs)
    clock = time.perf_counter
    for i, s in enumerate(timed):
        for rule in (order if i % 2 == 0 else order[::-1]):
            rec = recs[rule]
            t0 = clock()
            rec.update(s)
            out[rule][i] = clock() - t0
    return out


def measure(n_labels: int, tube_len: int, channels: bool, rounds: int, elapsed: int, n_timed: int,
            seed: int = 0) -> dict[str, float]:
    """Median seconds of the thesis' and the calibrated rule's updates over every round, their ratio, and the
    median of the rounds' ratios of medians."""
    built = {rule: _recognizer(rule, n_labels, tube_len, channels, seed) for rule in ("thesis", "pft")}
    recs = {rule: rec for rule, (rec, _) in built.items()}
    obs = list(_observations(built["thesis"][1], elapsed + n_timed, np.random.default_rng(seed + 1)))
    warm, timed = obs[:elapsed], obs[elapsed:]
    _round(recs, warm, timed)   # compiles and warms the caches
    runs = [_round(recs, warm, timed) for _ in range(rounds)]
    a, b = (np.concatenate([r[rule] for r in runs]) for rule in ("thesis", "pft"))
    per_round = [np.median(r["pft"]) / np.median(r["thesis"]) for r in runs]
    return {"thesis_s": float(np.median(a)), "pft_s": float(np.median(b)), "ratio": float(np.median(b) / np.median(a)),
            "round_ratio": float(np.median(per_round))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--labels", type=int, default=10)
    p.add_argument("--tube-len", type=int, default=200)
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--elapsed", type=int, default=200)
    p.add_argument("--timed", type=int, default=200)
    p.add_argument("--channels", action="store_true", help="velocity, a continuous and a discrete channel too")
    args = p.parse_args(argv)
    got = measure(args.labels, args.tube_len, args.channels, args.rounds, args.elapsed, args.timed)
    print(f"{args.labels} labels x {args.tube_len} steps{' with channels' if args.channels else ''}: "
          f"thesis {got['thesis_s'] * 1e6:.2f} us, pft {got['pft_s'] * 1e6:.2f} us, ratio {got['ratio']:.3f} "
          f"(median of the rounds' ratios {got['round_ratio']:.3f})")


if __name__ == "__main__":
    main()
