"""`pft bench NAME`: run a benchmark from ``benchmarks/``; `pft bench all` runs every one."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import shlex
import sys


def _bench_modules():
    import benchmarks
    for info in sorted(pkgutil.iter_modules(benchmarks.__path__), key=lambda m: m.name):
        if info.name != "report" and not info.name.startswith("_"):
            module = importlib.import_module(f"benchmarks.{info.name}")
            if hasattr(module, "register"):
                yield module


def register(subparsers: argparse._SubParsersAction) -> None:
    from benchmarks.report import add_common_args
    parser = subparsers.add_parser("bench", help="run benchmarks; tables are printed and written under benchmarks/results/")
    sub = parser.add_subparsers(dest="bench_name", required=True, metavar="NAME")
    for module in _bench_modules():
        before = set(sub.choices)
        module.register(sub)
        for name in set(sub.choices) - before:
            add_common_args(sub.choices[name])
            sub.choices[name].set_defaults(func=_run)
    everything = sub.add_parser("all", help="run every benchmark in turn")
    add_common_args(everything)
    everything.set_defaults(func=_run_all, _sub=sub)


def _run(args: argparse.Namespace) -> int:
    from benchmarks.report import emit
    report = args.bench(args)
    emit(report, args, "pft " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    return 0


def _run_all(args: argparse.Namespace) -> int:
    from benchmarks.report import emit
    status = 0
    for name, parser in args._sub.choices.items():
        if name == "all":
            continue
        argv = [] + (["--quick"] if args.quick else []) + ["--out", str(args.out)]
        sub_args = parser.parse_args(argv)
        print(f"\n=== pft bench {name} {' '.join(argv)}", flush=True)
        try:
            emit(sub_args.bench(sub_args), sub_args, f"pft bench {name} {' '.join(argv)}")
        except Exception as exc:  # one failing benchmark must not hide the others' results
            print(f"bench {name} failed: {exc!r}", file=sys.stderr)
            status = 1
    return status
