"""Load test of the live viewer: a real viewer process fed a 500 Hz stream over Zenoh on 127.0.0.1.

:func:`run_load` starts ``python -m viewer.live`` (with its own meshcat
server), publishes one bad and then one good tubes payload, then ``seconds``
of state + likelihoods messages at ``rate_hz``, stops the viewer with SIGTERM
and returns its render statistics. It is what ``tests/test_viewer_live.py``
runs, and ``pft bench viewer`` (``benchmarks/viewer.py``) prints it as a table.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from pft import FlowTube, State
from services import keys, schema
from services.harness import free_port
from services.session import ZenohOptions, declare_publisher, open_session

ROBOT = "loadtest"


def demo_tubes(n_steps: int = 50) -> tuple[dict[str, FlowTube], State]:
    """Three straight planar tubes from the origin and their environment (box at the origin)."""
    u = np.linspace(0.0, 1.0, n_steps)[:, None]
    ends = {"left": [-3.0, 0.0], "to_bin": [4.0, 3.0], "to_x": [0.0, 4.0]}
    cov = np.tile(np.eye(2) * 0.3 ** 2, (n_steps, 1, 1))
    tubes = {label: FlowTube.from_moments(u * np.array(end), cov, 3.0 * u[:, 0], np.full(n_steps, 0.2), n_dims=2,
                                          has_orientation=False) for label, end in ends.items()}
    env = State.from_arrays(0.0, [[0.0, 0.0], [0.0, 0.0], [4.0, 3.0]], names=["effector", "box", "bin"])
    return tubes, env


def stream_payloads(robot: str, n: int, rate_hz: float, tubes: dict[str, FlowTube]) -> list[tuple[bytes, bytes]]:
    """``n`` pre-encoded (state, likelihoods) pairs of an effector moving along ``to_bin``."""
    path = tubes["to_bin"].positions
    out = []
    for i in range(n):
        t = i / rate_hz
        k = min(int(i / n * len(path)), len(path) - 1)
        p = path[k] + [0.01 * np.sin(i / 7.0), 0.0]
        state = State.from_arrays(t, [p, [0.0, 0.0], [4.0, 3.0]], names=["effector", "box", "bin"])
        ll = {"to_bin": -2.0 - 0.001 * i, "left": -5.0 - 0.05 * i, "to_x": -3.0 - 0.02 * i, "unknown": -998.0}
        like = schema.LikelihoodsMessage(robot, 0, i, t, ll, max(ll, key=ll.get), {lb: k / len(path) for lb in tubes},
                                         {lb: k for lb in tubes}, 1e-4)
        out.append((schema.encode(schema.StateMessage.from_state(robot, i, state)), schema.encode(like)))
    return out


BAD_TUBES = b'{"v":1,"robot":"loadtest","episode":0,"environment":{"t":0,"effector":{"p":[0,0]}},' \
            b'"tubes":{"broken":{"npz_b64":"not base64!"}}}'


def run_load(*, rate_hz: float = 500.0, seconds: float = 2.0, render_hz: float = 30.0,
             robot: str = ROBOT, startup_timeout: float = 10.0, capture_after: float | None = None) -> dict[str, Any]:
    """Run the load test; returns the viewer's statistics plus what was sent.

    Keys: those of :meth:`viewer.live.RenderStats.summary` and ``sent``,
    ``publish_hz``, ``last_seq_sent``, ``log`` (the viewer's stderr). With
    ``capture_after`` (seconds into the stream) a headless Chromium shows the
    viewer and ``image`` holds what it drew (see
    :func:`viewer.screenshot.capture_live`); the capture stalls the meshcat
    server, so timings of such a run are not representative.
    """
    n = int(round(rate_hz * seconds))
    tubes, env = demo_tubes()
    payloads = stream_payloads(robot, n, rate_hz, tubes)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohOptions(listen=(endpoint,)))
    with tempfile.TemporaryDirectory(prefix="pft-viewer-load-") as tmp:
        stats_path, log_path = Path(tmp) / "stats.json", Path(tmp) / "viewer.log"
        # the meshcat server is ours, not the viewer's, so it is stopped even if the viewer has to be killed
        from .meshcat_server import start_server  # noqa: PLC0415
        server, zmq_url, web_url = start_server()
        capture = _Capture(zmq_url, web_url, capture_after) if capture_after is not None else None
        cmd = [sys.executable, "-m", "viewer.live", robot, "--connect", endpoint, "--rate", str(render_hz),
               "--stats", str(stats_path), "--id", f"load{os.getpid()}", "-v", "--zmq-url", zmq_url]
        repo = Path(__file__).resolve().parent.parent
        with open(log_path, "w") as log_file:
            proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.DEVNULL, stderr=log_file,
                                    env={**os.environ, "PYTHONPATH": str(repo)})
        try:
            pubs = _publishers(session, proc, robot, log_path, startup_timeout)
            pubs["tubes"].put(BAD_TUBES)
            time.sleep(0.3)   # > one frame, so the bad payload is decoded before the good one replaces it
            pubs["tubes"].put(schema.encode(schema.TubesMessage.of(robot, 0, tubes, env)))
            time.sleep(0.3)
            publish_s = _stream(pubs, payloads, rate_hz, capture)
            stats = _stop(proc, stats_path, log_path)
            if capture is not None:
                stats["image"] = capture.result()
        finally:
            for p in (proc, server):
                if p.poll() is None:
                    p.kill()
                    p.wait()
            session.close()
        stats.update(sent=n, publish_hz=round(n / publish_s, 1), last_seq_sent=n - 1, log=log_path.read_text())
    return stats


def _publishers(session, proc: subprocess.Popen, robot: str, log_path: Path, timeout: float) -> dict[str, Any]:
    """Publishers of the robot's tubes, state and likelihoods, once the viewer is alive and subscribed to all."""
    from services.client import wait_for  # noqa: PLC0415
    try:
        wait_for(session, "viewer", timeout=timeout)
    except Exception as exc:
        raise RuntimeError(f"{exc}; the viewer's log:\n{log_path.read_text()}") from None
    pubs = {topic: declare_publisher(session, key) for topic, key in
            (("tubes", keys.tubes_key(robot)), ("state", keys.state_key(robot)),
             ("likelihoods", keys.likelihoods_key(robot)))}
    deadline = time.monotonic() + timeout
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError(f"viewer never subscribed; its log:\n{log_path.read_text()}")
        time.sleep(0.02)
    return pubs


def _stream(pubs: dict[str, Any], payloads: list[tuple[bytes, bytes]], rate_hz: float,
            capture: "_Capture | None") -> float:
    """Publish every (state, likelihoods) pair at ``rate_hz``; returns the seconds it took."""
    start = time.monotonic()
    if capture is not None:
        capture.start()
    for i, (state, like) in enumerate(payloads):
        pubs["state"].put(state)
        pubs["likelihoods"].put(like)
        delay = start + (i + 1) / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return time.monotonic() - start


def _stop(proc: subprocess.Popen, stats_path: Path, log_path: Path) -> dict[str, Any]:
    """SIGTERM the viewer once the last frames are drawn; returns the statistics it wrote."""
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=20)
    if not stats_path.exists():
        raise RuntimeError(f"viewer wrote no statistics; its log:\n{log_path.read_text()}")
    return json.loads(stats_path.read_text())


class _Capture(threading.Thread):
    """Captures the live page ``delay`` seconds after :meth:`start`, beside the stream."""

    def __init__(self, zmq_url: str, web_url: str, delay: float) -> None:
        super().__init__(daemon=True)
        self.args, self.delay = (zmq_url, web_url), delay
        self.image, self.error = None, None

    def run(self) -> None:
        from .screenshot import capture_live  # noqa: PLC0415
        time.sleep(self.delay)
        try:
            self.image = capture_live(*self.args)
        except Exception as exc:  # handed to the caller by result()
            self.error = exc

    def result(self) -> np.ndarray:
        self.join(timeout=60)
        if self.error is not None:
            raise self.error
        if self.image is None:
            raise TimeoutError("the live capture did not finish")
        return self.image
