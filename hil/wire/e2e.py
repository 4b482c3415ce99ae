"""AUTOSAR E2E profile 2 protection of the bench frames: the table-driven CRC-8H2F.

Byte 0 of every frame is CRC-8H2F (poly 0x2F, init 0xFF, final xor 0xFF) over bytes
1..DLC-1 followed by the message's DataIDList[alive counter]; equal to
:func:`cantools.autosar.compute_profile2_crc` (tests/wire/test_protocol.py, with the AUTOSAR
SWS known answers).  Hand-written because it is faster than crccheck on 6-byte bodies and
proven equal.
"""
from __future__ import annotations

__all__ = ["crc8_h2f", "e2e_p2_crc"]

_POLY = 0x2F


def _make_table() -> tuple[int, ...]:
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ _POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t.append(c)
    return tuple(t)


_CRC_TABLE = _make_table()


def crc8_h2f(data: bytes | bytearray | memoryview, crc: int = 0xFF) -> int:
    """CRC-8H2F without final xor: returns the register after ``data``, starting from ``crc``."""
    t = _CRC_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc


def e2e_p2_crc(body: bytes | bytearray | memoryview, data_id: int) -> int:
    """AUTOSAR E2E profile 2 CRC of a frame whose bytes 1..DLC-1 are ``body``.

    CRC-8H2F (init 0xFF, final xor 0xFF) over ``body`` then ``data_id``; equal to
    ``cantools.autosar.compute_profile2_crc(b"\\0" + body, data_id)``.
    """
    t = _CRC_TABLE
    crc = 0xFF
    for b in body:
        crc = t[crc ^ b]
    return t[crc ^ data_id] ^ 0xFF
