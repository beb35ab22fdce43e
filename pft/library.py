"""The task library (Definitions 7–8): pre-learning (Alg. 4.4) and tubes from here (Alg. 4.5).

An entry holds the motion variables 𝓕 of a task, the environment states E
it was pre-learned in, and the flow tubes of those environments. Two
environments that select the same similarly initialized demonstrations give
the same tube up to normalization (thesis Fig. 4-6), so an entry stores one
tube per distinct selection and, per environment, which tube it uses.

Files: one ``.npz`` (numpy arrays, no pickle) with a JSON header array
``header`` = ``{"format": "pft-library", "version": 1, "entries": [...]}``.

Each entry saves the ``gravity`` axis its tubes were pre-learned with
(:mod:`pft.normalize`; ``null`` for the thesis' minimal rotation) and
normalizes with it from then on. Entries saved before that field existed
were pre-learned with the thesis' rotation, so they load with
``gravity = None`` and generate the tubes they always did (2-D motions
ignore gravity either way); learn them again for the gravity-aware default.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from . import channels, open_set
from .features import EPSILON, MotionVariables, check_demos, identify_motion_variables
from .geometry import qcontinuous
from .normalize import (GRAVITY, Anchors, anchors, channel_maps, check_gravity, normalize_orientations,
                        normalize_positions)
from .plan_tube import plan_tube
from .trajectory import State, Trajectory
from .tube import FlowTube, backward_velocity, dtw_mean, layout, transform, tube_from_aligned

FORMAT = "pft-library"
VERSION = 1
UNKNOWN = "unknown"
DEFAULT_ENVIRONMENTS = 100
DEFAULT_SIMILAR = 10
DEFAULT_VELOCITY = True   # velocity channels tell apart shapes that share a path (README, LASA section)
_FORBIDDEN = set("/*?#$ \t\n")

Progress = Callable[[int, int], None]


def check_label(label: Any) -> str:
    """A task label: a non-empty string, usable in a Zenoh key (no ``/ * ? # $`` or spaces), not ``unknown``."""
    if not isinstance(label, str) or not label:
        raise ValueError(f"label: expected a non-empty string, got {label!r}")
    bad = sorted(set(label) & _FORBIDDEN)
    if bad:
        raise ValueError(f"label: {label!r} contains characters not allowed in a task label: {bad}")
    if label == UNKNOWN:
        raise ValueError(f"label: {UNKNOWN!r} is reserved for the unknown class")
    return label


@dataclass(frozen=True, eq=False)
class TaskEntry:
    """A task library entry ⟨PFT^E, E, 𝓕, q⟩ (Definition 7).

    Attributes
    ----------
    label : str
    features : MotionVariables
    tubes : tuple of FlowTube, one per distinct selection of similar demonstrations
    env_keys : ndarray of shape (n_envs, key_dim), each pre-learned environment's similarity key
    env_tube : ndarray of shape (n_envs,), the tube each environment uses
    env_P : ndarray of shape (n_envs, n_points, n_dims), the pre-learned environment states' positions
    n_demos : int, demonstrations learned from (the prior counts of sec. 5.3)
    subtasks : tuple of str, empty for an activity, the activity sequence of a plan
    extra : dict, JSON-serializable data of plans (plan-level motion variables and the like)
    tube_anchors : tuple of Anchors, the anchors each tube was built for (it is normalized from
        them to a new environment's); empty for tubes from elsewhere, which are normalized from
        their own first and last steps
    gravity : tuple of 3 floats or None, the vertical axis 3-D tubes are normalized about
        (:func:`pft.normalize.position_map`); None: the thesis' minimal rotation
    calibration : open_set.Calibration or None, the task's open-set test learned from its demos
        (None: the thesis' test, see :mod:`pft.open_set`)
    """

    label: str
    features: MotionVariables
    tubes: tuple[FlowTube, ...]
    env_keys: np.ndarray
    env_tube: np.ndarray
    env_P: np.ndarray
    n_demos: int
    subtasks: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)
    tube_anchors: tuple[Anchors, ...] = ()
    gravity: tuple[float, ...] | None = GRAVITY
    calibration: open_set.Calibration | None = None

    @property
    def is_plan(self) -> bool:
        return bool(self.subtasks)

    def tube_for(self, state: State) -> FlowTube:
        """GETPFTSFROMHERE for this activity: the nearest pre-learned tube, normalized to ``state``."""
        if not self.tubes:
            raise ValueError(f"task {self.label!r} has no pre-learned tubes")
        target = anchors(self.features, state)
        key = target.key()
        i = int(np.argmin(np.sum((self.env_keys - key) ** 2, axis=1))) if key.size else 0
        j = int(self.env_tube[i])
        tube = self.tubes[j]
        source = self.tube_anchors[j] if self.tube_anchors else None
        A, b = channel_maps(tube.positions, tube.orientations, target, source, tube.has_velocity, self.gravity)
        return transform(tube, A, b)

    # -- serialization ---------------------------------------------------
    def _to_parts(self, prefix: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {f"{prefix}env_keys": self.env_keys, f"{prefix}env_tube": self.env_tube,
                  f"{prefix}env_P": self.env_P}
        for j, tube in enumerate(self.tubes):
            for name, value in tube.to_arrays().items():
                if isinstance(value, np.ndarray):
                    arrays[f"{prefix}tube{j}/{name}"] = value
        if self.tube_anchors:
            arrays.update(_anchor_arrays(self.tube_anchors, prefix))
        meta = {"label": self.label, "n_demos": self.n_demos, "subtasks": list(self.subtasks),
                "extra": dict(self.extra), "features": self.features.to_dict(), "n_tubes": len(self.tubes),
                "tube_n_demos": [t.n_demos for t in self.tubes],
                "velocity": bool(self.tubes and self.tubes[0].has_velocity),
                "gravity": None if self.gravity is None else list(self.gravity),
                "continuous": list(self.tubes[0].continuous) if self.tubes else [],
                "discrete": [c.name for c in self.tubes[0].discrete] if self.tubes else []}
        if self.calibration is not None:
            meta["calibration"] = self.calibration.to_dict()
        return meta, arrays

    @classmethod
    def _from_parts(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray], prefix: str) -> "TaskEntry":
        features = MotionVariables.from_dict(meta["features"])
        counts = meta.get("tube_n_demos", [meta["n_demos"]] * int(meta["n_tubes"]))
        discrete = _channel_names(meta, "discrete")
        tubes = []
        for j in range(int(meta["n_tubes"])):
            p = f"{prefix}tube{j}/"
            fields = {"mean", "cov", "time_mean", "time_std"}
            fields |= {"channel_range"} if p + "channel_range" in arrays else set()   # absent from older files
            fields |= {f"discrete_{kind}/{c}" for c in discrete for kind in ("values", "log_prob")}
            missing = sorted(p + f for f in fields if p + f not in arrays)
            if missing:
                raise ValueError(f"corrupt library entry {meta.get('label')!r}: missing arrays {missing}"
                                 + (f" (the entry lists discrete channels {list(discrete)})" if discrete else ""))
            tubes.append(FlowTube.from_arrays({
                **{f: arrays[p + f] for f in fields}, "n_dims": features.n_dims,
                "has_orientation": features.has_orientation, "n_demos": counts[j],
                "has_velocity": bool(meta.get("velocity", False)), "continuous": _channel_names(meta, "continuous"),
                "discrete": discrete}))
        return cls(check_label(meta["label"]), features, tuple(tubes), np.asarray(arrays[prefix + "env_keys"], float),
                   np.asarray(arrays[prefix + "env_tube"], np.int64), np.asarray(arrays[prefix + "env_P"], float),
                   int(meta["n_demos"]), tuple(meta.get("subtasks", ())), dict(meta.get("extra", {})),
                   _anchors_from(arrays, prefix, len(tubes)), _gravity_tuple(meta.get("gravity")),
                   open_set.Calibration.from_dict(meta["calibration"]) if "calibration" in meta else None)

    def to_bytes(self) -> bytes:
        """This entry as the bytes of an npz file (the library file format with one entry)."""
        return _write_npz([self])

    @classmethod
    def from_bytes(cls, data: bytes) -> "TaskEntry":
        entries = _read_npz(io.BytesIO(data), "entry bytes")
        if len(entries) != 1:
            raise ValueError(f"entry bytes: expected exactly one entry, got {len(entries)}")
        return entries[0]


