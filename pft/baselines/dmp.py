"""The execution baseline: a dynamic movement primitive with its obstacle coupling term (movement_primitives).

The off-the-shelf answer to "reproduce a demonstrated motion around an obstacle": a DMP (Ijspeert et al.,
Neural Computation 2013) learns the forcing term of the motion and replays it from a start to a goal;
the coupling term of Park et al. (Humanoids 2008) / Hoffmann et al. (ICRA 2009) steers the velocity
away from point obstacles, ``C_t = γ R ẏ θ exp(−β θ)``. It is given what pft is given: the DMP
imitates the mean of the tube generalized to the scene (same timing, same start and goal), so the
comparison is about the obstacle only. It sees a sphere or box as its centre, the only obstacle the
coupling term knows. Needs the ``bench`` extra (movement_primitives, pytransform3d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D

from ..execute.nominal import Nominal
from ..execute.obstacles import Obstacle
from ..tube import FlowTube

N_WEIGHTS = 50             # forcing-term weights per dimension (the tube's shape within a few mm)
GAMMA = 1000.0             # coupling gain γ, the library's default
BETA = 20.0 / math.pi      # coupling angle decay β, the library's default
IMITATION_RATE = 100.0     # Hz, samples of the tube's mean the DMP imitates


@dataclass(frozen=True, eq=False)
class DMPPath:
    """A DMP rollout: ``t (T,)`` s, ``p (T, 3)`` m, ``velocity (T, 3)`` m/s."""

    t: np.ndarray
    p: np.ndarray
    velocity: np.ndarray


class _Coupling:
    """The sum of one Park/Hoffmann coupling term per obstacle centre."""

    def __init__(self, centres: Sequence[np.ndarray], gamma: float, beta: float) -> None:
        self.terms = [CouplingTermObstacleAvoidance3D(c, gamma, beta) for c in centres]

    def coupling(self, y: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cd, cdd = np.zeros(3), np.zeros(3)
        for term in self.terms:
            a, b = term.coupling(y, yd)
            cd, cdd = cd + a, cdd + b
        return cd, cdd


def dmp_execution(tube: FlowTube, *, rate_hz: float, obstacles: Sequence[Obstacle] = (),
                  n_weights: int = N_WEIGHTS, gamma: float = GAMMA, beta: float = BETA,
                  goal: np.ndarray | None = None) -> DMPPath:
    """The DMP of ``tube``'s mean, rolled out at ``rate_hz`` from its first position to ``goal (3,)`` m (the
    DMP's goal; the mean's last position without one) with a coupling term per obstacle. Raises ValueError
    on a bad rate, weight count or goal."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz: expected a finite positive rate in Hz, got {rate_hz!r}")
    if int(n_weights) != n_weights or n_weights < 2:
        raise ValueError(f"n_weights: expected an integer >= 2, got {n_weights!r}")
    nominal = Nominal.of(tube)
    T = np.linspace(0.0, nominal.duration, max(int(nominal.duration * IMITATION_RATE), 10) + 1)
    Y = nominal.position(T)[0]
    dmp = DMP(n_dims=3, execution_time=nominal.duration, dt=1.0 / rate_hz, n_weights_per_dim=int(n_weights))
    dmp.imitate(T, Y)
    end = Y[-1] if goal is None else np.asarray(goal, float)
    if end.shape != (3,) or not np.all(np.isfinite(end)):
        raise ValueError(f"goal: expected a finite position (3,) m, got {np.shape(goal)}")
    dmp.configure(start_y=Y[0], goal_y=end)
    coupling = _Coupling([ob.center for ob in obstacles], gamma, beta) if obstacles else None
    t, p = dmp.open_loop(coupling_term=coupling)
    return DMPPath(np.asarray(t), np.asarray(p), np.gradient(np.asarray(p), np.asarray(t), axis=0))
