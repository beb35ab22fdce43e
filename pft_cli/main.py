"""The `pft` command line.

Every module ``pft_cli/<name>.py`` that defines ``register(subparsers)`` adds
its subcommands; a subcommand sets ``func`` (``args -> int``) with
``parser.set_defaults(func=...)`` and imports what it needs inside ``func`` so
``pft --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import pft_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pft", description="Probabilistic flow tubes: learn and recognize manipulation tasks.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(pft_cli.__path__), key=lambda m: m.name):
        if info.name == "main":
            continue
        module = importlib.import_module(f"pft_cli.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - the user gets one line; -v shows the traceback
        expected = isinstance(exc, (ValueError, OSError, RuntimeError, LookupError)) or type(exc).__name__ == "ZError"
        if not expected or args.verbose:
            raise
        print(f"pft {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
