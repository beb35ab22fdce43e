"""Each robot topic's congestion control (services.session.CONGESTION) and the queue depth every session gets.

The end-to-end test stops a subscriber process (SIGSTOP) while state samples are published to it: the
publisher waits for it instead of dropping, and every sample arrives once it runs again.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading

import pytest
import zenoh

from services import keys
from services.harness import free_port
from services.session import CONGESTION, TX_QUEUE_BATCHES, ZenohOptions, declare_publisher, open_session

LOOPBACK = ZenohOptions(mode="peer", listen=("tcp/127.0.0.1:0",))


def test_every_session_queues_more_batches_than_zenohs_default():
    queue = ZenohOptions().to_config().get_json("transport/link/tx/queue/size/data")
    assert int(queue) == TX_QUEUE_BATCHES > int(zenoh.Config().get_json("transport/link/tx/queue/size/data"))


def test_a_config_file_that_sets_the_queue_keeps_its_value(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{transport: {link: {tx: {queue: {size: {data: 4}}}}}}')
    assert int(ZenohOptions(config_file=str(path)).to_config().get_json("transport/link/tx/queue/size/data")) == 4


def test_publishers_get_their_topics_policy():
    with open_session(LOOPBACK) as session:
        state = declare_publisher(session, keys.state_key("r1"), express=True)
        likelihoods = declare_publisher(session, keys.likelihoods_key("r1"))
        assert state.congestion_control == zenoh.CongestionControl.BLOCK
        assert likelihoods.congestion_control == zenoh.CongestionControl.DROP
        assert CONGESTION["episode"] == zenoh.CongestionControl.BLOCK
        command = declare_publisher(session, keys.robot_key("r1", "command"))   # the executor's setpoints
        assert command.congestion_control == zenoh.CongestionControl.BLOCK
        with pytest.raises(ValueError, match="pft/robots/r1/bogus.*robot topics"):
            declare_publisher(session, keys.robot_key("r1", "bogus"))


_SUBSCRIBER = textwrap.dedent("""
    import sys, time, zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", '["%s"]' % sys.argv[1])
    conf.insert_json5("listen/endpoints", '[]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber("pft/robots/*/state", zenoh.handlers.FifoChannel(1 << 20))
        print("ready", flush=True)
        n, last = 0, time.monotonic()
        while n < int(sys.argv[2]) and time.monotonic() - last < 3.0:   # all, or none for 3 s
            if sub.try_recv() is None:
                time.sleep(0.005)
            else:
                n, last = n + 1, time.monotonic()
        print(n, flush=True)
""")


def test_state_samples_wait_for_a_stalled_subscriber_instead_of_being_dropped():
    n, payload = 20_000, b"x" * 1000   # 20 MB: more than the link's queue and the socket's buffers hold
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(LOOPBACK, listen=(endpoint,)) as session:
        sub = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER, endpoint, str(n)],
                               stdout=subprocess.PIPE, text=True)
        try:
            assert sub.stdout.readline().strip() == "ready"
            pub = declare_publisher(session, keys.state_key("r1"), express=True)
            for _ in range(500):   # until the subscriber's declaration has reached this session
                if pub.matching_status.matching:
                    break
                threading.Event().wait(0.01)
            os.kill(sub.pid, signal.SIGSTOP)
            resume = threading.Timer(1.0, os.kill, (sub.pid, signal.SIGCONT))
            resume.start()
            for _ in range(n):
                pub.put(payload)
            resume.join()
            out, _ = sub.communicate(timeout=30)
            assert int(out.strip()) == n
        finally:
            if sub.poll() is None:
                os.kill(sub.pid, signal.SIGCONT)
                sub.kill()
                sub.wait()
