"""`pft view ROBOT` (live meshcat viewer), `pft view --static FILE.html` and `pft plot tubes|loglik`.

Environments (``--environment``, repeatable where it makes sense) are given as

- ``world2d:static`` or ``world2d:SEED``: the planar world's fixed layout or a
  random one (``pft.datasets.world2d``), effector on the box;
- a ``.json`` file holding one state sample (the ``state`` topic's format);
- a recording (``.jsonl`` / ``.npz``, see ``pft.recording``): its first sample.

Runs (``pft plot loglik --run``) are recordings, or ``world2d:MOTION:SEED``
for one generated demonstration of a planar-world motion.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    from viewer.options import add_arguments  # noqa: PLC0415 - flags only; the viewer is imported when run

    p = subparsers.add_parser("view", help="live meshcat viewer of a robot, or a static HTML page of a library's tubes",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("robot", nargs="?", help="robot to follow live (its tubes, state and likelihoods topics)")
    p.add_argument("--static", metavar="FILE.html", default=None,
                   help="write a self-contained HTML page of the library's tubes instead of viewing live")
    p.add_argument("--library", metavar="LIB.npz", default=None, help="task library file (with --static)")
    p.add_argument("--environment", metavar="ENV", default=None,
                   help="environment of the static page (default world2d:static for planar libraries)")
    add_arguments(p)
    p.set_defaults(func=_view)

    p = subparsers.add_parser("plot", help="PNG figures: tubes over the scene (Fig. 7-2), log likelihoods (Fig. 7-4)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="figure", required=True, metavar="FIGURE")
    t = sub.add_parser("tubes", help="every task's tube in one or more environments")
    t.add_argument("--library", required=True, metavar="LIB.npz")
    t.add_argument("--environment", action="append", default=[], metavar="ENV",
                   help="one panel per environment (repeatable; default world2d:static for planar libraries)")
    t.add_argument("-o", "--out", required=True, metavar="FILE.png")
    t.set_defaults(func=_plot_tubes)
    ll = sub.add_parser("loglik", help="log likelihood of every task over a recorded run")
    ll.add_argument("--library", required=True, metavar="LIB.npz")
    ll.add_argument("--run", action="append", required=True, metavar="RUN",
                    help="recording or world2d:MOTION:SEED; one panel per run (repeatable)")
    ll.add_argument("--tau", type=float, default=None, help="unknown threshold τ (default the recognizer's)")
    ll.add_argument("-o", "--out", required=True, metavar="FILE.png")
    ll.set_defaults(func=_plot_loglik)


def load_environment(spec: str):
    """The :class:`pft.State` named by ``spec`` (see the module docstring)."""
    import numpy as np  # noqa: PLC0415

    from pft import State  # noqa: PLC0415

    if spec.startswith("world2d:"):
        from pft.datasets import world2d  # noqa: PLC0415
        which = spec.split(":", 1)[1]
        if which == "static":
            env = world2d.static_environment()
        else:
            try:
                seed = int(which)
            except ValueError:
                raise ValueError(f"--environment: expected world2d:static or world2d:SEED, got {spec!r}") from None
            env = world2d.random_environment(seed)
        objects = env.objects()
        P = np.array([objects["box"]] + [objects[n] for n in world2d.NAMES[1:]])
        return State.from_arrays(0.0, P, names=world2d.NAMES, D={"grip": 1})
    if spec.endswith(".json"):
        from pft.recording import parse_sample  # noqa: PLC0415
        with open(spec, encoding="utf-8") as f:
            return parse_sample(json.load(f), spec)[0]
    from pft.recording import load_demo  # noqa: PLC0415
    return load_demo(spec)[0].initial_state()


def load_run(spec: str):
    """The :class:`pft.Trajectory` named by ``spec``: a recording or ``world2d:MOTION:SEED``."""
    if spec.startswith("world2d:"):
        from pft.datasets import world2d  # noqa: PLC0415
        parts = spec.split(":")
        if len(parts) != 3:
            raise ValueError(f"--run: expected world2d:MOTION:SEED, got {spec!r}")
        return world2d.generate(parts[1], 1, rng=int(parts[2]))[0]
    from pft.recording import load_demo  # noqa: PLC0415
    return load_demo(spec)[0]


def _default_environments(lib, given: list[str]) -> list[str]:
    if given:
        return given
    if all(entry.features.n_dims == 2 for entry in lib):
        return ["world2d:static"]
    raise ValueError("--environment: required for a library of 3-D tasks")


def _view(args: argparse.Namespace) -> int:
    if args.static is None:
        if not args.robot:
            print("pft view: give a ROBOT to view live, or --static FILE.html --library LIB", file=sys.stderr)
            return 2
        from viewer.live import run_from_args  # noqa: PLC0415
        return run_from_args(args)
    if args.library is None:
        print("pft view --static: --library LIB is required", file=sys.stderr)
        return 2
    from pft import TaskLibrary  # noqa: PLC0415
    from viewer.static import write_tubes_html  # noqa: PLC0415

    lib = TaskLibrary.load(args.library)
    spec = _default_environments(lib, [args.environment] if args.environment else [])[0]
    env = load_environment(spec)
    tubes = lib.tubes_from_here(env)
    path = write_tubes_html(args.static, tubes, env, title=f"pft tubes: {args.library} in {spec}")
    print(f"wrote {path} ({len(tubes)} tubes: {', '.join(sorted(tubes))})")
    return 0


def _plot_tubes(args: argparse.Namespace) -> int:
    from pft import TaskLibrary  # noqa: PLC0415
    from viewer.plot import plot_tubes  # noqa: PLC0415

    lib = TaskLibrary.load(args.library)
    specs = _default_environments(lib, args.environment)
    panels = []
    for spec in specs:
        env = load_environment(spec)
        panels.append((lib.tubes_from_here(env), env))
    path = plot_tubes(panels, args.out, titles=specs)
    print(f"wrote {path}")
    return 0


def _plot_loglik(args: argparse.Namespace) -> int:
    import numpy as np  # noqa: PLC0415

    from pft import Recognizer, TaskLibrary  # noqa: PLC0415
    from viewer.plot import plot_loglik  # noqa: PLC0415

    lib = TaskLibrary.load(args.library)
    runs = []
    for spec in args.run:
        traj = load_run(spec)
        kwargs = {} if args.tau is None else {"tau": args.tau}
        results = list(Recognizer(lib, traj.initial_state(), **kwargs).run(traj))
        labels = list(results[0].loglik)
        runs.append((np.array([r.t for r in results]),
                     {label: np.array([r.loglik[label] for r in results]) for label in labels}))
        log.info("%s: best at the end %s", spec, results[-1].best)
    path = plot_loglik(runs, args.out, titles=args.run)
    print(f"wrote {path}")
    return 0
