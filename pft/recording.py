"""Recorded demonstrations on disk: one file per trial, JSON Lines or npz.

The per-sample schema (shared with the ``state`` topic)
-------------------------------------------------------
One world-state sample is a :class:`pft.sample.Sample` (its docstring has the
layout). Unknown keys are ignored, so a live ``state`` message (which adds
``"v"``, ``"robot"``, ``"seq"``) is a valid sample line too.
:func:`sample_to_dict` and :func:`parse_sample` are the codec; errors name the
field, e.g. ``sample.effector.q: expected 4 numbers, got 3``.

JSON Lines form (``.jsonl``)
----------------------------
Line 1 is the header, every further line one sample, times strictly
increasing::

    {"format": "pft-demo", "v": 1, "label": "pour", "robot": "wam1",
     "names": ["effector", "cup"], "n_dims": 3, "has_orientation": true,
     "n_samples": 250, "meta": {"operator": "ann"}}
    {"t": 0.0, "effector": {"p": [0.4, 0.0, 0.3], "q": [1, 0, 0, 0]}, "objects": {"cup": {...}}}
    ...

``names`` fixes the order of the points (the effector first) and every
sample must carry exactly these objects (by name, in any order). ``n_samples`` is optional and, when
present, checked. ``meta`` is free JSON (trial number, operator, source).

npz form (``.npz``)
-------------------
``np.savez`` of the arrays of :meth:`Trajectory.to_arrays`: ``t``, ``P``,
``Q`` (only with orientation), ``C__<name>``, ``D__<name>``, ``S__<name>`` (point sizes), plus
``header`` — the JSON header above as a 0-d unicode array. Loaded with
``allow_pickle=False``.

Functions
---------
:func:`save_demo` (format from the suffix), :func:`load_demo` →
``(Trajectory, meta)`` where ``meta`` holds the header's ``label``,
``robot`` and ``meta`` fields, :func:`load_demos` for every ``*.jsonl`` /
``*.npz`` file in a directory (sorted by name). Parse errors raise
``ValueError`` naming the file, line and field.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping

import msgspec
import numpy as np

from .codec import PayloadError, convert
from .sample import Sample
from .trajectory import State, Trajectory

FORMAT = "pft-demo"
VERSION = 1
SUFFIXES = (".jsonl", ".npz")


# -- one sample ---------------------------------------------------------------
def parse_sample(d: Any, where: str = "sample", names: tuple[str, ...] | None = None) -> tuple[State, bool]:
    """Decode one parsed sample (a dict) into ``(State, has_orientation)``.

    ``names`` (effector first) fixes the order of the points, every one of them
    present. ``State.P (n_points, n_dims)``, ``State.Q (n_points, 4)``;
    :class:`~pft.codec.PayloadError` (a ``ValueError``) naming ``where`` and the field.
    """
    sample = convert(d, Sample, where)
    try:
        return sample.to_state(names), sample.has_orientation
    except ValueError as exc:
        raise PayloadError(f"{where}{exc}") from None


def sample_to_dict(state: State, *, orientation: bool = True) -> dict[str, Any]:
    """The sample dict of ``state`` (the inverse of :func:`parse_sample`); ``orientation=False`` drops ``"q"``."""
    return msgspec.to_builtins(Sample.from_state(state, orientation=orientation))


# -- whole trajectories ---------------------------------------------------------
def trajectory_from_samples(samples: Iterable[Sample], where: str = "samples",
                            names: tuple[str, ...] | None = None) -> Trajectory:
    """Stack samples into a :class:`Trajectory` (orientation kept if any sample had ``"q"``).

    Raises
    ------
    ValueError
        Naming the sample index and field, or inconsistent points/channels.
    """
    states, has_q = [], False
    for i, sample in enumerate(samples):
        try:
            state = sample.to_state(names)
        except ValueError as exc:
            raise PayloadError(f"{where}[{i}]{exc}") from None
        if states:
            _check_consistent(states[0], state, f"{where}[{i}]")
        names = state.names
        states.append(state)
        has_q = has_q or sample.has_orientation
    if len(states) < 2:
        raise ValueError(f"{where}: a demonstration needs at least 2 samples, got {len(states)}")
    return trajectory_from_states(states, orientation=has_q, where=where)


def _check_consistent(first: State, state: State, where: str) -> None:
    if state.names != first.names:
        raise ValueError(f"{where}.objects: points {list(state.names)} differ from the first sample's "
                         f"{list(first.names)}")
    if state.n_dims != first.n_dims:
        raise ValueError(f"{where}.effector.p: {state.n_dims} dimensions, the first sample has {first.n_dims}")
    for kind in ("C", "D"):
        if set(getattr(state, kind)) != set(getattr(first, kind)):
            raise ValueError(f"{where}.{kind}: channels {sorted(getattr(state, kind))} differ from the first "
                             f"sample's {sorted(getattr(first, kind))}")


def trajectory_from_states(states: list[State], *, orientation: bool = True, where: str = "samples") -> Trajectory:
    """Stack states (same points and channels) into a :class:`Trajectory`; ``ValueError`` naming ``where``."""
    first = states[0]
    try:
        return Trajectory.from_arrays(
            [s.t for s in states], np.stack([s.P for s in states]),
            np.stack([s.Q for s in states]) if orientation else None, first.names,
            {k: [s.C[k] for s in states] for k in first.C}, {k: [s.D[k] for s in states] for k in first.D},
            {k: v for s in states for k, v in s.sizes.items()})   # a size is the point's, the latest given
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _header(traj: Trajectory, label: str | None, robot: str | None, meta: Mapping[str, Any] | None) -> dict:
    return {"format": FORMAT, "v": VERSION, "label": label, "robot": robot, "names": list(traj.names),
            "n_dims": traj.n_dims, "has_orientation": bool(traj.has_orientation), "n_samples": traj.n_steps,
            "meta": dict(meta or {})}


def demo_to_dict(traj: Trajectory, *, label: str | None = None, robot: str | None = None,
                 meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One demonstration as a JSON document: the header fields plus ``"samples"`` (for the learner topic)."""
    return msgspec.to_builtins(demo_of(traj, label=label, robot=robot, meta=meta))


