"""The GMM model of Mühlig et al. (thesis sec. 7.1): a Gaussian mixture over (time, position), BIC-sized.

Per label, every demonstration's samples become points ``(τ, x)`` with
``τ = t / T_demo`` (normalized time in [0, 1]) and ``x`` the effector
features of :class:`pft.baselines.hmm.FeatureSpec` (the thesis normalized
positions to the start and end found by its motion-variable step; the
relative features play that role here). Expectation–Maximization
(:class:`sklearn.mixture.GaussianMixture`, full covariances) is run for
1 … ``max_components`` components and the count with the lowest Bayesian
Information Criterion is kept.

As a recognizer, a prefix is scored by the conditional log likelihood
``Σ_i log p(x_i | τ_i)`` with ``τ_i = t_i / T̄`` (``T̄`` the label's mean
demo duration, since the total duration of an unfinished execution is not
known). The sum is kept running, so one update costs O(n_labels ·
n_components · n_features²) whatever the elapsed length. Since the model
only weakly encodes temporal order (through τ), it cannot tell motions that
cover the same region in a different order well apart — the thesis' point.
"""

from __future__ import annotations

import warnings
from typing import Mapping, Sequence

import numpy as np

from ..trajectory import State, Trajectory
from .hmm import LOG_2PI, FeatureSpec, OnlineScorer, _logsumexp, training_features


class GMMRecognizer:
    """One BIC-sized Gaussian mixture over (normalized time, features) per label.

    Parameters
    ----------
    max_components : int
        Largest component count tried by BIC.
    features : FeatureSpec
        Effector features (velocity off by default: Mühlig et al. model positions).
    reg_covar : float
        Covariance regularization in standardized units (sklearn's ``reg_covar``).
    rng : numpy Generator, int or None
    """

    def __init__(self, *, max_components: int = 8, features: FeatureSpec = FeatureSpec(velocity=False),
                 reg_covar: float = 1e-3, rng: np.random.Generator | int | None = None) -> None:
        if int(max_components) < 1:
            raise ValueError(f"max_components: expected >= 1, got {max_components}")
        self.max_components, self.features, self.reg_covar, self.rng = int(max_components), features, reg_covar, rng

    def fit(self, demos: Mapping[str, Sequence[Trajectory]]) -> "GMMRecognizer":
        """Fit one mixture per label (label → trajectories); returns ``self``."""
        from sklearn.mixture import GaussianMixture
        from threadpoolctl import threadpool_limits

        demos, feats, self.scaler_ = training_features(self.features, demos)
        rng = np.random.default_rng(self.rng)
        self.labels_ = list(feats)
        self.durations_ = np.array([np.mean([t.duration for t in demos[l]]) for l in self.labels_])
        mixtures, self.n_components_ = [], {}
        for label in self.labels_:
            Z = np.vstack([np.hstack([((t.t - t.t[0]) / t.duration)[:, None], self.scaler_(X)])
                           for t, X in zip(demos[label], feats[label])])
            best, best_bic = None, np.inf
            for k in range(1, min(self.max_components, len(Z) // 4) + 1):
                gm = GaussianMixture(k, covariance_type="full", reg_covar=self.reg_covar,
                                     random_state=int(rng.integers(2**31 - 1)))
                with warnings.catch_warnings(), threadpool_limits(1):  # threads only slow down tiny fits
                    warnings.simplefilter("ignore")
                    gm.fit(Z)
                bic = gm.bic(Z)
                if bic < best_bic:
                    best, best_bic = gm, bic
            mixtures.append(best)
            self.n_components_[label] = best.n_components
        self._stack(mixtures)
        return self

    def _stack(self, mixtures: list) -> None:
        """Pad to (n_labels, n_components, ...) arrays; precompute joint and time-marginal normalizers."""
        L, K = len(mixtures), max(m.n_components for m in mixtures)
        D1 = mixtures[0].means_.shape[1]
        self.log_w_ = np.full((L, K), -np.inf)
        self.means_ = np.zeros((L, K, D1))
        self.prec_chol_ = np.tile(np.eye(D1), (L, K, 1, 1))
        self.t_var_ = np.ones((L, K))
        with np.errstate(divide="ignore"):
            for i, m in enumerate(mixtures):
                k = m.n_components
                self.log_w_[i, :k] = np.log(m.weights_)
                self.means_[i, :k] = m.means_
                self.prec_chol_[i, :k] = m.precisions_cholesky_
                self.t_var_[i, :k] = m.covariances_[:, 0, 0]
        log_det = np.sum(np.log(np.diagonal(self.prec_chol_, axis1=-2, axis2=-1)), axis=-1)
        self.joint_const_ = self.log_w_ + log_det - 0.5 * D1 * LOG_2PI
        self.time_const_ = self.log_w_ - 0.5 * np.log(self.t_var_) - 0.5 * LOG_2PI

    def log_conditional(self, tau: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``log p(x | τ)`` of shape (n_labels,); ``tau (n_labels,)`` per-label normalized time."""
        z = np.concatenate([np.broadcast_to(tau[:, None, None], self.means_.shape[:2] + (1,)),
                            np.broadcast_to(x, self.means_.shape[:2] + (len(x),))], axis=-1)
        y = np.einsum("lkd,lkde->lke", z - self.means_, self.prec_chol_)
        joint = _logsumexp(self.joint_const_ - 0.5 * np.sum(y * y, axis=-1), axis=1)
        dt = tau[:, None] - self.means_[:, :, 0]
        marginal = _logsumexp(self.time_const_ - 0.5 * dt * dt / self.t_var_, axis=1)
        return joint - marginal

    def online(self, initial_state: State) -> "OnlineGMM":
        if not hasattr(self, "labels_"):
            raise RuntimeError("GMMRecognizer: call fit() first")
        return OnlineGMM(self, initial_state)


class OnlineGMM(OnlineScorer):
    """Running ``Σ log p(x_i | τ_i)`` per label, one sample per :meth:`update`."""

    def _restart(self) -> None:
        self._sum = np.zeros(len(self.labels))

    def update(self, state: State) -> np.ndarray:
        """Advance by one sample; returns the prefix log likelihood per label, shape (n_labels,)."""
        m = self.model
        x = m.scaler_(self._features(state))
        self._sum = self._sum + m.log_conditional((state.t - self._initial.t) / m.durations_, x)
        return self._sum
