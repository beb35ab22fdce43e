"""Demonstrations from rosbags (rosbag2 sqlite3 or mcap, ROS 1 ``.bag``) and recordings as rosbag2 mcap.

:func:`read_bag` runs one bag through the mapping's :class:`~drivers.ros2.mapping.Assembler` (the live
bridge's conversion) into one :class:`~pft.trajectory.Trajectory`. :func:`write_mcap` writes a trajectory as
a rosbag2 (mcap storage) directory that ``ros2 bag info`` and Foxglove open; :func:`recording_mapping` is the
mapping that reads such a bag back.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from pft.recording import load_demos
from pft.trajectory import Trajectory

from . import cdr, columns
from .cdr import BOOL, FLOAT64, POSE_STAMPED, MessageError, typestore
from .columns import columnar
from .mapping import Assembler, Mapping, load_mapping, mapping_from_dict

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
MAPPING_FILE = "pft-mapping.json"   # written into a recording's bag directory: how to read it back


def is_bag(path: str | Path) -> bool:
    """A ROS 1 bag, a rosbag2 storage file, or a rosbag2 directory (one holding ``metadata.yaml``)."""
    path = Path(path)
    return path.suffix in BAG_SUFFIXES or (path / "metadata.yaml").is_file()


def read_bag(path: str | Path, mapping: Mapping, *, by_columns: bool = True) -> Trajectory:
    """One bag → one demonstration; ``ValueError`` naming the bag, the topic and the problem.

    rosbag2 payloads are read by :mod:`.cdr`, column-wise (:mod:`.columns`) where the mapping and the payloads
    allow it and ``by_columns``; ROS 1 bags through rosbags' decode. Both give the assembler's samples.
    """
    path = Path(path)
    if path.suffix == ".bag":
        return _read_ros1(path, mapping)
    from rosbags.rosbag2 import Reader, ReaderError

    topics = mapping.topics()
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            _check_connections(path, conns, topics, mapping)
            if not (by_columns and columnar(mapping)):
                return _assemble(path, mapping, ((c.topic, c.msgtype, t, raw) for c, t, raw in
                                                 reader.messages(connections=conns)), cdr.decode)
            index = {topic: i for i, topic in enumerate(topics)}
            raws: dict[str, list[bytes]] = {topic: [] for topic in topics}
            order, stamps = [], []
            for conn, stamp, raw in reader.messages(connections=conns):
                raws[conn.topic].append(raw)
                order.append(index[conn.topic])
                stamps.append(stamp)
    except (ReaderError, FileNotFoundError) as exc:
        raise ValueError(f"{path}: not a readable bag ({exc})") from None
    try:
        return columns.trajectory(mapping, np.array(order, dtype=np.intp), np.array(stamps, dtype=np.int64), raws,
                                  str(path))
    except columns.Declined:
        return _assemble(path, mapping, _in_order(order, stamps, raws, topics), cdr.decode)


def _in_order(order: list[int], stamps: list[int], raws: dict[str, list[bytes]], topics: dict[str, str]):
    """The collected messages again one by one: ``(topic, type, stamp, payload)`` in bag order."""
    names, taken = list(raws), dict.fromkeys(raws, 0)
    for i, stamp in zip(order, stamps):
        topic = names[i]
        yield topic, topics[topic], stamp, raws[topic][taken[topic]]
        taken[topic] += 1


def _read_ros1(path: Path, mapping: Mapping) -> Trajectory:
    from rosbags.highlevel import AnyReader, AnyReaderError

    topics = mapping.topics()
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            _check_connections(path, conns, topics, mapping)
            return _assemble(path, mapping, ((c.topic, c.msgtype, t, raw) for c, t, raw in
                                             reader.messages(connections=conns)),
                             lambda raw, typ: cdr.from_message(reader.deserialize(raw, typ), typ))
    except AnyReaderError as exc:
        raise ValueError(f"{path}: not a readable bag ({exc})") from None


def _assemble(path: Path, mapping: Mapping, messages: Iterable[tuple[str, str, int, bytes]],
              decode: Callable[[bytes, str], cdr.Decoded]) -> Trajectory:
    """``(topic, type, stamp ns, payload)`` in bag order through the mapping's assembler, one at a time."""
    assembler, samples = Assembler(mapping), []
    for topic, typ, stamp, raw in messages:
        try:
            sample = assembler.feed(topic, decode(raw, typ), stamp)
        except MessageError as exc:
            raise ValueError(f"{path}: {topic}: {exc}") from None
        except Exception as exc:   # rosbags' deserializers raise assorted errors on corrupt data
            raise ValueError(f"{path}: {topic}: message does not decode ({exc})") from None
        if sample is not None:
            samples.append(sample)
    return _stack(samples, f"{path} samples")


def _stack(samples: list, where: str) -> Trajectory:
    """Samples of one assembler (same points and channels by construction) → a :class:`Trajectory`."""
    if len(samples) < 2:
        raise ValueError(f"{where}: a demonstration needs at least 2 samples, got {len(samples)}")
    first = samples[0]
    names = (first.effector_name, *first.objects)
    P = np.array([[s.effector.p, *[o.p for o in s.objects.values()]] for s in samples])
    Q = np.array([[s.effector.q, *[o.q for o in s.objects.values()]] for s in samples])
    try:
        return Trajectory.from_arrays([s.t for s in samples], P, Q, names,
                                      {k: [s.C[k] for s in samples] for k in first.C},
                                      {k: [s.D[k] for s in samples] for k in first.D})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _check_connections(path: Path, conns: list, topics: dict[str, str], mapping: Mapping) -> None:
    found = {c.topic: c.msgtype for c in conns}
    needed = {s.topic for _, s in mapping.sources()}
    missing = sorted(needed - set(found))
    if missing:
        raise ValueError(f"{path}: mapped topics {missing} are not in the bag")
    for topic, typ in found.items():
        if typ != topics[topic]:
            raise ValueError(f"{path}: {topic} holds {typ}, the mapping expects {topics[topic]}")


