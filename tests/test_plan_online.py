import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from benchmarks import plan_recognition as bench
from pft import TaskLibrary
from pft.datasets.plans2d import PLANS, generate_plan
from pft.library import UNKNOWN
from pft.plan import step_labels
from pft.plan.durations import (KEY, MIN_CV, Duration, fit_duration, fit_durations, from_extra, pooled,
                                survival_tables, to_extra)
from pft.plan.online import PlanRecognizer, plan_activities, plan_durations, pool_prefixes
from pft.plan_tube import activity_tubes
from pft.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def library() -> TaskLibrary:
    return bench.train(0, n_activity_demos=8, n_envs=8, n_train=12)


def _run(rec: PlanRecognizer, traj: Trajectory) -> list:
    return [rec.update(s) for s in traj.states()]


def test_gamma_fit_recovers_the_distribution():
    x = stats.gamma.rvs(20.0, scale=0.2, size=400, random_state=1)
    d = fit_duration(x)
    assert d.mean == pytest.approx(4.0, rel=0.05)
    assert d.shape == pytest.approx(20.0, rel=0.3)


def test_few_trials_fit_by_moments_with_a_spread():
    d = fit_duration([3.0])
    assert d.mean == pytest.approx(3.0)
    assert np.sqrt(d.shape) * d.scale / d.mean == pytest.approx(MIN_CV)   # std / mean
    assert fit_duration([2.0, 2.5]).mean == pytest.approx(2.25)
    with pytest.raises(ValueError, match="durations"):
        fit_duration([])
    with pytest.raises(ValueError, match="durations"):
        fit_duration([1.0, np.nan])


def test_durations_json_round_trip_and_errors():
    ds = (Duration(4.0, 0.5), Duration(9.0, 0.3))
    assert from_extra({KEY: json.loads(json.dumps(to_extra(ds)))}, 2, "plan") == ds
    with pytest.raises(ValueError, match="plan 'p'.*no activity durations"):
        from_extra({}, 2, "plan 'p'")
    with pytest.raises(ValueError, match="must list 2"):
        from_extra({KEY: to_extra(ds[:1])}, 2, "plan")
    with pytest.raises(ValueError, match="shape"):
        Duration(-1.0, 1.0)


def test_survival_tables_match_scipy():
    d = Duration(16.0, 0.25)
    log_sf, remaining, upper = survival_tables([d], "gamma", 0.1)
    ages = np.arange(log_sf.shape[1]) * 0.1
    assert np.allclose(log_sf[0], stats.gamma.logsf(ages, 16.0, scale=0.25))
    assert remaining[0, 0] == pytest.approx(d.mean)
    assert upper[0] > stats.gamma.ppf(0.999, 16.0, scale=0.25)
    geo, rem_geo, _ = survival_tables([d], "geometric", 0.1)
    assert np.allclose(geo[0], -np.arange(geo.shape[1]) * 0.1 / d.mean)
    assert np.allclose(rem_geo, d.mean)   # memoryless


def test_learned_plans_carry_durations_through_save_and_load(library, tmp_path):
    for plan, acts in PLANS.items():
        ds = plan_durations(library, plan)
        assert len(ds) == len(acts) and all(2.0 < d.mean < 7.0 for d in ds)
    library.save(tmp_path / "lib.npz")
    loaded = TaskLibrary.load(tmp_path / "lib.npz")
    for plan in PLANS:
        assert plan_durations(loaded, plan) == plan_durations(library, plan)
    segmented = [[Trajectory.from_arrays(np.arange(n) * 0.1, np.zeros((n, 1, 2))) for n in (30, 40)]] * 3
    assert [round(d.mean, 6) for d in fit_durations(segmented)] == [2.9, 3.9]


def test_durations_and_tube_timing_follow_the_environment(library):
    plan = "box_bin_ball_x"
    base = plan_durations(library, plan)
    assert any(d.length_exponent > 0 for d in base)   # the plan's trials move further, longer
    for seed in (5, 6):
        state = next(generate_plan(plan, 1, n_keyed=0, rng=seed)[0].traj.states())
        pairs, ds = plan_activities(library, plan, state)
        assert PlanRecognizer(library, state).durations[plan][1:] == ds[1:]   # reach_box: pooled, both begin so
        for (a, tube), (a0, raw), d, b in zip(pairs, activity_tubes(library, library[plan], state), ds, base):
            assert a == a0 and d == b.at(float(np.linalg.norm(raw.positions[-1] - raw.positions[0])))
            assert tube.duration == pytest.approx(d.mean)
            assert np.allclose(tube.time_std, raw.time_std * d.mean / raw.duration)
            assert np.array_equal(tube.mean, raw.mean)


