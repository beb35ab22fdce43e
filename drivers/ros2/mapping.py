"""The mapping file and the one conversion ROS messages → pft samples (the live bridge and the bags share it).

A mapping (JSON, see docs/ros2.md) names a *source* for the effector, for every object and every channel::

    {"robot": "ur1", "domain": 0,
     "effector": {"topic": "/tf", "type": "tf2_msgs/msg/TFMessage", "frame": "tool0", "parent": "world"},
     "objects": {"cup": {"topic": "/cup_pose", "type": "geometry_msgs/msg/PoseStamped"}},
     "C": {"wrist": {"topic": "/joint_states", "type": "sensor_msgs/msg/JointState", "joint": "wrist_3"}},
     "D": {"gripper": {"topic": "/gripper_closed", "type": "std_msgs/msg/Bool"}}}

A pose source is a ``PoseStamped`` (its pose as sent), a ``TFMessage`` (``frame`` looked up in ``parent``
through the tf tree of every tf topic, static ones from ``tf_static``) or a ``JointState`` with ``chain`` (a
chain file like drivers/athlete/limb.json; the tool pose). A continuous channel is a ``Float64`` or a joint's
position; a discrete one a ``Bool`` or ``joint`` with ``above`` (1 when the position exceeds it).
Each message on the effector's topic makes one sample once every object and channel has been seen.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import msgspec
import numpy as np

from pft.codec import PayloadError, convert
from pft.sample import Pose, Sample

from .cdr import BOOL, FLOAT64, JOINT_STATE, POSE_STAMPED, TF_MESSAGE, Decoded, MessageError
from .tf import TfTree, matrix_pose, pose_matrix

POSE_TYPES = (POSE_STAMPED, TF_MESSAGE, JOINT_STATE)
C_TYPES = (FLOAT64, JOINT_STATE)
D_TYPES = (BOOL, JOINT_STATE)


class Source(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where one point or channel comes from (see the module docstring for which fields each type takes)."""

    topic: str
    type: str
    frame: str | None = None
    parent: str | None = None
    chain: str | None = None
    joint: str | None = None
    above: float | None = None


