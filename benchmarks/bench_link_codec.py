"""Serial link codec: the libraries against the hand-written code they replaced (issue 14 item 7).

Run:  python benchmarks/bench_link_codec.py [--n 200000]

Per call, best of 5 repeats, on a FEEDBACK frame as it crosses the link (13 raw bytes:
type seq ack len + 7-byte payload + CRC-16, COBS-encoded 14 bytes): COBS encode and decode
(``cobs`` package behind hil.serial.framing's strict wrapper vs the hand-written loops, kept as
the oracle in tests/serial/test_link_libraries.py), CRC-16/CCITT-FALSE (``binascii.crc_hqx``
vs the table-driven loop), and a whole frame (encode_frame + decode_frame) with the link as
it is now.
"""
from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "serial"))

from hil.serial.framing import (Frame, cobs_decode, cobs_encode, crc16_ccitt_false, decode_frame,  # noqa: E402
                                encode_frame)
from hil.serial.link import MessageType  # noqa: E402
from test_link_libraries import ref_cobs_decode, ref_cobs_encode, ref_crc16  # noqa: E402

_T = [0] * 256
for _b in range(256):
    _c = _b << 8
    for _ in range(8):
        _c = ((_c << 1) ^ 0x1021) if _c & 0x8000 else (_c << 1)
    _T[_b] = _c & 0xFFFF
_T = tuple(_T)


def table_crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """The table-driven loop that was hil.serial.link.crc16_ccitt_false."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _T[(crc >> 8) ^ b]
    return crc


def per_call_us(fn, n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200_000, help="calls per repeat")
    a = ap.parse_args(argv)
    frame = Frame(int(MessageType.FEEDBACK), 5, 9, bytes((0x3C, 0x05, 0, 0x10, 0x27, 0, 0)))
    wire = encode_frame(frame)
    block = wire[1:-1]
    raw = cobs_decode(block)
    assert len(raw) == 13 and ref_cobs_encode(raw) == cobs_encode(raw) == block
    assert table_crc16(raw[:-2]) == ref_crc16(raw[:-2]) == crc16_ccitt_false(raw[:-2])
    rows = [
        ("COBS encode 13 B", lambda: ref_cobs_encode(raw), lambda: cobs_encode(raw)),
        ("COBS decode 14 B", lambda: ref_cobs_decode(block), lambda: cobs_decode(block)),
        ("CRC-16 11 B", lambda: table_crc16(raw[:-2]), lambda: crc16_ccitt_false(raw[:-2])),
    ]
    print(f"{'':18s} {'hand-written':>13s} {'library':>9s} {'ratio':>6s}   (us per call, best of 5 x {a.n})")
    for name, hand, lib in rows:
        th, tl = per_call_us(hand, a.n), per_call_us(lib, a.n)
        print(f"{name:18s} {th:13.3f} {tl:9.3f} {th / tl:5.1f}x")
    print(f"{'frame encode':18s} {'':13s} {per_call_us(lambda: encode_frame(frame), a.n):9.3f}")
    print(f"{'frame decode':18s} {'':13s} {per_call_us(lambda: decode_frame(block), a.n):9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
