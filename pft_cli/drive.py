"""`pft drive …`: the driver processes and device simulators.

``pft drive wam-sim``        simulated WAM pucks on a CAN bus (``--physics``: the arm in MuJoCo)
``pft drive wam``            the WAM adapter: CAN bus → ``pft/robots/{robot}/state`` (``--control``: impedance control)
``pft drive athlete-sim``    a simulated ATHLETE limb streaming MAVLink 2 over UDP
``pft drive athlete-bridge`` MAVLink 2 → ``state`` (joints → tool pose, ATT_POS_MOCAP → objects)
``pft drive replay FILE``    a recorded demonstration published as ``state`` at its own rate
``pft drive ros2 --map M``   ROS 2 topics on rmw_zenoh keys → ``state``; likelihoods, offers → ROS 2 topics
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("drive", help="robot drivers and device simulators (WAM, ATHLETE, replay, ROS 2)")
    sub = parser.add_subparsers(dest="driver", required=True, metavar="DRIVER")
    for add in (_add_wam_sim, _add_wam, _add_athlete_sim, _add_athlete_bridge, _add_replay, _add_ros2):
        add(sub)


def _finish(p: argparse.ArgumentParser, d: dict, func) -> None:
    """The flags every device process ends with: ``--duration`` (default from ``d``), ``--realtime``."""
    p.add_argument("--duration", type=float, default=d["duration"], help="seconds to run (default: until Ctrl-C)")
    _add_realtime(p)
    p.set_defaults(func=func)


def _add_wam_sim(sub: argparse._SubParsersAction) -> None:
    from drivers.bus import add_bus_args
    from drivers.wam import simulator
    from services.args import defaults

    d = defaults(simulator.main) | defaults(simulator.WamSimulator.__init__)
    p = sub.add_parser("wam-sim", help="simulate WAM pucks (and a hand) on a CAN bus")
    add_bus_args(p)
    p.add_argument("--dof", type=int, choices=(4, 7), default=d["dof"])
    src = p.add_mutually_exclusive_group()
    src.add_argument("--joints", metavar="NPZ", help="joint motion file (arrays t, q, optional hand)")
    src.add_argument("--demo", metavar="FILE", help="recorded demonstration: its effector path is followed by IK")
    p.add_argument("--loop", action="store_true", help="repeat the motion (the built-in demo always loops)")
    p.add_argument("--physics", action="store_true",
                   help="the arm is the MuJoCo model (needs the sim extra): it integrates the torques the host sends; "
                        "--joints/--demo then play the operator, pulling the tool through a spring")
    p.add_argument("--object", action="append", default=[], metavar="NAME=X,Y",
                   help="with --physics: place a table object (cup, bowl, bin) at X,Y m (repeatable; default the "
                        "model's layout)")
    p.add_argument("--let-go", type=float, default=d["let_go"], metavar="S",
                   help="with --physics: the operator lets go of the arm S seconds in")
    p.add_argument("--cts", type=int, default=d["cts"],
                   help="encoder counts per revolution (4096 magnetic, 40960 optical; default %(default)s)")
    p.add_argument("--hand", type=int, nargs="*", default=list(d["hand_pucks"]), metavar="PUCK",
                   help="hand pucks (none: no hand; default %(default)s)")
    p.add_argument("--awake", action="store_true", help="start the pucks awake (STAT 2)")
    p.add_argument("--noise", type=float, default=d["noise_counts"], metavar="COUNTS", help="std of count noise")
    p.add_argument("--drop-rate", type=float, default=d["drop_rate"], help="probability a reply frame is lost")
    p.add_argument("--error-rate", type=float, default=d["error_rate"],
                   help="probability of an error frame after a request")
    p.add_argument("--drop-puck", action="append", default=[], metavar="PUCK:START:END",
                   help="take a puck off the bus from START to END seconds (repeatable)")
    p.add_argument("--seed", type=int, default=d["rng"])
    _finish(p, d, _wam_sim)


def _add_wam(sub: argparse._SubParsersAction) -> None:
    from drivers.bus import add_bus_args
    from drivers.wam import adapter
    from services.args import defaults
    from services.session import add_zenoh_args

    d = defaults(adapter.main)
    p = sub.add_parser("wam", help="WAM adapter: poll pucks over CAN, publish the effector state")
    add_bus_args(p)
    add_zenoh_args(p)
    p.add_argument("--robot", default=d["robot"], help="robot name in pft/robots/{robot}/... (default %(default)s)")
    p.add_argument("--dof", type=int, choices=(4, 7), default=d["dof"])
    p.add_argument("--rate", type=float, default=d["rate"], help="poll rate, Hz (default %(default)s)")
    p.add_argument("--control", action="store_true",
                   help="also run the impedance controller on pft/robots/{robot}/command setpoints (7-DOF, sim extra)")
    p.add_argument("--watchdog", type=float, default=d["watchdog"],
                   help="with --control: seconds without a fresh setpoint before holding (default %(default)s)")
    p.add_argument("--object", action="append", default=[], metavar="NAME=X,Y,Z[,QW,QX,QY,QZ]",
                   help="a scene object published in every state sample, in the table frame (the WAM on its mount, "
                        "drivers.wam.kinematics.MOUNT7), m (repeatable)")
    _finish(p, d, _wam)


def _add_athlete_sim(sub: argparse._SubParsersAction) -> None:
    from drivers.athlete import simulator
    from services.args import defaults

    d = defaults(simulator.main)
    p = sub.add_parser("athlete-sim", help="simulate an ATHLETE limb streaming joints over MAVLink 2 (UDP)")
    _add_mavlink_args(p, "udpout:127.0.0.1:14560", d)
    p.add_argument("--rate", type=float, default=d["rate"], help="joint messages per second (default %(default)s)")
    p.add_argument("--joints", metavar="NPZ", help="joint motion file (arrays t, q (n, 6)); default a built-in motion")
    p.add_argument("--object", action="append", default=[], metavar="NAME=X,Y,Z",
                   help="also stream ATT_POS_MOCAP for a fixed object (repeatable)")
    p.add_argument("--silent", action="append", default=[], metavar="START:END",
                   help="send nothing from START to END seconds: a link loss (repeatable)")
    _finish(p, d, _athlete_sim)


def _add_athlete_bridge(sub: argparse._SubParsersAction) -> None:
    from drivers.athlete import bridge
    from services.args import defaults
    from services.session import add_zenoh_args

    d = defaults(bridge.main)
    p = sub.add_parser("athlete-bridge", help="MAVLink 2 limb joints and mocap → pft state on Zenoh")
    _add_mavlink_args(p, "udpin:127.0.0.1:14560", d)
    add_zenoh_args(p)
    p.add_argument("--robot", default=d["robot"])
    p.add_argument("--object", action="append", default=[], metavar="NAME=SYSID:COMPID",
                   help="name the object whose ATT_POS_MOCAP comes from this system/component (repeatable)")
    p.add_argument("--heartbeat-timeout", type=float, default=d["heartbeat_timeout"],
                   help="seconds without HEARTBEAT → link down (default %(default)s)")
    _finish(p, d, _athlete_bridge)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    from drivers import replay
    from services.args import defaults
    from services.session import add_zenoh_args

    d = defaults(replay.main)
    p = sub.add_parser("replay", help="publish a recorded demonstration as state at its own rate")
    add_zenoh_args(p)
    p.add_argument("file", help="a .jsonl or .npz demonstration (pft/recording.py format)")
    p.add_argument("--robot", default=d["robot"], help="robot name (default: the file's, else replay1)")
    p.add_argument("--speed", type=float, default=d["speed"], help="time scale: 2 plays twice as fast")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--episodes", action="store_true", help="send episode start/stop around each pass")
    p.set_defaults(func=_replay)


def _add_ros2(sub: argparse._SubParsersAction) -> None:
    from services.session import add_zenoh_args

    p = sub.add_parser("ros2", help="ROS 2 topics (rmw_zenoh keys, CDR) → pft state; "
                                    "likelihoods, offers → ROS 2 topics")
    add_zenoh_args(p)
    p.add_argument("--map", required=True, metavar="MAPPING",
                   help="mapping file (docs/ros2.md): the topics of the effector, objects and channels")
    p.add_argument("--robot", default=None, help="robot name (default: the mapping's)")
    p.add_argument("--no-output", action="store_true", help="do not republish likelihoods and offers as ROS 2 topics")
    _finish(p, {"duration": None}, _ros2)


def _add_realtime(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", action="store_true",
                   help="run with SCHED_FIFO (else nice -10) like a control host's real-time loop")


def _maybe_realtime(args: argparse.Namespace) -> None:
    """Also turns SIGTERM into KeyboardInterrupt, so a terminated driver closes its bus and session."""
    import signal

    def interrupt(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    if getattr(args, "realtime", False):
        from drivers.realtime import raise_priority
        raise_priority()


def _add_mavlink_args(p: argparse.ArgumentParser, default_url: str, d: dict) -> None:
    """The MAVLink flags; ``d`` holds the defaults of the process's ``main``."""
    g = p.add_argument_group("MAVLink")
    g.add_argument("--url", default=default_url, help="pymavlink connection string (default %(default)s)")
    g.add_argument("--limb", type=int, default=d["limb"],
                   help="limb number: DEBUG_FLOAT_ARRAY array_id (default %(default)s)")
    g.add_argument("--system", type=int, default=d["system"], help="our MAVLink system id")
    g.add_argument("--key", default=None, metavar="HEX",
                   help="MAVLink 2 signing key, 64 hex digits (32 bytes); unsigned traffic is then rejected")
    g.add_argument("--key-file", default=None, metavar="FILE", help="read the signing key (hex) from a file")
    g.add_argument("--chain", default=d["chain_path"], metavar="JSON", help="limb chain file (default drivers/athlete/limb.json)")