def load_demo_paths(paths: Sequence[str | Path],
                    mapping_path: str | Path | None = None) -> list[tuple[Trajectory, dict[str, Any]]]:
    """``(Trajectory, meta)`` of every demonstration: a directory of pft files or a bag (needs ``mapping_path``).

    A directory of bags (such as ``pft record --format mcap`` writes) reads every bag in it; a bag holding
    a ``pft-mapping.json`` (a pft recording) is read through that one when no mapping is given.
    """
    mapping = load_mapping(mapping_path) if mapping_path else None
    out: list[tuple[Trajectory, dict[str, Any]]] = []
    for path in map(Path, paths):
        if is_bag(path):
            bags, files = [path], False
        else:
            children = sorted(path.iterdir()) if path.is_dir() else []
            bags = [p for p in children if is_bag(p)]
            files = not bags or any(p.suffix in (".jsonl", ".npz") for p in children)
        if files:
            out.extend(load_demos(path))
        for bag in bags:
            own = bag / MAPPING_FILE
            use = mapping or (load_mapping(own) if own.is_file() else None)
            if use is None:
                raise ValueError(f"{bag}: a bag needs --map MAPPING "
                                 "(which topics give the effector, objects, channels)")
            out.append((read_bag(bag, use), {"label": use.label, "robot": use.robot, "meta": {"bag": str(bag)}}))
    return out


def recording_topics(robot: str) -> str:
    """The topic prefix of a pft recording: ``/pft/{robot}``."""
    return f"/pft/{robot}"


def recording_mapping_doc(robot: str, names: Sequence[str], C: Sequence[str] = (), D: Sequence[str] = ()) -> dict:
    """The mapping document of a bag written by :func:`write_mcap` (points ``names``, effector first)."""
    base = recording_topics(robot)
    D_source = {n: {"topic": f"{base}/D/{n}", "type": BOOL} for n in D}
    return {"robot": robot, "effector": {"topic": f"{base}/{names[0]}", "type": POSE_STAMPED},
            "objects": {n: {"topic": f"{base}/{n}", "type": POSE_STAMPED} for n in names[1:]},
            "C": {n: {"topic": f"{base}/C/{n}", "type": FLOAT64} for n in C}, "D": D_source}


def recording_mapping(robot: str, names: Sequence[str], C: Sequence[str] = (), D: Sequence[str] = ()) -> Mapping:
    return mapping_from_dict(recording_mapping_doc(robot, names, C, D))


def mcap_writer(robot: str, label: str | None = None) -> Callable[[Path, Trajectory], Path]:
    """A recorder's ``write(path, traj)``: the episode as a rosbag2 directory named like ``path`` without
    its suffix (:func:`write_mcap`)."""
    return lambda path, traj: write_mcap(Path(path).with_suffix(""), traj, robot, label=label)


def write_mcap(path: str | Path, traj: Trajectory, robot: str, *, label: str | None = None,
               frame: str = "world") -> Path:
    """``traj`` as a rosbag2 directory (mcap): one ``PoseStamped`` topic per point (objects before the
    effector at each time, so a reader has them when the effector completes the sample), ``Float64`` per
    continuous channel, ``Bool`` per discrete one (non-zero is true). Times are the trajectory's (s).
    The directory also holds :data:`MAPPING_FILE` (the mapping that reads it back, with ``label``)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    if traj.n_dims != 3:
        raise ValueError(f"{path}: a ROS pose is 3-D, the trajectory has {traj.n_dims} dimensions")
    ts, base = typestore(), recording_topics(robot)
    Q = traj.Q if traj.has_orientation else np.tile([1.0, 0.0, 0.0, 0.0], traj.P.shape[:2] + (1,))
    order = [*range(1, len(traj.names)), 0]
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        poses = [writer.add_connection(f"{base}/{traj.names[i]}", POSE_STAMPED, typestore=ts) for i in order]
        chans = [(writer.add_connection(f"{base}/C/{k}", FLOAT64, typestore=ts), FLOAT64, k) for k in traj.C]
        chans += [(writer.add_connection(f"{base}/D/{k}", BOOL, typestore=ts), BOOL, k) for k in traj.D]
        for step, t in enumerate(np.asarray(traj.t, dtype=float)):
            ns = int(round(t * 1e9))
            for conn, typ, k in chans:
                value = traj.C[k][step] if typ == FLOAT64 else bool(traj.D[k][step])
                writer.write(conn, ns, ts.serialize_cdr(_scalar(typ, value), typ))
            for conn, i in zip(poses, order):
                msg = pose_stamped(traj.P[step, i], Q[step, i], ns, frame)
                writer.write(conn, ns, ts.serialize_cdr(msg, POSE_STAMPED))
    doc = {**recording_mapping_doc(robot, traj.names, list(traj.C), list(traj.D)), "label": label}
    (Path(path) / MAPPING_FILE).write_text(json.dumps(doc, indent=1))
    return Path(path)


def _scalar(typ: str, value: Any) -> Any:
    return typestore().types[typ](data=value)


def pose_stamped(p: np.ndarray, q: np.ndarray, ns: int, frame: str) -> Any:
    """A ``geometry_msgs/msg/PoseStamped`` of ``p`` (3,) m and ``q`` (4,) [w, x, y, z] stamped ``ns``."""
    T = typestore().types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                      frame_id=frame)
    point = T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
    quat = T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))
    pose = T["geometry_msgs/msg/Pose"](position=point, orientation=quat)
    return T[POSE_STAMPED](header=header, pose=pose)
