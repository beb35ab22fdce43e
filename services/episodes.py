"""When a recognition episode starts and stops, per robot (no Zenoh, no pft calls: plain bookkeeping).

The rule
--------
Explicit: an ``episode`` message ``start`` makes the *next* state sample the
episode's initial environment ``T(0)``; the episode runs until ``stop``.
``reset`` is ``stop`` followed by ``start``. Explicit episodes never end on
their own.

Automatic (unless disabled): the robot is *at rest* when its effector has
stayed within ``move_threshold`` (position units: metres, or world units)
of an anchor point for ``rest_s`` seconds; the first sample ever seen counts
as rest. From rest, an episode starts at the first sample whose effector is
more than ``move_threshold`` from the anchor, or whose discrete channels
``D`` differ from the anchor's (e.g. the gripper closes). Its initial
environment is the last sample before that one, which is also fed to the
recognizer first. An automatic episode stops when the effector has been at
rest again for ``rest_s`` seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:  # annotations only: this module stays importable without numpy/pft (CLI start-up)
    from pft import State

DEFAULT_MOVE_THRESHOLD = 0.01
DEFAULT_REST_S = 0.5


@dataclass(frozen=True)
class EpisodeRule:
    """Parameters of the automatic rule; ``auto=False`` leaves only explicit episodes."""

    auto: bool = True
    move_threshold: float = DEFAULT_MOVE_THRESHOLD
    rest_s: float = DEFAULT_REST_S


class Decision(NamedTuple):
    """What to do with one sample: ``start`` (with ``environment`` = T(0) and ``feed`` the samples to give
    the new recognizer), ``continue`` (update the running one), ``stop`` or ``idle`` (nothing to do).
    A named tuple: one is made per sample, and a named tuple is the cheapest immutable record to build."""

    action: str
    environment: State | None = None
    feed: tuple[State, ...] = ()


_IDLE, _STOP = Decision("idle"), Decision("stop")
_decision = tuple.__new__   # a NamedTuple's own __new__ is a Python function: the per-sample branch skips it


class EpisodeTracker:
    """The episode state machine of one robot."""

    def __init__(self, rule: EpisodeRule = EpisodeRule()) -> None:
        self.rule = rule
        self.active = False
        self.explicit = False
        self._start_next = False
        self._anchor: State | None = None   # rest position (idle) or stillness candidate (active)
        self._anchor_t = 0.0
        self._last: State | None = None

    # -- explicit commands -----------------------------------------------------------
    def command(self, command: str) -> bool:
        """Apply ``start``/``stop``/``reset``; returns True if a running episode was ended."""
        ended = self.active
        if command in ("stop", "reset"):
            self.active = self.explicit = False
            self._anchor = self._last
            self._anchor_t = self._last.t if self._last is not None else 0.0
        if command in ("start", "reset"):
            self.active, self._start_next = False, True
        return ended

    # -- samples ---------------------------------------------------------------------
    def observe(self, state: State) -> Decision:
        previous, self._last = self._last, state
        if self._start_next:
            self._start_next = False
            self.active = self.explicit = True
            self._anchor, self._anchor_t = state, state.t
            return Decision("start", state, (state,))
        if self.active:
            if self.explicit or not self._still(state):
                return _decision(Decision, ("continue", None, (state,)))
            self.active = False
            return _STOP
        if not self.rule.auto:
            return _IDLE
        if self._anchor is None or previous is None:
            self._anchor, self._anchor_t = state, state.t
            return _IDLE
        if self._moved(self._anchor, state):
            self.active, self.explicit = True, False
            self._anchor, self._anchor_t = state, state.t
            return Decision("start", previous, (previous, state))
        return _IDLE

    def _moved(self, anchor: State, state: State) -> bool:
        if _distance(anchor, state) > self.rule.move_threshold:
            return True
        return dict(anchor.D) != dict(state.D)

    def _still(self, state: State) -> bool:
        """Whether ``state`` completes ``rest_s`` seconds near the stillness anchor (moving the anchor if not)."""
        if self._moved(self._anchor, state):
            self._anchor, self._anchor_t = state, state.t
            return False
        return state.t - self._anchor_t >= self.rule.rest_s


def _distance(a: State, b: State) -> float:
    if a.P.shape != b.P.shape:
        return math.inf
    return math.dist(a.P[0], b.P[0])
