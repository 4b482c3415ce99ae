"""The CAN wire: the DBC (``backlash.dbc``, the one home of every frame layout, flag bit and
enumeration), the codec's struct layouts derived from it (:mod:`hil.wire.layout`), the fast
E2E codec and receivers (:mod:`hil.wire.protocol`), the bus load (:mod:`hil.wire.busload`),
the transports behind python-can's factory (:mod:`hil.wire.transport`, among them
``udp_loopback``) and the recorder of every frame (:mod:`hil.wire.recorder`).  Nothing here
knows the control loop.
"""
