"""Recorded demonstrations on disk: one file per trial, JSON Lines or npz.

The per-sample schema (shared with the ``state`` topic)
-------------------------------------------------------
One world-state sample is a JSON object::

    {"t": 0.02,                                        # seconds, required
     "effector": {"p": [x, y, z], "q": [w, x, y, z]},  # required; "q" optional (identity),
                                                       #   optional "name" (default "effector")
     "objects": {"box": {"p": [...], "q": [...]}},     # optional, by name, in a fixed order
     "C": {"force": 1.5},                              # optional continuous channels
     "D": {"hand_closed": 1}}                          # optional integer channels

Positions have 2 or 3 numbers (the same for every point), quaternions 4
numbers [w, x, y, z] of unit norm (renormalized within 1e-3). Unknown keys
are ignored, so a live ``state`` message (which adds ``"v"``, ``"robot"``,
``"seq"``) is a valid sample line too. :func:`sample_to_dict` and
:func:`parse_sample` are the codec; errors name the field, e.g.
``sample.effector.q: expected 4 numbers, got 3``.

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
``Q`` (only with orientation), ``C__<name>``, ``D__<name>``, plus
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
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .trajectory import QUATERNION_TOLERANCE, State, Trajectory

FORMAT = "pft-demo"
VERSION = 1
SUFFIXES = (".jsonl", ".npz")
_IDENTITY = (1.0, 0.0, 0.0, 0.0)


# -- one sample ---------------------------------------------------------------
def _numbers(value: Any, where: str, sizes: tuple[int, ...]) -> list[float]:
    # per point of every live sample: exact type checks (bool is not a number) and one isfinite on the sum
    if type(value) is not list and type(value) is not tuple:
        raise ValueError(f"{where}: expected a list of {' or '.join(map(str, sizes))} numbers, "
                         f"got {type(value).__name__}")
    if len(value) not in sizes:
        raise ValueError(f"{where}: expected {' or '.join(map(str, sizes))} numbers, got {len(value)}")
    for i, x in enumerate(value):
        if type(x) is not float and type(x) is not int:
            raise ValueError(f"{where}[{i}]: expected a number, got {type(x).__name__}")
    if not math.isfinite(math.fsum(value)):
        for i, x in enumerate(value):
            if not math.isfinite(x):
                raise ValueError(f"{where}[{i}]: expected a finite number, got {x}")
    return value


def _quaternion(value: Any, where: str) -> list[float]:
    w, x, y, z = _numbers(value, where, (4,))
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{where}: expected a unit quaternion [w, x, y, z], got norm {norm:.6g}")
    return [w / norm, x / norm, y / norm, z / norm]


def _point(value: Any, where: str, n_dims: int | None) -> tuple[list[float], list[float] | None]:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected an object with \"p\" (and optional \"q\"), got {type(value).__name__}")
    if "p" not in value:
        raise ValueError(f"{where}.p: missing")
    p = _numbers(value["p"], f"{where}.p", (n_dims,) if n_dims else (2, 3))
    q = _quaternion(value["q"], f"{where}.q") if value.get("q") is not None else None
    return p, q


def finite_number(value: Any, where: str) -> float:
    """``value`` as a finite float; ``ValueError`` naming ``where`` otherwise."""
    if type(value) is not float and type(value) is not int:
        raise ValueError(f"{where}: expected a number, got {type(value).__name__}")
    try:
        out = float(value)          # an int too large for a float overflows here
    except OverflowError:
        raise ValueError(f"{where}: number out of range") from None
    if not math.isfinite(out):
        raise ValueError(f"{where}: expected a finite number, got {value}")
    return out


def _channels(value: Any, where: str, discrete: bool) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected an object of name -> number, got {type(value).__name__}")
    out = {}
    for name, x in value.items():
        x = finite_number(x, f"{where}.{name}")
        if discrete:
            if x != round(x):
                raise ValueError(f"{where}.{name}: discrete channel values must be integers, got {x}")
            x = int(x)
        out[name] = x
    return out


def _object_order(objects: Any, where: str, names: tuple[str, ...] | None) -> list[str]:
    """Names of the sample's objects in the order of ``names[1:]`` (all present), else as given."""
    if not isinstance(objects, dict):
        raise ValueError(f"{where}: expected an object of name -> pose, got {type(objects).__name__}")
    if names is None:
        return list(objects)
    missing = [n for n in names[1:] if n not in objects]
    extra = [n for n in objects if n not in names[1:]]
    if missing or extra:
        raise ValueError(f"{where}: points {list(objects)} differ from {list(names[1:])} "
                         f"(missing {missing}, unexpected {extra})")
    return list(names[1:])


