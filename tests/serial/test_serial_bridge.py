"""Serial transport (SerialBus over pty / loop://), reconnects, and the CAN <-> UART bridge.

Runs on pseudo-terminals (os.openpty) and python-can's in-process ``virtual`` bus:
nothing leaves this machine.
"""
from __future__ import annotations

import os
import threading
import time

import can
import pytest

from hil.serial.bridge import Bridge
from hil.serial.framing import DELIMITER
from hil.serial.link import ROLE_BOARD, MessageType
from hil.serial.port import PtyPort
from hil.serial.serial_bus import SerialBus
from hil.serial.stats import LatencyStats
from hil.serial.stream import FrameEncoder
from hil.wire.protocol import Sender, default_protocol

P = default_protocol()


def msg(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def recv_until(bus, pred, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = bus.recv(0.05)
        if m is not None and pred(m):
            return m
    return None


@pytest.fixture
def pair():
    """(host bus on the pty slave, board bus on the pty master, the pty)."""
    pty = PtyPort()
    board = SerialBus(port=pty, role="board")
    host = SerialBus(pty.slave_path, role="host")
    yield host, board, pty
    host.shutdown()
    board.shutdown()
    pty.close()


def test_frames_cross_unchanged_both_ways(pair):
    host, board, _ = pair
    tx = Sender(P, ["PLANT_FEEDBACK", "HOST_SETPOINT", "BOARD_COMMAND", "BOARD_STATUS"])
    down = [msg(P.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", k, 0x00FF00 + k)) for k in range(16)] + \
           [msg(P.ID_SETPOINT, tx.pack("HOST_SETPOINT", 3, -123456))]
    for m in down:
        host.send(m)
    got = [board.recv(1.0) for _ in down]
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(m.arbitration_id, bytes(m.data)) for m in down]
    up = [msg(P.ID_COMMAND, tx.pack("BOARD_COMMAND", 5, -32767, 32767, 0)),
          msg(P.ID_BOARD_STATUS, tx.pack("BOARD_STATUS", 1, 7, 8, 9))]
    for m in up:
        board.send(m)
    got = [host.recv(1.0) for _ in up]
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(m.arbitration_id, bytes(m.data)) for m in up]
    assert host.stats()["rx_crc_errors"] == 0 and board.stats()["rx_seq_gaps"] == 0


def test_wrong_direction_and_unknown_frames_are_counted_not_sent(pair):
    host, board, _ = pair
    host.send(msg(P.ID_COMMAND, bytes(7)))          # the host never sends a board command
    host.send(msg(0x7FF, bytes(8)))                  # not in the DBC
    host.send(can.Message(arbitration_id=P.ID_FEEDBACK, data=bytes(6), is_extended_id=True))
    board.send(msg(P.ID_FEEDBACK, bytes(6)))         # the board never sends feedback
    assert host.port_stats.tx_unmapped == 3 and board.port_stats.tx_unmapped == 1
    assert board.recv(0.2) is None and host.recv(0.2) is None


def test_a_frame_of_the_wrong_direction_on_the_wire_is_dropped():
    """loop:// echoes the host's own DOWN frames back to it: the host must not deliver them."""
    host = SerialBus("loop://", role="host")
    try:
        host.send(msg(P.ID_FEEDBACK, bytes(6)))
        assert host.recv(0.2) is None
        assert host.port_stats.rx_unknown_type == 1
        assert host.decoder.stats.hellos == 1       # its own HELLO came back too
    finally:
        host.shutdown()


def test_noise_on_the_line_costs_no_frame(pair):
    host, board, pty = pair
    enc = board.encoder
    tx = Sender(P, ["BOARD_COMMAND"])
    wire = b""
    for k in range(20):
        wire += b"\x13\x37\xff" * (k % 4) + enc.encode(MessageType.COMMAND, tx.pack("BOARD_COMMAND", k, k, -k, 0))
    os.write(pty.fd, wire)
    got = [host.recv(1.0) for _ in range(20)]
    assert all(g is not None for g in got)
    assert [g.data[1] >> 4 for g in got] == [k & 15 for k in range(20)]
    assert host.decoder.stats.resyncs == sum(1 for k in range(20) if k % 4)


def test_cable_pulled_and_plugged_again_reconnects_and_counts(tmp_path):
    link = str(tmp_path / "board-tty")
    pty = PtyPort()
    os.symlink(pty.slave_path, link)
    host = SerialBus(link, role="host", reconnect_s=0.02)
    board = SerialBus(port=pty, role="board")
    try:
        host.send(msg(P.ID_FEEDBACK, bytes(6)))
        assert board.recv(1.0) is not None
        pty.hangup()                                 # cable pulled: the slave reads EIO / EOF
        os.unlink(link)
        assert host.recv(0.3) is None                # no crash, nothing received
        assert host.port_stats.disconnects == 1 and not host.connected
        host.send(msg(P.ID_FEEDBACK, bytes(6)))      # sent while down: dropped, counted
        assert host.port_stats.tx_dropped >= 1
        host.recv(0.1)
        assert host.port_stats.open_failures >= 1   # retries while the device is gone
        pty2 = PtyPort()                             # plugged in again, same name
        os.symlink(pty2.slave_path, link)
        board2 = SerialBus(port=pty2, role="board")
        deadline = time.monotonic() + 2.0
        while not host.connected and time.monotonic() < deadline:
            host.recv(0.02)
        assert host.connected and host.port_stats.opens == 2
        assert recv_until(board2, lambda m: False, timeout=0.1) is None
        assert board2.decoder.stats.hellos == 1      # the host announced itself after reconnecting
        tx = Sender(P, ["BOARD_COMMAND"])
        board2.send(msg(P.ID_COMMAND, tx.pack("BOARD_COMMAND", 1, 2, 3, 0)))
        assert host.recv(1.0).arbitration_id == P.ID_COMMAND
        board2.shutdown()
        pty2.close()
    finally:
        host.shutdown()
        board.shutdown()


def test_open_failure_is_an_error_unless_waiting(tmp_path):
    with pytest.raises(can.CanInitializationError, match="cannot open serial port"):
        SerialBus(str(tmp_path / "nope"), role="host")
    bus = SerialBus(str(tmp_path / "nope"), role="host", wait=True, reconnect_s=0.01)
    try:
        assert bus.recv(0.05) is None and bus.port_stats.open_failures >= 2
    finally:
        bus.shutdown()


def test_a_board_that_does_not_read_makes_writes_time_out_not_hang():
    pty = PtyPort()
    host = SerialBus(pty.slave_path, role="host", write_timeout=0.005)
    try:
        t0 = time.monotonic()
        for _ in range(20000):
            host.send(msg(P.ID_FEEDBACK, bytes(6)))
            if host.port_stats.tx_timeouts:
                break
        assert host.port_stats.tx_timeouts >= 1 and host.connected
        assert time.monotonic() - t0 < 10
    finally:
        host.shutdown()
        pty.close()


def test_latency_stats():
    s = LatencyStats(window=1000)
    for i in range(1, 101):
        s.add(i * 1e-3)
    d = s.as_dict()
    assert d["n"] == 100 and d["min_ms"] == pytest.approx(1) and d["max_ms"] == pytest.approx(100)
    assert d["mean_ms"] == pytest.approx(50.5) and d["p99_ms"] == pytest.approx(99)


# ----------------------------------------------------------------------------- the bridge


class EchoBoard(threading.Thread):
    """A minimal board on the pty master: answers every FEEDBACK (tag k) with a COMMAND of tag k."""

    def __init__(self, pty):
        super().__init__(daemon=True)
        self.bus = SerialBus(port=pty, role="board")
        self.tx = Sender(P, ["BOARD_COMMAND"])
        self.answer = threading.Event()
        self.answer.set()
        self.stop = threading.Event()
        self.seen = 0

    def run(self):
        while not self.stop.is_set():
            m = self.bus.recv(0.02)
            if m is None or m.arbitration_id != P.ID_FEEDBACK:
                continue
            self.seen += 1
            if self.answer.is_set():
                tag = m.data[1] >> 4
                self.bus.send(msg(P.ID_COMMAND, self.tx.pack("BOARD_COMMAND", tag, 100, -100, 0)))


@pytest.fixture
def bench():
    chan = f"serial-bridge-test-{os.getpid()}-{time.monotonic_ns()}"
    plant = can.Bus(interface="virtual", channel=chan)
    bridge_can = can.Bus(interface="virtual", channel=chan)
    pty = PtyPort()
    board = EchoBoard(pty)
    link = SerialBus(pty.slave_path, role="host", reconnect_s=0.02)
    bridge = Bridge(bridge_can, link, silence_s=0.03).start()
    board.start()
    yield plant, bridge, board, pty
    board.stop.set()
    board.join(1)
    bridge.stop()
    link.shutdown()
    board.bus.shutdown()
    bridge_can.shutdown()
    plant.shutdown()
    pty.close()


def _cycle(plant, tx, k, timeout=1.0):
    plant.send(msg(P.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", k & 15, 1000 + k)))
    return recv_until(plant, lambda m: m.arbitration_id == P.ID_COMMAND, timeout)


def test_bridge_relays_lockstep_cycles_and_measures_latency(bench):
    plant, bridge, board, _ = bench
    tx = Sender(P, ["PLANT_FEEDBACK", "PLANT_STATUS"])
    for k in range(200):
        cmd = _cycle(plant, tx, k)
        assert cmd is not None, f"no command in cycle {k}"
        assert cmd.data[1] >> 4 == k & 15                       # CMD_Tag echoes FB_Tag
        if k % 10 == 0:
            plant.send(msg(P.ID_STATUS, tx.pack("PLANT_STATUS", 0, 0, 0, k)))   # not for the board
    time.sleep(0.05)
    r = bridge.report()
    assert r["frames_down"] == 200 and r["frames_up"] == 200
    assert r["ignored"] == 20
    assert r["latency_board"]["n"] == 200
    assert 0 < r["latency_board"]["min_ms"] <= r["latency_board"]["p99_ms"] <= r["latency_board"]["max_ms"]
    assert r["link"]["rx_crc_errors"] == 0 and r["board_silences"] == 0
    assert "latency board round trip" in bridge.format_report()


def test_bridge_reports_a_silent_board_and_its_return(bench):
    plant, bridge, board, _ = bench
    tx = Sender(P, ["PLANT_FEEDBACK"])
    assert _cycle(plant, tx, 0) is not None
    board.answer.clear()                                           # the board stops answering
    for k in range(1, 40):
        assert _cycle(plant, tx, k, timeout=0.005) is None
    assert bridge.stats.board_silences == 1 and bridge.report()["board_silent"]
    assert board.seen >= 39                                        # feedback still reached it
    board.answer.set()
    assert _cycle(plant, tx, 40) is not None
    assert not bridge.report()["board_silent"] and bridge.stats.board_silences == 1


def test_bridge_counts_a_board_reset(bench):
    plant, bridge, board, pty = bench
    tx = Sender(P, ["PLANT_FEEDBACK"])
    assert _cycle(plant, tx, 0) is not None
    os.write(pty.fd, DELIMITER + FrameEncoder().hello(ROLE_BOARD))   # board rebooted
    os.write(pty.fd, DELIMITER + FrameEncoder(seq=9).hello(ROLE_BOARD))
    board.bus.encoder.seq = 10     # the rebooted board numbers its frames on from its HELLO
    assert _cycle(plant, tx, 1) is not None
    assert bridge.stats.board_resets == 2


def test_e2e_errors_cross_the_link_unchanged_and_the_board_counts_them(pair):
    """The link does not judge the CAN payload: a bad CRC-8 or a wrong DLC reaches the node's receiver."""
    from hil.wire.protocol import Receiver
    host, board, _ = pair
    tx = Sender(P, ["PLANT_FEEDBACK"])
    good = tx.pack("PLANT_FEEDBACK", 1, 42)
    bad_crc = bytes([good[0] ^ 0x55]) + good[1:]
    short = tx.pack("PLANT_FEEDBACK", 2, 43)[:5]
    rx = Receiver(P, ["PLANT_FEEDBACK"])
    for data in (good, bad_crc, short):
        host.send(msg(P.ID_FEEDBACK, data))
        m = board.recv(1.0)
        assert bytes(m.data) == data and m.dlc == len(data)
        rx.feed(m)
    assert (rx.stats.accepted, rx.stats.bad_crc, rx.stats.bad_dlc) == (1, 1, 1)
