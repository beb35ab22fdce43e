"""Room in the tube to pass obstacles (thesis sec. 8.1.2): whether any continuous path inside the tube's bound
keeps the effector's bulk clear, whatever the planner (:func:`pft.execute.obstacles.avoid`) makes of it.

A sample of the path is *blocked* when the bulk on the reference path is within the clearance asked of an
obstacle. At a blocked sample ``k`` the path may be anywhere on a lattice inside the bound ``M`` (Mahalanobis):

    x_k(u, s) = mean_k + s · M · u / √(uᵀ Σ_k⁻¹ u),   u one of :data:`DIRECTION_COUNT` unit vectors, s in :data:`SCALES`,

the same lattice point at every sample, deformed with the tube; a pinned sample (a gripper change) keeps the
reference. The bulk there is turned as the path's orientation is (the planner does not change it). The
tube has *room* when, through each blocked stretch, some sequence of lattice points clears every obstacle by
the clearance at every sample while moving from one sample to the next by at most one lattice neighbour
(:data:`NEIGHBOURS` nearest directions, the next scale up or down), followed at every :data:`STRIDE`-th
sample: a flood fill in time, entered
anywhere at the stretch's first sample. Such a sequence is a witness that a path inside the bound passes (its
moves are fast: a lattice step per STRIDE controller samples); without one the passage is absent or thinner than the
lattice resolves, and a scene rule should not count on it."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .._validate import check_finite, check_shape

DIRECTION_COUNT = 400   # lattice directions, spread evenly over the sphere
SCALES = tuple(np.linspace(0.0, 1.0, 9)[1:])   # fractions of the bound along a direction
NEIGHBOURS = 6          # nearest directions a lattice point moves to in one sample
STRIDE = 2              # the lattice is followed at every STRIDE-th sample of a blocked stretch
CHUNK = 8               # samples whose lattice is evaluated at once (memory: CHUNK × lattice × bulk spheres)


def directions(n: int) -> np.ndarray:
    """``n`` unit vectors ``(n, 3)`` spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z, a = 1.0 - 2.0 * k / n, np.pi * (1.0 + 5.0 ** 0.5) * k
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(a), rho * np.sin(a), z], axis=1)


DIRECTIONS = directions(DIRECTION_COUNT)
_NEAREST = np.argsort(-(DIRECTIONS @ DIRECTIONS.T), axis=1)[:, :NEIGHBOURS + 1]   # itself first


def _clear(mean: np.ndarray, cov: np.ndarray, shift: np.ndarray, radii: np.ndarray, obstacles: Sequence,
           bound: float, need: float) -> np.ndarray:
    """Lattice points ``(L, S, U)`` bool whose bulk clears ``obstacles`` by ``need`` m, at samples with tube
    ``mean (L, 3)``, ``cov (L, 3, 3)`` and the bulk's sphere centres ``shift (L, E, 3)``, radii ``(E,)``."""
    from .obstacles import clearance
    reach = bound / np.sqrt(np.einsum("ui,lij,uj->lu", DIRECTIONS, np.linalg.inv(cov), DIRECTIONS))
    x = mean[:, None, None, :] + np.asarray(SCALES)[None, :, None, None] * (reach[:, None, :, None] * DIRECTIONS)
    n = x.shape[1] * x.shape[2]
    gap = clearance(x.reshape(-1, 3), tuple(obstacles), (np.repeat(shift, n, axis=0), radii))
    return gap.reshape(x.shape[:3]) >= need


def _moved(reach: np.ndarray) -> np.ndarray:
    """Lattice points ``(S, U)`` one move from any of ``reach (S, U)``: a neighbouring direction, then a scale
    up or down."""
    out = reach[:, _NEAREST].any(axis=2)
    out[1:] |= out[:-1].copy()
    out[:-1] |= out[1:].copy()
    return out


def _reach(cov: np.ndarray, bound: float) -> np.ndarray:
    """The farthest ``(T,)`` m the bound ``bound`` (Mahalanobis) reaches from the tube's mean (``cov (T, 3, 3)`` m²)."""
    return bound * np.sqrt(np.linalg.eigvalsh(cov)[:, -1])


