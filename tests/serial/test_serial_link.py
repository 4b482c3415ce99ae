"""Serial link framing: CRC-16/CCITT-FALSE, COBS, frames, the stream decoder, baud budget.

Expected values come from published references (the CRC catalogue's check value,
the COBS paper / Wikipedia vectors) or an independent implementation (crccheck),
never from the code under test.
"""
from __future__ import annotations

import itertools

import pytest
from crccheck.crc import Crc16CcittFalse
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hil.serial.budget import STANDARD_BAUDS, baud_budget, pick_baud, required_baud
from hil.serial.framing import (CRC16_CHECK, MAX_ENCODED_LEN, MAX_PAYLOAD, Frame, FramingError, cobs_decode,
                                cobs_encode, cobs_max_encoded_len, crc16_ccitt_false, decode_frame,
                                encode_frame, wire_len)
from hil.serial.link import CAN_NAMES, DOWN, ROLE_BOARD, UP, LinkMap, MessageType
from hil.serial.stream import FrameEncoder, StreamDecoder

# ----------------------------------------------------------------------------- CRC-16


def test_crc16_published_check_value():
    # CRC catalogue, CRC-16/IBM-3740 (alias CCITT-FALSE): check = 0x29B1 over "123456789"
    assert crc16_ccitt_false(b"123456789") == 0x29B1 == CRC16_CHECK
    assert crc16_ccitt_false(b"") == 0xFFFF


@given(st.binary(max_size=200))
def test_crc16_matches_independent_implementation(data):
    assert crc16_ccitt_false(data) == Crc16CcittFalse.calc(data)


def test_crc16_running_equals_one_shot():
    a, b = b"backlash", b"-compensation"
    assert crc16_ccitt_false(b, crc16_ccitt_false(a)) == crc16_ccitt_false(a + b)


def _raw_frame():
    f = encode_frame(Frame(MessageType.FEEDBACK, 17, 3, bytes(range(1, 9))))
    return bytearray(cobs_decode(f[1:-1]))


def test_crc16_detects_every_single_and_double_bit_error():
    raw = _raw_frame()
    nbits = len(raw) * 8
    assert crc16_ccitt_false(raw) == 0            # residue with the CRC appended
    for i in range(nbits):
        bad = bytearray(raw)
        bad[i // 8] ^= 0x80 >> (i % 8)
        assert crc16_ccitt_false(bad) != 0, f"bit {i} flip undetected"
    for i, j in itertools.combinations(range(nbits), 2):
        bad = bytearray(raw)
        bad[i // 8] ^= 0x80 >> (i % 8)
        bad[j // 8] ^= 0x80 >> (j % 8)
        assert crc16_ccitt_false(bad) != 0, f"bits {i},{j} flip undetected"


def test_crc16_detects_every_burst_up_to_16_bits():
    raw = _raw_frame()
    nbits = len(raw) * 8
    value = int.from_bytes(raw, "big")
    for length in range(1, 17):
        for pattern in (1 << (length - 1)) | 1, (1 << length) - 1:   # burst ends set
            for shift in range(nbits - length + 1):
                bad = (value ^ (pattern << shift)).to_bytes(len(raw), "big")
                assert crc16_ccitt_false(bad) != 0


# ----------------------------------------------------------------------------- COBS

# Published vectors (Cheshire & Baker 1999; Wikipedia "Consistent Overhead Byte Stuffing")
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255))),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize("plain, encoded", COBS_VECTORS)
def test_cobs_published_vectors(plain, encoded):
    assert cobs_encode(plain) == encoded
    assert cobs_decode(encoded) == plain


@given(st.binary(max_size=700))
def test_cobs_round_trip_no_zero_and_length_bound(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= cobs_max_encoded_len(len(data))
    assert cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"", b"\x05\x11\x22", b"\x03\x11\x00", b"\x00"])
def test_cobs_decode_rejects_malformed(bad):
    with pytest.raises(FramingError):
        cobs_decode(bad)


# ----------------------------------------------------------------------------- frames

frames = st.builds(Frame,
                   type=st.sampled_from([int(t) for t in MessageType]),
                   seq=st.integers(0, 255), ack=st.integers(0, 255),
                   payload=st.binary(max_size=MAX_PAYLOAD))


