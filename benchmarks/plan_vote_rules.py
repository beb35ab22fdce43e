"""Plan voting's "unknown": the constant τ against the activities' calibrated open-set tests.

Protocol (``python -m benchmarks.plan_vote_rules [--seeds N]``). For each seed and
generator noise level, a library learns ``reach_box`` and ``box_to_bin`` from 20
stand-alone demonstrations (as ``pft bench plan-segmentation`` does), and each
plan of the 2-D plan world is voted from its 3 keyframe trials with both rules
(:func:`pft.plan.vote_sequence`, ``rule="constant"`` and ``"calibrated"``). The
figure is the number of votes whose sequence equals the truth (known
activities by label, new ones as "unknown"), and of segments voted right.
"""

from __future__ import annotations

import argparse
import sys

from pft.plan.voting import VOTE_RULES

KNOWN = ("reach_box", "box_to_bin")
NOISES = (1.0, 2.0)


def tally(seeds: int) -> dict[tuple[float, str], list[int]]:
    """``(noise, rule) -> [sequences right, votes, segments right, segments]``."""
    from pft import TaskLibrary
    from pft.datasets.plans2d import PLANS, generate_activity, generate_plan
    from pft.library import UNKNOWN
    from pft.plan import vote_sequence
    out = {(noise, rule): [0, 0, 0, 0] for noise in NOISES for rule in VOTE_RULES}
    for seed in range(seeds):
        lib = TaskLibrary()
        for i, activity in enumerate(KNOWN):
            lib.learn_activity(activity, generate_activity(activity, 20, rng=seed + 100 + i), n_envs=30, rng=seed)
        for noise in NOISES:
            for plan in PLANS:
                keyed = [t.traj for t in generate_plan(plan, 3, n_keyed=3, noise=noise, rng=seed)]
                truth = tuple(a if a in lib else UNKNOWN for a in PLANS[plan])
                for rule in VOTE_RULES:
                    got = vote_sequence(lib, keyed, rule=rule).sequence
                    t = out[(noise, rule)]
                    t[0] += got == truth
                    t[1] += 1
                    t[2] += sum(a == b for a, b in zip(got, truth))
                    t[3] += len(truth)
        print(f"seed {seed}: {out}", file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    args = p.parse_args(argv)
    print("| noise | rule | sequences right | segments right |\n|---|---|---|---|")
    for (noise, rule), (ok, n, seg_ok, seg) in tally(args.seeds).items():
        print(f"| {noise:g} | {rule} | {ok}/{n} | {seg_ok}/{seg} |")


if __name__ == "__main__":
    main()
