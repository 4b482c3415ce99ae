"""The nodes' watchdogs (hil/bench/board_node.py, hil/bench/plant_node.py; docs/faults.md), node by node.

Board: N = 5 periods without valid feedback (tag gap, rejected feedback frames of successive periods,
or in free running the wall clock) -> FAULT, zero commands flagged CMD_FLAG_WATCHDOG; 5 consecutive valid feedbacks ->
controller reset, RUN.  Plant: N = 10 cycles without a valid command -> amplifiers disabled (zero
speed references, FAULT, PS_Faults bit 6); 10 valid commands -> enabled again.
"""
from __future__ import annotations

import threading
import time

import can
import pytest

from firmware_model.board_q import board_init, board_step
from hil.wire import protocol as P
from hil.bench.board_node import CMD_FLAG_WATCHDOG, RECOVER_PERIODS, WATCHDOG_PERIODS, BoardNode, compile_for
from hil.params import Params
from hil.bench.plant_node import FAULT_AMP_OFF, PlantNode

PROTO = P.default_protocol()


class ListBus:
    """Collects what a node sends; ``fail`` makes send raise like a bus-off controller."""

    def __init__(self):
        self.sent = []
        self.fail = False

    def send(self, msg, timeout=None):
        if self.fail:
            raise can.CanOperationError("bus-off (test)")
        self.sent.append(msg)

    def recv(self, timeout=None):
        time.sleep(timeout or 0)
        return None

    def shutdown(self):
        pass

    def of(self, fid):
        return [m for m in self.sent if m.arbitration_id == fid]


def frame(fid, data):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


class Feeder:
    """Valid frames from the plant and host senders (alive counters run as a real sender's)."""

    def __init__(self):
        self.plant = P.Sender(PROTO, ["PLANT_FEEDBACK"])
        self.host = P.Sender(PROTO, ["HOST_SETPOINT", "HOST_HEARTBEAT"])

    def run(self):
        return frame(PROTO.ID_HOST_HB, self.host.pack("HOST_HEARTBEAT", P.STATE_RUN, 0))

    def sp(self, tag, phi):
        return frame(PROTO.ID_SETPOINT, self.host.pack("HOST_SETPOINT", tag, phi))

    def fb(self, tag, load):
        return frame(PROTO.ID_FEEDBACK, self.plant.pack("PLANT_FEEDBACK", tag, load))


@pytest.fixture
def board():
    bus = ListBus()
    node = BoardNode(bus, Params(), sync=False)
    f = Feeder()
    node.on_frame(f.run())
    assert node.state == P.STATE_RUN
    return node, bus, f


def commands(bus):
    return [PROTO.unpack("BOARD_COMMAND", bytes(m.data)) for m in bus.of(PROTO.ID_COMMAND)]


def test_defaults_are_the_documented_ones():
    assert (WATCHDOG_PERIODS, RECOVER_PERIODS) == (5, 5)
    n = PlantNode(ListBus(), Params())
    assert (n.watchdog_periods, n.recover_periods) == (10, 10)


def test_board_trips_on_a_feedback_gap_sends_zeros_and_recovers(board):
    node, bus, f = board
    coeffs, _ = compile_for(node.params)
    model = board_init(coeffs)
    phi, load = 5000, 100
    for tag in range(4):                               # normal operation, cycles 0..3
        node.on_frame(f.sp(tag, phi))
        node.on_frame(f.fb(tag, load))
    assert [c[2][:2] for c in commands(bus)] == [board_step(model, coeffs, phi, load) for _ in range(4)]
    # the feedbacks of cycles 4..9 are lost.  The receiver drops the first frame after the gap
    # (cycle 10: its counter jumped; it re-synchronises on it), so cycle 11 is the first valid one
    # and shows 7 missed periods >= 5: trip
    f.plant.counters["PLANT_FEEDBACK"] = 10
    for tag in range(10, 16):
        node.on_frame(f.sp(tag, phi))
        node.on_frame(f.fb(tag, load))
    cmds = commands(bus)[4:]
    assert node.rx.stats.skipped == 1
    assert node.wd_trips == 1 and node.wd_log[0] == ("trip", 4, "7 periods without valid feedback")
    # cycles 11 (the trip) .. 14: zero commands flagged; the 5th valid feedback (cycle 15) recovers
    assert [(c[1], c[2]) for c in cmds[:4]] == [(t, (0, 0, CMD_FLAG_WATCHDOG)) for t in range(11, 15)]
    assert node.state == P.STATE_RUN and node.wd_log[-1] == ("recover", 4, "5 valid feedbacks")
    # recovery resumes the controller from the state frozen at the trip (4 steps done before it)
    assert cmds[4][1] == 15 and cmds[4][2][:2] == board_step(model, coeffs, phi, load)
    assert cmds[4][2][2] & CMD_FLAG_WATCHDOG == 0
    # the trip and the recovery were announced at once with a heartbeat each
    states = [PROTO.unpack("BOARD_HEARTBEAT", bytes(m.data))[1] for m in bus.of(PROTO.ID_BOARD_HB)]
    assert P.STATE_FAULT in states and states[-1] == P.STATE_RUN
    assert node.stats()["watchdog"]["zero_commands"] == 4


