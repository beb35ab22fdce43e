"""Recognizers that share robots: pool membership from liveliness tokens, and which robots this member serves.

Each member of a pool declares ``pft/pool/{pool}/{id}`` and watches the
others' tokens. A robot belongs to the member :func:`services.assignment.owner`
picks over the live ids, so any number of recognizers on any machines of the
Zenoh network divide the robots with no key expression written by hand. A
member killed outright loses its token as soon as its connection drops; the
others then take its robots at their next sample. A robot lost to a member
that *joins* is served on for :data:`HANDOVER_S` beside the joiner (both
answer its samples, with different episode numbers): the two see the change
at different samples, so a handover at once would leave the samples between
unanswered whenever the old owner's queue runs behind the joiner's.

Membership changes arrive on Zenoh's thread; :meth:`Pool.owns` applies them
on the caller's (the recognizer's states thread), so the ownership cache is
only ever touched by one thread and costs one dict lookup per sample.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import zenoh

from . import keys
from .assignment import owner

log = logging.getLogger(__name__)

POOL = "recognizer"
CACHE_MAX = 50_000      # robots whose owner is remembered; beyond, the cache starts over
SEED_TIMEOUT_S = 2.0    # how long start-up waits at most for the tokens already alive
HANDOVER_S = 0.5        # a robot lost to a joiner is served on this long (longer than a queue's lag)

Moved = Callable[[list[str], list[str]], None]   # (robots gained, robots lost)


class Pool:
    """Membership of one pool, seen by member ``me``.

    Parameters
    ----------
    session : the member's Zenoh session
    me : this member's id (one key chunk)
    on_moved : called as ``on_moved(gained, lost)`` from :meth:`owns` when a membership change moved robots
        this member had seen; ``gained`` also lists robots first seen while other members were alive
    pool : the pool's name
    handover_s : how long a robot lost to a joining member is still served here (see the module docstring)

    Until :meth:`join` (called once it can answer: its library is loaded) the member serves nothing while
    others are alive, and every robot when it is alone.
    """

    def __init__(self, session: zenoh.Session, me: str, on_moved: Moved, *, pool: str = POOL,
                 handover_s: float = HANDOVER_S) -> None:
        if not handover_s >= 0:
            raise ValueError(f"handover_s: expected >= 0, got {handover_s}")
        self.me, self.pool, self._on_moved = keys.check_name(me, "id"), pool, on_moved
        self.handover_s = float(handover_s)
        self._releasing: dict[str, float] = {}   # robot lost to a joiner → monotonic time its handover ends
        self._lock = threading.Lock()
        self._live: set[str] = {self.me}       # written on Zenoh's thread, under the lock
        self.members: tuple[str, ...] = (self.me,)   # applied on the caller's thread
        self._changed = False
        self._owned: dict[str, bool] = {}
        # history too: tokens declared before this subscriber must not be missed if the seeding get times out
        self._sub = session.liveliness().declare_subscriber(keys.pool_key(pool, keys.ANY), self._on_token,
                                                            history=True)
        for reply in session.liveliness().get(keys.pool_key(pool, keys.ANY), timeout=SEED_TIMEOUT_S):
            if reply.ok is not None:
                self._set(reply.ok.key_expr, True)
        self._apply()
        self._session, self._token = session, None

    def join(self) -> None:
        """Declare this member's token: from now on it serves its robots and the others leave them to it."""
        if self._token is None:
            self._token = self._session.liveliness().declare_token(keys.pool_key(self.pool, self.me))

    def _on_token(self, sample: zenoh.Sample) -> None:
        self._set(sample.key_expr, sample.kind == zenoh.SampleKind.PUT)

    def _set(self, key: object, alive: bool) -> None:
        try:
            member = keys.pool_from_key(key)
        except keys.PayloadError:
            return
        if member == self.me:
            return
        with self._lock:
            (self._live.add if alive else self._live.discard)(member)
            self._changed = True

    def owns(self, robot: str) -> bool:
        """Whether this member serves ``robot`` now (applies a pending membership change first)."""
        if self._changed:
            self._apply()
        if self._token is None:
            # the others serve until this member can answer; a lone one serves at once, uncached, so that
            # join() reports its robots as gained (an explicit episode run elsewhere must restart here)
            return len(self.members) == 1
        if self._releasing:
            self._release()
            if robot in self._releasing:
                return True
        mine = self._owned.get(robot)
        if mine is None:
            if len(self._owned) >= CACHE_MAX:
                self._owned.clear()
            mine = self._owned[robot] = owner(robot, self.members) == self.me
            if mine and len(self.members) > 1:
                self._on_moved([robot], [])   # another member may have served it until now
        return mine

    def live(self) -> tuple[str, ...]:
        """The members now, this one included (applies a pending change; call it on the caller's thread)."""
        if self._changed:
            self._apply()
        return self.members

    def _apply(self) -> None:
        with self._lock:
            self._changed = False
            members = tuple(sorted(self._live))
        if members == self.members:
            return
        log.info("pool %s: members %s → %s", self.pool, list(self.members), list(members))
        joined = set(members) - set(self.members)
        self.members = members
        gained, lost = [], []
        until = time.monotonic() + self.handover_s
        for robot, mine in self._owned.items():
            new = owner(robot, members)
            if (new == self.me) != mine:
                self._owned[robot] = not mine
                if mine and new in joined and self.handover_s > 0:
                    self._releasing[robot] = until   # reported lost when its handover ends
                elif mine:
                    lost.append(robot)
                elif self._releasing.pop(robot, None) is None:
                    gained.append(robot)   # (one coming back mid-handover never stopped here)
        if gained or lost:
            self._on_moved(gained, lost)

    def _release(self) -> None:
        """Report the robots whose handover to a joiner has ended as lost (those it gave back stay served)."""
        now = time.monotonic()
        done = [r for r, until in self._releasing.items() if until <= now]
        for robot in done:
            del self._releasing[robot]
        lost = [r for r in done if not self._owned.get(r, False)]
        if lost:
            self._on_moved([], lost)

    def leave(self) -> None:
        """Undeclare this member's token (the others take its robots) and stop watching."""
        for entity in (self._token, self._sub):
            try:
                if entity is not None:
                    entity.undeclare()
            except zenoh.ZError:
                pass

