"""Activity durations of a plan (thesis sec. 8.1.3): one gamma distribution Γ(k, θ) per activity.

The probability of staying in an activity τ seconds after it began is the
survival ``S(τ) = ∫_τ^∞ Γ(u; k, θ) du``; leaving it between τ₁ and τ₂ has
probability ``S(τ₁) − S(τ₂)``. Durations are fitted from the segmented
trials of a plan (seconds from a segment's first to its last sample) and kept
in the plan entry's ``extra["durations"]`` (JSON: one ``{"shape", "scale"}``
per activity, with ``"length_exponent"`` and ``"length_ref"`` when fitted on
lengths), so they are saved and loaded with the library.

Lengths. How long a reach or a carry takes depends on how far it goes, and
every environment puts the objects elsewhere. The duration is modelled as
``D = (L / L_ref)^β · E`` with ``L`` the effector's displacement over the
activity (position units), ``β`` the least-squares slope of ``log D`` on
``log L`` across the trials (clipped to ``[0, 1]``: no faster for going
further, no slower than in proportion), ``L_ref`` the trials' geometric mean
displacement, and ``E ~ Γ(k, θ)`` fitted on the trials' ``D · (L_ref / L)^β``.
:meth:`Duration.at` gives the gamma of one displacement; the recognizer uses
the displacement of the activity's tube in the predicted environment.

Few trials. With fewer than :data:`MIN_FIT` distinct durations the gamma is
fitted by moments, its coefficient of variation floored at :data:`MIN_CV`
(one trial says nothing about the spread), and no exponent is fitted.

:func:`survival_tables` tabulates ``log S`` and the expected remaining time
``E[D − τ | D > τ]`` on a grid of ages, for the compiled recognizer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from ..trajectory import Trajectory

KEY = "durations"
MIN_FIT = 3          # distinct durations needed for a maximum-likelihood fit
MIN_CV = 0.1         # floor of the coefficient of variation std / mean
MIN_MEAN = 1e-3      # seconds: floor of a mean duration (a one-sample segment lasts 0 s)
MIN_LENGTH = 1e-3    # position units: floor of a displacement (an activity that ends where it began)
UPPER_Q = 0.999      # quantile of the age bound of an activity hypothesis in the recognizer
UPPER_MARGIN = 1.5   # the bound is this many times that quantile (the fit underestimates tails from few trials)
KINDS = ("gamma", "geometric")


@dataclass(frozen=True)
class Duration:
    """Γ(shape k, scale θ) in seconds at the displacement ``length_ref``: mean kθ, variance kθ²; at a
    displacement L the scale is ``θ · (L / length_ref)^length_exponent`` (:meth:`at`)."""

    shape: float
    scale: float
    length_exponent: float = 0.0
    length_ref: float = 1.0

    def __post_init__(self) -> None:
        for name in ("shape", "scale", "length_ref"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"duration {name}: expected a positive finite number, got {v!r}")
        b = self.length_exponent
        if not (isinstance(b, (int, float)) and 0.0 <= b <= 1.0):
            raise ValueError(f"duration length_exponent: expected a number in [0, 1], got {b!r}")

    @property
    def mean(self) -> float:
        return self.shape * self.scale

    def at(self, length: float) -> "Duration":
        """The gamma of an activity that moves the effector ``length`` position units."""
        if not (np.isfinite(length) and length >= 0):
            raise ValueError(f"length: expected non-negative position units, got {length!r}")
        if self.length_exponent == 0.0:
            return self
        ratio = (max(float(length), MIN_LENGTH) / self.length_ref) ** self.length_exponent
        return Duration(self.shape, self.scale * ratio)

    def upper(self, kind: str = "gamma", q: float = UPPER_Q) -> float:
        """Seconds: :data:`UPPER_MARGIN` times the ``q`` quantile of the duration (``kind="geometric"``:
        of the exponential with the same mean)."""
        if kind == "geometric":
            return UPPER_MARGIN * float(stats.expon.ppf(q, scale=self.mean))
        return UPPER_MARGIN * float(stats.gamma.ppf(q, self.shape, scale=self.scale))

    def to_dict(self) -> dict[str, float]:
        out = {"shape": float(self.shape), "scale": float(self.scale)}
        if self.length_exponent != 0.0:
            out.update(length_exponent=float(self.length_exponent), length_ref=float(self.length_ref))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Duration":
        keys = ({"shape", "scale"}, {"shape", "scale", "length_exponent", "length_ref"})
        if not isinstance(d, Mapping) or set(d) not in keys:
            raise ValueError(f"duration: expected a mapping with 'shape' and 'scale' (and 'length_exponent' "
                             f"with 'length_ref'), got {d!r}")
        return cls(float(d["shape"]), float(d["scale"]), float(d.get("length_exponent", 0.0)),
                   float(d.get("length_ref", 1.0)))


def fit_duration(seconds: Sequence[float], lengths: Sequence[float] | None = None) -> Duration:
    """The gamma of durations ``seconds (n,)``: maximum likelihood (location 0) with at least
    :data:`MIN_FIT` distinct values, otherwise moments; the CV floored at :data:`MIN_CV`. With the
    effector's displacements ``lengths (n,)`` (position units) and at least :data:`MIN_FIT` distinct
    ones, the length exponent and reference of the module docstring are fitted first."""
    x = np.asarray(seconds, dtype=float)
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)) or np.any(x < 0):
        raise ValueError(f"durations: expected a non-empty 1-D array of non-negative seconds, got {seconds!r}")
    x = np.maximum(x, MIN_MEAN)
    exponent, ref = 0.0, 1.0
    if lengths is not None:
        L = np.asarray(lengths, dtype=float)
        if L.shape != x.shape or not np.all(np.isfinite(L)) or np.any(L < 0):
            raise ValueError(f"lengths: expected {x.size} non-negative displacements, got {lengths!r}")
        logL = np.log(np.maximum(L, MIN_LENGTH))
        if np.unique(logL).size >= MIN_FIT and np.unique(x).size >= MIN_FIT:
            exponent = float(np.clip(np.polyfit(logL, np.log(x), 1)[0], 0.0, 1.0))
            ref = float(np.exp(logL.mean()))
            x = x * np.exp(-exponent * (logL - logL.mean()))
    mean = float(np.mean(x))
    cv = float(np.std(x) / mean)
    if np.unique(x).size >= MIN_FIT and cv >= MIN_CV:
        k, _, theta = stats.gamma.fit(x, floc=0.0)
        return Duration(float(k), float(theta), exponent, ref)
    k = 1.0 / max(cv, MIN_CV) ** 2
    return Duration(k, mean / k, exponent, ref)


def segment_seconds(segments: Sequence[Trajectory]) -> np.ndarray:
    """Seconds from the first to the last sample of each segment, shape (n,)."""
    return np.array([float(s.t[-1] - s.t[0]) for s in segments])


def segment_lengths(segments: Sequence[Trajectory]) -> np.ndarray:
    """The effector's displacement from the first to the last sample of each segment, shape (n,),
    position units."""
    return np.array([float(np.linalg.norm(s.P[-1, 0] - s.P[0, 0])) for s in segments])


def fit_durations(segmented: Sequence[Sequence[Trajectory]]) -> tuple[Duration, ...]:
    """One gamma per activity from ``segmented[trial][activity]`` (every trial with M segments),
    conditioned on the effector's displacement."""
    if not segmented:
        raise ValueError("segmented: at least one segmented trial is needed to fit durations")
    m = {len(s) for s in segmented}
    if len(m) != 1:
        raise ValueError(f"segmented: every trial needs the same number of segments, got {sorted(m)}")
    out = []
    for i in range(m.pop()):
        segs = [s[i] for s in segmented]
        out.append(fit_duration(segment_seconds(segs), segment_lengths(segs)))
    return tuple(out)