@given(frames)
def test_frame_round_trip(frame):
    wire = encode_frame(frame)
    assert wire[0] == 0 and wire[-1] == 0 and 0 not in wire[1:-1]
    assert len(wire) <= wire_len(len(frame.payload))
    assert decode_frame(wire[1:-1]) == frame


def test_frame_rejects_bad_fields():
    with pytest.raises(ValueError, match="seq"):
        Frame(1, 256, 0)
    with pytest.raises(ValueError, match="payload"):
        Frame(1, 0, 0, bytes(MAX_PAYLOAD + 1))


def test_wire_len_of_a_classic_can_frame():
    # 4 header + 8 data + 2 CRC = 14 raw bytes -> 15 COBS bytes -> 17 with both delimiters
    assert wire_len(8) == 17
    assert len(encode_frame(Frame(1, 0, 0, b"\xff" * 8))) == 17


def _is_free_of_frames(garbage: bytes) -> bool:
    """True if no zero-delimited piece of ``garbage`` decodes as a frame by itself."""
    for piece in garbage.split(b"\x00"):
        if piece:
            try:
                decode_frame(piece)
                return False
            except FramingError:
                pass
    return True


@settings(max_examples=150, deadline=None)
@given(st.lists(frames, min_size=1, max_size=12),
       st.lists(st.binary(max_size=40), min_size=13, max_size=13),
       st.lists(st.integers(1, 64), min_size=1, max_size=50))
def test_stream_split_merged_reads_with_garbage_between_frames(fs, garbage, cuts):
    """Frames separated by arbitrary garbage, fed in arbitrary chunk sizes: all arrive, in order."""
    garbage = garbage[:len(fs) + 1]
    fs = [Frame(f.type, i, f.ack, f.payload) for i, f in enumerate(fs)]   # one sender: seq counts up
    for g in garbage:
        assume(_is_free_of_frames(g))
        assume(len(g) <= MAX_ENCODED_LEN)   # longer runs are tested separately (overflow)
    stream = bytearray(garbage[0])
    for f, g in zip(fs, garbage[1:]):
        stream += encode_frame(f) + g
    dec = StreamDecoder()
    got, pos, k = [], 0, 0
    while pos < len(stream):
        n = cuts[k % len(cuts)]
        got += dec.feed(stream[pos:pos + n])
        pos += n
        k += 1
    assert got == fs
    assert dec.stats.frames == len(fs)
    # every non-empty garbage piece closed by a delimiter (its own zeros, or the next
    # frame's leading one) is one failed block = one resync; the tail after the last
    # frame stays buffered unless a zero closes it
    closed = [p for g in garbage[:-1] for p in g.split(b"\x00")] + garbage[-1].split(b"\x00")[:-1]
    assert dec.stats.resyncs == sum(1 for p in closed if p)


def test_stream_merged_frames_in_one_read():
    enc = FrameEncoder()
    wire = b"".join(enc.encode(MessageType.COMMAND, bytes([i] * 8)) for i in range(50))
    dec = StreamDecoder()
    got = dec.feed(wire)
    assert [f.payload for f in got] == [bytes([i] * 8) for i in range(50)]
    assert [f.seq for f in got] == list(range(50))
    assert dec.stats.seq_gaps == 0 and dec.stats.resyncs == 0


def test_stream_byte_by_byte():
    enc = FrameEncoder()
    wire = enc.encode(MessageType.FEEDBACK, b"\x00\x01\x00\x00\xff\x00\x00\x00")
    dec = StreamDecoder()
    got = []
    for b in wire:
        got += dec.feed(bytes([b]))
    assert got == [Frame(MessageType.FEEDBACK, 0, 0, b"\x00\x01\x00\x00\xff\x00\x00\x00")]


