"""`pft bench plan-recognition`: online plan recognition (thesis sec. 8.1.3) on the plans of Table 7.4.

Protocol. Every activity of :mod:`pft.datasets.plans2d` is learned from
stand-alone demonstrations, then every plan with :func:`pft.plan.learn_plan`
from keyframed training trials (its gamma durations come from their
segments). Test trials are generated with other seeds than any training data,
each in a new random environment, and fed sample by sample from their first
state. Truth: the generator's own activity boundaries.

Split. With ``--seed S``: activity demonstrations from seeds S + 100 + i (their
pre-learning environments S + 200 + i), plan training trials from S + 300 + j
(environments S + 400 + j), test trials from S + 10000 + j, for activity i and
plan j. The constants of :mod:`pft.plan.online` and :mod:`pft.plan._hsmm` (beam,
the start-conditioned tube) were chosen on the runs of seeds 5 and 6
(test seeds 10005–10007), the durations at the tube's displacement, the paced
tubes, the jump spread, the tempo prior, the priced end and the shared floor's
quantile (:mod:`pft.plan.shared_floor`) on seeds 5, 6 and 7 (25 trials per plan
each, test seeds 10005–10008): those are the validation split, never the default
run's test trials (10000, 10001).

Methods, in the same run on the same trials:

- ``pft``: :class:`pft.plan.online.PlanRecognizer`, gamma durations;
- ``hmm_geometric``: the same states and observations with a standard HMM's
  geometric (memoryless) durations of the same means;
- ``restart``: the activity recognizer (:class:`pft.recognize.Recognizer` over
  the plans' activities) restarted, with tubes generated from the observed
  state, at every detected rest (the effector slower than :data:`REST_FRACTION`
  of the activities' median tube speed after it was faster than twice that);
  its plan is the one whose activities hold most of the samples' labels so far;
- ``oracle``: an estimate of the ceiling, not a recognizer (:mod:`benchmarks.plan_oracle`): k-NN
  against fresh trials of every plan drawn by the generator in the test's own scene, causal; its
  ``t_update_s`` is per sample of that offline labelling, and its ``activity_accuracy_given_plan``
  the same oracle given only the true plan's fresh trials.

Figures per method: ``activity_accuracy`` (fraction of all test samples whose
current activity is the true one), ``plan_accuracy`` at 25, 50 and 100 % of each
trial (fraction of trials whose most probable plan is the true one),
``transition_delay_s`` (per true boundary, seconds between the first sample of
the next activity and the first sample since the previous boundary at which
the true plan is the most probable one and that activity its current one,
absolute: early reports count; the same label reported under another plan is
that plan's activity, not this transition), ``t_update_s`` (mean seconds of one
update, wall clock, this process).

Where the errors are (``errors`` in the JSON, per method, fractions of all test samples):
``activity_accuracy_given_plan`` (the true plan's current activity is the true one: what is left
once the plan is known), ``wrong_under_wrong_plan`` (a wrong activity while the most probable plan is
not the true one) and
``wrong_while_still`` (a wrong activity while the effector moved slower since the previous sample
than the speed at which ``restart`` counts it as moving, twice its rest speed: the pauses and slow
ends at a boundary, where positions cannot tell one activity's end from the next one's start),
and ``transition_delay_any_plan_s`` (the delay counting the next activity's label under any plan:
``box_to_bin`` is the second activity of one plan and the third of the other, so while the plans
are still confused at the start of a carry, a report of the other plan's ``box_to_bin`` counts as
an early report by seconds).

Cost (``cost`` in the JSON): seconds per update of one recognizer over three plans
of five activities (``box_bin_ball_x`` and two copies of it under other labels: 15
activity slots, as three distinct plans of five would have) on the test trials of
that plan, each followed by its last pose held for three times its length;
``t_update_s`` the mean, ``p99_s`` the 99th percentile, and ``late_over_early`` the
mean of the held tail's last quarter over that of the trials' first quarter
(flat: about 1).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.report import Report, Table

N_ACTIVITY_DEMOS, N_ENVS = 20, 30
N_TRAIN, N_TEST = 30, 25
QUICK = dict(n_activity_demos=8, n_envs=10, n_train=12, n_test=4)
REST_FRACTION = 0.15
METHODS = ("pft", "hmm_geometric", "restart", "oracle")
ORACLE_SEED = 20_000   # the oracle's fresh trials: seed + ORACLE_SEED
COST_PLAN, COST_COPIES = "box_bin_ball_x", 3
FRACTIONS = (25, 50, 100)


def train(seed: int, *, n_activity_demos: int, n_envs: int, n_train: int):
    """The library: every activity, then every plan from ``n_train`` keyframed trials."""
    from pft import TaskLibrary
    from pft.datasets.plans2d import ACTIVITIES, PLANS, generate_activity, generate_plan
    from pft.plan import learn_plan

    lib = TaskLibrary()
    for i, a in enumerate(ACTIVITIES):
        lib.learn_activity(a, generate_activity(a, n_activity_demos, rng=seed + 100 + i), n_envs=n_envs,
                           rng=seed + 200 + i)
    for j, plan in enumerate(PLANS):
        trials = generate_plan(plan, n_train, n_keyed=n_train, rng=seed + 300 + j)
        learn_plan(lib, plan, [t.traj for t in trials], n_envs=n_envs, rng=seed + 400 + j)
    return lib


def _run_hsmm(lib, trial, kind: str) -> tuple[list[str], list[str], float, list[str]]:
    """Per sample the best plan's current activity and the best plan, seconds per update, and the
    true plan's current activity (what the activity would be were the plan known)."""
    from pft.plan.online import PlanRecognizer

    states = list(trial.traj.states())
    rec = PlanRecognizer(lib, states[0], durations=kind)
    acts, plans, given, spent = [], [], [], 0.0
    for s in states:
        t0 = time.perf_counter()
        r = rec.update(s)
        spent += time.perf_counter() - t0
        plans.append(r.best)
        acts.append(r.plans[r.best].current if r.best in r.plans else r.best)
        given.append(r.plans[trial.plan].current)
    return acts, plans, spent / len(states), given


