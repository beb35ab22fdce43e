"""A bag's messages read column-wise: the samples :class:`~drivers.ros2.mapping.Assembler` makes one message at
a time, made for a whole bag with numpy.

For mappings whose every source is a ``PoseStamped``, ``Bool`` or ``Float64`` (what ``pft record --format
mcap`` writes): each topic's payloads, all of one length, are viewed as a ``(n_messages, length)`` byte array
and their stamps and values read as columns; every effector message then takes the latest message of every
other source at or before it (its position in the bag's order), as the assembler does.
:func:`trajectory` raises :class:`Declined` for payloads of more than one layout (the caller then runs the
assembler); ``tests/test_ros2_bags.py`` holds both paths equal.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from pft.trajectory import Trajectory

from .cdr import BOOL, CDR_LE, FLOAT64, POSE_STAMPED
from .mapping import Mapping

COLUMN_TYPES = (POSE_STAMPED, BOOL, FLOAT64)


class Declined(Exception):
    """The payloads are not all of one fixed layout: read them one message at a time."""


def columnar(mapping: Mapping) -> bool:
    """Whether every source of ``mapping`` is of a type read column-wise."""
    return all(src.type in COLUMN_TYPES for _, src in mapping.sources())


def _rows(raws: Sequence[bytes]) -> np.ndarray:
    """``(n, length)`` uint8 of payloads of one length, each with the little-endian CDR header."""
    length = len(raws[0])
    if any(len(r) != length for r in raws):
        raise Declined
    rows = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(len(raws), length)
    if not (rows[:, :4] == np.frombuffer(CDR_LE, dtype=np.uint8)).all():
        raise Declined
    return rows


def _column(rows: np.ndarray, start: int, dtype: str) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    return np.ascontiguousarray(rows[:, start:start + size]).view(dtype)[:, 0]


def poses(raws: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """PoseStamped payloads → header stamps ``(n,)`` int64 ns and poses ``(n, 7)`` (p xyz, q xyzw)."""
    rows = _rows(raws)
    n_frame = _column(rows, 12, "<u4")
    n = int(n_frame[0])
    end = 4 + ((16 + n - 4 + 7) & ~7)   # the pose's offset: 8-aligned after the frame_id
    if n == 0 or (n_frame != n).any() or not 0 <= rows.shape[1] - (end + 56) <= 3 or (rows[:, 15 + n] != 0).any():
        raise Declined
    frame = rows[0, 16:15 + n]
    if (rows[:, 16:15 + n] != frame).any():   # one frame_id per topic, decoded once
        raise Declined
    try:
        frame.tobytes().decode()
    except UnicodeDecodeError:
        raise Declined from None
    stamps = _column(rows, 4, "<i4").astype(np.int64) * 1_000_000_000 + _column(rows, 8, "<u4")
    values = np.ascontiguousarray(rows[:, end:end + 56]).view("<f8")
    return stamps, values


def scalars(raws: Sequence[bytes], typename: str) -> np.ndarray:
    """Bool (→ bool) or Float64 (→ float) payloads → ``(n,)`` values."""
    rows = _rows(raws)
    size, start = (1, 4) if typename == BOOL else (8, 4)
    if not 0 <= rows.shape[1] - (start + size) <= 3:
        raise Declined
    return rows[:, 4] != 0 if typename == BOOL else _column(rows, start, "<f8")


def _check_poses(values: np.ndarray, where: str) -> np.ndarray:
    """Normalized ``(n, 4)`` [w, x, y, z]; ``ValueError`` naming the first non-finite or zero pose."""
    x, y, z, qx, qy, qz, qw = values.T
    norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    bad = ~((norm >= 1e-6) & np.isfinite(norm) & np.isfinite(values[:, :3]).all(axis=1))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{where}: message {i}: pose must be finite with a non-zero quaternion, "
                         f"got p={values[i, :3].tolist()}, q={values[i, [6, 3, 4, 5]].tolist()}")
    return np.stack([qw, qx, qy, qz], axis=1) / norm[:, None]


def trajectory(mapping: Mapping, order: np.ndarray, stamps: np.ndarray, raws: dict[str, list[bytes]],
               where: str) -> Trajectory:
    """The demonstration of one bag: ``order`` ``(n_messages,)`` the topic (index in ``raws``) of each message
    in bag order, ``stamps`` their bag times (ns), ``raws`` each topic's payloads in that order."""
    index = {topic: i for i, topic in enumerate(raws)}
    position = {topic: np.flatnonzero(order == i) for topic, i in index.items()}
    columns: dict[str, tuple] = {}
    for topic, typ in mapping.topics().items():
        if not raws[topic]:
            continue
        if typ == POSE_STAMPED:
            header, values = poses(raws[topic])
            columns[topic] = (header, values[:, :3], _check_poses(values, f"{where}: {topic}.pose"))
        else:
            columns[topic] = (scalars(raws[topic], typ),)
    eff = mapping.effector
    at = position[eff.topic]
    ready = np.ones(len(at), dtype=bool)

    def latest(topic: str) -> np.ndarray:
        """Per effector message, the index of ``topic``'s latest message at or before it (−1: none yet)."""
        i = np.searchsorted(position[topic], at, side="right") - 1
        np.logical_and(ready, i >= 0, out=ready)
        return np.maximum(i, 0)

    points = [("effector", eff), *mapping.objects.items()]
    rows = [(columns.get(src.topic), latest(src.topic)) for _, src in points]
    C = {n: (columns.get(s.topic), latest(s.topic)) for n, s in mapping.C.items()}
    D = {n: (columns.get(s.topic), latest(s.topic)) for n, s in mapping.D.items()}
    header = columns[eff.topic][0] if eff.topic in columns else np.zeros(0, dtype=np.int64)
    t = np.where(header != 0, header, stamps[at]) * 1e-9
    # the assembler drops a time not above the last sample's: the running maximum of the ready ones
    before = np.maximum.accumulate(np.r_[-math.inf, np.where(ready, t, -math.inf)[:-1]])
    keep = ready & (t > before)
    if keep.sum() < 2:
        raise ValueError(f"{where} samples: a demonstration needs at least 2 samples, got {int(keep.sum())}")
    P = np.stack([col[1][i[keep]] for col, i in rows], axis=1)
    Q = np.stack([col[2][i[keep]] for col, i in rows], axis=1)
    try:
        return Trajectory.from_arrays(t[keep], P, Q, [n for n, _ in points],
                                      {n: col[0][i[keep]].astype(float) for n, (col, i) in C.items()},
                                      {n: col[0][i[keep]].astype(int) for n, (col, i) in D.items()})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where} samples: {exc}") from None
