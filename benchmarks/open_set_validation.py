"""The validation protocol that chooses :mod:`pft.open_set`'s constants, apart from the bench's test trials.

Validation data never holds a test trial of ``pft bench open-set``: world2d is
generated with seeds 1 and 2 and world3d with seed 1 (the bench uses seed 0), and LASA's
validation is the four ``Multi_Models`` shapes, which the bench does not load
(demonstrations 0-4 train / 5-6 validate, and 2-6 / 0-1). ``world3d_few`` and
``world2d_few`` (seed 1, a stream of their own) learn each task from six
demonstrations, as the executor's end-to-end test does: there the
leave-one-out runs are few and their scenes far apart. Every task is learned
once per split with its leave-one-out runs kept; every validation trial is
recognized once over the whole library with the thesis' rule, keeping per sample
each task's score and step (its best cell at or after n*, :func:`pft.open_set.best_cells`,
and the same with :func:`pft.open_set.rest_cells` applied), each channel group's
evidence there unsmoothed (:mod:`pft.channel_evidence`; the grid smooths it) and the
task's log likelihood less the class prior (for the top label). A task's
score does not depend on which other tasks the library holds, so leaving a task
out is dropping its column: any set of constants is then scored on the three
figures without re-running the recognizer (:func:`figures`).

``... offers``: in the executor's setting with six demonstrations a task (:func:`offers`), the known
task's offers under the thesis' rule, the median's bars alone and the defaults.

Run: ``python -m benchmarks.open_set_validation collect DIR`` then ``... grid DIR``: the constants
of :func:`grid` ranked by :func:`shortfall`, least first (``... defaults DIR``: the figures of
:mod:`pft.open_set`'s constants alone) (``collect-test DIR`` collects the bench's own
data the same way, for diagnosis only).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks import open_set as bench
from pft.recognize import TAU

VALIDATION = (("world2d", 1), ("world2d", 2), ("world3d", 1), ("lasa_multi", 0), ("lasa_multi_first", 0),
              ("world3d_few", 1), ("world2d_few", 1))
FEW = 6   # demonstrations a task in the ``*_few`` sets, as in tests/test_executor_e2e.py


def _lasa_multi(test_first: bool) -> list[bench.Split]:
    from pft.datasets.lasa import MULTI_SHAPES, load
    demos = load(MULTI_SHAPES)
    train, test = (slice(2, None), slice(0, 2)) if test_first else (slice(0, 5), slice(5, None))
    return [({s: d[train] for s, d in demos.items()}, {s: d[test] for s, d in demos.items()}, {"n_envs": 3})]


def _few(name: str, seed: int) -> list[bench.Split]:
    """:data:`FEW` training trials a motion (world3d's 17, world2d's Table 7.1 three in random environments)
    and a few test trials, drawn apart from the bench's and the other validation sets' streams."""
    from pft.datasets import world2d, world3d
    if name == "world3d_few":
        motions, n_test = tuple(world3d.MOTIONS), 6
        draw = lambda m, n, rng: world3d.generate(m, n, rng=rng)   # noqa: E731
    else:
        motions, n_test = ("to_bin", "left", "to_x"), 10
        draw = lambda m, n, rng: world2d.generate(m, n, environment="variable", rng=rng)   # noqa: E731
    seeds = np.random.SeedSequence([seed, 77]).spawn(len(motions))
    trials = {m: draw(m, FEW + n_test, np.random.default_rng(s)) for m, s in zip(motions, seeds)}
    return [({m: t[:FEW] for m, t in trials.items()}, {m: t[FEW:] for m, t in trials.items()}, {"n_envs": 20})]


def _splits(name: str, seed: int) -> list[bench.Split]:
    if name.startswith("lasa_multi"):
        return _lasa_multi(name.endswith("first"))
    if name.endswith("_few"):
        return _few(name, seed)
    return bench.LOADERS[name](False, seed)


def _learn(train: dict, kwargs: dict, seed: int):
    """The library of ``train`` and, per task in order, the leave-one-out runs its calibration was fit on
    (taken from :func:`pft.open_set.fit`'s arguments while learning), their channel evidence unsmoothed
    and their sample times."""
    import pft.open_set as open_set
    from pft import TaskLibrary
    captured: list[tuple] = []
    times: list[np.ndarray] = []
    at_rest: list[tuple] = []
    fit, loo_run = open_set.fit, open_set.loo_run

    def run(label, tube, demo):
        times.append(np.asarray(demo.t - demo.t[0]))
        at_rest.append(loo_run(label, tube, demo, time_constant=0.0, rest_cell=True))
        return loo_run(label, tube, demo, time_constant=0.0, rest_cell=False)

    def fit_kept(n_star, lengths, scores, evidence=None, **kw):
        captured.append((n_star, lengths, scores, evidence, tuple(times), tuple(at_rest)))
        times.clear()
        at_rest.clear()
        return fit(n_star, lengths, scores, evidence, **kw)
    open_set.fit, open_set.loo_run = fit_kept, run
    try:
        lib = TaskLibrary()
        for task, demos in train.items():
            lib.learn_activity(task, demos, rng=seed, **kwargs)
    finally:
        open_set.fit, open_set.loo_run = fit, loo_run
    return lib, captured


def collect_split(split: bench.Split, seed: int) -> dict[str, np.ndarray]:
    """Per task its leave-one-out runs; per trial its best cells' scores ``s (n, T)`` and steps ``n (n, T)``
    (:func:`pft.open_set.best_cells`), ``ll (n, T)`` less the class prior, the channel groups' unsmoothed
    evidence there ``ev (n, T, G)`` (:mod:`pft.channel_evidence`) and the elapsed times ``t (n,)``; arrays
    for ``np.savez``."""
    import pft.channel_evidence as channel_evidence
    import pft.open_set as open_set
    from pft import Recognizer
    train, tests, kwargs = split
    lib, captured = _learn(train, kwargs, seed)
    tasks = list(train)
    out: dict[str, np.ndarray] = {"tasks": np.array(tasks)}
    for task, (n_star, lengths, scores, evidence, times, at_rest) in zip(tasks, captured):
        out[f"loo_len/{task}"] = np.array(lengths)
        for r, (ns, s, ev, t, rest) in enumerate(zip(n_star, scores, evidence, times, at_rest)):
            out[f"loo/{task}/{r}/n"], out[f"loo/{task}/{r}/s"] = np.asarray(ns), np.asarray(s)
            out[f"loo/{task}/{r}/ev"] = np.column_stack([ev[g] for g in ev])
            out[f"loo/{task}/{r}/t"] = t
            out[f"loo/{task}/{r}/n_r"], out[f"loo/{task}/{r}/s_r"] = rest[0], rest[2]
            out[f"loo/{task}/{r}/ev_r"] = np.column_stack([rest[3][g] for g in rest[3]])
        out["groups"] = np.array(list(evidence[0]))
    counts = lib.counts()
    offset = np.log(np.array([counts[t] for t in tasks], dtype=float) / sum(counts.values()))
    trials = [(task, traj) for task, trajs in tests.items() for traj in trajs]
    for i, (task, traj) in enumerate(trials):
        rec = Recognizer(lib, traj.initial_state(), rule="thesis")
        order = np.array([rec.labels.index(t) for t in tasks])
        logp = open_set.log_progress(rec._stack.lengths)
        ev = channel_evidence.evidence(list(rec.tubes.values()))
        score, step = np.empty((traj.n_steps, len(order))), np.empty((traj.n_steps, len(order)), dtype=np.int64)
        ll = np.empty_like(score)
        local = np.empty((traj.n_steps, len(order), len(ev.names)))
        score_r, step_r, local_r = np.empty_like(score), np.empty_like(step), np.empty_like(local)
        st = rec._stack
        for j, state in enumerate(traj.states()):
            res = rec.update(state)
            ep = rec._episode
            open_set.best_cells(rec.columns, logp, res.n_star, score[j], step[j])
            score_r[j], step_r[j] = score[j], step[j]
            open_set.rest_cells(rec.columns, st.lengths, res.n_star, ep.motion, st.n_dims, st.rest_speed,
                                st.rest_from, score_r[j], step_r[j])
            for cell, into in ((step[j], local[j]), (step_r[j], local_r[j])):
                channel_evidence.local(ev.index, ev.size, ev.discrete, ev.prec, ev.norm, ev.quaternion, ev.k,
                                       st.mean, st.d_logp, ep.x, ep.slots, cell, into)
            ll[j] = res.ll
        N = np.asarray(rec._stack.lengths)[order]
        out[f"trial/{i}/task"] = np.array(task)
        out[f"trial/{i}/ll"] = ll[:, order] - offset
        out[f"trial/{i}/s"], out[f"trial/{i}/n"], out[f"trial/{i}/N"] = score[:, order], step[:, order], N
        out[f"trial/{i}/ev"], out[f"trial/{i}/t"] = local[:, order], np.asarray(traj.t - traj.t[0])
        out[f"trial/{i}/s_r"], out[f"trial/{i}/n_r"], out[f"trial/{i}/ev_r"] = \
            score_r[:, order], step_r[:, order], local_r[:, order]
    return out


def collect(directory: Path, sets=VALIDATION) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, seed in sets:
        for j, split in enumerate(_splits(name, seed)):
            path = directory / f"{name}_s{seed}_{j}.npz"
            if not path.exists():
                print(f"collect {path.name}", file=sys.stderr, flush=True)
                np.savez(path, **collect_split(split, seed))


class Data:
    """One collected split: leave-one-out runs by task and validation trials."""

    def __init__(self, path: Path) -> None:
        z = dict(np.load(path, allow_pickle=False))
        self.name = path.stem
        self.tasks = [str(t) for t in z["tasks"]]
        self.groups = [str(g) for g in z["groups"]]
        runs = {t: range(len(z[f"loo_len/{t}"])) for t in self.tasks if f"loo_len/{t}" in z}
        n = len({k.split("/")[1] for k in z if k.startswith("trial/")})
        self.ll = [z[f"trial/{i}/ll"] for i in range(n)]
        # by rest_cell: the best cells as found, or with pft.open_set.rest_cells applied
        self.loo, self.loo_ev, self.trials, self.ev = {}, {}, {}, {}
        for rest, x in ((False, ""), (True, "_r")):
            self.loo[rest] = {t: [(z[f"loo/{t}/{r}/n{x}"], int(z[f"loo_len/{t}"][r]), z[f"loo/{t}/{r}/s{x}"])
                                  for r in rs] for t, rs in runs.items()}
            self.loo_ev[rest] = {t: [(z[f"loo/{t}/{r}/ev{x}"], z[f"loo/{t}/{r}/t"]) for r in rs] for t, rs in runs.items()}
            self.trials[rest] = [(str(z[f"trial/{i}/task"]), z[f"trial/{i}/s{x}"], z[f"trial/{i}/n{x}"],
                                  z[f"trial/{i}/N"]) for i in range(n)]
            self.ev[rest] = [(z[f"trial/{i}/ev{x}"], z[f"trial/{i}/t"]) for i in range(n)]


def smoothed(raw: np.ndarray, t: np.ndarray, time_constant: float) -> np.ndarray:
    """``raw (n, ...)`` as :func:`pft.channel_evidence.smooth` leaves it after each of the samples at ``t (n,)``."""
    out = np.array(raw, dtype=float)
    if time_constant <= 0.0:
        return out
    w = 1.0 - np.exp(-np.diff(t) / time_constant)
    for i in range(1, len(out)):
        out[i] = out[i - 1] + w[i - 1] * (out[i] - out[i - 1])
    return out


def _tables(data: Data, fit_kw: dict, rest: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """The score thresholds ``(T, n_bins)`` and channel bars ``(T, G, n_bins)`` of ``fit(**fit_kw)``."""
    import pft.open_set as open_set
    fit_kw = dict(fit_kw)
    tc = fit_kw.pop("time_constant", open_set.TIME_CONSTANT)
    use = fit_kw.pop("channels", True)
    fit_kw.pop("rest_cell", None)
    n_bins = fit_kw.get("n_bins", open_set.N_BINS)
    table = np.full((len(data.tasks), n_bins), TAU / 2)
    bars = np.full((len(data.tasks), len(data.groups), n_bins), -np.inf)
    for i, t in enumerate(data.tasks):
        if t not in data.loo[rest]:
            continue
        evidence = [{g: smoothed(ev, tt, tc)[:, j] for j, g in enumerate(data.groups)}
                    for ev, tt in data.loo_ev[rest][t]]
        cal = open_set.fit(*zip(*data.loo[rest][t]), evidence, **fit_kw)
        table[i] = cal.thresholds
        if use:
            bars[i] = [cal.channels[g] for g in data.groups]
    return table, bars, tc


def margins(data: Data, tables: tuple[np.ndarray, np.ndarray, float], rest: bool):
    """Per trial ``(task, score margins (n, T), channel group margins (n, T, G), ll (n, T), progress (n, T))``
    against ``tables`` (:func:`_tables`) at each sample's progress bin (``rest``: the rest-cell runs)."""
    table, bars, tc = tables
    n_bins = table.shape[1]
    for (task, s, n, N), ll, (ev, t) in zip(data.trials[rest], data.ll, data.ev[rest]):
        b = np.clip(((n + 1) * n_bins) // N, 0, n_bins - 1)
        cols = np.arange(len(N))[None, :]
        yield task, s - table[cols, b], smoothed(ev, t, tc) - bars[cols, :, b], ll, (n + 1) / N


def outcomes(data: Data, fit_kw: dict) -> dict[str, list[bool]]:
    """Per figure of the bench, the outcome of each trial and fold with ``fit(**fit_kw)`` on one split
    (``time_constant``: the evidence's smoothing; ``channels=False``: no channel tests; ``rest_cell``:
    :func:`pft.open_set.rest_cells` applied or not), ``known_unknown_late``: a known trial whose top label is "unknown" at
    some sample past 25 %, and ``known_unknown_samples``: per known trial over the whole library, the share
    of its samples from 5 % on whose top label is "unknown" (the LASA bench's share of samples right loses it)."""
    import pft.open_set as open_set
    rest = fit_kw.get("rest_cell", open_set.REST_CELL)
    tables = _tables(data, fit_kw, rest)
    channels = bool(np.isfinite(tables[1]).any())
    out: dict[str, list] = {"unknown_at_end": [], "unknown_at_50": [], "known_acc_at_end": [],
                            "known_unknown_late": [], "known_unknown_samples": []}
    for task, m, groups, ll, _ in margins(data, tables, rest):
        if channels:
            m = np.minimum(m, np.min(groups, axis=2))
        k = (len(m) + 1) // 2 - 1
        own = data.tasks.index(task)
        for h in [*range(len(data.tasks)), None]:
            keep = np.arange(len(data.tasks)) != h
            passed = np.max(m[:, keep], axis=1) >= 0
            if h is None:
                out["known_unknown_samples"].append(float(np.mean(~passed[int(0.05 * len(m)):])))
            elif h == own:
                out["unknown_at_end"].append(not passed[-1])
                out["unknown_at_50"].append(not passed[k])
            else:
                top = np.flatnonzero(keep)[np.argmax(ll[-1, keep])]
                out["known_acc_at_end"].append(bool(passed[-1] and top == own))
                out["known_unknown_late"].append(bool(not np.all(passed[len(m) // 4:])))
    return out


def figures(datas: list[Data], fit_kw: dict) -> dict[str, dict[str, float]]:
    """The bench's three figures by data set (splits of one data set pooled, as the bench pools them)."""
    pooled: dict[str, dict[str, list[bool]]] = {}
    for d in datas:
        for key, values in outcomes(d, fit_kw).items():
            pooled.setdefault(d.name.rsplit("_", 1)[0], {}).setdefault(key, []).extend(values)
    return {name: {k: float(np.mean(v)) for k, v in figs.items()} for name, figs in pooled.items()}


def grid() -> Iterator[dict]:
    """The constants tried: without channel tests (``channels=False``) at three score margins at the end of
    the tube (nats); with them, the channel bars' margin (nats) and quantile, the evidence's time constant
    (seconds) and the rest cell (:func:`pft.open_set.rest_cells`) on or off; the score margin again; and
    when bars that reject their own runs fall to the runs' order statistic (:func:`pft.open_set.fit`)."""
    for end in (4.5, 5.5, 6.5):
        yield {"margin_end": end, "channels": False}
    for margin, q, tc, rest in itertools.product((4.0, 6.0, 8.0, 10.0), (0.1, 0.2, 0.3), (0.1, 0.25, 0.5),
                                                 (True, False)):
        yield {"channel_margin": margin, "channel_quantile": q, "time_constant": tc, "rest_cell": rest}
    for end in (4.5, 6.5):
        yield {"margin_end": end, "channel_margin": 8.0, "channel_quantile": 0.2, "time_constant": 0.25}
    for share, rejected in itertools.product((0.2, 0.3), (0.5, 0.6, 0.7, 0.8)):
        yield {"run_share": share, "rejected_share": rejected}
    yield {"run_share": 1.0}   # the median's bars whatever they reject


def shortfall(figs: dict[str, dict[str, float]], thesis_known: dict[str, float]) -> float:
    """How far ``figs`` fall short of the issue's figures, summed over data sets: unknown at the end
    (0.90) and at 50 % (0.70), and three times the known accuracy's shortfall from 0.99 or from the
    thesis' rule less one point, whichever is lower. ``lasa_multi``'s known trials are left out: two of
    its shapes' demonstrations 5-6 start where none of 0-4 does."""
    total = 0.0
    for name, f in figs.items():
        total += max(0.0, 0.9 - f["unknown_at_end"]) + max(0.0, 0.7 - f["unknown_at_50"])
        if name != "lasa_multi_s0":
            total += 3.0 * max(0.0, min(0.99, thesis_known[name] - 0.01) - f["known_acc_at_end"])
    return total


def thesis_known(datas: list[Data]) -> dict[str, float]:
    """``known_acc_at_end`` of the thesis' rule by data set: the best remaining task is the right one."""
    pooled: dict[str, list[bool]] = {}
    for d in datas:
        for (task, _, _, _), ll in zip(d.trials[False], d.ll):
            own = d.tasks.index(task)
            for h in range(len(d.tasks)):
                if h != own:
                    keep = np.flatnonzero(np.arange(len(d.tasks)) != h)
                    pooled.setdefault(d.name.rsplit("_", 1)[0], []).append(keep[np.argmax(ll[-1, keep])] == own)
    return {name: float(np.mean(v)) for name, v in pooled.items()}


OFFER_TASKS = ("reach", "ball_to_bin")   # tests/test_executor_e2e.py's library, drawn here from other seeds
OFFER_SHARE = 0.45   # of the motion the operator does before the offer is needed, as in that test


def offers(library_seed: int, scenes: range, rule: str, fit_kw: dict) -> int:
    """Of ``ball_to_bin`` executions in ``scenes`` (world3d seeds), how many get an offer within
    :data:`OFFER_SHARE` of their samples, as the services make it (the recognizer with the library's
    decision rule, :class:`pft.offer.OfferPolicy`), from a library of :data:`OFFER_TASKS` learned from
    :data:`FEW` demonstrations each (seeds ``library_seed + i``) with ``fit(**fit_kw)`` calibrations."""
    import functools
    import pft.open_set as open_set
    from pft import Recognizer, TaskLibrary
    from pft.datasets import world3d
    from pft.decision import rule_of
    from pft.offer import OfferPolicy
    fit, open_set.fit = open_set.fit, functools.partial(open_set.fit, **fit_kw)
    try:
        lib = TaskLibrary()
        for i, task in enumerate(OFFER_TASKS):
            lib.learn_activity(task, world3d.generate(task, FEW, rng=library_seed + i), n_envs=20, rng=0)
    finally:
        open_set.fit = fit
    made = 0
    for seed in scenes:
        motion = world3d.generate(OFFER_TASKS[-1], 1, rng=seed)[0]
        rec = Recognizer(lib, motion.initial_state(), rule=rule, decision=rule_of(lib))
        policy = OfferPolicy()
        for i, state in zip(range(int(OFFER_SHARE * motion.n_steps)), motion.states()):
            r = rec.update(state)
            offer = policy.update(r.t, r.loglik, r.progress, r.matched, r.decision.safe)
            if offer is not None and offer.label == OFFER_TASKS[-1]:
                made += 1
                break
    return made


def main(argv: list[str]) -> None:
    if argv[0] == "offers":
        scenes = range(3, 23)
        for library_seed in (20, 30):
            for rule, kw in (("thesis", {}), ("pft", {"run_share": 1.0}), ("pft", {})):
                print(f"library seed {library_seed}, rule {rule} {kw or '(defaults)'}: "
                      f"{offers(library_seed, scenes, rule, kw)} of {len(scenes)} offered", flush=True)
        return
    directory = Path(argv[1])
    if argv[0] in ("collect", "collect-test"):
        collect(directory, VALIDATION if argv[0] == "collect" else
                (("world2d", 0), ("world3d", 0), ("lasa", 0), ("lasa_first", 0)))
        return
    datas = [Data(p) for p in sorted(directory.glob("*.npz"))]
    if argv[0] == "defaults":
        for name, f in figures(datas, {}).items():
            print(f"{name}: " + " ".join(f"{k} {v:.4f}" for k, v in f.items()))
        return
    known = thesis_known(datas)
    rows = []
    for kw in grid():
        figs = figures(datas, kw)
        row = " ".join(f"{name}: {f['unknown_at_end']:.2f}/{f['unknown_at_50']:.2f}/{f['known_acc_at_end']:.3f}"
                       f"/{f['known_unknown_late']:.3f}/{f['known_unknown_samples']:.3f}"
                       for name, f in figs.items())
        rows.append((shortfall(figs, known), f"{kw} {row}"))
    print(f"thesis' rule, known_acc_at_end: {known}")
    for total, row in sorted(rows)[:10]:
        print(f"{total:.3f} {row}")


if __name__ == "__main__":
    main(sys.argv[1:])
