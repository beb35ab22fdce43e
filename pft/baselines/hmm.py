"""The HMM recognizer of Martin et al. (thesis sec. 7.1): one GMM-emission HMM per label, scored online.

Each label gets an ergodic HMM with Gaussian-mixture emissions (thesis
settings: 3 states, 6 diagonal Gaussians per state) trained with hmmlearn's
``GMMHMM`` Baum–Welch (:func:`baum_welch`) on that label's demonstrations.
Recognition runs the forward algorithm incrementally in log space, here
rather than in hmmlearn, which scores whole sequences only and one model at
a time: :meth:`OnlineHMM.update` advances ``log α`` of
every label's model by one sample — all models stacked into padded arrays
of shape (n_labels, n_states, ...) and updated in one vectorized step, so
one update costs O(n_labels · n_states · (n_states + n_mix · n_features))
whatever the elapsed length — and returns the log likelihood of the prefix,
``log Σ_s α_n(s)``, per label.

Features (:class:`FeatureSpec`)
-------------------------------
The thesis' HMM saw absolute positions and could not handle a changing
environment. To make the baseline fair in variable environments the
observation vector can hold, for the effector,

* its absolute position (``absolute``);
* its position relative to its own start (``start``);
* its position relative to the *initial* positions of named objects
  (``objects``);
* its displacement from its start expressed in the frame of a named object
  (``frames``): translated to the start, rotated and scaled so that the
  object's initial position is (1, 0) — the scale–translate–rotate
  normalization the thesis applies before its own models, so e.g. every
  "move to bin" runs from (0, 0) to (1, 0) whatever the environment;
* its velocity, a backward difference over the sample period (``velocity``;
  zero at the first sample), which gives the model direction of travel;
* its quaternion's four components, each sample taken in the hemisphere of
  the execution's first one (``orientation``: q and −q give one feature);
* the values of named discrete channels D, e.g. the gripper (``discrete``).

Features are standardized with one mean/std shared by all labels (so their
likelihoods are comparable). The benchmarks use ``absolute + velocity`` in
the static environment (everything else is a constant shift there) and
displacement from the start + the bin and x frames + velocity in variable
environments (plain positions relative to the objects let the models
memorize the few training environments instead of the motion).

:func:`fit_cv` chooses the state count and covariance floor by
cross-validation on the training demonstrations (method ``hmm_cv`` in the
benchmarks).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..geometry import qalign
from ..trajectory import State, Trajectory

LOG_2PI = float(np.log(2 * np.pi))


@dataclass(frozen=True)
class FeatureSpec:
    """Which effector features the observation vector holds (see the module docstring)."""

    absolute: bool = True
    start: bool = False
    objects: tuple[str, ...] = ()
    frames: tuple[str, ...] = ()
    velocity: bool = True
    orientation: bool = False
    discrete: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (self.absolute or self.start or self.objects or self.frames or self.velocity):
            raise ValueError("FeatureSpec: at least one feature must be enabled")

    def transforms(self, initial: State) -> tuple[np.ndarray, np.ndarray]:
        """Maps ``f_r = A_r (x − b_r)`` of the position features: ``A (n_refs, n_dims, n_dims)``, ``b (n_refs, n_dims)``."""
        k = initial.n_dims
        start = initial.P[0]
        eye = np.eye(k)
        A = ([eye] if self.absolute else []) + ([eye] if self.start else []) + [eye for _ in self.objects]
        b = ([np.zeros(k)] if self.absolute else []) + ([start] if self.start else [])
        b += [initial.position(name) for name in self.objects]
        for name in self.frames:
            if k != 2:
                raise ValueError(f"FeatureSpec.frames: only defined for 2-D positions, got n_dims={k}")
            v = initial.position(name) - start
            # rotate and scale so the object sits at (1, 0): the thesis' start/end normalization
            A.append(np.array([[v[0], v[1]], [-v[1], v[0]]]) / max(float(v @ v), 1e-12))
            b.append(start)
        return np.array(A).reshape(-1, k, k), np.array(b).reshape(-1, k)

    def of_positions(self, eff: np.ndarray, maps: tuple[np.ndarray, np.ndarray], prev: np.ndarray,
                     dt: np.ndarray) -> np.ndarray:
        """Features of shape (n, n_features) of effector positions ``eff (n, n_dims)``.

        ``maps`` comes from :meth:`transforms`, ``prev (n, n_dims)`` are the
        previous positions and ``dt (n,)`` the sample periods (velocity is
        zero where ``dt`` is 0).
        """
        A, b = maps
        parts = [np.einsum("rij,nrj->nri", A, eff[:, None, :] - b[None]).reshape(len(eff), -1)]
        if self.velocity:
            safe = np.where(dt > 0, dt, 1.0)
            parts.append((eff - prev) / safe[:, None] * (dt > 0)[:, None])
        return np.hstack(parts)

    def of_pose(self, Q: np.ndarray, D: Mapping[str, np.ndarray], ref: np.ndarray) -> np.ndarray:
        """The orientation and discrete features ``(n, 4 · orientation + len(discrete))`` of effector
        quaternions ``Q (n, 4)`` and channel values ``D`` (name → (n,)), ``ref (4,)`` the first quaternion."""
        parts = [qalign(np.asarray(Q, float), ref)] if self.orientation else []
        parts += [np.asarray(D[name], float).reshape(-1, 1) for name in self.discrete]
        return np.hstack(parts) if parts else np.zeros((len(Q), 0))

    def of_trajectory(self, traj: Trajectory) -> np.ndarray:
        """Features of shape (n_steps, n_features) of a whole trajectory."""
        eff = np.asarray(traj.P[:, 0], float)
        prev = np.vstack([eff[:1], eff[:-1]])
        dt = np.concatenate([[0.0], np.diff(traj.t)])
        pos = self.of_positions(eff, self.transforms(traj.initial_state()), prev, dt)
        return np.hstack([pos, self.of_pose(traj.Q[:, 0], traj.D, traj.Q[0, 0])])


class OnlineFeatures:
    """Features of one sample at a time for an execution starting in ``initial_state``."""

    def __init__(self, spec: FeatureSpec, initial_state: State) -> None:
        self.spec = spec
        self._maps = spec.transforms(initial_state)
        self._ref = np.asarray(initial_state.Q[0], float)
        self._prev: tuple[float, np.ndarray] | None = None

    def __call__(self, state: State) -> np.ndarray:
        """Feature vector of shape (n_features,) of ``state``; remembers it for the next velocity."""
        eff = np.asarray(state.P[0], float)[None]
        if self._prev is None:
            prev, dt = eff, np.zeros(1)
        else:
            prev, dt = self._prev[1][None], np.array([state.t - self._prev[0]])
        self._prev = (state.t, eff[0])
        pos = self.spec.of_positions(eff, self._maps, prev, dt)[0]
        if not (self.spec.orientation or self.spec.discrete):
            return pos
        D = {name: np.array([state.D[name]]) for name in self.spec.discrete}
        return np.concatenate([pos, self.spec.of_pose(state.Q[0][None], D, self._ref)[0]])


class _Scaler:
    """Shared standardization of features (mean 0, std 1 over all training samples)."""

    def __init__(self, X: np.ndarray) -> None:
        self.mean = X.mean(axis=0)
        self.std = np.maximum(X.std(axis=0), 1e-9)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return (X - self.mean) / self.std


def _check_demos(demos: Mapping[str, Sequence[Trajectory]]) -> dict[str, list[Trajectory]]:
    if not isinstance(demos, Mapping) or not demos:
        raise ValueError("demos: expected a non-empty mapping of label -> list of Trajectory")
    out = {}
    for label, trajs in demos.items():
        trajs = list(trajs)
        if not trajs or not all(isinstance(t, Trajectory) for t in trajs):
            raise ValueError(f"demos[{label!r}]: expected a non-empty list of Trajectory")
        out[str(label)] = trajs
    return out


def training_features(spec: FeatureSpec, demos: Mapping[str, Sequence[Trajectory]]
                      ) -> tuple[dict[str, list[Trajectory]], dict[str, list[np.ndarray]], _Scaler]:
    """Checked ``demos``, every label's feature sequences ``(n_steps, n_features)`` and their shared scaler."""
    demos = _check_demos(demos)
    feats = {label: [spec.of_trajectory(t) for t in trajs] for label, trajs in demos.items()}
    return demos, feats, _Scaler(np.vstack([X for Xs in feats.values() for X in Xs]))


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """log Σ exp along ``axis``; all ``-inf`` gives ``-inf`` without warnings (padded states)."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis=axis) + np.log(np.sum(np.exp(a - m), axis=axis))


@dataclass(frozen=True)
class GMMHMMParams:
    """A trained HMM with diagonal-Gaussian-mixture emissions.

    ``start (n_states,)``, ``trans (n_states, n_states)`` (rows sum to 1),
    ``weights (n_states, n_mix)``, ``means`` and ``covars (n_states, n_mix,
    n_features)``; ``loglik`` is the training log likelihood after each EM
    iteration (non-decreasing up to the effect of the covariance floor).
    """

    start: np.ndarray
    trans: np.ndarray
    weights: np.ndarray
    means: np.ndarray
    covars: np.ndarray
    loglik: tuple[float, ...]


def _initial_params(Xs: list[np.ndarray], n_states: int, n_mix: int, min_covar: float,
                    rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """States start as equal time pieces of every sequence; mixture means are random points of the piece."""
    pieces = [np.concatenate([p[k] for p in (np.array_split(X, n_states) for X in Xs) if len(p[k])])
              for k in range(n_states)]
    d = Xs[0].shape[1]
    means = np.empty((n_states, n_mix, d))
    covars = np.empty((n_states, n_mix, d))
    for k, piece in enumerate(pieces):
        means[k] = piece[rng.choice(len(piece), size=n_mix, replace=len(piece) < n_mix)]
        covars[k] = np.maximum(piece.var(axis=0), min_covar)
    mean_len = np.mean([len(X) for X in Xs])
    stay = max(0.5, 1.0 - n_states / mean_len)
    trans = np.full((n_states, n_states), (1.0 - stay) / max(n_states - 1, 1))
    np.fill_diagonal(trans, stay if n_states > 1 else 1.0)
    start = np.full(n_states, 1.0 / n_states)
    return start, trans, np.full((n_states, n_mix), 1.0 / n_mix), means, covars


def _floored_gmmhmm(**kwargs):
    """An hmmlearn ``GMMHMM`` whose M step floors every variance at ``min_covar`` (hmmlearn floors only at init).

    Built on call because hmmlearn is an optional dependency (the ``bench`` extra).
    """
    from hmmlearn.hmm import GMMHMM

    class FlooredGMMHMM(GMMHMM):
        def _do_mstep(self, stats):
            old = self.transmat_.copy(), self.weights_.copy(), self.means_.copy(), self.covars_.copy()
            with np.errstate(invalid="ignore", divide="ignore"):
                super()._do_mstep(stats)
            # a state or component that lost all responsibility keeps its last parameters instead of 0/0
            unused_state = ~(stats["post_sum"] > 1e-10)
            unused = ~(stats["post_mix_sum"] > 1e-10)
            self.transmat_ = np.where(~(self.transmat_.sum(axis=1) > 0)[:, None], old[0], self.transmat_)
            self.weights_ = np.where(unused_state[:, None], old[1], self.weights_)
            self.means_ = np.where(unused[..., None], old[2], self.means_)
            self.covars_ = np.where(unused[..., None], old[3], np.fmax(self.covars_, self.min_covar))

    return FlooredGMMHMM(**kwargs)


def baum_welch(Xs: Sequence[np.ndarray], n_states: int, n_mix: int, *, min_covar: float = 1e-3,
               n_iter: int = 30, tol: float = 1e-2, rng: np.random.Generator | int | None = None) -> GMMHMMParams:
    """Fit an ergodic HMM with diagonal Gaussian mixture emissions by hmmlearn's expectation–maximization.

    hmmlearn's ``GMMHMM`` runs forward–backward and re-estimates start,
    transition, mixture weights, means and variances, each variance floored
    at ``min_covar`` after every M step. Starts from
    :func:`_initial_params`; stops after ``n_iter`` iterations or when the
    log likelihood gains less than ``tol``.

    Parameters
    ----------
    Xs : sequence of ndarray of shape (n_steps_i, n_features)
    n_states, n_mix : int
    min_covar : float
        Variance floor, squared feature units.
    """
    rng = np.random.default_rng(rng)
    Xs = [np.asarray(X, float) for X in Xs]
    start, trans, weights, means, covars = _initial_params(Xs, n_states, n_mix, min_covar, rng)
    model = _floored_gmmhmm(n_components=n_states, n_mix=n_mix, min_covar=min_covar, covariance_type="diag",
                            n_iter=max(int(n_iter), 1), tol=tol, params="stmcw", init_params="",
                            implementation="log")
    model.n_features = Xs[0].shape[1]
    model.startprob_, model.transmat_, model.weights_, model.means_, model.covars_ = start, trans, weights, means, covars
    model.fit(np.concatenate(Xs), lengths=[len(X) for X in Xs])
    return GMMHMMParams(model.startprob_, model.transmat_, model.weights_, model.means_, model.covars_,
                        tuple(float(v) for v in model.monitor_.history))


class HMMRecognizer:
    """One GMM-HMM per label (Martin et al.); :meth:`online` gives an incremental scorer.

    Parameters
    ----------
    n_states, n_mix : int
        States per model and diagonal Gaussians per state (thesis: 3 and 6;
        ``n_mix`` is lowered for a label with fewer than 2·n_states·n_mix samples).
    min_covar : float
        Variance floor in standardized feature units, enforced at every EM step.
    features : FeatureSpec
    n_iter : int
        Baum–Welch iterations.
    rng : numpy Generator, int or None
    """

    def __init__(self, *, n_states: int = 3, n_mix: int = 6, min_covar: float = 1e-3,
                 features: FeatureSpec = FeatureSpec(), n_iter: int = 30,
                 rng: np.random.Generator | int | None = None) -> None:
        if int(n_states) < 1 or int(n_mix) < 1:
            raise ValueError(f"n_states, n_mix: expected >= 1, got {n_states}, {n_mix}")
        if not min_covar > 0:
            raise ValueError(f"min_covar: expected > 0, got {min_covar}")
        self.n_states, self.n_mix, self.min_covar = int(n_states), int(n_mix), float(min_covar)
        self.features, self.n_iter, self.rng = features, int(n_iter), rng

    def fit(self, demos: Mapping[str, Sequence[Trajectory]]) -> "HMMRecognizer":
        """Train one model per label on ``demos`` (label → trajectories); returns ``self``."""
        demos, feats, self.scaler_ = training_features(self.features, demos)
        rng = np.random.default_rng(self.rng)
        self.labels_ = list(feats)
        self.models_ = []
        for label in self.labels_:
            Xs = [self.scaler_(X) for X in feats[label]]
            n_points = sum(len(X) for X in Xs)
            n_mix = max(1, min(self.n_mix, n_points // (2 * self.n_states)))
            self.models_.append(baum_welch(Xs, self.n_states, n_mix, min_covar=self.min_covar,
                                           n_iter=self.n_iter, rng=rng))
        self._stack(self.models_)
        return self

    def _stack(self, models: list["GMMHMMParams"]) -> None:
        """Pad every model's parameters to (n_labels, n_states, n_mix, ...) arrays."""
        L, S = len(models), self.n_states
        M = max(m.weights.shape[1] for m in models)
        D = models[0].means.shape[-1]
        self.log_start_ = np.full((L, S), -np.inf)
        self.log_trans_ = np.full((L, S, S), -np.inf)
        self.log_weight_ = np.full((L, S, M), -np.inf)
        self.means_ = np.zeros((L, S, M, D))
        self.inv_var_ = np.ones((L, S, M, D))
        with np.errstate(divide="ignore"):
            for i, m in enumerate(models):
                k = m.weights.shape[1]
                self.log_start_[i] = np.log(m.start)
                self.log_trans_[i] = np.log(m.trans)
                self.log_weight_[i, :, :k] = np.log(m.weights)
                self.means_[i, :, :k] = m.means
                self.inv_var_[i, :, :k] = 1.0 / m.covars
        # log weight + Gaussian normalizer per mixture component, precomputed once
        self.log_const_ = self.log_weight_ + 0.5 * np.sum(np.log(self.inv_var_), axis=-1) - 0.5 * D * LOG_2PI

    def _check_fitted(self) -> None:
        if not hasattr(self, "labels_"):
            raise RuntimeError("HMMRecognizer: call fit() first")

    def log_emission(self, x: np.ndarray) -> np.ndarray:
        """``log b_s(x)`` of shape (n_labels, n_states) for one standardized observation ``x``."""
        diff = x - self.means_
        quad = np.einsum("lsmd,lsmd->lsm", diff * self.inv_var_, diff)
        return _logsumexp(self.log_const_ - 0.5 * quad, axis=-1)

    def online(self, initial_state: State) -> "OnlineHMM":
        """An incremental scorer for one execution starting in ``initial_state``."""
        self._check_fitted()
        return OnlineHMM(self, initial_state)

    def score(self, traj: Trajectory) -> dict[str, float]:
        """Log likelihood of the whole of ``traj`` under each label's model."""
        scorer = self.online(traj.initial_state())
        ll = None
        for state in traj.states():
            ll = scorer.update(state)
        return dict(zip(self.labels_, map(float, ll)))


