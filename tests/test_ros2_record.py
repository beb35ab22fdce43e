"""`pft record --format mcap`: episodes of a live state topic saved as rosbag2 (mcap) and learned back."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader                                  # noqa: E402

from drivers.publisher import ZenohSink                            # noqa: E402
from drivers.ros2.bags import load_demo_paths, mcap_writer         # noqa: E402
from services import keys, schema                                  # noqa: E402
from services.harness import free_port, wait_matching              # noqa: E402
from services.recorder import Recorder                             # noqa: E402
from services.session import ZenohOptions, open_session            # noqa: E402


def test_recorded_episodes_are_mcap_bags_that_read_back(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as a, \
            open_session(ZenohOptions(mode="client", connect=(endpoint,))) as b:
        rec = Recorder(a, "arm1", "reach", tmp_path / "out", suffix=".mcap", write=mcap_writer("arm1", "reach"))
        sink = ZenohSink(b, "arm1", "test")
        episodes = b.declare_publisher(keys.episode_key("arm1"))
        assert sink.wait_for_subscribers(5.0) and wait_matching(episodes)
        n = 30
        P = np.stack([np.linspace(0, 0.3, n), np.zeros(n), np.full(n, 0.2)], 1)
        for trial in range(2):
            episodes.put(schema.encode(schema.EpisodeMessage(robot="arm1", command="start")))
            time.sleep(0.2)
            for i in range(n):
                sink.state(10.0 * trial + 0.01 * i, np.stack([P[i], [1.0, 0, 0]]), np.tile([1.0, 0, 0, 0], (2, 1)),
                           ("effector", "box"), {"force": float(i)}, {"gripper": int(i > 10)})
                time.sleep(0.005)
            time.sleep(0.2)
            episodes.put(schema.encode(schema.EpisodeMessage(robot="arm1", command="stop")))
            time.sleep(0.3)
        rec.close()
        sink.close()
    bags = sorted((tmp_path / "out").iterdir())
    assert len(bags) == 2 and all((bag / "metadata.yaml").is_file() for bag in bags)
    with Reader(bags[0]) as reader:                                  # what `ros2 bag info` reads
        assert reader.message_count == 4 * n
        assert {c.topic: c.msgtype for c in reader.connections}["/pft/arm1/effector"] == "geometry_msgs/msg/PoseStamped"
    demos = load_demo_paths([tmp_path / "out"])                      # no --map: the bag carries its own
    assert [m["label"] for _, m in demos] == ["reach", "reach"]
    traj = demos[0][0]
    assert traj.names == ("effector", "box") and traj.n_steps == n
    np.testing.assert_allclose(traj.P[:, 0], P, atol=1e-12)
    np.testing.assert_array_equal(traj.D["gripper"], (np.arange(n) > 10).astype(int))
    np.testing.assert_allclose(traj.C["force"], np.arange(n))
