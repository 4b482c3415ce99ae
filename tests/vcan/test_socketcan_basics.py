"""python-can's ``socketcan`` interface on a real (guest) kernel: the basics the bench relies on.

Runs where vcan0/vcan1 exist (inside tools/vcan-guest in CI); deselected elsewhere.
Kept short: round trips in the TCG guest run at a few hundred per second.
"""
from __future__ import annotations

import time

import can
import pytest

pytestmark = pytest.mark.vcan


@pytest.fixture
def pair(vcan_channel):
    """Two independent sockets on vcan0: (tx, rx)."""
    tx = can.Bus(interface="socketcan", channel=vcan_channel)
    rx = can.Bus(interface="socketcan", channel=vcan_channel)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def _drain(bus, t=0.05):
    out = []
    while (m := bus.recv(t)) is not None:
        out.append(m)
    return out


def test_send_recv_standard_extended_remote_and_every_dlc(pair):
    tx, rx = pair
    sent = [can.Message(arbitration_id=0x100 + n, is_extended_id=False, data=bytes(range(n)))
            for n in range(9)]
    sent.append(can.Message(arbitration_id=0x1ABCDE42, is_extended_id=True, data=b"\xde\xad"))
    sent.append(can.Message(arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True, dlc=3))
    for m in sent:
        tx.send(m)
    got = [rx.recv(1.0) for _ in sent]
    assert None not in got
    for s, g in zip(sent, got):
        assert g.arbitration_id == s.arbitration_id
        assert g.is_extended_id == s.is_extended_id
        assert g.is_remote_frame == s.is_remote_frame
        assert g.dlc == s.dlc
        assert bytes(g.data) == (b"" if s.is_remote_frame else bytes(s.data))
        assert g.channel == "vcan0"
    assert _drain(rx) == []


def test_own_messages_only_when_asked(vcan_channel):
    with can.Bus(interface="socketcan", channel=vcan_channel, receive_own_messages=True) as own, \
            can.Bus(interface="socketcan", channel=vcan_channel) as quiet:
        own.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x01"))
        quiet.send(can.Message(arbitration_id=0x322, is_extended_id=False, data=b"\x02"))
        own_ids = sorted(m.arbitration_id for m in _drain(own, 0.2))
        quiet_ids = sorted(m.arbitration_id for m in _drain(quiet, 0.2))
    assert own_ids == [0x321, 0x322]          # its own frame (flagged) + the other's
    assert quiet_ids == [0x321]               # never its own


def test_kernel_filters_standard_extended_and_runtime_change(pair):
    tx, rx = pair
    rx.set_filters([{"can_id": 0x120, "can_mask": 0x7F0, "extended": False},
                    {"can_id": 0x18FF0000, "can_mask": 0x1FFF0000, "extended": True}])
    frames = [(0x120, False), (0x12F, False), (0x130, False), (0x18FF1234, True),
              (0x18FE1234, True), (0x125, True)]   # 0x125 extended: filtered by the IDE bit
    for fid, ext in frames:
        tx.send(can.Message(arbitration_id=fid, is_extended_id=ext, data=b"x"))
    got = [(m.arbitration_id, m.is_extended_id) for m in _drain(rx, 0.2)]
    assert got == [(0x120, False), (0x12F, False), (0x18FF1234, True)]
    rx.set_filters([{"can_id": 0x130, "can_mask": 0x7FF, "extended": False}])
    for fid, ext in frames:
        tx.send(can.Message(arbitration_id=fid, is_extended_id=ext, data=b"y"))
    assert [m.arbitration_id for m in _drain(rx, 0.2)] == [0x130]
    rx.set_filters(None)                       # back to receive-all
    tx.send(can.Message(arbitration_id=0x555, is_extended_id=False))
    assert [m.arbitration_id for m in _drain(rx, 0.2)] == [0x555]


def test_kernel_timestamps_are_wall_clock_and_ordered(pair):
    tx, rx = pair
    t0 = time.time()
    for i in range(20):
        tx.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes([i])))
    got = [rx.recv(1.0) for _ in range(20)]
    t1 = time.time()
    assert None not in got
    stamps = [m.timestamp for m in got]
    assert [m.data[0] for m in got] == list(range(20))
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))
    # stamped by the kernel at reception, on the same clock as time.time()
    assert t0 - 0.01 <= stamps[0] and stamps[-1] <= t1 + 0.01


def test_interfaces_are_isolated(vcan_channel, vcan_channel2):
    with can.Bus(interface="socketcan", channel=vcan_channel) as a0, \
            can.Bus(interface="socketcan", channel=vcan_channel) as b0, \
            can.Bus(interface="socketcan", channel=vcan_channel2) as b1:
        a0.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"0"))
        assert [m.arbitration_id for m in _drain(b0, 0.2)] == [0x10]
        assert _drain(b1, 0.2) == []


def test_recv_timeout_returns_none_in_time(pair):
    _, rx = pair
    t = time.monotonic()
    assert rx.recv(0.2) is None
    assert 0.15 <= time.monotonic() - t < 2.0


def test_send_periodic_uses_the_kernel_bcm(pair):
    tx, rx = pair
    msg = can.Message(arbitration_id=0x7E0, is_extended_id=False, data=b"\xaa\x55")
    task = tx.send_periodic(msg, period=0.02)
    assert type(task).__name__ == "CyclicSendTask"          # socketcan's BCM task, not a thread
    time.sleep(0.5)
    task.stop()
    got = _drain(rx, 0.1)
    assert all(m.arbitration_id == 0x7E0 and bytes(m.data) == b"\xaa\x55" for m in got)
    assert 10 <= len(got) <= 40                              # ~25 expected; loose for a TCG guest
