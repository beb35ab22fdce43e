"""The library's SQLite store, and no acknowledged write lost when the library process is SIGKILLed."""

from __future__ import annotations

import dataclasses
import os
import signal
import sqlite3
import threading
import time

import pytest

from pft import TaskEntry, TaskLibrary
from pft.datasets import world2d
from services import client, keys, schema
from services.harness import LocalCluster
from services.library import task_message
from services.store import StoreError, TaskStore


@pytest.fixture(scope="module")
def entry() -> TaskEntry:
    return TaskLibrary().learn_activity("left", world2d.generate("left", 4, rng=0), n_envs=3, rng=0)


def relabel(entry: TaskEntry, label: str) -> schema.TaskMessage:
    return task_message(dataclasses.replace(entry, label=label))


def test_store_put_get_delete(tmp_path, entry):
    db = tmp_path / "lib.sqlite"
    with TaskStore(db) as store:
        assert store.revision == 0 and store.labels() == []
        assert store.put(relabel(entry, "a"), [{"samples": []}]) == 1
        assert store.put(relabel(entry, "b")) == 2
        assert store.put(relabel(entry, "a")) == 3          # replace keeps the demos when none are given
        assert store.demos("a") == [{"samples": []}]
        got = store.get("a")
        assert got.revision == 3 and got.n_demos == 4 and TaskEntry.from_bytes(got.entry).label == "a"
        assert store.get("a", with_entry=False).entry is None
        assert store.delete("b") == 4 and store.delete("b") is None
        assert [t.label for t in store.tasks()] == ["a"]
    with TaskStore(db) as again:                             # persisted, same revision counter
        assert again.labels() == ["a"] and again.revision == 4
        assert again._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_store_refuses_unknown_schema_version(tmp_path):
    db = tmp_path / "lib.sqlite"
    TaskStore(db).close()
    con = sqlite3.connect(db)
    con.execute("UPDATE schema_version SET version = 99")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="schema version 99"):
        TaskStore(db)


def test_store_needs_the_entry_blob(tmp_path):
    with TaskStore(tmp_path / "x.sqlite") as store:
        with pytest.raises(ValueError, match="entry_npz_b64"):
            store.put(schema.TaskMessage("a", None))


def test_library_rejects_bad_puts_and_keeps_running(tmp_path, entry):
    with LocalCluster(tmp_path, services=("library",)) as c:
        with pytest.raises(client.ServiceError, match="does not match the key's label"):
            client.query_one(c.session, keys.write_key("other"), schema.encode(relabel(entry, "mine")))
        with pytest.raises(client.ServiceError, match="not a task entry"):
            client.store_task(c.session, schema.TaskMessage("junk", b"not an npz"))
        with pytest.raises(client.ServiceError, match="no task 'ghost'"):
            client.get_task(c.session, "ghost")
        with pytest.raises(client.ServiceError, match="reads only here"):
            client.query_one(c.session, keys.task_key("mine"), schema.encode(relabel(entry, "mine")))
        assert c.stats("library")["bad_task"] == 3
        assert client.store_task(c.session, relabel(entry, "fine")).ok


def test_no_acknowledged_write_lost_on_sigkill(tmp_path, entry):
    with LocalCluster(tmp_path, services=("library",)) as c:
        acked: list[str] = []
        stop = threading.Event()

        def writer() -> None:
            i = 0
            while not stop.is_set():
                label = f"t{i}"
                try:
                    client.store_task(c.session, relabel(entry, label), timeout=2.0)
                except client.ServiceError:
                    return  # the library died under us: this write was never acknowledged
                acked.append(label)
                i += 1

        thread = threading.Thread(target=writer)
        thread.start()
        time.sleep(0.8)
        child = c.child("library")
        old = child.process.pid
        os.kill(old, signal.SIGKILL)
        stop.set()
        thread.join(10)
        assert len(acked) >= 3
        # The supervisor restarts the library on the same SQLite file.
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (child.process is None or child.process.pid == old):
            time.sleep(0.1)
        client.wait_for(c.session, "library", timeout=10)
        stored = []
        for _ in range(50):
            try:
                stored = [t.label for t in client.list_tasks(c.session)]
                if stored:
                    break
            except client.ServiceError:
                pass
            time.sleep(0.1)
        assert set(acked) <= set(stored)
        assert client.get_task(c.session, acked[-1]).n_demos == 4
