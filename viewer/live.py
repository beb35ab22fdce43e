"""The live viewer process: subscribe to a robot's topics, render into meshcat at a bounded rate.

Zenoh callbacks only store the newest payload of each topic (no decoding),
so a 500 Hz stream costs the callbacks almost nothing. A render loop wakes
``rate_hz`` times a second, decodes the newest tubes, episode, state,
likelihoods, plan and command payloads, asks :class:`~viewer.view.SceneView` what changed and
sends it. Samples that arrive between two frames are dropped on purpose: the
viewer shows the present and can never fall behind. Bad payloads are logged
and skipped; the previous scene stays.

Render statistics (frames, render rate, lag from a state's arrival to the
end of the frame that drew it) are logged (debug) every ``stats_every`` seconds and
served as the counters of ``pft/stats/viewer/{id}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from services import keys, schema
from services.session import ZenohOptions, options_from_args, with_hub

from .options import DEFAULT_RATE_HZ, add_arguments
from .scene import send
from .view import SceneView

log = logging.getLogger(__name__)

TEXT_EVERY = 6          # redraw the numbers on the bars every 6th frame (5 Hz at 30 Hz)
LAG_WINDOW = 4096       # recent frames kept for the lag percentiles


class Latest:
    """The newest payload of one topic, with its arrival time; older ones are overwritten."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._payload: bytes | None = None
        self._arrived = 0.0
        self.received = 0
        self.first = self.last = 0.0     # arrival times of the first and the newest payload

    def put(self, payload: bytes) -> None:
        now = time.monotonic()
        with self._lock:
            self._payload, self._arrived = payload, now
            if not self.received:
                self.first = now
            self.last = now
            self.received += 1

    def rate(self) -> float:
        """Mean arrival rate between the first and the newest payload, Hz (0 before two arrived)."""
        return (self.received - 1) / (self.last - self.first) if self.received > 1 and self.last > self.first else 0.0

    def take(self) -> tuple[bytes, float] | None:
        """``(payload, arrival time)`` if something arrived since the last take, else None."""
        with self._lock:
            if self._payload is None:
                return None
            out = (self._payload, self._arrived)
            self._payload = None
            return out


@dataclass
class RenderStats:
    """Counts and timings of the render loop (seconds, ``time.monotonic``)."""

    started: float = field(default_factory=time.monotonic)
    frames: int = 0
    commands: int = 0
    states_rendered: int = 0
    last_seq: int = -1
    bad: dict = field(default_factory=dict)
    lags: list = field(default_factory=list)
    frame_times: list = field(default_factory=list)

    def record(self, frame_s: float, lag_s: float | None) -> None:
        self.frames += 1
        self.frame_times.append(frame_s)
        if lag_s is not None:
            self.lags.append(lag_s)
        for lst in (self.lags, self.frame_times):
            if len(lst) > LAG_WINDOW:
                del lst[: len(lst) - LAG_WINDOW]

    def summary(self, received: dict[str, int], input_hz: float = 0.0) -> dict[str, Any]:
        elapsed = max(time.monotonic() - self.started, 1e-9)
        lags = np.array(self.lags) * 1e3
        frames = np.array(self.frame_times) * 1e3

        def pct(a: np.ndarray, q: float) -> float:
            return round(float(np.percentile(a, q)), 3) if a.size else 0.0

        return {"elapsed_s": round(elapsed, 3), "frames": self.frames, "render_hz": round(self.frames / elapsed, 2),
                "commands": self.commands, "states_received": received.get("state", 0),
                "setpoints_received": received.get("command", 0),
                "states_rendered": self.states_rendered, "input_hz": round(input_hz, 1),
                "last_seq": self.last_seq, "lag_ms_p50": pct(lags, 50), "lag_ms_p95": pct(lags, 95),
                "lag_ms_max": round(float(lags.max()), 3) if lags.size else 0.0,
                "frame_ms_p50": pct(frames, 50), "frame_ms_max": round(float(frames.max()), 3) if frames.size else 0.0,
                **{f"bad_{k}": v for k, v in self.bad.items()}}


