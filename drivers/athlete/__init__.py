"""A simulated ATHLETE limb over MAVLink 2 (UDP) and the bridge that publishes its tool pose and drives it.

``kinematics``  the limb chain read from ``limb.json`` (an illustrative chain, NOT JPL's).
``mavlink``     the message codec: joints in DEBUG_FLOAT_ARRAY, object poses in ATT_POS_MOCAP, joint targets in
                SET_ACTUATOR_CONTROL_TARGET, signing.
``simulator``   streams HEARTBEAT at 1 Hz and the six joint angles at a fixed rate: scripted, or the
                MuJoCo limb of ``physics`` driven by the joint targets it receives.
``physics``     the limb, its gripper, a box and a platform in MuJoCo.
``ik``          inverse kinematics with orientation on MuJoCo's Jacobians.
``control``     the bridge's controller: Cartesian setpoints → IK → joint targets, with limits and a watchdog.
``bridge``      receives joints and mocap, computes the tool pose, publishes ``state`` and link ``status``.
``teleop``      timed Cartesian setpoints and a scripted operator that plays them.
``rig``         limb, bridge and controller in lockstep over real MAVLink frames (tests, benchmarks).
"""