def test_board_trips_on_rejected_feedback_of_successive_periods_and_a_short_burst_does_not(board):
    node, bus, f = board
    node.on_frame(f.fb(0, 0))
    for tag in range(1, WATCHDOG_PERIODS):             # the plant's frames of cycles 1..4, CRC damaged
        good = bytes(f.fb(tag, 0).data)
        node.on_frame(frame(PROTO.ID_FEEDBACK, bytes([good[0] ^ 0xFF]) + good[1:]))
    assert node.state == P.STATE_RUN                  # 4 periods: tolerated
    good = bytes(f.fb(WATCHDOG_PERIODS, 0).data)
    node.on_frame(frame(PROTO.ID_FEEDBACK, bytes([good[0] ^ 0xFF]) + good[1:]))
    assert node.state == P.STATE_FAULT and node.rx.stats.bad_crc == WATCHDOG_PERIODS
    assert node.wd_log[0][2] == "5 periods without valid feedback (their frames rejected)"


def test_replayed_and_junk_feedback_does_not_trip_the_board_while_valid_feedback_flows(board):
    """Issue 13 item 1: the watchdog measures time without valid feedback, not rejected frames.  Five
    replays of a valid frame and five corrupt copies of one between every two valid feedbacks used to
    trip it (they counted as 5 periods); they carry no time."""
    node, bus, f = board
    for tag in range(40):
        fb = f.fb(tag & 15, 100)
        node.on_frame(f.sp(tag & 15, 5000))
        node.on_frame(fb)
        for _ in range(5):
            node.on_frame(frame(PROTO.ID_FEEDBACK, bytes(fb.data)))                          # replay: stale
            node.on_frame(frame(PROTO.ID_FEEDBACK, bytes([fb.data[0] ^ 0x5A]) + bytes(fb.data[1:])))  # corrupt
    assert node.state == P.STATE_RUN and node.wd_trips == 0, node.wd_log
    assert node.rx.stats.stale == 200 and node.rx.stats.bad_crc == 200
    assert all(c[2][2] & CMD_FLAG_WATCHDOG == 0 for c in commands(bus))


def test_board_wall_clock_watchdog_when_free_running():
    bus = can.Bus(interface="virtual", channel="wd-wall", receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel="wd-wall")
    stop = threading.Event()
    node = BoardNode(bus, Params(), sync=False, stop_event=stop)
    t = threading.Thread(target=node.serve, daemon=True)
    t.start()
    try:
        f = Feeder()
        peer.send(f.run())
        peer.send(f.fb(0, 0))
        deadline = time.monotonic() + 2.0
        while node.state != P.STATE_FAULT and time.monotonic() < deadline:
            time.sleep(0.002)
        assert node.state == P.STATE_FAULT, "no trip within 2 s of silence"
        assert "no valid feedback for" in node.wd_log[0][2]
        assert node.steps == 1
    finally:
        stop.set()
        t.join(5)
        bus.shutdown()
        peer.shutdown()


def test_board_watchdog_off_and_send_errors_are_counted(board):
    node, bus, f = board
    quiet = BoardNode(bus, Params(), watchdog_periods=0)
    quiet.on_frame(f.run())
    quiet.on_frame(f.fb(0, 0))
    f.plant.counters["PLANT_FEEDBACK"] = 12
    quiet.on_frame(f.fb(12, 0))
    assert quiet.state == P.STATE_RUN and quiet.wd_trips == 0
    bus.fail = True
    quiet.on_frame(f.fb(13, 0))                        # bus-off: the send raises, the node counts it
    assert quiet.tx_errors >= 1
    with pytest.raises(ValueError, match="watchdog_periods"):
        BoardNode(bus, Params(), watchdog_periods=-1)
    with pytest.raises(ValueError, match="recover_periods"):
        PlantNode(bus, Params(), recover_periods=0)


