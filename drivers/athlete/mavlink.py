"""MAVLink 2 for the limb: connections with optional signing and the joint / mocap message codec.

Wire layout (common dialect, MAVLink 2 only — ``MAVLINK20=1`` is set before
pymavlink is imported):

* ``HEARTBEAT`` at 1 Hz from the limb; the bridge calls the link down after
  ``heartbeat_timeout`` seconds without a valid one.
* ``DEBUG_FLOAT_ARRAY``: ``name = "limb"``, ``array_id`` = limb number,
  ``time_usec`` = sample time (µs, Unix epoch), ``data[0:6]`` = joint angles
  in radians, ``data[6]`` = the gripper's closure 0 (open) .. 1 (closed) on a
  limb with a gripper (the remaining floats are zero).
* ``ATT_POS_MOCAP``: an object pose from a motion-capture source; ``x, y, z``
  metres in the limb base frame, ``q`` = [w, x, y, z]. The bridge names the
  object after the sending ``(system, component)``.
* ``SET_ACTUATOR_CONTROL_TARGET`` (bridge → limb): joint targets. The common
  dialect has no joint-position message; this one addresses one vehicle's
  actuators directly, ``controls`` "normed to -1..+1" through a pass-through
  mixer, which a joint servo is. ``group_mlx`` = :data:`TARGET_GROUP`
  (payload), ``target_system`` / ``target_component`` = the limb,
  ``controls[0:6]`` = each joint's target mapped linearly from its range
  ``[lower, upper]`` onto [-1, 1], ``controls[6]`` = gripper closure 0..1
  as -1..1, ``controls[7]`` = 0.

Signing: with a 32-byte key every outgoing frame is signed and incoming
frames must carry a valid signature. pymavlink consults
``allow_unsigned_callback`` for unsigned *and* badly signed frames alike, so
the callback here lets through nothing, or HEARTBEAT only when
``allow_unsigned_heartbeat`` is set. Rejected frames come back from the
parser as ``BAD_DATA`` and are counted by the bridge.
"""

from __future__ import annotations

import math
import os
from typing import Any, Sequence

import numpy as np

os.environ["MAVLINK20"] = "1"  # must precede the first import of mavutil in this process
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
ARRAY_NAME = "limb"
N_JOINTS = 6
DATA_LENGTH = 58
LIMB_SYSTEM = 1             # default system id of the limb
LIMB_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER   # the component of the limb and of the bridge
BRIDGE_SYSTEM = 254         # default system id of the bridge (a ground-station-like peer)
MOCAP_COMPONENT = 197       # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, used for mocap senders by default
QUATERNION_TOLERANCE = 1e-2
TARGET_GROUP = 2            # SET_ACTUATOR_CONTROL_TARGET group: payload (a pass-through mixer)


class MessageError(ValueError):
    """A MAVLink message whose content does not follow the limb layout."""


def connect(url: str, *, system: int, component: int = LIMB_COMPONENT,
            key: bytes | None = None, allow_unsigned_heartbeat: bool = False) -> Any:
    """A pymavlink connection (``udpin:127.0.0.1:14560``, ``udpout:…``) speaking MAVLink 2, signed when ``key``."""
    conn = mavutil.mavlink_connection(url, source_system=system, source_component=component, dialect="common")
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    if key is not None:
        if len(key) != 32:
            raise ValueError(f"key: a MAVLink 2 signing key is 32 bytes, got {len(key)}")
        heartbeat = mavlink.MAVLINK_MSG_ID_HEARTBEAT

        def allow(_mav: Any, msg_id: int) -> bool:
            return allow_unsigned_heartbeat and msg_id == heartbeat

        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow)
    return conn


def joints_message(mav: Any, limb: int, q: Sequence[float], time_usec: int, gripper: float = 0.0) -> Any:
    """The DEBUG_FLOAT_ARRAY carrying joint angles ``q`` (radians) of ``limb`` and its ``gripper`` closure."""
    data = [float(v) for v in q] + [float(gripper)] + [0.0] * (DATA_LENGTH - len(q) - 1)
    return mav.debug_float_array_encode(int(time_usec), ARRAY_NAME.encode(), int(limb), data)


