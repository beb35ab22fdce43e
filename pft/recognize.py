"""Online recognition (thesis Alg. 5.1, sec. 5.1–5.3) with incremental DTW.

For every tube ℓ and every new observation x (the effector pose, ``d`` =
n_dims [+ 4] channels), one update

1. computes the distance ``d_n = ‖x − μ_ℓ(n)‖`` and the log density
   ``g_n = G_ℓ(n) − ½ δᵀ I_ℓ(n) δ`` at every tube step n (δ = x − μ_ℓ(n),
   quaternions taken in the hemisphere of μ);
2. picks the matched step ``n* = argmin_n d_n / p_n`` with ``p_n`` the
   density of the elapsed time under the tube's time statistics (lines 2–6);
3. advances the DTW between the whole tube and the execution by one column
   (line 8). Each cell keeps, besides its cumulative cost, the sum and count
   of the log densities along its best path, so the likelihood of line 9,
   ``ll_ℓ = π_ℓ + (1/|w|) Σ_w g``, is read at cell ``n*`` without
   backtracking. DTW(PFT(1..n*), T_curr) is exactly the column's cell n*.

The cost of an update is O(tube length) per task, independent of how long
the execution has run, and all tasks are stacked into padded arrays and
updated together. Within a column the DTW recurrence
``D[n] = c[n] + min(D[n−1], a[n])`` is a running minimum:
``D[n] = S[n] + min_{m≤n}(a[m] − S[m−1])`` with ``S`` the prefix sums of
``c``, so the column needs no Python loop.

Priors (sec. 5.3): ``π_ℓ = log(#ℓ / #all) + log(n*_ℓ / N_ℓ)``. Unknown:
``ll_unknown = τ − max_ℓ ll_ℓ`` (τ = −1000 in the thesis).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Mapping

import numpy as np

from .library import UNKNOWN, TaskLibrary
from .trajectory import State, Trajectory
from .tube import FlowTube

TAU = -1000.0


@dataclass(frozen=True)
class RecognitionResult:
    """What the recognizer believes after one observation.

    Attributes
    ----------
    t : float, elapsed time of the episode, seconds
    step : int, observations so far in the episode (1 after the first)
    loglik : dict, log likelihood of every label and of ``"unknown"``
    best : str, the most likely label (possibly ``"unknown"``)
    progress : dict, matched progress ``n*/N`` in 0..1 of every label's tube
    matched : dict, the matched tube step ``n*`` (0-based) of every label
    """

    t: float
    step: int
    loglik: dict[str, float]
    best: str
    progress: dict[str, float]
    matched: dict[str, int]


class _Stack:
    """All tubes of a recognizer in padded arrays (labels × n_max × channels)."""

    def __init__(self, tubes: list[FlowTube]) -> None:
        n_max = max(t.n_steps for t in tubes)
        d = tubes[0].n_channels
        T = len(tubes)
        self.lengths = np.array([t.n_steps for t in tubes])
        self.valid = np.arange(n_max)[None, :] < self.lengths[:, None]
        self.mean = np.zeros((T, n_max, d))
        inv = np.tile(np.eye(d), (T, n_max, 1, 1))
        self.log_norm = np.zeros((T, n_max))
        self.t_mean = np.zeros((T, n_max))
        self.t_std = np.ones((T, n_max))
        for i, tube in enumerate(tubes):
            n = tube.n_steps
            self.mean[i, :n] = tube.mean
            inv[i, :n] = tube.inv
            self.log_norm[i, :n] = tube.log_norm
            self.t_mean[i, :n] = tube.time_mean
            self.t_std[i, :n] = tube.time_std
        self.k = tubes[0].n_dims
        self.orientation = tubes[0].has_orientation
        # δᵀIδ = xᵀIx − 2 xᵀ(Iμ) + μᵀIμ: two matrix–vector products per update instead of a
        # batched solve. With a quaternion sign s per cell, x = [p, s q] splits into parts.
        k = self.k
        flat = inv.reshape(T * n_max, d, d)
        self.I_flat = flat.reshape(T * n_max, d * d)
        Imu = np.einsum("nij,nj->ni", flat, self.mean.reshape(T * n_max, d))
        self.Imu = Imu
        self.muImu = np.einsum("ni,ni->n", self.mean.reshape(T * n_max, d), Imu).reshape(T, n_max)
        self.mu_sq = np.sum(self.mean ** 2, axis=2)
        if self.orientation:
            self.I_pp = flat[:, :k, :k].reshape(T * n_max, k * k)
            self.I_qq = flat[:, k:, k:].reshape(T * n_max, 16)
            self.I_pq = flat[:, :k, k:].reshape(T * n_max, k * 4)
            self.mu_q = self.mean[:, :, k:].reshape(T * n_max, 4)

    def local_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Euclidean distance ``c`` and log density ``g`` of observation ``x (d,)``, both (T, n_max)."""
        shape = self.mean.shape[:2]
        if not self.orientation:
            quad = (self.I_flat @ np.outer(x, x).ravel()).reshape(shape)
            cross = (self.Imu @ x).reshape(shape)
            sq = x @ x - 2.0 * (self.mean @ x) + self.mu_sq
        else:
            k = self.k
            p, q = x[:k], x[k:]
            s = np.where(self.mu_q @ q < 0, -1.0, 1.0)
            quad = (self.I_pp @ np.outer(p, p).ravel() + self.I_qq @ np.outer(q, q).ravel()
                    + 2.0 * s * (self.I_pq @ np.outer(p, q).ravel())).reshape(shape)
            cross = (self.Imu[:, :k] @ p + s * (self.Imu[:, k:] @ q)).reshape(shape)
            sq = (x @ x - 2.0 * (self.mean[:, :, :k] @ p) - 2.0 * s.reshape(shape) * (self.mean[:, :, k:] @ q)
                  + self.mu_sq)
        maha = np.maximum(quad - 2.0 * cross + self.muImu, 0.0)
        return np.sqrt(np.maximum(sq, 0.0)), self.log_norm - 0.5 * maha


