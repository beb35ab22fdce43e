"""Service commands: `pft up`, `pft library|learner|recognizer|router`, and the clients
`pft learn activity` (`pft learn plan` and `pft learn calibrate` in their own modules), `pft watch`,
`pft status`, `pft tasks`, `pft record`.

Without ``--connect``/``--listen`` every command finds the others through the
hub endpoint ``tcp/127.0.0.1:7447`` (``pft up`` runs a router there; a lone
service becomes the hub itself when the port is free, see
``services.session.with_hub``).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:   # annotations only: the CLI imports pft lazily
    from pft import Trajectory


def register(subparsers: argparse._SubParsersAction) -> None:
    _add_processes(subparsers)
    _add_clients(subparsers)


def _add_processes(subparsers: argparse._SubParsersAction) -> None:
    """`pft up`, one service, `pft router`."""
    from services.args import ADD_ARGS, DEFAULT_DB, add_episode_args, add_unknown_rule_arg
    from services.session import HUB, add_zenoh_args

    p = subparsers.add_parser("up", help="start library + learner + recognizer + executor (Ctrl-C stops them all)")
    p.add_argument("--hub", default=HUB, help="endpoint of the embedded router the services meet on (default %(default)s)")
    add_zenoh_args(p, ("listen", "connect"), help={
        "listen": "further endpoints for the router to listen on (e.g. tcp/0.0.0.0:7447 for other machines)",
        "connect": "remote routers to bridge to (repeatable)"})
    p.add_argument("--data", default=str(DEFAULT_DB.parent), help="directory of the SQLite library (default %(default)s)")
    p.add_argument("--logs", default=None, metavar="DIR", help="write each service's log to DIR/<service>.log")
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="mTLS with the certificates of `pft certs DIR` and default-deny access rules: the hub "
                        "becomes tls/localhost:<its port>, every service a client with its role's certificate")
    p.add_argument("--recognizers", type=int, default=2, metavar="N",
                   help="recognizer processes sharing the robots; one killed, the others take its robots at once "
                        "(default %(default)s)")
    add_episode_args(p)
    add_unknown_rule_arg(p)
    p.set_defaults(func=_up)

    p = subparsers.add_parser("certs", help="create a CA and a certificate per role (and per robot's driver) in DIR")
    p.add_argument("dir", help="directory for ca.pem, <role>.pem/.key (created; an existing CA is reused)")
    p.add_argument("--robot", action="append", default=[], metavar="NAME",
                   help="a robot whose driver gets a certificate driver.NAME, good for that robot only (repeatable)")
    p.add_argument("--host", action="append", default=[], metavar="NAME",
                   help="host name or IP the certificates name (repeatable; default localhost and 127.0.0.1)")
    p.set_defaults(func=_certs)

    for name, help_text in (("library", "run the library service (SQLite)"), ("learner", "run the learner service"),
                            ("recognizer", "run the recognizer service"),
                            ("executor", "run the executor service (offers to finish tasks, runs them)")):
        sp = subparsers.add_parser(name, help=help_text)
        ADD_ARGS[name](sp)
        sp.set_defaults(func=_service, service=name)

    p = subparsers.add_parser("router", help="run a Zenoh router (for scale-out across machines)")
    add_zenoh_args(p, ("listen", "connect", "config"), help={
        "listen": f"endpoint to listen on (default {HUB}; tcp/0.0.0.0:7447 for other machines)",
        "connect": "other routers", "config": "zenoh JSON5 config (TLS, access control: see docs/security.md)"})
    p.set_defaults(func=_router)


def _add_clients(subparsers: argparse._SubParsersAction) -> None:
    """`pft learn activity|plan`, `pft watch`, `pft status`, `pft tasks`, `pft record`."""
    from services import client, schema
    from services.args import add_episode_args, defaults
    from services.recorder import Recorder
    from services.session import add_zenoh_args

    learn = subparsers.add_parser("learn", help="ask the learner service to learn from demonstrations")
    lsub = learn.add_subparsers(dest="learn_kind", required=True, metavar="KIND")
    from pft_cli.calibrate import add_learn_calibrate
    from pft_cli.plan import add_demos_args, add_learn_plan, add_learner_args
    add_learn_plan(lsub, "plan")
    add_learn_calibrate(lsub, "calibrate")
    p = lsub.add_parser("activity", help="learn one activity from demonstration files or rosbags")
    p.add_argument("--label", required=True, help="task label")
    add_demos_args(p)
    d = defaults(schema.LearnRequest) | defaults(client.learn_activity)
    add_learner_args(p, d, "pre-learned environments (default %(default)s)")
    p.add_argument("--append", action="store_true", help="learn together with the demos already stored")
    p.add_argument("--calibrate", action="store_true",
                   help="then calibrate the library's decision rule (pft learn calibrate, same --n-envs and --seed)")
    add_zenoh_args(p)
    p.set_defaults(func=_learn_activity)

    p = subparsers.add_parser("watch", help="print a robot's live likelihoods (top labels as bars) and plan")
    p.add_argument("robot")
    p.add_argument("--top", type=int, default=defaults(render_likelihoods)["top"],
                   help="labels shown (default %(default)s)")
    p.add_argument("--count", type=int, default=0, help="exit after this many messages (default: run until Ctrl-C)")
    p.add_argument("--rate", type=float, default=10.0, help="screen refreshes per second (default %(default)s)")
    add_zenoh_args(p)
    p.set_defaults(func=_watch)

    p = subparsers.add_parser("status", help="list the pft services that are alive, with their counters")
    p.add_argument("--timeout", type=float, default=defaults(client.alive)["timeout"])
    add_zenoh_args(p)
    p.set_defaults(func=_status)

    p = subparsers.add_parser("tasks", help="list the task library (or one task's motion variables)")
    p.add_argument("label", nargs="?", default=None)
    p.add_argument("--delete", action="store_true", help="remove LABEL from the library")
    add_zenoh_args(p)
    p.set_defaults(func=_tasks)

    p = subparsers.add_parser("record", help="record demonstrations of a robot, one file per episode")
    p.add_argument("robot")
    p.add_argument("--label", required=True, help="label written in each file's header")
    p.add_argument("--out", type=Path, default=None, help="directory (default ./demos/<label>)")
    p.add_argument("--trials", type=int, default=0, help="stop after this many trials (default: until Ctrl-C)")
    p.add_argument("--format", choices=("jsonl", "npz", "mcap"), default=defaults(Recorder)["suffix"].lstrip("."),
                   help="file format; mcap: a rosbag2 directory per episode (needs the ros2 extra; 3-D only)")
    add_episode_args(p)
    add_zenoh_args(p)
    p.set_defaults(func=_record)


def _options(args: argparse.Namespace, *, client: bool = True):
    from services.session import options_from_args, with_hub
    return with_hub(options_from_args(args), client=client)


def _stop_on_signals(event: threading.Event) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: event.set())


# -- services -----------------------------------------------------------------------------
def _up_supervisor(args: argparse.Namespace, data: Path, logs: Path | None):
    """The supervisor of `pft up`: plain loopback peers, or with --tls clients of an mTLS router."""
    from services.session import ZenohOptions
    from services.supervisor import Supervisor, default_children, router_child

    rec_args = ["--move-threshold", str(args.move_threshold), "--rest", str(args.rest)]
    if args.no_auto:
        rec_args.append("--no-auto")
    if args.unknown_rule is not None:
        rec_args += ["--unknown-rule", args.unknown_rule]
    router_log = open(logs / "router.log", "ab") if logs is not None else None
    if not args.tls:
        listen = (args.hub, *args.listen)
        return Supervisor(default_children(args.hub, data, recognizer_args=rec_args, log_dir=logs,
                                           recognizers=args.recognizers), listen=listen,
                          router=router_child(listen, args.connect, log_file=router_log)), args.hub
    from services.access import write_configs
    tls = Path(args.tls)
    if not (tls / "ca.pem").exists():
        raise FileNotFoundError(f"--tls: {tls / 'ca.pem'} not found (run `pft certs {tls}` first)")
    hub = "tls/localhost:" + args.hub.rpartition(":")[2]
    router_conf = write_configs(tls, hub, args.connect)
    children = default_children(hub, data, recognizer_args=rec_args, log_dir=logs, tls=tls,
                                recognizers=args.recognizers)
    return Supervisor(children, listen=(hub,), router=router_child((), config=router_conf, log_file=router_log),
                      status=ZenohOptions(mode="client", config_file=str(tls / "supervisor.json5"))), hub


def _up(args: argparse.Namespace) -> int:
    from services.args import DEFAULT_DB

    data = Path(args.data)
    logs = Path(args.logs) if args.logs else None
    if logs is not None:
        logs.mkdir(parents=True, exist_ok=True)
    try:
        sup, hub = _up_supervisor(args, data, logs)
    except (OSError, ValueError) as exc:
        print(f"pft up: {exc}", file=sys.stderr)
        return 1
    _stop_on_signals(sup.stop)
    try:
        sup.start()
    except Exception as exc:
        print(f"pft up: cannot start the router on {hub}: {exc}", file=sys.stderr)
        sup.shutdown()
        return 1
    print(f"pft up: router on {', '.join(sup.listen)}" + (f", bridged to {', '.join(args.connect)}" if args.connect else ""))
    for child in sup.processes:
        where = f" (SQLite {data / DEFAULT_DB.name})" if child.name == "library" else ""
        print(f"  {child.name:10} pid {child.pid}{where}")
    how = f"--mode client --config {Path(args.tls) / '<role>.json5'}" if args.tls else f"--connect {hub}"
    print(f"clients: {how}   (pft status, pft watch ROBOT, drivers, viewer)   Ctrl-C stops all", flush=True)
    try:
        sup.run()
    finally:
        sup.shutdown()
    print("pft up: stopped")
    return 0


def _certs(args: argparse.Namespace) -> int:
    from services import certs

    try:
        made = certs.create(args.dir, args.robot, hosts=tuple(args.host) or certs.HOSTS)
    except (certs.CertError, OSError) as exc:
        print(f"pft certs: {exc}", file=sys.stderr)
        return 1
    print(f"pft certs: CA and {len(made)} certificates in {args.dir}: {', '.join(made)}")
    print(f"run the deployment with: pft up --tls {args.dir}")
    return 0


def _service(args: argparse.Namespace) -> int:
    import importlib
    if args.verbose == 0:
        logging.getLogger("services").setLevel(logging.INFO)
    module = importlib.import_module(f"services.{args.service}")
    if args.service == "library" and (args.backup or args.restore):   # a file operation: no Zenoh
        return module.main(None, args.db, backup=args.backup, restore_from=args.restore)
    options = _options(args, client=False)
    print(f"pft {args.service}: " + (f"listening on {', '.join(options.listen)}" if options.listen else "")
          + (f" connecting to {', '.join(options.connect)}" if options.connect else ""), flush=True)
    if args.service == "library":
        return module.main(options, args.db, id=args.id)
    if args.service == "learner":
        return module.main(options, workers=args.workers, id=args.id)
    if args.service == "executor":
        return module.main(options, robots=args.robots, rate_hz=args.rate,
                           min_progress=args.min_progress, hold_s=args.hold, override_sigma=args.override_sigma,
                           id=args.id)
    from services.args import rule_from_args
    return module.main(options, robots=args.robots, rule=rule_from_args(args), tau=args.tau,
                       unknown_rule=args.unknown_rule,
                       max_robots=args.max_robots, robot_idle_s=args.robot_idle_s, id=args.id)


def _router(args: argparse.Namespace) -> int:
    from services.router import router_options, serve
    stop = threading.Event()
    _stop_on_signals(stop)
    serve(router_options(args.listen, args.connect, args.zenoh_config), stop)
    return 0


# -- clients ------------------------------------------------------------------------------
def _learn_activity(args: argparse.Namespace) -> int:
    import uuid

    from pft_cli.plan import read_demos
    from services import client, schema
    from services.session import open_session

    demos = read_demos(args)
    labels = {m["label"] for _, m in demos if m.get("label")}
    if labels - {args.label}:
        print(f"note: {[str(p) for p in args.demos]} are labelled {sorted(labels)}; learning them as {args.label!r}")
    request = schema.LearnRequest.of(args.label, tuple(t for t, _ in demos), n_envs=args.n_envs, seed=args.seed,
                                  request=uuid.uuid4().hex[:12], append=args.append)

    def progress(p: schema.ProgressMessage) -> None:
        width = 30
        filled = int(width * p.done / max(p.total, 1))
        print(f"\r  learning {p.label}: [{'#' * filled}{'.' * (width - filled)}] {p.done}/{p.total}", end="",
              flush=True)

    with open_session(_options(args)) as session:
        client.wait_for(session, "learner", timeout=10.0)
        start = time.perf_counter()
        try:
            reply = client.learn_activity(session, request, timeout=args.timeout, on_progress=progress)
        except client.ServiceError as exc:
            print(f"\npft learn: {exc}", file=sys.stderr)
            return 1
    print(f"\nlearned {reply.label!r} from {reply.n_demos} demonstrations in {time.perf_counter() - start:.2f} s "
          f"(library revision {reply.revision})")
    print("relevant motion variables: " + (", ".join(reply.relevant) or "none"))
    print(reply.features)
    if args.calibrate:
        from pft_cli.calibrate import ask
        with open_session(_options(args)) as session:
            return ask(session, schema.CalibrateRequest(n_envs=args.n_envs, seed=args.seed), args.timeout)
    return 0


def render_likelihoods(msg, top: int = 5, width: int = 30) -> str:
    """The ``pft watch`` screen for one likelihoods message."""
    from pft.offer import posterior
    prob = posterior(msg.loglik)
    lines = [f"{msg.robot}  episode {msg.episode}  seq {msg.seq}  t {msg.t:.2f}  best: {msg.best}"
             f"  (recognizer {msg.latency_s * 1e3:.2f} ms)"]
    for label in sorted(prob, key=prob.__getitem__, reverse=True)[:top]:
        bar = "█" * int(round(width * prob[label]))
        ll = msg.loglik[label]
        pr = msg.progress.get(label)
        lines.append(f"  {label:14} {bar:{width}} {ll:10.2f}" + (f"  {pr * 100:3.0f}%" if pr is not None else ""))
    return "\n".join(lines)


def render_plan(msg) -> str:
    """The ``pft watch`` lines of one plan message: the current plan, its current and next activity."""
    if msg.best not in msg.plans:
        return f"  plan: {msg.best} ({msg.unknown * 100:.0f}%)"
    b = msg.plans[msg.best]
    i = b.activities.index(b.current) if b.current in b.activities else None
    here = "" if i is None else f" {b.activity_progress[i] * 100:.0f}%, {b.remaining_s[i]:.1f} s left"
    return (f"  plan: {msg.best} ({b.probability * 100:.0f}%, {b.progress * 100:.0f}% done)\n"
            f"  activity: {b.current}{here}  ->  next: {b.next or '(end)'}")


def render_offer(msg) -> str:
    """The ``pft watch`` line of one offer message."""
    if not msg.active:
        return f"  offer: {msg.label} withdrawn"
    return (f"  offer: finish {msg.label} ({msg.probability * 100:.0f}%, lead {msg.margin:.2f}, "
            f"{msg.progress * 100:.0f}% done): pft execute {msg.robot}")


def _watch(args: argparse.Namespace) -> int:
    from services import keys, schema
    from services.session import open_session

    stop = threading.Event()
    _stop_on_signals(stop)
    latest: list = []
    plan: list = []
    offer: list = []
    seen = [0]
    tty = sys.stdout.isatty()

    def on_plan(sample) -> None:
        try:
            plan[:] = [schema.decode(sample.payload.to_bytes(), schema.PlanMessage)]
        except schema.PayloadError as exc:
            logging.getLogger(__name__).warning("bad plan message: %s", exc)

    def on_offer(sample) -> None:
        try:
            offer[:] = [schema.decode(sample.payload.to_bytes(), schema.OfferMessage)]
        except schema.PayloadError as exc:
            logging.getLogger(__name__).warning("bad offer message: %s", exc)

    def screen(msg) -> str:
        text = render_likelihoods(msg, args.top)
        text += "\n" + render_plan(plan[0]) if plan and plan[0].seq == msg.seq else ""
        return text + ("\n" + render_offer(offer[0]) if offer and offer[0].episode == msg.episode else "")

    def on_sample(sample) -> None:
        try:
            latest[:] = [schema.decode(sample.payload.to_bytes(), schema.LikelihoodsMessage)]
        except schema.PayloadError as exc:
            logging.getLogger(__name__).warning("bad likelihoods message: %s", exc)
            return
        seen[0] += 1
        if args.count and seen[0] >= args.count:
            stop.set()

    with open_session(_options(args)) as session:
        plan_sub = session.declare_subscriber(keys.plan_key(args.robot), on_plan)
        offer_sub = session.declare_subscriber(keys.offer_key(args.robot), on_offer)
        sub = session.declare_subscriber(keys.likelihoods_key(args.robot), on_sample)
        print(f"watching {keys.likelihoods_key(args.robot)} (Ctrl-C to stop)", flush=True)
        shown = None
        while not stop.wait(1.0 / args.rate):
            if latest and latest[0] is not shown:
                shown = latest[0]
                print(("\x1b[H\x1b[J" if tty else "") + screen(shown), flush=True)
        if latest and latest[0] is not shown:
            print(screen(latest[0]), flush=True)
        for handle in (sub, plan_sub, offer_sub):
            handle.undeclare()
    return 0


def _status(args: argparse.Namespace) -> int:
    from services import client
    from services.session import open_session

    with open_session(_options(args)) as session:
        alive = client.alive(session, timeout=args.timeout)
        stats = {(d.get("service"), d.get("id")): d for d in client.stats(session, timeout=args.timeout)}
        supervised = _supervised(session, args.timeout)
    if not alive and not supervised:
        print("no pft service is alive (is `pft up` running?)")
        return 1
    for service, id in alive:
        d = stats.get((service, id), {})
        counters = ", ".join(f"{k}={v}" for k, v in sorted(d.get("counters", {}).items()))
        extra = f" pid {d['pid']} up {d['uptime_s']:.0f} s" if d else ""
        print(f"{service:10} {id}{extra}" + (f"  [{counters}]" if counters else ""))
    for sup in supervised:
        print(f"supervised by pft up {sup.id} (pid {sup.pid}):")
        for s in sup.services:
            line = f"  {s.name:10} {s.state:10} pid {s.pid or '-':<7} restarts {s.restarts}"
            line += f", retry in {s.retry_in_s:.1f} s" if s.state == "restarting" else ""
            print(line + (f"  last error: {s.last_error}" if s.last_error else ""))
    return 0 if all(s.state == "running" for sup in supervised for s in sup.services) else 1


def _supervised(session, timeout: float) -> list:
    """The :class:`~services.schema.Supervision` of every `pft up` that answers."""
    from services import client, keys, schema
    out = []
    for key, data in client.query(session, keys.supervisor_key(keys.ANY), timeout=timeout):
        try:
            out.append(schema.decode(data, schema.Supervision))
        except schema.PayloadError as exc:
            print(f"bad supervisor reply on {key}: {exc}", file=sys.stderr)
    return out


def _tasks(args: argparse.Namespace) -> int:
    from services import client
    from services.session import open_session

    with open_session(_options(args)) as session:
        if args.delete:
            if not args.label:
                print("pft tasks --delete needs a LABEL", file=sys.stderr)
                return 2
            ack = client.delete_task(session, args.label)
            print(f"deleted {args.label!r} (revision {ack.revision})" if ack.ok else ack.error)
            return 0 if ack.ok else 1
        if args.label:
            try:
                task = client.get_task(session, args.label)
            except client.ServiceError as exc:
                print(exc, file=sys.stderr)
                return 1
            print(f"{task.label}: {task.n_demos} demos, revision {task.revision}")
            print(task.features)
            return 0
        tasks = client.list_tasks(session)
    if not tasks:
        print("the library is empty")
    for task in tasks:
        print(f"{task.label:16} {task.n_demos:4d} demos  rev {task.revision:<5d} relevant: {', '.join(task.relevant)}")
    return 0


def _carries(traj: Trajectory) -> str:
    """``"250 samples, orientation, D: gripper"``: what a recorded file holds."""
    parts = [f"{traj.n_steps} samples"] + (["orientation"] if traj.has_orientation else [])
    parts += [f"{kind}: {', '.join(sorted(chans))}" for kind, chans in (("C", traj.C), ("D", traj.D)) if chans]
    return ", ".join(parts)


def _record(args: argparse.Namespace) -> int:
    from services.args import rule_from_args
    from services.recorder import Recorder
    from services.session import open_session

    out = args.out or Path("demos") / args.label
    rule = rule_from_args(args)
    stop = threading.Event()
    _stop_on_signals(stop)
    with open_session(_options(args)) as session:
        write = None
        if args.format == "mcap":
            from drivers.ros2.bags import mcap_writer
            write = mcap_writer(args.robot, args.label)
        rec = Recorder(session, args.robot, args.label, out, rule=rule, suffix="." + args.format, write=write,
                       on_saved=lambda path, traj: print(f"saved {path} ({_carries(traj)})", flush=True))
        print(f"recording {args.robot} as {args.label!r} into {out} (one file per episode; Ctrl-C stops)", flush=True)
        while not stop.wait(0.2):
            if args.trials and rec.saved >= args.trials:
                break
        rec.close()
    return 0
