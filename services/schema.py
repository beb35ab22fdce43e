"""Key expressions and payloads of every pft topic: the one module that builds key strings.

Every payload is a UTF-8 JSON object with a version field ``"v": 1``.
Decoders validate field by field and raise :class:`PayloadError` whose
message names the field (``state.effector.q: expected 4 numbers, got 3``).
Arrays (tubes, library entries) travel as base64 of an ``np.savez`` archive
inside the JSON, read back with ``allow_pickle=False``. Log likelihoods of
``-inf`` are sent as ``null`` (JSON has no infinities) and read back as
``-inf``. The README (section "Topics and payloads") lists every topic with an example.

Keys
----
``pft/robots/{robot}/state``        driver → recognizer, viewer   :class:`StateMessage`
``pft/robots/{robot}/status``       driver → anyone               :class:`StatusMessage`
``pft/robots/{robot}/episode``      anyone → recognizer           :class:`EpisodeMessage`
``pft/robots/{robot}/likelihoods``  recognizer → anyone           :class:`LikelihoodsMessage`
``pft/robots/{robot}/tubes``        recognizer → viewer (+ query) :class:`TubesMessage`
``pft/library/tasks/{label}``       library queryable + put       :class:`TaskMessage`
``pft/library/tasks/{label}/demos`` library queryable             :class:`DemosMessage`
``pft/library/write/{label}``       library queryable: acknowledged write of a :class:`TaskMessage` → :class:`Ack`
``pft/library/changed``             library → recognizers         :class:`ChangeNotice`
``pft/learn/activity``              learner queryable             :class:`LearnRequest` → :class:`LearnReply`
``pft/learn/plan``                  learner queryable             :class:`LearnPlanRequest` → :class:`LearnPlanReply`
``pft/learn/progress/{request}``    learner → requester           :class:`ProgressMessage`
``pft/alive/{service}/{id}``        liveliness tokens
``pft/stats/{service}/{id}``        queryable: counters of one service instance
"""

from __future__ import annotations

import base64
import io
import json
import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Mapping, Sequence

import msgspec
import numpy as np

from pft import FlowTube, State, Trajectory
from pft.recording import demo_from_dict, demo_to_dict, finite_number, parse_sample, sample_to_dict
from pft.library import UNKNOWN
from pft.trajectory import QUATERNION_TOLERANCE

_IDENTITY = [1.0, 0.0, 0.0, 0.0]

VERSION = 1

# -- key expressions ------------------------------------------------------------
ROBOTS = "pft/robots"
STATE_ALL = "pft/robots/*/state"
EPISODE_ALL = "pft/robots/*/episode"
LIKELIHOODS_ALL = "pft/robots/*/likelihoods"
TUBES_ALL = "pft/robots/*/tubes"
STATUS_ALL = "pft/robots/*/status"
TASKS = "pft/library/tasks"
TASKS_ALL = "pft/library/tasks/**"
WRITE = "pft/library/write"
WRITE_ALL = "pft/library/write/*"
LIBRARY_CHANGED = "pft/library/changed"
LEARN_ACTIVITY = "pft/learn/activity"
LEARN_PLAN = "pft/learn/plan"
LEARN_PROGRESS_ALL = "pft/learn/progress/*"
ALIVE_ALL = "pft/alive/**"
STATS_ALL = "pft/stats/**"

_FORBIDDEN = set("/*$?#")


class PayloadError(ValueError):
    """A payload or key that does not follow the schema; the message names the field."""


def check_name(name: Any, what: str) -> str:
    """A robot, label, service or id usable as one key-expression chunk (no ``/ * $ ? #``)."""
    if not isinstance(name, str) or not name.strip():
        raise PayloadError(f"{what}: expected a non-empty string, got {name!r}")
    bad = _FORBIDDEN & set(name)
    if bad:
        raise PayloadError(f"{what}: {name!r} contains {''.join(sorted(bad))!r}, not allowed in a key chunk")
    return name


def _robot_key(robot: str, topic: str) -> str:
    return f"{ROBOTS}/{check_name(robot, 'robot')}/{topic}"


def state_key(robot: str) -> str:
    return _robot_key(robot, "state")


def status_key(robot: str) -> str:
    return _robot_key(robot, "status")


def episode_key(robot: str) -> str:
    return _robot_key(robot, "episode")


def likelihoods_key(robot: str) -> str:
    return _robot_key(robot, "likelihoods")


def tubes_key(robot: str) -> str:
    return _robot_key(robot, "tubes")


def task_key(label: str) -> str:
    return f"{TASKS}/{check_name(label, 'label')}"


def demos_key(label: str) -> str:
    return f"{TASKS}/{check_name(label, 'label')}/demos"


def write_key(label: str) -> str:
    """Where acknowledged writes go (a key of its own so access control can allow it to the learner only)."""
    return f"{WRITE}/{check_name(label, 'label')}"


def progress_key(request: str) -> str:
    return f"pft/learn/progress/{check_name(request, 'request')}"


def alive_key(service: str, id: str) -> str:
    return f"pft/alive/{check_name(service, 'service')}/{check_name(id, 'id')}"


def stats_key(service: str, id: str) -> str:
    return f"pft/stats/{check_name(service, 'service')}/{check_name(id, 'id')}"


