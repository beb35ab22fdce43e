"""Barrett WAM over CAN: the puck protocol codec, WAM kinematics, a puck simulator, the adapter and its controller.

``codec``       pure bytes ↔ values for every frame layout the adapter and simulator use.
``kinematics``  the 4- and 7-DOF WAM (DH tables and the j2mp motor↔joint transmission of libbarrett).
``model``       the 7-DOF WAM as MJCF from libbarrett's configuration, on a table with objects.
``physics``     that model in MuJoCo: torques in, joints out, under gravity, with an operator and grasps.
``simulator``   pucks 1–7 and hand pucks on a python-can bus, answering GET/SET and position polls;
                the arm is scripted or the physics.
``ik``          inverse kinematics with orientation on MuJoCo's Jacobians.
``control``     the host-side impedance loop: gravity compensation, watchdog, e-stop, limits.
``adapter``     wakes and identifies the pucks, polls positions at 500 Hz, publishes the effector state
                and (with a controller) sends packed torques.
``lockstep``    adapter, controller and physics simulator in lockstep over the real frames.
"""