def _run_oracle(trial, rng: np.random.Generator) -> tuple[list[str], list[str], float, list[str]]:
    """As :func:`_run_hsmm` for :mod:`benchmarks.plan_oracle` (an estimate of the ceiling; its seconds
    are per sample of its offline labelling, not of an online update)."""
    from benchmarks.plan_oracle import ORACLE_TRIALS, oracle_labels, references

    t0 = time.perf_counter()
    refs = references(trial, ORACLE_TRIALS, rng)
    acts, plans = oracle_labels(trial, refs)
    spent = (time.perf_counter() - t0) / trial.traj.n_steps
    given, _ = oracle_labels(trial, [r for r in refs if r[0] == trial.plan])
    return acts, plans, spent, given


def _rest_speed(lib) -> float:
    tubes = [t for e in lib.activities() for t in e.tubes]
    return REST_FRACTION * float(np.median([np.median(np.linalg.norm(np.diff(t.positions, axis=0), axis=1)
                                                      / np.maximum(np.diff(t.time_mean), 1e-9)) for t in tubes]))


def _run_restart(lib, trial, rest: float) -> tuple[list[str], list[str], float, list[str]]:
    """As :func:`_run_hsmm`; its activities do not depend on its plan, so the last list is the first."""
    from pft.datasets.plans2d import PLANS
    from pft.recognize import Recognizer

    labels = sorted({a for p in PLANS for a in PLANS[p]})
    states = list(trial.traj.states())
    rec = Recognizer(lib, states[0], labels=labels)
    acts, plans, spent, moving = [], [], 0.0, False
    counts = {p: 0 for p in PLANS}
    prev = None
    for s in states:
        t0 = time.perf_counter()
        if prev is not None:
            speed = float(np.linalg.norm(s.P[0] - prev.P[0]) / max(s.t - prev.t, 1e-9))
            if moving and speed < rest:
                rec.reset(s)
                moving = False
            moving = moving or speed > 2.0 * rest
        r = rec.update(s)
        for p in PLANS:
            counts[p] += r.best in PLANS[p]
        spent += time.perf_counter() - t0
        acts.append(r.best)
        plans.append(max(counts, key=counts.get))
        prev = s
    return acts, plans, spent / len(states), acts


