"""A board on a UART: the serial link (COBS framing, CRC-16, seq/ack; :mod:`hil.serial.link`),
the bridge between the link and the CAN bench (:mod:`hil.serial.bridge`) and the board
emulator that serves the integer board over a serial port (:mod:`hil.serial.board`).
"""