def test_pool_prefixes_pools_only_shared_beginnings():
    d1, d2, d3 = Duration(25.0, 0.16), Duration(16.0, 0.3), Duration(9.0, 0.5)
    acts = {"p": ("a", "b", "c"), "q": ("a", "b", "d"), "r": ("x", "b")}
    out = pool_prefixes(acts, {"p": (d1, d2, d3), "q": (d2, d1, d3), "r": (d3, d2)}, {"p": 1.0, "q": 3.0, "r": 1.0})
    assert out["p"][0] == out["q"][0] == pooled([d1, d2], [1.0, 3.0])
    assert out["p"][1] == out["q"][1] == pooled([d2, d1], [1.0, 3.0])
    assert (out["p"][2], out["q"][2], out["r"]) == (d3, d3, (d3, d2))   # after parting, or another beginning


def test_plans_are_alike_until_they_part(library):
    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=5)[0]
    states = list(trial.traj.states())
    rec = PlanRecognizer(library, states[0])
    a, b = rec.durations["box_bin_ball_x"], rec.durations["box_x_bin"]
    assert a[0] == b[0] and a[1] != b[1]   # both begin with reach_box
    for s in states[: trial.truth[0] // 2]:
        r = rec.update(s)
    assert r.plans["box_bin_ball_x"].probability == pytest.approx(r.plans["box_x_bin"].probability, rel=1e-9)


def _runs(labels: list[str], min_len: int = 3) -> list[str]:
    """The activity sequence: consecutive labels collapsed, runs shorter than ``min_len`` dropped."""
    out, i = [], 0
    while i < len(labels):
        j = i
        while j < len(labels) and labels[j] == labels[i]:
            j += 1
        if j - i >= min_len and (not out or out[-1] != labels[i]):
            out.append(labels[i])
        i = j
    return out


@pytest.mark.parametrize("plan", sorted(PLANS))
def test_trial_recognized_with_its_activity_sequence(library, plan):
    trial = generate_plan(plan, 1, n_keyed=0, rng=12_345)[0]
    rec = PlanRecognizer(library, next(trial.traj.states()))
    results = _run(rec, trial.traj)
    assert results[-1].best == plan and results[len(results) // 2].best == plan
    belief = [r.plans[plan] for r in results]
    assert _runs([b.current for b in belief]) == list(PLANS[plan])
    truth = step_labels(trial.truth, trial.traj.n_steps)
    right = np.mean([b.current == PLANS[plan][i] for b, i in zip(belief, truth)])
    assert right > 0.8
    for b in belief:
        assert b.activity_probability.sum() == pytest.approx(1.0)
        assert 0.0 <= b.progress <= 1.0 and np.all(b.remaining_s >= 0)
    assert belief[-1].progress > 0.8 and belief[0].progress < 0.2
    assert belief[-1].next is None and belief[0].next == PLANS[plan][1]


def test_the_carries_that_part_after_reach_box_share_their_floor(library):
    # a still hand at the box, before either carry moves, must not favour one of them by its floor
    for rng in range(1, 6):
        trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=rng)[0]
        tubes = PlanRecognizer(library, next(trial.traj.states()))._observer.tubes
        floors = [float(np.linalg.eigvalsh(tubes[f"{p}#1"].cov).min()) for p in ("box_bin_ball_x", "box_x_bin")]
        assert floors[0] == pytest.approx(floors[1], rel=1e-6)


def test_hand_overs_are_not_early_on_average(library):
    # per true boundary, samples from it to the first report of the next activity under the true plan
    offsets = []
    for plan in sorted(PLANS):
        for trial in generate_plan(plan, 4, n_keyed=0, rng=4321):
            rec = PlanRecognizer(library, next(trial.traj.states()))
            current = [r.plans[plan].current for r in _run(rec, trial.traj)]
            begin = 0
            for i, k in enumerate(trial.truth):
                hit = next((j for j in range(begin, len(current)) if current[j] == PLANS[plan][i + 1]), len(current))
                offsets.append(hit - (k + 1))
                begin = k
    assert np.median(offsets) >= -1.0 and np.mean(offsets) >= -2.0   # not handed over before the boundary
    assert np.mean(np.abs(offsets)) <= 3.5


def test_cost_per_sample_is_bounded_however_long_the_plan_runs(library):
    trial = generate_plan("box_bin_ball_x", 1, n_keyed=0, rng=7)[0]
    traj = trial.traj
    n = traj.n_steps
    # the trial, then its last pose held for three times as long
    P = np.concatenate([traj.P, np.repeat(traj.P[-1:], 3 * n, axis=0)])
    t = np.arange(len(P)) * float(traj.t[1] - traj.t[0])
    long = Trajectory.from_arrays(t, P, names=traj.names)
    rec = PlanRecognizer(library, next(long.states()), beam=4)
    n_slots = sum(len(a) for a in rec.activities.values())
    counts = []
    for s in long.states():
        rec.update(s)
        counts.append(rec.n_hypotheses)
        beam = rec._beam
        ages = s.t - beam.rows[..., 0][beam.alive]
        assert np.all(ages <= np.repeat(rec._model.upper, beam.alive.sum(axis=1)) + 1e-9)   # the age bound
    assert max(counts) <= n_slots * 4   # the beam bound
    assert max(counts[-n:]) <= max(counts[:n + 1])   # no growth with elapsed time


def test_non_plan_motion_is_an_unknown_plan(library):
    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=77)[0]
    P = trial.traj.P.copy()
    P[:, 0] = P[0, 0] + (P[0, 0] - P[:, 0]) * np.array([1.0, -1.0])   # the hand's path mirrored
    traj = Trajectory.from_arrays(trial.traj.t, P, names=trial.traj.names)
    results = _run(PlanRecognizer(library, next(traj.states())), traj)
    assert results[-1].best == UNKNOWN and results[-1].unknown > 0.99
    known = _run(PlanRecognizer(library, next(trial.traj.states())), trial.traj)
    assert known[-1].best == "box_x_bin" and known[-1].unknown < 0.01


