"""A meshcat server that listens on 127.0.0.1 only.

meshcat 0.3.2's own server (``meshcat-server``, and what ``Visualizer()``
starts) binds its ZMQ socket to 127.0.0.1 but its web server to every
interface. This one binds both to loopback; it prints the same
``zmq_url=``/``web_url=`` lines, so :func:`start_server` reads them the way
meshcat's ``start_zmq_server_as_subprocess`` does.
"""

from __future__ import annotations

import subprocess
import sys

from meshcat.servers.zmqserver import ZMQWebSocketBridge, match_web_url, match_zmq_url

HOST = "127.0.0.1"


class LoopbackBridge(ZMQWebSocketBridge):
    """meshcat's ZMQ ↔ websocket bridge with its web server on ``HOST`` only."""

    def make_app(self):
        app = super().make_app()
        listen = app.listen
        app.listen = lambda port, **kwargs: listen(port, address=HOST, **kwargs)
        return app


def start_server(timeout_s: float = 20.0) -> tuple[subprocess.Popen, str, str]:
    """Start a loopback meshcat server process; returns it, its ZMQ URL and its web URL."""
    proc = subprocess.Popen([sys.executable, "-u", "-m", "viewer.meshcat_server"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        zmq_line = proc.stdout.readline().decode().strip()
        web_line = proc.stdout.readline().decode().strip()
        if not zmq_line.startswith("zmq_url=") or not web_line.startswith("web_url="):
            raise RuntimeError(f"meshcat server did not start (exit code {proc.poll()}): {zmq_line!r} {web_line!r}")
        return proc, match_zmq_url(zmq_line), match_web_url(web_line)
    except BaseException:
        proc.kill()
        proc.wait()
        raise


def main() -> None:
    bridge = LoopbackBridge(host=HOST)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
