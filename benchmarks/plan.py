"""`pft bench plan-segmentation`: auto-segmentation of plan trials, thesis Table 7.4 (sec. 7.2.1).

Protocol. For each plan of the 2-D plan world (:mod:`pft.datasets.plans2d`)
50 trials are generated, the first 3 keyframed. The library knows
``reach_box`` and ``box_to_bin`` beforehand (learned from stand-alone
demonstrations, as in the thesis); the activity sequence is voted from the
keyframe trials (unknown segments allowed), the unknown activities are
learned from the keyframe segments (the first round of Alg. 6.1), and every
one of the 47 other trials is auto-segmented twice: by motion variables
alone (Alg. 6.4–6.5; keyframes without a variable stay at their
proportional place) and by recognition optimization alone (Alg. 6.6 on
every keyframe, from the proportional start).

Figures per plan and method: mean and std of the time of segmenting one
trial (seconds of CPU time of this process, ``time.process_time``, so that
other load on a shared machine does not count; the proportional start
included), mean and std of the
error rate (fraction of samples with the wrong activity label against the
ground truth), and whether the voted sequence equals the truth (known
activities by label, new ones as "unknown"). Thesis (MATLAB, Core i7):
motion variables 6.0 % / 5.1 % error in 1.8 / 1.3 ms; recognition
optimization 10.2 % / 25.7 % in 25.6 / 24.6 s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.report import Report, Table

N_TRIALS = 50
N_KEYED = 3
N_LIBRARY_DEMOS = 20
N_LIBRARY_ENVS = 30
QUICK_TRIALS = 10
QUICK_OPTIMIZED = 4
KNOWN = ("reach_box", "box_to_bin")
METHODS = ("motion_variables", "recognition_optimization")


def _library(seed: int):
    from pft import TaskLibrary
    from pft.datasets.plans2d import generate_activity

    lib = TaskLibrary()
    for i, a in enumerate(KNOWN):
        lib.learn_activity(a, generate_activity(a, N_LIBRARY_DEMOS, rng=seed + 100 + i), n_envs=N_LIBRARY_ENVS,
                           rng=seed)
    return lib


def run_plan(plan: str, *, n_trials: int, n_optimized: int, seed: int) -> dict:
    """Segment ``plan``'s trials both ways; returns the JSON fields of both methods plus the sequences."""
    from pft.datasets.plans2d import PLANS, generate_plan
    from pft.library import UNKNOWN
    from pft.plan import auto_segment, learn_unknown_activities, segmentation_error, split, vote_sequence
    from pft.plan.learn import LOOP_ENVIRONMENTS, default_new_label

    lib = _library(seed)
    trials = generate_plan(plan, n_trials, n_keyed=N_KEYED, rng=seed)
    keyed = [t for t in trials if t.keyed]
    vote = vote_sequence(lib, [t.traj for t in keyed])
    truth = tuple(a if a in lib else UNKNOWN for a in PLANS[plan])
    ok = vote.sequence == truth
    segments = [split(t.traj) for t in keyed]
    new = {i: default_new_label(plan)(i, []) for i, q in enumerate(vote.sequence) if q == UNKNOWN}
    provisional, seq = learn_unknown_activities(lib, segments, vote.sequence, new, n_envs=LOOP_ENVIRONMENTS,
                                                rng=seed)
    shape = [(t.truth, t.traj.n_steps) for t in keyed]
    out = {"voted": list(vote.sequence), "truth": list(truth)}
    for method in METHODS:
        todo = [t for t in trials if not t.keyed]
        if method == "recognition_optimization":
            todo = todo[:n_optimized]
        times, errors = [], []
        for t in todo:
            start = time.process_time()
            p = auto_segment(t.traj, seq, provisional, shape, method=method)
            times.append(time.process_time() - start)
            errors.append(segmentation_error(p.keyframes, t.truth, t.traj.n_steps))
        out[method] = {"time_mean_s": float(np.mean(times)), "time_std_s": float(np.std(times)),
                       "error_mean": float(np.mean(errors)), "error_std": float(np.std(errors)),
                       "sequence_ok": bool(ok), "_n": len(todo)}
    return out


def run(args: argparse.Namespace) -> Report:
    from pft.datasets.plans2d import PLANS

    n_trials = QUICK_TRIALS if args.quick else N_TRIALS
    n_optimized = QUICK_OPTIMIZED if args.quick else n_trials
    table = Table("Auto-segmentation of plan trials (thesis Table 7.4)",
                  ["plan", "method", "trials", "time mean s", "time std s", "error mean", "error std", "sequence ok"])
    seq_table = Table("Voted activity sequences", ["plan", "voted", "truth", "match"])
    results = {}
    for plan in PLANS:
        r = run_plan(plan, n_trials=n_trials, n_optimized=n_optimized, seed=args.seed)
        results[plan] = {m: {k: v for k, v in r[m].items() if not k.startswith("_")} for m in METHODS}
        for m in METHODS:
            f = r[m]
            table.add(plan, m, f["_n"], f["time_mean_s"], f["time_std_s"], f["error_mean"], f["error_std"],
                      f["sequence_ok"])
        seq_table.add(plan, " ".join(r["voted"]), " ".join(r["truth"]), r["voted"] == r["truth"])
    notes = [f"{N_TRIALS if not args.quick else n_trials} trials per plan, {N_KEYED} keyframed, seed {args.seed}; "
             "thesis: motion variables 6.0 % / 5.1 % error, 1.8 / 1.3 ms; recognition optimization "
             "10.2 % / 25.7 %, 25.6 / 24.6 s per trial."]
    return Report("plan-segmentation", {"results": results}, [table, seq_table], notes)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan-segmentation", help="plan auto-segmentation: motion variables vs recognition optimization")
    p.add_argument("--seed", type=int, default=0, help="seed of the trials and the library (default 0)")
    p.set_defaults(bench=run)
