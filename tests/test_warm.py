"""`pft warm` and numba's on-disk cache: every kernel of pft is cached, and warm leaves them compiled there."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import pytest
from numba.core.caching import NullCache
from numba.core.registry import CPUDispatcher

import pft
from pft.plan import _hsmm
from pft_cli import main, warm


def _kernels() -> dict[str, CPUDispatcher]:
    found = {}
    for info in pkgutil.walk_packages(pft.__path__, "pft."):
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == info.name:
                found[f"{info.name}.{name}"] = value
    return found


def test_every_kernel_is_cached_on_disk():
    kernels = _kernels()
    assert len(kernels) >= 20
    uncached = [name for name, kernel in kernels.items() if isinstance(kernel._cache, NullCache)]
    assert uncached == []


def test_warm_fills_the_cache_and_says_where(capsys):
    assert main.main(["warm"]) == 0
    out = capsys.readouterr().out
    where = warm.cache_dir()
    assert str(where) in out and len(list(where.rglob("*.nbi"))) >= 10
    # the plan recognizer's entry points too: a recognizer's first plan episode would compile them otherwise
    assert all(Path(k._cache._cache_file._index_path).is_file() for k in (_hsmm.step, _hsmm.summarize))


def test_warm_refuses_a_cache_it_cannot_write(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "numba"))   # under a file: no one can make it
    with pytest.raises(OSError, match="not writable.*NUMBA_CACHE_DIR"):
        warm._run(None)