def parse_sample(d: Any, where: str = "sample", names: tuple[str, ...] | None = None) -> tuple[State, bool]:
    """Decode one sample dict into a :class:`State`.

    Parameters
    ----------
    d : dict
        A sample in the schema above (parsed JSON; plain dicts, for speed).
    where : str
        Prefix of error messages (``"state"`` for the live topic).
    names : tuple of str, optional
        Expected point names (effector first); objects are then read in this
        order and must all be present.

    Returns
    -------
    state : State
        ``P (n_points, n_dims)``, ``Q (n_points, 4)``.
    has_orientation : bool
        Whether any point carried an explicit ``"q"``.

    Raises
    ------
    ValueError
        Naming the offending field.
    """
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    if "t" not in d:
        raise ValueError(f"{where}.t: missing")
    t = finite_number(d["t"], f"{where}.t")
    if "effector" not in d:
        raise ValueError(f"{where}.effector: missing")
    eff = d["effector"]
    p0, q0 = _point(eff, f"{where}.effector", None)
    n_dims = len(p0)
    eff_name = eff.get("name", "effector")
    if not isinstance(eff_name, str) or not eff_name:
        raise ValueError(f"{where}.effector.name: expected a non-empty string, got {eff_name!r}")
    objects = d.get("objects") or {}
    order = _object_order(objects, f"{where}.objects", names)
    P, Q, has_q = [p0], [q0 or _IDENTITY], q0 is not None
    for name in order:
        p, q = _point(objects[name], f"{where}.objects.{name}", n_dims)
        P.append(p)
        Q.append(q or _IDENTITY)
        has_q = has_q or q is not None
    all_names = (eff_name,) + tuple(order)
    if len(set(all_names)) != len(all_names):
        raise ValueError(f"{where}.objects: duplicate point names in {list(all_names)}")
    C = _channels(d.get("C"), f"{where}.C", discrete=False)
    D = _channels(d.get("D"), f"{where}.D", discrete=True)
    P_arr, Q_arr = np.array(P), np.array(Q)
    P_arr.setflags(write=False)
    Q_arr.setflags(write=False)
    # built directly, not through State.from_arrays: validated above, and run once per live sample
    return State(t=t, P=P_arr, Q=Q_arr, names=all_names, C=C, D=D), has_q


def sample_to_dict(state: State, *, orientation: bool = True) -> dict[str, Any]:
    """The sample dict of ``state`` (the inverse of :func:`parse_sample`); ``orientation=False`` drops ``"q"``."""
    def pose(i: int) -> dict[str, Any]:
        out: dict[str, Any] = {"p": [float(x) for x in state.P[i]]}
        if orientation:
            out["q"] = [float(x) for x in state.Q[i]]
        return out

    eff = pose(0)
    if state.names[0] != "effector":
        eff["name"] = state.names[0]
    d: dict[str, Any] = {"t": float(state.t), "effector": eff}
    if state.n_points > 1:
        d["objects"] = {state.names[i]: pose(i) for i in range(1, state.n_points)}
    if state.C:
        d["C"] = {k: float(v) for k, v in state.C.items()}
    if state.D:
        d["D"] = {k: int(v) for k, v in state.D.items()}
    return d


# -- whole trajectories ---------------------------------------------------------
def trajectory_from_samples(samples: Iterable[Any], where: str = "samples",
                            names: tuple[str, ...] | None = None) -> Trajectory:
    """Stack sample dicts into a :class:`Trajectory` (orientation kept if any sample had ``"q"``).

    Raises
    ------
    ValueError
        Naming the sample index and field, or inconsistent points/channels.
    """
    states, has_q = [], False
    for i, d in enumerate(samples):
        state, q = parse_sample(d, f"{where}[{i}]", names)
        if states:
            _check_consistent(states[0], state, f"{where}[{i}]")
        names = state.names
        states.append(state)
        has_q = has_q or q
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
            {k: [s.C[k] for s in states] for k in first.C}, {k: [s.D[k] for s in states] for k in first.D})
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _header(traj: Trajectory, label: str | None, robot: str | None, meta: Mapping[str, Any] | None) -> dict:
    return {"format": FORMAT, "v": VERSION, "label": label, "robot": robot, "names": list(traj.names),
            "n_dims": traj.n_dims, "has_orientation": bool(traj.has_orientation), "n_samples": traj.n_steps,
            "meta": dict(meta or {})}