class LiveViewer:
    """Slots for each topic plus the render step; no threads or sockets of its own.

    Parameters
    ----------
    robot : str
    transport : object with ``send(command)``
        A meshcat ``ViewerWindow`` or a recorder in tests.
    """

    TOPICS = ("tubes", "episode", "state", "likelihoods", "plan", "command")

    def __init__(self, robot: str, transport, *, max_ellipsoids: int = 40, budget_s: float = 0.015,
                 arm: str | None = None) -> None:
        self.robot = keys.check_name(robot, "robot")
        self.transport = transport
        solver = None
        if arm is not None:
            from .arm import ArmSolver  # noqa: PLC0415 - MuJoCo only for a viewer that draws an arm
            solver = ArmSolver(arm)
        self.view = SceneView(max_ellipsoids=max_ellipsoids, arm=solver)
        self.slots = {topic: Latest() for topic in self.TOPICS}
        self.stats = RenderStats()
        self.budget_s = float(budget_s)
        # new tubes are many commands: spread over frames so the effector and the bars keep moving
        self.backlog: deque = deque()
        self.episode: int | None = None

    def keys(self) -> dict[str, str]:
        return {"tubes": keys.tubes_key(self.robot), "episode": keys.episode_key(self.robot),
                "state": keys.state_key(self.robot), "likelihoods": keys.likelihoods_key(self.robot),
                "plan": keys.plan_key(self.robot), "command": keys.command_key(self.robot)}

    def _decode(self, topic: str, type_: type) -> tuple[Any, float] | None:
        got = self.slots[topic].take()
        if got is None:
            return None
        try:
            return schema.decode(got[0], type_), got[1]
        except schema.PayloadError as exc:
            self.stats.bad[topic] = self.stats.bad.get(topic, 0) + 1
            log.warning("skipping bad %s payload: %s", topic, exc)
            return None

    def frame(self) -> int:
        """Render the newest samples once; returns how many commands were sent."""
        start = time.monotonic()
        cmds = []
        got = self._decode("tubes", schema.TubesMessage)
        if got is not None:
            msg = got[0]
            log.info("tubes for episode %d: %s", msg.episode, ", ".join(sorted(msg.tubes)) or "none")
            cmds_tubes = self.view.set_tubes(msg.tubes, msg.environment)
            if msg.episode != self.episode:     # tubes of a new episode: its trail starts afresh
                cmds_tubes += self.view.reset_trail()
                self.episode = msg.episode
            self.backlog = deque(cmds_tubes)
        n = self._send_backlog(start + self.budget_s)
        got = self._decode("episode", schema.EpisodeMessage)
        if got is not None and got[0].command in ("start", "reset"):
            cmds += self.view.reset_trail()
        state = self._decode("state", schema.StateMessage)
        if state is not None:
            cmds += self.view.set_state(state[0].to_state())
            self.stats.states_rendered += 1
            self.stats.last_seq = state[0].seq
        got = self._decode("likelihoods", schema.LikelihoodsMessage)
        if got is not None:
            msg = got[0]
            cmds += self.view.set_likelihoods(msg.loglik, msg.best, msg.matched,
                                              update_text=self.stats.frames % TEXT_EVERY == 0)
        got = self._decode("plan", schema.PlanMessage)
        if got is not None:
            cmds += self.view.set_plan(got[0].best, got[0].plans)
        got = self._decode("command", schema.CommandMessage)
        if got is not None:
            cmds += self.view.set_command(got[0].execution, got[0].p)
        n += send(cmds, self.transport)
        end = time.monotonic()
        self.stats.commands += n
        self.stats.record(end - start, end - state[1] if state is not None else None)
        return n

    def _send_backlog(self, deadline: float, at_least: int = 8) -> int:
        """Send backlog commands until ``deadline`` (but at least ``at_least`` of them)."""
        n = 0
        while self.backlog and (n < at_least or time.monotonic() < deadline):
            self.transport.send(self.backlog.popleft())
            n += 1
        return n

    def received(self) -> dict[str, int]:
        return {topic: slot.received for topic, slot in self.slots.items()}

    def summary(self) -> dict[str, Any]:
        return self.stats.summary(self.received(), self.slots["state"].rate())


class MeshcatTransport:
    """A meshcat window whose ``send`` gives up after ``timeout`` seconds instead of hanging.

    meshcat talks to its server over a ZeroMQ request socket that waits
    forever for each answer; if the server is gone the viewer would never
    see Ctrl-C. After a timeout the socket is rebuilt and ``ConnectionError``
    raised (the render loop logs it and carries on).
    """

    def __init__(self, window, *, timeout: float = 5.0) -> None:
        self.window, self.timeout = window, float(timeout)
        self._configure()

    def _configure(self) -> None:
        import zmq  # noqa: PLC0415
        self.window.zmq_socket.setsockopt(zmq.RCVTIMEO, int(self.timeout * 1000))
        self.window.zmq_socket.setsockopt(zmq.LINGER, 0)

    def send(self, command) -> None:
        import zmq  # noqa: PLC0415
        try:
            self.window.send(command)
        except zmq.Again:
            self.window.zmq_socket.close()
            self.window.connect_zmq()
            self._configure()
            raise ConnectionError(f"meshcat server did not answer within {self.timeout:g} s") from None


