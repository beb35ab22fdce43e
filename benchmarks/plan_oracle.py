"""An oracle of online plan recognition in the 2-D plan world: how many samples' activity can be told at all.

For every test trial of ``pft bench plan-recognition`` the oracle draws :data:`ORACLE_TRIALS` fresh
trials of *every* plan in the test's own scene (its objects and its effector start, read off its first
sample: the generator's true distribution there, which no recognizer is given), each with its true
activity labels. After each sample it labels the test (causal: the samples so far only):

- the activity: k-NN over the effector's path. The last :data:`WINDOW` samples are compared, sample
  for sample, with every reference's samples ending at the same time shifted by up to :data:`LAG`
  samples either way (each reference at its best shift, held still before its start and after its
  end): the mean squared distance of the two paths each taken relative to its last sample, plus
  :data:`ANCHOR` times the squared distance of those last samples, plus :data:`HISTORY` times the
  open-end DTW cost of the whole prefix (:func:`benchmarks.prefix_oracle.prefix_costs`, so that what
  happened before the window counts). The label is the activity most of the :data:`K_NEAREST`
  nearest references have at their shifted sample. The window keeps the timing that DTW throws away:
  inside a still phase only how the hand slowed, and how long it has been still, say where the
  boundary is;
- the plan: the plan most of the references that voted for that activity belong to (so that the
  plan and the activity are one reading, as a recognizer's best plan and its current activity are).

What it gets wrong estimates what no recognizer of these trials can tell: an estimate, not a proof (a
better classifier of the same prefixes could beat k-NN by a little; one learned from demonstrations
in other scenes does not see this scene's own distribution). Window, k and the weights were chosen on
the validation seeds' test trials (``--seed`` 5 and 6), not on the default run's.
"""

from __future__ import annotations

import numpy as np

from benchmarks.prefix_oracle import prefix_costs

ORACLE_TRIALS = 150  # fresh trials per plan and test scene
WINDOW = 10          # samples of the recent path compared
LAG = 30             # samples a reference may be shifted either way
K_NEAREST = 9        # references that vote
ANCHOR = 0.1         # weight of where the hand is now against the shape of its recent path
HISTORY = 0.03       # weight of the whole prefix's DTW cost against the recent path's


def scene(traj):
    """The plans2d environment and effector start of ``traj``'s first sample (with their sensor noise)."""
    from pft.datasets.world2d import NAMES, Environment
    P = traj.P[0]
    return Environment(box=P[NAMES.index("box")], bin=P[NAMES.index("bin")], ball=P[NAMES.index("ball")]), P[0]


def references(trial, n: int, rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``n`` fresh trials of every plan in ``trial``'s scene: (plan, effector path (n_i, 2), activity
    label per sample (n_i,) of str)."""
    from pft.datasets.plans2d import PLANS, perform
    from pft.plan import step_labels

    env, start = scene(trial.traj)
    out = []
    for plan, acts in PLANS.items():
        for _ in range(n):
            traj, keys = perform(acts, env, start, rng=rng)
            out.append((plan, traj.P[:, 0], np.array(acts)[step_labels(keys, traj.n_steps)]))
    return out


def window_match(x: np.ndarray, y: np.ndarray, window: int = WINDOW, lag: int = LAG, anchor: float = ANCHOR
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``x (m, d)``'s last ``window`` samples up to each sample against ``y (n, d)``'s at every shift
    ``-lag..lag`` (``y`` clamped to its ends): per sample ``(m,)`` the least cost and the index of ``y``
    matched to that sample at the best shift. Cost: the mean squared distance between the two paths
    each taken relative to its last sample (the shape and timing of the recent motion), plus
    ``anchor`` times the squared distance between those last samples (where it is)."""
    m, n = len(x), len(y)
    idx = np.clip(np.arange(m)[None, :] + np.arange(-lag, lag + 1)[:, None], 0, n - 1)   # (2·lag + 1, m)
    e = x[None] - y[idx]                                                               # (L, m, d)
    count = np.minimum(np.arange(1, m + 1), window)

    def windowed(v: np.ndarray) -> np.ndarray:
        c = np.cumsum(v, axis=1)
        return (c - np.concatenate([np.zeros_like(c[:, :window]), c[:, :-window]], axis=1)[:, :m]) / (
            count[None, :, None] if v.ndim == 3 else count[None])
    mean_e, mean_sq = windowed(e), windowed((e ** 2).sum(axis=-1))
    now = (e ** 2).sum(axis=-1)
    cost = mean_sq - 2.0 * (e * mean_e).sum(axis=-1) + now + anchor * now
    best = np.argmin(cost, axis=0)
    return cost[best, np.arange(m)], idx[best, np.arange(m)]


def oracle_labels(trial, refs: list[tuple[str, np.ndarray, np.ndarray]], k: int = K_NEAREST,
                  window: int = WINDOW, lag: int = LAG, anchor: float = ANCHOR, history: float = HISTORY
                  ) -> tuple[list[str], list[str]]:
    """Per sample of ``trial`` the oracle's activity and plan (see the module docstring)."""
    x = trial.traj.P[:, 0]
    matched = [window_match(x, y, window, lag, anchor) for _, y, _ in refs]
    past = np.stack([prefix_costs(x, y) for _, y, _ in refs])                    # (n_refs, m)
    cost = np.stack([c for c, _ in matched]) + history * past                    # (n_refs, m)
    label = np.stack([lab[j] for (c, j), (_, _, lab) in zip(matched, refs)])      # (n_refs, m)
    plan_of = np.array([p for p, _, _ in refs])
    near = np.argsort(cost, axis=0, kind="stable")[:k]
    acts, plans = [], []
    for i in range(len(x)):
        votes = label[near[:, i], i]
        names, counts = np.unique(votes, return_counts=True)
        top = set(names[counts == counts.max()])
        act = next(v for v in votes if v in top)   # a tie goes to the nearest
        voters = plan_of[near[:, i]][votes == act]
        names, counts = np.unique(voters, return_counts=True)
        top = set(names[counts == counts.max()])
        acts.append(str(act))
        plans.append(str(next(v for v in voters if v in top)))
    return acts, plans
