"""A task library entry (Definition 7): motion variables, pre-learned environments and their tubes.

An entry holds the motion variables 𝓕 of a task, the environment states E
it was pre-learned in, and the flow tubes of those environments. Two
environments that select the same similarly initialized demonstrations give
the same tube up to normalization (thesis Fig. 4-6), so an entry stores one
tube per distinct selection and, per environment, which tube it uses.

Each entry saves the ``gravity`` axis its tubes were pre-learned with
(:mod:`pft.normalize`; ``null`` for the thesis' minimal rotation) and
normalizes with it from then on. Entries saved before that field existed
were pre-learned with the thesis' rotation, so they load with
``gravity = None`` and generate the tubes they always did (2-D motions
ignore gravity either way); learn them again for the gravity-aware default.

An entry may also store the decision rule (:mod:`pft.decision`) calibrated for
the library it was learned in; the recognizer service uses it, and
:data:`pft.decision_rule.DEFAULT_RULE` for entries without one.

The file format of entries (:func:`_write_npz`, :func:`_read_npz`, used by
:class:`pft.library.TaskLibrary` too): one ``.npz`` (numpy arrays, no pickle)
with a JSON header array ``header`` = ``{"format": "pft-library", "version": 1,
"entries": [...]}``. Reading is bounded before anything is unpacked: the zip's
declared sizes (at most :data:`MAX_MEMBERS` members, :data:`MAX_ENTRY_BYTES`
unpacked for one entry, :data:`MAX_LIBRARY_BYTES` for a library file), then the
header's format and version, then each array's own header (its shape must fit
the bytes its member declares); zipfile never unpacks more than a member declares.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from . import key_steps, open_set
from .decision_rule import DecisionRule
from .features import MotionVariables
from .normalize import GRAVITY, Anchors, anchors, channel_maps, check_gravity
from .trajectory import State
from .tube import FlowTube, transform

FORMAT = "pft-library"
VERSION = 1
MAX_ENTRY_BYTES = 32 << 20     # unpacked bytes of one entry's npz (a task payload)
MAX_LIBRARY_BYTES = 1 << 30    # unpacked bytes of a library file
MAX_MEMBERS = 1 << 16          # arrays in one npz
_MAX_HEADER_BYTES = 16 << 20   # the JSON header array
UNKNOWN = "unknown"
_FORBIDDEN = set("/*?#$ \t\n")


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
    decision : DecisionRule or None, the decision rule calibrated for the library the entry was
        learned in (:func:`pft.decision.calibrate_library`; None: not calibrated)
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
    decision: DecisionRule | None = None

    @property
    def is_plan(self) -> bool:
        return bool(self.subtasks)

    def tube_for(self, state: State, piecewise: bool = False) -> FlowTube:
        """GETPFTSFROMHERE for this activity: the nearest pre-learned tube, normalized to ``state``; with
        ``piecewise``, normalized piecewise at its key steps where it has any, a 3-D segment's end error drawn
        in (:func:`pft.key_steps.piecewise_maps`)."""
        if not self.tubes:
            raise ValueError(f"task {self.label!r} has no pre-learned tubes")
        target = anchors(self.features, state)
        key = target.key()
        i = int(np.argmin(np.sum((self.env_keys - key) ** 2, axis=1))) if key.size else 0
        j = int(self.env_tube[i])
        tube = self.tubes[j]
        source = self.tube_anchors[j] if self.tube_anchors else None
        maps = key_steps.piecewise_maps(tube, key_steps.from_extra(self.extra), state, self.features, target,
                                        source, self.gravity) if piecewise else None
        A, b = maps if maps is not None else channel_maps(tube.positions, tube.orientations, target, source,
                                                          tube.has_velocity, self.gravity, tube.extent)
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
        if self.decision is not None:
            meta["decision"] = self.decision.to_dict()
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
                   open_set.Calibration.from_dict(meta["calibration"]) if "calibration" in meta else None,
                   DecisionRule.from_dict(meta["decision"]) if "decision" in meta else None)

    def to_bytes(self) -> bytes:
        """This entry as the bytes of an npz file (the library file format with one entry)."""
        return _write_npz([self])

    @classmethod
    def from_bytes(cls, data: bytes) -> "TaskEntry":
        entries = _read_npz(io.BytesIO(data), "entry bytes", MAX_ENTRY_BYTES)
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


def _members(zf: zipfile.ZipFile, where: str, max_bytes: int) -> dict[str, zipfile.ZipInfo]:
    """Array name → member of an npz, refused on its declared sizes before anything is unpacked."""
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ValueError(f"{where}: {len(infos)} arrays, over the limit of {MAX_MEMBERS}")
    total = sum(i.file_size for i in infos)
    if total > max_bytes:
        raise ValueError(f"{where}: {total} bytes once unpacked, over the limit of {max_bytes}")
    members = {i.filename.removesuffix(".npy"): i for i in infos}
    if "header" not in members:
        raise ValueError(f"{where}: not a pft library file (no header)")
    if members["header"].file_size > _MAX_HEADER_BYTES:
        raise ValueError(f"{where}: header of {members['header'].file_size} bytes, over {_MAX_HEADER_BYTES}")
    return members


def _array(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    """One member's array; its npy header's shape must fit the bytes the member declares."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(fh)
        if dtype.hasobject:
            raise ValueError(f"not a pft library file (array {info.filename} holds objects)")
        size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if size > info.file_size:
            raise ValueError(f"not a pft library file (array {info.filename} of shape {shape} needs {size} bytes, "
                         f"its member has {info.file_size})")
        data = fh.read(size)
    if len(data) != size:
        raise ValueError(f"not a pft library file (array {info.filename} truncated)")
    return np.frombuffer(bytearray(data), dtype=dtype).reshape(shape, order="F" if fortran else "C")


def _header(arrays_header: np.ndarray, where: str) -> dict:
    try:
        header = json.loads(arrays_header.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{where}: corrupt header ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"{where}: not a pft library file (format {header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("version") != VERSION:
        raise ValueError(f"{where}: library format version {header.get('version')!r}, this pft reads version {VERSION}")
    return header


def _read_npz(source: Any, where: str, max_bytes: int = MAX_LIBRARY_BYTES) -> list[TaskEntry]:
    """The entries of an npz file object ``source`` of at most ``max_bytes`` unpacked (see the module docstring)."""
    try:
        with zipfile.ZipFile(source) as zf:
            members = _members(zf, where, max_bytes)
            header = _header(_array(zf, members.pop("header")), where)
            arrays = {name: _array(zf, info) for name, info in members.items()}
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, NotImplementedError, RuntimeError) as exc:
        raise ValueError(f"{where}: not a pft library file ({exc})") from None
    except ValueError as exc:
        raise ValueError(exc if str(exc).startswith(where) else f"{where}: {exc}") from None
    try:
        return [TaskEntry._from_parts(meta, arrays, f"e{i}/") for i, meta in enumerate(header["entries"])]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{where}: corrupt library entry (missing {exc})") from None
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


# -- pre-learning -----------------------------------------------------------
