"""The CAN wire: the DBC (``backlash.dbc``, the one home of every frame layout), the fast
E2E codec and receivers built from it (:mod:`hil.wire.protocol`), the transports behind
python-can's factory (:mod:`hil.wire.transport`, among them ``udp_loopback``) and the
recorder of every frame (:mod:`hil.wire.recorder`).  Nothing here knows the control loop.
"""
