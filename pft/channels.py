"""Discrete channels D of a flow tube (Definition 6's σ_D): a per-step categorical.

A discrete channel (a gripper closed or open, a tool on or off) takes a few
integer values, so a Gaussian on them would be a model of nothing. The tube
keeps, per step n and per value v seen in the demonstrations, the
probability ``p_n(v)``, plus one "other" value for anything never seen:

    p_n(v) = (Σ_k f_k(n, v) + α) / (K + α (V + 1))

with ``f_k(n, v)`` the fraction of demonstration k's DTW-path cells at step n
where the channel equals v (the aligned mean of its indicator), K the
demonstrations, V the values seen and α = ``PSEUDOCOUNT`` (Dirichlet
smoothing: no value ever gets probability 0, so the log-likelihood of a
mismatch is finite and a tube built from one or identical demos still works).

Alignment: the thesis aligns on the whole hybrid state, and a gripper change
is the hybrid event that matters most, so D enters the DTW distance. Value v
is encoded as ``w · e_v`` (``e_v`` the indicator vector of v, ``w`` =
``DISTANCE`` × the motion's extent, so a mismatch weighs like a fixed
fraction of the motion); building a tube aligns those encodings, and the
recognizer's local distance adds ``w² ‖e_v − p_n‖²`` for an observed value v
against the step's probability vector (the same term, with the mean replaced
by the smoothed probabilities). The log density adds ``d · log p_n(v)``.

Continuous channels C (a force in N, a temperature in K) enter the same DTW
distance, but in their own units they would outweigh or vanish beside a
motion in metres. Each enters it times ``s = w / range`` (:func:`continuous_scale`,
``range`` its range across the demonstrations, at least ``MIN_CHANNEL_RANGE``):
its whole range weighs as much as a discrete mismatch, whatever its units.
Building a tube aligns the scaled values, and the recognizer's local distance
scales the channel's difference to the tube mean by the tube's ``s``; the
tube's mean and covariance stay in the channel's units.

Weight of the evidence (deviation from the thesis, which has no discrete
channels in its likelihood): the log-probability counts once per continuous
channel of the pose (``d`` = the tube's ``n_channels``), as much as the whole
pose density. A mode reading is noise-free and says something about the
whole hybrid state; counted once, a short mode phase (a gripper closing in
the last tenth of a reach) is averaged over the path against a d-channel
pose density whose per-sample spread between two tubes of one motion is
larger than ``log α`` and is lost, so tasks that differ by the gripper alone
could not be told apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .geometry import diameter

if TYPE_CHECKING:
    from .tube import FlowTube

PSEUDOCOUNT = 0.5   # α of the Dirichlet smoothing, in demonstrations
DISTANCE = 0.25     # DTW weight of a value mismatch, as a fraction of the motion's extent
MIN_EXTENT = 1e-3   # extent used for motions that barely move (position units)
MIN_CHANNEL_RANGE = 1e-3  # range used for continuous channels that barely vary (their units)


def weight(positions: np.ndarray) -> float:
    """``w``: the distance weight of a discrete mismatch for a motion over ``positions (n, n_dims)``."""
    return extent_weight(diameter(positions))


def extent_weight(extent: float) -> float:
    """``w`` of a motion whose extent (:func:`pft.geometry.diameter`, position units) is ``extent``."""
    return DISTANCE * max(extent, MIN_EXTENT)


def continuous_scale(w: float, channel_range: np.ndarray) -> np.ndarray:
    """``s (n_continuous,)``, per position unit over channel unit: the DTW factor of continuous
    channels whose ranges across the demonstrations are ``channel_range`` on a motion of weight
    ``w`` (:func:`weight`)."""
    return w / np.maximum(np.asarray(channel_range, dtype=float), MIN_CHANNEL_RANGE)


def alignment_scale(seqs: Sequence[np.ndarray], n_dims: int, continuous: slice) -> np.ndarray:
    """Factors ``(n_channels,)`` of the alignment cost of demonstrations ``seqs (n_k, n_channels)``:
    :func:`continuous_scale` on the ``continuous`` channels, 1 elsewhere."""
    allv = np.concatenate(seqs)
    scale = np.ones(allv.shape[1])
    scale[continuous] = continuous_scale(weight(allv[:, :n_dims]), np.ptp(allv[:, continuous], axis=0))
    return scale


@dataclass(frozen=True, eq=False)
class DiscreteChannel:
    """One discrete channel of a tube.

    Attributes
    ----------
    name : str
    values : ndarray of shape (V,), int64, sorted: the values seen in the demonstrations
    log_prob : ndarray of shape (n_steps, V + 1): ``log p_n(v)`` of each value, last column "other"
    """

    name: str
    values: np.ndarray
    log_prob: np.ndarray

    @classmethod
    def checked(cls, name: Any, values: Any, log_prob: Any, n_steps: int) -> "DiscreteChannel":
        """Validated constructor: ValueError naming the field on bad shapes or probabilities."""
        values = np.asarray(values)
        if values.ndim != 1 or not np.all(values == np.round(values)) or np.any(np.diff(values) <= 0):
            raise ValueError(f"discrete[{name!r}].values: expected sorted distinct integers, got {values}")
        log_prob = np.array(log_prob, dtype=float)
        if log_prob.shape != (n_steps, len(values) + 1):
            raise ValueError(f"discrete[{name!r}].log_prob: expected shape {(n_steps, len(values) + 1)}, "
                             f"got {log_prob.shape}")
        if not np.all(np.isfinite(log_prob)) or np.any(np.abs(np.exp(log_prob).sum(axis=1) - 1.0) > 1e-6):
            raise ValueError(f"discrete[{name!r}].log_prob: expected finite log-probabilities summing to 1")
        values = values.astype(np.int64)
        for arr in (values, log_prob):
            arr.setflags(write=False)
        return cls(str(name), values, log_prob)

    def slot(self, value: float) -> int:
        """Column of ``log_prob`` for an observed ``value`` (the last, "other", if never seen)."""
        hit = np.flatnonzero(self.values == value)
        return int(hit[0]) if hit.size else len(self.values)

    @cached_property
    def sq_distance(self) -> np.ndarray:
        """``‖e_v − p_n‖²`` (n_steps, V + 1) for every step and observable slot (times w² in the DTW); read-only,
        computed once per channel: every recognizer built on the tube reads it."""
        p = np.exp(self.log_prob)
        out = 1.0 - 2.0 * p + np.sum(p * p, axis=1, keepdims=True)
        out.setflags(write=False)
        return out


def evidence_weight(tube: "FlowTube") -> float:
    """The factor of a discrete channel's log-probability in the log density: the tube's pose channels."""
    return float(tube.n_channels)


def seen_values(demos_D: Sequence[Mapping[str, np.ndarray]], names: Sequence[str]) -> dict[str, np.ndarray]:
    """Sorted distinct values of each channel ``names`` over the demonstrations' ``D`` mappings."""
    return {name: np.unique(np.concatenate([np.asarray(D[name]) for D in demos_D])).astype(np.int64)
            for name in names}


