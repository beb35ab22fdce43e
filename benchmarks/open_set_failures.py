"""Where the calibrated open-set rule (:mod:`pft.open_set`) fails, and scores tried in place of its own.

On the files of :mod:`benchmarks.open_set_validation` (validation data only), :func:`failures` tells
which test fires and by how much:

- a known trial's false alarm is a sample, from 5 % of the trial on and with every task in the library,
  at which every task fails; it is charged to the own task's failing test (the score's bar, or the
  channel group whose margin is least), at the own task's matched progress ``(n + 1)/N``, with the own
  task's margin (nats, < 0); ``thesis right`` is the share of those samples whose largest ll is the own
  task's (where "unknown" costs a right label);
- a held-out trial (its task left out) at 50 % of its samples and at its last is charged to the best
  remaining task: whether it passes, and which of its tests fails.

:func:`collect_background` adds, to each collected file, per task the running mean over the samples so
far of a background ("filler") log density: the observation's position, velocity and continuous
channels under one Gaussian per task, the tube's steps pooled (moment matched, its steps weighted
alike), as keyword spotting scores a word against a model of all speech. ``variants`` scores the rule
with the task's score less that background (``s − α F``) and less a time term (``λ z²/2``, z the elapsed
time's deviation from the tube's time statistics at the best cell), fit from the leave-one-out runs the same way.

Run: ``python -m benchmarks.open_set_failures failures DIR`` on ``open_set_validation collect``'s DIR;
``... background DIR OUT`` then ``... variants OUT``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import pft.open_set as open_set
from benchmarks import open_set_validation as validation
from pft.channel_evidence import channel_groups

BACKGROUND_GROUPS = ("position", "velocity", "continuous")


def _charged(data, ms: np.ndarray, mg: np.ndarray, task: int) -> tuple[str, float]:
    """The failing test of ``task`` at one sample (score or a group, the least margin) and its margin."""
    g = int(np.argmin(mg[task]))
    return ("score", float(ms[task])) if ms[task] <= mg[task, g] else (data.groups[g], float(mg[task, g]))


def failures(datas: list[validation.Data], fit_kw: dict) -> dict[str, dict]:
    """By data set: ``known`` the false alarms ``(test, progress, margin, thesis right)`` and ``held``
    ``(at, passes, test, margin)`` of each held-out trial and fold at 50 % and at the end."""
    out: dict[str, dict] = {}
    for d in datas:
        pool = out.setdefault(d.name.rsplit("_", 1)[0], {"known": [], "held": [], "known_samples": 0})
        tables = validation._tables(d, fit_kw, open_set.REST_CELL)
        for task, ms, mg, ll, progress in validation.margins(d, tables, open_set.REST_CELL):
            own, m = d.tasks.index(task), np.minimum(ms, mg.min(axis=2))
            start = int(0.05 * len(ms))
            pool["known_samples"] += len(ms) - start
            for j in np.flatnonzero(np.max(m[start:], axis=1) < 0) + start:
                test, margin = _charged(d, ms[j], mg[j], own)
                pool["known"].append((test, float(progress[j, own]), margin, bool(np.argmax(ll[j]) == own)))
            rest = np.flatnonzero(np.arange(len(d.tasks)) != own)
            for at, j in (("50", (len(ms) + 1) // 2 - 1), ("end", len(ms) - 1)):
                best = rest[np.argmax(m[j, rest])]
                pool["held"].append((at, bool(m[j, best] >= 0), *_charged(d, ms[j], mg[j], best)))
    return out


def report(found: dict[str, dict]) -> list[str]:
    """The lines of :func:`failures`' table: per data set and test, its share of the false alarms, their
    matched progress and margin quartiles; per held-out point, how many pass and the failing tests."""
    lines = []
    for name, pool in found.items():
        known = pool["known"]
        right = np.mean([k[3] for k in known]) if known else 0.0
        lines.append(f"{name}: {len(known)} false-alarm samples of {pool['known_samples']} "
                     f"({len(known) / pool['known_samples']:.1%}), thesis right at {right:.0%} of them")
        for test in sorted({k[0] for k in known}):
            sel = [k for k in known if k[0] == test]
            p, m = np.array([k[1] for k in sel]), np.array([k[2] for k in sel])
            lines.append(f"  {test}: {len(sel) / len(known):.0%}, progress q25/50/75 "
                         f"{np.round(np.percentile(p, [25, 50, 75]), 2).tolist()}, margin q10/25/50/75/90 "
                         f"{np.round(np.percentile(m, [10, 25, 50, 75, 90]), 1).tolist()}")
        for at in ("50", "end"):
            sel = [h for h in pool["held"] if h[0] == at]
            fails = [h for h in sel if not h[1]]
            tests = {t: sum(1 for h in fails if h[2] == t) for t in sorted({h[2] for h in fails})}
            m = np.array([h[3] for h in sel])
            lines.append(f"  held out at {at}: best remaining task passes {len(sel) - len(fails)} of {len(sel)}; "
                         f"fails by {tests}; its least margin q10/25/50/75/90 "
                         f"{np.round(np.percentile(m, [10, 25, 50, 75, 90]), 1).tolist()}")
    return lines


def background(rec) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """Per task of recognizer ``rec``: its :data:`BACKGROUND_GROUPS` channels ``(m,)``, and the Gaussian
    of its tube's steps pooled, mean ``(m,)``, precision ``(m, m)`` and log normalizer."""
    stack, out = rec._stack, []
    for t, label in enumerate(rec.labels):
        tube = rec.tubes[label]
        idx = np.concatenate([c for name, c in channel_groups(tube) if name in BACKGROUND_GROUPS])
        means = stack.mean[t][:, :int(stack.lengths[t])][idx].T
        cov = tube.cov[:, idx][:, :, idx].mean(axis=0) + np.atleast_2d(np.cov(means.T, bias=True))
        out.append((idx, means.mean(axis=0), np.linalg.inv(cov),
                    -0.5 * (len(idx) * np.log(2.0 * np.pi) + np.linalg.slogdet(cov)[1])))
    return out