class OnlineScorer(ABC):
    """What the baselines' online scorers share: the fitted model, its labels, one execution's features."""

    def __init__(self, model, initial_state: State) -> None:
        self.model = model
        self.labels = list(model.labels_)
        self._initial = initial_state
        self.reset()

    def reset(self) -> None:
        """Start the execution again from its initial state."""
        self._features = OnlineFeatures(self.model.features, self._initial)
        self._restart()

    @abstractmethod
    def _restart(self) -> None:
        """Forget the samples seen so far."""

    def best(self, loglik: np.ndarray) -> str:
        """The label of the largest of ``loglik (n_labels,)``."""
        return self.labels[int(np.argmax(loglik))]


class OnlineHMM(OnlineScorer):
    """Forward algorithm over every label's HMM, one sample per :meth:`update`."""

    def _restart(self) -> None:
        self._log_alpha = None

    def update(self, state: State) -> np.ndarray:
        """Advance by one sample; returns log p(x_1..n | label) of shape (n_labels,), in ``labels`` order."""
        m = self.model
        log_b = m.log_emission(m.scaler_(self._features(state)))
        if self._log_alpha is None:
            self._log_alpha = m.log_start_ + log_b
        else:
            self._log_alpha = _logsumexp(self._log_alpha[:, :, None] + m.log_trans_, axis=1) + log_b
        return _logsumexp(self._log_alpha, axis=1)


