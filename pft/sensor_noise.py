"""The sensor noise of one sample's velocity channels, estimated from the demonstrations themselves.

A velocity channel is a backward difference of positions (:func:`pft.tube.backward_velocity`), so white
position noise of σ per axis gives each velocity sample a noise of variance 2σ²/Δt², at a 1 mm sensor and
50 Hz about as large as a slow hand's speed. A tube's velocity spread does not show it: every step of the
tube averages the demonstration samples the DTW maps to it (many where a demonstration is slower than the
tube, as in a pause), and the alignment pairs each step with the samples whose velocities match it best.
An online observation is one raw sample, so the tube's velocity floor (:func:`pft.tube.regularize`) is at
least this noise.

The estimate is the difference-based one (Rice 1984) on the velocity samples: for white position noise,
``v_i − v_{i−1} = (p_i − 2p_{i−1} + p_{i−2}) / Δt`` has variance ``6σ²/Δt²`` per axis, three times a velocity
sample's, and its squared norm over the k axes is that times a χ²_k variable. The smooth motion adds its
acceleration × Δt, small against the noise at a sensor's rate; the median of the squared norms, divided
by χ²_k's median, keeps turns, grasps and other short bursts of acceleration out of it. Norms, not the
axes one by one: the estimate, and so every tube, is the same in a scene turned about any axis.
Noise-free demonstrations give a variance near 0, and the floor stays the position one.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.stats import chi2

DIFFERENCE_GAIN = 3.0   # Var(v_i − v_{i−1}) / Var(v_i) per axis, for white position noise


def velocity_noise(velocities: Sequence[np.ndarray]) -> float:
    """Variance (position units², in the velocity channels' scale) of one velocity sample's sensor noise
    per axis, from ``velocities`` (each ``(n_k, n_dims)``, :func:`pft.tube.backward_velocity` of one
    demonstration, whose first sample is 0 by construction and left out); 0 without two differences
    to estimate it from."""
    arrays = [np.asarray(v, dtype=float) for v in velocities]
    squares = [np.sum(np.diff(v[1:], axis=0) ** 2, axis=1) for v in arrays if v.ndim == 2 and len(v) > 2]
    pooled = np.concatenate(squares) if squares else np.zeros(0)
    if pooled.size < 2:
        return 0.0
    if not np.all(np.isfinite(pooled)):
        raise ValueError("velocities: expected finite velocity samples")
    return float(np.median(pooled) / (chi2.median(arrays[0].shape[1]) * DIFFERENCE_GAIN))
