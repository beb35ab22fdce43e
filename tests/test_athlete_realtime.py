"""In real time: the physics simulator and the bridge with control as their processes run them, setpoints on Zenoh."""

import socket
import threading
import time

import numpy as np

from drivers.athlete import bridge, simulator
from services import keys, schema
from services.harness import free_port, wait_until
from services.schema.command import CommandMessage
from services.session import ZenohOptions, open_session

KEY = bytes(range(32))


def test_setpoints_on_the_command_topic_move_the_simulated_limb():
    hub = f"tcp/127.0.0.1:{free_port()}"
    mav_port = free_port(socket.SOCK_DGRAM)
    stop = threading.Event()
    objects = {(1, 197): "box", (1, 198): "platform"}
    host = threading.Thread(target=bridge.main, args=(f"udpin:127.0.0.1:{mav_port}",), daemon=True,
                            kwargs=dict(options=ZenohOptions("peer", listen=(hub,)), key=KEY, objects=objects,
                                        control=True, stop=stop))
    limb = threading.Thread(target=simulator.main, args=(f"udpout:127.0.0.1:{mav_port}",), daemon=True,
                            kwargs=dict(key=KEY, physics=True, placement_seed=2, duration=60.0, stop=stop))
    states, statuses = [], []
    host.start()
    time.sleep(0.5)
    limb.start()
    with open_session(ZenohOptions("peer", connect=(hub,))) as session:
        subs = [session.declare_subscriber(keys.state_key("athlete1"),
                                           lambda s: states.append(schema.decode_state(s.payload.to_bytes())[2])),
                session.declare_subscriber(keys.status_key("athlete1"),
                                           lambda s: statuses.append(schema.decode(s.payload.to_bytes(),
                                                                                   schema.StatusMessage)))]
        try:
            wait_until(lambda: len(states) > 20, 20, "limb states")
            start = np.array(states[-1].P[0])
            goal = start + [0.0, 0.0, 0.1]
            for seq in range(1, 101):     # 2 s of setpoints at 50 Hz
                msg = CommandMessage(robot="athlete1", execution=1, seq=seq, t=seq * 0.02, p=goal.tolist(),
                                     q=states[-1].Q[0].tolist())
                session.put(keys.robot_key("athlete1", "command"), schema.encode(msg))
                time.sleep(0.02)
            time.sleep(0.5)
            reached = np.array(states[-1].P[0])
            # setpoints stopped: the watchdog holds, and the once-a-second status says so
            wait_until(lambda: statuses[-1].detail.get("control", {}).get("faults", {}).get("watchdog"), 5,
                       "the watchdog on the status")
        finally:
            for sub in subs:
                sub.undeclare()
            stop.set()
            host.join(5.0)
            limb.join(10.0)
    assert np.linalg.norm(reached - goal) < 0.02, (start, reached, goal)
    control = statuses[-1].detail["control"]
    assert control["execution"] == 1 and control["faults"]["watchdog"] >= 1
    assert control["mode"] == "hold" and control["counters"]["setpoints"] > 50
