"""The online recognizer: equal to a from-scratch DTW + likelihood at every step, constant cost, API."""

from __future__ import annotations

import numpy as np
import pytest

from scipy.spatial.distance import pdist
from scipy.stats import norm

from pft import FlowTube, Recognizer, State, TaskLibrary, Trajectory, _kernels
from pft.channels import DiscreteChannel
from pft.dtw import accumulate, backtrack
from pft.geometry import axis_angle, qmul
from pft import progress_prior
from pft.tube import layout


def _tube(rng, n, orientation, velocity=False, channels=False):
    """A random tube; with ``channels`` one continuous ("force") and one discrete ("grip") channel."""
    pos = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    chans = [pos]
    if velocity:
        chans.append(rng.normal(0, 0.5, (n, 3)))
    if orientation:
        chans.append(qmul(axis_angle(rng.normal(size=3), 0.05 * np.arange(n)), np.array([1.0, 0, 0, 0])))
    discrete = ()
    if channels:
        chans.append(rng.normal(0, 1.0, (n, 1)))
        values = np.sort(rng.choice(3, size=int(rng.integers(1, 3)), replace=False))
        log_prob = np.log(rng.dirichlet(np.ones(len(values) + 1), n))
        discrete = (DiscreteChannel.checked("grip", values, log_prob, n),)
    mean = np.hstack(chans)
    d = mean.shape[1]
    A = rng.normal(0, 0.1, (n, d, d))
    cov = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(d)
    t = np.arange(n) * 0.1 + rng.uniform(0, 0.05, n).cumsum()
    return FlowTube.from_moments(mean, cov, t, rng.uniform(0.05, 0.5, n), n_dims=3, has_orientation=orientation,
                                 has_velocity=velocity, continuous=("force",) if channels else (), discrete=discrete)


def _scored_covariance(tube, tubes, spread):
    """The covariances (N, d, d) the recognizer scores ``tube`` of ``tubes`` with: a velocity tube's
    positions widened by ``spread`` of the tubes' mean extent (the largest distance between two of a
    tube's mean positions)."""
    cov = tube.cov.copy()
    if tube.has_velocity:
        extent = np.mean([pdist(t.mean[:, :3]).max() for t in tubes.values()])
        cov[:, :3, :3] += np.eye(3) * (spread * extent) ** 2
    return cov


def _local(tube, obs, grips, inv, log_norm):
    """Distance (N, j) and log density (N, j) of observations ``obs (j, d)`` with discrete values
    ``grips (j,)`` at every tube step with the inverse covariances ``inv (N, d, d)`` and log
    normalizers ``log_norm (N,)``, written out from the definitions."""
    delta = obs[None, :, :] - tube.mean[:, None, :]          # (N, j, d)
    if tube.has_orientation:
        q = slice(layout(3, tube.has_velocity, False)[1], layout(3, tube.has_velocity, False)[1] + 4)
        flip = np.sum(obs[None, :, q] * tube.mean[:, None, q], axis=2) < 0
        delta[..., q] = np.where(flip[..., None], -obs[None, :, q], obs[None, :, q]) - tube.mean[:, None, q]
    c0 = tube.n_channels - len(tube.continuous)
    c2 = np.sum(delta[..., :c0] ** 2, axis=2) + np.sum((delta[..., c0:] * tube.channel_scale) ** 2, axis=2)
    g = log_norm[:, None] - 0.5 * np.einsum("nji,nik,njk->nj", delta, inv, delta)
    for ch in tube.discrete:
        slots = [ch.slot(v) for v in grips]
        indicator = np.eye(len(ch.values) + 1)[slots]                  # (j, V + 1)
        p = np.exp(ch.log_prob)                                         # (N, V + 1)
        c2 = c2 + tube.discrete_weight ** 2 * np.sum((indicator[None] - p[:, None]) ** 2, axis=2)
        g = g + tube.n_channels * ch.log_prob[:, slots]   # the evidence weight of pft.channels
    return np.sqrt(c2), g


