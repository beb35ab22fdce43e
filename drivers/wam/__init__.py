"""Barrett WAM over CAN: the puck protocol codec, WAM kinematics, a puck simulator and the adapter.

``codec``       pure bytes ↔ values for every frame layout the adapter and simulator use.
``kinematics``  the 4- and 7-DOF WAM (DH tables and the j2mp motor↔joint transmission of libbarrett).
``simulator``   pucks 1–7 and hand pucks on a python-can bus, answering GET/SET and position polls.
``adapter``     wakes and identifies the pucks, polls positions at 500 Hz, publishes the effector state.
"""
