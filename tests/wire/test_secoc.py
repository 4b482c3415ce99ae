"""SecOC-style authentication of the run-control frame (hil/wire/secoc.py, issue 13 item 3).

The known answers are RFC 4493's AES-CMAC examples; the frame test rebuilds the authenticator
from the wire bytes by the profile's definition (DataId | bytes 1..3 | 64-bit FV), not through
the code under test's own framing."""
from __future__ import annotations

import argparse

import can
import cantools
import pytest

from hil.wire import protocol as P
from hil.wire.secoc import SecOC, add_secoc_argument, cmac_aes128, for_run_control, load_key

RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
KEY = bytes(range(16))


class Clock:
    """A settable clock [s since the epoch]."""

    def __init__(self, t: float = 1_800_000_000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("msg, mac", [
    ("", "bb1d6929e95937287fa37d129b756746"),
    ("6bc1bee22e409f96e93d7e117393172a", "070a16b46b4d4144f79bdd9dd04a287c"),
    ("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411",
     "dfa66747de9ae63030ca32611497c827"),
])
def test_cmac_aes128_gives_the_rfc_4493_known_answers(msg, mac):
    assert cmac_aes128(RFC_KEY, bytes.fromhex(msg)).hex() == mac


def _pair(clock, **kw):
    return SecOC(KEY, 0x704, clock=clock, **kw), SecOC(KEY, 0x704, clock=clock, **kw)


def test_a_fresh_authentic_frame_is_accepted_and_its_replay_is_not():
    clk = Clock()
    tx, rx = _pair(clk)
    fv8, mac = tx.protect(b"\x20\x05\x00")
    clk.t += 0.003
    assert rx.verify(b"\x20\x05\x00", fv8, mac) == "ok"
    assert rx.verify(b"\x20\x05\x00", fv8, mac) == "replayed"           # replayed within the window
    clk.t += 0.5
    assert rx.verify(b"\x20\x05\x00", fv8, mac) == "replayed"           # 0.5 s later: found in the look-back
    clk.t += 3.0
    assert rx.verify(b"\x20\x05\x00", fv8, mac) == "auth_failed"        # beyond it: like a forgery
    assert rx.stats.as_dict() == {"accepted": 1, "auth_failed": 1, "not_fresh": 2, "unauthenticated": 0}


def test_forgeries_fail_authentication():
    clk = Clock()
    tx, rx = _pair(clk)
    fv8, mac = tx.protect(b"\x30\x05\x00")
    other = SecOC(bytes(16), 0x704, clock=clk)
    assert rx.verify(b"\x20\x05\x00", fv8, mac) == "auth_failed"        # STOP changed into RUN
    assert rx.verify(b"\x30\x05\x00", fv8, bytes(3)) == "auth_failed"   # MAC guessed
    assert rx.verify(b"\x30\x05\x00", (fv8 + 1) & 0xFF, mac) == "auth_failed"
    assert rx.verify(b"\x30\x05\x00", *other.protect(b"\x30\x05\x00")) == "auth_failed"   # wrong key
    assert SecOC(KEY, 0x701, clock=clk).verify(b"\x30\x05\x00", fv8, mac) == "auth_failed"  # other DataId
    assert rx.verify(b"\x30\x05\x00", fv8, mac) == "ok"


def test_freshness_is_strictly_increasing_and_rebuilt_across_the_low_byte_wrap():
    clk = Clock(1_800_000_000.250)           # ms value ends in ...250: the low byte wraps within 6 ms
    tx, rx = _pair(clk)
    seen = []
    for _ in range(20):                       # 20 frames in the same millisecond: consecutive FVs
        fv8, mac = tx.protect(b"\x10\x00\x00")
        seen.append(fv8)
        assert rx.verify(b"\x10\x00\x00", fv8, mac) == "ok"
    assert len(set(seen)) == 20
    assert rx.stats.accepted == 20


def test_the_window_takes_delays_up_to_past_ms_and_clock_skew_up_to_future_ms():
    clk_tx, clk_rx = Clock(), Clock()
    tx, rx = SecOC(KEY, 0x704, clock=clk_tx), SecOC(KEY, 0x704, clock=clk_rx, past_ms=200, future_ms=30)
    clk_tx.t += 0.080
    fv8, mac = tx.protect(b"\x20\x00\x00")
    assert rx.verify(b"\x20\x00\x00", fv8, mac) != "ok"           # sender 80 ms ahead > 30 ms of skew
    clk_rx.t += 0.060
    fv8, mac = tx.protect(b"\x20\x00\x00")
    assert rx.verify(b"\x20\x00\x00", fv8, mac) == "ok"           # 20 ms ahead
    fv8, mac = tx.protect(b"\x20\x00\x00")
    clk_rx.t += 0.190
    assert rx.verify(b"\x20\x00\x00", fv8, mac) == "ok"           # 170 ms late: a slow receiver
    fv8, mac = tx.protect(b"\x20\x00\x00")
    clk_rx.t += 0.215
    assert rx.verify(b"\x20\x00\x00", fv8, mac) == "late"         # 215 ms late > 200 ms, never seen before
    assert rx.verify(b"\x20\x00\x00", fv8, mac) == "replayed"     # the same again
    assert rx.stats.not_fresh == 2


@pytest.mark.parametrize("content, why", [
    (None, "cannot read"), (b"\xff\xfe\x00", "cannot read"), (b"zz" * 16, "not hexadecimal"),
    (b"00" * 15, "15 bytes"), (b"00" * 17, "17 bytes")])
def test_bad_key_files_get_a_one_line_error_naming_the_file(tmp_path, content, why):
    f = tmp_path / "k"
    if content is not None:
        f.write_bytes(content)
    with pytest.raises(ValueError, match=why) as e:
        load_key(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)
    p = argparse.ArgumentParser()
    add_secoc_argument(p)
    with pytest.raises(SystemExit):
        p.parse_args(["--secoc-key", str(f)])


def test_a_key_file_loads_with_whitespace(tmp_path):
    f = tmp_path / "k"
    f.write_text(KEY.hex()[:16] + "\n " + KEY.hex()[16:] + "\n")
    assert load_key(f) == KEY


def test_the_secured_heartbeat_on_the_wire():
    """8 bytes; E2E valid (the Receiver), decodable by cantools from the DBC; bytes 5..7 are the CMAC of
    DataId | bytes 1..3 | the full freshness value, built here from the wire bytes."""
    clk = Clock()
    proto = P.default_protocol()
    sec = for_run_control(KEY, proto, clock=clk)
    data = P.Sender(proto, ["HOST_HEARTBEAT_SEC"]).pack_secured("HOST_HEARTBEAT_SEC", P.STATE_RUN, sec, 42)
    assert len(data) == 8
    msg = can.Message(arbitration_id=0x704, data=data, is_extended_id=False)
    got = P.Receiver(proto, ["HOST_HEARTBEAT_SEC"]).feed(msg)
    assert got is not None and got[0] == "HOST_HEARTBEAT_SEC" and got[1] == P.STATE_RUN
    db = cantools.database.load_file(str(P.DBC_PATH))
    dec = db.decode_message("HOST_HEARTBEAT_SEC", data, decode_choices=False)
    assert dec["HS_State"] == P.STATE_RUN and dec["HS_Uptime"] == 42
    fv = int(clk.t * 1000)
    assert dec["HS_Freshness"] == fv & 0xFF
    assert data[5:8] == cmac_aes128(KEY, b"\x07\x04" + data[1:4] + fv.to_bytes(8, "big"))[:3]
    assert for_run_control(KEY, proto, clock=clk).verify(data[1:4], data[4], data[5:8]) == "ok"


def test_bad_construction_is_refused():
    for kw in ({"key": b"short"}, {"data_id": 1 << 16}, {"past_ms": 0}, {"future_ms": -1},
               {"past_ms": 230, "future_ms": 26}):
        args = {"key": KEY, "data_id": 0x704} | kw
        with pytest.raises(ValueError):
            SecOC(args.pop("key"), args.pop("data_id"), **args)


def test_bus_load_counts_one_host_heartbeat():
    plain, sec = P.bus_load(), P.bus_load(secured=True)
    names = [r.name for r in plain.rows], [r.name for r in sec.rows]
    assert "HOST_HEARTBEAT" in names[0] and "HOST_HEARTBEAT_SEC" not in names[0]
    assert "HOST_HEARTBEAT_SEC" in names[1] and "HOST_HEARTBEAT" not in names[1]
    assert sec.load_worst - plain.load_worst == pytest.approx(10 * 40 / 1e6)    # 4 more bytes at 10 Hz


def test_a_late_genuine_frame_is_refused_without_breaking_the_alive_counter():
    """Refused as late (authentic, newer than any accepted, > past_ms old), it still advances the E2E
    alive counter: the next genuine frame is not counted as skipped (a false 'bad frame' in the
    SocketCAN guest, where a loaded node read a heartbeat 200+ ms late)."""
    clk = Clock()
    proto = P.default_protocol()
    tx, rx = for_run_control(KEY, proto, clock=clk), for_run_control(KEY, proto, clock=clk)
    snd = P.Sender(proto, ["HOST_HEARTBEAT_SEC"])
    rcv = P.Receiver(proto, ["HOST_HEARTBEAT_SEC"], secured={"HOST_HEARTBEAT_SEC": rx})

    def frame():
        data = snd.pack_secured("HOST_HEARTBEAT_SEC", P.STATE_RUN, tx, 1)
        return can.Message(arbitration_id=0x704, data=data, is_extended_id=False)
    assert rcv.feed(frame()) is not None
    late = frame()
    clk.t += 0.3
    assert rcv.feed(late) is None and rx.stats.not_fresh == 1
    assert rcv.feed(frame()) is not None
    assert rcv.stats.skipped == rcv.stats.stale == 0 and rx.stats.accepted == 2
    assert rcv.feed(late) is None and rcv.stats.stale == 0        # its replay: refused, counter untouched
