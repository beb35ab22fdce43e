"""Benchmark reports: tables printed to the terminal and written as JSON and Markdown.

A benchmark module ``benchmarks/<name>.py`` defines ``register(sub)`` which
adds its subcommand to ``pft bench`` with ``parser.set_defaults(bench=run)``;
``run(args) -> Report``. Every bench gets ``--json PATH``, ``--quick`` and
``--out DIR`` from :func:`add_common_args`.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

RESULTS_DIR = Path("benchmarks") / "results"


@dataclass
class Table:
    title: str
    columns: Sequence[str]
    rows: list[Sequence[Any]] = field(default_factory=list)

    def add(self, *row: Any) -> None:
        self.rows.append(row)

    def _cells(self) -> list[list[str]]:
        return [[_fmt(v) for v in row] for row in self.rows]

    def to_text(self) -> str:
        cells = self._cells()
        widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(self.columns)]
        line = "  ".join(c.ljust(w) for c, w in zip(self.columns, widths))
        out = [self.title, line, "-" * len(line)]
        out += ["  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in cells]
        return "\n".join(out)

    def to_markdown(self) -> str:
        out = [f"### {self.title}", "", "| " + " | ".join(self.columns) + " |",
               "|" + "|".join("---" for _ in self.columns) + "|"]
        out += ["| " + " | ".join(r) + " |" for r in self._cells()]
        return "\n".join(out)


@dataclass
class Report:
    """What one benchmark run measured: ``data`` is the JSON document, ``tables`` what is printed."""

    name: str
    data: dict[str, Any]
    tables: list[Table] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if v != 0 and abs(v) < 1e-2:
            return f"{v:.3g}"
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the JSON document here")
    parser.add_argument("--quick", action="store_true", help="a smaller run (under a minute) for smoke tests")
    parser.add_argument("--out", type=Path, default=RESULTS_DIR, metavar="DIR",
                        help=f"directory for <name>.json and <name>.md (default {RESULTS_DIR})")


def environment() -> dict[str, Any]:
    import numpy
    return {"python": platform.python_version(), "numpy": numpy.__version__, "machine": platform.machine(),
            "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def emit(report: Report, args: argparse.Namespace, command: str) -> None:
    """Print ``report`` and write it as JSON and Markdown."""
    text = "\n\n".join(t.to_text() for t in report.tables)
    print(text)
    for note in report.notes:
        print(note)
    doc = dict(report.data)
    doc.setdefault("meta", {"command": command, "quick": bool(getattr(args, "quick", False)), **environment()})
    payload = json.dumps(doc, indent=2, sort_keys=False)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    suffix = "-quick" if getattr(args, "quick", False) else ""
    (out_dir / f"{report.name}{suffix}.json").write_text(payload + "\n")
    md = [f"## {report.name}", "", f"`{command}`", ""] + [t.to_markdown() + "\n" for t in report.tables] + report.notes
    (out_dir / f"{report.name}{suffix}.md").write_text("\n".join(md) + "\n")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(payload + "\n")