def _signing_key(args: argparse.Namespace) -> bytes | None:
    from pathlib import Path
    text = args.key if args.key else (Path(args.key_file).read_text().strip() if args.key_file else None)
    if text is None:
        return None
    key = bytes.fromhex(text)
    if len(key) != 32:
        raise SystemExit(f"--key: a MAVLink 2 signing key is 32 bytes (64 hex digits), got {len(key)} bytes")
    return key


def _wam_sim(args: argparse.Namespace) -> int:
    from drivers.wam import simulator
    from drivers.motion import JointMotion, from_trajectory
    from drivers.wam.kinematics import model

    _maybe_realtime(args)
    motion = None
    if args.joints:
        motion = JointMotion.load(args.joints, loop=args.loop)
    elif args.demo:
        from pft.recording import load_demo
        traj, _ = load_demo(args.demo)
        arm = model(args.dof)
        motion = from_trajectory(arm.chain, traj, arm.home, loop=args.loop)
    faults = []
    for spec in args.drop_puck:
        puck, start, end = spec.split(":")
        faults.append((int(puck), float(start), float(end)))
    if args.physics and args.dof != 7:
        raise SystemExit("--physics: the MuJoCo model is the 7-DOF WAM (--dof 7)")
    return simulator.main(args.interface, args.channel, port=args.port, dof=args.dof, motion=motion,
                          duration=args.duration, faults=faults, physics=args.physics, cts=args.cts, hand_pucks=tuple(args.hand),
                          objects={n: tuple(v) for n, v in _objects(args.object, (2,)).items()}, let_go=args.let_go,
                          awake=args.awake, noise_counts=args.noise, drop_rate=args.drop_rate,
                          error_rate=args.error_rate, rng=args.seed)