def encode(D: Mapping[str, np.ndarray], values: Mapping[str, np.ndarray], w: float, n: int) -> np.ndarray:
    """``w · e_v`` of each of ``n`` samples: ``(n, Σ V)``, channels in the order of ``values``."""
    cols = [w * (np.asarray(D[name])[:, None] == vals[None, :]) for name, vals in values.items()]
    return np.hstack(cols).astype(float) if cols else np.zeros((n, 0))


def fit(aligned: np.ndarray, values: Mapping[str, np.ndarray], w: float) -> tuple[DiscreteChannel, ...]:
    """The categoricals of aligned encodings ``aligned (K, n_steps, Σ V)`` (from :func:`encode`)."""
    K, n_steps = aligned.shape[:2]
    out, j = [], 0
    for name, vals in values.items():
        counts = aligned[:, :, j:j + len(vals)].sum(axis=0) / w   # Σ_k f_k(n, v)
        counts = np.hstack([counts, np.zeros((n_steps, 1))])
        p = (counts + PSEUDOCOUNT) / (K + PSEUDOCOUNT * (len(vals) + 1))
        p /= p.sum(axis=1, keepdims=True)   # the fractions of one demo sum to 1 only up to rounding
        out.append(DiscreteChannel.checked(name, vals, np.log(p), n_steps))
        j += len(vals)
    return tuple(out)


def concatenate(channels: Sequence[tuple[DiscreteChannel, ...]]) -> tuple[DiscreteChannel, ...]:
    """The discrete channels of tubes followed one after the other: values united, a value a tube
    never saw taking that tube's "other" probability, each step renormalized."""
    out = []
    for parts in zip(*channels):
        vals = np.unique(np.concatenate([c.values for c in parts]))
        lp = np.vstack([c.log_prob[:, [c.slot(v) for v in vals] + [len(c.values)]] for c in parts])
        lp -= np.log(np.exp(lp).sum(axis=1, keepdims=True))
        out.append(DiscreteChannel.checked(parts[0].name, vals, lp, len(lp)))
    return tuple(out)


def stack(tubes: Sequence["FlowTube"], n_max: int) -> dict[str, np.ndarray]:
    """The discrete fields of :class:`pft._kernels.TubeStack` for ``tubes`` padded to ``n_max`` steps:
    every channel's values united over the tubes, a value a tube never saw taking that tube's
    "other" slot; the padding repeats the last step."""
    names = [c.name for c in tubes[0].discrete]
    united = [np.unique(np.concatenate([t.discrete[j].values for t in tubes])) for j in range(len(names))]
    count = np.array([len(v) for v in united], dtype=np.int64)
    offset = np.cumsum(count + 1) - (count + 1)   # each channel's V + 1 slots in turn
    values = np.full((len(names), max(count, default=0)), np.nan)
    logp = np.empty((len(tubes), int(np.sum(count + 1)), n_max))
    sq = np.empty_like(logp)
    for j, vals in enumerate(united):
        values[j, :len(vals)] = vals
        for i, tube in enumerate(tubes):
            ch = tube.discrete[j]
            cols = [ch.slot(v) for v in vals] + [len(ch.values)]
            rows = np.minimum(np.arange(n_max), tube.n_steps - 1)
            slots = slice(offset[j], offset[j] + len(cols))
            logp[i, slots] = evidence_weight(tube) * ch.log_prob[rows][:, cols].T
            sq[i, slots] = tube.discrete_weight ** 2 * ch.sq_distance[rows][:, cols].T
    return dict(d_values=values, d_count=count, d_offset=offset, d_logp=logp, d_sq=sq)
