"""Obstacle avoidance over the tube's cost (thesis sec. 8.1.2).

Obstacles are spheres (``size`` one number, the radius, m) and boxes (``size`` three half-extents, m,
about the box's own axes, turned by its quaternion ``q``), e.g. objects of the scene with a size
(:func:`obstacles_from_state`). The path ``p(t)`` is bent by offsets ``δ(t)`` from its reference (the
tube's mean after the join) that minimize, on a coarse grid of ``K`` waypoints ``δ_k`` (at most
``limits.grid_steps``, uniform in time, first and last fixed at 0 with zero slope: no jump at the join
and the task's goal kept; those within :data:`PIN_TIME` of a gripper change fixed at 0 too, so a grasp
or a release happens where it was learned),

    J(δ) = ½ Σ_k δ_kᵀ Σ_k⁻¹ δ_k                          the tube's Mahalanobis² (stay deep in the tube)
         + ½ w_s Σ_k ‖δ_{k+1} − 2δ_k + δ_{k−1}‖²         smoothness, w_s = p̄ (SMOOTH_TIME / h)⁴
         + ½ w_o Σ_k Σ_j Σ_e max(0, c − d_j(p_k + δ_k + s_ke) + r_e)²   the obstacles' potential
         + ½ w_b Σ_k max(0, m_k − (M − BOUND_SLACK))²    a wall inside the tube's bound M (Mahalanobis)

with ``d_j`` the signed distance to obstacle j's surface, ``c`` = clearance + margin, ``s_ke`` and
``r_e`` the effector's spheres (:class:`Effector`: their centres from the reference point at waypoint
k, turned with the path's orientation there, and radii; the point alone, 0 and 0, without one), ``p̄``
the median precision of the tube (1/m²) and ``h`` the grid's spacing (s). Every term is a sum of
squares, so J is minimized by Gauss–Newton: each step solves ``H Δ = −∇J`` with ``H`` the smoothness
metric plus the tube's precisions plus the active obstacle and bound terms' ``w JᵀJ`` (banded, scipy's
``solveh_banded``; with the smoothness metric this is CHOMP's covariant step, Ratliff et al. 2009), then
halves it until J decreases. It starts from offsets that push each obstacle's waypoints sideways (away
from its centre across the path, or along the tube's widest cross direction when the path runs through
the centre), every obstacle to the same side, so the symmetric case does not stall; while that falls
short of the clearance at the controller's rate it is solved again from the other starts of :data:`STARTS`.
When none clears, each start's solution is solved again with ``w_o`` and ``w_b`` raised (:meth:`_Problem.harder`:
a penalty method, the two potentials tending to constraints, smoothness giving way) until one clears. Of every
solution the path that clears the obstacles by more at the controller's rate is kept, and of paths within
:data:`CLEARANCE_TIE` of that the cheaper (the smoother). An obstacle that covers the start, the goal or
the effector at a gripper change cannot be cleared. The offsets are then a clamped cubic spline in time
at the controller's rate; any sample still past the bound is pulled back onto it, so the path never
leaves the tube, and the plan's report says whether it still collides (the caller must not run it
then). The planned orientation is not changed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.linalg import solveh_banded

from .._validate import as_float_array, check_finite, check_shape
from ..geometry import quat_to_matrix, unit_quaternions
from ..trajectory import State
from .limits import ExecutionLimits

SMOOTH_TIME = 0.15     # s, the time scale below which offsets are smoothed away
W_OBSTACLE = 1e4       # weight of the obstacle potential, in units of the tube's median precision
W_BOUND = 1e3          # weight of the wall at the tube's bound (Mahalanobis units)
BOUND_SLACK = 0.1      # the wall stands this far (Mahalanobis) inside the bound
MAX_ITERATIONS = 50    # Gauss–Newton iterations
STEP_TOLERANCE = 1e-6  # m, a Gauss–Newton step this small has converged
# starting pushes, tried in turn while the last falls short: away from the obstacle to one side, then the
# other, then either way along the tube's widest direction across the path
STARTS = ((1.0, False), (-1.0, False), (1.0, True), (-1.0, True))
HARDEN = 10.0          # the factor the obstacle and bound weights are raised by while a solution violates them
HARDENINGS = 2         # times they are raised at most
CLEARANCE_TIE = 1e-4   # m: clearances this close rank as equal, so a rougher path is not kept for a hair more
PIN_TIME = 0.25        # s either side of a gripper change where the path keeps its reference


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A sphere or a box: ``center (3,)`` m, ``size (1,)`` radius or ``(3,)`` half-extents m, ``q (4,)``
    the box's orientation [w, x, y, z] (ignored for a sphere), ``name`` for reports."""

    center: np.ndarray
    size: np.ndarray
    q: np.ndarray
    name: str = ""

    @classmethod
    def of(cls, center: Any, size: Any, q: Any = None, name: str = "") -> "Obstacle":
        """Validated constructor; ValueError naming the field on bad input."""
        c = as_float_array(center, "obstacle.center")
        check_shape(c, (3,), "obstacle.center")
        check_finite(c, "obstacle.center")
        s = np.atleast_1d(as_float_array(size, "obstacle.size"))
        if s.shape not in ((1,), (3,)) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"obstacle.size: expected 1 (radius) or 3 (half-extents) finite positive numbers "
                             f"in m, got {s.tolist()}")
        qq = np.array([1.0, 0.0, 0.0, 0.0]) if q is None else as_float_array(q, "obstacle.q")
        check_shape(qq, (4,), "obstacle.q")
        check_finite(qq, "obstacle.q")
        return cls(c, s, unit_quaternions(qq, "obstacle.q"), str(name))

    @property
    def is_sphere(self) -> bool:
        return self.size.shape == (1,)

    def distance(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances ``(N,)`` m from points ``x (N, 3)`` to the surface (negative inside) and their
        gradients ``(N, 3)`` (unit, outward)."""
        rel = x - self.center
        if self.is_sphere:
            r = np.linalg.norm(rel, axis=1)
            n = rel / np.maximum(r, 1e-12)[:, None]
            return r - self.size[0], n
        R = quat_to_matrix(self.q)
        local = rel @ R
        sign = np.where(local >= 0.0, 1.0, -1.0)
        excess = np.abs(local) - self.size
        out = np.maximum(excess, 0.0)
        out_norm = np.linalg.norm(out, axis=1)
        deepest = np.max(excess, axis=1)
        inside_grad = sign * (excess == deepest[:, None])
        grad = np.where((out_norm > 0)[:, None], sign * out / np.maximum(out_norm, 1e-12)[:, None], inside_grad)
        grad = grad / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)[:, None]
        return out_norm + np.minimum(deepest, 0.0), grad @ R.T


def obstacles_from_state(state: State, names: Sequence[str] | None = None) -> tuple[Obstacle, ...]:
    """The sized objects of ``state`` (all, or those of ``names``) as obstacles; the effector is never one.

    Raises KeyError naming an unknown point, ValueError for a named object without a size."""
    chosen = [n for n in state.names[1:] if n in state.sizes] if names is None else list(names)
    out = []
    for name in chosen:
        i = state.index(name)
        if i == 0 or name not in state.sizes:
            raise ValueError(f"obstacles: {name!r} is {'the effector' if i == 0 else 'an object without a size'}")
        out.append(Obstacle.of(state.P[i], state.sizes[name], state.Q[i], name))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class Effector:
    """The effector's bulk about its reference point (the point the path is planned for): spheres of
    ``radii (E,)`` m centred at ``offsets`` m in the effector's frame, which turns with the path's
    orientation sample by sample: ``(E, 3)`` for a rigid bulk, or ``(S, E, 3)`` one row per tube step (a bulk
    that moves relative to the effector along the motion, e.g. a forearm at the arm's configuration there)."""

    offsets: np.ndarray
    radii: np.ndarray

    @classmethod
    def of(cls, offsets: Any, radii: Any) -> "Effector":
        """Validated constructor; ValueError naming the field on mismatched shapes or a negative radius."""
        radii = np.atleast_1d(as_float_array(radii, "effector.radii"))
        offsets = as_float_array(offsets, "effector.offsets")
        offsets = offsets.reshape(-1, 3) if offsets.ndim < 2 else offsets
        if len(radii) == 0 or offsets.ndim not in (2, 3) or offsets.shape[-2:] != (len(radii), 3) \
                or not np.all(np.isfinite(offsets)) or np.any(~(radii >= 0)) or not np.all(np.isfinite(radii)):
            raise ValueError(f"effector.offsets, effector.radii: expected (E, 3) or (S, E, 3) finite offsets and "
                             f"E >= 1 finite radii >= 0 in m, got {offsets.shape} and {radii.tolist()}")
        return cls(offsets, radii)

    def at(self, q: np.ndarray, steps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The bulk along a path: its spheres' centres ``(T, E, 3)`` m from the reference point, in the world
        frame, at orientations ``q (T, 4)`` [w, x, y, z] and tube steps ``steps (T,)`` (needed, and clipped to
        the rows, when the offsets are per step), and their radii ``(E,)`` m."""
        local = self.offsets
        if local.ndim == 3:
            if steps is None:
                raise ValueError("steps: required for an effector whose offsets are given per tube step")
            local = local[np.clip(np.asarray(steps, np.int64), 0, len(local) - 1)]
        R = quat_to_matrix(q)
        return (np.einsum("tij,tej->tei", R, local) if local.ndim == 3 else np.einsum("tij,ej->tei", R, local)), \
            self.radii


def _point(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference point alone as a bulk along ``n`` samples (see :meth:`Effector.at`)."""
    return np.zeros((n, 1, 3)), np.zeros(1)


def _gaps(ob: Obstacle, x: np.ndarray, shift: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances ``(K, E)`` m from the effector's spheres (reference points ``x (K, 3)``, centres
    ``shift (K, E, 3)`` from them, ``radii (E,)``) to ``ob``'s surface, and their gradients ``(K, E, 3)``."""
    K, E = shift.shape[:2]
    dist, n = ob.distance((x[:, None, :] + shift).reshape(-1, 3))
    return dist.reshape(K, E) - radii, n.reshape(K, E, 3)


def pinned_samples(t: np.ndarray, grip: np.ndarray | None) -> np.ndarray:
    """Samples ``(T,)`` bool within :data:`PIN_TIME` of a change of the gripper channel ``grip (T,)`` (at
    times ``t (T,)`` s): there the path keeps its reference, so a grasp or release happens where it was
    learned."""
    if grip is None:
        return np.zeros(len(t), bool)
    changes = t[1:][np.diff(np.asarray(grip)) != 0]
    if len(changes) == 0:
        return np.zeros(len(t), bool)
    return np.min(np.abs(t[:, None] - changes[None, :]), axis=1) <= PIN_TIME


def clearance(p: np.ndarray, obstacles: tuple[Obstacle, ...],
              bulk: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Distance ``(T,)`` m from the effector at each of ``p (T, 3)`` (its ``bulk`` there, :meth:`Effector.at`;
    the point alone without one) to the nearest obstacle's surface (inf without any)."""
    shift, radii = _point(len(p)) if bulk is None else bulk
    out = np.full(len(p), np.inf)
    for ob in obstacles:
        out = np.minimum(out, np.min(_gaps(ob, p, shift, radii)[0], axis=1))
    return out


def mahalanobis(p: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Mahalanobis distances ``(T,)`` of positions ``p (T, 3)`` to the tube ``mean (T, 3)``, ``cov (T, 3, 3)``."""
    e = p - mean
    return np.sqrt(np.maximum(np.einsum("ti,ti->t", e, np.linalg.solve(cov, e[..., None])[..., 0]), 0.0))


def _smoothness_bands(K: int, w_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonals 0, 1, 2 of ``w_s DᵀD`` over the ``K − 2`` free waypoints (``D`` the second difference
    over all ``K`` waypoints, the two ends fixed): 6, −4, 1 inside, 5 (or 4) on the diagonal's ends."""
    j = np.arange(1, K - 1)
    d0 = 4.0 + (j >= 2) + (j <= K - 3)
    return w_s * d0, np.full(K - 3, -4.0 * w_s), np.full(max(K - 4, 0), w_s)


@dataclass(frozen=True, eq=False)
class _Problem:
    """The coarse-grid problem: reference ``p (K, 3)``, tube ``mean (K, 3)``, precisions ``P (K, 3, 3)``,
    ``after (K,)`` where the bound holds, ``free (K,)`` the waypoints that may move (not the ends nor the
    pinned), the effector's sphere centres ``shift (K, E, 3)`` from the reference point and ``radii (E,)``,
    weights and obstacles."""

    p: np.ndarray
    mean: np.ndarray
    P: np.ndarray
    after: np.ndarray
    free: np.ndarray
    shift: np.ndarray
    radii: np.ndarray
    w_s: float
    w_o: float
    w_b: float
    need: float
    bound: float
    obstacles: tuple[Obstacle, ...]

    def gaps(self, d: np.ndarray, ob: Obstacle) -> tuple[np.ndarray, np.ndarray]:
        """The effector's distances ``(K, E)`` m to ``ob`` and their gradients ``(K, E, 3)`` at offsets ``d``."""
        return _gaps(ob, self.p + d, self.shift, self.radii)

    def terms(self, d: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """J, its gradient ``(K, 3)`` and the Gauss–Newton blocks ``(K, 3, 3)`` of every term but the
        smoothness (block-diagonal: each couples one waypoint's coordinates) at offsets ``d (K, 3)``."""
        Pd = np.einsum("kij,kj->ki", self.P, d)
        a = d[2:] - 2.0 * d[1:-1] + d[:-2]
        f = 0.5 * float(np.sum(d * Pd)) + 0.5 * self.w_s * float(np.sum(a * a))
        g, B = Pd.copy(), self.P.copy()
        g[2:] += self.w_s * a
        g[1:-1] -= 2.0 * self.w_s * a
        g[:-2] += self.w_s * a
        for ob in self.obstacles:
            dist, n = self.gaps(d, ob)
            h = np.maximum(self.need - dist, 0.0)
            f += 0.5 * self.w_o * float(np.sum(h * h))
            g -= self.w_o * np.einsum("ke,kei->ki", h, n)
            B += self.w_o * np.einsum("ke,kei,kej->kij", (h > 0).astype(float), n, n)
        e = self.p + d - self.mean
        Pe = np.einsum("kij,kj->ki", self.P, e)
        m = np.sqrt(np.maximum(np.sum(e * Pe, axis=1), 1e-24))
        over = np.where(self.after, np.maximum(m - self.bound, 0.0), 0.0)
        f += 0.5 * self.w_b * float(np.sum(over * over))
        g += (self.w_b * over / m)[:, None] * Pe
        B += (self.w_b * (over > 0) / m ** 2)[:, None, None] * Pe[:, :, None] * Pe[:, None, :]
        return f, g, B

    def step(self, g: np.ndarray, B: np.ndarray, bands: tuple[np.ndarray, ...]) -> np.ndarray:
        """The Gauss–Newton step ``(K, 3)`` (0 at the fixed ends and the pinned waypoints): ``H Δ = −g`` with
        ``H`` the blocks ``B`` plus the smoothness, solved banded (waypoint-major, half-bandwidth 6); a
        pinned waypoint's rows and columns are the identity's, so the others solve their reduced system."""
        Bi, n = B[1:-1], 3 * (len(B) - 2)
        ab = np.zeros((7, n))
        ab[6] = np.einsum("kii->ki", Bi).ravel() + np.repeat(bands[0], 3)
        off1 = np.zeros((len(Bi), 3))
        off1[:, 1], off1[:, 2] = Bi[:, 0, 1], Bi[:, 1, 2]
        ab[5, 1:] = off1.ravel()[1:]
        off2 = np.zeros((len(Bi), 3))
        off2[:, 2] = Bi[:, 0, 2]
        ab[4, 2:] = off2.ravel()[2:]
        ab[3, 3:] = np.repeat(bands[1], 3)
        ab[0, 6:] = np.repeat(bands[2], 3)
        rhs = -g[1:-1].ravel()
        fixed = np.repeat(~self.free[1:-1], 3)
        for k in range(1, 7):
            ab[6 - k, k:][fixed[k:] | fixed[:-k]] = 0.0
        ab[6, fixed], rhs[fixed] = 1.0, 0.0
        out = np.zeros_like(g)
        out[1:-1] = solveh_banded(ab, rhs).reshape(-1, 3)
        return out

    def harder(self) -> "_Problem":
        """The problem with the obstacle and bound weights raised :data:`HARDEN` fold: the two potentials
        tend to constraints and smoothness gives way (a penalty method)."""
        return replace(self, w_o=self.w_o * HARDEN, w_b=self.w_b * HARDEN)

    def solve(self, d: np.ndarray) -> np.ndarray:
        """Offsets ``(K, 3)`` minimizing J from ``d``: Gauss–Newton with a halving line search."""
        bands = _smoothness_bands(len(d), self.w_s)
        f, g, B = self.terms(d)
        for _ in range(MAX_ITERATIONS):
            delta = self.step(g, B, bands)
            for alpha in 0.5 ** np.arange(8):
                trial = d + alpha * delta
                f_new, g_new, B_new = self.terms(trial)
                if f_new < f:
                    break
            else:
                return d
            converged = f - f_new <= 1e-9 * max(f, 1e-12) or np.max(np.abs(alpha * delta)) < STEP_TOLERANCE
            d, f, g, B = trial, f_new, g_new, B_new
            if converged:
                break
        return d


def _push(problem: _Problem, v: np.ndarray, cov: np.ndarray, side: float = 1.0, widest: bool = False) -> np.ndarray:
    """Starting offsets ``(K, 3)``: each obstacle's free waypoints pushed sideways by their clearance deficit
    (the effector's sphere nearest the obstacle pushed away from its centre across the path, or with
    ``widest`` along the tube's widest direction across it), all to one side (``side`` ±1 flips it), so
    overlapping obstacles do not cancel."""
    p, need = problem.p, problem.need
    d0 = np.zeros_like(p)
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    tangent = np.where(speed > 1e-9, v / np.maximum(speed, 1e-12), 0.0)
    reference = None
    for ob in problem.obstacles:
        gaps = problem.gaps(np.zeros_like(p), ob)[0]
        e = np.argmin(gaps, axis=1)
        dist = gaps[np.arange(len(p)), e]
        hit = (dist < need) & problem.free
        if not np.any(hit):
            continue
        rel = p[hit] + problem.shift[hit, e[hit]] - ob.center
        lateral = rel - np.sum(rel * tangent[hit], axis=1, keepdims=True) * tangent[hit]
        u = lateral.sum(axis=0)
        if widest or np.linalg.norm(u) < 1e-9 * max(float(np.max(ob.size)), 1e-9):
            k = np.flatnonzero(hit)[np.argmin(dist[hit])]
            across = np.eye(3) - np.outer(tangent[k], tangent[k])
            u = np.linalg.eigh(across @ cov[k] @ across)[1][:, -1]
        u = side * u / np.linalg.norm(u) if reference is None else u / np.linalg.norm(u)
        if reference is not None and u @ reference < 0:   # an eigenvector's sign is arbitrary: keep the side
            u = -u
        reference = u if reference is None else reference
        d0[hit] += (need - dist[hit])[:, None] * u
    return d0


def avoid(t: np.ndarray, p: np.ndarray, v: np.ndarray, mean: np.ndarray, cov: np.ndarray, after: np.ndarray,
          obstacles: tuple[Obstacle, ...], limits: ExecutionLimits,
          bulk: tuple[np.ndarray, np.ndarray] | None = None, pinned: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Bend the path ``p, v (T, 3)`` (m, m/s at times ``t (T,)`` s) around ``obstacles`` inside the tube
    ``mean (T, 3)``, ``cov (T, 3, 3)`` (bound on the samples ``after (T,)``), keeping the effector's ``bulk``
    (:meth:`Effector.at` along the path; the point alone without one) clear and the ``pinned (T,)``
    samples (:func:`pinned_samples`) on the reference; returns the new positions and velocities and whether
    the path was changed (not when it already keeps its clearance)."""
    need = limits.clearance + limits.margin
    shift, radii = _point(len(t)) if bulk is None else bulk
    if np.min(clearance(p, obstacles, (shift, radii))) >= need:
        return p, v, False
    idx = np.unique(np.rint(np.linspace(0, len(t) - 1, min(limits.grid_steps, len(t)))).astype(np.int64))
    if len(idx) < 4:
        return p, v, False
    free = np.ones(len(idx), bool) if pinned is None else ~pinned[idx]
    free[[0, -1]] = False
    P = np.linalg.inv(cov[idx])
    p_bar = float(np.median(np.trace(P, axis1=1, axis2=2))) / 3.0
    h = float(t[idx[1]] - t[idx[0]])
    problem = _Problem(p[idx], mean[idx], P, after[idx], free, shift[idx], radii,
                       p_bar * (SMOOTH_TIME / h) ** 4, W_OBSTACLE * p_bar, W_BOUND, need,
                       limits.max_mahalanobis - BOUND_SLACK, obstacles)
    candidates: list[tuple[float, float, np.ndarray, np.ndarray]] = []   # (clearance, J, p, v)

    def clears(d: np.ndarray) -> bool:   # judged at the controller's rate, where the bound bites
        p_new, v_new = _resampled(t, idx, d, p, v, mean, cov, after, limits)
        gap = min(float(np.min(clearance(p_new, obstacles, (shift, radii)))), need)
        candidates.append((gap, problem.terms(d)[0], p_new, v_new))
        return gap >= need - STEP_TOLERANCE

    soft = [problem.solve(_push(problem, v[idx], cov[idx], *STARTS[0]))]
    for side, widest in STARTS[1:]:   # the next start only while the last falls short
        if clears(soft[-1]):
            break
        soft.append(problem.solve(_push(problem, v[idx], cov[idx], side, widest)))
    else:
        if not clears(soft[-1]):
            _harden(problem, soft, candidates, clears)
    top = max(c[0] for c in candidates)   # the clearer, then of paths as clear the cheaper (the smoother)
    _, _, p_best, v_best = min((c for c in candidates if c[0] >= top - CLEARANCE_TIE), key=lambda c: c[1])
    return p_best, v_best, True


def _harden(problem: _Problem, soft: list[np.ndarray], candidates: list, clears) -> None:
    """When no start clears: each start's solution, the clearest first, solved again under
    :meth:`_Problem.harder` up to :data:`HARDENINGS` times, until one ``clears``."""
    order = np.argsort([-c[0] for c in candidates])
    for d in (soft[i] for i in order):
        stage = problem
        for _ in range(HARDENINGS):
            stage = stage.harder()
            d = stage.solve(d)
            if clears(d):
                return


def _resampled(t: np.ndarray, idx: np.ndarray, d: np.ndarray, p: np.ndarray, v: np.ndarray, mean: np.ndarray,
               cov: np.ndarray, after: np.ndarray, limits: ExecutionLimits) -> tuple[np.ndarray, np.ndarray]:
    """The path ``p, v (T, 3)`` plus the grid offsets ``d (K, 3)`` at samples ``idx`` as a clamped cubic spline
    in time ``t (T,)`` s, any sample past the tube's bound (on ``after``) pulled back just inside it."""
    spline = CubicSpline(t[idx], d, axis=0, bc_type="clamped")
    p_new, v_new = p + spline(t), v + spline(t, 1)
    m = mahalanobis(p_new, mean, cov)
    over = after & (m > limits.max_mahalanobis)
    inside = limits.max_mahalanobis * (1.0 - 1e-9)   # just inside the bound, so rounding cannot put it past
    scale = np.where(over, inside / np.maximum(m, 1e-12), 1.0)[:, None]
    return mean + (p_new - mean) * scale, v_new
