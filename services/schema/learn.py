"""Payloads of the learner: ``pft/learn/activity``, ``pft/learn/plan``, ``pft/learn/progress/{request}``."""

from __future__ import annotations

import functools
from typing import Annotated, Any, ClassVar

import msgspec

from pft import Trajectory
from pft.recording import demo_from_dict

from .base import Chunk, Count, Message, encode_demos

Envs = Annotated[int, msgspec.Meta(ge=1)]


Documents = Annotated[tuple[dict[str, Any], ...], msgspec.Meta(description="demo documents (pft.recording)")]


def _trajectories(documents: tuple[dict[str, Any], ...]) -> tuple[Trajectory, ...]:
    """The demonstrations of a learn request; errors name ``.demos[i]`` and the field."""
    if not documents:
        raise ValueError(".demos: expected a non-empty list of demonstrations")
    return tuple(demo_from_dict(d, f".demos[{i}]")[0] for i, d in enumerate(documents))


class LearnRequest(Message, frozen=True, omit_defaults=True, dict=True):
    """Query payload on ``pft/learn/activity``.

    JSON ``{"v":1,"label":"pour","demos":[demo document, ...],"n_envs":100,"seed":0,
    "request":"abc123","append":false}``; ``n_envs``, ``seed``, ``request`` and
    ``append`` are optional. With ``request`` set the learner publishes
    :class:`ProgressMessage` on ``pft/learn/progress/{request}``; with
    ``append`` it learns the stored demonstrations of the label together with these.
    """

    what: ClassVar[str] = "learn"
    label: Chunk
    documents: Documents = msgspec.field(name="demos")
    n_envs: Envs = 100
    seed: Count | None = None
    request: Chunk | None = None
    append: bool = False

    def __post_init__(self) -> None:
        self.demos   # noqa: B018 -- decoding them is the check

    @classmethod
    def of(cls, label: str, demos: tuple[Trajectory, ...] | list[Trajectory], **options: Any) -> "LearnRequest":
        """The request to learn ``label`` from ``demos``; ``options`` are the optional fields."""
        return cls(label, tuple(encode_demos(list(demos), label)), **options)

    @functools.cached_property
    def demos(self) -> tuple[Trajectory, ...]:
        return _trajectories(self.documents)


class LearnReply(Message, frozen=True, omit_defaults=True):
    """Reply of the learner: ``{"v":1,"ok":true,"label","n_demos","relevant":[...],"features":"table",
    "revision","elapsed_s"}`` or ``{"v":1,"ok":false,"label","error"}``."""

    what: ClassVar[str] = "learned"
    ok: bool
    label: str = ""
    n_demos: Count = 0
    relevant: tuple[str, ...] = ()
    features: str = ""
    revision: Count = 0
    elapsed_s: float = 0.0
    error: str = ""


class ProgressMessage(Message, frozen=True):
    """``{"v":1,"request","label","done","total","stage"}`` on ``pft/learn/progress/{request}``."""

    what: ClassVar[str] = "progress"
    request: str
    label: str
    done: Count
    total: Count
    stage: str = "learn"


# -- plan learner ----------------------------------------------------------------------------
PLAN_STATUSES = ("keyframed", "accepted", "validated", "corrected", "pending")


def _own_keyframes(demos: tuple[Trajectory, ...]) -> list:
    """The keyframes each trial carries (``D['key']``), empty where none."""
    from pft.plan.keyframes import keyframes_of   # pft.plan: only the learner needs it

    own = []
    for i, d in enumerate(demos):
        try:
            own.append(keyframes_of(d))
        except ValueError as exc:
            raise ValueError(f".demos[{i}].D.key: {exc}") from None
    return own


def _check_keyframes(keyframes: dict[int, tuple[int, ...]], demos: tuple[Trajectory, ...], own: list) -> None:
    """Corrections only for trials without keyframes of their own, inside the trial, as many as the keyframed."""
    from pft.plan.keyframes import check_keyframes

    counts = {len(k) for k in own if k.size}
    for j, k in keyframes.items():
        what = f".keyframes.{j}"
        if not 0 <= j < len(demos):
            raise ValueError(f"{what}: '{j}' is not a trial index (0..{len(demos) - 1})")
        if own[j].size:
            raise ValueError(f"{what}: trial {j} carries keyframes of its own (D['key'])")
        checked = check_keyframes(list(k), demos[j].n_steps, what)   # its messages start with `what`
        if len(counts) == 1 and len(checked) not in counts:
            raise ValueError(f"{what}: expected {min(counts)} keyframes (as the keyframed trials), got {len(checked)}")


