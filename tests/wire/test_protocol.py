"""The DBC, the struct fast path against cantools, E2E profile 2, receivers and bus load."""
from __future__ import annotations

import can
import pytest
from cantools.autosar import check_profile2_crc, compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.wire import protocol as P

PROTO = P.default_protocol()
DB = PROTO.db


def _cases():
    for name, spec in PROTO.specs.items():
        for page in spec.pages:
            yield name, page


def _draw_field(data, msg, field):
    """A raw value of one codec field: a signal in its DBC range, or a flag word from its bits."""
    if not field.bits:
        return data.draw(st.integers(*_signal_raw_range(msg, field.name)), label=field.name)
    word = 0
    for sig, shift, n in field.bits:
        word |= data.draw(st.integers(*_signal_raw_range(msg, sig)), label=sig) << shift
    return word


def _signal_raw_range(msg, sig_name):
    """Raw values the DBC allows: the field width, narrowed by the signal's [min|max]."""
    import math
    sig = msg.get_signal_by_name(sig_name)
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
    return lo, hi


@pytest.mark.parametrize("name,page", list(_cases()))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_struct_fast_path_is_identical_to_cantools(name, page, data):
    spec = PROTO.specs[name]
    msg = DB.get_message_by_name(name)
    fields_ = spec.layouts[page].fields
    values = tuple(_draw_field(data, msg, f) for f in fields_)
    counter = data.draw(st.integers(0, 15), label="counter")
    nibble = page if spec.multiplexed else data.draw(st.integers(0, 15), label="nibble")
    fast = PROTO.pack(name, counter, nibble, values)
    ref = PROTO.encode_cantools(name, counter, nibble, values)
    assert fast == ref
    # and back: our unpack and cantools' raw decode agree with the inputs
    assert PROTO.unpack(name, fast) == (counter, nibble, values)
    dec = msg.decode(fast, scaling=False, decode_choices=False)
    for f, v in zip(fields_, values):
        if f.bits:                     # a flag word: each 1-bit signal as cantools decodes it
            assert sum(dec[sig] << shift for sig, shift, _n in f.bits) == v
        else:
            assert dec[f.name] == v
    assert dec[spec.nibble] == nibble
    assert check_profile2_crc(fast, spec.data_ids[counter]) is True


def test_dbc_message_set_and_attributes():
    names = {m.name for m in DB.messages}
    assert {"HOST_SETPOINT", "BOARD_COMMAND", "PLANT_FEEDBACK", "PLANT_STATUS", "BOARD_STATUS",
            "HOST_HEARTBEAT", "BOARD_HEARTBEAT", "PLANT_HEARTBEAT"} <= names
    for m in DB.messages:
        spec = PROTO.specs[m.name]
        assert len(set(spec.data_ids)) == 16
        assert m.cycle_time and m.cycle_time > 0
        assert m.get_signal_by_name(f"{P.name_prefix(spec)}_CRC").start == 0
        assert m.get_signal_by_name(f"{P.name_prefix(spec)}_Counter").start == 8
        assert m.get_signal_by_name(spec.nibble).start == 12
        # every DBC signal is covered by some codec page (nothing on the wire the codec ignores)
        covered = {f"{P.name_prefix(spec)}_CRC", f"{P.name_prefix(spec)}_Counter", spec.nibble}
        for lay in spec.layouts.values():
            for f in lay.fields:
                covered |= {b[0] for b in f.bits} if f.bits else {f.name}
        assert covered == {s.name for s in m.signals}
    # data IDs unique across the whole bus
    all_ids = [i for s in PROTO.specs.values() for i in s.data_ids]
    assert len(all_ids) == len(set(all_ids))


def test_crc8_h2f_known_answer_and_cantools():
    # AUTOSAR SWS CRC library: CRC8H2F check value of "123456789" is 0xDF
    assert P.crc8_h2f(b"123456789") ^ 0xFF == 0xDF
    # examples from the AUTOSAR SWS CRC library, CRC8H2F table
    assert P.crc8_h2f(bytes([0x00, 0x00, 0x00, 0x00])) ^ 0xFF == 0x12
    assert P.crc8_h2f(bytes([0xF2, 0x01, 0x83])) ^ 0xFF == 0xC2
    assert P.crc8_h2f(bytes([0x0F, 0xAA, 0x00, 0x55])) ^ 0xFF == 0xC6
    for body in (b"\x01\x02\x03", b"\xff" * 7, b"\x00\x10\x20\x30\x40"):
        for did in (0, 0x2F, 0xFF):
            assert P.e2e_p2_crc(body, did) == compute_profile2_crc(b"\x00" + body, did)


def _msg(fid, data, **kw):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)


