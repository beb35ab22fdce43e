"""The library service: task entries in SQLite, served on ``pft/library/tasks/**``.

Reads (a get without payload)
    ``pft/library/tasks/{label}``        → :class:`~services.schema.TaskMessage` with the entry blob
    ``pft/library/tasks/*?summary=true`` → one summary per entry (no blob), each on its own key
    ``pft/library/tasks/{label}/demos``  → :class:`~services.schema.DemosMessage`
    Any selector is answered for every stored key it intersects; an exact
    label that is not stored gets an error reply.
Writes
    a get with a TaskMessage payload on ``pft/library/write/{label}`` stores it and
    replies :class:`~services.schema.Reply` only after the SQLite commit (an
    acknowledged write survives SIGKILL); ``?delete=true`` removes the label.
    A plain put on ``pft/library/tasks/{label}`` stores too (no acknowledgement);
    a Zenoh delete there removes. Writes have keys of their own so that access
    control can leave them to the learner (``docs/security.md``).
Every committed write publishes a :class:`~services.schema.ChangeNotice` on
``pft/library/changed``. Bad payloads are logged, counted (``bad_task``,
``task_too_large``, ``task_too_deep``) and answered with an error; the service
carries on.

Integrity: the file is checked when the service starts
(:meth:`services.store.TaskStore.check`); a damaged file stops it before it
serves anything, with exit code :data:`EXIT_DAMAGED` and the reason as the
last line of its stderr (what ``pft up`` and ``pft status`` show). A read
gathers every reply before sending one, so a page found damaged while serving
(SQLite's "malformed") answers that error alone, never part of the tasks, and
stops the service the same way. ``pft library --backup DEST`` copies the file
(SQLite's online backup, safe while the service runs); ``--restore FROM``
replaces it by a checked copy (stop the service first).
"""

from __future__ import annotations

import logging
import sqlite3
import sys
from pathlib import Path
from typing import Sequence

import zenoh

from pft import TaskEntry
from pft.recording import demos_from_dicts

from . import keys, schema
from .args import DEFAULT_DB, add_library_args, script_args
from .node import Node, reply, reply_error, run_service
from .session import ZenohOptions, options_from_args
from .store import StoreError, TaskStore, restore

EXIT_DAMAGED = 3   # the library file is damaged: restarting will not help

log = logging.getLogger(__name__)


def relevant_names(entry: TaskEntry) -> list[str]:
    """The relevant motion variables of ``entry`` as ``kind.mode.name`` strings (e.g. ``P.relEffEnd.bin``)."""
    return [f"{v.kind}.{v.mode}.{v.name}" for v in entry.features.relevant()]


def task_message(entry: TaskEntry, demos: Sequence[dict] = ()) -> schema.TaskMessage:
    """The wire form of ``entry`` (metadata read off the entry itself)."""
    return schema.TaskMessage(entry.label, entry.to_bytes(), entry.n_demos, tuple(entry.subtasks),
                              tuple(relevant_names(entry)), str(entry.features), demos=tuple(demos))


def checked_task(task: schema.TaskMessage, label: str) -> schema.TaskMessage:
    """Validate a written task: its blob must decode to an entry of ``label``; metadata comes from the blob."""
    if task.label != label:
        raise schema.PayloadError(f"task.label: {task.label!r} does not match the key's label {label!r}")
    if task.entry is None:
        raise schema.PayloadError("task.entry_npz_b64: missing")
    try:
        entry = TaskEntry.from_bytes(task.entry)
    except (ValueError, TypeError, KeyError) as exc:
        raise schema.PayloadError(f"task.entry_npz_b64: not a task entry ({exc})") from None
    if entry.label != label:
        raise schema.PayloadError(f"task.entry_npz_b64: entry is labelled {entry.label!r}, not {label!r}")
    if task.demos:
        demos_from_dicts(task.demos, "task.demos")
    return schema.TaskMessage(label, task.entry, entry.n_demos, tuple(entry.subtasks), tuple(relevant_names(entry)),
                              str(entry.features), demos=task.demos)