def robot_from_key(key: Any) -> str:
    """The ``{robot}`` chunk of ``pft/robots/{robot}/...``; :class:`PayloadError` otherwise."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != "pft" or parts[1] != "robots":
        raise PayloadError(f"key: {key!r} is not under {ROBOTS}/{{robot}}/")
    return parts[2]


def parse_task_key(key: Any) -> tuple[str, str]:
    """``(label, kind)`` of ``pft/library/tasks/{label}`` (kind ``"entry"``), ``.../{label}/demos``
    or ``pft/library/write/{label}`` (kind ``"write"``)."""
    parts = str(key).split("/")
    if len(parts) == 4 and parts[:3] == ["pft", "library", "write"]:
        return check_name(parts[3], "label"), "write"
    if len(parts) == 4 and parts[:3] == ["pft", "library", "tasks"]:
        return check_name(parts[3], "label"), "entry"
    if len(parts) == 5 and parts[:3] == ["pft", "library", "tasks"] and parts[4] == "demos":
        return check_name(parts[3], "label"), "demos"
    raise PayloadError(f"key: {key!r} is not {TASKS}/{{label}} or {TASKS}/{{label}}/demos")


def alive_from_key(key: Any) -> tuple[str, str]:
    """``(service, id)`` of a ``pft/alive/{service}/{id}`` token key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[:2] != ["pft", "alive"]:
        raise PayloadError(f"key: {key!r} is not pft/alive/{{service}}/{{id}}")
    return parts[2], parts[3]


# -- field helpers --------------------------------------------------------------------
def _wrap(fn, *args, **kwargs):
    """Run a pft validator, turning its ValueError/TypeError into a PayloadError (same message)."""
    try:
        return fn(*args, **kwargs)
    except PayloadError:
        raise
    except (ValueError, TypeError, KeyError) as exc:
        raise PayloadError(str(exc).strip("'\"")) from None


