"""Left-to-right Gaussian HMM per label, scored online with the forward algorithm.

One :class:`hmmlearn.hmm.GaussianHMM` per label, ``n_states`` states in a
left-to-right chain (start in state 0; each state either stays or moves to
the next), full covariances, trained with Baum–Welch on the label's
demonstrations. Initial means and covariances come from cutting every
demonstration into ``n_states`` equal pieces, so state ``k`` starts as the
``k``-th piece of the motion.

Observations are positions ``x (n_dims,)``, or with ``velocity=True``
positions followed by per-step differences ``x_n − x_{n−1}`` (zero at the
first sample), ``(2·n_dims,)``. Online, each ``update(x)`` advances the
forward variables ``log α`` of every model by one sample (all labels'
states stacked into one array) and returns the log likelihood of the prefix,
``log Σ_k α_n(k)``, per label.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

MIN_COVAR = 1e-3  # hmmlearn's covariance floor, in squared units of the observations


def observations(X: np.ndarray, velocity: bool) -> np.ndarray:
    """Observation sequence ``(n_steps, n_dims)`` or ``(n_steps, 2·n_dims)`` of positions ``X``.

    >>> observations(np.array([[0.0], [1.0], [3.0]]), velocity=True)[:, 1].tolist()
    [0.0, 1.0, 2.0]
    """
    X = np.asarray(X, dtype=float)
    if not velocity:
        return X
    return np.hstack([X, np.diff(X, axis=0, prepend=X[:1])])


def _initial_model(sequences: Sequence[np.ndarray], n_states: int) -> tuple[np.ndarray, ...]:
    """Left-to-right start, transition, means and covariances from equal-length pieces of each sequence."""
    pieces = [[] for _ in range(n_states)]
    for O in sequences:
        for k, piece in enumerate(np.array_split(O, n_states)):
            pieces[k].append(piece)
    d = sequences[0].shape[1]
    means = np.array([np.concatenate(p).mean(axis=0) for p in pieces])
    covars = np.array([np.cov(np.concatenate(p).T).reshape(d, d) + MIN_COVAR * np.eye(d) for p in pieces])
    mean_len = np.mean([len(O) for O in sequences])
    stay = max(0.5, 1.0 - n_states / mean_len)  # expected dwell of mean_len / n_states samples
    transmat = np.diag(np.full(n_states, stay)) + np.diag(np.full(n_states - 1, 1.0 - stay), 1)
    transmat[-1, -1] = 1.0
    startprob = np.zeros(n_states)
    startprob[0] = 1.0
    return startprob, transmat, means, covars


class LeftRightHMM:
    """One left-to-right Gaussian HMM per label (see the module docstring).

    Parameters
    ----------
    n_states : int
        States per model.
    velocity : bool
        Append per-step position differences to the observations.
    n_iter : int
        Baum–Welch iterations.
    rng : numpy.random.Generator, int or None
        Seeds hmmlearn.
    """

    def __init__(self, *, n_states: int = 10, velocity: bool = False, n_iter: int = 10,
                 rng: np.random.Generator | int | None = None) -> None:
        if n_states < 1:
            raise ValueError(f"n_states: expected ≥ 1, got {n_states}")
        self.n_states = n_states
        self.velocity = velocity
        self.n_iter = n_iter
        self.rng = rng

    def fit(self, demos: Mapping[str, Sequence[np.ndarray]]) -> "LeftRightHMM":
        """Train one model per label on ``{label: [X (n_steps, n_dims), ...]}``; returns ``self``."""
        from hmmlearn.hmm import GaussianHMM

        if not demos:
            raise ValueError("demos: expected at least one label")
        seed = int(np.random.default_rng(self.rng).integers(2**31 - 1))
        self.labels_ = list(demos)
        self.models_ = []
        for label in self.labels_:
            seqs = [observations(X, self.velocity) for X in demos[label]]
            if any(len(O) < self.n_states for O in seqs):
                raise ValueError(f"demos[{label!r}]: every demonstration needs ≥ n_states={self.n_states} samples")
            model = GaussianHMM(n_components=self.n_states, covariance_type="full", n_iter=self.n_iter,
                                min_covar=MIN_COVAR, params="tmc", init_params="", random_state=seed)
            model.startprob_, model.transmat_, model.means_, model.covars_ = _initial_model(seqs, self.n_states)
            model.fit(np.concatenate(seqs), lengths=[len(O) for O in seqs])
            self.models_.append(model)
        self._stack_models()
        self.start()
        return self

    def _stack_models(self) -> None:
        """Per-state whitening and log normalizers of all models, ``(n_labels, n_states, ...)``."""
        with np.errstate(divide="ignore"):
            self._log_start = np.log(np.array([m.startprob_ for m in self.models_]))
        self._trans = np.array([m.transmat_ for m in self.models_])
        means = np.array([m.means_ for m in self.models_])
        covars = np.array([m.covars_ for m in self.models_])
        chol = np.linalg.cholesky(covars)
        eye = np.broadcast_to(np.eye(means.shape[-1]), covars.shape)
        self._whiten = np.linalg.solve(chol, eye)
        self._means = means
        logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
        self._log_norm = -0.5 * (means.shape[-1] * np.log(2.0 * np.pi) + logdet)

    def start(self) -> None:
        """Begin a new motion."""
        self._log_alpha = None
        self._prev = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """Add position sample ``x (n_dims,)``; returns the prefix log likelihood per label ``(n_labels,)``."""
        if not hasattr(self, "models_"):
            raise RuntimeError("LeftRightHMM: call fit() before update()")
        x = np.asarray(x, dtype=float)
        n_dims = self._means.shape[-1] // (2 if self.velocity else 1)
        if x.shape != (n_dims,):
            raise ValueError(f"x: expected shape ({n_dims},), got {x.shape}")
        o = x
        if self.velocity:
            o = np.concatenate([x, x - (x if self._prev is None else self._prev)])
        self._prev = x
        z = np.einsum("lkij,lkj->lki", self._whiten, o - self._means)
        log_b = self._log_norm - 0.5 * np.sum(z * z, axis=-1)
        if self._log_alpha is None:
            self._log_alpha = self._log_start + log_b
        else:
            # log Σ_i α(i) A(i, j), shifted by each model's max so the exp cannot underflow everywhere
            top = np.max(self._log_alpha, axis=1, keepdims=True)
            with np.errstate(divide="ignore"):
                pred = np.log(np.einsum("li,lij->lj", np.exp(self._log_alpha - top), self._trans)) + top
            self._log_alpha = pred + log_b
        top = np.max(self._log_alpha, axis=1)
        return top + np.log(np.sum(np.exp(self._log_alpha - top[:, None]), axis=1))