def _samples(traj: Trajectory) -> list[Sample]:
    # Absolute times: traj.state(i) re-zeroes t, a file keeps the recorded clock.
    return [msgspec.structs.replace(Sample.from_state(traj.state(i), orientation=traj.has_orientation),
                                    t=float(traj.t[i])) for i in range(traj.n_steps)]


class Header(msgspec.Struct, frozen=True):
    """The header of a demonstration (line 1 of a ``.jsonl`` file, ``header`` of an ``.npz``)."""

    format: str
    v: int
    label: str | None = None
    robot: str | None = None
    names: list[str] | None = None
    n_dims: int | None = None
    has_orientation: bool | None = None
    n_samples: int | None = None
    meta: dict[str, Any] = {}

    def __post_init__(self) -> None:
        if self.format != FORMAT:
            raise ValueError(f".format: expected {FORMAT!r}, got {self.format!r}")
        if self.v != VERSION:
            raise ValueError(f".v: unsupported version {self.v!r} (this build reads {VERSION})")
        if self.names is not None and (not self.names or not all(self.names)):
            raise ValueError(f".names: expected a non-empty list of point names, got {self.names!r}")

    @property
    def point_names(self) -> tuple[str, ...] | None:
        return None if self.names is None else tuple(self.names)

    def info(self) -> dict[str, Any]:
        return {"label": self.label, "robot": self.robot, "meta": dict(self.meta)}

    def check_orientation(self, traj: Trajectory, where: str) -> Trajectory:
        if self.has_orientation is True and not traj.has_orientation:
            raise ValueError(f"{where}.has_orientation: header says true but no sample carries \"q\"")
        return traj


class Demo(Header, frozen=True, kw_only=True):
    """A demo document: the header fields plus ``samples`` (the learner's and the library's topics)."""

    samples: list[Sample]

    def trajectory(self, where: str = "demo") -> Trajectory:
        """The :class:`Trajectory` of the samples; ``ValueError`` naming ``where`` and the field."""
        traj = trajectory_from_samples(self.samples, f"{where}.samples", self.point_names)
        return self.check_orientation(traj, where)


def demo_of(traj: Trajectory, *, label: str | None = None, robot: str | None = None,
            meta: Mapping[str, Any] | None = None) -> Demo:
    """One demonstration as a :class:`Demo`."""
    return Demo(**_header(traj, label, robot, meta), samples=_samples(traj))


def demo_from_dict(doc: Any, where: str = "demo") -> tuple[Trajectory, dict[str, Any]]:
    """Inverse of :func:`demo_to_dict` → ``(Trajectory, {"label", "robot", "meta"})``."""
    if isinstance(doc, Mapping) and "format" not in doc:
        doc = {"format": FORMAT, "v": VERSION, **doc}  # a bare {"samples": [...]} is accepted too
    demo = convert(doc, Demo, where)
    return demo.trajectory(where), demo.info()


def demos_from_dicts(docs: Any, where: str) -> list[Trajectory]:
    """Demo documents → trajectories; :class:`~pft.codec.PayloadError` naming ``where[i]`` and the field."""
    if not isinstance(docs, (list, tuple)) or not docs:
        raise PayloadError(f"{where}: expected a non-empty list of demonstrations")
    out = []
    for i, doc in enumerate(docs):
        try:
            out.append(demo_from_dict(doc, f"{where}[{i}]")[0])
        except ValueError as exc:
            raise PayloadError(str(exc)) from None
    return out


def demos_to_dicts(trajs: list[Trajectory], label: str | None = None) -> list[dict[str, Any]]:
    """Demonstrations as demo documents (header fields + ``samples``), each labelled ``label``."""
    return [demo_to_dict(t, label=label) for t in trajs]