class Recognizer:
    """ONLINERECOGNITION over the tasks of a library in one environment.

    Parameters
    ----------
    library : TaskLibrary
    initial_state : State, the environment ``T(0)`` of the episode
    tau : float, threshold τ of the unknown class
    labels : sequence of str, optional subset of the library's labels
    """

    def __init__(self, library: TaskLibrary, initial_state: State, *, tau: float = TAU,
                 labels: list[str] | None = None) -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"library: expected a TaskLibrary, got {type(library).__name__}")
        if len(library) == 0:
            raise ValueError("library: the library has no tasks to recognize")
        self._library = library
        tubes = library.tubes_from_here(initial_state, labels)
        counts = library.counts()
        self._setup(tubes, {lb: counts[lb] for lb in tubes}, tau)

    @classmethod
    def from_tubes(cls, tubes: Mapping[str, FlowTube], counts: Mapping[str, int] | None = None, *,
                   tau: float = TAU) -> "Recognizer":
        """A recognizer over given tubes; ``counts`` are the training counts #ℓ (equal by default)."""
        if not tubes:
            raise ValueError("tubes: at least one tube is needed")
        self = cls.__new__(cls)
        self._library = None
        counts = dict(counts) if counts is not None else {lb: 1 for lb in tubes}
        missing = set(tubes) - set(counts)
        if missing:
            raise ValueError(f"counts: no training count for {sorted(missing)}")
        self._setup(dict(tubes), counts, tau)
        return self

    def _setup(self, tubes: dict[str, FlowTube], counts: Mapping[str, int], tau: float) -> None:
        layouts = {(t.n_dims, t.has_orientation) for t in tubes.values()}
        if len(layouts) != 1:
            raise ValueError(f"tubes: all tubes must share one channel layout, got {sorted(layouts)}")
        if not np.isfinite(tau):
            raise ValueError(f"tau: expected a finite threshold, got {tau}")
        self.tubes = tubes
        self.labels = list(tubes)
        self.tau = float(tau)
        self._stack = _Stack(list(tubes.values()))
        total = float(sum(counts[lb] for lb in self.labels))
        self._log_count = np.log(np.array([counts[lb] for lb in self.labels], dtype=float) / total)
        self.reset()

    def reset(self, initial_state: State | None = None) -> None:
        """Start a new episode, with tubes for ``initial_state`` when given."""
        if initial_state is not None:
            if self._library is None:
                raise ValueError("initial_state: a recognizer built from tubes cannot generate new ones")
            tubes = self._library.tubes_from_here(initial_state, self.labels)
            counts = self._library.counts()
            self._setup(tubes, {lb: counts[lb] for lb in tubes}, self.tau)
            return
        self._acc = None
        self._t0 = None
        self._steps = 0

    def observation(self, state: State) -> np.ndarray:
        """The pose vector (n_channels,) of ``state``'s effector."""
        st = self._stack
        if state.P.shape[-1] != st.k:
            raise ValueError(f"state: positions have {state.P.shape[-1]} dimensions, the tubes {st.k}")
        if st.orientation:
            return np.concatenate([state.P[0], state.Q[0]])
        return np.asarray(state.P[0], dtype=float)

    def update(self, state: State) -> RecognitionResult:
        """Take one observation and return the posterior log likelihoods."""
        if not isinstance(state, State):
            raise TypeError(f"state: expected a pft.State, got {type(state).__name__}")
        x = self.observation(state)
        if not np.all(np.isfinite(x)):
            raise ValueError("state: the effector pose has non-finite values")
        if self._t0 is None:
            self._t0 = state.t
        elapsed = state.t - self._t0
        st = self._stack
        c, g = st.local_terms(x)
        if self._acc is None:
            D, S = np.cumsum(c, axis=1), np.cumsum(g, axis=1)
            L = np.broadcast_to(np.arange(1, c.shape[1] + 1, dtype=float), c.shape).copy()
        else:
            D, S, L = _advance(*self._acc, c, g)
        self._acc = (D, S, L)
        self._steps += 1
        # n*: smallest distance weighted by the elapsed time's density (log domain, p/max(p) cancels)
        z = (elapsed - st.t_mean) / st.t_std
        score = np.log(c + 1e-300) + 0.5 * z * z + np.log(st.t_std)
        score[~st.valid] = np.inf
        n_star = np.argmin(score, axis=1)
        rows = np.arange(len(self.labels))
        ll = (S[rows, n_star] / L[rows, n_star] + self._log_count + np.log((n_star + 1) / st.lengths))
        return self._result(elapsed, ll, n_star)

    def _result(self, elapsed: float, ll: np.ndarray, n_star: np.ndarray) -> RecognitionResult:
        loglik = dict(zip(self.labels, ll.tolist()))
        loglik[UNKNOWN] = self.tau - float(ll.max())
        best = max(loglik, key=loglik.__getitem__)
        lengths = self._stack.lengths
        progress = {lb: float((n + 1) / N) for lb, n, N in zip(self.labels, n_star.tolist(), lengths.tolist())}
        matched = dict(zip(self.labels, n_star.tolist()))
        return RecognitionResult(float(elapsed), self._steps, loglik, best, progress, matched)

    def run(self, traj: Trajectory) -> Iterator[RecognitionResult]:
        """Reset, then yield one result per sample of ``traj``."""
        self.reset()
        for state in traj.states():
            yield self.update(state)


