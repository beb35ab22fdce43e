"""Key expressions of every pft topic: the one module that builds key strings.

``pft/robots/{robot}/state``        driver → recognizer, viewer   (StateMessage)
``pft/robots/{robot}/status``       driver → anyone               (StatusMessage)
``pft/robots/{robot}/episode``      anyone → recognizer           (EpisodeMessage)
``pft/robots/{robot}/likelihoods``  recognizer → anyone           (LikelihoodsMessage)
``pft/robots/{robot}/tubes``        recognizer → viewer (+ query) (TubesMessage)
``pft/library/tasks/{label}``       library queryable + put       (TaskMessage)
``pft/library/tasks/{label}/demos`` library queryable             (DemosMessage)
``pft/library/write/{label}``       library queryable: acknowledged write of a TaskMessage → Reply
``pft/library/changed``             library → recognizers         (ChangeNotice)
``pft/learn/activity``              learner queryable             (LearnRequest → LearnReply)
``pft/learn/plan``                  learner queryable             (LearnPlanRequest → LearnPlanReply)
``pft/learn/calibrate``             learner queryable             (CalibrateRequest → CalibrateReply)
``pft/learn/progress/{request}``    learner → requester           (ProgressMessage)
``pft/alive/{service}/{id}``        liveliness tokens
``pft/stats/{service}/{id}``        queryable: counters of one service instance
``pft/supervisor/{id}``             queryable: the processes one ``pft up`` supervises (Supervision)
``pft/pool/{pool}/{id}``            liveliness tokens of the recognizers that share robots

ROS 2 topics as rmw_zenoh keys them (``<domain>/<topic>/<type>/<hash>``, ``@ros2_lv/...`` tokens) are built
in :mod:`drivers.ros2.rmw`, the one place that knows that format.

Builders take a name (checked: one key chunk, no ``/ * $ ? #``) or :data:`ANY`
(``*``) for a wildcard chunk, e.g. ``state_key(ANY)`` is ``pft/robots/*/state``.
"""

from __future__ import annotations

import functools
from typing import Any

from pft.codec import PayloadError

ANY = "*"
ROBOTS = "pft/robots"
TASKS = "pft/library/tasks"
WRITE = "pft/library/write"
LIBRARY_CHANGED = "pft/library/changed"
LEARN_ACTIVITY = "pft/learn/activity"
LEARN_PLAN = "pft/learn/plan"
LEARN_CALIBRATE = "pft/learn/calibrate"
PROGRESS = "pft/learn/progress"
ALIVE = "pft/alive"
STATS = "pft/stats"
SUPERVISOR = "pft/supervisor"
POOL = "pft/pool"

_FORBIDDEN = set("/*$?#")


def check_name(name: Any, what: str) -> str:
    """A robot, label, service or id usable as one key-expression chunk (no ``/ * $ ? #``)."""
    if not isinstance(name, str) or not name.strip():
        raise PayloadError(f"{what}: expected a non-empty string, got {name!r}")
    if not _FORBIDDEN.isdisjoint(name):
        bad = _FORBIDDEN & set(name)
        raise PayloadError(f"{what}: {name!r} contains {''.join(sorted(bad))!r}, not allowed in a key chunk")
    return name


def _chunk(name: str, what: str) -> str:
    return name if name == ANY else check_name(name, what)


def robot_key(robot: str, topic: str) -> str:
    """``pft/robots/{robot}/{topic}``; ``topic`` may be a chunk pattern (``$*e`` is state and episode)."""
    return f"{ROBOTS}/{_chunk(robot, 'robot')}/{topic}"


# every robot topic through robot_key, so each key gets its robot chunk checked the same way
state_key = functools.partial(robot_key, topic="state")
status_key = functools.partial(robot_key, topic="status")
episode_key = functools.partial(robot_key, topic="episode")
likelihoods_key = functools.partial(robot_key, topic="likelihoods")
tubes_key = functools.partial(robot_key, topic="tubes")
plan_key = functools.partial(robot_key, topic="plan")
offer_key = functools.partial(robot_key, topic="offer")
execute_key = functools.partial(robot_key, topic="execute")
cancel_key = functools.partial(robot_key, topic="cancel")
command_key = functools.partial(robot_key, topic="command")
execution_key = functools.partial(robot_key, topic="execution")


def robots_all() -> str:
    """Every topic of every robot."""
    return f"{ROBOTS}/**"


def sibling(state_expr: str, topic: str) -> str:
    """The ``topic`` keys of the robots a state key expression selects: ``pft/robots/*/state`` → ``.../*/{topic}``."""
    head, sep, tail = str(state_expr).rpartition("/")
    if not sep or tail != "state" or not head.startswith(ROBOTS + "/"):
        raise PayloadError(f"robots: {state_expr!r} is not a {ROBOTS}/{{robot}}/state key expression")
    return f"{head}/{topic}"


def task_key(label: str) -> str:
    return f"{TASKS}/{_chunk(label, 'label')}"


def tasks_all() -> str:
    """Every entry and demos key of the library."""
    return f"{TASKS}/**"


def demos_key(label: str) -> str:
    return f"{TASKS}/{_chunk(label, 'label')}/demos"


def write_key(label: str) -> str:
    """Where acknowledged writes go (a key of its own so access control can allow it to the learner only)."""
    return f"{WRITE}/{_chunk(label, 'label')}"


def progress_key(request: str) -> str:
    return f"{PROGRESS}/{_chunk(request, 'request')}"


def alive_key(service: str, id: str) -> str:
    return f"{ALIVE}/{_chunk(service, 'service')}/{_chunk(id, 'id')}"


def alive_all() -> str:
    return f"{ALIVE}/**"


def stats_key(service: str, id: str) -> str:
    return f"{STATS}/{_chunk(service, 'service')}/{_chunk(id, 'id')}"


def stats_all() -> str:
    return f"{STATS}/**"


def supervisor_key(id: str) -> str:
    return f"{SUPERVISOR}/{_chunk(id, 'id')}"


def pool_key(pool: str, id: str) -> str:
    """The liveliness token of recognizer ``id`` in ``pool`` (:mod:`services.assignment` divides robots over them)."""
    return f"{POOL}/{_chunk(pool, 'pool')}/{_chunk(id, 'id')}"


def pool_from_key(key: Any) -> str:
    """The ``{id}`` of a ``pft/pool/{pool}/{id}`` token key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[:2] != POOL.split("/"):
        raise PayloadError(f"key: {key!r} is not {POOL}/{{pool}}/{{id}}")
    return check_name(parts[3], "id")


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
    if len(parts) == 4 and parts[:3] == WRITE.split("/"):
        return check_name(parts[3], "label"), "write"
    if len(parts) == 4 and parts[:3] == TASKS.split("/"):
        return check_name(parts[3], "label"), "entry"
    if len(parts) == 5 and parts[:3] == TASKS.split("/") and parts[4] == "demos":
        return check_name(parts[3], "label"), "demos"
    raise PayloadError(f"key: {key!r} is not {TASKS}/{{label}} or {TASKS}/{{label}}/demos")


def alive_from_key(key: Any) -> tuple[str, str]:
    """``(service, id)`` of a ``pft/alive/{service}/{id}`` token key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[:2] != ALIVE.split("/"):
        raise PayloadError(f"key: {key!r} is not {ALIVE}/{{service}}/{{id}}")
    return parts[2], parts[3]