# -- files ----------------------------------------------------------------------
def save_demo(path: str | Path, traj: Trajectory, *, label: str | None = None, robot: str | None = None,
              meta: Mapping[str, Any] | None = None) -> Path:
    """Write one demonstration; ``.jsonl`` or ``.npz`` from the suffix. Returns the path written."""
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise ValueError(f"path: expected a {' or '.join(SUFFIXES)} file, got {path.name!r}")
    header = _header(traj, label, robot, meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    if path.suffix == ".jsonl":
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(json.dumps(header) + "\n")
            for sample in _samples(traj):
                f.write(msgspec.json.encode(sample).decode() + "\n")
    else:
        arrays = {"t": np.asarray(traj.t), "P": np.asarray(traj.P), "header": np.array(json.dumps(header))}
        if traj.has_orientation:
            arrays["Q"] = np.asarray(traj.Q)
        arrays.update({f"C__{k}": np.asarray(v) for k, v in traj.C.items()})
        arrays.update({f"D__{k}": np.asarray(v) for k, v in traj.D.items()})
        arrays.update({f"S__{k}": np.asarray(v) for k, v in traj.sizes.items()})
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    tmp.replace(path)  # a reader never sees half a file
    return path


def load_demo(path: str | Path) -> tuple[Trajectory, dict[str, Any]]:
    """Read one demonstration file → ``(Trajectory, {"label", "robot", "meta"})``.

    Raises
    ------
    ValueError
        Naming the file, the line (JSON Lines) and the field.
    """
    path = Path(path)
    if path.suffix == ".jsonl":
        return _load_jsonl(path)
    if path.suffix == ".npz":
        return _load_npz(path)
    raise ValueError(f"{path}: expected a {' or '.join(SUFFIXES)} file")


def _load_jsonl(path: Path) -> tuple[Trajectory, dict[str, Any]]:
    with open(path, encoding="utf-8") as f:
        lines = [(i + 1, line) for i, line in enumerate(f) if line.strip()]
    if not lines:
        raise ValueError(f"{path}: empty file (expected a header line)")
    docs = []
    for lineno, line in lines:
        try:
            docs.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{lineno}: invalid JSON ({exc.msg} at column {exc.colno})") from None
    header = convert(docs[0], Header, f"{path}:1 header")
    names = header.point_names
    states, has_q = [], False
    for (lineno, _), d in zip(lines[1:], docs[1:]):
        where = f"{path}:{lineno} sample"
        state, q = parse_sample(d, where, names)
        if states:
            _check_consistent(states[0], state, where)
            if state.t <= states[-1].t:
                raise ValueError(f"{where}.t: time must increase, {state.t} <= {states[-1].t}")
        states.append(state)
        has_q = has_q or q
    if len(states) < 2:
        raise ValueError(f"{path}: a demonstration needs at least 2 samples, got {len(states)}")
    n = header.n_samples
    if n is not None and n != len(states):
        raise ValueError(f"{path}:1 header.n_samples: says {n}, the file has {len(states)} samples")
    traj = trajectory_from_states(states, orientation=has_q, where=str(path))
    return header.check_orientation(traj, f"{path}:1 header"), header.info()


def _load_npz(path: Path) -> tuple[Trajectory, dict[str, Any]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable npz file ({exc})") from None
    for key in ("header", "t", "P"):
        if key not in arrays:
            raise ValueError(f"{path}: missing array {key!r}")
    try:
        header = json.loads(str(arrays["header"]))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: header: invalid JSON ({exc.msg})") from None
    head = convert(header, Header, f"{path} header")
    names, info = head.point_names, head.info()
    C = {k[3:]: v for k, v in arrays.items() if k.startswith("C__")}
    D = {k[3:]: v for k, v in arrays.items() if k.startswith("D__")}
    sizes = {k[3:]: v for k, v in arrays.items() if k.startswith("S__")}
    try:
        traj = Trajectory.from_arrays(arrays["t"], arrays["P"], arrays.get("Q"), names, C, D, sizes)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    return traj, info


def load_demos(directory: str | Path, *, label: str | None = None) -> list[tuple[Trajectory, dict[str, Any]]]:
    """Every ``*.jsonl``/``*.npz`` demonstration in ``directory``, sorted by file name.

    ``label`` keeps only files whose header label matches. ``ValueError`` if
    the directory holds none.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{directory}: not a directory")
    files = sorted(p for p in directory.iterdir() if p.suffix in SUFFIXES and p.is_file())
    demos = [load_demo(p) for p in files]
    if label is not None:
        demos = [d for d in demos if d[1]["label"] == label]
    if not demos:
        raise ValueError(f"{directory}: no demonstrations" + (f" labelled {label!r}" if label else "")
                         + f" (looked for {', '.join('*' + s for s in SUFFIXES)})")
    return demos