def test_receiver_counts_and_drops_each_kind_of_bad_frame():
    tx = P.Sender(PROTO, ["BOARD_COMMAND"])
    rx = P.Receiver(PROTO, ["BOARD_COMMAND"])
    fid = PROTO.ID_COMMAND
    f0 = tx.pack("BOARD_COMMAND", 3, 100, -200, 0)
    assert rx.feed(_msg(fid, f0)) == ("BOARD_COMMAND", 3, (100, -200, 0))
    # wrong DLC (truncated and padded)
    assert rx.feed(_msg(fid, f0[:-1])) is None
    assert rx.feed(_msg(fid, f0 + b"\0")) is None
    assert rx.stats.bad_dlc == 2
    # bad CRC: flip one payload bit
    f1 = tx.pack("BOARD_COMMAND", 4, 1, 2, 0)
    bad = bytearray(f1)
    bad[3] ^= 0x10
    assert rx.feed(_msg(fid, bytes(bad))) is None
    assert rx.stats.bad_crc == 1
    # the genuine frame still passes after the corrupt copy
    assert rx.feed(_msg(fid, f1)) is not None
    # stale: the same frame again
    assert rx.feed(_msg(fid, f1)) is None
    assert rx.stats.stale == 1
    # skipped: counter jumps by 2 (a frame lost); dropped, then the stream resumes
    tx.pack("BOARD_COMMAND", 5, 0, 0, 0)           # never delivered
    f3 = tx.pack("BOARD_COMMAND", 6, 7, 8, 0)
    assert rx.feed(_msg(fid, f3)) is None
    assert rx.stats.skipped == 1
    f4 = tx.pack("BOARD_COMMAND", 7, 9, 10, 0)
    assert rx.feed(_msg(fid, f4)) == ("BOARD_COMMAND", 7, (9, 10, 0))
    # unknown ID, extended ID, error and remote frames
    assert rx.feed(_msg(0x7FF, b"\0" * 8)) is None
    assert rx.feed(can.Message(arbitration_id=fid, data=f4, is_extended_id=True)) is None
    assert rx.feed(can.Message(arbitration_id=fid, is_error_frame=True)) is None
    assert rx.stats.unknown_id == 3
    # DBC frames the node does not consume are ignored, not errors
    txp = P.Sender(PROTO, ["PLANT_FEEDBACK"])
    assert rx.feed(_msg(PROTO.ID_FEEDBACK, txp.pack("PLANT_FEEDBACK", 0, 1))) is None
    assert rx.stats.ignored == 1
    assert rx.stats.accepted == 3
    assert rx.stats.dropped() == 2 + 1 + 1 + 1 + 3


def test_receiver_rejects_unknown_multiplexer_page():
    rx = P.Receiver(PROTO, ["PLANT_STATUS"])
    s = PROTO.specs["PLANT_STATUS"]
    body = bytearray(s.pages[0][0].pack(0, 0x70, 1, 2, 3))       # page 7 does not exist
    body[0] = P.e2e_p2_crc(body[1:], s.data_ids[0])
    assert rx.feed(_msg(s.frame_id, bytes(body))) is None
    assert rx.stats.unknown_id == 1


def test_alive_counter_wraps_modulo_16():
    tx = P.Sender(PROTO, ["PLANT_FEEDBACK"])
    rx = P.Receiver(PROTO, ["PLANT_FEEDBACK"])
    for k in range(40):
        out = rx.feed(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", k & 15, k)))
        assert out == ("PLANT_FEEDBACK", k & 15, (k,))
    assert rx.stats.accepted == 40 and rx.stats.dropped() == 0


def test_frame_bits_literature_values():
    # Davis, Burns, Bril, Lukkien (2007): 8-byte standard frame, worst case 135 bits incl. 3-bit IFS
    assert P.frame_bits(8) == 135
    assert P.frame_bits(0) == 55
    assert P.frame_bits(8, stuffing="none") == 111
    assert P.frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError):
        P.frame_bits(9)


def test_bus_load_default_cycle_under_half():
    bl = P.bus_load(bitrate=1_000_000, Ts=1e-3)
    # recompute by hand from the DBC cycle times
    by_hand = 0.0
    for m in DB.messages:
        if m.name != "HOST_HEARTBEAT_SEC":          # sent instead of HOST_HEARTBEAT only with a SecOC key
            by_hand += P.frame_bits(m.length) / (m.cycle_time * 1e-3)
    assert bl.bits_per_s_worst == pytest.approx(by_hand)
    assert bl.load_worst < 0.5
    assert "total" in bl.format()
    # a faster cycle would not fit: the computation must notice
    assert P.bus_load(Ts=0.5e-3).load_worst > 0.5


def test_tag_ahead():
    assert P.tag_ahead(3, 1) == 2
    assert P.tag_ahead(0, 15) == 1
    assert P.tag_ahead(15, 0) == -1
    assert P.tag_ahead(9, 1) == -8