def test_every_single_bit_flip_on_the_wire_drops_only_that_frame():
    """Resync after noise: a corrupted frame is counted and skipped, the next one decodes."""
    enc = FrameEncoder()
    a = enc.encode(MessageType.FEEDBACK, bytes([0x10, 0, 0x22, 0, 0, 0x7f, 0x80, 0]))
    b = enc.encode(MessageType.FEEDBACK, bytes(range(8)))
    c = enc.encode(MessageType.FEEDBACK, bytes(range(8, 16)))
    fb = decode_frame(b[1:-1])
    fc = decode_frame(c[1:-1])
    for i in range(1, len(b) - 1):          # flip every bit of b's encoded body
        for bit in range(8):
            bad = bytearray(b)
            bad[i] ^= 1 << bit
            dec = StreamDecoder()
            got = dec.feed(a + bytes(bad) + c)
            assert fb not in got, f"corrupted frame delivered (byte {i} bit {bit})"
            assert got[0] == decode_frame(a[1:-1]) and got[-1] == fc
            assert len(got) == 2
            assert dec.stats.crc_errors + dec.stats.framing_errors >= 1
            assert dec.stats.resyncs >= 1
            assert dec.stats.seq_gaps == 1 and dec.stats.frames_lost == 1


def test_truncated_frame_then_recovery():
    enc = FrameEncoder()
    a = enc.encode(MessageType.STATUS, b"\x01\x02\x03")
    b = enc.encode(MessageType.STATUS, b"\x04\x05\x06")
    dec = StreamDecoder()
    got = dec.feed(a[:7] + b)              # a is cut off mid-frame (board reset, cable pulled)
    assert [f.payload for f in got] == [b"\x04\x05\x06"]
    assert dec.stats.resyncs == 1 and dec.stats.frames == 1


def test_overlong_run_without_delimiter_overflows_then_recovers():
    enc = FrameEncoder()
    noise = bytes((i * 37) % 255 + 1 for i in range(5000))      # no zero byte
    good = enc.encode(MessageType.HEARTBEAT, b"\x2a")
    dec = StreamDecoder()
    got = []
    for i in range(0, len(noise), 100):
        got += dec.feed(noise[i:i + 100])
    got += dec.feed(good)
    assert [f.payload for f in got] == [b"\x2a"]
    assert dec.stats.overflows == 1
    assert len(dec._buf) == 0
    assert dec.stats.discarded_bytes >= len(noise)


def test_sequence_gaps_and_hello_resets_tracking():
    enc = FrameEncoder()
    w = [enc.encode(MessageType.COMMAND, b"x") for _ in range(6)]
    dec = StreamDecoder()
    dec.feed(w[0] + w[1] + w[4] + w[5])           # frames 2, 3 lost
    assert dec.stats.seq_gaps == 1 and dec.stats.frames_lost == 2
    other = FrameEncoder(seq=200)              # peer restarted with another count
    dec.feed(other.hello(ROLE_BOARD) + other.encode(MessageType.COMMAND, b"y"))
    assert dec.stats.hellos == 1
    assert dec.stats.seq_gaps == 1                # the HELLO re-based the count: no new gap
    assert (0 - 255 - 1) & 0xFF == 0              # modulo-256 wrap is no gap:
    wrap = FrameEncoder(seq=254)
    d2 = StreamDecoder()
    d2.feed(b"".join(wrap.encode(MessageType.COMMAND, b"z") for _ in range(5)))
    assert d2.stats.seq_gaps == 0 and d2.stats.frames == 5


def test_idle_fill_is_not_an_error():
    dec = StreamDecoder()
    assert dec.feed(b"\x00" * 100) == []
    assert dec.stats.resyncs == 0 and dec.stats.framing_errors == 0


# ----------------------------------------------------------------------------- baud rate


def test_required_baud_arithmetic():
    # one 8-byte frame each way at 1 kHz: 2 * 17 bytes * 10 bit / (0.5 * 1 ms) = 680 kbit/s
    assert required_baud(1e-3, [8], [8]) == pytest.approx(680_000)
    assert pick_baud(680_000) == 921_600
    assert pick_baud(115_200) == 115_200
    with pytest.raises(ValueError, match="no standard UART rate"):
        pick_baud(10e6)
    with pytest.raises(ValueError):
        required_baud(0, [8], [8])


# ----------------------------------------------------------------------------- DBC binding + 1 kHz budget


