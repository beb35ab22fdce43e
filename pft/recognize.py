"""Online recognition (thesis Alg. 5.1, sec. 5.1–5.3) with incremental DTW.

For every tube ℓ and every new observation x (the effector pose in the
tube's layout, :func:`pft.tube.layout`: position, velocity for tubes with
velocity channels, quaternion for tubes with orientation), one update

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

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property
from typing import Iterator, Mapping

import numpy as np

from . import _kernels
from .library import UNKNOWN, TaskLibrary
from .trajectory import State, Trajectory
from .tube import VELOCITY_TIME, FlowTube, layout

TAU = -1000.0
VELOCITY_CLIP = 3.0   # observed speed at most this many times the fastest tube's mean speed
HISTORY_CAPACITY = 64   # initial samples of the velocity ring (doubled when a stream needs more)
_T, _ELAPSED, _N_STAR, _LL = 2, 22, 30, 31   # the per-call arguments' places in pft._kernels.step
BACKENDS = ("auto", "numba", "numpy")


def _check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "numba" and not _kernels.AVAILABLE:
        raise ValueError("backend: 'numba' requested but numba is not installed")
    if backend == "auto":
        return "numba" if _kernels.AVAILABLE else "numpy"
    return backend


@dataclass(frozen=True, eq=False)
class RecognitionResult:
    """What the recognizer believes after one observation.

    The per-label values are kept as arrays (``labels``, ``ll``, ``n_star``,
    ``lengths``, in one order) and offered as dicts on first access, so an
    update does not pay for dicts nobody reads.

    Attributes
    ----------
    t : float, elapsed time of the episode, seconds
    step : int, observations so far in the episode (1 after the first)
    best : str, the most likely label (possibly ``"unknown"``)
    loglik : dict, log likelihood of every label and of ``"unknown"``
    progress : dict, matched progress ``(n* + 1)/N`` in 0..1 of every label's tube
    matched : dict, the matched tube step ``n*`` (0-based) of every label
    """

    t: float
    step: int
    best: str
    labels: tuple[str, ...]
    ll: np.ndarray          # (n_labels,) log likelihoods
    unknown: float          # log likelihood of "unknown"
    n_star: np.ndarray      # (n_labels,) matched steps
    lengths: np.ndarray     # (n_labels,) tube lengths

    @cached_property
    def loglik(self) -> dict[str, float]:
        out = dict(zip(self.labels, self.ll.tolist()))
        out[UNKNOWN] = self.unknown
        return out

    @cached_property
    def progress(self) -> dict[str, float]:
        return dict(zip(self.labels, ((self.n_star + 1) / self.lengths).tolist()))

    @cached_property
    def matched(self) -> dict[str, int]:
        return dict(zip(self.labels, self.n_star.tolist()))


def _result(t: float, step: int, best: str, labels: tuple[str, ...], ll: np.ndarray, unknown: float,
            n_star: np.ndarray, lengths: np.ndarray) -> RecognitionResult:
    """``RecognitionResult(...)`` for the hot path: filled in one dict update, about twice as fast as
    the per-field ``object.__setattr__`` of a frozen dataclass' ``__init__``."""
    result = object.__new__(RecognitionResult)
    result.__dict__.update(t=t, step=step, best=best, labels=labels, ll=ll, unknown=unknown, n_star=n_star,
                           lengths=lengths)
    return result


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
        self.n_dims = tubes[0].n_dims
        self.velocity = tubes[0].has_velocity
        self.orientation = tubes[0].has_orientation
        k = self.k = layout(self.n_dims, self.velocity, self.orientation)[1]   # the first quaternion channel
        # velocity of an observation: against the newest earlier sample at least 0.9 tube steps back
        # (the previous one at the demonstrations' rate, despite jitter; several back on faster streams)
        periods = [t.duration / max(t.n_steps - 1, 1) for t in tubes]
        self.min_dt = 0.9 * float(np.median(periods))
        self.zero_velocity = np.zeros(self.n_dims)
        self.zero_velocity.setflags(write=False)
        # a glitch (a jump in position) must not weigh more than the position error it comes from:
        # observed speeds are clipped to VELOCITY_CLIP times the fastest mean speed of any tube
        self.max_speed = VELOCITY_CLIP * max((float(np.max(np.linalg.norm(t.velocities, axis=1)))
                                              for t in tubes if t.has_velocity), default=np.inf)
        self.lengths = np.array([t.n_steps for t in tubes])
        self.origin = np.zeros(d)
        self.origin[:self.n_dims] = np.mean(np.concatenate([t.positions for t in tubes]), axis=0)
        mean = np.empty((T, n_max, d))
        inv = np.empty((T, n_max, d, d))
        log_norm = np.empty((T, n_max))
        # n* score terms: ½((t − μ_t)/σ_t)² = (t·a − b)² with a = √½/σ_t, b = a·μ_t
        self.time_a = np.zeros((T, n_max))
        self.time_b = np.zeros((T, n_max))
        self.log_t_std = np.full((T, n_max), np.inf)   # +inf masks the padding out of argmin
        for i, tube in enumerate(tubes):
            n = tube.n_steps
            mean[i, :n], mean[i, n:] = tube.mean - self.origin, tube.mean[-1] - self.origin
            inv[i, :n], inv[i, n:] = tube.inv, tube.inv[-1]
            log_norm[i, :n], log_norm[i, n:] = tube.log_norm, tube.log_norm[-1]
            self.time_a[i, :n] = np.sqrt(0.5) / tube.time_std
            self.time_b[i, :n] = self.time_a[i, :n] * tube.time_mean
            self.log_t_std[i, :n] = np.log(tube.time_std)
        # channel-major copies for the compiled kernel
        iu = np.triu_indices(d)
        self.inv_packed = np.ascontiguousarray(np.moveaxis((inv * (2.0 - np.eye(d)))[:, :, iu[0], iu[1]], 2, 1))
        self.mean_cm = np.ascontiguousarray(np.moveaxis(mean, 2, 1))
        self.log_norm = log_norm
        self.scratch = np.empty((d + 5, n_max))
        self.shape = (T, n_max)
        self._padded = (mean, inv)   # for the numpy path's expansion, built on its first use
        self.M1 = self.M2 = None

    def _expand(self) -> None:
        """The numpy path's matrices ``M1``, ``M2`` (the compiled kernel does not need them)."""
        mean, inv = self._padded
        log_norm, k = self.log_norm, self.k
        T, n_max, d = mean.shape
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
            m1.append(packed(odd, odd, True))
        # M1 @ [v1, 1, ‖x‖²] = [the even part of g, the even part of ‖δ‖²]; the constant
        # column carries G − ½μᵀIμ and ‖μ‖².
        quad = np.hstack(m1)
        const_g = log_norm.reshape(cells) - 0.5 * np.einsum("ni,ni->n", mean, Imu)
        const_sq = np.sum(mean ** 2, axis=1)
        # one more column multiplies ‖x‖², which only the ‖δ‖² rows need
        g_rows = np.hstack([-0.5 * quad, Imu[:, even], const_g[:, None], np.zeros((cells, 1))])
        sq_rows = np.hstack([np.zeros_like(quad), -2.0 * mean[:, even], const_sq[:, None], np.ones((cells, 1))])
        self.M1 = np.vstack([g_rows, sq_rows])
        if self.orientation:
            # M2 @ v2 = [the odd part of g (times s), 2 μ_q·q]; s = sign(μ_q·q)
            cross = packed(even, odd, False)
            self.M2 = np.vstack([np.hstack([-0.5 * cross, Imu[:, odd]]),
                                 np.hstack([np.zeros_like(cross), 2.0 * mean[:, odd]])])
            self.iu_odd = np.triu_indices(4)

    def local_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Euclidean distance ``c`` and log density ``g`` of observation ``x (d,)``, both (T, n_max)."""
        if self.M1 is None:
            self._expand()
        x = x - self.origin
        T, n = self.shape
        if not self.orientation:
            g, sq = (self.M1 @ np.concatenate([_packed_outer(x, self.iu_even), x, [1.0, x @ x]])).reshape(2, T, n)
        else:
            p, q = x[:self.k], x[self.k:]
            v1 = np.concatenate([_packed_outer(p, self.iu_even), _packed_outer(q, self.iu_odd), p, [1.0, x @ x]])
            g, sq = (self.M1 @ v1).reshape(2, T, n)
            h, dot2 = (self.M2 @ np.concatenate([np.outer(p, q).ravel(), q])).reshape(2, T, n)
            g = g + np.where(dot2 < 0, -h, h)
            sq = sq - np.abs(dot2)
        return np.sqrt(np.abs(sq)), g


class Recognizer:
    """ONLINERECOGNITION over the tasks of a library in one environment.

    Parameters
    ----------
    library : TaskLibrary
    initial_state : State, the environment ``T(0)`` of the episode
    tau : float, threshold τ of the unknown class
    labels : sequence of str, optional subset of the library's labels
    backend : ``"auto"`` (the compiled kernel where numba is installed), ``"numba"`` or ``"numpy"``
    """

    def __init__(self, library: TaskLibrary, initial_state: State, *, tau: float = TAU,
                 labels: list[str] | None = None, backend: str = "auto") -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"library: expected a TaskLibrary, got {type(library).__name__}")
        if len(library) == 0:
            raise ValueError("library: the library has no tasks to recognize")
        self._library = library
        self._backend = _check_backend(backend)
        tubes = library.tubes_from_here(initial_state, labels)
        counts = library.counts()
        self._setup(tubes, {lb: counts[lb] for lb in tubes}, tau)

    @classmethod
    def from_tubes(cls, tubes: Mapping[str, FlowTube], counts: Mapping[str, int] | None = None, *,
                   tau: float = TAU, backend: str = "auto") -> "Recognizer":
        """A recognizer over given tubes; ``counts`` are the training counts #ℓ (equal by default)."""
        if not tubes:
            raise ValueError("tubes: at least one tube is needed")
        self = cls.__new__(cls)
        self._library = None
        self._backend = _check_backend(backend)
        counts = dict(counts) if counts is not None else {lb: 1 for lb in tubes}
        missing = set(tubes) - set(counts)
        if missing:
            raise ValueError(f"counts: no training count for {sorted(missing)}")
        self._setup(dict(tubes), counts, tau)
        return self

    def _setup(self, tubes: dict[str, FlowTube], counts: Mapping[str, int], tau: float) -> None:
        layouts = {(t.n_dims, t.has_velocity, t.has_orientation) for t in tubes.values()}
        if len(layouts) != 1:
            raise ValueError(f"tubes: all tubes must share one channel layout, got {sorted(layouts)}")
        if not np.isfinite(tau):
            raise ValueError(f"tau: expected a finite threshold, got {tau}")
        self.tubes = tubes
        self.labels = list(tubes)
        self._label_tuple = tuple(self.labels)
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
        # the compiled kernel writes each column into the buffer the previous one is not in
        self._buffers = tuple(tuple(np.zeros(self._stack.shape) for _ in range(3)) for _ in range(2))
        self._t0 = None
        self._steps = 0
        self._history: deque[tuple[float, np.ndarray]] = deque()
        # the compiled path's copy of that history: a ring grown on demand, and its [head, count]
        self._ring_t = np.empty(HISTORY_CAPACITY)
        self._ring_p = np.empty((HISTORY_CAPACITY, self._stack.n_dims))
        self._ring = np.zeros(2, dtype=np.int64)
        self._x = np.empty(self._stack.mean_cm.shape[1])
        self._pose = np.empty(self._stack.n_dims + 4)
        self._entry = None
        self._arg_lists: dict[tuple[int, bool], list] = {}

    def observation(self, state: State) -> np.ndarray:
        """The pose vector (n_channels,) of ``state``'s effector; with velocity channels this also
        records the sample for the next one's velocity."""
        st = self._stack
        if state.P.shape[-1] != st.n_dims:
            raise ValueError(f"state: positions have {state.P.shape[-1]} dimensions, the tubes {st.n_dims}")
        p = np.asarray(state.P[0], dtype=float)
        if not (math.isfinite(float(p.sum())) and (not st.orientation or math.isfinite(float(state.Q[0].sum())))):
            raise ValueError("state: the effector pose has non-finite values")   # NaN and ±inf survive a sum
        parts = [p]
        if st.velocity:
            parts.append(self._velocity(state.t, p))
        if st.orientation:
            parts.append(state.Q[0])
        return np.concatenate(parts) if len(parts) > 1 else p

    def _velocity(self, t: float, p: np.ndarray) -> np.ndarray:
        """Backward difference × VELOCITY_TIME against the newest sample ≥ ``min_dt`` earlier (0 if none),
        so a stream faster than the demonstrations is differenced over about a tube step; the speed
        is clipped at ``VELOCITY_CLIP`` times the fastest tube's."""
        hist, min_dt = self._history, self._stack.min_dt
        # keep hist[0] the newest sample at least min_dt old: amortized O(1) however fast the stream
        while len(hist) > 1 and t - hist[1][0] >= min_dt:
            hist.popleft()
        v = self._stack.zero_velocity   # read-only; the caller concatenates it into a new array
        if hist and t - hist[0][0] >= min_dt:
            te, pe = hist[0]
            v = (p - pe) / (t - te) * VELOCITY_TIME
            speed = float(np.sqrt(v @ v))
            if speed > self._stack.max_speed:
                v *= self._stack.max_speed / speed
        hist.append((t, p))
        return v

    def update(self, state: State) -> RecognitionResult:
        """Take one observation and return the posterior log likelihoods."""
        if not isinstance(state, State):
            raise TypeError(f"state: expected a pft.State, got {type(state).__name__}")
        if self._t0 is None:
            t0 = state.t
        else:
            t0 = self._t0
        elapsed = state.t - t0
        if self._backend == "numba":
            n_star, ll, top = self._kernel_step(state, elapsed)
        else:
            x = self.observation(state)
            n_star, S, L = self._numpy_step(x, elapsed)
            ll = S / L + self._log_count + np.log((n_star + 1) / self._stack.lengths)
            top = int(np.argmax(ll))
        self._t0 = t0
        self._steps += 1
        unknown = self.tau - float(ll[top])
        best = UNKNOWN if unknown > ll[top] else self.labels[top]
        return _result(float(elapsed), self._steps, best, self._label_tuple, ll, unknown, n_star,
                       self._stack.lengths)

    def _numpy_step(self, x: np.ndarray, elapsed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n*, and the path sum and length at n*, of every tube (the reference path)."""
        st = self._stack
        c, g = st.local_terms(x)
        self._acc = _first_column(c, g) if self._acc is None else _advance(*self._acc, c, g)
        D, SL = self._acc
        # n*: smallest distance weighted by the elapsed time's density (log domain; p/max(p) cancels)
        w = elapsed * st.time_a - st.time_b
        score = np.log(c + 1e-300) + w * w + st.log_t_std
        n_star = np.argmin(score, axis=1)
        rows = np.arange(len(self.labels))
        return n_star, SL[0, rows, n_star + 1], SL[1, rows, n_star + 1]

    def _kernel_step(self, state: State, elapsed: float) -> tuple[np.ndarray, np.ndarray, int]:
        """n*, the log likelihoods and the index of the largest, in one compiled call
        (:func:`pft._kernels.step`: the observation, its velocity and the DTW column of every tube)."""
        st = self._stack
        if state.P.shape[-1] != st.n_dims:
            raise ValueError(f"state: positions have {state.P.shape[-1]} dimensions, the tubes {st.n_dims}")
        if self._ring[1] == len(self._ring_t):
            self._grow_ring()
        first = self._acc is None
        new = 1 if self._acc is self._buffers[0] else 0
        args = self._args(new, first)
        # copied into our own float64 vector whatever the caller's dtypes: the bound entry point does
        # not check types
        pose, n = self._pose, st.n_dims
        pose[:n] = state.P[0]
        pose[n:] = state.Q[0]
        args[_T], args[_ELAPSED] = float(state.t), float(elapsed)
        n_star = args[_N_STAR] = np.empty(len(self.labels), dtype=np.int64)
        ll = args[_LL] = np.empty(len(self.labels))
        if self._entry is None:
            self._entry = _kernels.bind(_kernels.step, tuple(args))
        top = self._entry(*args)
        if top < 0:
            raise ValueError("state: the effector pose has non-finite values")
        self._acc = self._buffers[new]
        return n_star, ll, top

    def _args(self, new: int, first: bool) -> list:
        """The argument list of :func:`pft._kernels.step` writing into buffer set ``new``; only the
        pose, times and outputs change between calls, so the two lists are built once per episode."""
        key = (new, first)
        args = self._arg_lists.get(key)
        if args is None:
            st = self._stack
            out = self._buffers[new]
            old = out if first else self._buffers[1 - new]   # not read on the first column
            args = [self._pose, st.n_dims, 0.0, st.velocity, self._ring_t, self._ring_p, self._ring, st.min_dt,
                    st.max_speed, VELOCITY_TIME, st.origin, self._x, st.mean_cm, st.inv_packed, st.log_norm,
                    st.lengths, st.k, st.orientation, old[0], old[1], old[2], first, 0.0, st.time_a,
                    st.time_b, st.log_t_std, self._log_count, out[0], out[1], out[2], None, None, st.scratch]
            self._arg_lists[key] = args
        return args

    def _grow_ring(self) -> None:
        """Double the velocity ring, oldest sample first (same dtypes, so the bound kernel still fits)."""
        head, count = self._ring
        order = (head + np.arange(count)) % len(self._ring_t)
        self._ring_t = np.concatenate([self._ring_t[order], np.empty(count)])
        self._ring_p = np.concatenate([self._ring_p[order], np.empty((count, self._stack.n_dims))])
        self._ring[:] = (0, count)
        self._arg_lists.clear()

    def run(self, traj: Trajectory) -> Iterator[RecognitionResult]:
        """Reset, then yield one result per sample of ``traj``."""
        self.reset()
        for state in traj.states():
            yield self.update(state)


def _row_cumsum(x: np.ndarray) -> np.ndarray:
    """Cumulative sums along axis 1 of ``x (T, n)``, via one flat cumsum (faster than axis=1)."""
    flat = np.cumsum(x.ravel()).reshape(x.shape)
    flat[1:] -= flat[:-1, -1:]
    return flat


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
    D[:, 1:] = _row_cumsum(c)
    SL[0, :, 1:] = _row_cumsum(g)
    SL[1, :, 1:] = np.arange(1, n + 1)
    return D, SL


def _advance(D_old: np.ndarray, SL_old: np.ndarray, c: np.ndarray, g: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """One DTW column for every tube (arrays as in :func:`_first_column`).

    Predecessors of cell (n, j): the diagonal (n−1, j−1), then (n, j−1), then
    (n−1, j); ties resolve in that order, as :func:`pft.dtw.backtrack` does.
    A cell n entered from a[m] and then along the tube to n has
    ``S = S_a[m] + Σ_{m..n} g = (S_a − G + g)[m] + G[n]`` with ``G`` the prefix
    sums of g, and ``L = (L_a − m)[m] + n + 1``.
    """
    T, n = c.shape
    diag, same = D_old[:, :-1], D_old[:, 1:]
    cs = _row_cumsum(c)
    gs = _row_cumsum(g)
    idx = np.arange(n)
    use_diag = diag <= same
    S = np.where(use_diag, SL_old[0, :, :-1], SL_old[0, :, 1:])   # path stats of a[m]
    S += g
    S -= gs
    L = np.where(use_diag, SL_old[1, :, :-1], SL_old[1, :, 1:])
    L -= idx
    v = np.minimum(diag, same)
    v -= cs
    v += c
    cm = np.minimum.accumulate(v, axis=1)
    # the last m <= n entered from a[m]; cells m+1..n follow the tube within this column
    src = np.maximum.accumulate(np.where(v <= cm, idx, 0), axis=1)
    src += (np.arange(T) * n)[:, None]
    SL = np.empty_like(SL_old)
    SL[:, :, 0] = 0.0
    np.add(S.ravel().take(src), gs, out=SL[0, :, 1:])
    np.add(L.ravel().take(src), idx + 1, out=SL[1, :, 1:])
    D = np.empty_like(D_old)
    D[:, 0] = np.inf
    np.add(cs, cm, out=D[:, 1:])
    return D, SL