def _near(p: np.ndarray, shift: np.ndarray, radii: np.ndarray, obstacles: Sequence, within: float) -> np.ndarray:
    """The bulk's spheres ``(E,)`` bool that come within ``within`` m of an obstacle somewhere along ``p (L, 3)``
    (centres ``shift (L, E, 3)`` from it): the others cannot reach one by any shift that short."""
    near = np.zeros(len(radii), bool)
    for ob in obstacles:
        dist = ob.distance((p[:, None, :] + shift).reshape(-1, 3))[0].reshape(shift.shape[:2]) - radii
        near |= np.min(dist, axis=0) < within
    return near


def _checked(p, mean, cov, bulk, pinned, bound: float, need: float) -> tuple[np.ndarray, ...]:
    """:func:`has_room`'s arrays as float (``pinned`` bool), or ValueError naming the one of the wrong shape or
    with a non-finite value, or a bound or clearance out of range."""
    p, mean, cov = (np.asarray(a, dtype=float) for a in (p, mean, cov))
    if len(bulk) != 2:
        raise ValueError(f"bulk: expected (centres, radii), got {len(bulk)} items")
    shift, radii = (np.asarray(a, dtype=float) for a in bulk)
    raw = np.asarray(pinned)
    if raw.dtype != bool and not np.all(np.isin(raw, (0, 1))):
        raise ValueError("pinned: expected booleans (or 0 and 1)")
    pinned = raw.astype(bool)
    try:
        bound, need = float(bound), float(need)
    except (TypeError, ValueError):
        raise ValueError(f"bound, need: expected numbers, got {bound!r}, {need!r}") from None
    check_shape(p, (None, 3), "p")
    check_shape(radii, (None,), "bulk radii")
    T, E = p.shape[0], radii.shape[0]   # samples of the path, bulk spheres
    for name, a, want in (("p", p, (T, 3)), ("mean", mean, (T, 3)), ("cov", cov, (T, 3, 3)),
                          ("bulk radii", radii, (E,)), ("bulk centres", shift, (T, E, 3)), ("pinned", pinned, (T,))):
        check_shape(a, want, name)
        check_finite(a, name)
    if not (np.isfinite(bound) and bound > 0) or not (np.isfinite(need) and need >= 0):
        raise ValueError(f"bound, need: expected a bound > 0 and a clearance >= 0, got {bound!r}, {need!r}")
    return p, mean, cov, shift, radii, pinned


def has_room(p: np.ndarray, mean: np.ndarray, cov: np.ndarray, bulk: tuple[np.ndarray, np.ndarray],
             obstacles: Sequence, pinned: np.ndarray, bound: float, need: float) -> bool:
    """Whether the tube has room (module docstring) for the path ``p (T, 3)`` m, the tube ``mean (T, 3)`` m,
    ``cov (T, 3, 3)`` m², the bulk along it ``bulk`` (centres ``(T, E, 3)`` m from the path's point, radii
    ``(E,)`` m; :meth:`pft.execute.obstacles.Effector.at`), ``pinned (T,)`` samples on the reference, the bound
    ``bound`` (Mahalanobis) and the clearance ``need`` (m). Raises ValueError naming the argument on bad input."""
    from .obstacles import clearance
    p, mean, cov, shift, radii, pinned = _checked(p, mean, cov, bulk, pinned, bound, need)
    bulk = (shift, radii)
    stuck = clearance(p, tuple(obstacles), bulk) < need
    if np.any(stuck & pinned):
        return False
    ks = np.flatnonzero(stuck)[::STRIDE]
    far = _reach(cov, bound)
    for run in np.split(ks, np.flatnonzero(np.diff(ks) > STRIDE) + 1) if len(ks) else []:
        near = _near(p[run], shift[run], radii, obstacles, need + float(np.max(far[run])) + np.max(np.linalg.norm(
            mean[run] - p[run], axis=1)))
        reach = None
        for a in range(0, len(run), CHUNK):
            k = run[a:a + CHUNK]
            for ok in _clear(mean[k], cov[k], shift[k][:, near], radii[near], obstacles, bound, need):
                reach = ok if reach is None else _moved(reach) & ok
                if not reach.any():
                    return False
    return True
