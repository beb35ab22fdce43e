"""Per-channel evidence of an observation at a tube step, for the open-set test (:mod:`pft.open_set`).

A tube's channels fall into groups (:func:`channel_groups`): ``position``, ``velocity``,
``orientation``, ``continuous`` (the C channels together) and one group per discrete
channel (``D:<name>``). A group's evidence at tube step n is the log density (nats) of
the observation's channels in that group alone: the marginal Gaussian of the step's
covariance for a continuous group (the quaternion in the hemisphere of the step's mean),
``w · log p_n(v)`` of the observed value v for a discrete one, as it enters the log density
(w: :func:`pft.channels.evidence_weight`). The recognizer's ll sums all
channels, so a task that differs from a known one in one channel (a gripper that closes,
a wrist that tilts) loses a share of its score that a varied execution of the known one
also loses; a group's own evidence keeps that channel's mismatch whole.

:class:`Evidence` holds the tubes' marginals; :func:`local` evaluates every group of every task at
one step per task, and :func:`smooth` averages it over time (an exponential mean of
time constant ``time_constant`` seconds: one sample's noise should not decide).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from numba import njit

from .tube import FlowTube, layout


class Evidence(NamedTuple):
    """Marginals of ``G`` channel groups of ``T`` tubes padded to ``n_max`` steps (the padding
    repeats the last step); ``g_max`` the largest continuous group."""

    names: tuple[str, ...]   # (G,) group names
    index: np.ndarray        # (G, g_max) int64 channels of each continuous group, −1 padded
    size: np.ndarray         # (G,) int64 channels of each continuous group, 0 for a discrete one
    discrete: np.ndarray     # (G,) int64 discrete channel of a discrete group, −1 for a continuous one
    prec: np.ndarray         # (T, G, n_max, g_max, g_max) inverse of each group's covariance block
    norm: np.ndarray         # (T, G, n_max) each group's Gaussian log normalizer
    quaternion: int          # the orientation group, −1 without
    k: int                   # first quaternion channel


def channel_groups(tube: FlowTube) -> list[tuple[str, np.ndarray | int]]:
    """``(name, channels (m,))`` of each continuous group and ``(name, j)`` of each discrete channel j."""
    n = tube.n_dims
    d, k = layout(n, tube.has_velocity, tube.has_orientation, len(tube.continuous))
    out: list[tuple[str, np.ndarray | int]] = [("position", np.arange(n))]
    if tube.has_velocity:
        out.append(("velocity", np.arange(n, 2 * n)))
    if tube.has_orientation:
        out.append(("orientation", np.arange(k, k + 4)))
    if tube.continuous:
        out.append(("continuous", np.arange(d - len(tube.continuous), d)))
    out.extend((f"D:{c.name}", j) for j, c in enumerate(tube.discrete))
    return out


def evidence(tubes: Sequence[FlowTube]) -> Evidence:
    """The marginals of ``tubes`` (one channel layout) for :func:`local`."""
    groups = channel_groups(tubes[0])
    T, G, n_max = len(tubes), len(groups), max(t.n_steps for t in tubes)
    g_max = max([len(c) for _, c in groups if not isinstance(c, int)] + [1])
    index, size = np.full((G, g_max), -1, dtype=np.int64), np.zeros(G, dtype=np.int64)
    discrete = np.full(G, -1, dtype=np.int64)
    prec, norm = np.zeros((T, G, n_max, g_max, g_max)), np.zeros((T, G, n_max))
    for g, (_, ch) in enumerate(groups):
        if isinstance(ch, int):
            discrete[g] = ch
            continue
        m = len(ch)
        index[g, :m], size[g] = ch, m
        for i, tube in enumerate(tubes):
            block = tube.cov[:, ch][:, :, ch]
            _, logdet = np.linalg.slogdet(block)
            p, c = np.linalg.inv(block), -0.5 * (m * math.log(2.0 * math.pi) + logdet)
            N = tube.n_steps
            prec[i, g, :N, :m, :m], prec[i, g, N:, :m, :m] = p, p[-1]
            norm[i, g, :N], norm[i, g, N:] = c, c[-1]
    names = tuple(name for name, _ in groups)
    q = names.index("orientation") if "orientation" in names else -1
    k = layout(tubes[0].n_dims, tubes[0].has_velocity, tubes[0].has_orientation)[1]
    return Evidence(names, index, size, discrete, prec, norm, q, int(k))


@njit(cache=True, nogil=True)
def local(index, size, discrete, prec, norm, quaternion, k, mean, d_logp, x, slots, step,
          out):  # pragma: no cover
    """Evidence ``out (T, G)`` (nats) of the observation ``x (d,)``, ``slots (n_discrete,)`` at tube step
    ``step[t]`` of each task t; ``mean (T, d, n_max)`` and ``d_logp`` the :class:`pft._kernels.TubeStack`'s
    (``x`` on the same origin), the other arrays :class:`Evidence`'s."""
    for t in range(out.shape[0]):
        n = step[t]
        sgn = 1.0
        if quaternion >= 0:
            dot = 0.0
            for i in range(4):
                dot += x[k + i] * mean[t, k + i, n]
            sgn = -1.0 if dot < 0.0 else 1.0
        for g in range(out.shape[1]):
            j = discrete[g]
            if j >= 0:
                out[t, g] = d_logp[t, slots[j], n]
                continue
            s = sgn if g == quaternion else 1.0
            acc = 0.0
            for a in range(size[g]):
                da = x[index[g, a]] * s - mean[t, index[g, a], n]
                for b in range(size[g]):
                    acc += da * prec[t, g, n, a, b] * (x[index[g, b]] * s - mean[t, index[g, b], n])
            out[t, g] = norm[t, g, n] - 0.5 * acc


@njit(cache=True, nogil=True)
def smooth(value, state, elapsed, last, time_constant):  # pragma: no cover
    """``state`` (any shape) toward ``value`` as an exponential mean over ``time_constant`` seconds;
    it restarts at ``value`` at elapsed time 0 (an episode's first sample). ``last (1,)`` keeps the
    previous sample's elapsed time."""
    w = 1.0 if elapsed <= 0.0 or time_constant <= 0.0 else 1.0 - math.exp(-(elapsed - last[0]) / time_constant)
    s, v = state.ravel(), value.ravel()
    for i in range(s.shape[0]):
        s[i] += w * (v[i] - s[i])
    last[0] = elapsed
