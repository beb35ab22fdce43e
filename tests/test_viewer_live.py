"""The live viewer: newest-sample slots, bad payloads skipped, bounded render rate, a real 500 Hz stream."""

import logging
import threading
import time

import numpy as np
import pytest

from services import schema
from viewer.live import Latest, LiveViewer, render_loop
from viewer.loadtest import BAD_TUBES, demo_tubes, run_load, stream_payloads


class Recorder:
    def __init__(self):
        self.sent = []

    def send(self, command):
        self.sent.append(command.lower())


def test_latest_keeps_only_the_newest_payload():
    slot = Latest()
    assert slot.take() is None
    for payload in (b"1", b"2", b"3"):
        slot.put(payload)
    payload, arrived = slot.take()
    assert payload == b"3" and arrived <= time.monotonic()
    assert slot.take() is None
    assert slot.received == 3 and slot.rate() > 0


def test_frame_renders_the_newest_samples_and_skips_bad_tubes(caplog):
    tubes, env = demo_tubes(10)
    rec = Recorder()
    viewer = LiveViewer("loadtest", rec, budget_s=10.0)   # the whole scene in the first frame
    viewer.slots["tubes"].put(schema.encode(schema.TubesMessage.of("loadtest", 0, tubes, env)))
    viewer.frame()
    n_tubes = len(rec.sent)
    assert any(d["path"] == "/meshcat/pft/scene/tubes/to_bin/mean" for d in rec.sent)
    payloads = stream_payloads("loadtest", 5, 500.0, tubes)
    for state, like in payloads:                 # five samples between two frames: only the last is drawn
        viewer.slots["state"].put(state)
        viewer.slots["likelihoods"].put(like)
    with caplog.at_level(logging.WARNING, logger="viewer.live"):
        viewer.slots["tubes"].put(BAD_TUBES)
        viewer.frame()
    assert "skipping bad tubes payload: tubes.tubes.broken.npz_b64: invalid base64" in caplog.text
    assert viewer.stats.bad == {"tubes": 1}
    assert viewer.stats.last_seq == 4 and viewer.stats.states_rendered == 1
    assert set(viewer.view.tubes) == {"left", "to_bin", "to_x"}          # the previous tubes stay
    new = rec.sent[n_tubes:]
    assert any(d["path"] == "/meshcat/pft/bars/to_bin/bar" for d in new)
    effector = [d for d in new if d["path"] == "/meshcat/pft/scene/effector" and d["type"] == "set_transform"]
    want = schema.decode(payloads[-1][0], schema.StateMessage).to_state().P[0]
    assert np.allclose(np.reshape(effector[-1]["matrix"], (4, 4)).T[:2, 3], want)


def test_new_tubes_are_spread_over_frames_while_the_effector_keeps_moving():
    class SlowTransport(Recorder):
        def send(self, command):
            time.sleep(0.001)          # a meshcat round trip under load
            super().send(command)

    tubes, env = demo_tubes(50)
    rec = SlowTransport()
    viewer = LiveViewer("loadtest", rec, budget_s=0.01)
    viewer.slots["tubes"].put(schema.encode(schema.TubesMessage.of("loadtest", 0, tubes, env)))
    payloads = stream_payloads("loadtest", 3, 500.0, tubes)
    frames = 0
    for state, _ in payloads * 20:
        viewer.slots["state"].put(state)
        viewer.frame()
        frames += 1
        if not viewer.backlog:
            break
    assert frames > 3                                                   # the tubes took several frames ...
    moves = [i for i, d in enumerate(rec.sent) if d["path"] == "/meshcat/pft/scene/effector"
             and d["type"] == "set_transform"]
    first_mean = next(i for i, d in enumerate(rec.sent) if d["path"].endswith("/to_x/mean"))
    assert moves[0] < first_mean                                        # ... and the effector moved meanwhile
    assert sum(d["path"].startswith("/meshcat/pft/scene/tubes/to_x/sigma/") and d["type"] == "set_object"
               for d in rec.sent) == 40


