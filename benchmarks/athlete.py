"""ATHLETE "move box to platform" (thesis sec. 7, Fig. 7-8 to 7-10): learn from 5 demonstrations, run new placements.

Every run goes through the MuJoCo limb behind signed MAVLink 2
(:class:`drivers.athlete.rig.LimbRig`). The demonstrations are a scripted
teleoperator (:func:`pft.datasets.athlete.operator_path`, human-like
variability) driving the limb; what the bridge published, down-sampled to
:data:`RECORD_RATE`, is learned with pft's normal learning
(``TaskLibrary.learn_activity``). Each new placement (drawn from a seed no
demonstration used) gets the tube for its initial state
(``TaskLibrary.tubes_from_here``); its execution
(:func:`pft.execute.plan_execution`: the demonstrations' timing, positions,
orientations and the gripper, at the limb's rate) is sent as setpoints through
the controller. Success: the box
rests on the platform when the run ends
(:meth:`drivers.athlete.physics.LimbPhysics.box_on_platform`).
"""

from __future__ import annotations

import argparse

import numpy as np

from drivers.athlete.rig import RATE, LimbRig, Outcome, start_joints
from drivers.athlete.teleop import Setpoints
from pft.execute import GRIPPER, plan_execution
from pft.datasets.athlete import NAMES, Placement, operator_path, random_placement
from pft.library import TaskLibrary
from pft.trajectory import State, Trajectory
from pft.tube import FlowTube

from .report import Report, Table

LABEL = "move_box_to_platform"
N_DEMOS = 5
RECORD_RATE = 20.0        # Hz of the learned demonstrations (the bridge streams at the limb's rate)
KEY = bytes(range(32))    # the benchmark's signing key (a fixed test key: nothing secret is at stake)


def demonstrate(rig: LimbRig, placement: Placement, rng: np.random.Generator) -> Outcome:
    """One teleoperated demonstration in ``placement``, through the rig."""
    t, P, Q, grip = operator_path(placement, rng=rng, dt=1.0 / RATE)
    return rig.play(Setpoints.checked(t, P, Q, grip), start_joints(rig.ik, placement), placement)


def decimate(traj: Trajectory, rate: float = RECORD_RATE) -> Trajectory:
    """Every sample nearest a multiple of ``1 / rate`` s (and the last one)."""
    step = max(int(round(1.0 / (rate * np.median(np.diff(traj.t))))), 1)
    keep = np.unique(np.append(np.arange(0, traj.n_steps, step), traj.n_steps - 1))
    return Trajectory.from_arrays(traj.t[keep], traj.P[keep], traj.Q[keep], names=traj.names,
                                  D={k: v[keep] for k, v in traj.D.items()})


def initial_state(rig: LimbRig, q0: np.ndarray, placement: Placement) -> State:
    """The environment the execution starts in: the effector at ``q0``, the box and platform where they stand."""
    p, q = rig.ik.pose(q0)
    P = np.vstack([p, placement.centres()])
    Q = np.vstack([q, np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))])
    return State.from_arrays(0.0, P, Q, names=NAMES, D={"gripper": 0})


def tube_setpoints(tube: FlowTube) -> Setpoints:
    """The execution of ``tube`` (:func:`pft.execute.plan_execution` at the limb's rate, from step 0) as setpoints."""
    execution = plan_execution(tube, rate_hz=RATE)
    return Setpoints.checked(execution.t, execution.p, execution.q, execution.channels[GRIPPER])


def learn(rig: LimbRig, seed: int) -> tuple[TaskLibrary, list[Outcome]]:
    """Record :data:`N_DEMOS` demonstrations (placements and operator from ``seed``) and learn the task."""
    rng = np.random.default_rng([seed, 0])
    outcomes = [demonstrate(rig, random_placement(rng), rng) for _ in range(N_DEMOS)]
    library = TaskLibrary()
    library.learn_activity(LABEL, [decimate(o.trajectory) for o in outcomes], rng=seed)
    return library, outcomes


def run(n_placements: int = 20, seed: int = 0) -> dict:
    """Learn from 5 demonstrations, execute in ``n_placements`` new placements; ``{"n", "success", ...}``."""
    if int(n_placements) < 1:
        raise ValueError(f"n_placements: expected at least 1, got {n_placements}")
    with LimbRig(KEY) as rig:
        library, demos = learn(rig, seed)
        rng = np.random.default_rng([seed, 1])
        results, errors = [], []
        for i in range(int(n_placements)):
            placement = random_placement(rng)
            q0 = start_joints(rig.ik, placement)
            tube = library.tubes_from_here(initial_state(rig, q0, placement))[LABEL]
            out = rig.play(tube_setpoints(tube), q0, placement, execution=i + 1)
            results.append(out.success)
            errors.append(float(np.linalg.norm(out.box[:2] - placement.platform)))
    return {"n": len(results), "success": float(np.mean(results)),
            "demos_success": float(np.mean([o.success for o in demos])),
            "box_to_platform_centre_m": {"median": float(np.median(errors)), "max": float(np.max(errors))},
            "failed": [i for i, ok in enumerate(results) if not ok]}


def bench(args: argparse.Namespace) -> Report:
    """``pft bench athlete``: :func:`run` as a report (``--quick``: 3 placements)."""
    n = 3 if args.quick else args.placements
    data = run(n, args.seed)
    table = Table(f"move box to platform, 5 demonstrations, {n} new placements (seed {args.seed})",
                  ["figure", "value", "target"])
    table.add("success", data["success"], ">= 0.95")
    table.add("demonstrations that succeeded", data["demos_success"], "")
    table.add("box centre to platform centre, median (m)", data["box_to_platform_centre_m"]["median"], "")
    table.add("box centre to platform centre, max (m)", data["box_to_platform_centre_m"]["max"], "")
    return Report("athlete-quick" if args.quick else "athlete", data, [table])


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("athlete", help="ATHLETE move box to platform in MuJoCo through MAVLink: learn, execute")
    p.add_argument("--placements", type=int, default=20, help="new placements executed (default 20, --quick 3)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(bench=bench)
