"""The library's persistent store: one SQLite file (stdlib ``sqlite3``, WAL mode).

Tables (schema version 1, recorded in ``schema_version``):

``tasks``    label (primary key), entry (``TaskEntry.to_bytes()`` blob), n_demos,
             subtasks / relevant (JSON lists), features (text table), revision, updated (unix s)
``demos``    label, idx, doc (one demonstration document of :mod:`pft.recording` as JSON text)
``counters`` name → value; ``revision`` is bumped by every write

Every write is one transaction (``BEGIN IMMEDIATE`` … ``COMMIT``) with
``synchronous=FULL``, so once :meth:`TaskStore.put` returns the write survives
the process being killed at any moment (and a power cut). Readers see a
consistent snapshot. The store knows nothing of Zenoh.

Opening checks the file (:meth:`TaskStore.check`): SQLite's ``PRAGMA
quick_check``, then every stored entry's zip checksums and every JSON column.
A damaged file raises :class:`DamagedStore` naming the first problem, so that
nothing is served from it. :meth:`TaskStore.backup` and :func:`restore` copy a
file with SQLite's online backup API (a consistent copy while writes go on).
"""

from __future__ import annotations

import io
import json
import sqlite3
import threading
import time
import zipfile
import zlib
from pathlib import Path
from typing import Iterable, Sequence