def _delays(acts: list[str], truth: np.ndarray, sequence: tuple[str, ...], t: np.ndarray,
            plans: list[str] | None = None, plan: str | None = None) -> list[float]:
    """Seconds from each true boundary to the first report, since the previous boundary, of the next
    activity (absolute); with ``plans`` only a report under the true ``plan`` counts."""
    out, begin = [], 0
    for i, k in enumerate(truth):
        start = int(k)   # a keyframe is the next activity's first sample (pft.plan.step_labels)
        hit = next((j for j in range(begin, len(acts)) if acts[j] == sequence[i + 1]
                    and (plans is None or plans[j] == plan)), None)
        out.append(abs(float(t[hit] - t[start])) if hit is not None else float(t[-1] - t[start]))
        begin = start
    return out


def _still(trial, rest: float) -> np.ndarray:
    """Per sample (n_steps,) bool: the effector slower than ``2 · rest`` since the previous sample
    (``restart``'s speed of a moving effector)."""
    P, t = trial.traj.P[:, 0], trial.traj.t
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
    return np.concatenate([[True], speed < 2.0 * rest])


def evaluate(lib, trials, method: str, rest: float, seed: int = 0) -> tuple[dict, dict]:
    """The JSON fields of ``method`` over ``trials`` (:class:`pft.datasets.plans2d.PlanTrial`), and where
    its activity errors are (the ``errors`` fields, see the module docstring); ``seed`` + :data:`ORACLE_SEED`
    seeds the oracle's fresh trials."""
    from pft.datasets.plans2d import PLANS
    from pft.plan import step_labels

    right, total, delays, any_plan, times = 0, 0, [], [], []
    plan_ok = {f: [] for f in FRACTIONS}
    count = dict(given=0, wrong_plan=0, still=0)
    rng = np.random.default_rng(seed + ORACLE_SEED)
    for trial in trials:
        if method == "oracle":
            acts, plans, dt, given = _run_oracle(trial, rng)
        elif method == "restart":
            acts, plans, dt, given = _run_restart(lib, trial, rest)
        else:
            acts, plans, dt, given = _run_hsmm(lib, trial, "gamma" if method == "pft" else "geometric")
        seq = PLANS[trial.plan]
        truth = np.array([seq[i] for i in step_labels(trial.truth, trial.traj.n_steps)])
        ok = np.array(acts) == truth
        right += int(ok.sum())
        total += len(truth)
        count["given"] += int((np.array(given) == truth).sum())
        count["wrong_plan"] += int((~ok & (np.array(plans) != trial.plan)).sum())
        count["still"] += int((~ok & _still(trial, rest)).sum())
        for f in FRACTIONS:
            plan_ok[f].append(plans[max(int(np.ceil(f / 100 * len(plans))) - 1, 0)] == trial.plan)
        delays += _delays(acts, trial.truth, seq, trial.traj.t, plans, trial.plan)
        any_plan += _delays(acts, trial.truth, seq, trial.traj.t)
        times.append(dt)
    result = {"activity_accuracy": right / total,
              "plan_accuracy": {str(f): float(np.mean(v)) for f, v in plan_ok.items()},
              "transition_delay_s": {"median": float(np.median(delays)), "p90": float(np.quantile(delays, 0.9))},
              "t_update_s": float(np.mean(times))}
    errors = {"activity_accuracy_given_plan": count["given"] / total,
              "wrong_under_wrong_plan": count["wrong_plan"] / total, "wrong_while_still": count["still"] / total,
              "transition_delay_any_plan_s": {"median": float(np.median(any_plan)),
                                              "p90": float(np.quantile(any_plan, 0.9))}}
    return result, errors


def _three_plans(lib):
    """``lib`` with :data:`COST_PLAN` under two more labels, and the three labels."""
    import dataclasses

    from pft import TaskLibrary

    labels = [COST_PLAN] + [f"{COST_PLAN}_{k}" for k in range(2, COST_COPIES + 1)]
    copies = [dataclasses.replace(lib[COST_PLAN], label=lb) for lb in labels[1:]]
    return TaskLibrary(list(lib) + copies), labels


