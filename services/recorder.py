"""``pft record``: write a robot's live ``state`` topic to demonstration files, one per episode.

Episodes follow the same rule as the recognizer (:mod:`services.episodes`):
explicit ``start``/``stop`` messages on ``pft/robots/{robot}/episode``, or
automatically from rest to rest. Each finished episode is saved with
:func:`pft.recording.save_demo` as ``{out}/{label}-{robot}-{YYYYmmdd-HHMMSS}-{n:03d}.jsonl``
(or ``.npz``) with what the samples carry: orientation when any point has
``q``, and the ``C``/``D`` channels (e.g. the WAM's or the limb's
``D["gripper"]``); an episode still running when the recorder closes is
saved too if it has at least 2 samples. Another format is a ``write(path,
trajectory) -> path`` callable (``pft record --format mcap`` passes
:func:`drivers.ros2.bags.write_mcap`, so this module need not import drivers).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Callable

import zenoh

from pft import State, Trajectory
from pft.recording import save_demo, trajectory_from_states

from . import keys, schema
from .episodes import EpisodeRule, EpisodeTracker

log = logging.getLogger(__name__)


class Recorder:
    """Subscribes one robot's state and episode topics and saves every episode."""

    def __init__(self, session: zenoh.Session, robot: str, label: str, out: str | Path, *,
                 rule: EpisodeRule = EpisodeRule(), suffix: str = ".jsonl",
                 write: Callable[[Path, Trajectory], Path] | None = None,
                 on_saved: Callable[[Path, Trajectory], None] | None = None) -> None:
        self.robot, self.label, self.out, self.suffix = robot, label, Path(out), suffix
        self._write = write
        self.tracker = EpisodeTracker(rule)
        self.saved = 0
        self.bad = 0
        self._states: list[State] = []
        self._orientation = False
        self._lock = threading.Lock()
        self._on_saved = on_saved
        self._stamp = time.strftime("%Y%m%d-%H%M%S")
        self._subs = [session.declare_subscriber(keys.state_key(robot), self._on_state),
                      session.declare_subscriber(keys.episode_key(robot), self._on_episode)]

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.StateMessage)
        except schema.PayloadError as exc:
            self.bad += 1
            log.warning("rejected state payload: %s", exc)
            return
        has_q = msg.has_orientation
        with self._lock:
            decision = self.tracker.observe(msg.to_state())
            if decision.action == "start":
                self._save()
                self._states, self._orientation = list(decision.feed), has_q
            elif decision.action == "continue":
                self._states.extend(decision.feed)
            elif decision.action == "stop":
                self._save()

    def _on_episode(self, sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.EpisodeMessage)
        except schema.PayloadError as exc:
            log.warning("rejected episode payload: %s", exc)
            return
        with self._lock:
            if self.tracker.command(msg.command):
                self._save()

    def _save(self) -> None:
        states, self._states = self._states, []
        if len(states) < 2:
            return
        try:
            traj = trajectory_from_states(states, orientation=self._orientation, where=f"episode of {self.robot}")
        except ValueError as exc:
            log.warning("episode not saved: %s", exc)
            return
        self.saved += 1
        path = self.out / f"{self.label}-{self.robot}-{self._stamp}-{self.saved:03d}{self.suffix}"
        if self._write is not None:
            try:
                path = self._write(path, traj)
            except ValueError as exc:
                self.saved -= 1
                log.warning("episode not saved: %s", exc)
                return
        else:
            save_demo(path, traj, label=self.label, robot=self.robot, meta={"trial": self.saved})
        log.info("saved %s (%d samples)", path, traj.n_steps)
        if self._on_saved is not None:
            self._on_saved(path, traj)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        with self._lock:
            self._save()