def pooled(durations: Sequence[Duration], weights: Sequence[float]) -> Duration:
    """The gamma with the mean and variance of the mixture of ``durations`` weighted by ``weights``
    (each taken as it is: the result has no length exponent)."""
    w = np.asarray(weights, dtype=float)
    if len(durations) == 0 or w.shape != (len(durations),) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"weights: expected {len(durations)} positive weights, got {weights!r}")
    w = w / w.sum()
    m = np.array([d.mean for d in durations])
    v = np.array([d.shape * d.scale ** 2 for d in durations])
    mean = float(w @ m)
    var = float(w @ (v + m ** 2) - mean ** 2)
    var = max(var, float(w @ v) * 1e-9)   # rounding of equal members
    return Duration(mean ** 2 / var, var / mean)


def to_extra(durations: Sequence[Duration]) -> list[dict[str, float]]:
    """The JSON form stored under ``extra["durations"]``."""
    return [d.to_dict() for d in durations]


def from_extra(extra: Mapping[str, Any], n_activities: int, where: str) -> tuple[Duration, ...]:
    """The durations of a plan entry's ``extra``; ``ValueError`` naming ``where`` if absent or of
    the wrong count."""
    raw = extra.get(KEY)
    if raw is None:
        raise ValueError(f"{where}: no activity durations (extra[{KEY!r}]); re-learn the plan with pft.plan.learn_plan")
    if not isinstance(raw, (list, tuple)) or len(raw) != n_activities:
        raise ValueError(f"{where}: extra[{KEY!r}] must list {n_activities} durations, got {raw!r}")
    return tuple(Duration.from_dict(d) for d in raw)


def survival_tables(durations: Sequence[Duration], kind: str, step: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tabulated duration models on the age grid ``0, step, 2·step, …`` (seconds).

    Returns
    -------
    log_sf : (A, n_ages) log survival ``log S(τ)`` of each activity, −inf padded
    remaining : (A, n_ages) seconds, ``E[D − τ | D > τ]``
    upper : (A,) seconds, :meth:`Duration.upper` (the age bound of a hypothesis)
    """
    if kind not in KINDS:
        raise ValueError(f"durations: expected one of {KINDS}, got {kind!r}")
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step: expected positive seconds, got {step}")
    upper = np.array([d.upper(kind) for d in durations])
    n_ages = int(np.ceil(upper.max() / step)) + 2
    ages = np.arange(n_ages) * step
    log_sf = np.full((len(durations), n_ages), -np.inf)
    remaining = np.zeros((len(durations), n_ages))
    for i, d in enumerate(durations):
        if kind == "geometric":
            log_sf[i] = stats.expon.logsf(ages, scale=d.mean)
            remaining[i] = d.mean
        else:
            log_sf[i] = stats.gamma.logsf(ages, d.shape, scale=d.scale)
            # E[D·1(D > τ)] = kθ·S_{k+1}(τ), so E[D − τ | D > τ] = kθ·S_{k+1}(τ)/S_k(τ) − τ
            tail = stats.gamma.logsf(ages, d.shape + 1.0, scale=d.scale)
            remaining[i] = np.maximum(d.mean * np.exp(np.minimum(tail - log_sf[i], 50.0)) - ages, 0.0)
    return log_sf, remaining, upper
