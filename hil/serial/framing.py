"""Frame format of the serial link: CRC-16, COBS byte framing, one frame to and from wire bytes.

The two bottom layers of the link (the full description and the decisions are in
``docs/serial-link.md``; the message types are :mod:`hil.serial.link`, the stream ends
:mod:`hil.serial.stream`, the UART budget :mod:`hil.serial.budget`):

1. **Byte framing: COBS** (Consistent Overhead Byte Stuffing) with a ``0x00``
   delimiter before and after every frame.  The encoded frame contains no zero byte, so a
   receiver that lost sync (noise, a cable plugged in mid-frame, a board reset)
   resynchronises at the next ``0x00``: at most one frame is lost.  Overhead is
   one byte per started 254 bytes plus the two delimiters.
2. **Frame**: ``type:u8 | seq:u8 | ack:u8 | len:u8 | payload[len] | crc:u16 big-endian``
   (link version 2; ``len`` = payload bytes, checked against the decoded length, so a lost
   trailing byte can never pass as a shorter frame, see docs/serial-link.md).
   ``seq`` counts the sender's frames modulo 256 (gaps = lost frames); ``ack``
   is the ``seq`` of the last frame the sender received from the other side
   (the bridge matches a command to the feedback that caused it and measures
   the round trip with it).  ``crc`` is **CRC-16/CCITT-FALSE** (poly 0x1021,
   init 0xFFFF, no reflection, xorout 0; check value 0x29B1 over ``b"123456789"``)
   computed over type, seq, ack, len and payload.

Pure bytes-in / bytes-out (no I/O).  Lengths are in bytes.
"""
from __future__ import annotations

from binascii import crc_hqx as _crc_hqx
from dataclasses import dataclass

from cobs import cobs as _cobs

__all__ = [
    "CRC16_POLY", "CRC16_INIT", "CRC16_CHECK", "crc16_ccitt_false",
    "FramingError", "CrcError", "cobs_encode", "cobs_decode", "cobs_max_encoded_len",
    "HEADER_LEN", "CRC_LEN", "MAX_PAYLOAD", "MAX_RAW_LEN", "MAX_ENCODED_LEN", "DELIMITER", "LINK_VERSION",
    "Frame", "encode_frame", "decode_frame", "wire_len",
]

# --------------------------------------------------------------------------- CRC-16

#: CRC-16/CCITT-FALSE parameters (Rocksoft model): width 16, poly 0x1021, init 0xFFFF,
#: refin = refout = False, xorout 0x0000, check 0x29B1, residue 0x0000.
CRC16_POLY = 0x1021
CRC16_INIT = 0xFFFF
CRC16_CHECK = 0x29B1


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = CRC16_INIT) -> int:
    """CRC-16/CCITT-FALSE of ``data``; ``crc`` continues a running CRC.

    Library, not hand-written: the standard library's ``binascii.crc_hqx`` is the CRC-CCITT
    (poly 0x1021, MSB first, no reflection, no xorout) with the start value as argument, so
    ``crc_hqx(data, 0xFFFF)`` is CRC-16/CCITT-FALSE.  It replaced a table-driven Python loop:
    0.11 vs 0.88 us over a FEEDBACK frame's 11 bytes (``python benchmarks/bench_link_codec.py``),
    equal on 12 000 vectors (``tests/serial/test_link_libraries.py``).  The firmware's C link
    keeps its table (link.c); the two are compared byte for byte by tests/serial/test_clink.py.
    """
    return _crc_hqx(data, crc)


# --------------------------------------------------------------------------- COBS


class FramingError(ValueError):
    """A byte string that is not a valid COBS block / frame."""


class CrcError(FramingError):
    """A well-formed COBS block whose CRC-16 does not match."""


