"""The WAM's host-side control loop: Cartesian impedance with gravity compensation and safety, at 500 Hz.

libbarrett's model: the host reads the joint angles, computes joint torques
and sends them as packed puck torques every cycle. :meth:`WamController.update`
is that computation, on the host's own MuJoCo copy of :mod:`drivers.wam.model`
(the arm alone)::

    τ = Jpᵀ F + Jrᵀ M + Jᵀ Λ [a_d; 0] + g(q) + N (k_n (q_rest − q) − d_n q̇) − d_j q̇
    F = clip(K (p_d − p) + D (v_d − ṗ), F_MAX)         K: the command's 3 × 3, N/m
    M = R diag(k_r) Rᵀ e_r − D_r ω                       e_r: rotation vector to q_d (sign-invariant)

``g(q)`` is MuJoCo's ``qfrc_bias`` at zero velocity (gravity alone); ``N`` is
the null space of the tool Jacobian; ``D = 2 ζ √(m K)`` with ``m`` the mean
translational operational-space inertia; ``Λ = (J M⁻¹ Jᵀ + LAMBDA_DAMPING I)⁻¹`` the 6 × 6 one, so the feed-forward
accelerates the tool point without turning the hand (at a tool point past the wrist a scalar mass
would turn it); ``a_d`` the setpoints' acceleration, the difference of
consecutive setpoints' velocities of one execution over their times ``t`` (at most
``FEEDFORWARD_GAP`` s apart, else 0; clipped to ``MAX_FEEDFORWARD_ACCEL``), so a curved path is
not followed with the lag ``m a / K``; ``q̇`` is a first-order low-pass of
the position differences (libbarrett's ``joint_velocity_filter``, 180 rad/s).

Modes (``status`` detail ``control.mode``):

* ``free``: no setpoint yet: gravity compensation and joint damping, so an
  operator can guide the arm (teleoperation by hand);
* ``track``: the impedance law toward the latest setpoint;
* ``hold``: joint-space PD on the angles where holding began (libbarrett's
  ``joint_position_control`` gains) plus gravity; entered by a ``hold``
  command, by the **watchdog** (no fresh setpoint for ``watchdog`` s) or by
  a ``stop`` command; a fresh ``track`` setpoint resumes tracking, except
  after ``stop``, which needs a newer execution;
* ``estop``: :meth:`estop` or a velocity fault: hold, latched until :meth:`reset`.

Safety, every cycle: the stiffness' eigenvalues are clipped to
``MAX_STIFFNESS`` (libbarrett's ``tool_position_control`` kp) and the
rotational stiffness to ``MAX_ROT_STIFFNESS``; the Cartesian force to
``F_MAX`` (``tool_position_control.control_signal_limit``); a joint within
``LIMIT_ZONE`` of its limit is pushed back; a joint faster than its
``VELOCITY_LIMIT`` gets a braking torque instead of its own, and beyond
``VELOCITY_FAULT`` times the limit the controller e-stops; torques are
clipped to libbarrett's per-joint ``control_signal_limit`` (the control
term: gravity compensation comes on top, and the pucks saturate the sum). Each event is
counted in ``control.counters``; ``control.faults`` lists the latched ones.
Joint-velocity limits and the rotational-stiffness cap are ours: libbarrett
limits speed in the safety module's firmware (m/s at the elbow and tool).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from services.schema.command import CommandMessage

from . import model as wam_model
from .ik import rotation_error
from .kinematics import READY7, wam7

MAX_STIFFNESS = 2000.0        # N/m
MAX_ROT_STIFFNESS = 20.0      # N·m/rad, ours
F_MAX = 100.0                 # N
VELOCITY_LIMIT = np.array([2.0, 2.0, 2.5, 2.5, 3.0, 3.0, 3.0])   # rad/s, ours
VELOCITY_FAULT = 1.5          # × VELOCITY_LIMIT: e-stop
HOLD_KP = np.array([900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0])   # N·m/rad, libbarrett joint_position_control
HOLD_KD = np.array([10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05])          # N·m·s/rad
JOINT_DAMPING = np.array([0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.02])   # N·m·s/rad, ours
NULL_KP, NULL_KD = 2.0, 0.5   # N·m/rad, N·m·s/rad toward the rest pose, in the null space
LIMIT_ZONE = 0.1              # rad
LIMIT_KP = 200.0              # N·m/rad inside the zone
BRAKE_KD = 5.0                # N·m·s/rad per rad/s over the velocity limit
VELOCITY_CUTOFF = 180.0       # rad/s, libbarrett's joint_velocity_filter omega_p
DAMPING_RATIO = 1.0
FEEDFORWARD_GAP = 0.05        # s: setpoints farther apart give no acceleration feed-forward
MAX_FEEDFORWARD_ACCEL = 10.0  # m/s², ours
LAMBDA_DAMPING = 1e-2        # 1/kg and 1/(kg·m²) added to Λ⁻¹: Λ stays under 100 kg and 100 kg·m², ours
ROT_DAMPING = 0.2             # N·m·s/rad per √(N·m/rad): 2 √(I k_r) for a wrist inertia I of 0.01 kg·m²
MODES = ("free", "track", "hold", "estop")


@dataclass(frozen=True)
class Setpoint:
    """One decoded setpoint: position (3,) m, quaternion (4,), velocity (3,) m/s, acceleration (3,) m/s², K (3, 3)
    N/m and its square root, k_r (3,) N·m/rad, the execution it belongs to, its stream time ``t`` s and when it
    arrived (clock seconds)."""

    p: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    K: np.ndarray
    K_sqrt: np.ndarray
    kr: np.ndarray
    execution: int
    t: float
    received: float


class WamController:
    """Joint torques (7,) N·m from joint angles (7,) rad, following :class:`CommandMessage` setpoints.

    Thread-safe between :meth:`command` / :meth:`estop` (any thread) and :meth:`update` (the loop).
    """

    def __init__(self, *, rate: float = 500.0, watchdog: float = 0.1, rest: np.ndarray | None = None,
                 torque_limit: np.ndarray = wam_model.TORQUE_LIMIT, velocity_limit: np.ndarray = VELOCITY_LIMIT,
                 clock: Callable[[], float] = time.perf_counter):
        import mujoco
        self._mj = mujoco
        self.dt, self.watchdog, self.clock = 1.0 / rate, watchdog, clock
        self.torque_limit, self.velocity_limit = np.asarray(torque_limit, float), np.asarray(velocity_limit, float)
        chain = wam7().chain
        self.lower, self.upper = chain.lower, chain.upper
        self.rest = READY7.copy() if rest is None else chain.check_joints(rest, "rest")
        self.model = wam_model.load(table=False)
        self.data = mujoco.MjData(self.model)
        self._site = self.model.site(wam_model.TOOL_SITE).id
        self._jac = np.zeros((6, self.model.nv))
        self._M = np.zeros((self.model.nv, self.model.nv))
        self.mode, self.hold_reason = "free", ""
        self.faults: list[str] = []
        self.counters: Counter[str] = Counter()
        self.execution = -1
        self.stopped_execution = -1
        self.setpoint: Setpoint | None = None
        self.gripper: int | None = None    # of the last accepted setpoint that gave one: 0 open, 1 closed
        self.q_hold: np.ndarray | None = None
        self.tau = np.zeros(7)
        self._q_prev: np.ndarray | None = None
        self._qd = np.zeros(7)
        self._t_prev = 0.0
        self._lock = threading.Lock()
        self._pending: list[tuple[str, Any]] = []

    # -- inputs (any thread) --------------------------------------------------------
    def command(self, msg: CommandMessage, now: float | None = None) -> None:
        """Take one setpoint; older executions are ignored (counted)."""
        now = self.clock() if now is None else now
        with self._lock:
            self._pending.append(("command", (msg, now)))

    def estop(self, reason: str = "estop") -> None:
        """Emergency stop: hold where the arm is, ignore setpoints until :meth:`reset`."""
        with self._lock:
            self._pending.append(("estop", reason))

    def reset(self) -> None:
        """Clear latched faults; the arm stays held until a newer execution's setpoint."""
        with self._lock:
            self._pending.append(("reset", None))

    # -- the cycle ----------------------------------------------------------------
    def update(self, q: np.ndarray, now: float | None = None) -> np.ndarray:
        """Joint torques (7,) N·m for joint angles ``q`` (7,) rad read at ``now`` (clock seconds)."""
        now = self.clock() if now is None else now
        q = np.asarray(q, dtype=float)
        self._filter_velocity(q, now)
        self._take_pending(q)
        if self.mode == "track" and now - self.setpoint.received > self.watchdog:
            self._hold(q, "watchdog")
            self.counters["watchdog"] += 1
        self._kinematics(q)
        gravity = self._gravity()
        if self.mode == "track":
            tau = gravity + self._impedance(q) - JOINT_DAMPING * self._qd
        elif self.mode in ("hold", "estop"):
            tau = gravity + HOLD_KP * (self.q_hold - q) - HOLD_KD * self._qd
        else:
            tau = gravity - JOINT_DAMPING * self._qd
        self.tau = self._safety(q, tau, gravity)
        return self.tau

    def _filter_velocity(self, q: np.ndarray, now: float) -> None:
        if self._q_prev is not None:
            # the measured interval, kept near the period: a late cycle must not read as a fast joint
            dt = float(np.clip(now - self._t_prev, 0.5 * self.dt, 4.0 * self.dt))
            alpha = dt * VELOCITY_CUTOFF / (1.0 + dt * VELOCITY_CUTOFF)
            self._qd += alpha * ((q - self._q_prev) / dt - self._qd)
        self._q_prev, self._t_prev = q.copy(), now

    def _take_pending(self, q: np.ndarray) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for kind, value in pending:
            if kind == "estop":
                self._estop(q, value)
            elif kind == "reset":
                self.faults.clear()
                if self.mode == "estop":
                    self.mode = "hold"
                    self.stopped_execution = max(self.stopped_execution, self.execution)
            else:
                self._take_command(q, *value)

    def _take_command(self, q: np.ndarray, msg: CommandMessage, received: float) -> None:
        if msg.execution < self.execution or self.mode == "estop" or msg.execution <= self.stopped_execution:
            self.counters["commands_ignored"] += 1
            return
        self.execution = msg.execution
        self.counters["commands"] += 1
        if msg.gripper is not None:
            self.gripper = int(msg.gripper)
        if msg.mode == "stop":
            self.stopped_execution = msg.execution
            self._hold(q, "stop")
        elif msg.mode == "hold":
            if self.mode != "hold" or self.hold_reason != "command":
                self._hold(q, "command")
        else:
            self.setpoint = _setpoint(msg, received, self.setpoint)
            self.mode, self.hold_reason = "track", ""

    def _hold(self, q: np.ndarray, reason: str) -> None:
        self.mode, self.hold_reason, self.q_hold = "hold", reason, q.copy()

    def _estop(self, q: np.ndarray, reason: str) -> None:
        if self.mode != "estop":
            self.q_hold = q.copy()
        self.mode, self.hold_reason = "estop", reason
        if reason not in self.faults:
            self.faults.append(reason)
        self.counters["estops"] += 1

    # -- the laws -----------------------------------------------------------------
    def _kinematics(self, q: np.ndarray) -> None:
        self.data.qpos[:7] = q
        self.data.qvel[:] = 0.0
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_comPos(self.model, self.data)

    def _gravity(self) -> np.ndarray:
        out = np.zeros(self.model.nv)
        self._mj.mj_rne(self.model, self.data, 0, out)  # zero velocity: gravity alone
        return out[:7]

    def _impedance(self, q: np.ndarray) -> np.ndarray:
        sp = self.setpoint
        self._mj.mj_jacSite(self.model, self.data, self._jac[:3], self._jac[3:], self._site)
        J = self._jac[:, :7]
        p = self.data.site_xpos[self._site]
        R = self.data.site_xmat[self._site].reshape(3, 3)
        quat = np.empty(4)
        self._mj.mju_mat2Quat(quat, self.data.site_xmat[self._site])
        twist = J @ self._qd
        m, lam = self._operational_inertia(J)
        F = sp.K @ (sp.p - p) + 2 * DAMPING_RATIO * np.sqrt(m) * sp.K_sqrt @ (sp.v - twist[:3])
        norm = np.linalg.norm(F)
        if norm > F_MAX:
            F *= F_MAX / norm
            self.counters["force_clipped"] += 1
        Kr = R @ np.diag(sp.kr) @ R.T
        M = Kr @ rotation_error(sp.q, quat) - ROT_DAMPING * (R @ np.diag(np.sqrt(sp.kr)) @ R.T) @ twist[3:]
        null = np.eye(7) - J.T @ np.linalg.pinv(J).T
        wrench = lam[:, :3] @ sp.a
        scale = min(1.0, F_MAX / max(float(np.linalg.norm(wrench[:3])), 1e-12))   # bounded near a singular pose
        feedforward = J.T @ (scale * wrench)
        return J[:3].T @ F + J[3:].T @ M + feedforward + null @ (NULL_KP * (self.rest - q) - NULL_KD * self._qd)

    def _operational_inertia(self, J: np.ndarray) -> tuple[float, np.ndarray]:
        """The mean translational operational-space mass (kg, clipped) and the 6 × 6 inertia Λ at the tool."""
        self._mj.mj_makeM(self.model, self.data)
        self._mj.mj_fullM(self.model, self._M, self.data.qM)
        lam_inv = J @ np.linalg.solve(self._M[:7, :7], J.T)
        m = float(np.clip(3.0 / np.trace(lam_inv[:3, :3]), 0.5, 20.0))
        # the damped inverse keeps Λ bounded near a singular pose (a wrist pointing the hand straight down)
        return m, np.linalg.inv(lam_inv + LAMBDA_DAMPING * np.eye(6))

    def _safety(self, q: np.ndarray, tau: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        near_low, near_high = q < self.lower + LIMIT_ZONE, q > self.upper - LIMIT_ZONE
        if near_low.any() or near_high.any():
            self.counters["joint_limit"] += 1
            tau = tau + LIMIT_KP * (np.maximum(self.lower + LIMIT_ZONE - q, 0) - np.maximum(q - self.upper + LIMIT_ZONE, 0))
        speed = np.abs(self._qd)
        if (speed > VELOCITY_FAULT * self.velocity_limit).any() and self.mode != "estop":
            self._estop(q, "velocity")
        over = speed > self.velocity_limit
        if over.any():
            self.counters["velocity_limited"] += 1
            excess = self._qd - np.clip(self._qd, -self.velocity_limit, self.velocity_limit)
            tau = np.where(over, gravity - BRAKE_KD * HOLD_KD.clip(1.0) * excess, tau)
        # as in libbarrett, the limit bounds the control term; gravity compensation comes on top
        control = tau - gravity
        clipped = np.clip(control, -self.torque_limit, self.torque_limit)
        if (clipped != control).any():
            self.counters["torque_clipped"] += 1
        return gravity + clipped

    # -- status -------------------------------------------------------------------
    def status_detail(self, now: float | None = None) -> dict[str, Any]:
        """The ``control`` entry of the adapter's status (README "WAM driver")."""
        now = self.clock() if now is None else now
        age = None if self.setpoint is None else round(now - self.setpoint.received, 4)
        return {"mode": self.mode, "hold_reason": self.hold_reason, "execution": self.execution, "gripper": self.gripper,
                "faults": list(self.faults), "setpoint_age_s": age, "counters": dict(self.counters),
                "torque_nm": np.round(self.tau, 3).tolist()}


def _acceleration(msg: CommandMessage, v: np.ndarray, prev: Setpoint | None) -> np.ndarray:
    """The feed-forward acceleration (3,) m/s² from the previous setpoint of the same execution (module docstring)."""
    dt = None if prev is None or prev.execution != msg.execution else msg.t - prev.t
    if dt is None or not 0.0 < dt <= FEEDFORWARD_GAP:
        return np.zeros(3)
    a = (v - prev.v) / dt
    norm = float(np.linalg.norm(a))
    return a * (MAX_FEEDFORWARD_ACCEL / norm) if norm > MAX_FEEDFORWARD_ACCEL else a


def _setpoint(msg: CommandMessage, received: float, prev: Setpoint | None = None) -> Setpoint:
    K = np.asarray(msg.stiffness, dtype=float).reshape(3, 3)
    w, V = np.linalg.eigh(0.5 * (K + K.T))
    K = (V * np.clip(w, 0.0, MAX_STIFFNESS)) @ V.T
    kr = np.clip(np.asarray(msg.rotational_stiffness, dtype=float), 0.0, MAX_ROT_STIFFNESS)
    q = np.asarray(msg.q, dtype=float)
    K_sqrt = (V * np.sqrt(np.clip(w, 0.0, MAX_STIFFNESS))) @ V.T
    v = np.asarray(msg.velocity, float)
    return Setpoint(np.asarray(msg.p, float), q / np.linalg.norm(q), v, _acceleration(msg, v, prev), K, K_sqrt,
                    kr, msg.execution, float(msg.t), received)