def demo_to_dict(traj: Trajectory, *, label: str | None = None, robot: str | None = None,
                 meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One demonstration as a JSON document: the header fields plus ``"samples"`` (for the learner topic)."""
    doc = _header(traj, label, robot, meta)
    doc["samples"] = _samples(traj)
    return doc


def _samples(traj: Trajectory) -> list[dict[str, Any]]:
    # Absolute times: traj.state(i) re-zeroes t, a file keeps the recorded clock.
    out = []
    for i in range(traj.n_steps):
        d = sample_to_dict(traj.state(i), orientation=traj.has_orientation)
        d["t"] = float(traj.t[i])
        out.append(d)
    return out


def _check_header(h: Any, where: str) -> tuple[tuple[str, ...] | None, dict[str, Any]]:
    if not isinstance(h, Mapping):
        raise ValueError(f"{where}: expected a JSON object header, got {type(h).__name__}")
    if h.get("format") != FORMAT:
        raise ValueError(f"{where}.format: expected {FORMAT!r}, got {h.get('format')!r}")
    if h.get("v") != VERSION:
        raise ValueError(f"{where}.v: unsupported version {h.get('v')!r} (this build reads {VERSION})")
    names = h.get("names")
    if names is not None:
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"{where}.names: expected a non-empty list of point names, got {names!r}")
        names = tuple(names)
    meta = h.get("meta") or {}
    if not isinstance(meta, Mapping):
        raise ValueError(f"{where}.meta: expected an object, got {type(meta).__name__}")
    for key in ("label", "robot"):
        if h.get(key) is not None and not isinstance(h.get(key), str):
            raise ValueError(f"{where}.{key}: expected a string, got {type(h.get(key)).__name__}")
    return names, {"label": h.get("label"), "robot": h.get("robot"), "meta": dict(meta)}


def demo_from_dict(doc: Any, where: str = "demo") -> tuple[Trajectory, dict[str, Any]]:
    """Inverse of :func:`demo_to_dict` → ``(Trajectory, {"label", "robot", "meta"})``."""
    if isinstance(doc, Mapping) and "format" not in doc:
        doc = {"format": FORMAT, "v": VERSION, **doc}  # a bare {"samples": [...]} is accepted too
    names, info = _check_header(doc, where)
    samples = doc.get("samples")
    if not isinstance(samples, list):
        raise ValueError(f"{where}.samples: expected a list of samples, got {type(samples).__name__}")
    traj = trajectory_from_samples(samples, f"{where}.samples", names)
    _check_orientation(doc, traj, where)
    return traj, info


def _check_orientation(header: Mapping[str, Any], traj: Trajectory, where: str) -> Trajectory:
    if header.get("has_orientation") is True and not traj.has_orientation:
        raise ValueError(f"{where}.has_orientation: header says true but no sample carries \"q\"")
    return traj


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
            for d in _samples(traj):
                f.write(json.dumps(d) + "\n")
    else:
        arrays = {"t": np.asarray(traj.t), "P": np.asarray(traj.P), "header": np.array(json.dumps(header))}
        if traj.has_orientation:
            arrays["Q"] = np.asarray(traj.Q)
        arrays.update({f"C__{k}": np.asarray(v) for k, v in traj.C.items()})
        arrays.update({f"D__{k}": np.asarray(v) for k, v in traj.D.items()})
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
    names, info = _check_header(docs[0], f"{path}:1 header")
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
    n = docs[0].get("n_samples")
    if n is not None and n != len(states):
        raise ValueError(f"{path}:1 header.n_samples: says {n}, the file has {len(states)} samples")
    traj = trajectory_from_states(states, orientation=has_q, where=str(path))
    return _check_orientation(docs[0], traj, f"{path}:1 header"), info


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
    names, info = _check_header(header, f"{path} header")
    C = {k[3:]: v for k, v in arrays.items() if k.startswith("C__")}
    D = {k[3:]: v for k, v in arrays.items() if k.startswith("D__")}
    try:
        traj = Trajectory.from_arrays(arrays["t"], arrays["P"], arrays.get("Q"), names, C, D)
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