def _running_background(rec, xs: list[np.ndarray]) -> np.ndarray:
    """``F (n, T)``: per task the mean over the samples so far of the observations' background log density."""
    X, out = np.array(xs), []
    for idx, mean, prec, norm in background(rec):
        delta = X[:, idx] - mean
        out.append(norm - 0.5 * np.einsum("ni,ij,nj->n", delta, prec, delta))
    return np.cumsum(np.column_stack(out), axis=0) / np.arange(1, len(X) + 1)[:, None]


def collect_background(directory: Path) -> None:
    """:func:`benchmarks.open_set_validation.collect` into ``directory`` with, per leave-one-out run
    ``loo/TASK/R/F`` and per trial ``trial/I/F``, :func:`_running_background`."""
    import pft.recognize as recognize
    seen: list = []
    update, loo_run = recognize.Recognizer.update, open_set.loo_run

    def recording(self, state):
        res = update(self, state)
        if not hasattr(self, "_xs"):
            self._xs = []
            seen.append(self)
        self._xs.append(self._episode.x.copy())
        return res

    runs: list[tuple] = []

    def loo_kept(label, tube, demo, **kw):
        first = len(seen)
        out = loo_run(label, tube, demo, **kw)
        runs.append((_running_background(seen[first], seen[first]._xs)[:, 0], tube.time_mean, tube.time_std))
        del seen[first:]
        return out
    recognize.Recognizer.update, open_set.loo_run = recording, loo_kept
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for name, seed in validation.VALIDATION:
            for j, split in enumerate(validation._splits(name, seed)):
                seen.clear()
                runs.clear()
                out = validation.collect_split(split, seed)
                keys = sorted((k for k in out if k.startswith("loo/") and k.endswith("/s")),
                              key=lambda k: (list(out["tasks"]).index(k.split("/")[1]), int(k.split("/")[2])))
                if len(runs) != 2 * len(keys):
                    raise RuntimeError(f"{name}: {len(runs)} leave-one-out runs for {len(keys)} demonstrations")
                for k, (F, tm, ts) in zip(keys, runs[::2]):   # two runs a demonstration: rest cell off and on
                    out[k[:-1] + "F"], out[k[:-1] + "tm"], out[k[:-1] + "ts"] = F, tm, ts
                if len(seen) != sum(k.endswith("/task") for k in out):
                    raise RuntimeError(f"{name}: recorded {len(seen)} recognizers, not one a trial")
                for i, rec in enumerate(seen):
                    order = np.array([rec.labels.index(t) for t in out["tasks"]])
                    out[f"trial/{i}/F"] = _running_background(rec, rec._xs)[:, order]
                    tubes = [rec.tubes[t] for t in out["tasks"]]
                    n_max = max(tube.n_steps for tube in tubes)
                    out[f"trial/{i}/tm"], out[f"trial/{i}/ts"] = (
                        np.array([np.pad(getattr(tube, a), (0, n_max - tube.n_steps), mode="edge") for tube in tubes])
                        for a in ("time_mean", "time_std"))
                np.savez(directory / f"{name}_s{seed}_{j}.npz", **out)
    finally:
        recognize.Recognizer.update, open_set.loo_run = update, loo_run


