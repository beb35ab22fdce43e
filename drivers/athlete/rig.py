"""The limb, its bridge and its controller in lockstep over real MAVLink 2 frames on UDP loopback.

One :class:`LimbRig` holds the physics simulator (limb side) and the
bridge with its controller (host side), each on its own signed pymavlink
connection, and steps them on one simulated clock at the limb's rate: each
cycle the limb applies the targets it received, advances the physics one
period and sends its joints and the box and platform mocap; the bridge
reads them (a state sample), and the controller sends the next joint
target. Every frame is encoded, signed, sent, received and verified as on a
real link, only faster than real time, so demonstrations and executions are
reproducible.

:meth:`LimbRig.play` drives the limb with Cartesian :class:`~drivers.athlete.teleop.Setpoints`
(a scripted teleoperator, or an execution of a learned tube) and returns
what the bridge published as a :class:`pft.Trajectory`, with whether the box
ended on the platform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.sink import MemorySink
from pft.datasets.athlete import NAMES, TOOL_DOWN, Placement, start_pose
from pft.trajectory import Trajectory

from . import mavlink as mav
from .bridge import LimbBridge
from .control import LimbController
from .ik import LimbIK
from .kinematics import load_chain
from .physics import LimbPhysics
from .simulator import LimbSimulator
from .teleop import ScriptedOperator, Setpoints

RATE = 100.0      # Hz, the limb's joint stream and the controller's cycle
SETTLE = 1.5      # s the rig keeps running after the last setpoint (the box settles)
RECV_TIMEOUT = 0.5   # s to wait for a frame that was just sent on loopback
TOOL_DOWN_HINT = (0.0, 1.2, -1.8, -0.9, -1.57, 1.57)   # rad: a tool-down limb pose IK starts from


def start_joints(ik: LimbIK, placement: Placement) -> np.ndarray:
    """The limb's joints (n_joints,) rad with the tool pointing down at the task's start above the box."""
    sol = ik.solve(start_pose(placement), TOOL_DOWN, np.array(TOOL_DOWN_HINT))
    if not sol.converged:
        raise ValueError(f"placement: the task's start is out of the limb's reach "
                         f"(IK error {sol.position_error:.3g} m)")
    return sol.q


@dataclass(frozen=True, eq=False)
class Outcome:
    """``trajectory``: the bridge's states (points :data:`pft.datasets.athlete.NAMES`, ``D["gripper"]``);
    ``success``: the box rests on the platform at the end; ``box`` its final centre (3,) m;
    ``limb``, ``bridge``: the two sides' counters; ``control``: the controller's status."""

    trajectory: Trajectory
    success: bool
    box: np.ndarray
    limb: dict[str, int]
    bridge: dict[str, int]
    control: dict[str, Any]


class LimbRig:
    """The simulated limb behind MAVLink 2, with ``key`` (32 bytes) signing both directions."""

    def __init__(self, key: bytes, *, chain_path: str | None = None, limb_key: bytes | None = None):
        self.chain = load_chain(chain_path)
        self.host = mav.connect("udpin:127.0.0.1:0", system=mav.BRIDGE_SYSTEM, key=key)
        port = self.host.port.getsockname()[1]
        self.link = mav.connect(f"udpout:127.0.0.1:{port}", system=mav.LIMB_SYSTEM, key=limb_key or key)
        self.physics = LimbPhysics(self.chain)
        self.ik = LimbIK(self.chain)
        self.now = 0.0

    def close(self) -> None:
        self.host.close()
        self.link.close()

    def __enter__(self) -> "LimbRig":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _sides(self, q0: np.ndarray, placement: Placement) -> tuple[LimbSimulator, LimbBridge, MemorySink]:
        self.physics.reset(q0, placement)
        self.now = 0.0
        clock = lambda: self.now  # noqa: E731  (one simulated clock for both sides)
        sim = LimbSimulator(self.link, None, physics=self.physics, rate=RATE, clock=clock)
        controller = LimbController(self.host, self.chain, target=(mav.LIMB_SYSTEM, mav.LIMB_COMPONENT),
                                    rate=RATE, ik=self.ik)
        sink = MemorySink()
        objects = {(mav.LIMB_SYSTEM, mav.MOCAP_COMPONENT): "box",
                   (mav.LIMB_SYSTEM, mav.MOCAP_COMPONENT + 1): "platform"}
        bridge = LimbBridge(self.host, self.chain, sink, objects=objects, gripper=True, controller=controller,
                            status_interval=1.0, clock=clock)
        return sim, bridge, sink

    def play(self, setpoints: Setpoints, q0: np.ndarray, placement: Placement, *, settle: float = SETTLE,
             execution: int = 0) -> Outcome:
        """Drive the limb from joints ``q0`` (rad) in ``placement`` with ``setpoints``; see the module docstring."""
        sim, bridge, sink = self._sides(q0, placement)
        operator = ScriptedOperator(setpoints, execution=execution)
        n = int(np.ceil((setpoints.duration + settle) * RATE))
        for k in range(n + 1):
            self.now = (k + 1e-3) / RATE   # just after the tick: the simulator's summed periods do not drift past it
            sim.step(self.now)
            _drain(self.host, bridge.handle, "DEBUG_FLOAT_ARRAY")
            if not operator.done(self.now):
                bridge.controller.command(operator.command(self.now), self.now)
            if bridge.controller.tick(self.now) is not None:
                _drain(self.link, sim.handle, "SET_ACTUATOR_CONTROL_TARGET")
        bridge.publish_status(self.now, force=True)
        return Outcome(_trajectory(sink), self.physics.box_on_platform(), self.physics.box_pose()[0],
                       dict(sim.received), dict(bridge.counters), bridge.controller.status())


def _drain(conn: Any, handle: Any, want: str) -> None:
    """Handle frames on ``conn`` until one of type ``want`` (or a rejected one) was handled."""
    while True:
        msg = conn.recv_match(blocking=True, timeout=RECV_TIMEOUT)
        if msg is None:
            raise TimeoutError(f"no {want} frame within {RECV_TIMEOUT} s on the loopback link")
        handle(msg)
        if msg.get_type() in (want, "BAD_DATA"):
            return


def _trajectory(sink: MemorySink) -> Trajectory:
    """The bridge's published states as one trajectory (points in :data:`NAMES` order)."""
    states = sink.states
    if len(states) < 2:
        raise RuntimeError(f"the bridge published {len(states)} states; a trajectory needs 2")
    names = states[0][3]
    order = [names.index(n) for n in NAMES]
    t = np.array([s[0] for s in states])
    P = np.stack([s[1][order] for s in states])
    Q = np.stack([s[2][order] for s in states])
    D = {"gripper": np.array([s[5]["gripper"] for s in states])}
    return Trajectory.from_arrays(t, P, Q, names=NAMES, D=D)