def cobs_encode(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data`` (no delimiter appended); the result contains no zero byte.

    Cheshire & Baker's encoding: a run of 254 non-zero bytes closes a block with
    code 0xFF, and no empty block is added when the data ends right there, so the
    output length is len(data) + max(1, ceil(len(data) / 254)) at most.

    Library, not hand-written: the maintained ``cobs`` package (its C extension), 15x faster
    than the hand-written loop it replaced (0.07 vs 1.09 us per 13-byte frame, ``python
    benchmarks/bench_link_codec.py``) and byte-identical to it on 12 500 vectors (empty input,
    zeros, 253/254/255/508/509-byte runs, random data; ``tests/serial/test_link_libraries.py``,
    which keeps the hand-written code as the oracle).
    """
    return _cobs.encode(data)


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Inverse of :func:`cobs_encode` (``data`` without delimiter); raises :class:`FramingError`.

    A strict wrapper of the ``cobs`` package's decoder: the package returns ``b""`` for an
    empty block, which is not the encoding of anything (``cobs_encode(b"")`` is ``01``), so
    the wrapper refuses it; every other block is accepted or refused exactly as by the
    hand-written decoder it replaced (12 500 valid and mutated blocks; 0.08 vs 0.82 us per
    14-byte block), the package's ``DecodeError`` becoming :class:`FramingError`.
    """
    if not data:
        raise FramingError("empty COBS block")
    try:
        return _cobs.decode(data)
    except _cobs.DecodeError as e:
        raise FramingError(f"invalid COBS block: {e}") from None


def cobs_max_encoded_len(n: int) -> int:
    """Worst-case COBS output length for ``n`` input bytes (no delimiter): n + max(1, ceil(n/254))."""
    return n + max(1, -(-n // 254))


# --------------------------------------------------------------------------- frames

HEADER_LEN = 4          # type, seq, ack, len
CRC_LEN = 2
#: Largest payload: a CAN FD data field.  Classic CAN frames use at most 8.
MAX_PAYLOAD = 64
MAX_RAW_LEN = HEADER_LEN + MAX_PAYLOAD + CRC_LEN
#: Longest encoded frame the receiver accepts before declaring overflow (excl. delimiter).
MAX_ENCODED_LEN = cobs_max_encoded_len(MAX_RAW_LEN)
DELIMITER = b"\x00"
#: Version carried in the HELLO payload; a receiver refuses (counts) other versions.
#: 2: explicit length byte (version 1 delivered a frame whose CRC low byte is 0 one byte short
#: when its last wire byte was lost).
LINK_VERSION = 2


@dataclass(frozen=True)
class Frame:
    """One link frame (decoded): message type, sequence number, ack, payload bytes."""
    type: int
    seq: int
    ack: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        for name in ("type", "seq", "ack"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= 0xFF:
                raise ValueError(f"frame {name} must be an integer in 0..255, got {v!r}")
        if len(self.payload) > MAX_PAYLOAD:
            raise ValueError(f"frame payload is {len(self.payload)} bytes, at most {MAX_PAYLOAD} allowed")


def encode_frame(frame: Frame) -> bytes:
    """Frame -> wire bytes: 0x00 + COBS(type seq ack len payload crc16) + 0x00.

    The leading delimiter ends whatever noise reached the line since the last
    frame, so that noise on an idle line costs no frame; back to back frames
    thus have an empty block (``00 00``) between them, which receivers ignore.
    """
    raw = bytes((frame.type, frame.seq, frame.ack, len(frame.payload))) + bytes(frame.payload)
    crc = crc16_ccitt_false(raw)
    return DELIMITER + cobs_encode(raw + bytes((crc >> 8, crc & 0xFF))) + DELIMITER


def decode_frame(block: bytes | bytearray) -> Frame:
    """One COBS block (without delimiter) -> Frame; raises :class:`FramingError` or :class:`CrcError`."""
    raw = cobs_decode(block)
    if len(raw) < HEADER_LEN + CRC_LEN:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than header + CRC ({HEADER_LEN + CRC_LEN})")
    if len(raw) > MAX_RAW_LEN:
        raise FramingError(f"frame of {len(raw)} bytes exceeds {MAX_RAW_LEN}")
    if crc16_ccitt_false(raw) != 0:          # residue of CRC-16/CCITT-FALSE with the CRC appended is 0
        raise CrcError("CRC-16 mismatch")
    if raw[3] != len(raw) - HEADER_LEN - CRC_LEN:   # truncated (or padded) under a good CRC
        raise FramingError(f"length field {raw[3]} but {len(raw) - HEADER_LEN - CRC_LEN} payload bytes")
    return Frame(raw[0], raw[1], raw[2], bytes(raw[HEADER_LEN:-CRC_LEN]))


def wire_len(payload_len: int) -> int:
    """Bytes on the wire for one frame with ``payload_len`` payload bytes (worst case, both delimiters)."""
    if not 0 <= payload_len <= MAX_PAYLOAD:
        raise ValueError(f"payload length must be in 0..{MAX_PAYLOAD}, got {payload_len!r}")
    return cobs_max_encoded_len(HEADER_LEN + payload_len + CRC_LEN) + 2 * len(DELIMITER)
