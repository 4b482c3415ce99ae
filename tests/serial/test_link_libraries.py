"""The link's COBS and CRC-16 come from libraries (``cobs``, ``binascii.crc_hqx``): proof
that they equal the hand-written code they replaced (issue 14 item 7).

The hand-written codec of hil/serial/link.py (before the switch) is kept here, verbatim, as
the oracle; the published COBS vectors and crccheck's CRC (tests/serial/test_serial_link.py)
are the independent checks.  Over 12 000 vectors each: encoder output byte-identical, decoder
output identical and the same blocks refused (FramingError).
"""
from __future__ import annotations

import random

import pytest

from hil.serial.framing import CRC16_CHECK, FramingError, cobs_decode, cobs_encode, crc16_ccitt_false


# --------------------------------------------------------------- the hand-written oracle

def ref_cobs_encode(data: bytes) -> bytes:
    out = bytearray([0])
    code_idx, code, n = 0, 1, len(data)
    for i, b in enumerate(data):
        if b == 0:
            out[code_idx] = code
            code_idx = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF and i + 1 < n:
                out[code_idx] = code
                code_idx = len(out)
                out.append(0)
                code = 1
    out[code_idx] = code
    return bytes(out)


def ref_cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i, n = 0, len(data)
    if n == 0:
        raise FramingError("empty COBS block")
    while i < n:
        code = data[i]
        if code == 0:
            raise FramingError("zero byte")
        end = i + code
        if end > n:
            raise FramingError("code runs past the end")
        chunk = data[i + 1:end]
        if 0 in chunk:
            raise FramingError("zero byte")
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def ref_crc16(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --------------------------------------------------------------- vectors

EDGE = [b"", b"\x00", b"\x00" * 2, b"\x00" * 300, b"\x01", b"\xff" * 13]
for n in (253, 254, 255, 256, 507, 508, 509, 762):
    EDGE += [b"\x01" * n, b"\xff" * n, b"\x01" * n + b"\x00", b"\x00" + b"\x01" * n,
             bytes((i % 255) + 1 for i in range(n))]


def plain_vectors(count: int, seed: int) -> list[bytes]:
    """EDGE, then random data: lengths 0..700 weighted to the frame sizes, zero densities 0..1."""
    rng = random.Random(seed)
    out = list(EDGE)
    while len(out) < count:
        n = rng.choice([0, 1, 2, 6, 13, 17, 70, 253, 254, 255, 508, 509, rng.randrange(0, 700)])
        p0 = rng.choice([0.0, 0.02, 0.1, 0.5, 1.0])
        out.append(bytes(0 if rng.random() < p0 else rng.randrange(1, 256) for _ in range(n)))
    return out


def mutate(block: bytes, rng: random.Random) -> bytes:
    """A valid COBS block, unchanged or with one byte overwritten, deleted or inserted."""
    e = bytearray(block)
    k = rng.randrange(4)
    if k == 1 and e:
        e[rng.randrange(len(e))] = rng.choice([0, 1, 0xFF, rng.randrange(256)])
    elif k == 2 and e:
        del e[rng.randrange(len(e))]
    elif k == 3:
        e.insert(rng.randrange(len(e) + 1), rng.choice([0, 1, 0xFF, rng.randrange(256)]))
    return bytes(e)


def outcome(decode, block: bytes):
    try:
        return decode(block)
    except FramingError:
        return "refused"


# --------------------------------------------------------------- the proofs

def test_cobs_encoder_is_byte_identical_to_the_hand_written_one_on_12k_vectors():
    vecs = plain_vectors(12_500, seed=14)
    assert len(vecs) >= 12_000
    diff = [v for v in vecs if cobs_encode(v) != ref_cobs_encode(v)]
    assert diff == []


def test_cobs_decoder_accepts_and_refuses_exactly_as_the_hand_written_one_on_12k_blocks():
    rng = random.Random(7)
    blocks = [mutate(ref_cobs_encode(v), rng) for v in plain_vectors(12_500, seed=15)]
    blocks += [b"", b"\x00", b"\x01", b"\x02", b"\xff", b"\xff" + b"\x01" * 254 + b"\x01"]
    n_refused = n_ok = 0
    for blk in blocks:
        got, want = outcome(cobs_decode, blk), outcome(ref_cobs_decode, blk)
        assert got == want, blk.hex()
        n_refused += got == "refused"
        n_ok += got != "refused"
    assert n_refused > 3000 and n_ok > 6000          # both branches well exercised


def test_the_strict_wrapper_refuses_the_empty_block_the_package_accepts():
    from cobs import cobs
    assert cobs.decode(b"") == b""                   # the package's leniency the wrapper closes
    with pytest.raises(FramingError, match="empty"):
        cobs_decode(b"")
    with pytest.raises(FramingError, match="invalid COBS"):
        cobs_decode(b"\x05\x11")


def test_crc16_is_the_hand_written_crc_on_12k_vectors_and_continues_a_running_crc():
    vecs = plain_vectors(12_000, seed=16)
    assert all(crc16_ccitt_false(v) == ref_crc16(v) for v in vecs)
    rng = random.Random(3)
    for v in vecs[:2000]:
        k = rng.randrange(len(v) + 1)
        assert crc16_ccitt_false(v[k:], crc16_ccitt_false(v[:k])) == ref_crc16(v)
    assert crc16_ccitt_false(memoryview(b"123456789")) == CRC16_CHECK
