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


def _packed_outer(x: np.ndarray, iu: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return np.outer(x, x)[iu]


class _Stack:
    """All tubes of a recognizer in padded arrays (labels × n_max × channels), ready for one update.

    δᵀIδ and ‖δ‖² are expanded as xᵀIx − 2xᵀIμ + μᵀIμ and ‖x‖² − 2x·μ + ‖μ‖², so an
    update is one or two matrix–vector products over all cells instead of a batched
    solve. The quaternion of an observation enters with a sign s per cell (the
    hemisphere of μ), so the terms odd in q are kept apart and multiplied by s.
    Positions are taken relative to ``origin`` (the centroid of the tubes) to keep the
    expansion's cancellation small.
    """

    def __init__(self, tubes: list[FlowTube]) -> None:
        T = len(tubes)
        n_max = max(t.n_steps for t in tubes)
        d = tubes[0].n_channels
        k = self.k = tubes[0].n_dims
        self.orientation = tubes[0].has_orientation
        self.lengths = np.array([t.n_steps for t in tubes])
        self.origin = np.zeros(d)
        self.origin[:k] = np.mean(np.concatenate([t.positions for t in tubes]), axis=0)
        mean = np.empty((T, n_max, d))
        inv = np.empty((T, n_max, d, d))
        log_norm = np.zeros((T, n_max))
        self.t_mean = np.zeros((T, n_max))
        self.inv_t_std = np.ones((T, n_max))
        self.log_t_std = np.full((T, n_max), np.inf)   # +inf masks the padding out of argmin
        for i, tube in enumerate(tubes):
            n = tube.n_steps
            mean[i, :n], mean[i, n:] = tube.mean - self.origin, tube.mean[-1] - self.origin
            inv[i, :n], inv[i, n:] = tube.inv, tube.inv[-1]
            log_norm[i, :n], log_norm[i, n:] = tube.log_norm, tube.log_norm[-1]
            self.t_mean[i, :n] = tube.time_mean
            self.inv_t_std[i, :n] = 1.0 / tube.time_std
            self.log_t_std[i, :n] = np.log(tube.time_std)
        cells = T * n_max
        mean = mean.reshape(cells, d)
        inv = inv.reshape(cells, d, d)
        Imu = np.einsum("nij,nj->ni", inv, mean)
        even = np.arange(k) if self.orientation else np.arange(d)
        odd = np.arange(k, d)
        # packed quadratic coefficients: off-diagonal pairs counted twice
        def packed(rows: np.ndarray, cols: np.ndarray, same: bool) -> np.ndarray:
            if same:
                iu = np.triu_indices(len(rows))
                block = inv[:, rows[:, None], rows[None, :]]
                return (block * (2.0 - np.eye(len(rows))))[:, iu[0], iu[1]]
            return 2.0 * inv[:, rows[:, None], cols[None, :]].reshape(cells, -1)
        self.iu_even = np.triu_indices(len(even))
        m1 = [packed(even, even, True)]
        if self.orientation:
            self.iu_odd = np.triu_indices(4)
            m1.append(packed(odd, odd, True))
        # rows of M1 @ v1: the even part of δᵀIδ − μᵀIμ, and −2 x_even·μ_even
        lin_maha = -2.0 * Imu[:, even]
        lin_sq = -2.0 * mean[:, even]
        quad = np.hstack(m1)
        zeros = np.zeros_like(quad)
        self.M1 = np.vstack([np.hstack([quad, lin_maha]), np.hstack([zeros, lin_sq])])
        self.base_maha = (np.einsum("ni,ni->n", mean, Imu)).reshape(T, n_max)
        self.base_sq = np.sum(mean ** 2, axis=1).reshape(T, n_max)
        self.log_norm = log_norm
        if self.orientation:
            # rows of M2 @ v2: the odd part of δᵀIδ (to be multiplied by s), and μ_q·q
            cross = packed(even, odd, False)
            self.M2 = np.vstack([np.hstack([cross, -2.0 * Imu[:, odd]]),
                                 np.hstack([np.zeros_like(cross), mean[:, odd]])])
        self.shape = (T, n_max)

    def local_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Euclidean distance ``c`` and log density ``g`` of observation ``x (d,)``, both (T, n_max)."""
        x = x - self.origin
        T, n = self.shape
        if not self.orientation:
            r = (self.M1 @ np.concatenate([_packed_outer(x, self.iu_even), x])).reshape(2, T, n)
            maha, sq = r[0] + self.base_maha, r[1] + self.base_sq + x @ x
        else:
            p, q = x[:self.k], x[self.k:]
            v1 = np.concatenate([_packed_outer(p, self.iu_even), _packed_outer(q, self.iu_odd), p])
            r1 = (self.M1 @ v1).reshape(2, T, n)
            r2 = (self.M2 @ np.concatenate([np.outer(p, q).ravel(), q])).reshape(2, T, n)
            s = np.where(r2[1] < 0, -1.0, 1.0)
            maha = r1[0] + s * r2[0] + self.base_maha
            sq = r1[1] - 2.0 * s * r2[1] + self.base_sq + x @ x
        return np.sqrt(np.maximum(sq, 0.0)), self.log_norm - 0.5 * np.maximum(maha, 0.0)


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
            self._acc = _first_column(c, g)
        else:
            self._acc = _advance(*self._acc, c, g)
        D, SL = self._acc
        self._steps += 1
        # n*: smallest distance weighted by the elapsed time's density (log domain; p/max(p) cancels)
        z = (elapsed - st.t_mean) * st.inv_t_std
        score = np.log(c + 1e-300) + 0.5 * z * z + st.log_t_std
        n_star = np.argmin(score, axis=1)
        rows = np.arange(len(self.labels))
        S, L = SL[0, rows, n_star + 1], SL[1, rows, n_star + 1]
        ll = S / L + self._log_count + np.log((n_star + 1) / st.lengths)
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


def _first_column(c: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Accumulators after the first observation: only moves along the tube from cell 0.

    ``D (T, n_max + 1)`` cumulative costs and ``SL (2, T, n_max + 1)`` the sum of log
    densities and the length of each cell's best path; column 0 is a sentinel
    (D = inf, S = L = 0) so the diagonal predecessor needs no shifted copy.
    """
    T, n = c.shape
    D = np.empty((T, n + 1))
    SL = np.zeros((2, T, n + 1))
    D[:, 0] = np.inf
    D[:, 1:] = np.cumsum(c, axis=1)
    SL[0, :, 1:] = np.cumsum(g, axis=1)
    SL[1, :, 1:] = np.arange(1, n + 1)
    return D, SL


def _advance(D_old: np.ndarray, SL_old: np.ndarray, c: np.ndarray, g: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """One DTW column for every tube (arrays as in :func:`_first_column`).

    Predecessors of cell (n, j): the diagonal (n−1, j−1), then (n, j−1), then
    (n−1, j); ties resolve in that order, as :func:`pft.dtw.backtrack` does.
    """
    T, n = c.shape
    diag, same = D_old[:, :-1], D_old[:, 1:]
    use_diag = diag <= same
    a = np.minimum(diag, same)
    SL_a = np.where(use_diag, SL_old[:, :, :-1], SL_old[:, :, 1:])
    cs = np.cumsum(c, axis=1)
    v = a - cs + c
    cm = np.minimum.accumulate(v, axis=1)
    idx = np.arange(n)
    # the last m <= n entered from a[m]; cells m+1..n follow the tube within this column
    src = np.maximum.accumulate(np.where(v <= cm, idx, 0), axis=1)
    flat = (src + (np.arange(T) * n)[:, None]).ravel()
    gs = np.cumsum(g, axis=1)
    D = np.empty_like(D_old)
    D[:, 0] = np.inf
    D[:, 1:] = cs + cm
    SL = np.empty_like(SL_old)
    SL[:, :, 0] = 0.0
    SL[0, :, 1:] = SL_a[0].ravel()[flat].reshape(T, n) + gs - (gs - g).ravel()[flat].reshape(T, n)
    SL[1, :, 1:] = SL_a[1].ravel()[flat].reshape(T, n) + (idx - src + 1)
    return D, SL