def loads(data: Any, what: str) -> dict[str, Any]:
    """Parse JSON bytes/str/ZBytes into an object with a supported ``"v"``."""
    if hasattr(data, "to_bytes"):
        data = data.to_bytes()
    try:
        doc = msgspec.json.decode(data)  # ~5x faster than json.loads on a state sample
    except msgspec.DecodeError:
        # msgspec reads strict JSON; the stdlib also reads NaN/Infinity (what Python clients write by default),
        # so those reach the field checks and get an error naming the field instead of "invalid JSON".
        try:
            doc = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError, TypeError, RecursionError) as exc:
            raise PayloadError(f"{what}: invalid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise PayloadError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    if "v" not in doc:
        raise PayloadError(f"{what}.v: missing (this build speaks version {VERSION})")
    if doc["v"] != VERSION:
        raise PayloadError(f"{what}.v: unsupported version {doc['v']!r} (this build speaks {VERSION})")
    return doc


# One encoder for every message: json.dumps with options would build a new encoder per call.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def dumps(doc: Mapping[str, Any]) -> bytes:
    """Compact JSON bytes; ``ValueError`` on NaN or infinity (never valid in a payload)."""
    return _ENCODER.encode(doc).encode()


def _get(doc: Mapping[str, Any], key: str, what: str) -> Any:
    if key not in doc:
        raise PayloadError(f"{what}.{key}: missing")
    return doc[key]


def _str(doc: Mapping[str, Any], key: str, what: str, default: Any = ...) -> str:
    value = doc.get(key, default) if default is not ... else _get(doc, key, what)
    if not isinstance(value, str):
        raise PayloadError(f"{what}.{key}: expected a string, got {type(value).__name__}")
    return value


def _int(doc: Mapping[str, Any], key: str, what: str, default: Any = ..., minimum: int = 0) -> int:
    value = doc.get(key, default) if default is not ... else _get(doc, key, what)
    if isinstance(value, bool) or not isinstance(value, int):
        raise PayloadError(f"{what}.{key}: expected an integer, got {type(value).__name__}")
    if value < minimum:
        raise PayloadError(f"{what}.{key}: expected an integer >= {minimum}, got {value}")
    return value


def _float(doc: Mapping[str, Any], key: str, what: str, default: Any = ...) -> float:
    value = doc.get(key, default) if default is not ... else _get(doc, key, what)
    return _wrap(finite_number, value, f"{what}.{key}")


def _bool(doc: Mapping[str, Any], key: str, what: str) -> bool:
    value = _get(doc, key, what)
    if not isinstance(value, bool):
        raise PayloadError(f"{what}.{key}: expected true or false, got {type(value).__name__}")
    return value


def _obj(doc: Mapping[str, Any], key: str, what: str, default: Any = ...) -> dict:
    value = doc.get(key, default) if default is not ... else _get(doc, key, what)
    if not isinstance(value, dict):
        raise PayloadError(f"{what}.{key}: expected an object, got {type(value).__name__}")
    return value


def _numbers_by_name(value: Any, what: str, *, allow_null: bool = False, integer: bool = False) -> dict:
    if not isinstance(value, dict):
        raise PayloadError(f"{what}: expected an object of label -> number, got {type(value).__name__}")
    out = {}
    for k, x in value.items():
        if x is None and allow_null:
            out[k] = -math.inf
        elif integer:
            if isinstance(x, bool) or not isinstance(x, int):
                raise PayloadError(f"{what}.{k}: expected an integer, got {type(x).__name__}")
            out[k] = x
        else:
            out[k] = _wrap(finite_number, x, f"{what}.{k}")
    return out


# -- arrays as base64 npz --------------------------------------------------------------
def encode_npz(arrays: Mapping[str, Any]) -> str:
    """base64 text of ``np.savez(**arrays)``."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def decode_npz(text: Any, what: str) -> dict[str, np.ndarray]:
    """Inverse of :func:`encode_npz` (no pickle); :class:`PayloadError` naming ``what``."""
    return {k: v for k, v in _npz_arrays(decode_b64(text, what), what).items()}


def decode_b64(text: Any, what: str) -> bytes:
    if not isinstance(text, str):
        raise PayloadError(f"{what}: expected base64 text, got {type(text).__name__}")
    try:
        return base64.b64decode(text, validate=True)
    except ValueError as exc:
        raise PayloadError(f"{what}: invalid base64 ({exc})") from None


def _npz_arrays(raw: bytes, what: str) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise PayloadError(f"{what}: not a valid npz archive ({exc})") from None


def tube_to_json(tube: FlowTube) -> dict[str, str]:
    return {"npz_b64": encode_npz(tube.to_arrays())}


def tube_from_json(doc: Any, what: str) -> FlowTube:
    if not isinstance(doc, dict):
        raise PayloadError(f"{what}: expected an object with \"npz_b64\", got {type(doc).__name__}")
    arrays = decode_npz(_get(doc, "npz_b64", what), f"{what}.npz_b64")
    return _wrap(FlowTube.from_arrays, {k: (v.item() if v.ndim == 0 else v) for k, v in arrays.items()})


# -- messages ------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StateMessage:
    """One world-state sample on ``pft/robots/{robot}/state``.

    JSON::

        {"v": 1, "robot": "wam1", "seq": 17, "t": 12.345,
         "effector": {"p": [x, y, z], "q": [w, x, y, z]},
         "objects": {"box": {"p": [...], "q": [...]}},
         "C": {"force": 0.3}, "D": {"hand_closed": 1}}

    ``q`` is optional (identity), ``objects``/``C``/``D`` optional, ``seq``
    optional (0), ``robot`` optional when the decoder is given the robot of
    the key. ``P (n_points, n_dims)``, ``Q (n_points, 4)``, row 0 the effector.
    """

    robot: str
    seq: int
    t: float
    P: np.ndarray
    Q: np.ndarray
    names: tuple[str, ...]
    C: Mapping[str, float] = field(default_factory=dict)
    D: Mapping[str, int] = field(default_factory=dict)

    def to_state(self) -> State:
        return State(t=self.t, P=self.P, Q=self.Q, names=self.names, C=self.C, D=self.D)

    @classmethod
    def from_state(cls, robot: str, seq: int, state: State) -> "StateMessage":
        return cls(check_name(robot, "state.robot"), int(seq), float(state.t), state.P, state.Q,
                   tuple(state.names), dict(state.C), dict(state.D))

    def to_dict(self, *, orientation: bool = True) -> dict[str, Any]:
        """The JSON document; ``orientation=False`` leaves out every ``"q"`` (planar worlds)."""
        d = sample_to_dict(self.to_state(), orientation=orientation)
        return {"v": VERSION, "robot": self.robot, "seq": self.seq, **d}

    def to_json(self, *, orientation: bool = True) -> bytes:
        return dumps(self.to_dict(orientation=orientation))

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], *, robot: str | None = None) -> "StateMessage":
        name = doc.get("robot", robot)
        if name is None:
            raise PayloadError("state.robot: missing")
        check_name(name, "state.robot")
        seq = _int(doc, "seq", "state", default=0)
        state, _ = _wrap(parse_sample, doc, "state")
        return cls(name, seq, state.t, state.P, state.Q, state.names, state.C, state.D)

    @classmethod
    def from_json(cls, data: Any, *, robot: str | None = None) -> "StateMessage":
        """Decode and validate; ``robot`` (from the key) is used when the payload has none."""
        name, seq, state = decode_state(data, robot=robot)
        return cls(name, seq, state.t, state.P, state.Q, state.names, state.C, state.D)


def decode_state(data: Any, *, robot: str | None = None) -> tuple[str, int, State]:
    """``(robot, seq, State)`` of a state payload: :meth:`StateMessage.from_json` without the message object.

    The recognizer calls this for every sample. A well-formed sample is parsed and type-checked in
    one pass by msgspec against :class:`_StateDoc` (:func:`_fast_state`); anything that does not
    fit it goes through the field-by-field :meth:`StateMessage.from_dict`, which either raises the
    :class:`PayloadError` naming the field or accepts the few valid corner cases the fast path
    leaves to it (e.g. ``"D": {"grip": 1.0}``, ``"objects": null``).
    """
    raw = data.to_bytes() if hasattr(data, "to_bytes") else data
    fast = _fast_state(raw, robot)
    if fast is not None:
        return fast
    doc = loads(raw, "state")
    try:
        msg = StateMessage.from_dict(doc, robot=robot)
    except OverflowError as exc:  # an integer beyond any float, e.g. "t": 1e400 written as digits
        raise PayloadError(f"state: number out of range ({exc})") from None
    return msg.robot, msg.seq, msg.to_state()


_MAX_EXACT = 2 ** 53   # integers beyond this are not exact as floats (the slow path rejects them)
_Position = Annotated[list[float], msgspec.Meta(min_length=2, max_length=3)]
_Quaternion = Annotated[list[float], msgspec.Meta(min_length=4, max_length=4)]


class _Point(msgspec.Struct, gc=False):
    p: _Position
    q: _Quaternion | None = None
    name: str | msgspec.UnsetType = msgspec.UNSET   # UNSET, not None: an explicit null is the slow path's to judge


class _StateDoc(msgspec.Struct, gc=False):
    """A state payload as msgspec checks it: JSON numbers only where numbers belong (no bools,
    no strings), and finite, since strict JSON has no NaN and msgspec refuses out-of-range values."""

    v: int
    t: float
    effector: _Point
    robot: str | msgspec.UnsetType = msgspec.UNSET
    seq: Annotated[int, msgspec.Meta(ge=0)] = 0
    objects: dict[str, _Point] = {}
    C: dict[str, float] = {}
    D: dict[str, Annotated[int, msgspec.Meta(ge=-_MAX_EXACT, le=_MAX_EXACT)]] = {}


_STATE_DECODER = msgspec.json.Decoder(_StateDoc)
_IDENTITY_Q: dict[int, np.ndarray] = {}


def _identity_q(n_points: int) -> np.ndarray:
    """Read-only ``(n_points, 4)`` identity quaternions, shared by every planar sample of that size."""
    q = _IDENTITY_Q.get(n_points)
    if q is None:
        q = np.zeros((n_points, 4))
        q[:, 0] = 1.0
        q.setflags(write=False)
        q = _IDENTITY_Q.setdefault(n_points, q)
    return q


def _fast_state(data: bytes | str, robot: str | None) -> tuple[str, int, State] | None:
    """The checks of :func:`pft.recording.parse_sample` by msgspec's typed decode; None = not sure, ask
    the field-by-field path. It never accepts what that path rejects (``tests/test_schema.py`` compares
    the two on mutated payloads). Every number msgspec accepts is finite, so no finiteness check is left."""
    try:
        doc = _STATE_DECODER.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    name = robot if doc.robot is msgspec.UNSET else doc.robot
    eff, objects = doc.effector, doc.objects
    eff_name = "effector" if eff.name is msgspec.UNSET else eff.name
    if doc.v != VERSION or name is None or not eff_name or eff_name in objects:
        return None
    if name not in _GOOD_NAMES:
        check_name(name, "state.robot")
        if len(_GOOD_NAMES) < 10_000:
            _GOOD_NAMES.add(name)
    points = [eff, *objects.values()]
    try:
        P = np.array([pt.p for pt in points])
    except ValueError:   # points of different dimensions (numpy >= 1.24 refuses ragged lists)
        return None
    quats = [pt.q for pt in points]
    if quats.count(None) == len(quats):
        Q = _identity_q(len(points))
    else:
        Q = _fast_quaternions(quats)
        if Q is None:
            return None
    P.setflags(write=False)
    return name, doc.seq, State(t=doc.t, P=P, Q=Q, names=(eff_name, *objects), C=doc.C, D=doc.D)


_GOOD_NAMES: set[str] = set()   # robot names check_name accepted (the same few on every sample)


def _fast_quaternions(quats: list[list[float] | None]) -> np.ndarray | None:
    """``(n_points, 4)`` unit quaternions (identity where a point has none), renormalized; None if unsure."""
    Q = np.array([_IDENTITY if q is None else q for q in quats])
    norm = np.sqrt(np.einsum("ij,ij->i", Q, Q))
    if not np.all(np.abs(norm - 1.0) <= QUATERNION_TOLERANCE):
        return None
    Q /= norm[:, None]
    Q.setflags(write=False)
    return Q


@dataclass(frozen=True)
class StatusMessage:
    """Driver health on ``pft/robots/{robot}/status``: ``{"v":1,"robot","source","t","ok","detail":{...}}``."""

    robot: str
    source: str
    t: float
    ok: bool
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "robot": self.robot, "source": self.source, "t": float(self.t),
                      "ok": bool(self.ok), "detail": dict(self.detail)})

    @classmethod
    def from_json(cls, data: Any) -> "StatusMessage":
        doc = loads(data, "status")
        return cls(check_name(_str(doc, "robot", "status"), "status.robot"), _str(doc, "source", "status"),
                   _float(doc, "t", "status"), _bool(doc, "ok", "status"), _obj(doc, "detail", "status", {}))


EPISODE_COMMANDS = ("start", "stop", "reset")


@dataclass(frozen=True)
class EpisodeMessage:
    """``{"v":1,"robot":"wam1","command":"start"|"stop"|"reset","t":0.0}`` on ``pft/robots/{robot}/episode``.

    ``robot`` may be left out (taken from the key); ``t`` is optional (0).
    """

    robot: str
    command: str
    t: float = 0.0

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "robot": self.robot, "command": self.command, "t": float(self.t)})

    @classmethod
    def from_json(cls, data: Any, *, robot: str | None = None) -> "EpisodeMessage":
        doc = loads(data, "episode")
        name = check_name(doc.get("robot", robot), "episode.robot")
        command = _str(doc, "command", "episode")
        if command not in EPISODE_COMMANDS:
            raise PayloadError(f"episode.command: expected one of {list(EPISODE_COMMANDS)}, got {command!r}")
        return cls(name, command, _float(doc, "t", "episode", 0.0))


@dataclass(frozen=True, eq=False)
class LikelihoodsMessage:
    """Recognition output for one state sample on ``pft/robots/{robot}/likelihoods``.

    JSON::

        {"v": 1, "robot": "wam1", "episode": 3, "seq": 17, "t": 12.345,
         "loglik": {"pour": -12.1, "stir": -40.2, "unknown": -30.0},   # null = -inf
         "best": "pour", "progress": {"pour": 0.42, "stir": 0.1},     # n*/N in [0, 1]
         "matched": {"pour": 21, "stir": 5}, "latency_s": 0.0004}

    ``seq`` and ``t`` echo the state sample, ``latency_s`` is the time the
    recognizer spent from receiving that sample to publishing this message.
    """

    robot: str
    episode: int
    seq: int
    t: float
    loglik: Mapping[str, float]
    best: str
    progress: Mapping[str, float]
    matched: Mapping[str, int]
    latency_s: float

    def to_json(self) -> bytes:
        return likelihoods_json(self.robot, self.episode, self.seq, self.t, self.loglik, self.best, self.progress,
                                self.matched, self.latency_s)

    @classmethod
    def from_json(cls, data: Any) -> "LikelihoodsMessage":
        w = "likelihoods"
        doc = loads(data, w)
        return cls(check_name(_str(doc, "robot", w), f"{w}.robot"), _int(doc, "episode", w), _int(doc, "seq", w),
                   _float(doc, "t", w), _numbers_by_name(_get(doc, "loglik", w), f"{w}.loglik", allow_null=True),
                   _str(doc, "best", w), _numbers_by_name(_get(doc, "progress", w), f"{w}.progress"),
                   _numbers_by_name(_get(doc, "matched", w), f"{w}.matched", integer=True),
                   _float(doc, "latency_s", w))


def likelihoods_json(robot: str, episode: int, seq: int, t: float, loglik: Mapping[str, float], best: str,
                     progress: Mapping[str, float], matched: Mapping[str, int], latency_s: float) -> bytes:
    """The :class:`LikelihoodsMessage` payload without the message object (the recognizer's per-sample path).

    msgspec writes every non-finite float as ``null``: exactly the protocol's ``-inf`` in ``loglik``;
    the other fields are finite by construction (validated ``t``, ``progress`` in 0..1, a measured latency).
    """
    return _ENCODE({"v": VERSION, "robot": robot, "episode": episode, "seq": seq, "t": t, "loglik": loglik,
                    "best": best, "progress": progress, "matched": matched, "latency_s": latency_s})


def _numpy_to_list(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


_ENCODE = msgspec.json.Encoder(enc_hook=_numpy_to_list).encode


class LikelihoodsEncoder:
    """Likelihoods payloads of one label order, straight from a recognizer's arrays (no per-label dicts).

    Parameters
    ----------
    labels : the recognizer's labels, in the order of its arrays
    """

    def __init__(self, labels: tuple[str, ...] | list[str]) -> None:
        self.labels = tuple(labels)
        self._loglik_keys = (*self.labels, UNKNOWN)

    def encode(self, robot: str, episode: int, seq: int, t: float, ll: np.ndarray, unknown: float, best: str,
               n_star: np.ndarray, lengths: np.ndarray, latency_s: float) -> bytes:
        """Payload of ``ll (n_labels,)`` log likelihoods, matched steps ``n_star (n_labels,)`` of tubes of
        ``lengths (n_labels,)`` steps (progress = (n* + 1) / length)."""
        labels = self.labels
        matched = n_star.tolist()
        # in Python: numpy's per-call overhead on ten numbers costs more than the arithmetic
        progress = [(m + 1) / n for m, n in zip(matched, lengths.tolist())]
        return likelihoods_json(robot, episode, seq, t, dict(zip(self._loglik_keys, [*ll.tolist(), unknown])), best,
                                dict(zip(labels, progress)), dict(zip(labels, matched)), latency_s)


@dataclass(frozen=True, eq=False)
class TubesMessage:
    """The tubes of an episode on ``pft/robots/{robot}/tubes``.

    JSON ``{"v":1,"robot","episode","environment":{state sample},
    "tubes":{label: {"npz_b64": base64 of np.savez(**FlowTube.to_arrays())}}}``.
    """

    robot: str
    episode: int
    tubes: Mapping[str, FlowTube]
    environment: State

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "robot": self.robot, "episode": int(self.episode),
                      "environment": sample_to_dict(self.environment),
                      "tubes": {label: tube_to_json(t) for label, t in self.tubes.items()}})

    @classmethod
    def from_json(cls, data: Any) -> "TubesMessage":
        w = "tubes"
        doc = loads(data, w)
        env, _ = _wrap(parse_sample, _get(doc, "environment", w), f"{w}.environment")
        tubes = {label: tube_from_json(t, f"{w}.tubes.{label}") for label, t in _obj(doc, "tubes", w).items()}
        return cls(check_name(_str(doc, "robot", w), f"{w}.robot"), _int(doc, "episode", w), tubes, env)


# -- library ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TaskMessage:
    """A library entry on ``pft/library/tasks/{label}`` (reply to a get, or a put to store it).

    JSON ``{"v":1,"label","n_demos","subtasks":[...],"relevant":[...],"features":"table text",
    "revision":int,"updated":unix seconds,"entry_npz_b64": base64 of TaskEntry.to_bytes()}``.
    ``entry_npz_b64`` is left out of summaries (a get with parameter ``summary``).
    A put may carry ``"demos": [demo documents]`` (see :class:`DemosMessage`) to store with it.
    """

    label: str
    entry: bytes | None
    n_demos: int = 0
    subtasks: tuple[str, ...] = ()
    relevant: tuple[str, ...] = ()
    features: str = ""
    revision: int = 0
    updated: float = 0.0
    demos: tuple[dict, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        doc = {"v": VERSION, "label": self.label, "n_demos": self.n_demos, "subtasks": list(self.subtasks),
               "relevant": list(self.relevant), "features": self.features, "revision": self.revision,
               "updated": self.updated}
        if self.entry is not None:
            doc["entry_npz_b64"] = base64.b64encode(self.entry).decode("ascii")
        if self.demos:
            doc["demos"] = list(self.demos)
        return doc

    def to_json(self) -> bytes:
        return dumps(self.to_dict())

    @classmethod
    def from_json(cls, data: Any) -> "TaskMessage":
        w = "task"
        doc = loads(data, w)
        label = check_name(_str(doc, "label", w), f"{w}.label")
        entry = decode_b64(doc["entry_npz_b64"], f"{w}.entry_npz_b64") if "entry_npz_b64" in doc else None
        demos = doc.get("demos", [])
        if not isinstance(demos, list) or not all(isinstance(d, dict) for d in demos):
            raise PayloadError(f"{w}.demos: expected a list of demonstration objects")
        return cls(label, entry, _int(doc, "n_demos", w, 0), tuple(_str_list(doc, "subtasks", w)),
                   tuple(_str_list(doc, "relevant", w)), _str(doc, "features", w, ""),
                   _int(doc, "revision", w, 0), _float(doc, "updated", w, 0.0), tuple(demos))


def _str_list(doc: Mapping[str, Any], key: str, what: str) -> list[str]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise PayloadError(f"{what}.{key}: expected a list of strings")
    return value


@dataclass(frozen=True, eq=False)
class DemosMessage:
    """The stored demonstrations of a task, reply on ``pft/library/tasks/{label}/demos``.

    JSON ``{"v":1,"label","demos":[demo document, ...]}``; a demo document is the
    recording format's header fields plus ``"samples"`` (see :mod:`pft.recording`).
    """

    label: str
    demos: tuple[dict, ...]

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "label": self.label, "demos": list(self.demos)})

    @classmethod
    def from_json(cls, data: Any) -> "DemosMessage":
        doc = loads(data, "demos")
        demos = _get(doc, "demos", "demos")
        if not isinstance(demos, list):
            raise PayloadError("demos.demos: expected a list of demonstration objects")
        return cls(check_name(_str(doc, "label", "demos"), "demos.label"), tuple(demos))

    def trajectories(self) -> list[Trajectory]:
        return decode_demos(self.demos, "demos.demos")


def encode_demos(trajs: list[Trajectory], label: str | None = None) -> list[dict]:
    """Demonstrations as documents of the recording format (header fields + ``samples``)."""
    return [demo_to_dict(t, label=label) for t in trajs]


def decode_demos(docs: Any, what: str) -> list[Trajectory]:
    if not isinstance(docs, (list, tuple)) or not docs:
        raise PayloadError(f"{what}: expected a non-empty list of demonstrations")
    return [_wrap(demo_from_dict, d, f"{what}[{i}]")[0] for i, d in enumerate(docs)]


@dataclass(frozen=True)
class ChangeNotice:
    """Published on ``pft/library/changed`` after every committed write.

    ``{"v":1,"label":"pour","action":"put"|"delete","revision":12}``; ``revision``
    is the library's write counter (strictly increasing).
    """

    label: str
    action: str
    revision: int

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "label": self.label, "action": self.action, "revision": self.revision})

    @classmethod
    def from_json(cls, data: Any) -> "ChangeNotice":
        doc = loads(data, "changed")
        action = _str(doc, "action", "changed")
        if action not in ("put", "delete"):
            raise PayloadError(f"changed.action: expected 'put' or 'delete', got {action!r}")
        return cls(_str(doc, "label", "changed"), action, _int(doc, "revision", "changed"))


@dataclass(frozen=True)
class Ack:
    """Reply to a write query: ``{"v":1,"ok":true,"label","revision"}`` or ``{"v":1,"ok":false,"error"}``."""

    ok: bool
    label: str = ""
    revision: int = 0
    error: str = ""

    def to_json(self) -> bytes:
        doc: dict[str, Any] = {"v": VERSION, "ok": self.ok, "label": self.label, "revision": self.revision}
        if self.error:
            doc["error"] = self.error
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "Ack":
        doc = loads(data, "ack")
        return cls(_bool(doc, "ok", "ack"), _str(doc, "label", "ack", ""), _int(doc, "revision", "ack", 0),
                   _str(doc, "error", "ack", ""))


# -- learner -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LearnRequest:
    """Query payload on ``pft/learn/activity``.

    JSON ``{"v":1,"label":"pour","demos":[demo document, ...],"n_envs":100,"seed":0,
    "request":"abc123","append":false}``; ``n_envs``, ``seed``, ``request`` and
    ``append`` are optional. With ``request`` set the learner publishes
    :class:`ProgressMessage` on ``pft/learn/progress/{request}``; with
    ``append`` it learns the stored demonstrations of the label together with these.
    """

    label: str
    demos: tuple[Trajectory, ...]
    n_envs: int = 100
    seed: int | None = None
    request: str | None = None
    append: bool = False

    def to_json(self) -> bytes:
        doc = _learn_doc(self)
        if self.append:
            doc["append"] = True
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "LearnRequest":
        w = "learn"
        doc = loads(data, w)
        label, demos, n_envs, seed, request = _learn_fields(doc, w)
        append = doc.get("append", False)
        if not isinstance(append, bool):
            raise PayloadError(f"{w}.append: expected true or false, got {type(append).__name__}")
        return cls(label, demos, n_envs, seed, request, append)


def _learn_doc(request: "LearnRequest | LearnPlanRequest") -> dict[str, Any]:
    """The fields every learn request has: ``label``, ``demos``, ``n_envs`` and, when set, ``seed``, ``request``."""
    doc: dict[str, Any] = {"v": VERSION, "label": request.label,
                           "demos": encode_demos(list(request.demos), request.label), "n_envs": request.n_envs}
    for key in ("seed", "request"):
        if getattr(request, key) is not None:
            doc[key] = getattr(request, key)
    return doc


def _learn_fields(doc: Mapping[str, Any], w: str) -> tuple[str, tuple[Trajectory, ...], int, int | None, str | None]:
    """``(label, demos, n_envs, seed, request)`` of a learn request, each validated."""
    label = check_name(_str(doc, "label", w), f"{w}.label")
    demos = decode_demos(_get(doc, "demos", w), f"{w}.demos")
    seed = None if doc.get("seed") is None else _int(doc, "seed", w)
    request = None if doc.get("request") is None else check_name(doc["request"], f"{w}.request")
    return label, tuple(demos), _int(doc, "n_envs", w, 100, minimum=1), seed, request


@dataclass(frozen=True)
class LearnReply:
    """Reply of the learner: ``{"v":1,"ok":true,"label","n_demos","relevant":[...],"features":"table",
    "revision","elapsed_s"}`` or ``{"v":1,"ok":false,"label","error"}``."""

    ok: bool
    label: str
    n_demos: int = 0
    relevant: tuple[str, ...] = ()
    features: str = ""
    revision: int = 0
    elapsed_s: float = 0.0
    error: str = ""

    def to_json(self) -> bytes:
        doc: dict[str, Any] = {"v": VERSION, "ok": self.ok, "label": self.label, "n_demos": self.n_demos,
                               "relevant": list(self.relevant), "features": self.features,
                               "revision": self.revision, "elapsed_s": self.elapsed_s}
        if self.error:
            doc["error"] = self.error
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "LearnReply":
        w = "learned"
        doc = loads(data, w)
        return cls(_bool(doc, "ok", w), _str(doc, "label", w, ""), _int(doc, "n_demos", w, 0),
                   tuple(_str_list(doc, "relevant", w)), _str(doc, "features", w, ""),
                   _int(doc, "revision", w, 0), _float(doc, "elapsed_s", w, 0.0), _str(doc, "error", w, ""))


@dataclass(frozen=True)
class ProgressMessage:
    """``{"v":1,"request","label","done","total","stage"}`` on ``pft/learn/progress/{request}``."""

    request: str
    label: str
    done: int
    total: int
    stage: str = "learn"

    def to_json(self) -> bytes:
        return dumps({"v": VERSION, "request": self.request, "label": self.label, "done": self.done,
                      "total": self.total, "stage": self.stage})

    @classmethod
    def from_json(cls, data: Any) -> "ProgressMessage":
        w = "progress"
        doc = loads(data, w)
        return cls(_str(doc, "request", w), _str(doc, "label", w), _int(doc, "done", w), _int(doc, "total", w),
                   _str(doc, "stage", w, "learn"))


# -- plan learner ----------------------------------------------------------------------------
PLAN_STATUSES = ("keyframed", "accepted", "validated", "corrected", "pending")


def _index_list(value: Any, what: str, n: int) -> list[int]:
    """Trial indexes ``0 .. n − 1``, each at most once."""
    if not isinstance(value, list):
        raise PayloadError(f"{what}: expected a list of trial indexes, got {type(value).__name__}")
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < n:
            raise PayloadError(f"{what}: {x!r} is not a trial index (0..{n - 1})")
    if len(set(value)) != len(value):
        raise PayloadError(f"{what}: a trial is listed twice in {value}")
    return value


def _int_list(value: Any, what: str) -> list[int]:
    if not isinstance(value, list) or any(isinstance(x, bool) or not isinstance(x, int) for x in value):
        raise PayloadError(f"{what}: expected a list of integers")
    return value


def _plan_corrections(doc: Mapping[str, Any], w: str, demos: Sequence[Trajectory]
                      ) -> tuple[dict[int, tuple[int, ...]], tuple[int, ...]]:
    """``keyframes`` (trial → keyframes) and ``accept`` (trials) of a plan request, checked against ``demos``:
    trials without keyframes of their own, keyframes inside the trial, as many as the keyframed trials have."""
    from pft.plan.keyframes import check_keyframes, keyframes_of   # pft.plan: only the learner needs it

    own = []
    for i, d in enumerate(demos):
        try:
            own.append(keyframes_of(d))
        except ValueError as exc:
            raise PayloadError(f"{w}.demos[{i}].D.key: {exc}") from None
    counts = {len(k) for k in own if k.size}
    raw = _obj(doc, "keyframes", w, {})
    keyframes: dict[int, tuple[int, ...]] = {}
    for key, value in raw.items():
        what = f"{w}.keyframes.{key}"
        if not (key.isascii() and key.isdigit()) or int(key) >= len(demos):
            raise PayloadError(f"{what}: {key!r} is not a trial index (0..{len(demos) - 1})")
        j = int(key)
        if own[j].size:
            raise PayloadError(f"{what}: trial {j} carries keyframes of its own (D['key'])")
        k = _wrap(check_keyframes, _int_list(value, what), demos[j].n_steps, what)
        if len(counts) == 1 and len(k) not in counts:
            raise PayloadError(f"{what}: expected {min(counts)} keyframes (as the keyframed trials), got {len(k)}")
        keyframes[j] = tuple(int(x) for x in k)
    accept = _index_list(doc.get("accept", []), f"{w}.accept", len(demos))
    for j in accept:
        if own[j].size:
            raise PayloadError(f"{w}.accept: trial {j} carries keyframes of its own (D['key'])")
        if j in keyframes:
            raise PayloadError(f"{w}.accept: trial {j} is in keyframes too; give one or the other")
    return keyframes, tuple(accept)


@dataclass(frozen=True, eq=False)
class LearnPlanRequest:
    """Query payload on ``pft/learn/plan``: learn plan ``label`` from its trials (thesis Alg. 6.1).

    JSON::

        {"v": 1, "label": "box_x_bin", "demos": [demo document, ...], "n_envs": 100, "seed": 0,
         "request": "abc123", "threshold": 0.5, "keyframes": {"5": [38, 74, 113]}, "accept": [6]}

    ``demos`` are demo documents as in :class:`LearnRequest`; the keyframed trials
    carry the discrete channel ``key`` (1 at each keyframe, 0 elsewhere), at least one
    of them. Optional: ``n_envs`` (100, environments the new activities are pre-learned
    in), ``seed`` (drawn by the learner when missing and sent back in the reply),
    ``request`` (progress on ``pft/learn/progress/{request}``), ``threshold``
    (confidence γ at or above which an auto-segmentation is accepted; default
    pft's, 0.5) and the corrections of trials a previous reply listed as pending:
    ``keyframes`` maps a trial index to the keyframes the caller vouches for
    (typed in, or a proposal it accepts), ``accept`` lists trials whose proposal
    in this request is accepted as it comes. Both are applied where a trial's
    segmentation falls below the threshold; re-sent with the reply's ``seed``,
    that is every pending trial of that reply.
    """

    label: str
    demos: tuple[Trajectory, ...]
    n_envs: int = 100
    seed: int | None = None
    request: str | None = None
    threshold: float | None = None
    keyframes: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    accept: tuple[int, ...] = ()

    def to_json(self) -> bytes:
        doc = _learn_doc(self)
        if self.threshold is not None:
            doc["threshold"] = self.threshold
        if self.keyframes:
            doc["keyframes"] = {str(j): [int(x) for x in k] for j, k in sorted(self.keyframes.items())}
        if self.accept:
            doc["accept"] = [int(j) for j in self.accept]
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "LearnPlanRequest":
        w = "learn_plan"
        doc = loads(data, w)
        label, demos, n_envs, seed, request = _learn_fields(doc, w)
        threshold = None if doc.get("threshold") is None else _float(doc, "threshold", w)
        if threshold is not None and not 0.0 <= threshold <= 1.0:
            raise PayloadError(f"{w}.threshold: expected a confidence in [0, 1], got {threshold}")
        keyframes, accept = _plan_corrections(doc, w, demos)
        return cls(label, demos, n_envs, seed, request, threshold, keyframes, accept)


@dataclass(frozen=True)
class PlanTrialMessage:
    """How one trial of a plan was segmented: ``{"trial","keyframes":[...],"confidence","status","method"}``.

    ``status`` is ``keyframed`` (given), ``accepted`` (γ at or above the threshold),
    ``validated`` (accepted by the caller), ``corrected`` (keyframes from the caller) or
    ``pending`` (below the threshold, not validated: ``keyframes`` are the proposal).
    """

    trial: int
    keyframes: tuple[int, ...]
    confidence: float
    status: str
    method: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"trial": self.trial, "keyframes": list(self.keyframes), "confidence": self.confidence,
                "status": self.status, "method": self.method}

    @classmethod
    def from_dict(cls, doc: Any, what: str) -> "PlanTrialMessage":
        if not isinstance(doc, dict):
            raise PayloadError(f"{what}: expected an object, got {type(doc).__name__}")
        status = _str(doc, "status", what)
        if status not in PLAN_STATUSES:
            raise PayloadError(f"{what}.status: expected one of {list(PLAN_STATUSES)}, got {status!r}")
        confidence = _float(doc, "confidence", what)
        if not 0.0 <= confidence <= 1.0:
            raise PayloadError(f"{what}.confidence: expected a value in [0, 1], got {confidence}")
        return cls(_int(doc, "trial", what), tuple(_int_list(_get(doc, "keyframes", what), f"{what}.keyframes")),
                   confidence, status, _str(doc, "method", what, ""))


@dataclass(frozen=True, eq=False)
class LearnPlanReply:
    """Reply of the learner on ``pft/learn/plan``.

    JSON::

        {"v": 1, "ok": true, "label": "box_x_bin", "stored": true,
         "voted": ["reach_box", "unknown", "box_to_bin", "unknown"],
         "sequence": ["reach_box", "box_x_bin.2", "box_to_bin", "box_x_bin.4"],
         "new_activities": ["box_x_bin.2", "box_x_bin.4"],
         "votes": {"labels": ["reach_box", "box_to_bin", "unknown"], "fractions": [[0.9, 0.0, 0.1], ...]},
         "trials": [{"trial": 0, "keyframes": [36, 74, 126], "confidence": 1.0, "status": "keyframed",
                     "method": ""}, ...],
         "pending": [], "seed": 0, "revision": 17, "elapsed_s": 0.4}

    or ``{"v":1,"ok":false,"label","error"}``. ``voted`` is the vote of the keyframed
    trials (``unknown`` where no known activity fits), ``sequence`` the plan's
    subtasks with the new activities' labels, ``votes.fractions`` the vote (one row
    per segment, one column per label). ``pending`` lists the trials below the
    threshold that nobody validated; while there are any, ``stored`` is false and
    nothing was written. ``revision`` is the library's after the plan was stored.
    """

    ok: bool
    label: str
    stored: bool = False
    voted: tuple[str, ...] = ()
    sequence: tuple[str, ...] = ()
    new_activities: tuple[str, ...] = ()
    vote_labels: tuple[str, ...] = ()
    vote_fractions: tuple[tuple[float, ...], ...] = ()
    trials: tuple[PlanTrialMessage, ...] = ()
    seed: int | None = None
    revision: int = 0
    elapsed_s: float = 0.0
    error: str = ""

    @property
    def pending(self) -> list[int]:
        """The trials that need validation."""
        return [t.trial for t in self.trials if t.status == "pending"]

    def to_json(self) -> bytes:
        doc: dict[str, Any] = {
            "v": VERSION, "ok": self.ok, "label": self.label, "stored": self.stored, "voted": list(self.voted),
            "sequence": list(self.sequence), "new_activities": list(self.new_activities),
            "votes": {"labels": list(self.vote_labels), "fractions": [list(r) for r in self.vote_fractions]},
            "trials": [t.to_dict() for t in self.trials], "pending": self.pending, "revision": self.revision,
            "elapsed_s": self.elapsed_s}
        if self.seed is not None:
            doc["seed"] = self.seed
        if self.error:
            doc["error"] = self.error
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "LearnPlanReply":
        w = "learned_plan"
        doc = loads(data, w)
        votes = _obj(doc, "votes", w, {})
        labels = tuple(_str_list(votes, "labels", f"{w}.votes"))
        rows = votes.get("fractions", [])
        if not isinstance(rows, list) or not all(isinstance(r, list) and len(r) == len(labels) for r in rows):
            raise PayloadError(f"{w}.votes.fractions: expected one row of {len(labels)} numbers per segment")
        fractions = tuple(tuple(_wrap(finite_number, x, f"{w}.votes.fractions[{i}]") for x in r)
                          for i, r in enumerate(rows))
        trials = doc.get("trials", [])
        if not isinstance(trials, list):
            raise PayloadError(f"{w}.trials: expected a list of trial objects")
        stored = doc.get("stored", False)
        if not isinstance(stored, bool):
            raise PayloadError(f"{w}.stored: expected true or false, got {type(stored).__name__}")
        out = cls(_bool(doc, "ok", w), _str(doc, "label", w, ""), stored,
                  tuple(_str_list(doc, "voted", w)), tuple(_str_list(doc, "sequence", w)),
                  tuple(_str_list(doc, "new_activities", w)), labels, fractions,
                  tuple(PlanTrialMessage.from_dict(t, f"{w}.trials[{i}]") for i, t in enumerate(trials)),
                  None if doc.get("seed") is None else _int(doc, "seed", w), _int(doc, "revision", w, 0),
                  _float(doc, "elapsed_s", w, 0.0), _str(doc, "error", w, ""))
        if "pending" in doc and doc["pending"] != out.pending:
            raise PayloadError(f"{w}.pending: {doc['pending']!r} disagrees with the trials' status ({out.pending})")
        return out