def cost(lib, trials) -> dict:
    """The ``cost`` JSON fields on the test ``trials`` of :data:`COST_PLAN` (see the module docstring)."""
    from pft.plan.online import PlanRecognizer
    from pft.trajectory import Trajectory

    big, labels = _three_plans(lib)
    early, late, spent = [], [], []
    for trial in trials:
        traj = trial.traj
        n = traj.n_steps
        P = np.concatenate([traj.P, np.repeat(traj.P[-1:], 3 * n, axis=0)])
        long = Trajectory.from_arrays(np.arange(len(P)) * float(traj.t[1] - traj.t[0]), P, names=traj.names)
        states = list(long.states())
        rec = PlanRecognizer(big, states[0], plans=labels)
        times = np.empty(len(states))
        for i, st in enumerate(states):
            t0 = time.perf_counter()
            rec.update(st)
            times[i] = time.perf_counter() - t0
        spent.append(times[1:])   # the first update allocates the beam
        early.append(times[1:n // 4 + 1])
        late.append(times[-len(P) // 4:])
    allt = np.concatenate(spent)
    return {"plans": len(labels), "activities_per_plan": len(lib[COST_PLAN].subtasks),
            "t_update_s": float(allt.mean()), "p99_s": float(np.quantile(allt, 0.99)),
            "late_over_early": float(np.concatenate(late).mean() / np.concatenate(early).mean())}


def run(args: argparse.Namespace) -> Report:
    from pft.datasets.plans2d import PLANS, generate_plan

    size = QUICK if args.quick else dict(n_activity_demos=N_ACTIVITY_DEMOS, n_envs=N_ENVS, n_train=N_TRAIN,
                                          n_test=N_TEST)
    lib = train(args.seed, n_activity_demos=size["n_activity_demos"], n_envs=size["n_envs"],
                n_train=size["n_train"])
    # test seeds far from every training seed
    trials = [t for j, p in enumerate(PLANS) for t in generate_plan(p, size["n_test"], n_keyed=0,
                                                                     rng=args.seed + 10_000 + j)]
    rest = _rest_speed(lib)
    evaluated = {m: evaluate(lib, trials, m, rest, args.seed) for m in METHODS}
    results = {m: r for m, (r, _) in evaluated.items()}
    errors = {m: e for m, (_, e) in evaluated.items()}
    spend = cost(lib, [t for t in trials if t.plan == COST_PLAN])
    table = Table("Online plan recognition, plans of Table 7.4 (plans2d)",
                  ["method", "activity acc", "plan acc 25%", "plan acc 50%", "plan acc 100%", "delay median s",
                   "delay p90 s", "update s"])
    for m, r in results.items():
        table.add(m, r["activity_accuracy"], *[r["plan_accuracy"][str(f)] for f in FRACTIONS],
                  r["transition_delay_s"]["median"], r["transition_delay_s"]["p90"], r["t_update_s"])
    costs = Table(f"Cost per update, {spend['plans']} plans of {spend['activities_per_plan']} activities",
                  ["update mean s", "update p99 s", "late / early"])
    costs.add(spend["t_update_s"], spend["p99_s"], spend["late_over_early"])
    where = Table("Where the activity errors are (fractions of all test samples)",
                  ["method", "acc given the true plan", "wrong under a wrong plan", "wrong while still"])
    for m, e in errors.items():
        where.add(m, e["activity_accuracy_given_plan"], e["wrong_under_wrong_plan"], e["wrong_while_still"])
    n_act = {p: len(s) for p, s in PLANS.items()}
    notes = [f"{len(trials)} test trials ({size['n_test']} per plan, seeds {args.seed + 10_000}+), plans trained on "
             f"{size['n_train']} keyframed trials each (seeds {args.seed + 300}+), activities on demonstrations "
             f"of seeds {args.seed + 100}+; activities per plan {n_act}; world3d has no plans yet.",
             "Constants chosen on the runs of --seed 5, 6 and 7 (test seeds 10005-10008), not on these test trials.",
             "oracle: an estimate of the ceiling (k-NN over fresh trials of every plan in each test's own scene, "
             "benchmarks/plan_oracle.py), not a recognizer; its update time is offline labelling per sample."]
    return Report("plan-recognition", {"results": results, "errors": errors, "cost": spend}, [table, where, costs],
                  notes)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan-recognition", help="online plan recognition: gamma durations vs geometric, restart")
    p.add_argument("--seed", type=int, default=0, help="seed of the training data; tests use seed + 10000 (default 0)")
    p.set_defaults(bench=run)
