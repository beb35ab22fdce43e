"""Integrity of what enters from files: entry npz bounds (decompression bombs), the library's SQLite file
checked at start-up, backup and restore."""

from __future__ import annotations

import io
import os
import sqlite3
import tracemalloc
import zipfile

import numpy as np
import pytest

from pft import TaskEntry, TaskLibrary
from pft.entry import MAX_ENTRY_BYTES
from services import library as library_service
from services.library import task_message
from services.store import DamagedStore, TaskStore, restore


@pytest.fixture(scope="module")
def entry(carry) -> TaskEntry:
    return TaskLibrary().learn_activity("carry", carry[:5], n_envs=5, rng=0)


def _header_npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.frombuffer(b'{"format": "pft-library", "version": 1, "entries": []}', dtype=np.uint8))
    return buf.getvalue()


def _bomb(unpacked: int) -> bytes:
    """An npz with a valid header and one array of ``unpacked`` zero bytes, deflated to a few hundred kB."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("header.npy", _header_npy())
        with zf.open("zeros.npy", "w", force_zip64=True) as fh:
            buf = io.BytesIO()
            np.lib.format.write_array_header_1_0(buf, {"descr": "|u1", "fortran_order": False,
                                                       "shape": (unpacked,)})
            fh.write(buf.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(unpacked >> 20):
                fh.write(chunk)
    return out.getvalue()


def test_a_decompression_bomb_is_refused_before_anything_is_unpacked():
    data = _bomb(4 * MAX_ENTRY_BYTES)
    assert len(data) < MAX_ENTRY_BYTES // 50
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"entry bytes: \d+ bytes once unpacked, over the limit of \d+"):
            TaskEntry.from_bytes(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20


def test_an_array_whose_shape_lies_about_its_member_is_refused():
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10 ** 9,)})
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("header.npy", _header_npy())
        zf.writestr("huge.npy", buf.getvalue() + bytes(64))
    with pytest.raises(ValueError, match=r"array huge.npy of shape \(1000000000,\) needs 8000000000 bytes"):
        TaskEntry.from_bytes(out.getvalue())


def test_real_entries_still_round_trip(entry):
    again = TaskEntry.from_bytes(entry.to_bytes())
    assert again.label == "carry" and again.n_demos == entry.n_demos
    np.testing.assert_array_equal(again.env_keys, entry.env_keys)


def _store(path, entry, n: int = 6) -> None:
    with TaskStore(path) as store:
        for i in range(n):
            e = TaskEntry.from_bytes(entry.to_bytes())
            object.__setattr__(e, "label", f"task{i}")
            store.put(task_message(e), [{"samples": [], "label": f"task{i}"}])
        store._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")


def _overwrite_pages(path, pages: list[int], page_size: int = 4096) -> None:
    rng = np.random.default_rng(0)
    with open(path, "r+b") as fh:
        for page in pages:
            fh.seek(page * page_size)
            fh.write(rng.bytes(page_size))


def test_a_sound_file_passes_and_every_task_is_served(tmp_path, entry):
    _store(tmp_path / "lib.sqlite", entry)
    with TaskStore(tmp_path / "lib.sqlite") as store:
        assert store.labels() == [f"task{i}" for i in range(6)]
        assert all(TaskEntry.from_bytes(t.entry).n_demos == entry.n_demos for t in store.tasks())


@pytest.mark.parametrize("damage", ["truncate", "pages", "blob"])
def test_a_damaged_file_is_refused_at_start_up_with_its_reason(tmp_path, entry, damage, capsys):
    path = tmp_path / "lib.sqlite"
    _store(path, entry)
    n_pages = os.path.getsize(path) // 4096
    if damage == "truncate":
        with open(path, "r+b") as fh:
            fh.truncate(os.path.getsize(path) // 2)
    elif damage == "pages":
        _overwrite_pages(path, [1, n_pages // 2, n_pages - 2])
    else:   # inside an entry blob: SQLite's own check cannot see it, the zip checksums do
        db = sqlite3.connect(path)
        blob = bytearray(db.execute("SELECT entry FROM tasks WHERE label = 'task3'").fetchone()[0])
        blob[len(blob) // 3: len(blob) // 3 + 64] = bytes(64)
        db.execute("UPDATE tasks SET entry = ? WHERE label = 'task3'", (bytes(blob),))
        db.commit()
        db.close()
    with pytest.raises(DamagedStore, match=r"lib\.sqlite: damaged \(.+\)"):
        TaskStore(path)
    assert library_service.main(None, path) == library_service.EXIT_DAMAGED
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("library: error: ") and "damaged" in last


def test_backup_while_open_and_restore_round_trip(tmp_path, entry):
    path, copy = tmp_path / "lib.sqlite", tmp_path / "backup.sqlite"
    _store(path, entry, n=3)
    with TaskStore(path) as store:
        store.backup(copy)
        store.delete("task1")
    assert restore(copy, path) == 3
    with TaskStore(path) as store:
        assert store.labels() == ["task0", "task1", "task2"]
        assert store.get("task1").entry == TaskStore(copy).get("task1").entry


def test_restore_refuses_a_damaged_or_missing_source_and_leaves_the_file(tmp_path, entry):
    path, bad = tmp_path / "lib.sqlite", tmp_path / "bad.sqlite"
    _store(path, entry, n=2)
    _store(bad, entry, n=2)
    with open(bad, "r+b") as fh:
        fh.truncate(os.path.getsize(bad) // 2)
    with pytest.raises(DamagedStore):
        restore(bad, path)
    with pytest.raises(FileNotFoundError, match="no such library file"):
        restore(tmp_path / "nothing.sqlite", path)
    assert not (tmp_path / "nothing.sqlite").exists()
    with TaskStore(path) as store:
        assert store.labels() == ["task0", "task1"]
    assert library_service.main(None, path, restore_from=bad) == library_service.EXIT_DAMAGED