from .schema import TaskMessage

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
    label TEXT PRIMARY KEY,
    entry BLOB NOT NULL,
    n_demos INTEGER NOT NULL,
    subtasks TEXT NOT NULL,
    relevant TEXT NOT NULL,
    features TEXT NOT NULL,
    revision INTEGER NOT NULL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS demos (
    label TEXT NOT NULL,
    idx INTEGER NOT NULL,
    doc TEXT NOT NULL,
    PRIMARY KEY (label, idx)
);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
"""


class StoreError(RuntimeError):
    """The database file is from an unknown schema version or otherwise unusable."""


class DamagedStore(StoreError):
    """The database file failed its integrity check (or SQLite found it malformed while reading)."""


class TaskStore:
    """Task entries and their demonstrations in one SQLite file; safe to share between threads.

    Parameters
    ----------
    path : str or Path
        Database file, created (with its directory) if missing. ``":memory:"`` for tests.
    """

    def __init__(self, path: str | Path) -> None:
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = str(path)
        # isolation_level=None: transactions are explicit, one per write.
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=30.0)
        self._lock = threading.Lock()
        try:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self.check()
            self._migrate()
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise DamagedStore(f"{self.path}: damaged ({exc})") from None
        except StoreError:
            self._db.close()
            raise

    def check(self) -> None:
        """:class:`DamagedStore` naming the first problem of the file: SQLite's quick_check, then each
        stored entry's zip checksums and each JSON column (a damaged page inside a blob passes quick_check)."""
        problems = [" ".join(str(r[0]).split()) for r in self._rows("PRAGMA quick_check(5)")]   # one line each
        if problems != ["ok"]:
            raise DamagedStore(f"{self.path}: damaged ({'; '.join(problems)})")
        tables = {r[0] for r in self._rows("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "tasks" in tables:
            for label, entry, subtasks, relevant in self._rows("SELECT label, entry, subtasks, relevant FROM tasks"):
                _check_row(self.path, f"task {label!r}", entry, (subtasks, relevant))
        if "demos" in tables:
            for label, idx, doc in self._rows("SELECT label, idx, doc FROM demos"):
                _check_row(self.path, f"demonstration {idx} of {label!r}", None, (doc,))

    def _migrate(self) -> None:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                for statement in filter(str.strip, _SCHEMA.split(";")):
                    self._db.execute(statement)
                rows = self._db.execute("SELECT version FROM schema_version").fetchall()
                if not rows:
                    self._db.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
                    self._db.execute("INSERT OR IGNORE INTO counters VALUES ('revision', 0)")
                elif rows[0][0] != SCHEMA_VERSION:
                    raise StoreError(f"{self.path}: schema version {rows[0][0]}, this build knows {SCHEMA_VERSION}")
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    # -- writes (one transaction each) ----------------------------------------------
    def _bump(self) -> int:
        self._db.execute("UPDATE counters SET value = value + 1 WHERE name = 'revision'")
        return self._db.execute("SELECT value FROM counters WHERE name = 'revision'").fetchone()[0]

    def put(self, task: TaskMessage, demos: Sequence[dict] | None = None) -> int:
        """Insert or replace ``task`` (and, when given, its demonstrations); returns the new revision.

        ``demos=None`` keeps the stored demonstrations; a list replaces them.
        """
        if task.entry is None:
            raise ValueError("task.entry_npz_b64: a stored entry needs its npz bytes")
        docs = None if demos is None else [json.dumps(d, separators=(",", ":")) for d in demos]
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                revision = self._bump()
                self._db.execute(
                    "INSERT OR REPLACE INTO tasks VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (task.label, task.entry, task.n_demos, json.dumps(list(task.subtasks)),
                     json.dumps(list(task.relevant)), task.features, revision, time.time()))
                if docs is not None:
                    self._db.execute("DELETE FROM demos WHERE label = ?", (task.label,))
                    self._db.executemany("INSERT INTO demos VALUES (?, ?, ?)",
                                         [(task.label, i, d) for i, d in enumerate(docs)])
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return revision

    def delete(self, label: str) -> int | None:
        """Remove ``label`` and its demonstrations; the new revision, or None if it was not stored."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if self._db.execute("DELETE FROM tasks WHERE label = ?", (label,)).rowcount == 0:
                    self._db.execute("ROLLBACK")
                    return None
                self._db.execute("DELETE FROM demos WHERE label = ?", (label,))
                revision = self._bump()
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return revision

    # -- reads ---------------------------------------------------------------------------
    def _rows(self, sql: str, args: Iterable = ()) -> list[tuple]:
        with self._lock:
            return self._db.execute(sql, tuple(args)).fetchall()

    @staticmethod
    def _task(row: tuple, with_entry: bool) -> TaskMessage:
        label, entry, n_demos, subtasks, relevant, features, revision, updated = row
        return TaskMessage(label, bytes(entry) if with_entry else None, n_demos, tuple(json.loads(subtasks)),
                           tuple(json.loads(relevant)), features, revision, updated)

    def get(self, label: str, *, with_entry: bool = True) -> TaskMessage | None:
        rows = self._rows("SELECT * FROM tasks WHERE label = ?", (label,))
        return self._task(rows[0], with_entry) if rows else None

    def tasks(self, *, with_entry: bool = True) -> list[TaskMessage]:
        """Every stored task, sorted by label."""
        return [self._task(r, with_entry) for r in self._rows("SELECT * FROM tasks ORDER BY label")]

    def labels(self) -> list[str]:
        return [r[0] for r in self._rows("SELECT label FROM tasks ORDER BY label")]

    def demos(self, label: str) -> list[dict]:
        """The stored demonstration documents of ``label`` in the order they were given."""
        return [json.loads(r[0]) for r in self._rows("SELECT doc FROM demos WHERE label = ? ORDER BY idx", (label,))]

    @property
    def revision(self) -> int:
        return self._rows("SELECT value FROM counters WHERE name = 'revision'")[0][0]

    def backup(self, dest: str | Path) -> None:
        """Copy the database to ``dest`` (replaced) with SQLite's online backup: consistent while writes go on."""
        target = sqlite3.connect(str(dest))
        try:
            with self._lock:
                self._db.backup(target)
        finally:
            target.close()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> "TaskStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_row(path: str, what: str, entry: bytes | None, texts: tuple[str, ...]) -> None:
    try:
        if entry is not None:
            with zipfile.ZipFile(io.BytesIO(entry)) as zf:
                bad = zf.testzip()
            if bad is not None:
                raise ValueError(f"member {bad} fails its checksum")
        for text in texts:
            json.loads(text)
    except (ValueError, zipfile.BadZipFile, zlib.error, OSError, EOFError, TypeError, RecursionError) as exc:
        raise DamagedStore(f"{path}: damaged ({what}: {exc})") from None


def restore(source: str | Path, path: str | Path) -> int:
    """Replace the database at ``path`` by a checked copy of ``source`` (SQLite's backup API); the number
    of tasks restored. Stop the library service first: a restore under it sends no change notices."""
    if not Path(source).is_file():
        raise FileNotFoundError(f"{source}: no such library file")
    with TaskStore(source) as src:
        n = len(src.labels())
        src.backup(path)
    with TaskStore(path):   # the copy passes the same check
        pass
    return n
