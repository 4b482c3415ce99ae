"""The C serial link (firmware_model/c/link) against the Python link, natively, from Python.

Every test here runs twice: in this process on the plain native build, and once more in a
child pytest under ASan + UBSan (``test_everything_again_under_the_sanitizers``, which sets
``BACKLASH_CLINK_SANITIZE=1``): an out-of-bounds access or a signed overflow in the parser
then aborts the child, and that test fails with the sanitizer's report.

Differential: the C receiver must deliver exactly the frames the Python receiver delivers
and agree with it on every counter, for arbitrary bytes (hypothesis) and for the fuzz
streams of :mod:`hil.serial.linkfuzz` (random, truncated, duplicated, bit-flipped frames);
the oracle of that module judges the deliveries against what was sent.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.serial.framing import CRC16_CHECK, MAX_PAYLOAD, Frame, encode_frame
from hil.serial.link import MessageType
from hil.serial import linkfuzz as lf
from hil.serial.stream import FrameEncoder, StreamDecoder

pytestmark = pytest.mark.needs("cc")
SANITIZE = os.environ.get("BACKLASH_CLINK_SANITIZE") == "1"


def _dec():
    from hil.serial.clink import CStreamDecoder
    return CStreamDecoder(sanitize=SANITIZE)


def _both(stream: bytes, cuts: list[int]):
    c, p = _dec(), StreamDecoder()
    gc, gp, pos, k = [], [], 0, 0
    while pos < len(stream):
        n = cuts[k % len(cuts)]
        gc += c.feed(stream[pos:pos + n])
        gp += p.feed(stream[pos:pos + n])
        pos += n
        k += 1
    return gc, gp, c.stats, p.stats


def test_crc_and_encoder_are_the_python_ones():
    from hil.serial.clink import c_crc16, c_encode
    assert c_crc16(b"123456789", SANITIZE) == CRC16_CHECK == 0x29B1
    for n in (0, 1, 6, 8, 63, 64):
        payload = bytes((i * 7) & 0xFF for i in range(n))
        f = Frame(int(MessageType.STATUS), 200, 17, payload)
        assert c_encode(f.type, f.seq, f.ack, payload, SANITIZE) == encode_frame(f)
    assert c_encode(1, 0, 0, bytes(65), SANITIZE) == b""          # refused, nothing framed


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600), st.lists(st.integers(1, 97), min_size=1, max_size=8))
def test_arbitrary_bytes_same_frames_and_counters(data, cuts):
    gc, gp, sc, sp = _both(data, cuts)
    assert gc == gp and sc == sp


frames = st.builds(lambda t, a, p: (t, a, p), st.sampled_from([int(t) for t in MessageType]),
                   st.integers(0, 255), st.binary(max_size=MAX_PAYLOAD))
edits = st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255), st.sampled_from(("flip", "set", "del",
                                                                                          "ins", "dup"))),
                 max_size=6)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames, min_size=1, max_size=20), edits, st.lists(st.integers(1, 64), min_size=1, max_size=4))
def test_edited_frame_streams_same_frames_and_counters(fs, ed, cuts):
    """Valid frames of one sender, then random byte edits (flip, overwrite, delete, insert, duplicate)."""
    enc = FrameEncoder()
    wire = bytearray()
    for t, a, p in fs:
        enc.ack = a
        wire += enc.encode(t, p)
    for pos, v, op in ed:
        i = pos % len(wire)
        if op == "flip":
            wire[i] ^= 1 << (v & 7)
        elif op == "set":
            wire[i] = v
        elif op == "del":
            del wire[i]
        elif op == "ins":
            wire.insert(i, v)
        else:
            wire[i:i] = wire[i:i + v % 40]
    gc, gp, sc, sp = _both(bytes(wire), cuts)
    assert gc == gp and sc == sp


def test_overlong_runs_never_overflow_the_buffer():
    """5000 non-zero bytes, then a frame: overflow counted once, the frame decodes (ASan: no overrun)."""
    noise = bytes((i * 37) % 255 + 1 for i in range(5000))
    good = FrameEncoder().encode(MessageType.HEARTBEAT, b"\x2a")
    gc, gp, sc, sp = _both(noise + good, [1, 7, 100])
    assert [f.payload for f in gc] == [b"\x2a"] and sc == sp and sc.overflows == 1


def _fuzz(n: int, seed: int, differential: bool) -> None:
    s = lf.make_stream(n, seed=seed)
    c = _dec()
    got = []
    for i in range(0, len(s.wire), 65536):
        got += c.feed(s.wire[i:i + 65536])
    v = lf.judge(s, got)
    assert v.ok, (v, c.stats)
    if differential:
        p = StreamDecoder()
        assert p.feed(s.wire) == got and p.stats == c.stats


def test_fuzz_c_link_100k_frames():
    _fuzz(100_000, seed=21, differential=True)


@pytest.mark.slow
def test_fuzz_c_link_one_million_frames():
    _fuzz(1_000_000, seed=22, differential=True)


def _again_sanitized(marks: str) -> None:
    """This file once more in a child pytest with ASan + UBSan preloaded and the sanitizer build."""
    from firmware_model.c_build import run_sanitized
    here = str(Path(__file__).resolve())
    r = run_sanitized([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", marks,
                       here], env={"BACKLASH_CLINK_SANITIZE": "1"}, cwd=str(Path(here).parents[2]), timeout=1200)
    tail = (r.stdout + r.stderr)[-4000:]
    assert r.returncode == 0, tail
    assert "passed" in r.stdout and "AddressSanitizer" not in r.stderr and "runtime error" not in r.stderr, tail


@pytest.mark.skipif(SANITIZE, reason="this is the sanitized run itself")
def test_everything_again_under_the_sanitizers():
    _again_sanitized("not slow")


@pytest.mark.slow
@pytest.mark.skipif(SANITIZE, reason="this is the sanitized run itself")
def test_one_million_frames_again_under_the_sanitizers():
    _again_sanitized("slow")
