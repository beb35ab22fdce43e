"""pft.execute.room: whether a continuous path inside the tube's bound passes the obstacles, on hand-made tubes."""

from __future__ import annotations

import numpy as np
import pytest

from pft.execute import ExecutionLimits
from pft.execute import obstacles as ob
from pft.execute.obstacles import Effector, Obstacle, avoid, clearance, mahalanobis
from pft.execute.room import _clear, has_room

LIMITS = ExecutionLimits()
T = np.linspace(0.0, 1.0, 501)
PATH = np.column_stack([np.linspace(0.0, 0.2, len(T)), np.zeros((len(T), 2))])   # along x, 20 cm/s
POINT = Effector.of(np.zeros((1, 3)), [0.0]).at(np.tile([1.0, 0.0, 0.0, 0.0], (len(T), 1)))


def _tube(sx: float, sy: float, sz: float) -> np.ndarray:
    return np.tile(np.diag([sx, sy, sz]) ** 2, (len(T), 1, 1))


def _room(cov: np.ndarray, obstacles: tuple[Obstacle, ...], pinned: np.ndarray | None = None) -> bool:
    pinned = np.zeros(len(T), bool) if pinned is None else pinned
    return has_room(PATH, PATH, cov, POINT, obstacles, pinned, LIMITS.max_mahalanobis, LIMITS.clearance)


def test_a_sphere_on_the_path_of_a_wide_tube_has_room_and_of_a_narrow_one_none():
    sphere = (Obstacle.of([0.1, 0.0, 0.0], 0.01),)
    assert _room(_tube(0.01, 0.01, 0.01), sphere)          # 3 cm of bound beside a 1 cm sphere
    assert not _room(_tube(0.01, 0.005, 0.005), sphere)    # 1.5 cm: short of radius + clearance
    assert _room(_tube(0.01, 0.005, 0.005), (Obstacle.of([0.1, 0.0, 0.5], 0.01),))   # off the path: nothing to pass


@pytest.mark.parametrize("field, change", [
    ("p", lambda a: a["p"][:, :2]), ("cov", lambda a: a["cov"][:-1]), ("mean", lambda a: a["mean"] * np.nan),
    ("bulk centres", lambda a: (a["bulk"][0][:, :, :2], a["bulk"][1])), ("pinned", lambda a: a["pinned"][1:]),
    ("bound", lambda a: -1.0), ("bound", lambda a: None), ("bulk", lambda a: (a["bulk"][0],)),
    ("pinned", lambda a: np.full(len(T), 0.5))])
def test_bad_input_is_refused_naming_the_argument(field, change):
    args = {"p": PATH, "mean": PATH, "cov": _tube(0.01, 0.01, 0.01), "bulk": POINT, "obstacles": (),
            "pinned": np.zeros(len(T), bool), "bound": 3.0, "need": 0.01}
    key = {"bulk centres": "bulk"}.get(field, field)
    args[key] = change(args)
    with pytest.raises(ValueError, match=field):
        has_room(**args)


def test_a_blocked_sample_where_the_path_is_pinned_has_no_room():
    sphere = (Obstacle.of([0.1, 0.0, 0.0], 0.01),)
    pinned = np.abs(PATH[:, 0] - 0.1) < 0.005
    assert not _room(_tube(0.01, 0.01, 0.01), sphere, pinned)
    assert _room(_tube(0.01, 0.01, 0.01), sphere, np.abs(PATH[:, 0] - 0.18) < 0.005)   # pinned elsewhere


def test_room_at_every_sample_on_its_own_is_not_room_when_the_clear_side_switches_without_a_way_across():
    """A flat tube (wide in y): a sphere on the -y side, then one on the +y side, each covering the path's
    centre line and too wide to pass on its own side; at every sample some shift clears both, but the path
    must pass the first at +y and the second at -y, and nowhere between them may it cross y = 0."""
    cov = _tube(0.004, 0.018, 0.004)
    first, second = Obstacle.of([0.07, -0.02, 0.0], 0.03), Obstacle.of([0.13, 0.02, 0.0], 0.03)
    both = (first, second)
    stuck = clearance(PATH, both, POINT) < LIMITS.clearance
    each = _clear(PATH[stuck], cov[stuck], POINT[0][stuck], POINT[1], both, LIMITS.max_mahalanobis, LIMITS.clearance)
    assert np.all(each.reshape(len(each), -1).any(axis=1))   # every blocked sample on its own has room
    assert not _room(cov, both)
    assert _room(cov, (first,)) and _room(cov, (second,))