def _open_end(c: np.ndarray, g: np.ndarray) -> int:
    """The tube step whose best DTW path over local costs ``c (N, j)`` has the largest mean of ``g``."""
    means = []
    for n in range(len(c)):
        path = backtrack(accumulate(c[: n + 1]))
        means.append(float(np.mean(g[path[:, 0], path[:, 1]])))
    return int(np.argmax(means))


def _reference(tubes, counts, xs, times, tau, grips=None, float32_inverse=False, back=np.inf, pace=np.inf,
               rest_speed=0.0, prior="thesis", spread=0.0, by_path=False):
    """From scratch at every step: n* by Alg. 5.1 lines 2–6 (at most ``back`` of the tube behind the
    furthest point: step 0 at the first sample, then n*'s maximum so far but at most ``pace`` times
    the tube's mean steps per second further than at the last sample; with ``by_path`` behind the
    column's open end instead), full DTW, mean log density on
    the path; ``[(ll, n*)]`` per step, by label, how many times the pace held the furthest point back
    and (at how many steps the rest rule applied, how many times a label was overdue there). While the velocity ``xs[:, 3:6]`` smoothed over REST_TIME is below
    ``rest_speed``, after having been above twice that, no label with n* at REST_FROM of its tube or
    later scores above its whole tube's DTW.
    ``float32_inverse``: Σ⁻¹ rounded to float32, as the kernel stores it. ``prior``: the progress prior
    log((n* + 1)/N) (``"thesis"``) or the elapsed time's log density at n* up to −½ log 2π (``"time"``). ``spread``: the recognizer's ``position_spread``."""
    labels = list(tubes)
    total = sum(counts.values())
    out = []
    furthest = {lb: 0.0 for lb in labels}
    held, rests, overdue = 0, 0, 0
    smooth, moved = np.zeros(3), False
    for j in range(len(xs)):
        ll, matched = {}, {}
        share = 1.0 if j == 0 else 1.0 - np.exp(-(times[j] - times[j - 1]) / progress_prior.REST_TIME)
        smooth = smooth + share * (xs[j, 3:6] - smooth) if rest_speed > 0 else smooth
        moved = moved or np.linalg.norm(smooth) > 2 * rest_speed
        rest = rest_speed > 0 and moved and np.linalg.norm(smooth) < rest_speed
        rests += rest   # steps, whatever the labels' n*
        for lb in labels:
            tube = tubes[lb]
            cov = _scored_covariance(tube, tubes, spread)
            inv = np.linalg.inv(cov)
            inv = inv.astype(np.float32).astype(float) if float32_inverse else inv
            log_norm = -0.5 * np.linalg.slogdet(2 * np.pi * cov)[1]
            c, g = _local(tube, xs[: j + 1], None if grips is None else grips[: j + 1], inv, log_norm)
            log_p = -0.5 * ((times[j] - tube.time_mean) / tube.time_std) ** 2 - np.log(tube.time_std)
            p = np.exp(log_p) / np.exp(log_p).max()
            anchor = _open_end(c, g) if by_path else int(furthest[lb])
            lo = 0 if j == 0 or back >= 1 else max(0, anchor - int(back * tube.n_steps))
            with np.errstate(divide="ignore", over="ignore"):   # p underflows to 0 far from the elapsed time: d/p = inf
                n_star = lo + int(np.argmin(c[lo:, j] / p[lo:]))
            steps_per_s = pace * (tube.n_steps - 1) / tube.time_mean[-1]
            reach = furthest[lb] + steps_per_s * (times[j] - times[j - 1]) if j else 0.0 if pace < np.inf else np.inf
            held += n_star > reach
            furthest[lb] = max(furthest[lb] if j else 0.0, min(n_star, reach))
            path = backtrack(accumulate(c[: n_star + 1]))
            mean_g = float(np.mean(g[path[:, 0], path[:, 1]]))
            progress = np.log((n_star + 1) / tube.n_steps) if prior == "thesis" else log_p[n_star]
            z = (times[j] - tube.time_mean[n_star]) / tube.time_std[n_star]
            if rest and n_star < progress_prior.REST_FROM * tube.n_steps and z > 0:   # still there, later than they were
                progress += np.log(2.0) + norm.logsf(z)
                overdue += 1
            ll[lb] = mean_g + np.log(counts[lb] / total) + progress
            if rest and n_star >= progress_prior.REST_FROM * tube.n_steps:
                path = backtrack(accumulate(c))
                whole = 0.0 if prior == "thesis" else log_p[-1]
                ll[lb] = min(ll[lb], float(np.mean(g[path[:, 0], path[:, 1]])) + np.log(counts[lb] / total) + whole)
            matched[lb] = n_star
        ll["unknown"] = tau - max(ll.values())
        out.append((ll, matched))
    return out, held, (rests, overdue)