def test_frame_skips_bad_state_and_likelihood_payloads(caplog):
    viewer = LiveViewer("loadtest", Recorder())
    with caplog.at_level(logging.WARNING, logger="viewer.live"):
        viewer.slots["state"].put(b'{"v":1,"t":0,"effector":{"p":[0,0],"q":[1,0,0]}}')
        viewer.slots["likelihoods"].put(b"not json")
        assert viewer.frame() == 0
    assert "skipping bad state payload: state.effector.q" in caplog.text
    assert "skipping bad likelihoods payload: likelihoods: invalid JSON" in caplog.text
    assert viewer.stats.bad == {"state": 1, "likelihoods": 1}


class FrameClock:
    """A viewer for :func:`render_loop` that notes when each frame ran; ``slow`` (s) is spent in its third."""

    def __init__(self, slow: float = 0.0):
        self.stats, self.calls, self.slow = LiveViewer("x", Recorder()).stats, [], slow

    def frame(self):
        self.calls.append(time.monotonic())
        if len(self.calls) == 3:
            time.sleep(self.slow)

    def summary(self):
        return {"render_hz": 0.0, "input_hz": 0.0, "lag_ms_p50": 0.0, "lag_ms_p95": 0.0, "lag_ms_max": 0.0}


def test_render_loop_keeps_its_rate_and_does_not_catch_up_after_a_slow_frame():
    viewer = FrameClock(slow=0.1)   # five periods at 50 Hz
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    render_loop(viewer, stop, rate_hz=50.0)
    gaps = np.diff(viewer.calls)
    # ~0.4 s of 50 Hz frames after the slow one (fewer on a loaded machine); no burst of make-up frames.
    assert 8 <= len(viewer.calls) <= 27
    assert np.all(gaps[3:] > 0.012)


def test_render_loop_woken_late_does_not_run_the_next_frame_at_once():
    class LateWake(threading.Event):
        waits = 0

        def wait(self, timeout=None):
            self.waits += 1
            if self.waits == 4:
                time.sleep(0.019)   # the scheduler wakes the loop almost a period (20 ms) late
            return super().wait(timeout)

    viewer, stop = FrameClock(), LateWake()
    threading.Timer(0.3, stop.set).start()
    render_loop(viewer, stop, rate_hz=50.0)
    gaps = np.diff(viewer.calls)
    assert len(viewer.calls) >= 5 and np.all(gaps > 0.012)


def test_render_loop_rejects_a_bad_rate():
    from viewer.live import main
    with pytest.raises(ValueError, match="rate_hz: expected a positive rate"):
        main("r", rate_hz=0.0)


def test_viewer_process_keeps_up_with_a_500_hz_stream():
    stats = run_load(rate_hz=500.0, seconds=2.0, render_hz=30.0)
    print({k: v for k, v in stats.items() if k != "log"})          # render rate and lag, for the record
    assert stats["publish_hz"] > 300                                 # a fast stream even on a loaded CI machine
    assert stats["states_received"] == stats["sent"] == 1000
    assert stats["last_seq"] == stats["last_seq_sent"]              # the last sample is on screen: not behind
    assert 10.0 <= stats["render_hz"] <= 31.0                       # bounded by the 30 Hz render rate
    assert stats["states_rendered"] < 0.2 * stats["sent"]          # rendering is bounded, not per sample
    assert stats["lag_ms_p95"] < 250.0                              # a few frames at most, not seconds behind
    assert stats["bad_tubes"] == 1
    assert "skipping bad tubes payload" in stats["log"]


