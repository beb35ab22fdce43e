"""Device drivers: each reads a robot, computes its effector pose and publishes ``state`` on Zenoh.

Every driver keeps a pure codec (bytes ↔ values, no I/O) apart from its I/O
adapter, and ships a simulator of the device that speaks the same wire
protocol over the same bus interface:

``drivers.wam``      Barrett WAM pucks over CAN (python-can), 4- or 7-DOF, BarrettHand open/closed.
``drivers.athlete``  a 6-DOF limb over MAVLink 2 on UDP (chain in ``athlete/limb.json``, not JPL's).
``drivers.replay``   a recorded demonstration file published at its own rate.

Kinematics are standard Denavit–Hartenberg chains (:mod:`drivers.dh`);
positions in metres in the robot's base frame, quaternions [w, x, y, z].
"""