def render_loop(viewer: LiveViewer, stop: threading.Event, *, rate_hz: float = DEFAULT_RATE_HZ,
                stats_every: float = 1.0, on_stats: Callable[[dict], None] | None = None) -> None:
    """Call ``viewer.frame()`` at ``rate_hz`` until ``stop`` is set.

    A late frame moves the schedule rather than being made up for, so a slow
    browser or a burst of tubes never queues frames.
    """
    period = 1.0 / rate_hz
    viewer.stats.started = time.monotonic()
    next_frame = next_stats = time.monotonic()
    while not stop.is_set():
        woke = time.monotonic()
        if woke - next_frame > 0.25 * period:   # woken late: the schedule starts here, no frame follows at once
            next_frame = woke
        try:
            viewer.frame()
        except Exception:  # a rendering bug must not kill the viewer; the next frame retries
            log.exception("frame failed")
        now = time.monotonic()
        if now >= next_stats:
            summary = viewer.summary()
            log.debug("render %(render_hz).1f Hz, input %(input_hz).1f Hz, lag p50 %(lag_ms_p50).1f ms "
                     "p95 %(lag_ms_p95).1f ms max %(lag_ms_max).1f ms", summary)
            if on_stats is not None:
                on_stats(summary)
            next_stats = now + stats_every
        next_frame += period
        if next_frame < now:
            next_frame = now
        stop.wait(next_frame - now)


def main(robot: str, options: ZenohOptions | None = None, *, rate_hz: float = DEFAULT_RATE_HZ,
         zmq_url: str | None = None, duration: float | None = None, stats_path: str | None = None,
         open_browser: bool = False, id: str | None = None, arm: str | None = None) -> int:
    """Run the viewer of ``robot`` until Ctrl-C / SIGTERM (or ``duration`` seconds).

    Starts a meshcat server (or connects to ``zmq_url``), prints its URL,
    subscribes to the robot's tubes, episode, state, likelihoods, plan and command (the executor's
    setpoints, drawn as the commanded path beside the tube) and asks
    the tubes queryable once for the current tubes.
    """
    import meshcat  # noqa: PLC0415 - starting the server is this function's job, not the import's

    from services.node import Node  # noqa: PLC0415

    from .meshcat_server import start_server  # noqa: PLC0415

    if rate_hz <= 0:
        raise ValueError(f"rate_hz: expected a positive rate, got {rate_hz}")
    server = None
    if zmq_url is None:   # our own server: meshcat's would serve the page on every interface
        server, zmq_url, _ = start_server()
    vis = meshcat.Visualizer(zmq_url=zmq_url)
    log.info("meshcat viewer of %s at %s", robot, vis.url())
    if open_browser:
        vis.open()
    viewer = LiveViewer(robot, MeshcatTransport(vis.window), budget_s=0.5 / rate_hz, arm=arm)
    node = Node("viewer", options, id=id)
    node.install_signal_handlers()
    keys = viewer.keys()
    subs = [node.session.declare_subscriber(keys[topic], _store(viewer.slots[topic])) for topic in viewer.TOPICS]
    node.session.get(keys["tubes"], _reply_into(viewer.slots["tubes"]), timeout=2.0)
    node.announce()   # the liveliness token says the subscriptions are in place
    timer = threading.Timer(duration, node.stop.set) if duration is not None else None
    if timer is not None:
        timer.daemon = True
        timer.start()

    def publish(summary: dict) -> None:
        # Served by the node's stats queryable (`pft status`, tests).
        for k, v in summary.items():
            node.counters[k] = v

    try:
        render_loop(viewer, node.stop, rate_hz=rate_hz, on_stats=publish)
    finally:
        summary = viewer.summary()
        publish(summary)
        log.info("viewer stopped: %s", json.dumps(summary))
        if stats_path:
            Path(stats_path).write_text(json.dumps(summary, indent=1))
        if timer is not None:
            timer.cancel()
        for sub in subs:
            sub.undeclare()
        node.close()
        if server is not None:
            server.terminate()
            server.wait(timeout=5)
    return 0


def _store(slot: Latest):
    def on_sample(sample) -> None:
        slot.put(sample.payload.to_bytes())
    return on_sample


def _reply_into(slot: Latest):
    def on_reply(reply) -> None:
        if reply.ok is not None:
            slot.put(reply.ok.payload.to_bytes())
    return on_reply


def run_from_args(args: argparse.Namespace) -> int:
    return main(args.robot, with_hub(options_from_args(args), client=True), rate_hz=args.rate, zmq_url=args.zmq_url,
                duration=args.duration, stats_path=args.stats, open_browser=args.open, id=args.id,
                arm=getattr(args, "arm", None))


if __name__ == "__main__":
    import sys

    p = argparse.ArgumentParser(prog="python -m viewer.live", description=__doc__.splitlines()[0])
    p.add_argument("robot")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_arguments(p)
    a = p.parse_args()
    logging.basicConfig(level=logging.WARNING - 10 * min(a.verbose, 2),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    sys.exit(run_from_args(a))
