"""Planning time of pft.execute for a 10 s task at 500 Hz, with and without a sphere on the path (issue 13's
"planning, avoidance included, <= 50 ms for a 10 s task"). Not a test: run it and read the medians.

    python -m benchmarks.execute_timing [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pft import FlowTube, TaskLibrary
from pft.datasets import world3d
from pft.execute import Obstacle, plan_execution

RATE = 500.0
DURATION = 10.0   # s


def ten_second_tube() -> FlowTube:
    """``ball_to_bin`` learned from 8 demonstrations, generalized to a new scene, its timing stretched to 10 s."""
    entry = TaskLibrary().learn_activity("ball_to_bin", world3d.generate("ball_to_bin", 8, rng=0), n_envs=10,
                                         rng=0, calibrate=False)
    env = world3d.random_environment(1234)
    tube = entry.tube_for(world3d.demonstrate("ball_to_bin", env, rng=1234).initial_state())
    stretch = DURATION / tube.duration
    return FlowTube.from_moments(tube.mean, tube.cov, tube.time_mean * stretch, tube.time_std * stretch,
                                 n_dims=3, has_orientation=True, has_velocity=True, discrete=tube.discrete,
                                 n_demos=tube.n_demos, regularized=True)


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    tube = ten_second_tube()
    free = plan_execution(tube, rate_hz=RATE)
    sphere = Obstacle.of(free.p[len(free) // 2], 0.01)
    with_sphere = plan_execution(tube, rate_hz=RATE, obstacles=[sphere])
    print(f"samples: {len(free)} ({free.duration:.2f} s at {RATE:g} Hz); with the sphere: {with_sphere.report}")
    print(f"plan, no obstacle: median {_median_ms(lambda: plan_execution(tube, rate_hz=RATE), args.repeats):.1f} ms")
    ms = _median_ms(lambda: plan_execution(tube, rate_hz=RATE, obstacles=[sphere]), args.repeats)
    print(f"plan, sphere on the path (avoidance): median {ms:.1f} ms")


if __name__ == "__main__":
    main()