def test_plant_disables_the_amplifiers_without_commands():
    """Nobody answers: 10 missing cycles disable the amplifiers; the held command is dropped to zero."""
    bus = ListBus()
    node = PlantNode(bus, Params(), cmd_timeout=1e-4, autostart=True, max_cycles=40, runs=1)
    node.serve()
    c = node.counters
    assert c.missing_cmd == 40 and c.wd_trips == 1 and c.wd_off_cycles == 40 - 9
    assert node.wd_log == [("trip", 9, "10 cycles without a valid command")]
    faults = [PROTO.unpack("PLANT_STATUS", bytes(m.data))[2][2] for m in bus.of(PROTO.ID_STATUS)
              if PROTO.unpack("PLANT_STATUS", bytes(m.data))[1] == 2]
    assert faults and faults[-1] & FAULT_AMP_OFF and not faults[0] & FAULT_AMP_OFF
    states = [PROTO.unpack("PLANT_HEARTBEAT", bytes(m.data))[1] for m in bus.of(PROTO.ID_PLANT_HB)]
    assert P.STATE_FAULT in states
    bus.fail = True                                    # bus-off for a whole run: counted, no crash
    node.runs = 2
    node.serve()
    assert node.counters.tx_errors > 40


def test_a_feedback_that_overtakes_the_hosts_run_is_answered_after_the_reset():
    """The plant starts on the host's RUN and its first feedback can reach the board before the RUN does
    (two senders; 2 in ~1000 plugin runs on udp_loopback): the board stepped it, then RUN reset its state
    under it and every later command differed from the integer model.  It now keeps that feedback for
    the RUN edge."""
    bus = ListBus()
    node = BoardNode(bus, Params(), sync=True)
    f = Feeder()
    node.on_frame(frame(PROTO.ID_HOST_HB, f.host.pack("HOST_HEARTBEAT", P.STATE_READY, 0)))
    for tag in range(4):
        node.on_frame(f.sp(tag, 1000 * (tag + 1)))          # the host primes the setpoints of cycles 0..3
    node.on_frame(f.fb(0, 10))                               # the plant's feedback 0 overtakes the RUN
    assert commands(bus) == []
    node.on_frame(f.run())
    node.on_frame(f.fb(1, 20))
    coeffs, _ = compile_for(node.params)
    model = board_init(coeffs)
    expect = [board_step(model, coeffs, 1000, 10), board_step(model, coeffs, 2000, 20)]
    assert [(c[1], c[2][:2]) for c in commands(bus)] == [(0, expect[0]), (1, expect[1])]
    assert node.steps == 2


def test_setpoints_of_the_cycles_lost_before_a_trip_are_not_used_16_cycles_later(board):
    """A setpoint streamed for a cycle whose feedback was lost stayed in its tag's slot across the
    watchdog trip (the trip path skipped the clearing of lost cycles), and 16 cycles later the board
    took it for the cycle with the same tag when that cycle's own setpoint was late: an unflagged,
    wrong setpoint, which the shadow reported as integer-model mismatches after every recovery."""
    node, bus, f = board
    for k in range(300):                                   # normal cycles, setpoint then feedback
        node.on_frame(f.sp(k & 15, 1000 + k))
        node.on_frame(f.fb(k & 15, 0))
    for k in range(300, 304):                              # setpoints streamed ahead, feedback lost
        node.on_frame(f.sp(k & 15, 1000 + k))
    for k in range(308, 316):                              # feedback back: trip, zeros, recovery
        if k >= 312:
            node.on_frame(f.sp(k & 15, 1000 + k))
        node.on_frame(f.fb(k & 15, 0))
    assert node.wd_trips == 1 and node.wd_zero_cmds >= 1 and node.state == P.STATE_RUN
    before = node.steps
    node.on_frame(f.fb(316 & 15, 0))     # cycle 316 (tag 12, as cycle 300): its own setpoint comes late
    cmd = commands(bus)[-1]
    assert node.steps == before + 1 and cmd[1] == 316 & 15
    assert cmd[2][2] & P.CMD_FLAG_SP_HELD, "the board used a setpoint without flagging it held"
    assert node.held == 1000 + 315                         # the last setpoint it used, not cycle 300's
