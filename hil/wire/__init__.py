"""The CAN wire: the DBC (``backlash.dbc``, the one home of every frame layout, flag bit and
enumeration; loaded by :mod:`hil.wire.dbc`), the codec's struct layouts derived from it
(:mod:`hil.wire.layout`), the E2E CRC (:mod:`hil.wire.e2e`), the fast codec
(:mod:`hil.wire.protocol`), senders and receivers (:mod:`hil.wire.endpoint`), authenticated run
control (SecOC, :mod:`hil.wire.secoc`), the bus load (:mod:`hil.wire.busload`), the transports
behind python-can's factory (:mod:`hil.wire.transport`; the hub-less, authenticated
``udp_loopback`` bus in :mod:`hil.wire.udp_loopback`) and the recorder of every frame
(:mod:`hil.wire.recorder`).  Nothing here knows the control loop.
"""
