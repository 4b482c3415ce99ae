"""The bridge's journal: which FEEDBACK each COMMAND answers, from the board's link ack.

The 4-bit cycle tag aliases when the board falls 16 periods behind, and the 8-bit link seq when it
falls 256 frames behind; the journal unwraps the acks (they never go back: the board handles
frames in order) and must name the right feedback at any lag.  :func:`hil.serial.pil.attribute_commands`
then puts that cycle on the harness's commands, or refuses when journal and commands disagree.
"""
from __future__ import annotations

import can

from hil.serial.bridge import Bridge
from hil.serial.framing import Frame
from hil.serial.link import MessageType
from hil.serial.pil import attribute_commands
from hil.serial.serial_bus import SerialBus


def _bridge():
    bus = can.Bus(interface="virtual", channel="journal-test")
    host = SerialBus("loop://", role="host")
    return Bridge(bus, host, journal=True), bus, host


def _cmd_frame(ack: int, tag: int) -> Frame:
    return Frame(int(MessageType.COMMAND), 0, ack, bytes((0, tag << 4, 0, 0, 0, 0, 0)))


def test_the_journal_names_the_answered_feedback_at_any_lag():
    """Per cycle three frames down (SETPOINT, FEEDBACK, MOTOR); the board answers FEEDBACK n with
    its ack = that frame's seq, lagging 0, 20 (tags alias) and 150 cycles (450 frames: seqs alias)."""
    for lag in (0, 20, 150):
        br, bus, host = _bridge()
        try:
            seq, fb_seq = 1, []               # seq 0 was the HELLO of the link's open
            for n in range(400):
                for mtype in (MessageType.SETPOINT, MessageType.FEEDBACK, MessageType.MOTOR):
                    if mtype == MessageType.FEEDBACK:
                        br._journal_fb(seq)
                        fb_seq.append(seq)
                    else:
                        br._journal_other(seq)
                    seq = (seq + 1) & 0xFF
                k = n - lag
                if k >= 0:
                    br._on_frame(_cmd_frame(fb_seq[k], k & 0xF), 0.0)
            assert br.journal == [(k, k & 0xF) for k in range(400 - lag)], lag
            assert len(br._fb_of_frame) <= 3 * lag + 3            # answered feedbacks are forgotten
        finally:
            host.shutdown()
            bus.shutdown()


def test_an_ack_that_names_no_feedback_or_another_cycle_is_journaled_as_none():
    br, bus, host = _bridge()
    try:
        br._journal_fb(1)                    # FEEDBACK of cycle 0
        br._journal_other(2)                 # a SETPOINT that releases the pending step (lockstep)
        br._on_frame(_cmd_frame(2, 0), 0.0)
        br._journal_fb(3)                    # FEEDBACK of cycle 1 releases pending cycle 0 ... then answers 1
        br._on_frame(_cmd_frame(3, 0), 0.0)
        br._on_frame(_cmd_frame(3, 1), 0.0)
        assert br.journal == [(None, 0), (None, 0), (1, 1)]
    finally:
        host.shutdown()
        bus.shutdown()


class _Rec:
    def __init__(self, ks):
        self.cmd = [(k, 1, 2, 0, 0.0) for k in ks]


def test_attribution_replaces_aliased_cycles_and_refuses_a_journal_that_does_not_line_up():
    rec = _Rec([0, 1, 18, 19])                         # the harness unwrapped 2, 3 to 18, 19 (a 16-cycle lag)
    cmd, info = attribute_commands(rec, [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)])
    assert [c[0] for c in cmd] == [0, 1, 2, 3] and info["differs"] == 2 and info["used"]
    cmd, info = attribute_commands(rec, [(0, 0), (1, 1), (None, 2), (3, 3)])
    assert [c[0] for c in cmd] == [0, 1, 18, 3] and info["unattributed"] == 1
    cmd, info = attribute_commands(rec, [(0, 0), (1, 1), (5, 2), (3, 3)])
    assert cmd is None and "tags disagree" in info["reason"]
    cmd, info = attribute_commands(rec, [(0, 0)])
    assert cmd is None and "fewer" in info["reason"]
    assert attribute_commands(rec, None)[0] is None


def _race(br, n: int = 60_000) -> list:
    """The two relay threads' journal calls at once: feedback sent (CAN -> UART) while acks arrive
    (UART -> CAN) 100 frames behind; the errors either thread raised."""
    import sys
    import threading
    errors, done = [], threading.Event()

    def down():
        try:
            for i in range(n):
                br._journal_fb(i & 0xFF)
        except Exception as e:        # noqa: BLE001 - the race shows up as any exception
            errors.append(e)
        finally:
            done.set()

    def up():
        try:
            i = 0
            while not done.is_set():
                br._journal_ack(max(0, br._n_fb - 100) & 0xFF)
                i += 1
        except Exception as e:        # noqa: BLE001
            errors.append(e)
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        ts = [threading.Thread(target=f) for f in (down, up)]
        for t in ts:
            t.start()
        for t in ts:
            t.join(60)
    finally:
        sys.setswitchinterval(old)
    return errors


def test_the_journal_is_safe_between_the_two_relay_threads():
    """Realtime PIL runs lost the UART -> CAN thread to 'dictionary changed size during iteration' in
    3 of 5 runs: the ack pruned the journal while the other thread added to it.  The control run
    without the lock shows the test can catch it."""
    import contextlib
    br, bus, host = _bridge()
    try:
        assert _race(br) == []
    finally:
        host.shutdown()
        bus.shutdown()
    br, bus, host = _bridge()
    try:
        br._journal_lock = contextlib.nullcontext()
        errors = _race(br)
        assert any(isinstance(e, RuntimeError) and "changed size" in str(e) for e in errors), errors
    finally:
        host.shutdown()
        bus.shutdown()