def _check_accept(accept: tuple[int, ...], keyframes: dict[int, tuple[int, ...]], n: int, own: list) -> None:
    for j in accept:
        if not 0 <= j < n:
            raise ValueError(f".accept: {j!r} is not a trial index (0..{n - 1})")
        if own[j].size:
            raise ValueError(f".accept: trial {j} carries keyframes of its own (D['key'])")
        if j in keyframes:
            raise ValueError(f".accept: trial {j} is in keyframes too; give one or the other")
    if len(set(accept)) != len(accept):
        raise ValueError(f".accept: a trial is listed twice in {list(accept)}")


class LearnPlanRequest(Message, frozen=True, omit_defaults=True, dict=True):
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

    what: ClassVar[str] = "learn_plan"
    label: Chunk
    documents: Documents = msgspec.field(name="demos")
    n_envs: Envs = 100
    seed: Count | None = None
    request: Chunk | None = None
    threshold: float | None = None
    keyframes: dict[int, tuple[int, ...]] = {}
    accept: tuple[int, ...] = ()

    of = classmethod(LearnRequest.of.__func__)
    demos = functools.cached_property(LearnRequest.demos.func)

    def __post_init__(self) -> None:
        if self.threshold is not None and not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f".threshold: expected a confidence in [0, 1], got {self.threshold}")
        own = _own_keyframes(self.demos)
        _check_keyframes(self.keyframes, self.demos, own)
        _check_accept(self.accept, self.keyframes, len(self.demos), own)


class PlanTrialMessage(msgspec.Struct, frozen=True):
    """How one trial of a plan was segmented: ``{"trial","keyframes":[...],"confidence","status","method"}``.

    ``status`` is ``keyframed`` (given), ``accepted`` (γ at or above the threshold),
    ``validated`` (accepted by the caller), ``corrected`` (keyframes from the caller) or
    ``pending`` (below the threshold, not validated: ``keyframes`` are the proposal).
    """

    trial: Count
    keyframes: tuple[int, ...]
    confidence: float
    status: str
    method: str = ""

    def __post_init__(self) -> None:
        if self.status not in PLAN_STATUSES:
            raise ValueError(f".status: expected one of {list(PLAN_STATUSES)}, got {self.status!r}")
        if not 0.0 <= self.confidence <= 1.0:
            raise ValueError(f".confidence: expected a value in [0, 1], got {self.confidence}")


class Votes(msgspec.Struct, frozen=True):
    """The vote of the keyframed trials: ``fractions`` has one row per segment, one column per label."""

    labels: tuple[str, ...] = ()
    fractions: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        if any(len(row) != len(self.labels) for row in self.fractions):
            raise ValueError(f".fractions: expected one row of {len(self.labels)} numbers per segment")


class LearnPlanReply(Message, frozen=True, omit_defaults=True):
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
    subtasks with the new activities' labels. ``pending`` lists the trials below the
    threshold that nobody validated (computed from ``trials`` when not given); while
    there are any, ``stored`` is false and nothing was written. ``revision`` is the
    library's after the plan was stored.
    """

    what: ClassVar[str] = "learned_plan"
    ok: bool
    label: str = ""
    stored: bool = False
    voted: tuple[str, ...] = ()
    sequence: tuple[str, ...] = ()
    new_activities: tuple[str, ...] = ()
    votes: Votes = Votes()
    trials: tuple[PlanTrialMessage, ...] = ()
    seed: Count | None = None
    revision: Count = 0
    elapsed_s: float = 0.0
    error: str = ""
    pending: list[int] | msgspec.UnsetType = msgspec.UNSET

    def __post_init__(self) -> None:
        pending = [t.trial for t in self.trials if t.status == "pending"]
        if self.pending is msgspec.UNSET:
            msgspec.structs.force_setattr(self, "pending", pending)
        elif self.pending != pending:
            raise ValueError(f".pending: {self.pending!r} disagrees with the trials' status ({pending})")