_ANCHOR_FIELDS = ("start", "end", "q_start", "q_end", "heading")


def _channel_names(meta: Mapping[str, Any], kind: str) -> tuple[str, ...]:
    """The ``kind`` ("continuous" or "discrete") channel names an entry's header lists."""
    names = meta.get(kind, [])
    if not isinstance(names, list) or not all(isinstance(c, str) for c in names):
        raise ValueError(f"corrupt library entry {meta.get('label')!r}: {kind}: expected a list of channel names, "
                         f"got {names!r}")
    return tuple(names)


def _gravity_tuple(gravity: Any) -> tuple[float, ...] | None:
    """A validated gravity axis as a tuple (what an entry stores), or None."""
    g = check_gravity(gravity)
    return None if g is None else tuple(float(x) for x in g)


def _anchor_arrays(anchor_list: Sequence[Anchors], prefix: str) -> dict[str, np.ndarray]:
    """Anchors as arrays (n_tubes, ...); a missing end is stored as NaN."""
    out = {}
    for name in _ANCHOR_FIELDS:
        ref = next(getattr(a, name) for a in anchor_list if getattr(a, name) is not None) \
            if any(getattr(a, name) is not None for a in anchor_list) else np.zeros(4 if "q" in name else 0)
        out[f"{prefix}anchors/{name}"] = np.stack([np.full_like(ref, np.nan) if getattr(a, name) is None
                                                   else getattr(a, name) for a in anchor_list])
    return out