def _board_messages_from_dbc():
    """(down, up) DBC messages of the board, read with cantools directly."""
    import cantools
    from hil.wire.protocol import DBC_PATH
    db = cantools.database.load_file(str(DBC_PATH))
    down, up = [], []
    for m in db.messages:
        rx = {r for s in m.signals for r in s.receivers}
        if "BOARD" in m.senders:
            up.append(m)
        elif "BOARD" in rx and m.name != "HOST_HEARTBEAT_SEC":   # terminated by the bridge (SecOC)
            down.append(m)
    return db, down, up


def test_link_map_covers_exactly_the_boards_dbc_frames():
    db, down, up = _board_messages_from_dbc()
    link = LinkMap()
    assert {e.name for e in link.entries(DOWN)} == {m.name for m in down}
    assert {e.name for e in link.entries(UP)} == {m.name for m in up}
    for e in link.by_type.values():
        m = db.get_message_by_name(e.name)
        assert (e.frame_id, e.dlc) == (m.frame_id, m.length)
        assert link.by_id[m.frame_id] is e


def test_link_map_refuses_a_direction_that_disagrees_with_the_dbc():
    import cantools
    from hil.wire.protocol import DBC_PATH, Protocol
    text = DBC_PATH.read_text().replace("BO_ 272 BOARD_COMMAND: 7 BOARD", "BO_ 272 BOARD_COMMAND: 7 PLANT")
    proto = Protocol(cantools.database.load_string(text, database_format="dbc"))
    with pytest.raises(ValueError, match="COMMAND travels board -> host"):
        LinkMap(proto)


def test_link_map_refuses_a_board_frame_without_a_type(monkeypatch):
    names = dict(CAN_NAMES)
    del names[MessageType.MOTOR]
    monkeypatch.setattr("hil.serial.link.CAN_NAMES", names)
    with pytest.raises(ValueError, match="PLANT_MOTOR"):
        LinkMap()


def test_baud_budget_for_the_default_1khz_cycle():
    """Hand count from the DBC lengths: wire = 1 + (4 + dlc + 2 + 1) + 1 for dlc < 248."""
    from hil.params import Params
    Ts = Params().controller.Ts
    db, down, up = _board_messages_from_dbc()
    wire = lambda m: 4 + m.length + 2 + 1 + 2                       # noqa: E731
    fb, cmd = db.get_message_by_name("PLANT_FEEDBACK"), db.get_message_by_name("BOARD_COMMAND")
    b = baud_budget(Ts)
    assert (b.critical_down, b.critical_up) == (wire(fb), wire(cmd)) == (15, 16)
    assert (b.busiest_down, b.busiest_up) == (sum(map(wire, down)), sum(map(wire, up))) == (73, 46)
    assert b.required_critical == pytest.approx((15 + 16) * 10 / (0.5 * Ts))
    assert b.required_busiest == pytest.approx((73 + 46) * 10 / Ts)
    assert b.baud == 1_500_000


def test_the_1khz_cycle_fits_at_the_chosen_baud_and_not_one_rate_below():
    """The busiest period, as real frames encoded by the protocol and the link, timed on a 8N1 line."""
    from hil.params import Params
    from hil.wire.protocol import default_protocol
    Ts = Params().controller.Ts
    proto, link = default_protocol(), LinkMap()
    enc_down, enc_up = FrameEncoder(), FrameEncoder()
    down = up = b""
    for e in link.by_type.values():
        spec = proto.spec(e.name)
        page = min(p for p in spec.pages) if spec.multiplexed else 0
        nvals = len(spec.pages[page if spec.multiplexed else None][1])
        data = proto.pack(e.name, 5, page, (0,) * nvals)
        assert len(data) == e.dlc
        wire = (enc_down if e.direction == DOWN else enc_up).encode(e.mtype, data)
        if e.direction == DOWN:
            down += wire
        else:
            up += wire
    b = baud_budget(Ts)
    assert len(down) <= b.busiest_down and len(up) <= b.busiest_up
    line_time = lambda nbytes, baud: nbytes * 10 / baud            # noqa: E731
    assert line_time(len(down) + len(up), b.baud) <= Ts
    below = STANDARD_BAUDS[STANDARD_BAUDS.index(b.baud) - 1]
    assert line_time(b.busiest_down + b.busiest_up, below) > Ts
    assert all(u < 0.5 for u in b.utilisation(b.baud))