class LibraryService:
    """The queryable, subscriber and change publisher around one :class:`TaskStore`."""

    def __init__(self, node: Node, store: TaskStore) -> None:
        self.node, self.store = node, store
        self.damaged: str | None = None   # why the file can no longer be served
        s = node.session
        self._changed = s.declare_publisher(keys.LIBRARY_CHANGED)
        self._queryable = s.declare_queryable(keys.tasks_all(), self._on_query)
        self._writes = s.declare_queryable(keys.write_key(keys.ANY), self._on_query)
        self._subscriber = s.declare_subscriber(keys.tasks_all(), self._on_sample)

    # -- writes --------------------------------------------------------------------------
    def write(self, task: schema.TaskMessage, label: str) -> int:
        task = checked_task(task, label)
        revision = self.store.put(task, list(task.demos) if task.demos else None)
        self.node.count("writes")
        log.info("stored %r (revision %d, %d demos)", label, revision, len(task.demos))
        self._changed.put(schema.encode(schema.ChangeNotice(label, "put", revision)))
        return revision

    def delete(self, label: str) -> int | None:
        revision = self.store.delete(label)
        if revision is not None:
            self.node.count("deletes")
            log.info("deleted %r (revision %d)", label, revision)
            self._changed.put(schema.encode(schema.ChangeNotice(label, "delete", revision)))
        return revision

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            label, kind = keys.parse_task_key(sample.key_expr)
            if kind != "entry":
                raise schema.PayloadError(f"key: demonstrations are stored with their entry, not on {sample.key_expr}")
            if sample.kind == zenoh.SampleKind.DELETE:
                self.delete(label)
            else:
                self.write(schema.decode(sample.payload.to_bytes(), schema.TaskMessage), label)
        except schema.PayloadError as exc:
            self.node.bad_input("task", exc)

    # -- queries -------------------------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            if str(query.key_expr).startswith(keys.WRITE + "/"):
                self._answer_write(query)
            elif query.payload is not None:
                raise schema.PayloadError(f"key: reads only here; write through {keys.WRITE}/{{label}}")
            else:
                self._answer_read(query)
        except schema.PayloadError as exc:
            self.node.bad_input("task", exc)
            reply_error(query, str(exc))
        except sqlite3.DatabaseError as exc:
            self._damaged(f"{self.store.path}: damaged ({exc})")
            reply_error(query, f"library file damaged: {exc}")
        except Exception as exc:  # a failing query must not take the service down
            log.exception("query %s failed", query.selector)
            reply_error(query, f"internal error: {exc!r}")

    def _answer_write(self, query: zenoh.Query) -> None:
        label, kind = keys.parse_task_key(query.key_expr)
        if kind != "write" or query.payload is None:
            raise schema.PayloadError(f"key: a write is a get with a task payload on {keys.WRITE}/{{label}}")
        if "delete" in query.parameters:
            revision = self.delete(label)
            ack = schema.Reply(ok=revision is not None, label=label, revision=revision or self.store.revision,
                               error="" if revision is not None else f"no task {label!r}")
        else:
            task = schema.decode(query.payload.to_bytes(), schema.TaskMessage)
            ack = schema.Reply(ok=True, label=label, revision=self.write(task, label))
        reply(query, keys.write_key(label), schema.encode(ack))

    def _answer_read(self, query: zenoh.Query) -> None:
        self.node.count("reads")
        wanted = zenoh.KeyExpr(str(query.key_expr))
        summary = query.parameters.get("summary") not in (None, "false", "0")
        exact = "*" not in str(wanted)
        stored = set(self.store.labels())
        labels = [keys.parse_task_key(wanted)[0]] if exact else sorted(stored)
        replies = []   # all read before any is sent: a damaged page answers an error, not part of the tasks
        for label in (lb for lb in labels if lb in stored):
            if wanted.intersects(zenoh.KeyExpr(keys.task_key(label))):
                task = self.store.get(label, with_entry=not summary)
                if task is not None:
                    replies.append((keys.task_key(label), schema.encode(task)))
            if wanted.intersects(zenoh.KeyExpr(keys.demos_key(label))):
                demos = schema.DemosMessage(label, tuple(self.store.demos(label)))
                replies.append((keys.demos_key(label), schema.encode(demos)))
        for key, data in replies:
            reply(query, key, data)
        if exact and not replies:
            reply_error(query, f"no task {labels[0]!r} in the library", label=labels[0])

    def _damaged(self, reason: str) -> None:
        """Stop serving a file SQLite found damaged; :func:`main` exits with the reason."""
        if self.damaged is None:
            self.damaged = reason
            self.node.count("damaged")
            log.error("%s; stopping", reason)
        self.node.stop.set()

    def close(self) -> None:
        for entity in (self._subscriber, self._queryable, self._writes, self._changed):
            entity.undeclare()


def fail(reason: str) -> int:
    """Report why the library cannot serve as the last line of stderr; :data:`EXIT_DAMAGED`."""
    print(f"library: error: {' '.join(reason.split())}", file=sys.stderr, flush=True)
    return EXIT_DAMAGED


def main(options: ZenohOptions | None = None, db: str | Path = DEFAULT_DB, *, id: str | None = None,
         backup: str | Path | None = None, restore_from: str | Path | None = None) -> int:
    """Run the library service until SIGINT/SIGTERM, or copy the file to ``backup`` / restore it from
    ``restore_from`` and return; :data:`EXIT_DAMAGED` (reason on stderr) for a damaged file."""
    try:
        if restore_from is not None:
            print(f"restored {restore(restore_from, db)} tasks from {restore_from} into {db}")
            return 0
        store = TaskStore(db)
    except (StoreError, FileNotFoundError) as exc:
        return fail(str(exc))
    services: list[LibraryService] = []

    def start(node: Node) -> LibraryService:
        services.append(LibraryService(node, store))
        return services[0]
    try:
        if backup is not None:
            store.backup(backup)
            print(f"backed up {len(store.labels())} tasks from {db} to {backup}")
            return 0
        code = run_service("library", options, id, start,
                           lambda node: f"library {node.id} serving {keys.tasks_all()} from {db} "
                                        f"({len(store.labels())} tasks, revision {store.revision})")
    finally:
        store.close()
    return fail(services[0].damaged) if services and services[0].damaged else code


if __name__ == "__main__":
    _a = script_args(add_library_args, __doc__)
    raise SystemExit(main(options_from_args(_a), _a.db, id=_a.id, backup=_a.backup, restore_from=_a.restore))
