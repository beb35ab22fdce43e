"""The WAM adapter, its controller and the physics simulator in lockstep over the real CAN protocol.

:class:`LoopBus` hands every frame the adapter sends to
:meth:`~drivers.wam.simulator.WamSimulator.handle` and queues the replies;
adapter and simulator share a clock that :meth:`LockstepRig.run` advances one
control period per cycle. The frames are the real protocol (position polls,
packed torques, quantized counts and torques); only the scheduling is
deterministic, so tests and benchmarks repeat exactly and run faster than
real time.

``python -m drivers.wam.lockstep`` prints the compliance figure of issue 13:
the deflection under a 10 N push at two stiffnesses, as JSON.
"""

from __future__ import annotations

import argparse
import json
from collections import deque
from typing import Callable

import can
import numpy as np

from drivers.motion import JointMotion
from drivers.sink import MemorySink
from services.schema.command import CommandMessage

from .adapter import WamAdapter
from .control import WamController
from .kinematics import wam7
from .physics import Target, WamPhysics
from .simulator import WamSimulator

PERIOD = 0.002  # s, libbarrett's 500 Hz


class Clock:
    """A clock the rig advances: seconds."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class LoopBus:
    """A bus whose far end is ``sim``: sent frames are answered at once; an empty ``recv`` lets the timeout pass."""

    def __init__(self, sim: WamSimulator, clock: Clock):
        self.sim, self.clock, self.queue = sim, clock, deque()

    def send(self, msg: can.Message) -> None:
        self.queue.extend(self.sim.handle(msg))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.queue:
            return self.queue.popleft()
        self.clock.now += timeout or 0.0
        return None


class LockstepRig:
    """Adapter + controller + physics simulator of one WAM 7; ``table`` builds the table and objects,
    ``hand`` adds the hand pucks (11–13), ``operator`` (a motion or target, :mod:`drivers.wam.physics`) guides the arm;
    ``objects`` (name → (x, y) or (x, y, z) m) and ``q0`` (7,) rad are :class:`~drivers.wam.physics.WamPhysics`'."""

    def __init__(self, *, table: bool = False, hand: bool = False, watchdog: float = 0.1, robot: str = "wam1",
                 operator: "JointMotion | Target | None" = None, objects: dict[str, tuple[float, ...]] | None = None,
                 q0: np.ndarray | None = None):
        self.clock = Clock()
        arm = wam7()
        self.robot = robot
        self.physics = WamPhysics(objects, q0=q0, table=table)
        hand_pucks = (11, 12, 13) if hand else ()
        self.sim = WamSimulator(None, arm, operator if isinstance(operator, JointMotion) else None,
                                physics=self.physics, awake=True, hand_pucks=hand_pucks, clock=self.clock)
        if operator is not None and not isinstance(operator, JointMotion):
            self.physics.set_operator(operator)
        self.controller = WamController(watchdog=watchdog, clock=self.clock)
        self.sink = MemorySink()
        self.adapter = WamAdapter(LoopBus(self.sim, self.clock), arm, self.sink, controller=self.controller,
                                  clock=self.clock, hand_pucks=hand_pucks)
        self.adapter.identify()
        self.seq = 0

    def run(self, seconds: float, command: Callable[["LockstepRig"], CommandMessage] | None = None) -> None:
        """``seconds`` of 500 Hz cycles; ``command(rig)``, if given, supplies a setpoint before each."""
        for _ in range(int(round(seconds / PERIOD))):
            self.clock.now += PERIOD
            if command is not None:
                self.adapter.command(command(self))
            self.adapter.step()

    def setpoint(self, p: np.ndarray, q: np.ndarray, k: float = 800.0, kr: float = 10.0, execution: int = 1,
                 mode: str = "track", gripper: int | None = None) -> Callable[["LockstepRig"], CommandMessage]:
        """A constant setpoint: ``p`` (3,) m, ``q`` (4,), isotropic stiffness ``k`` N/m, ``kr`` N·m/rad."""
        def make(rig: "LockstepRig") -> CommandMessage:
            rig.seq += 1
            return CommandMessage(robot=rig.robot, execution=execution, seq=rig.seq, t=rig.clock.now, p=list(p),
                                  q=list(q), stiffness=[k, 0, 0, 0, k, 0, 0, 0, k], rotational_stiffness=[kr] * 3,
                                  mode=mode, gripper=gripper)
        return make

    def tool(self) -> tuple[np.ndarray, np.ndarray]:
        """The simulated tool's position (3,) m and orientation (4,)."""
        return self.physics.tool_pose()


def push_deflection(k: float, force: np.ndarray, *, settle: float = 0.5, push: float = 1.5,
                    release: float = 1.5) -> tuple[float, float]:
    """Deflection (m) of the tool held at stiffness ``k`` N/m under ``force`` (3,) N, and its offset after release."""
    rig = LockstepRig()
    p0, q0 = rig.tool()
    command = rig.setpoint(p0, q0, k=k)
    rig.run(settle, command)
    rest, _ = rig.tool()
    rig.physics.push(force)
    rig.run(push, command)
    deflection = float(np.linalg.norm(rig.tool()[0] - rest))
    rig.physics.push(None)
    rig.run(release, command)
    return deflection, float(np.linalg.norm(rig.tool()[0] - rest))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="WAM compliance: deflection under a push at two stiffnesses")
    parser.add_argument("--soft", type=float, default=200.0, help="N/m (default %(default)s)")
    parser.add_argument("--stiff", type=float, default=2000.0, help="N/m (default %(default)s)")
    parser.add_argument("--force", type=float, default=10.0, help="N, sideways (default %(default)s)")
    args = parser.parse_args(argv)
    force = np.array([0.0, args.force, 0.0])
    soft, soft_back = push_deflection(args.soft, force)
    stiff, stiff_back = push_deflection(args.stiff, force)
    print(json.dumps({"stiffness_ratio": args.stiff / args.soft, "deflection_m": {"soft": soft, "stiff": stiff},
                      "deflection_ratio": soft / stiff, "offset_after_release_m": {"soft": soft_back,
                                                                                    "stiff": stiff_back}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
