"""Replay: a recorded demonstration (``pft/recording.py`` format) published as ``state`` at its own rate.

Sample ``i`` goes out at ``t[i] / speed`` seconds after the start of a pass;
with ``loop`` the file plays again and again (the sample times keep
increasing across passes). With ``episodes`` an episode ``start`` precedes
and a ``stop`` follows each pass, so a recognizer starts fresh every time.
The status (source ``replay``) reports the file, pass and samples sent.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any, Callable

from pft.trajectory import Trajectory

from .sink import Sink

log = logging.getLogger(__name__)


def play(traj: Trajectory, sink: Sink, *, speed: float = 1.0, loop: bool = False, stop: threading.Event | None = None,
         on_pass: Callable[[str, float], None] | None = None, clock: Callable[[], float] = time.monotonic,
         source: str = "") -> int:
    """Send every sample of ``traj`` to ``sink`` on its own schedule; returns how many were sent.

    ``on_pass(command, t)`` is called with ``"start"`` before and ``"stop"`` after each pass.
    """
    if not speed > 0:
        raise ValueError(f"speed: expected a positive time scale, got {speed}")
    stop = stop or threading.Event()
    t_rel = traj.t - traj.t[0]
    period = float(t_rel[-1]) + (float(t_rel[-1] - t_rel[-2]) if traj.n_steps > 1 else 0.0)
    sent, n_pass = 0, 0
    start = clock()
    while not stop.is_set():
        offset = n_pass * period
        if on_pass:
            on_pass("start", offset)
        for i in range(traj.n_steps):
            due = start + (offset + t_rel[i]) / speed
            if stop.wait(max(0.0, due - clock())):
                break
            s = traj.state(i)
            sink.state(offset + s.t, s.P, s.Q, s.names, dict(s.C), dict(s.D))
            sent += 1
        if on_pass:
            on_pass("stop", offset + period)
        n_pass += 1
        sink.status(True, {"file": source, "passes": n_pass, "sent": sent, "n_samples": traj.n_steps})
        if not loop:
            break
    return sent


def main(path: str | Path, *, options: Any = None, robot: str | None = None, speed: float = 1.0,
         loop: bool = False, episodes: bool = False, stop: threading.Event | None = None,
         wait_subscriber: float = 5.0) -> int:
    """The replay process; it waits up to ``wait_subscriber`` seconds for a state subscriber before playing."""
    from pft.recording import load_demo
    from services import keys, schema
    from services.session import declare_publisher, open_session

    from .publisher import ZenohSink

    traj, meta = load_demo(path)
    robot = robot or meta.get("robot") or "replay1"
    with open_session(options) as session:
        sink = ZenohSink(session, robot, "replay")
        episode = declare_publisher(session, keys.episode_key(robot))

        def on_pass(command: str, t: float) -> None:
            if episodes:
                episode.put(schema.encode(schema.EpisodeMessage(robot=robot, command=command, t=t)))

        if not sink.wait_for_subscribers(wait_subscriber):
            log.warning("no subscriber to %s after %.1f s; replaying anyway", keys.state_key(robot), wait_subscriber)
        time.sleep(0.05)  # let the episode publisher's routes settle too
        log.info("replaying %s (%s, label %r) as robot %r at x%.3g", path, traj, meta.get("label"), robot, speed)
        try:
            sent = play(traj, sink, speed=speed, loop=loop, stop=stop, on_pass=on_pass, source=str(path))
        except KeyboardInterrupt:
            sent = sink.seq
        log.info("sent %d samples", sent)
        episode.undeclare()
        sink.close()
    return 0
