"""A board on a UART: the serial link (frame format: :mod:`hil.serial.framing`; message types and
their DBC binding: :mod:`hil.serial.link`; the stream codec: :mod:`hil.serial.stream`; the UART
budget: :mod:`hil.serial.budget`), its transport (byte ports: :mod:`hil.serial.port`; the python-can
bus over a port: :mod:`hil.serial.serial_bus`; counters: :mod:`hil.serial.stats`), the bridge
between the link and the CAN bench (:mod:`hil.serial.bridge`; its SecOC end for the board's run
control: :mod:`hil.serial.run_control`), the board emulator that serves the
integer board over a serial port (:mod:`hil.serial.board`), and the processor in the loop (the C
link :mod:`hil.serial.clink`, the firmware image :mod:`hil.serial.firmware`, QEMU
:mod:`hil.serial.qemu`, :mod:`hil.serial.pil`, :mod:`hil.serial.target_vectors`).
"""