def test_bad_arguments_name_the_field(library):
    state = next(generate_plan("box_x_bin", 1, n_keyed=0, rng=1)[0].traj.states())
    with pytest.raises(ValueError, match="beam"):
        PlanRecognizer(library, state, beam=0)
    with pytest.raises(ValueError, match="durations"):
        PlanRecognizer(library, state, durations="poisson")
    with pytest.raises(ValueError, match="plans"):
        PlanRecognizer(library, state, plans=["reach_box"])
    with pytest.raises(ValueError, match="no plans"):
        PlanRecognizer(TaskLibrary(library.activities()), state)
    rec = PlanRecognizer(library, state)
    rec.update(state)
    with pytest.raises(ValueError, match="time"):
        rec.update(state)
    with pytest.raises(TypeError, match="state"):
        rec.update({"t": 1.0})


def test_bench_document(monkeypatch, library):
    monkeypatch.setattr(bench, "train", lambda seed, **kw: library)
    monkeypatch.setattr(bench, "QUICK", dict(bench.QUICK, n_test=2))
    report = bench.run(argparse.Namespace(quick=True, seed=0))
    results = report.data["results"]
    assert set(results) == set(bench.METHODS)
    for r in results.values():
        assert set(r) == {"activity_accuracy", "plan_accuracy", "transition_delay_s", "t_update_s"}
        assert set(r["plan_accuracy"]) == {"25", "50", "100"}
        assert set(r["transition_delay_s"]) == {"median", "p90"}
        assert 0.0 <= r["activity_accuracy"] <= 1.0 and r["t_update_s"] > 0
    assert results["pft"]["activity_accuracy"] > 0.8 and results["pft"]["plan_accuracy"]["100"] == 1.0
    errors = report.data["errors"]
    assert set(errors) == set(bench.METHODS)
    for m, e in errors.items():
        assert set(e) == {"activity_accuracy_given_plan", "wrong_under_wrong_plan", "wrong_while_still",
                          "transition_delay_any_plan_s"}
        assert set(e["transition_delay_any_plan_s"]) == {"median", "p90"}
        wrong = 1.0 - results[m]["activity_accuracy"]
        if m != "oracle":   # the oracle's given-plan figure is a second labelling, not its true plan's column
            given = e["activity_accuracy_given_plan"]
            assert given <= results[m]["activity_accuracy"] + e["wrong_under_wrong_plan"] + 1e-12
        assert 0.0 <= e["wrong_under_wrong_plan"] <= wrong + 1e-12 and 0.0 <= e["wrong_while_still"] <= wrong + 1e-12
    cost = report.data["cost"]
    assert (cost["plans"], cost["activities_per_plan"]) == (3, 5)
    assert 0 < cost["t_update_s"] <= cost["p99_s"] and cost["late_over_early"] > 0


def test_a_transition_is_seen_only_under_the_true_plan():
    # box_x_bin: reach_box, box_to_x, box_to_bin; the other plan's box_to_bin is reported from sample 2
    seq = ("reach_box", "box_to_x", "box_to_bin")
    acts = ["reach_box", "reach_box", "box_to_bin", "box_to_bin", "box_to_x", "box_to_x", "box_to_x", "box_to_bin"]
    plans = ["box_x_bin"] * 2 + ["box_bin_ball_x"] * 2 + ["box_x_bin"] * 4
    t = np.arange(len(acts)) * 0.1
    truth = np.array([2, 6])
    assert np.allclose(bench._delays(acts, truth, seq, t, plans, "box_x_bin"), [0.2, 0.1])
    assert np.allclose(bench._delays(acts, truth, seq, t), [0.2, 0.4])   # the other plan's label, 0.4 s early


def test_cli_bench_quick(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "pft_cli.main", "bench", "plan-recognition", "--quick", "--json",
                           str(out), "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(out.read_text())["results"]) == set(bench.METHODS)
