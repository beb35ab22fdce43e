"""Defaults of the typed ``main()`` functions, read from their signatures so no flag restates one."""

from __future__ import annotations

import inspect
from typing import Any, Callable


def defaults(func: Callable[..., Any]) -> dict[str, Any]:
    """Parameter name → default value of every parameter of ``func`` that has one.

    >>> def main(path, *, rate: float = 500.0, robot: str = "wam1"): ...
    >>> defaults(main)
    {'rate': 500.0, 'robot': 'wam1'}
    """
    return {name: p.default for name, p in inspect.signature(func).parameters.items()
            if p.default is not inspect.Parameter.empty}