def rescored(path: Path, alpha: float, lam: float) -> validation.Data:
    """The collected file at ``path`` with every score ``s`` replaced by ``s − alpha F − lam z²/2``: F the
    background (:func:`_running_background`), z the elapsed time's deviation from the tube's time statistics
    at the best cell, ``(t − μ_t(n))/σ_t(n)``."""
    d, z = validation.Data(path), np.load(path)
    for rest in (False, True):
        for t, runs in d.loo[rest].items():
            d.loo[rest][t] = [(n, N, s - alpha * z[f"loo/{t}/{r}/F"]
                               - lam * _time_term(z[f"loo/{t}/{r}/t"], z[f"loo/{t}/{r}/tm"][None], z[f"loo/{t}/{r}/ts"][None], n[:, None])[:, 0])
                              for r, (n, N, s) in enumerate(runs)]
        d.trials[rest] = [(task, s - alpha * z[f"trial/{i}/F"]
                           - lam * _time_term(z[f"trial/{i}/t"], z[f"trial/{i}/tm"], z[f"trial/{i}/ts"], n), n, N)
                          for i, (task, s, n, N) in enumerate(d.trials[rest])]
    return d


def _time_term(t: np.ndarray, mean: np.ndarray, std: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``z²/2 (k, T)`` of elapsed times ``t (k,)`` against per task ``mean, std (T, n_max)`` at steps ``n (k, T)``."""
    cols = np.arange(mean.shape[0])[None, :]
    return 0.5 * ((t[:, None] - mean[cols, n]) / std[cols, n]) ** 2


# (alpha, lam, fit constants): the background's and the time term's weights, then pft.open_set.fit's
VARIANTS = ((0.0, 0.0, {}), (1.0, 0.0, {}), (0.5, 0.0, {}), (0.0, 0.5, {}), (0.0, 1.0, {}),
            (0.0, 0.0, {"margin_start": 1.0, "margin_end": 6.5}), (0.0, 0.0, {"margin_start": 3.0, "margin_end": 8.5}),
            (0.5, 0.5, {"margin_start": 2.0, "margin_end": 7.5}),
            (0.0, 0.0, {"margin_start": 6.0, "margin_end": 11.5, "channel_margin": 20.0}))


def main(argv: list[str]) -> None:
    if argv[0] == "failures":
        datas = [validation.Data(p) for p in sorted(Path(argv[1]).glob("*.npz"))]
        print("\n".join(report(failures(datas, {}))))
    elif argv[0] == "background":
        collect_background(Path(argv[2]))
    elif argv[0] == "variants":
        paths = sorted(Path(argv[1]).glob("*.npz"))
        for alpha, lam, kw in VARIANTS:
            figs = validation.figures([rescored(p, alpha, lam) for p in paths], kw)
            print(f"alpha {alpha} lam {lam} {kw}: " + " ".join(
                f"{n}: {f['unknown_at_end']:.2f}/{f['unknown_at_50']:.2f}/{f['known_acc_at_end']:.3f}/"
                f"{f['known_unknown_samples']:.3f}" for n, f in figs.items()), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
