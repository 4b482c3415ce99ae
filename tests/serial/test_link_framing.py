"""Issue 13 item 10: the framing defect (a lost last byte passing as a shorter frame), replays,
and the fuzz of the Python link (10^6 frames in the slow set, 20 000 by default)."""
from __future__ import annotations

import random

import pytest

from hil.serial.framing import (Frame, FramingError, cobs_decode, cobs_encode, crc16_ccitt_false,
                                decode_frame, encode_frame)
from hil.serial.link import ROLE_BOARD, MessageType
from hil.serial import linkfuzz as lf
from hil.serial.stream import REPLAY_WINDOW, FrameEncoder, StreamDecoder


def _frames_with_crc_low_byte_zero(n: int, seed: int = 0):
    """Frames whose CRC-16 ends in 0x00: the ones version 1 delivered one byte short."""
    rng = random.Random(seed)
    out = []
    i = 0
    while len(out) < n:
        f = Frame(int(MessageType.FEEDBACK), i & 0xFF, 0, rng.randbytes(6))
        i += 1
        raw = encode_frame(f)
        if cobs_decode(raw[1:-1])[-1] == 0:
            out.append((f, raw))
    return out


def test_a_lost_last_wire_byte_is_never_delivered_as_a_shorter_frame():
    """Version 1 delivered 69 of 69 such frames (this test, on the old link): now 0."""
    cases = _frames_with_crc_low_byte_zero(200)
    for f, wire in cases:
        assert wire[-2] == 0x01                      # COBS code of the implicit trailing zero
        dec = StreamDecoder()
        assert dec.feed(wire[:-2] + b"\x00") == [], f"truncated frame delivered: {f}"
        assert dec.stats.framing_errors == 1 and dec.stats.resyncs == 1


def test_the_length_field_is_checked_under_a_good_crc():
    """A block whose CRC is right but whose len field disagrees is a framing error."""
    raw = bytes((1, 0, 0, 5)) + b"abcd"              # says 5 payload bytes, carries 4
    crc = crc16_ccitt_false(raw)
    block = cobs_encode(raw + bytes((crc >> 8, crc & 0xFF)))
    with pytest.raises(FramingError, match="length field"):
        decode_frame(block)


def test_a_replayed_frame_is_dropped_and_counted_not_lost():
    """Version 1 delivered each replay and added 255 to frames_lost."""
    enc = FrameEncoder()
    a, b, c = (enc.encode(MessageType.COMMAND, bytes([i] * 7)) for i in range(3))
    dec = StreamDecoder()
    got = dec.feed(a + b + b + a + c)
    assert [f.seq for f in got] == [0, 1, 2]
    assert dec.stats.replays == 2 and dec.stats.frames_lost == 0 and dec.stats.seq_gaps == 0


def test_replay_window_edges_and_recovery_after_an_aliasing_gap():
    enc = FrameEncoder()
    wires = [enc.encode(MessageType.STATUS, bytes([i & 0xFF])) for i in range(300)]
    dec = StreamDecoder()
    dec.feed(b"".join(wires[:40]))                   # seq 0..39 accepted
    dec.feed(wires[40 - REPLAY_WINDOW])           # the oldest seq of the window: replay
    assert dec.stats.replays == 1
    dec.feed(wires[40 - REPLAY_WINDOW - 1])       # one older: taken as a (huge) forward gap
    assert dec.stats.replays == 1 and dec.stats.frames == 41
    # a true gap of 250 frames aliases onto the window: at most REPLAY_WINDOW frames more are lost
    d2 = StreamDecoder()
    d2.feed(wires[0])
    got = d2.feed(b"".join(wires[251:300]))
    assert d2.stats.replays <= REPLAY_WINDOW and got and got[-1].seq == 299 & 0xFF


def test_a_repeated_hello_is_a_replay_but_a_restart_hello_is_not():
    enc = FrameEncoder()
    h = enc.hello(ROLE_BOARD)
    dec = StreamDecoder()
    dec.feed(h + h)
    assert dec.stats.hellos == 1 and dec.stats.replays == 1
    dec.feed(enc.encode(MessageType.COMMAND, b"x") + FrameEncoder().hello(ROLE_BOARD))
    assert dec.stats.hellos == 2                     # restarted peer: seq 0 again, accepted


def _fuzz(n: int, seed: int) -> None:
    s = lf.make_stream(n, seed=seed)
    dec = StreamDecoder()
    got = []
    for i in range(0, len(s.wire), 4096):
        got += dec.feed(s.wire[i:i + 4096])
    v = lf.judge(s, got)
    assert v.ok, (v, dec.stats)
    assert dec.stats.replays >= s.counts["duplicate"]      # every replay within the window dropped
    assert v.delivered >= s.counts["clean"]


def test_fuzz_python_link_20k_frames():
    _fuzz(20_000, seed=12)


@pytest.mark.slow
def test_fuzz_python_link_one_million_frames():
    _fuzz(1_000_000, seed=13)