def decode_joints(msg: Any, n_joints: int = N_JOINTS) -> tuple[int, list[float], float]:
    """``(limb, q, time_s)`` of a DEBUG_FLOAT_ARRAY; :class:`MessageError` if it is not a limb array."""
    name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
    if name.rstrip("\x00") != ARRAY_NAME:
        raise MessageError(f"DEBUG_FLOAT_ARRAY.name: expected {ARRAY_NAME!r}, got {name!r}")
    q = [float(v) for v in list(msg.data)[:n_joints]]
    if len(q) != n_joints:
        raise MessageError(f"DEBUG_FLOAT_ARRAY.data: expected {n_joints} joint angles, got {len(q)}")
    if not all(math.isfinite(v) for v in q):
        raise MessageError(f"DEBUG_FLOAT_ARRAY.data: joint angles must be finite, got {q}")
    return int(msg.array_id), q, msg.time_usec * 1e-6


def decode_gripper(msg: Any, n_joints: int = N_JOINTS) -> float:
    """The gripper closure 0..1 after the joint angles of a DEBUG_FLOAT_ARRAY; :class:`MessageError` if not."""
    data = list(msg.data)
    closure = float(data[n_joints]) if len(data) > n_joints else math.nan
    if not 0.0 <= closure <= 1.0:
        raise MessageError(f"DEBUG_FLOAT_ARRAY.data[{n_joints}]: expected a gripper closure in [0, 1], got {closure}")
    return closure


def targets_message(mav: Any, target: tuple[int, int], q: Sequence[float], closure: float, lower: Sequence[float],
                    upper: Sequence[float], time_usec: int) -> Any:
    """SET_ACTUATOR_CONTROL_TARGET for joint targets ``q`` (radians, within ``[lower, upper]``) and ``closure``."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    c = 2.0 * (np.clip(np.asarray(q, float), lo, hi) - lo) / (hi - lo) - 1.0
    controls = [float(v) for v in c] + [2.0 * min(max(float(closure), 0.0), 1.0) - 1.0]
    controls += [0.0] * (8 - len(controls))
    return mav.set_actuator_control_target_encode(int(time_usec), TARGET_GROUP, int(target[0]), int(target[1]),
                                                  controls)


def decode_targets(msg: Any, lower: Sequence[float], upper: Sequence[float]) -> tuple[np.ndarray, float, float]:
    """``(q, closure, time_s)`` of a SET_ACTUATOR_CONTROL_TARGET; :class:`MessageError` if it is not a limb's."""
    if int(msg.group_mlx) != TARGET_GROUP:
        raise MessageError(f"SET_ACTUATOR_CONTROL_TARGET.group_mlx: expected {TARGET_GROUP}, got {msg.group_mlx}")
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    c = np.asarray(msg.controls, float)
    if not np.all(np.isfinite(c)) or np.any(np.abs(c) > 1.0 + 1e-6):
        raise MessageError(f"SET_ACTUATOR_CONTROL_TARGET.controls: expected finite values in [-1, 1], got {c.tolist()}")
    c = np.clip(c, -1.0, 1.0)
    q = lo + (c[:len(lo)] + 1.0) * (hi - lo) / 2.0
    return q, float((c[len(lo)] + 1.0) / 2.0), msg.time_usec * 1e-6


def mocap_message(mav: Any, p: Sequence[float], q: Sequence[float], time_usec: int) -> Any:
    """ATT_POS_MOCAP for a pose: ``p`` metres, ``q`` [w, x, y, z]."""
    return mav.att_pos_mocap_encode(int(time_usec), [float(v) for v in q], float(p[0]), float(p[1]), float(p[2]))


def decode_mocap(msg: Any) -> tuple[list[float], list[float]]:
    """``(p, q)`` of an ATT_POS_MOCAP, the quaternion renormalized; :class:`MessageError` when unusable."""
    p = [float(msg.x), float(msg.y), float(msg.z)]
    q = [float(v) for v in msg.q]
    if not all(math.isfinite(v) for v in p + q):
        raise MessageError(f"ATT_POS_MOCAP: values must be finite, got p={p} q={q}")
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise MessageError(f"ATT_POS_MOCAP.q: expected a unit quaternion, got norm {norm:.4g}")
    return p, [v / norm for v in q]


def heartbeat(conn: Any) -> None:
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
