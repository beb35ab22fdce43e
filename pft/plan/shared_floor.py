"""One covariance floor for the activity tubes the plan recognizer compares (sec. 5.3 densities).

A tube's covariance is floored at :data:`pft.tube.POSITION_FLOOR` times its own
motion's extent (:func:`pft.tube.regularize`, velocity channels alike). Where
the hand is still, at an activity's start and end, the floor is all of a tube's
spread, so a short activity's tube is narrower there than a long one's and
every still sample gives it about ``d · log(extent ratio)`` more log density.
The plan recognizer adds per-sample densities of different activities: at the
start of a carry, the short ``box_to_x`` outscored the long ``box_to_bin``
sample after sample while the hand had not yet moved, and its lead outlasted
the first part of the motion that tells them apart. Here the narrower floors
are raised to that of the 90th percentile of the compared tubes' extents
(:data:`FLOOR_QUANTILE`): the narrower floors no longer decide a still phase,
and only the widest tubes keep theirs (a lower quantile leaves the long carry's
floor wider than the short one's, a lead for the short one at every still sample).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..tube import FlowTube, regularize

FLOOR_QUANTILE = 0.9    # the shared floor is that of this quantile of the tubes' extents


def shared_floor(tubes: Mapping[str, FlowTube], q: float = FLOOR_QUANTILE) -> dict[str, FlowTube]:
    """``tubes`` with every covariance clamped from below at the position and velocity floor of the
    ``q`` quantile of their extents (:func:`pft.tube.regularize`); means, time statistics, discrete
    channels and the other channels' floors unchanged."""
    if not tubes:
        raise ValueError("tubes: at least one tube is needed")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q: expected a quantile in [0, 1], got {q!r}")
    extent = float(np.quantile([t.extent for t in tubes.values()], q))
    out = {}
    for label, t in tubes.items():
        cov = regularize(np.asarray(t.cov), t.n_dims, extent, t.has_velocity, t.channel_range)
        out[label] = FlowTube.from_moments(t.mean, cov, t.time_mean, t.time_std, n_dims=t.n_dims,
                                           has_orientation=t.has_orientation, n_demos=t.n_demos, regularized=True,
                                           has_velocity=t.has_velocity, continuous=t.continuous,
                                           discrete=t.discrete, channel_range=t.channel_range)
    return out
