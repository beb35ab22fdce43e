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
``pft/learn/activity``, ``pft/learn/plan``  learner queryables    :class:`LearnRequest` → :class:`LearnReply`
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
from itertools import chain
from typing import Any, Mapping

import numpy as np
import orjson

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
        doc = orjson.loads(data)  # ~5x faster than json.loads on a state sample
    except orjson.JSONDecodeError:
        # orjson is strict JSON; the stdlib also reads NaN/Infinity (what Python clients write by default),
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

    The recognizer calls this for every sample. A well-formed sample is validated by
    :func:`_fast_state` (whole-point type checks and one numpy finiteness/norm check instead of
    per-number Python loops); anything it does not accept goes through the field-by-field
    :meth:`StateMessage.from_dict`, which either raises the :class:`PayloadError` naming the field
    or accepts the few valid corner cases the fast path leaves to it (e.g. ``"D": {"grip": 1.0}``).
    """
    doc = loads(data, "state")
    try:
        fast = _fast_state(doc, robot)
        if fast is not None:
            return fast
        msg = StateMessage.from_dict(doc, robot=robot)
    except OverflowError as exc:  # an integer beyond any float, e.g. "t": 1e400 written as digits
        raise PayloadError(f"state: number out of range ({exc})") from None
    return msg.robot, msg.seq, msg.to_state()


_NUMBER = frozenset((float, int))   # exact types: bool is an int subclass but not a number here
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


_MAX_EXACT = 2 ** 53   # integers beyond this are not exact as floats (the slow path rejects them)


def _fast_state(doc: dict[str, Any], robot: str | None) -> tuple[str, int, State] | None:
    """The checks of :func:`pft.recording.parse_sample` on whole points at once; None = not sure, ask
    the field-by-field path. It never accepts what that path rejects (``tests/test_schema.py`` compares
    the two on mutated payloads)."""
    name = doc.get("robot", robot)
    seq = doc.get("seq", 0)
    t = doc.get("t")
    eff = doc.get("effector")
    objects = doc.get("objects") or {}
    if (type(name) is not str or type(seq) is not int or seq < 0 or type(t) not in _NUMBER
            or not math.isfinite(t) or type(eff) is not dict or type(objects) is not dict):
        return None
    check_name(name, "state.robot")
    eff_name = eff.get("name", "effector")
    if type(eff_name) is not str or not eff_name or eff_name in objects:
        return None
    points = [eff, *objects.values()]
    rows, quats = [], []
    for point in points:
        if type(point) is not dict:
            return None
        rows.append(point.get("p"))
        q = point.get("q")
        if q is not None:
            quats.append(q)
    n_dims = len(rows[0]) if type(rows[0]) is list else 0
    if n_dims not in (2, 3) or any(type(r) is not list or len(r) != n_dims for r in rows):
        return None
    if not _NUMBER.issuperset(map(type, chain.from_iterable(rows))):
        return None
    try:
        if not math.isfinite(math.fsum(chain.from_iterable(rows))):
            return None
    except OverflowError:  # finite values whose sum overflows: the field-by-field path decides
        return None
    P = np.array(rows, dtype=float)
    if quats:
        Q = _fast_quaternions(points, quats)
        if Q is None:
            return None
    else:
        Q = _identity_q(len(points))
    C, D = doc.get("C"), doc.get("D")
    C = {} if C is None else C
    D = {} if D is None else D
    if (type(C) is not dict or type(D) is not dict or not _NUMBER.issuperset(map(type, C.values()))
            or not all(type(x) is int and -_MAX_EXACT <= x <= _MAX_EXACT for x in D.values())):
        return None   # (a huge integer is an error of the field-by-field path: "number out of range")
    C = {k: float(x) for k, x in C.items()}
    if not math.isfinite(sum(C.values())):
        return None
    P.setflags(write=False)
    return name, seq, State(t=float(t), P=P, Q=Q, names=(eff_name, *objects), C=C, D=dict(D))


def _fast_quaternions(points: list[dict], quats: list[Any]) -> np.ndarray | None:
    """``(n_points, 4)`` unit quaternions (identity where a point has none), renormalized; None if unsure."""
    if any(type(q) is not list or len(q) != 4 for q in quats) or not _NUMBER.issuperset(
            map(type, chain.from_iterable(quats))):
        return None
    Q = np.array([p.get("q") or _IDENTITY for p in points], dtype=float)
    norm = np.sqrt(np.einsum("ij,ij->i", Q, Q))
    if not np.all(np.abs(norm - 1.0) <= QUATERNION_TOLERANCE):   # NaN/inf fail this too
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

    orjson writes every non-finite float as ``null``: exactly the protocol's ``-inf`` in ``loglik``;
    the other fields are finite by construction (validated ``t``, ``progress`` in 0..1, a measured latency).
    """
    return orjson.dumps({"v": VERSION, "robot": robot, "episode": episode, "seq": seq, "t": t, "loglik": loglik,
                         "best": best, "progress": progress, "matched": matched, "latency_s": latency_s},
                        option=orjson.OPT_SERIALIZE_NUMPY)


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
        return likelihoods_json(robot, episode, seq, t, dict(zip(self._loglik_keys, [*ll.tolist(), unknown])), best,
                                dict(zip(labels, ((n_star + 1) / lengths).tolist())),
                                dict(zip(labels, n_star.tolist())), latency_s)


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
        doc: dict[str, Any] = {"v": VERSION, "label": self.label, "demos": encode_demos(list(self.demos), self.label),
                               "n_envs": self.n_envs}
        if self.seed is not None:
            doc["seed"] = self.seed
        if self.request is not None:
            doc["request"] = self.request
        if self.append:
            doc["append"] = True
        return dumps(doc)

    @classmethod
    def from_json(cls, data: Any) -> "LearnRequest":
        w = "learn"
        doc = loads(data, w)
        label = check_name(_str(doc, "label", w), f"{w}.label")
        demos = decode_demos(_get(doc, "demos", w), f"{w}.demos")
        seed = doc.get("seed")
        if seed is not None:
            seed = _int(doc, "seed", w)
        request = doc.get("request")
        if request is not None:
            request = check_name(request, f"{w}.request")
        append = doc.get("append", False)
        if not isinstance(append, bool):
            raise PayloadError(f"{w}.append: expected true or false, got {type(append).__name__}")
        return cls(label, tuple(demos), _int(doc, "n_envs", w, 100, minimum=1), seed, request, append)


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
