"""A simulated ATHLETE limb over MAVLink 2 (UDP) and the bridge that publishes its tool pose.

``kinematics``  the limb chain read from ``limb.json`` (an illustrative chain, NOT JPL's).
``mavlink``     the message codec: joints in DEBUG_FLOAT_ARRAY, object poses in ATT_POS_MOCAP, signing.
``simulator``   streams HEARTBEAT at 1 Hz and the six joint angles at a fixed rate.
``bridge``      receives them, computes the tool pose, publishes ``state`` and link ``status``.
"""
