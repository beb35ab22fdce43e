"""The task library (Definition 8): entries by label, tubes from here (Alg. 4.5), files.

Entries are :class:`pft.entry.TaskEntry` (pre-learned by :func:`pft.prelearn.prelearn`).
Files: one ``.npz`` (numpy arrays, no pickle) with a JSON header array
``header`` = ``{"format": "pft-library", "version": 1, "entries": [...]}``.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .entry import FORMAT, UNKNOWN, VERSION, TaskEntry, _read_npz, _write_npz, check_label
from .features import EPSILON, check_demos
from .normalize import GRAVITY
from .plan_tube import plan_tube
from .prelearn import (DEFAULT_ENVIRONMENTS, DEFAULT_SIMILAR, DEFAULT_VELOCITY, Progress, prelearn,
                       random_environments)
from .trajectory import State, Trajectory
from .tube import FlowTube

__all__ = ["DEFAULT_ENVIRONMENTS", "DEFAULT_SIMILAR", "DEFAULT_VELOCITY", "FORMAT", "UNKNOWN", "VERSION",
           "TaskEntry", "TaskLibrary", "check_label", "prelearn", "random_environments"]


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