def test_live_viewer_shows_tubes_and_an_obvious_leader_in_a_browser(tmp_path):
    from viewer import scene as s
    from viewer.screenshot import colour_fraction, find_chromium

    if find_chromium() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium); cannot open the live viewer")
    stats = run_load(rate_hz=500.0, seconds=4.0, capture_after=1.0)
    img = stats["image"]
    assert img.std() > 5.0, "the browser drew nothing"
    h, w, _ = img.shape
    scene, bars = img[:, : int(0.55 * w)], img[:, int(0.55 * w):]
    colors = s.task_colors(["left", "to_bin", "to_x"])
    for label, color in colors.items():
        assert colour_fraction(scene, color) > 0.002, f"{label}'s tube is not on screen"

    def opaque(part, color):
        rgb = np.array([(color >> 16) & 255, (color >> 8) & 255, color & 255])
        return float(np.mean(np.max(np.abs(part.astype(int) - rgb), axis=-1) < 14))

    # The stream makes to_bin the leader: its bar is drawn opaque, the others faded.
    assert opaque(bars, colors["to_bin"]) > 0.005
    assert opaque(bars, colors["left"]) < 0.001 and opaque(bars, colors["to_x"]) < 0.001
    from PIL import Image
    Image.fromarray(img).save(tmp_path / "live.png")


def test_meshcat_transport_times_out_and_reconnects_when_the_server_is_gone():
    import meshcat

    from viewer.live import MeshcatTransport
    from viewer.loadtest import free_port
    from viewer.scene import camera_commands

    url = f"tcp://127.0.0.1:{free_port()}"        # nobody answers here
    window = meshcat.visualizer.ViewerWindow.__new__(meshcat.visualizer.ViewerWindow)
    window.zmq_url = url
    window.connect_zmq()
    transport = MeshcatTransport(window, timeout=0.2)
    for _ in range(2):                              # the second send works on the rebuilt socket
        with pytest.raises(ConnectionError, match="did not answer within 0.2 s"):
            transport.send(camera_commands("2d")[0])
    window.zmq_socket.close()


def test_meshcat_server_listens_on_loopback_only():
    from viewer.meshcat_server import start_server

    proc, zmq_url, web_url = start_server()
    try:
        assert zmq_url.startswith("tcp://127.0.0.1:") and web_url.startswith("http://127.0.0.1:")
        port = int(web_url.split(":")[2].split("/")[0])
        listening = [ln.split()[1] for ln in open("/proc/net/tcp").read().splitlines()[1:]
                     if ln.split()[3] == "0A" and ln.split()[1].endswith(f":{port:04X}")]
        assert listening == [f"0100007F:{port:04X}"]          # 127.0.0.1, not 0.0.0.0
        assert not any(ln.split()[1].endswith(f":{port:04X}") and ln.split()[3] == "0A"
                       for ln in open("/proc/net/tcp6").read().splitlines()[1:])
    finally:
        proc.kill()
        proc.wait()


def _command(execution: int, seq: int, p) -> bytes:
    return schema.encode(schema.CommandMessage(robot="loadtest", execution=execution, seq=seq, t=0.01 * seq,
                                               p=list(p), q=[1.0, 0.0, 0.0, 0.0]))


def test_commanded_path_is_drawn_beside_the_tube_and_restarts_with_each_execution():
    tubes, env = demo_tubes(10)
    rec = Recorder()
    viewer = LiveViewer("loadtest", rec, budget_s=10.0)
    viewer.slots["tubes"].put(schema.encode(schema.TubesMessage.of("loadtest", 0, tubes, env)))
    viewer.frame()
    path = np.array([[0.1 * i, 0.05 * i, 0.0] for i in range(5)])
    for i, p in enumerate(path):                 # one setpoint per frame: each extends the commanded path
        start = len(rec.sent)
        viewer.slots["command"].put(_command(1, i, p))
        viewer.frame()
    lines = [d for d in rec.sent[start:] if d["path"] == "/meshcat/pft/scene/command/0"]
    assert lines and lines[-1]["object"]["object"]["type"] == "Line"
    assert np.allclose(viewer.view._command.points, path)
    start = len(rec.sent)
    viewer.slots["command"].put(_command(2, 0, path[-1]))   # a new execution: its path starts afresh
    viewer.frame()
    assert {"type": "delete", "path": "/meshcat/pft/scene/command"} in [
        {k: d[k] for k in ("type", "path")} for d in rec.sent[start:]]
    assert len(viewer.view._command.points) == 1