def test_hardening_the_penalties_clears_a_sphere_the_soft_bound_lets_the_smooth_path_cut(monkeypatch):
    """The tube is wide in y only for 4 cm about the sphere: the smoothest bend leaves it before and after,
    where the soft wall gives way and the pull back onto the bound brings the path within the clearance."""
    t = np.linspace(0.0, 4.0, 2001)
    p = np.column_stack([np.linspace(0.0, 0.4, len(t)), np.zeros((len(t), 2))])
    cov = np.zeros((len(t), 3, 3))
    cov[:, 0, 0] = cov[:, 2, 2] = 0.002 ** 2
    cov[:, 1, 1] = np.where(np.abs(p[:, 0] - 0.2) < 0.02, 0.012, 0.002) ** 2
    sphere = (Obstacle.of([0.2, 0.0, 0.0], 0.0145),)

    def planned() -> np.ndarray:
        return avoid(t, p, np.gradient(p, t, axis=0), p, cov, np.ones(len(t), bool), sphere, LIMITS)[0]

    monkeypatch.setattr(ob, "HARDENINGS", 0)
    assert np.min(clearance(planned(), sphere)) < LIMITS.clearance
    monkeypatch.undo()
    hard = planned()
    assert np.min(clearance(hard, sphere)) >= LIMITS.clearance
    assert np.max(mahalanobis(hard, p, cov)) <= LIMITS.max_mahalanobis


@pytest.mark.parametrize("radius", [0.005, 0.01])
def test_the_planners_path_clears_wherever_the_room_check_finds_room(radius):
    sphere = (Obstacle.of([0.1, 0.0, 0.0], radius),)
    cov = _tube(0.01, 0.01, 0.01)
    assert _room(cov, sphere)
    p_new = avoid(T, PATH, np.gradient(PATH, T, axis=0), PATH, cov, np.ones(len(T), bool), sphere, LIMITS)[0]
    assert np.min(clearance(p_new, sphere)) >= LIMITS.clearance


def _bend_scene(rng: np.random.Generator):
    """A straight-ish path, a tube wide about one sphere on it (widths, place and size at random)."""
    n = int(rng.integers(800, 2000))
    t = np.linspace(0.0, n / 500, n)
    length = rng.uniform(0.2, 0.6)
    p = np.column_stack([np.linspace(0.0, length, n), 0.02 * np.sin(np.linspace(0.0, rng.uniform(0, 6), n)),
                         np.zeros(n)])
    base, wide, half = rng.uniform(0.002, 0.006), rng.uniform(0.004, 0.02), rng.uniform(0.01, 0.08)
    x0 = rng.uniform(0.3, 0.7) * length
    near = np.abs(p[:, 0] - x0) < half
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = base ** 2
    cov[:, 1, 1] = np.where(near, wide, base) ** 2
    cov[:, 2, 2] = np.where(near, rng.uniform(min(base, wide), max(base, wide)), base) ** 2
    k = int(np.argmin(np.abs(p[:, 0] - x0)))
    return t, p, cov, (Obstacle.of(p[k] + rng.normal(0, 0.004, 3), rng.uniform(0.003, 0.02)),)


def test_hardening_neither_refuses_a_plan_the_soft_penalties_ran_nor_keeps_a_rougher_one(monkeypatch):
    rng = np.random.default_rng(1)
    for _ in range(30):
        t, p, cov, sphere = _bend_scene(rng)
        plans = {}
        for hardenings in (0, ob.HARDENINGS):
            monkeypatch.setattr(ob, "HARDENINGS", hardenings)
            q = avoid(t, p, np.gradient(p, t, axis=0), p, cov, np.ones(len(t), bool), sphere, LIMITS)[0]
            acc = np.gradient(np.gradient(q - p, t, axis=0), t, axis=0)
            plans[hardenings] = (float(np.min(clearance(q, sphere))), float(np.max(np.linalg.norm(acc, axis=1))))
        (soft_gap, soft_acc), (hard_gap, hard_acc) = plans[0], plans[ob.HARDENINGS]
        if soft_gap >= LIMITS.clearance:
            assert hard_gap >= LIMITS.clearance
            assert hard_acc <= soft_acc * (1 + 1e-9) or hard_gap > soft_gap + ob.CLEARANCE_TIE