@pytest.mark.parametrize("progress, pace, prior, spread", [
    ("free", None, "thesis", 0.0), ("monotone", None, "thesis", 0.0), ("paced", 0.4, "thesis", 0.0),
    ("monotone", None, "time", 0.0), ("paced", 0.4, "time", 0.1), ("monotone", None, "thesis", 0.1),
    ("path", None, "thesis", 0.0), ("path", None, "time", 0.1), ("path", np.inf, "thesis", 0.0)])
@pytest.mark.parametrize("orientation, velocity, channels", [(False, False, False), (True, False, False),
                                                             (False, True, False), (True, True, False),
                                                             (False, False, True), (True, True, True)])
def test_online_equals_from_scratch(orientation, velocity, channels, progress, pace, prior, spread, monkeypatch):
    if pace is not None:   # a pace bound that holds n* back in this test's steps (if finite), and rests among its speeds
        monkeypatch.setattr(progress_prior, "PACE", pace)
        monkeypatch.setattr(progress_prior, "REST_SHARE", 0.1)
        monkeypatch.setattr(progress_prior, "REST_FROM", 0.25 if pace < np.inf else 1.0)   # 1: every rest is early
    rng = np.random.default_rng(3)
    tubes = {lb: _tube(rng, n, orientation, velocity, channels) for lb, n in (("a", 17), ("b", 9), ("c", 23))}
    counts = {"a": 3, "b": 1, "c": 2}
    rec = Recognizer.from_tubes(tubes, counts, tau=-50.0, progress=progress, prior=prior, position_spread=spread)
    back, bound, by_path = (progress_prior.back_share(progress), progress_prior.pace_bound(progress),
                            progress_prior.by_path(progress))
    ref_tube = tubes["a"]
    n_obs = 30
    idx = np.minimum(np.arange(n_obs) * ref_tube.n_steps // n_obs, ref_tube.n_steps - 1)
    xs = ref_tube.mean[idx] + rng.normal(0, 0.05, (n_obs, ref_tube.n_channels))
    times = np.arange(n_obs) * 0.13 + 2.0   # at least a tube step apart: velocity against the previous sample
    if velocity:  # what the recognizer derives: backward differences, 0 at the first sample
        xs[0, 3:6] = 0.0
        xs[1:, 3:6] = np.diff(xs[:, :3], axis=0) / np.diff(times)[:, None]
    q = slice(layout(3, velocity, False)[1], layout(3, velocity, False)[1] + 4)
    if orientation:
        xs[:, q] /= np.linalg.norm(xs[:, q], axis=1, keepdims=True)
        xs[::4, q] *= -1  # the same orientations with the other sign
    grips = rng.integers(0, 4, n_obs) if channels else None   # 3 is no tube's value: the "other" slot
    rest_speed = rec._stack.rest_speed
    expected, held, rests = _reference(tubes, counts, xs, times - times[0], -50.0, grips, back=back, pace=bound,
                                       rest_speed=rest_speed, prior=prior, spread=spread, by_path=by_path)
    stored, _, _ = _reference(tubes, counts, xs, times - times[0], -50.0, grips, float32_inverse=True, back=back,
                              pace=bound, rest_speed=rest_speed, prior=prior, spread=spread, by_path=by_path)
    rest_steps, overdue = rests
    if pace is not None:   # the tight bound holds back, the hand rests (without a bound at steps left behind)
        assert (held > 0) == (pace < np.inf) and (rest_steps > 0) == velocity
        assert pace < np.inf or (overdue > 0) == velocity
    for j in range(n_obs):
        C, D = ({"force": xs[j, -1]}, {"grip": int(grips[j])}) if channels else (None, None)
        state = State.from_arrays(times[j], xs[j, :3][None], xs[j, q][None] if orientation else None, C=C, D=D)
        if j == 7:   # a non-finite pose is refused and leaves no trace
            bad = State(t=state.t, P=np.full((1, 3), np.nan), Q=state.Q, names=state.names, C=state.C, D=state.D)
            with pytest.raises(ValueError, match="non-finite"):
                rec.update(bad)
        res = rec.update(state)
        assert res.step == j + 1
        assert set(res.loglik) == {"a", "b", "c", "unknown"}
        ll, matched = expected[j]
        assert res.matched == matched
        for lb, value in ll.items():
            # the kernel equals the reference on the inverse it stores (float32); that rounding
            # (2⁻²⁴ relative per entry) moves a log likelihood by at most 1e-6 × max(|ll|, 1)
            assert res.loglik[lb] == pytest.approx(stored[j][0][lb], rel=1e-9, abs=1e-9), (j, lb)
            assert res.loglik[lb] == pytest.approx(value, rel=1e-6, abs=1e-6), (j, lb)
        assert res.best == max(ll, key=ll.get)


def test_update_cost_does_not_grow_with_elapsed_length():
    """Operation count is fixed per update: the accumulators keep their shape however long the episode."""
    rng = np.random.default_rng(0)
    rec = Recognizer.from_tubes({"a": _tube(rng, 20, False)})
    shapes = set()
    for i in range(300):
        rec.update(State.from_arrays(0.1 * i, rng.normal(size=(1, 3))))
        shapes.add(rec.columns.shape)
    assert shapes == {(3, 1, 20)}


def _line_demos(direction, n_demos, rng):
    demos = []
    for _ in range(n_demos):
        n = int(rng.integers(20, 30))
        s = np.linspace(0, 1, n)[:, None]
        p = np.array([1.0, 1.0]) + s * direction + rng.normal(0, 0.02, (n, 2))
        demos.append(Trajectory.from_arrays(np.arange(n) * 0.1, p[:, None, :]))
    return demos


def test_recognizes_the_right_label_and_progress():
    rng = np.random.default_rng(1)
    lib = TaskLibrary()
    lib.learn_activity("right", _line_demos(np.array([2.0, 0.0]), 5, rng), n_envs=3, rng=0)
    lib.learn_activity("up", _line_demos(np.array([0.0, 2.0]), 5, rng), n_envs=3, rng=0)
    test = _line_demos(np.array([0.0, 2.0]), 1, rng)[0]
    results = list(Recognizer(lib, test.initial_state()).run(test))
    assert len(results) == test.n_steps
    assert results[-1].best == "up"
    assert results[-1].progress["up"] > 0.8
    assert 0 <= results[-1].matched["up"] < lib.tubes_from_here(test.initial_state())["up"].n_steps
    assert all(np.isfinite(v) for r in results for v in r.loglik.values())


def test_save_load_gives_identical_recognition(tmp_path):
    rng = np.random.default_rng(2)
    lib = TaskLibrary()
    lib.learn_activity("right", _line_demos(np.array([2.0, 0.0]), 4, rng), n_envs=4, rng=0)
    lib.learn_activity("up", _line_demos(np.array([0.0, 2.0]), 4, rng), n_envs=4, rng=0)
    lib.save(tmp_path / "lib.npz")
    loaded = TaskLibrary.load(tmp_path / "lib.npz")
    test = _line_demos(np.array([1.0, 1.0]), 1, rng)[0]
    a = [r.loglik for r in Recognizer(lib, test.initial_state()).run(test)]
    b = [r.loglik for r in Recognizer(loaded, test.initial_state()).run(test)]
    assert a == b


def test_unknown_wins_far_from_every_tube():
    rng = np.random.default_rng(4)
    lib = TaskLibrary()
    lib.learn_activity("right", _line_demos(np.array([2.0, 0.0]), 4, rng), n_envs=2, rng=0)
    for rule in ("pft", "thesis"):
        rec = Recognizer(lib, State.from_arrays(0.0, [[1.0, 1.0]]), rule=rule)
        res = None
        for i in range(10):
            res = rec.update(State.from_arrays(0.1 * i, [[1.0 + 500.0, 1.0 - 500.0 * i]]))
        assert res.best == "unknown"
    assert res.loglik["unknown"] == pytest.approx(-1000.0 - res.loglik["right"])


def test_bad_input_is_rejected():
    rng = np.random.default_rng(5)
    rec = Recognizer.from_tubes({"a": _tube(rng, 5, False)})
    with pytest.raises(TypeError, match="state"):
        rec.update(np.zeros(3))
    with pytest.raises(ValueError, match="dimensions"):
        rec.update(State.from_arrays(0.0, [[1.0, 2.0]]))
    with pytest.raises(ValueError, match="tubes"):
        Recognizer.from_tubes({})
    with pytest.raises(ValueError, match="layout"):
        Recognizer.from_tubes({"a": _tube(rng, 5, False), "b": _tube(rng, 5, True)})
    with pytest.raises(ValueError, match="no tasks"):
        Recognizer(TaskLibrary(), State.from_arrays(0.0, [[0.0, 0.0]]))
    for spread in (-0.1, float("nan"), float("inf"), "0.1"):
        with pytest.raises(ValueError, match="position_spread"):
            Recognizer.from_tubes({"a": _tube(rng, 5, False)}, position_spread=spread)
    tiny = FlowTube.from_moments(np.zeros((2, 3)), np.broadcast_to(1e-40 * np.eye(3), (2, 3, 3)), [0.0, 1.0],
                                 [1.0, 1.0], n_dims=3, has_orientation=False, regularized=True)
    with pytest.raises(ValueError, match="tubes: inverse covariances beyond float32's range"):
        Recognizer.from_tubes({"a": tiny})


def test_position_spread_widens_velocity_tubes_only_and_keeps_a_library_recognizer_on_reset():
    """The spread is one for all tubes (a share of their mean extent), leaves tubes without velocity
    channels as learned, and a recognizer of a library applies it again to the tubes of a new state."""
    rng = np.random.default_rng(6)
    tubes = {"a": _tube(rng, 12, False, velocity=True), "b": _tube(rng, 7, False, velocity=True)}
    extent = np.mean([t.extent for t in tubes.values()])
    stack = Recognizer.from_tubes(tubes, position_spread=0.2)._stack
    plain = Recognizer.from_tubes(tubes)._stack
    assert np.all(stack.log_norm < plain.log_norm)
    widened = tubes["b"].cov[0].copy()
    widened[:3, :3] += np.eye(3) * (0.2 * extent) ** 2
    assert stack.log_norm[1, 0] == pytest.approx(-0.5 * np.linalg.slogdet(2 * np.pi * widened)[1], rel=1e-12)
    still = {"a": _tube(rng, 12, False), "b": _tube(rng, 7, False)}
    assert np.array_equal(Recognizer.from_tubes(still, position_spread=0.2)._stack.log_norm,
                          Recognizer.from_tubes(still)._stack.log_norm)
    lib = TaskLibrary()
    lib.learn_activity("right", _line_demos(np.array([2.0, 0.0]), 4, rng), n_envs=2, rng=0, velocity=True)
    lib.learn_activity("up", _line_demos(np.array([0.0, 2.0]), 4, rng), n_envs=2, rng=0, velocity=True)
    test = _line_demos(np.array([0.0, 2.0]), 1, rng)[0]
    rec = Recognizer(lib, test.initial_state(), position_spread=0.1)
    first = rec._stack.log_norm.copy()
    rec.reset(test.initial_state())
    assert rec.position_spread == 0.1 and np.array_equal(rec._stack.log_norm, first)
    assert not np.array_equal(first, Recognizer(lib, test.initial_state())._stack.log_norm)


def test_reset_starts_a_new_episode():
    rng = np.random.default_rng(6)
    rec = Recognizer.from_tubes({"a": _tube(rng, 8, False)})
    states = [State.from_arrays(0.1 * i, rng.normal(size=(1, 3))) for i in range(5)]
    first = [rec.update(s).loglik for s in states]
    rec.reset()
    again = [rec.update(s).loglik for s in states]
    assert first == again


def test_a_position_glitch_does_not_swamp_velocity_channels():
    rng = np.random.default_rng(9)
    lib = TaskLibrary()
    lib.learn_activity("right", _line_demos(np.array([2.0, 0.0]), 5, rng), n_envs=3, rng=0, velocity=True)
    lib.learn_activity("up", _line_demos(np.array([0.0, 2.0]), 5, rng), n_envs=3, rng=0, velocity=True)
    test = _line_demos(np.array([0.0, 2.0]), 1, rng)[0]
    P = np.array(test.P)
    P[test.n_steps // 2, 0] += 1.0             # one sample jumps 1 unit: 10 units/s for one step
    glitched = Trajectory.from_arrays(test.t, P)
    # the velocity clip is under test, not the open-set test (a jump of a quarter of the motion fails that)
    clean = list(Recognizer(lib, test.initial_state(), rule="thesis").run(test))[-1]
    hit = list(Recognizer(lib, test.initial_state(), rule="thesis").run(glitched))[-1]
    assert lib["up"].tubes[0].has_velocity
    assert hit.best == clean.best == "up"
    # unclipped, the two 10-units/s spikes would cost about 250 nats (100 σ of the velocity floor)
    assert hit.loglik["up"] > clean.loglik["up"] - 20


@pytest.mark.parametrize("dt, n", [(0.005, 200), (0.0005, 600)])
def test_velocity_of_a_fast_stream_is_differenced_over_a_tube_step(dt, n):
    # dt 0.5 ms: ~200 samples within a tube step, more than the velocity ring starts with
    rng = np.random.default_rng(11)
    tube = _tube(rng, 20, False, velocity=True)        # steps about 0.125 s apart
    rec = Recognizer.from_tubes({"a": tube})
    min_dt = rec._stack.min_dt
    t = np.arange(n) * dt
    P = np.cumsum(rng.normal(0, 0.001, (n, 3)), axis=0)
    for j in range(n):
        x = rec.observation(State.from_arrays(t[j], P[j][None]))
        older = np.flatnonzero(t[j] - t[:j] >= min_dt)
        want = np.zeros(3) if older.size == 0 else (P[j] - P[older[-1]]) / (t[j] - t[older[-1]])
        speed = np.linalg.norm(want)
        if speed > rec._stack.max_speed:
            want *= rec._stack.max_speed / speed
        np.testing.assert_allclose(x[3:6], want, atol=1e-12)
        np.testing.assert_allclose(x[:3], P[j], atol=1e-12)
    count = rec._episode.counters[_kernels.COUNT]
    assert count <= min_dt / dt + 2       # bounded by the rate ratio, not the stream length
    assert len(rec._episode.hist_t) >= count


def _with_grip(demos, closes):
    """``demos`` with D["grip"]: closed (1) from the second sample on if ``closes``, else open (0)."""
    out = []
    for d in demos:
        grip = np.zeros(d.n_steps, dtype=np.int64)
        if closes:
            grip[1:] = 1
        out.append(d.with_channels(D={"grip": grip}))
    return out


def _gripper_library(rng):
    lib = TaskLibrary()
    path = np.array([2.0, 0.0])
    lib.learn_activity("hold", _with_grip(_line_demos(path, 5, rng), True), n_envs=3, rng=0)
    lib.learn_activity("open", _with_grip(_line_demos(path, 5, rng), False), n_envs=3, rng=0)
    return lib


@pytest.mark.parametrize("closes, want", [(True, "hold"), (False, "open")])
def test_tasks_differing_only_by_the_gripper_are_told_apart(closes, want):
    rng = np.random.default_rng(12)
    lib = _gripper_library(rng)
    test = _with_grip(_line_demos(np.array([2.0, 0.0]), 1, rng), closes)[0]
    assert [c.name for c in lib.tubes_from_here(test.initial_state())["hold"].discrete] == ["grip"]
    last = list(Recognizer(lib, test.initial_state()).run(test))[-1]
    assert last.best == want
    other = "open" if want == "hold" else "hold"
    assert last.loglik[want] > last.loglik[other] + 1.0


def test_library_with_channels_saves_and_recognizes_identically(tmp_path):
    rng = np.random.default_rng(13)
    lib = _gripper_library(rng)
    lib.save(tmp_path / "lib.npz")
    loaded = TaskLibrary.load(tmp_path / "lib.npz")
    test = _with_grip(_line_demos(np.array([2.0, 0.0]), 1, rng), True)[0]
    a = [r.loglik for r in Recognizer(lib, test.initial_state()).run(test)]
    b = [r.loglik for r in Recognizer(loaded, test.initial_state()).run(test)]
    assert a == b


def test_an_observation_missing_a_tube_channel_is_refused():
    rng = np.random.default_rng(14)
    rec = Recognizer.from_tubes({"a": _tube(rng, 6, False, channels=True)})
    with pytest.raises(ValueError, match="no C channel 'force'"):
        rec.update(State.from_arrays(0.0, [[0.0, 0.0, 0.0]], D={"grip": 1}))
    with pytest.raises(ValueError, match="no D channel 'grip'"):
        rec.update(State.from_arrays(0.0, [[0.0, 0.0, 0.0]], C={"force": 0.5}))
    with pytest.raises(ValueError, match="non-finite"):
        rec.update(State(t=0.0, P=np.zeros((1, 3)), Q=np.array([[1.0, 0, 0, 0]]), names=("effector",),
                         C={"force": np.inf}, D={"grip": 1}))
    res = rec.update(State.from_arrays(0.0, [[0.0, 0.0, 0.0]], C={"force": 0.5}, D={"grip": 7}))
    assert res.step == 1 and np.isfinite(res.loglik["a"])


def test_any_strides_and_dtypes_of_the_state_arrays_give_the_same_result():
    """The kernel reads the state's own P and Q rows: a strided view or integer positions are read as the
    float64 contiguous arrays are; malformed arrays are refused before the kernel sees them."""
    rng = np.random.default_rng(15)
    rec = Recognizer.from_tubes({"a": _tube(rng, 12, True), "b": _tube(rng, 9, True)})
    P = np.round(rng.normal(size=(6, 3)) * 3)
    Q = qmul(axis_angle(rng.normal(size=3), 0.1 * np.arange(6)), np.array([1.0, 0, 0, 0]))
    plain = [rec.update(State(0.1 * j, P[j][None].copy(), Q[j][None].copy(), ("effector",))).loglik for j in range(6)]
    rec.reset()
    views = []
    for j in range(6):
        every_other = np.zeros((2, 6))
        every_other[0, ::2] = P[j]
        P_j = np.repeat(P[j][None], 2, axis=0).astype(np.int64) if j % 2 else every_other[:, ::2]
        Q_j = np.repeat(Q[j][None], 3, axis=0)[::2]   # rows 0 and 2: strided
        views.append(rec.update(State(0.1 * j, P_j, Q_j, ("effector", "x"))).loglik)
    assert views == plain
    with pytest.raises(ValueError, match="dimensions"):
        rec.update(State(1.0, np.zeros(3), Q[:1], ("effector",)))
    with pytest.raises(ValueError, match="quaternions"):
        rec.update(State(1.0, P[:1], np.ones((1, 3)), ("effector",)))
    with pytest.raises(ValueError, match="dimensions"):
        rec.update(State(1.0, np.zeros((0, 3)), Q[:0], ()))
