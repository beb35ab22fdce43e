"""`pft bench viewer`: live viewer render rate and lag under a 500 Hz stream (:func:`viewer.loadtest.run_load`)."""

from __future__ import annotations

import argparse
from typing import Any

from benchmarks.report import Report, Table
from services.args import defaults
from viewer.loadtest import run_load


def report(stats: dict[str, Any]) -> Report:
    """The statistics of :func:`viewer.loadtest.run_load` as a :class:`benchmarks.report.Report`."""
    table = Table("viewer under a live stream (state + likelihoods per sample, Zenoh on 127.0.0.1)",
                  ["input Hz", "sent", "received", "rendered", "render Hz", "lag p50 ms", "lag p95 ms",
                   "lag max ms", "frame p50 ms", "frame max ms", "last seq sent", "last seq rendered"])
    table.add(stats["publish_hz"], stats["sent"], stats["states_received"], stats["states_rendered"],
              stats["render_hz"], stats["lag_ms_p50"], stats["lag_ms_p95"], stats["lag_ms_max"],
              stats["frame_ms_p50"], stats["frame_ms_max"], stats["last_seq_sent"], stats["last_seq"])
    data = {k: v for k, v in stats.items() if k not in ("log", "image")}
    return Report("viewer", data, [table], ["lag: from a state's arrival in the viewer to the end of the frame "
                                             "that drew it; samples between frames are dropped by design"])


def _bench(args: argparse.Namespace) -> Report:
    seconds = 2.0 if args.quick else args.seconds
    return report(run_load(rate_hz=args.rate, seconds=seconds, render_hz=args.render_rate))


def register(sub: argparse._SubParsersAction) -> None:
    """``pft bench viewer``."""
    d = defaults(run_load)
    p = sub.add_parser("viewer", help="live viewer render rate and lag under a 500 Hz stream")
    p.add_argument("--rate", type=float, default=d["rate_hz"], help="input rate, Hz (default %(default)s)")
    p.add_argument("--seconds", type=float, default=5.0, help="stream length, s (default %(default)s)")
    p.add_argument("--render-rate", type=float, default=d["render_hz"],
                   help="viewer render rate, Hz (default %(default)s)")
    p.set_defaults(bench=_bench)
