"""Replay: a recorded demonstration published at its own rate, in memory and over Zenoh."""

import threading
import time

import numpy as np
import pytest

from drivers import replay
from drivers.sink import MemorySink
from pft import Trajectory
from pft.recording import save_demo
from services import keys, schema
from services.harness import free_port
from services.session import ZenohOptions, open_session


def _demo(n=6, dt=0.05):
    t = np.arange(n) * dt
    P = np.stack([np.stack([t, 2 * t, np.zeros(n)], 1), np.tile([1.0, 0.0, 0.0], (n, 1))], 1)
    return Trajectory.from_arrays(t, P, names=("effector", "box"), D={"hand_closed": (t > 0.1).astype(int)})


def test_play_sends_every_sample_on_its_schedule():
    traj = _demo()
    sink = MemorySink()
    start = time.monotonic()
    passes = []
    sent = replay.play(traj, sink, speed=2.0, on_pass=lambda c, t: passes.append((c, t)))
    elapsed = time.monotonic() - start
    assert sent == 6
    assert elapsed == pytest.approx(0.25 / 2.0, abs=0.1)
    ts = [s[0] for s in sink.states]
    np.testing.assert_allclose(ts, traj.t)
    assert sink.states[3][3] == ("effector", "box")
    assert [s[5]["hand_closed"] for s in sink.states] == [0, 0, 0, 1, 1, 1]
    assert passes == [("start", 0.0), ("stop", pytest.approx(0.3))]
    assert sink.statuses[-1] == (True, {"file": "", "passes": 1, "sent": 6, "n_samples": 6})


def test_loop_continues_time_and_stops_on_request():
    sink = MemorySink()
    stop = threading.Event()
    timer = threading.Timer(0.5, stop.set)
    timer.start()
    sent = replay.play(_demo(), sink, speed=5.0, loop=True, stop=stop)
    timer.cancel()
    assert sent > 6
    ts = np.array([s[0] for s in sink.states])
    assert np.all(np.diff(ts) > 0)                    # the second pass continues the clock
    np.testing.assert_allclose(ts[6], 0.3)


def test_speed_must_be_positive():
    with pytest.raises(ValueError, match="speed: expected a positive time scale"):
        replay.play(_demo(), MemorySink(), speed=0.0)


def test_replay_process_publishes_state_and_episodes_on_zenoh(tmp_path):
    path = save_demo(tmp_path / "demo.jsonl", _demo(), label="push", robot="rbt")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got, episodes = [], []
    with open_session(ZenohOptions(listen=(endpoint,))) as session:
        session.declare_subscriber(keys.state_key("rbt"), lambda s: got.append(schema.decode(
            s.payload.to_bytes(), schema.StateMessage)))
        session.declare_subscriber(keys.episode_key("rbt"), lambda s: episodes.append(
            schema.decode(s.payload.to_bytes(), schema.EpisodeMessage).command))
        options = ZenohOptions(connect=(endpoint,), listen=("tcp/127.0.0.1:0",))
        thread = threading.Thread(target=replay.main, args=(path,), kwargs={"options": options, "episodes": True,
                                                                            "speed": 1.0})
        thread.start()
        thread.join(10.0)
        deadline = time.monotonic() + 3.0
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.02)
    assert [m.seq for m in got] == list(range(6))     # replay waited for our subscriber
    assert got[-1].robot == "rbt" and got[-1].to_state().names == ("effector", "box")
    np.testing.assert_allclose(got[-1].to_state().P[0], [0.25, 0.5, 0.0])
    assert episodes == ["start", "stop"]