def _wam(args: argparse.Namespace) -> int:
    from drivers.wam import adapter
    from services.session import options_from_args, with_hub
    _maybe_realtime(args)
    return adapter.main(args.interface, args.channel, port=args.port, options=with_hub(options_from_args(args)),
                        robot=args.robot, dof=args.dof, rate=args.rate, duration=args.duration,
                        control=args.control, watchdog=args.watchdog, objects=_scene(args.object))


def _objects(specs: list[str], sizes: tuple[int, ...]) -> dict[str, list[float]]:
    """``NAME=V,V,...`` flags as name → values; the number of values must be one of ``sizes``."""
    out = {}
    for spec in specs:
        name, _, values = spec.partition("=")
        try:
            v = [float(x) for x in values.split(",")]
        except ValueError:
            v = []
        if not name or len(v) not in sizes:
            raise SystemExit(f"--object {spec!r}: expected NAME= and {' or '.join(map(str, sizes))} numbers")
        out[name] = v
    return out


def _scene(specs: list[str]) -> dict[str, tuple[list[float], list[float]]]:
    """``--object NAME=X,Y,Z[,QW,QX,QY,QZ]`` as name → (p, q); no orientation is the identity."""
    return {n: (v[:3], v[3:] or [1.0, 0.0, 0.0, 0.0]) for n, v in _objects(specs, (3, 7)).items()}


def _athlete_sim(args: argparse.Namespace) -> int:
    from drivers.athlete import simulator
    _maybe_realtime(args)
    objects = {}
    for spec in args.object:
        name, xyz = spec.split("=")
        objects[name] = tuple(float(v) for v in xyz.split(","))
    silent = [tuple(float(v) for v in spec.split(":")) for spec in args.silent]
    return simulator.main(args.url, limb=args.limb, rate=args.rate, key=_signing_key(args), joints=args.joints,
                          objects=objects, silent=silent, duration=args.duration, system=args.system,
                          chain_path=args.chain)


def _athlete_bridge(args: argparse.Namespace) -> int:
    from drivers.athlete import bridge
    from services.session import options_from_args, with_hub
    _maybe_realtime(args)
    objects = {}
    for spec in args.object:
        name, ids = spec.split("=")
        sysid, compid = ids.split(":")
        objects[(int(sysid), int(compid))] = name
    return bridge.main(args.url, options=with_hub(options_from_args(args)), robot=args.robot, limb=args.limb,
                       key=_signing_key(args), objects=objects, heartbeat_timeout=args.heartbeat_timeout,
                       duration=args.duration, chain_path=args.chain, system=args.system)


def _replay(args: argparse.Namespace) -> int:
    from drivers import replay
    from services.session import options_from_args, with_hub
    _maybe_realtime(args)
    return replay.main(args.file, options=with_hub(options_from_args(args)), robot=args.robot, speed=args.speed,
                       loop=args.loop, episodes=args.episodes)


def _ros2(args: argparse.Namespace) -> int:
    from services.session import options_from_args, with_hub
    _maybe_realtime(args)
    try:
        from drivers.ros2 import bridge
        return bridge.main(args.map, options=with_hub(options_from_args(args)), robot=args.robot,
                           output=not args.no_output, duration=args.duration)
    except ImportError as exc:
        raise SystemExit(f"pft drive ros2 needs the ros2 extra (pip install 'pft[ros2]'): {exc}")
    except ValueError as exc:
        raise SystemExit(f"pft drive ros2: {exc}")