class Mapping(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A parsed, checked mapping file; ``domain`` is the ROS_DOMAIN_ID of the rmw_zenoh keys, ``label`` the
    task of the demonstrations read through it (optional)."""

    effector: Source
    robot: str = "ros2"
    label: str | None = None
    domain: int = 0
    objects: dict[str, Source] = {}
    C: dict[str, Source] = {}
    D: dict[str, Source] = {}
    tf_static: str = "/tf_static"

    def topics(self, what: str = "mapping") -> dict[str, str]:
        """Every topic to read → its message type (tf topics include ``tf_static`` when a source uses tf)."""
        out: dict[str, str] = {}
        for where, src in self.sources():
            if out.setdefault(src.topic, src.type) != src.type:
                raise PayloadError(f"{what}.{where}.type: topic {src.topic!r} is also mapped as {out[src.topic]!r}")
        if TF_MESSAGE in out.values():
            out.setdefault(self.tf_static, TF_MESSAGE)
        return out

    def sources(self) -> list[tuple[str, Source]]:
        return [("effector", self.effector), *[(f"objects.{n}", s) for n, s in self.objects.items()],
                *[(f"C.{n}", s) for n, s in self.C.items()], *[(f"D.{n}", s) for n, s in self.D.items()]]


def ros2_name(typename: str) -> str:
    """``pkg/Type`` (ROS 1 style) or ``pkg/msg/Type`` → ``pkg/msg/Type``."""
    parts = str(typename).split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else str(typename)


def _check_source(src: Source, where: str, allowed: tuple[str, ...], role: str) -> Source:
    typ = ros2_name(src.type)
    if typ not in allowed:
        raise PayloadError(f"{where}.type: {src.type!r} is not supported for {role}; "
                           f"expected one of {list(allowed)}")
    if not src.topic.startswith("/") or src.topic.endswith("/") or "//" in src.topic:
        raise PayloadError(f"{where}.topic: expected an absolute ROS topic name like '/pose', "
                           f"got {src.topic!r}")
    need = {TF_MESSAGE: ("frame", "parent")}.get(typ, ())
    if typ == JOINT_STATE:
        need = ("chain",) if role == "a pose" else ("joint", "above") if role == "a discrete channel" else ("joint",)
    for field in need:
        if getattr(src, field) is None:
            raise PayloadError(f"{where}.{field}: required for a {typ} source of {role}")
    return msgspec.structs.replace(src, type=typ)


def mapping_from_dict(doc: Any, where: str = "mapping", base: Path | None = None) -> Mapping:
    """A checked :class:`Mapping`; chain paths are resolved against ``base``; errors name the field."""
    m = convert(doc, Mapping, where)
    fix = (lambda s: s if s.chain is None or base is None else msgspec.structs.replace(s, chain=str(base / s.chain)))
    m = msgspec.structs.replace(
        m, effector=fix(_check_source(m.effector, f"{where}.effector", POSE_TYPES, "a pose")),
        objects={n: fix(_check_source(s, f"{where}.objects.{n}", POSE_TYPES, "a pose")) for n, s in m.objects.items()},
        C={n: _check_source(s, f"{where}.C.{n}", C_TYPES, "a continuous channel") for n, s in m.C.items()},
        D={n: _check_source(s, f"{where}.D.{n}", D_TYPES, "a discrete channel") for n, s in m.D.items()})
    if not 0 <= m.domain <= 232:
        raise PayloadError(f"{where}.domain: a ROS_DOMAIN_ID is 0..232, got {m.domain}")
    m.topics(where)
    for name, src in m.sources():
        if src.chain is not None:
            _load_chain(src.chain, f"{where}.{name}.chain")
    return m


def load_mapping(path: str | Path) -> Mapping:
    """Read a mapping file; ``PayloadError`` naming the file and the field."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PayloadError(f"{path}: not a readable JSON mapping ({exc})") from None
    return mapping_from_dict(doc, str(path), path.parent)


def ros_pose(pose: tuple[float, ...], where: str) -> tuple[list[float], list[float]]:
    """``(px, py, pz, qx, qy, qz, qw)`` → (p [x, y, z] m, q [w, x, y, z] normalized); a zero/non-finite one
    rejected."""
    x, y, z, qx, qy, qz, qw = pose
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    # plain floats: one pose per message, where small numpy arrays cost more than the arithmetic
    if not (norm >= 1e-6 and math.isfinite(norm) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise MessageError(f"{where}: pose must be finite with a non-zero quaternion, got p={[x, y, z]}, "
                           f"q={[qw, qx, qy, qz]}")
    return [x, y, z], [qw / norm, qx / norm, qy / norm, qz / norm]


def _joint_positions(msg: Decoded, where: str) -> dict[str, float]:
    names, position = msg.value
    if len(names) != len(position):
        raise MessageError(f"{where}: {len(names)} joint names but {len(position)} positions")
    return dict(zip(names, position))


class Assembler:
    """ROS messages in, pft :class:`~pft.sample.Sample` out, by a :class:`Mapping`.

    :meth:`feed` takes one :class:`~drivers.ros2.cdr.Decoded` message of a mapped topic and returns the sample
    it completes (a message on the effector's topic once every point and channel has a value) or None.
    Counters: ``samples``, ``waiting`` (effector messages before everything was seen), ``stale`` (times not
    increasing).
    """

    def __init__(self, mapping: Mapping) -> None:
        self.mapping = mapping
        self.tf = TfTree()
        self._poses: dict[str, Pose] = {}   # frozen, so an unchanged object's Pose is shared by samples
        self._C: dict[str, float] = {}
        self._D: dict[str, int] = {}
        self._last_t = -math.inf
        self.samples = self.waiting = self.stale = 0
        self._chains = {s.chain: _load_chain(s.chain) for _, s in mapping.sources() if s.chain}
        self._points = {"effector": mapping.effector, **mapping.objects}
        self._tf_points = [(n, s) for n, s in self._points.items() if s.type == TF_MESSAGE]
        self._by_topic: dict[str, list[Callable[[Decoded], None]]] = {}
        for name, src in self._points.items():
            self._on(src.topic, self._pose_reader(name, src))
        for name, src in mapping.C.items():
            self._on(src.topic, self._channel_reader(self._C, name, src, float))
        for name, src in mapping.D.items():
            self._on(src.topic, self._channel_reader(self._D, name, src, int))
        for topic, typ in mapping.topics().items():
            if typ == TF_MESSAGE:
                self._by_topic.setdefault(topic, []).insert(0, self._tf_reader(topic == mapping.tf_static))

    def _on(self, topic: str, reader: Callable[[Decoded], None] | None) -> None:
        if reader is not None:
            self._by_topic.setdefault(topic, []).append(reader)

    def _tf_reader(self, static: bool) -> Callable[[Decoded], None]:
        def read(msg: Decoded) -> None:
            for parent, child, pose in msg.value:
                p, q = ros_pose(pose, f"tf {parent}→{child}")
                try:
                    self.tf.set(parent, child, pose_matrix(p, q), static=static)
                except ValueError as exc:
                    raise MessageError(str(exc)) from None
        return read

    def _pose_reader(self, name: str, src: Source) -> Callable[[Decoded], None] | None:
        where = f"{src.topic}.pose"
        if src.type == POSE_STAMPED:
            def read(msg: Decoded) -> None:
                self._poses[name] = Pose(*ros_pose(msg.value, where))
            return read
        if src.type == JOINT_STATE:
            chain = self._chains[src.chain]

            def read_joints(msg: Decoded) -> None:
                joints = _joint_positions(msg, src.topic)
                missing = [j for j in chain.names if j not in joints]
                if missing:
                    raise MessageError(f"{src.topic}: joints {missing} of chain {src.chain} are missing")
                p, q = chain.pose(np.array([joints[j] for j in chain.names]))
                self._poses[name] = Pose(p.tolist(), q.tolist())
            return read_joints
        return None   # tf poses are looked up when a sample is made

    def _channel_reader(self, into: dict, name: str, src: Source, kind: type) -> Callable[[Decoded], None]:
        def read(msg: Decoded) -> None:
            if src.type == JOINT_STATE:
                joints = _joint_positions(msg, src.topic)
                if src.joint not in joints:
                    return   # JointState publishers may split joints across messages
                value = joints[src.joint]
                into[name] = float(value) if src.above is None else int(value > src.above)
            else:
                into[name] = kind(msg.value)
        return read

    def feed(self, topic: str, msg: Decoded, stamp_ns: int) -> Sample | None:
        """One message of ``topic`` (``stamp_ns`` its receive/bag time, used when the header has no stamp) →
        the sample it completes."""
        for read in self._by_topic.get(topic, ()):
            read(msg)
        eff = self.mapping.effector
        if topic != eff.topic or (eff.type == TF_MESSAGE and not self._moves(msg, eff.frame)):
            return None
        return self._sample((msg.stamp_ns or stamp_ns) * 1e-9)

    def _moves(self, msg: Decoded, frame: str) -> bool:
        """Whether a tf message updates a frame on the path of ``frame`` to its root."""
        path = set(self.tf.ancestors(frame))
        return any(child in path for _, child, _ in msg.value)

    def _sample(self, t: float) -> Sample | None:
        for name, src in self._tf_points:
            T = self.tf.lookup(src.parent, src.frame)
            if T is None:
                self._poses.pop(name, None)
            else:
                p, q = matrix_pose(T)
                self._poses[name] = Pose(p.tolist(), q.tolist())
        poses = self._poses
        if len(poses) < len(self._points) or len(self._C) < len(self.mapping.C) or len(self._D) < len(self.mapping.D):
            self.waiting += 1
            return None
        if t <= self._last_t:
            self.stale += 1
            return None
        self._last_t = t
        self.samples += 1
        return Sample(t, poses["effector"], {n: poses[n] for n in self.mapping.objects}, dict(self._C), dict(self._D))


@lru_cache(maxsize=None)
def _load_chain(path: str, where: str = "chain"):
    """The chain file (drivers/athlete/limb.json format) at ``path``; errors name ``where``."""
    from drivers.athlete.kinematics import load_chain
    try:
        return load_chain(path)
    except (OSError, ValueError, KeyError) as exc:
        raise PayloadError(f"{where}: {path}: {exc}") from None