def _anchors_from(arrays: Mapping[str, np.ndarray], prefix: str, n: int) -> tuple[Anchors, ...]:
    if f"{prefix}anchors/start" not in arrays:
        return ()
    cols = [arrays.get(f"{prefix}anchors/{name}", np.full((n, 0), np.nan)) for name in _ANCHOR_FIELDS]  # old: none
    if any(c.shape[0] != n for c in cols):
        raise ValueError(f"corrupt library entry: {n} tubes but anchors for {[c.shape[0] for c in cols]}")

    def opt(v: np.ndarray) -> np.ndarray | None:
        return None if v.size == 0 or np.isnan(v).any() else np.asarray(v, dtype=float)
    return tuple(Anchors(np.asarray(cols[0][j], float), opt(cols[1][j]), np.asarray(cols[2][j], float), opt(cols[3][j]),
                         opt(cols[4][j])) for j in range(n))


def _write_npz(entries: Sequence[TaskEntry]) -> bytes:
    metas, arrays = [], {}
    for i, entry in enumerate(entries):
        meta, arr = entry._to_parts(f"e{i}/")
        metas.append(meta)
        arrays.update(arr)
    header = json.dumps({"format": FORMAT, "version": VERSION, "entries": metas})
    arrays["header"] = np.frombuffer(header.encode("utf-8"), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _read_npz(source: Any, where: str) -> list[TaskEntry]:
    try:
        with np.load(source, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{where}: not a pft library file ({exc})") from None
    if "header" not in arrays:
        raise ValueError(f"{where}: not a pft library file (no header)")
    try:
        header = json.loads(arrays["header"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: corrupt header ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"{where}: not a pft library file (format {header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("version") != VERSION:
        raise ValueError(f"{where}: library format version {header.get('version')!r}, this pft reads version {VERSION}")
    try:
        return [TaskEntry._from_parts(meta, arrays, f"e{i}/") for i, meta in enumerate(header["entries"])]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{where}: corrupt library entry (missing {exc})") from None
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


# -- pre-learning -----------------------------------------------------------

def random_environments(demos: Sequence[Trajectory], n: int, rng: np.random.Generator | int | None = None
                        ) -> list[State]:
    """RANDOMENVIRONMENTSTATES: ``n`` states with every point drawn uniformly in the box its
    initial positions span over the demonstrations (orientations and channels of a random demo)."""
    rng = np.random.default_rng(rng)
    P0 = np.stack([d.P[0] for d in demos])            # (K, B, k)
    lo, hi = P0.min(axis=0), P0.max(axis=0)
    P = rng.uniform(lo, hi, size=(n,) + lo.shape)
    picks = rng.integers(len(demos), size=n)
    out = []
    for i in range(n):
        base = demos[int(picks[i])].initial_state()
        out.append(State(0.0, P[i], base.Q, base.names, base.C, base.D))
    return out


def _similar(keys: np.ndarray, key: np.ndarray, n_similar: int) -> tuple[int, ...]:
    """SIMILARINITCONDSEQS: indexes of the demos nearest in key (all ties at the cut included)."""
    if key.size == 0:
        return tuple(range(keys.shape[0]))
    dist = np.sqrt(np.sum((keys - key) ** 2, axis=1))
    cut = np.sort(dist)[min(n_similar, len(dist)) - 1]
    return tuple(int(i) for i in np.flatnonzero(dist <= cut))


@dataclass(frozen=True)
class _Prepared:
    demos: list[Trajectory]
    anchors: list[Anchors]   # each demonstration's anchors in its own environment
    keys: np.ndarray         # (K, key_dim)
    times: list[np.ndarray]
    discrete: dict[str, np.ndarray]   # the values of each D channel over all demonstrations


def _make_tube(prep: _Prepared, subset: Sequence[int], target: Anchors, features: MotionVariables,
               method: str, radius: int, velocity: bool, gravity: tuple[float, ...] | None) -> FlowTube:
    """One tube from demonstrations ``subset`` normalized to ``target``: pose, C and D channels
    aligned together (see :mod:`pft.channels` for why D is in the alignment)."""
    continuous = tuple(sorted(prep.demos[0].C))
    seqs, times = [], []
    for k in subset:
        d = prep.demos[k]
        source = prep.anchors[k]
        parts = [normalize_positions(d.P[:, 0], target, source, gravity)]
        if velocity:
            parts.append(backward_velocity(parts[0], d.t))
        if features.has_orientation:
            q = normalize_orientations(qcontinuous(d.Q[:, 0], target.q_start), target, source)
            parts.append(qcontinuous(q, target.q_start))
        parts.extend(np.asarray(d.C[c], dtype=float)[:, None] for c in continuous)
        seqs.append(np.hstack(parts))
        times.append(prep.times[k])
    w = channels.weight(np.concatenate([s[:, :features.n_dims] for s in seqs]))
    seqs = [np.hstack([s, channels.encode(prep.demos[k].D, prep.discrete, w, len(s))]) for s, k in zip(seqs, subset)]
    length = int(np.median([len(s) for s in seqs]))
    q0 = layout(features.n_dims, velocity, True)[1] if features.has_orientation else None
    d = layout(features.n_dims, velocity, features.has_orientation, len(continuous))[0]
    scale = channels.alignment_scale(seqs, features.n_dims, slice(d - len(continuous), d))
    _, aligned, aligned_t = dtw_mean(seqs, times, length=length, method=method, radius=radius, quaternion=q0,
                                     scale=scale)
    return tube_from_aligned(aligned, aligned_t, n_dims=features.n_dims, has_orientation=features.has_orientation,
                             has_velocity=velocity, continuous=continuous, discrete_values=prep.discrete,
                             discrete_weight=w)


def _calibrate(label: str, prep: _Prepared, features: MotionVariables, n_similar: int, method: str, radius: int,
               velocity: bool, gravity: tuple[float, ...] | None,
               progress: Callable[[int], None]) -> open_set.Calibration | None:
    """The open-set test from leave-one-out runs: demo k through the tube of its own environment built
    from the other demos (None with fewer than ``open_set.MIN_DEMOS``)."""
    K = len(prep.demos)
    if K < open_set.MIN_DEMOS:
        return None
    runs = []
    for k in range(K):
        others = np.array([i for i in range(K) if i != k])
        subset = tuple(int(others[j]) for j in _similar(prep.keys[others], prep.keys[k], n_similar))
        tube = _make_tube(prep, subset, prep.anchors[k], features, method, radius, velocity, gravity)
        runs.append(open_set.loo_run(label, tube, prep.demos[k]))
        progress(k + 1)
    n_star, lengths, scores = zip(*runs)
    return open_set.fit(n_star, lengths, scores)


def prelearn(label: str, demos: Sequence[Trajectory], envs: Sequence[State], *, eps: float = EPSILON,
             n_similar: int = DEFAULT_SIMILAR, method: str = "exact", radius: int = 1,
             velocity: bool = False, gravity: Any = GRAVITY, calibrate: bool = True,
             progress: Progress | None = None) -> TaskEntry:
    """PRELEARNPFTS (Alg. 4.4): motion variables and one tube per environment of ``envs``; with
    ``calibrate`` the open-set test (:mod:`pft.open_set`). ``progress(done, total)`` counts the
    environments, then the leave-one-out folds."""
    label = check_label(label)
    gravity = _gravity_tuple(gravity)
    demos = check_demos(demos)
    if n_similar < 1:
        raise ValueError(f"n_similar: expected at least 1, got {n_similar}")
    if not envs:
        raise ValueError("envs: at least one environment state is needed")
    features = identify_motion_variables(demos, eps=eps)
    own = [anchors(features, d.initial_state()) for d in demos]
    prep = _Prepared(demos, own, np.stack([a.key() for a in own]), [np.asarray(d.t - d.t[0]) for d in demos],
                     channels.seen_values([d.D for d in demos], sorted(demos[0].D)))
    tubes: list[FlowTube] = []
    built_for: list[Anchors] = []
    by_subset: dict[tuple[int, ...], int] = {}
    env_keys, env_tube = [], []
    total = len(envs) + (len(demos) if calibrate and len(demos) >= open_set.MIN_DEMOS else 0)
    for i, env in enumerate(envs):
        target = anchors(features, env)
        subset = _similar(prep.keys, target.key(), n_similar)
        if subset not in by_subset:
            by_subset[subset] = len(tubes)
            tubes.append(_make_tube(prep, subset, target, features, method, radius, velocity, gravity))
            built_for.append(target)
        env_keys.append(target.key())
        env_tube.append(by_subset[subset])
        if progress is not None:
            progress(i + 1, total)
    calibration = None
    if calibrate:
        fold_done = (lambda k: progress(len(envs) + k, total)) if progress is not None else (lambda k: None)
        calibration = _calibrate(label, prep, features, n_similar, method, radius, velocity, gravity, fold_done)
    env_P = np.stack([np.asarray(e.P, dtype=float) for e in envs])
    return TaskEntry(label, features, tuple(tubes), np.stack(env_keys).reshape(len(envs), -1),
                     np.asarray(env_tube, dtype=np.int64), env_P, len(demos), tube_anchors=tuple(built_for),
                     gravity=gravity, calibration=calibration)


# -- the library --------------------------------------------------------------

class TaskLibrary:
    """The task library 𝓛 (Definition 8): entries by label.

    >>> lib = TaskLibrary()
    >>> len(lib), lib.labels
    (0, [])
    """

    def __init__(self, entries: Sequence[TaskEntry] = ()) -> None:
        self._entries: dict[str, TaskEntry] = {}
        for entry in entries:
            self.add(entry)

    # -- container -------------------------------------------------------
    @property
    def labels(self) -> list[str]:
        return list(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, label: object) -> bool:
        return label in self._entries

    def __iter__(self) -> Iterator[TaskEntry]:
        return iter(self._entries.values())

    def __getitem__(self, label: str) -> TaskEntry:
        try:
            return self._entries[label]
        except KeyError:
            raise KeyError(f"no task {label!r} in the library; known: {self.labels}") from None

    def add(self, entry: TaskEntry) -> None:
        """Add or replace an entry."""
        if not isinstance(entry, TaskEntry):
            raise TypeError(f"entry: expected a TaskEntry, got {type(entry).__name__}")
        self._entries[check_label(entry.label)] = entry

    def remove(self, label: str) -> TaskEntry:
        entry = self[label]
        del self._entries[label]
        return entry

    def activities(self) -> list[TaskEntry]:
        return [e for e in self._entries.values() if not e.is_plan]

    # -- learning ----------------------------------------------------------
    def learn_activity(self, label: str, demos: Sequence[Trajectory], *, n_envs: int = DEFAULT_ENVIRONMENTS,
                       envs: Sequence[State] | None = None, rng: np.random.Generator | int | None = None,
                       n_similar: int = DEFAULT_SIMILAR, eps: float = EPSILON, method: str = "exact",
                       radius: int = 1, velocity: bool = DEFAULT_VELOCITY, gravity: Any = GRAVITY, calibrate: bool = True,
                       progress: Progress | None = None) -> TaskEntry:
        """Learn (or re-learn, replacing) activity ``label`` from demonstrations, with pre-learning.

        Parameters
        ----------
        label : str
        demos : sequence of Trajectory, compatible demonstrations of the activity
        n_envs : int, pre-learned environments drawn at random (ignored when ``envs`` is given)
        envs : sequence of State, optional, the environments to pre-learn in
        rng : random generator or seed for the environments
        n_similar : int, demonstrations selected per environment (SIMILARINITCONDSEQS)
        eps : float, motion-variable relevance ratio
        method : ``"exact"`` or ``"fast"`` (FastDTW with ``radius``)
        velocity : bool, tubes carry velocity channels (sec. 3.1's extension; see :mod:`pft.tube`)
        gravity : 3-vector or None, the vertical axis 3-D motions are normalized about (default +z);
            None for the thesis' minimal rotation (see :mod:`pft.normalize`)
        calibrate : bool, learn the open-set test from leave-one-out runs (:mod:`pft.open_set`)
        progress : callable ``(done, total)``, called after each environment, then each leave-one-out fold

        Returns
        -------
        TaskEntry, also stored in the library
        """
        demos = check_demos(demos)
        if envs is None:
            if int(n_envs) < 1:
                raise ValueError(f"n_envs: expected at least 1, got {n_envs}")
            envs = random_environments(demos, int(n_envs), rng)
        entry = prelearn(label, demos, list(envs), eps=eps, n_similar=n_similar, method=method, radius=radius,
                         velocity=velocity, gravity=gravity, calibrate=calibrate, progress=progress)
        existing = self._entries.get(label)
        if existing is not None and existing.is_plan:
            raise ValueError(f"label: {label!r} is a plan in this library; choose another activity label")
        self.add(entry)
        return entry

    # -- generation ----------------------------------------------------------
    def tubes_from_here(self, state: State, labels: Sequence[str] | None = None) -> dict[str, FlowTube]:
        """GETPFTSFROMHERE (Alg. 4.5): one tube per label for the environment ``state``."""
        if not isinstance(state, State):
            raise TypeError(f"state: expected a pft.State, got {type(state).__name__}")
        out = {}
        for label in (self.labels if labels is None else labels):
            entry = self[label]
            out[label] = plan_tube(self, entry, state) if entry.is_plan else entry.tube_for(state)
        return out

    def counts(self) -> dict[str, int]:
        """Training counts #ℓ of every label (for the priors of sec. 5.3)."""
        return {e.label: e.n_demos for e in self._entries.values()}

    # -- files -------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        return _write_npz(list(self._entries.values()))

    @classmethod
    def from_bytes(cls, data: bytes) -> "TaskLibrary":
        return cls(_read_npz(io.BytesIO(data), "library bytes"))

    def save(self, path: str | Path) -> None:
        """Write the library to ``path`` (npz), atomically: a crash leaves the old file intact."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            fh.write(self.to_bytes())
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> "TaskLibrary":
        """Read a library written by :meth:`save`; ``ValueError`` on a corrupt or foreign file."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such library file")
        with open(path, "rb") as fh:
            return cls(_read_npz(io.BytesIO(fh.read()), str(path)))

    def __repr__(self) -> str:
        return f"TaskLibrary({self.labels})"