def _advance(D_old: np.ndarray, S_old: np.ndarray, L_old: np.ndarray, c: np.ndarray, g: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One DTW column for every tube: arrays (T, n_max); returns the new (D, S, L).

    Predecessors of cell (n, j): diagonal (n−1, j−1), then (n, j−1), then
    (n−1, j) — ties resolved in that order, as :func:`pft.dtw.backtrack` does.
    """
    T, n = D_old.shape
    diag = np.full_like(D_old, np.inf)
    diag[:, 1:] = D_old[:, :-1]
    use_diag = diag <= D_old
    a = np.where(use_diag, diag, D_old)
    S_a = np.where(use_diag, np.pad(S_old, ((0, 0), (1, 0)))[:, :-1], S_old)
    L_a = np.where(use_diag, np.pad(L_old, ((0, 0), (1, 0)))[:, :-1], L_old)
    cs = np.cumsum(c, axis=1)
    v = a - (cs - c)
    cm = np.minimum.accumulate(v, axis=1)
    idx = np.arange(n)
    src = np.maximum.accumulate(np.where(v <= cm, idx, 0), axis=1)   # last m ≤ n entered from a[m]
    D = cs + cm
    gs = np.cumsum(g, axis=1)
    rows = np.arange(T)[:, None]
    g_before = np.take_along_axis(gs - g, src, axis=1)
    S = np.take_along_axis(S_a, src, axis=1) + gs - g_before
    L = np.take_along_axis(L_a, src, axis=1) + (idx - src + 1)
    del rows
    return D, S, L
