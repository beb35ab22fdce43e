"""The open-set test's channel groups (pft.channel_evidence, pft.open_set's channel bars)."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from pft import Recognizer, TaskLibrary, channel_evidence, channels
from pft.datasets import world3d
from pft.library import UNKNOWN
from pft.open_set import Calibration, fit


@pytest.fixture(scope="module")
def twins():
    """reach and grasp differ in the gripper only (grasp closes it on the cup at the end)."""
    entries = {m: TaskLibrary().learn_activity(m, world3d.generate(m, 8, rng=40 + i), n_envs=5, rng=0)
               for i, m in enumerate(("reach", "grasp"))}
    tests = {m: world3d.generate(m, 3, rng=60 + i) for i, m in enumerate(("reach", "grasp"))}
    return entries, tests


def _last(library, traj):
    return list(Recognizer(library, traj.initial_state(), rule="pft").run(traj))[-1]


def test_a_grasp_is_unknown_to_a_library_of_reach_alone(twins):
    entries, tests = twins
    library = TaskLibrary([entries["reach"]])
    for traj in tests["grasp"]:
        assert _last(library, traj).best == UNKNOWN
    for traj in tests["reach"]:
        assert _last(library, traj).best == "reach"


def test_without_its_channel_bars_the_reach_tube_takes_the_grasp(twins):
    entries, tests = twins
    reach = entries["reach"]
    bare = dataclasses.replace(reach, calibration=Calibration(reach.calibration.thresholds))
    labels = [_last(TaskLibrary([bare]), traj).best for traj in tests["grasp"]]
    assert "reach" in labels   # the summed score alone dilutes the gripper's mismatch


def test_both_twins_known_when_the_library_holds_both(twins):
    entries, tests = twins
    library = TaskLibrary(list(entries.values()))
    for motion, trajs in tests.items():
        for traj in trajs:
            assert _last(library, traj).best == motion


def test_group_evidence_is_the_marginal_log_density(twins):
    entries, tests = twins
    traj = tests["grasp"][0]
    rec = Recognizer(TaskLibrary(list(entries.values())), traj.initial_state(), rule="thesis")
    tubes = list(rec.tubes.values())
    ev = channel_evidence.evidence(tubes)
    assert ev.names == ("position", "velocity", "orientation", "D:gripper")
    states = list(traj.states())
    for state in states[: len(states) - 5]:
        rec.update(state)
    step = np.array([t.n_steps - 3 for t in tubes], dtype=np.int64)
    out = np.empty((len(tubes), len(ev.names)))
    channel_evidence.local(ev.index, ev.size, ev.discrete, ev.prec, ev.norm, ev.quaternion, ev.k, rec._stack.mean,
                           rec._stack.d_logp, rec._episode.x, rec._episode.slots, step, out)
    x = rec._episode.x + rec._stack.origin
    for t, tube in enumerate(tubes):
        n = step[t]
        for g, (name, ch) in enumerate(channel_evidence.channel_groups(tube)):
            if name.startswith("D:"):
                value = states[len(states) - 6].D["gripper"]
                seen = list(tube.discrete[ch].values)
                column = seen.index(value) if value in seen else len(seen)   # the last column: "other"
                weight = channels.evidence_weight(tube)   # as it enters the log density
                assert out[t, g] == pytest.approx(weight * tube.discrete[ch].log_prob[n, column])
                continue
            obs = x[ch].copy()
            if name == "orientation" and obs @ tube.mean[n, ch] < 0:   # q and −q: the same rotation
                obs = -obs
            want = multivariate_normal(tube.mean[n, ch], tube.cov[n][np.ix_(ch, ch)]).logpdf(obs)
            assert out[t, g] == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_smoothing_restarts_at_an_episodes_first_sample():
    state, last = np.array([5.0]), np.zeros(1)
    channel_evidence.smooth(np.array([1.0]), state, 0.0, last, 0.25)
    assert state[0] == 1.0
    channel_evidence.smooth(np.array([3.0]), state, 0.25, last, 0.25)
    assert state[0] == pytest.approx(1.0 + (1.0 - np.exp(-1.0)) * 2.0)


def test_channel_bars_are_a_low_quantile_of_each_runs_lowest_evidence_less_a_margin():
    n_star = [np.arange(10)] * 3
    scores = [np.zeros(10)] * 3
    evidence = [{"position": np.full(10, v)} for v in (-1.0, -2.0, -6.0)]
    evidence[0]["position"][7] = -9.0   # one run's low sample in the last of 5 bins
    cal = fit(n_star, [10, 10, 10], scores, evidence, n_bins=5, channel_margin=2.0, channel_quantile=0.5)
    np.testing.assert_allclose(cal.channels["position"], [-4.0, -4.0, -4.0, -4.0, -8.0])


def test_channel_bars_survive_to_dict_and_bad_ones_are_rejected():
    cal = Calibration(np.zeros(3), {"D:gripper": np.array([-1.0, -2.0, -3.0])})
    back = Calibration.from_dict(cal.to_dict())
    np.testing.assert_array_equal(back.channels["D:gripper"], [-1.0, -2.0, -3.0])
    assert Calibration.from_dict({"thresholds": [0.0]}).channels == {}   # a file written before channel bars
    with pytest.raises(ValueError, match="channels"):
        Calibration(np.zeros(3), {"position": np.array([np.inf, 0.0, 0.0])})


def _reference_unknown(rec, state, smoothed, last, rest_cell=True):
    """ll_unknown of the calibrated rule after ``rec`` took ``state``, from pft.open_set's and
    pft.channel_evidence's functions called one by one (the compiled step runs them in one call); the
    rest cells applied with ``rest_cell``."""
    import pft.open_set as open_set
    res = rec.update(state)
    stack, ep, tubes = rec._stack, rec._episode, list(rec.tubes.values())
    T = len(tubes)
    score, step = np.empty(T), np.empty(T, dtype=np.int64)
    open_set.best_cells(rec.columns, open_set.log_progress(stack.lengths), res.n_star, score, step)
    if rest_cell:
        open_set.rest_cells(rec.columns, stack.lengths, res.n_star, ep.motion, stack.n_dims, stack.rest_speed,
                            stack.rest_from, score, step)
    ev = channel_evidence.evidence(tubes)
    value = np.empty((T, len(ev.names)))
    channel_evidence.local(ev.index, ev.size, ev.discrete, ev.prec, ev.norm, ev.quaternion, ev.k, stack.mean,
                           stack.d_logp, ep.x, ep.slots, step, value)
    channel_evidence.smooth(value, smoothed, res.t, last, open_set.TIME_CONSTANT)
    cals = rec._calibrations
    table = open_set._table(rec.tau, cals, stack.log_count)
    n_bins = table.shape[1]
    b = np.minimum(((step + 1) * n_bins) // stack.lengths, n_bins - 1)
    margins = [min(score[i] - table[i, b[i]], *(smoothed[i, g] - np.interp(
        (b[i] + 0.5) / n_bins, (np.arange(len(cals[i].channels[n])) + 0.5) / len(cals[i].channels[n]),
        cals[i].channels[n]) for g, n in enumerate(ev.names))) for i in range(T)]
    return res, float(np.max(res.ll) - max(margins))


def test_the_compiled_rule_is_the_rule_of_its_parts(twins):
    entries, tests = twins
    library = TaskLibrary(list(entries.values()))
    checked = 0
    for traj in (tests["grasp"][0], tests["reach"][0]):
        rec = Recognizer(library, traj.initial_state(), rule="pft")
        smoothed, last = np.zeros((len(rec.labels), 4)), np.zeros(1)
        for state in traj.states():
            res, want = _reference_unknown(rec, state, smoothed, last)
            assert res.unknown == pytest.approx(want, abs=1e-9)
            checked += 1
    assert checked > 100


def test_the_compiled_rule_leaves_the_rest_cells_out_when_the_constant_says_so(twins, monkeypatch):
    import pft.open_set as open_set
    entries, tests = twins
    library = TaskLibrary(list(entries.values()))
    traj = tests["reach"][0]
    apart = []
    for rest_cell in (True, False):
        monkeypatch.setattr(open_set, "REST_CELL", rest_cell)
        rec = Recognizer(library, traj.initial_state(), rule="pft")
        smoothed, last, got = np.zeros((len(rec.labels), 4)), np.zeros(1), []
        for state in traj.states():
            res, want = _reference_unknown(rec, state, smoothed, last, rest_cell=rest_cell)
            assert res.unknown == pytest.approx(want, abs=1e-9)
            got.append(res.unknown)
        apart.append(np.array(got))
    assert not np.allclose(apart[0], apart[1])   # the reach ends at rest: the rest cell moves its score
