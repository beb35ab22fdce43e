"""The compiled helpers of n*'s band and the progress prior (:mod:`pft.progress_prior`) that
:func:`pft._kernels.advance` calls once per tube and update: the DTW column's open end, the
furthest point's bounded advance, and a resting hand's chance of still being at a step."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def _open_end(S, L, N):  # pragma: no cover
    """The step whose best DTW path has the largest mean log density ``S/L`` (L > 0), the first on ties."""
    best = 0
    for n in range(1, N):
        if S[n] * L[best] > S[best] * L[n]:
            best = n
    return best


@njit(cache=True, nogil=True)
def _log_still_there(w):  # pragma: no cover
    """``log(2 Φ(−z))`` for ``z = √2 w > 0`` (the elapsed time's z-score at a step), else 0: the log chance
    that an execution is still at a step ``z`` standard deviations after its demonstrations were."""
    if w <= 0.0:
        return 0.0
    if w < 26.0:   # erfc(26) ≈ 6e-296, still a normal double
        return math.log(math.erfc(w))
    u = 1.0 / (2.0 * w * w)   # the asymptotic series of erfc, to its third term
    return -w * w - math.log(w * math.sqrt(math.pi)) + math.log(1.0 - u + 3.0 * u * u)


@njit(cache=True, nogil=True)
def _advance_furthest(a_end, b_end, N, t, first, arg, pace, elapsed, furthest, front):  # pragma: no cover
    """``furthest[t]`` (steps) toward n* = ``arg`` at most ``pace`` times the tube's mean pace: its mean
    step period is ``μ_t(N − 1)/(N − 1)``, ``μ_t = b/a`` of its last step (``a_end``, ``b_end``); ``front[t]``
    keeps ``furthest − pace · elapsed / period`` for the next call. It starts at step 0."""
    if first:
        furthest[t] = 0.0
    rate = pace * (N - 1.0) * a_end / b_end if b_end > 0.0 else math.inf   # steps per second at the bound
    if rate == math.inf:
        furthest[t] = max(furthest[t], float(arg))
        return
    reach = 0.0 if first else front[t] + rate * elapsed
    furthest[t] = max(furthest[t], min(float(arg), reach))
    front[t] = furthest[t] - rate * elapsed