def _split(demos: dict[str, list[Trajectory]], folds: int) -> list[tuple[dict, dict]]:
    """``folds`` (train, held-out) splits, each label's demos dealt round-robin."""
    out = []
    for k in range(folds):
        train = {l: [t for i, t in enumerate(ts) if i % folds != k] for l, ts in demos.items()}
        test = {l: [t for i, t in enumerate(ts) if i % folds == k] for l, ts in demos.items()}
        out.append((train, test))
    return out


def fit_cv(demos: Mapping[str, Sequence[Trajectory]], *, n_states_grid: Sequence[int] = (3, 5, 8),
           min_covar_grid: Sequence[float] = (1e-3, 1e-2, 1e-1), folds: int = 3, n_mix: int = 6,
           features: FeatureSpec = FeatureSpec(), n_iter: int = 30,
           rng: np.random.Generator | int | None = None) -> HMMRecognizer:
    """An :class:`HMMRecognizer` whose state count and covariance floor are chosen by cross-validation.

    Each (n_states, min_covar) pair is trained on ``folds − 1`` parts of
    every label's demos and scored on the held-out part: first by the
    fraction of held-out demos whose whole-trajectory label is right, ties
    broken by the mean per-sample held-out log likelihood under the true
    label. The winner is refitted on all demos; ``cv_scores_`` maps each
    pair to its (accuracy, loglik).
    """
    demos = _check_demos(demos)
    folds = min(int(folds), min(len(ts) for ts in demos.values()))
    if folds < 2:
        raise ValueError("demos: cross-validation needs at least 2 demonstrations per label")
    rng = np.random.default_rng(rng)
    seed = int(rng.integers(2**31 - 1))
    scores = {}
    for n_states in n_states_grid:
        for min_covar in min_covar_grid:
            right, total, ll, n = 0, 0, 0.0, 0
            for train, test in _split(demos, folds):
                model = HMMRecognizer(n_states=n_states, n_mix=n_mix, min_covar=min_covar,
                                      features=features, n_iter=n_iter, rng=seed).fit(train)
                for label, trajs in test.items():
                    for traj in trajs:
                        s = model.score(traj)
                        right += max(s, key=s.get) == label
                        total += 1
                        ll += s[label] / len(traj)
                        n += 1
            scores[(int(n_states), float(min_covar))] = (right / total, ll / n)
    best = max(scores, key=lambda key: scores[key])
    model = HMMRecognizer(n_states=best[0], n_mix=n_mix, min_covar=best[1], features=features,
                          n_iter=n_iter, rng=seed).fit(demos)
    model.cv_scores_ = scores
    return model
