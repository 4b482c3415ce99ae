"""Plant and board nodes on python-can's virtual bus: exact lockstep, bad frames, setpoint handling."""
from __future__ import annotations

import threading
import time
import uuid

import can
import numpy as np
import pytest

from firmware_model.board_q import board_init, board_step
from hil.wire import protocol as P
from hil.bench.board_node import BoardNode, compile_for
from hil.bench.harness import run_in_process
from hil.params import Params
from hil.bench.plant_node import PlantNode
from hil.sim.loop import run_loop
from virtual_plant.encoders import absolute_counts

PROTO = P.default_protocol()


def _chan() -> str:
    return f"test-{uuid.uuid4().hex}"


def _msg(fid, data):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


@pytest.mark.parametrize("compensator", ["cross", "bias"])
def test_lockstep_over_can_reproduces_the_in_process_loop_bit_for_bit(compensator):
    params = Params().replace(controller={"compensator": compensator})
    n = 2500
    res = run_in_process(params, ".", n_cycles=n, record=False, report=False)
    rec = res.record
    # the same loop without CAN: hil.sim.loop.run_loop with the integer board
    coeffs, _ = compile_for(params)
    st = board_init(coeffs)
    wl = params.speed_word_lsb
    words = []

    def board(cc, cl):
        w1, w2 = board_step(st, coeffs, cc, cl)
        words.append((w1, w2))
        return w1 * wl, w2 * wl
    tr = run_loop(params, board, n)
    bits = params.interface.load_encoder_bits
    can_words = [(w1, w2) for (_k, w1, w2, _f, _t) in sorted(rec.cmd)]
    assert [c[0] for c in sorted(rec.cmd)] == list(range(n))
    assert can_words == words
    enc = [absolute_counts(float(x), bits) for x in tr.phi_load]
    assert [rec.fb[k][0] for k in range(n)] == enc
    # status snapshots: the plant's values at t_k with the command applied, quantised by the DBC scale
    sc = {s.name: s.scale for s in PROTO.db.get_message_by_name("PLANT_STATUS").signals}
    assert len(rec.status) >= n // 6 - 1
    for (k, i1, i2, u1, u2, wload, t1, t2, _faults) in rec.status:
        assert i1 == round(tr.i1[k] / sc["PS_I1"]) and i2 == round(tr.i2[k] / sc["PS_I2"])
        assert u1 == round(tr.u1[k] / sc["PS_U1"]) and u2 == round(tr.u2[k] / sc["PS_U2"])
        assert wload == round(tr.w_load[k] / sc["PS_WLoad"])
        assert t1 == round(tr.tau_g1[k] / sc["PS_TauG1"]) and t2 == round(tr.tau_g2[k] / sc["PS_TauG2"])
    assert res.passed, res.results["checks"]


class _Node:
    """Run a node's serve() in a thread; collect what it sends on a probe bus."""

    def __init__(self, node):
        self.node = node
        self.thread = threading.Thread(target=node.serve, daemon=True)
        self.thread.start()

    def stop(self):
        self.node.stop_event.set()
        self.thread.join(5)
        assert not self.thread.is_alive()


def _collect(bus, seconds, until=None):
    out = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        m = bus.recv(0.02)
        if m is not None:
            out.append(m)
            if until is not None and until(m):
                break
    return out


def _board_status(frames, rx):
    pages = {}
    for m in frames:
        r = rx.feed(m)
        if r and r[0] == "BOARD_STATUS":
            pages[r[1]] = r[2]
    return pages


def test_board_counts_and_drops_every_kind_of_bad_frame_and_keeps_working():
    ch = _chan()
    params = Params()
    bb, probe = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    board = BoardNode(bb, params)
    node = _Node(board)
    try:
        tx = P.Sender(PROTO, ["PLANT_FEEDBACK", "HOST_SETPOINT", "HOST_HEARTBEAT"])
        probe.send(_msg(PROTO.ID_HOST_HB, tx.pack("HOST_HEARTBEAT", P.STATE_RUN, 0)))
        good = tx.pack("HOST_SETPOINT", 0, 1000)
        probe.send(_msg(PROTO.ID_SETPOINT, good))
        probe.send(_msg(PROTO.ID_SETPOINT, good))                       # stale (same counter)
        probe.send(_msg(PROTO.ID_SETPOINT, good[:-1]))                  # wrong DLC
        bad = bytearray(tx.pack("HOST_SETPOINT", 1, 2000))
        bad[0] ^= 0xFF
        probe.send(_msg(PROTO.ID_SETPOINT, bytes(bad)))                  # bad CRC
        tx.counters["HOST_SETPOINT"] = (tx.counters["HOST_SETPOINT"] + 3) & 0xF
        probe.send(_msg(PROTO.ID_SETPOINT, tx.pack("HOST_SETPOINT", 1, 2000)))   # skipped counter
        probe.send(_msg(0x555, b"\x00\x01\x02"))                         # unknown ID
        probe.send(can.Message(arbitration_id=PROTO.ID_FEEDBACK, data=b"\0" * 6, is_extended_id=True))
        # the board still answers valid feedback
        probe.send(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", 0, 0)))
        frames = _collect(probe, 2.0, until=lambda m: m.arbitration_id == PROTO.ID_COMMAND)
        rx = P.Receiver(PROTO, ["BOARD_COMMAND", "BOARD_STATUS"])
        cmds = [rx.feed(m) for m in frames if m.arbitration_id == PROTO.ID_COMMAND]
        assert len(cmds) == 1 and cmds[0] is not None
        name, tag, (w1, w2, flags) = cmds[0]
        assert tag == 0 and not flags & P.CMD_FLAG_SP_HELD      # it used the good setpoint 1000
        assert w1 > 0 and w2 >= 0
        st = board.rx.stats
        assert (st.stale, st.bad_dlc, st.bad_crc, st.skipped, st.unknown_id) == (1, 1, 1, 1, 2)
        # and the counts go out in BOARD_STATUS
        board.final_burst()
        pages = _board_status(_collect(probe, 0.5), rx)
        assert pages[1] == (1, 1, 1)                  # bad DLC, bad CRC, stale
        assert pages[2][:2] == (1, 2)                 # skipped, unknown
    finally:
        node.stop()
        bb.shutdown()
        probe.shutdown()


def test_board_holds_a_missing_setpoint_counts_late_ones_and_sync_waits():
    ch = _chan()
    params = Params()
    bb, probe = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    board = BoardNode(bb, params, sync=False)
    try:
        tx = P.Sender(PROTO, ["PLANT_FEEDBACK", "HOST_SETPOINT", "HOST_HEARTBEAT"])
        feed = board.on_frame
        feed(_msg(PROTO.ID_HOST_HB, tx.pack("HOST_HEARTBEAT", P.STATE_RUN, 0)))
        feed(_msg(PROTO.ID_SETPOINT, tx.pack("HOST_SETPOINT", 0, 500)))
        feed(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", 0, 0)))
        feed(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", 1, 0)))      # no setpoint 1: hold 500
        feed(_msg(PROTO.ID_SETPOINT, tx.pack("HOST_SETPOINT", 1, 900)))     # too late for cycle 1
        assert board.missing_sp == 1 and board.late_sp == 1
        cmds = [PROTO.unpack("BOARD_COMMAND", m.data) for m in _collect(probe, 0.3)
                if m.arbitration_id == PROTO.ID_COMMAND]
        assert [c[1] for c in cmds] == [0, 1]
        assert not cmds[0][2][2] & P.CMD_FLAG_SP_HELD and cmds[1][2][2] & P.CMD_FLAG_SP_HELD
        # the held step equals a step with the previous setpoint
        coeffs, _ = compile_for(params)
        st = board_init(coeffs)
        ref = [board_step(st, coeffs, 500, 0), board_step(st, coeffs, 500, 0)]
        assert [c[2][:2] for c in cmds] == ref
    finally:
        bb.shutdown()
        probe.shutdown()
    # sync mode: the step waits for the setpoint, then gives up after sync_timeout
    ch = _chan()
    bb, probe = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    board = BoardNode(bb, params, sync=True, sync_timeout=0.2)
    node = _Node(board)
    try:
        tx = P.Sender(PROTO, ["PLANT_FEEDBACK", "HOST_SETPOINT", "HOST_HEARTBEAT"])
        probe.send(_msg(PROTO.ID_HOST_HB, tx.pack("HOST_HEARTBEAT", P.STATE_RUN, 0)))
        probe.send(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", 0, 0)))
        early = _collect(probe, 0.1)
        assert not [m for m in early if m.arbitration_id == PROTO.ID_COMMAND]
        probe.send(_msg(PROTO.ID_SETPOINT, tx.pack("HOST_SETPOINT", 0, 700)))
        got = _collect(probe, 1.0, until=lambda m: m.arbitration_id == PROTO.ID_COMMAND)
        c = PROTO.unpack("BOARD_COMMAND", got[-1].data)
        assert c[1] == 0 and not c[2][2] & P.CMD_FLAG_SP_HELD
        probe.send(_msg(PROTO.ID_FEEDBACK, tx.pack("PLANT_FEEDBACK", 1, 0)))
        t0 = time.monotonic()
        got = _collect(probe, 2.0, until=lambda m: m.arbitration_id == PROTO.ID_COMMAND)
        waited = time.monotonic() - t0
        c = PROTO.unpack("BOARD_COMMAND", got[-1].data)
        assert c[1] == 1 and c[2][2] & P.CMD_FLAG_SP_HELD
        assert 0.15 < waited < 1.5
    finally:
        node.stop()
        bb.shutdown()
        probe.shutdown()


def _diag(frames):
    rx = P.Receiver(PROTO, ["PLANT_DIAG", "PLANT_FEEDBACK", "PLANT_HEARTBEAT"])
    pages, fbs = {}, []
    for m in frames:
        r = rx.feed(m)
        if r and r[0] == "PLANT_DIAG":
            pages[r[1]] = r[2]
        elif r and r[0] == "PLANT_FEEDBACK":
            fbs.append(r)
    return pages, fbs


def test_plant_lockstep_counts_missing_late_and_bad_commands():
    ch = _chan()
    params = Params()
    pb, probe = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    plant = PlantNode(pb, params, "lockstep", autostart=True, max_cycles=6, runs=1, cmd_timeout=0.15)
    node = _Node(plant)
    try:
        tx = P.Sender(PROTO, ["BOARD_COMMAND"])
        rx = P.Receiver(PROTO, ["PLANT_FEEDBACK"])

        def next_fb():
            for m in _collect(probe, 2.0, until=lambda m: m.arbitration_id == PROTO.ID_FEEDBACK):
                if m.arbitration_id == PROTO.ID_FEEDBACK:
                    return rx.feed(m)[1]
        assert next_fb() == 0
        probe.send(_msg(PROTO.ID_COMMAND, tx.pack("BOARD_COMMAND", 0, 100, 100, 0)))     # on time
        assert next_fb() == 1
        probe.send(_msg(PROTO.ID_COMMAND, tx.pack("BOARD_COMMAND", 0, 5, 5, 0)))         # answers cycle 0: late
        bad = bytearray(tx.pack("BOARD_COMMAND", 1, 7, 7, 0))
        bad[4] ^= 1
        probe.send(_msg(PROTO.ID_COMMAND, bytes(bad)))                                  # bad CRC
        probe.send(_msg(PROTO.ID_COMMAND, b"\x00\x01"))                                  # wrong DLC
        probe.send(_msg(0x7AB, b"\x00"))                                                 # unknown ID
        assert next_fb() == 2                 # cycle 1 timed out: missing
        for k in (2, 3, 4, 5):
            probe.send(_msg(PROTO.ID_COMMAND, tx.pack("BOARD_COMMAND", k, 100, 100, 0)))
            if k < 5:
                assert next_fb() == k + 1
        node.thread.join(3)
        c = plant.counters
        # cycle 1 timed out; the command of cycle 2 followed a corrupt frame, so its alive counter
        # skipped one value: counted and dropped too (the receiver resynchronises on it)
        assert (c.cycles, c.late_cmd, c.missing_cmd, c.deadline_miss) == (6, 1, 2, 2)
        st = plant.rx.stats
        assert (st.bad_crc, st.bad_dlc, st.unknown_id, st.skipped, st.stale) == (1, 1, 1, 1, 0)
        pages, _ = _diag(_collect(probe, 0.3))
        assert pages[0] == (1, 1, 0)                  # bad DLC, bad CRC, stale
        assert pages[1] == (1, 1, 1)                  # skipped, unknown ID, late
        assert pages[2][:2] == (2, 2)                 # missing, deadline misses
        assert pages[2][3] == P.STATE_STOP
    finally:
        node.stop()
        pb.shutdown()
        probe.shutdown()


def test_plant_realtime_without_a_board_misses_every_deadline_and_keeps_time():
    ch = _chan()
    params = Params()
    pb, probe = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    plant = PlantNode(pb, params, "realtime", autostart=True, max_cycles=200, runs=1, spin_s=0.0)
    t0 = time.monotonic()
    plant.serve()
    wall = time.monotonic() - t0
    try:
        c = plant.counters
        assert c.cycles == 200 and c.missing_cmd == 200 and c.deadline_miss == 200
        assert 0.18 < wall < 2.0              # 200 periods of 1 ms, on a busy machine
        st = plant.timing_stats()
        assert st["period_jitter_us"]["n"] == 199 and st["turnaround_us"]["n"] == 0
        assert abs(st["period_jitter_us"]["mean"]) < 1000
    finally:
        pb.shutdown()
        probe.shutdown()


def test_nodes_never_crash_on_random_garbage():
    rng = np.random.default_rng(7)
    params = Params()
    ch = _chan()
    bb = can.Bus(interface="virtual", channel=ch)
    board = BoardNode(bb, params)
    ids = [s.frame_id for s in PROTO.specs.values()] + [0x0, 0x7FF, 0x123]
    try:
        for _ in range(3000):
            fid = int(rng.choice(ids))
            n = int(rng.integers(0, 9))
            board.on_frame(_msg(fid, bytes(rng.integers(0, 256, n, dtype=np.uint8))))
        st = board.rx.stats
        assert st.dropped() + st.accepted + st.ignored == 3000
        assert st.bad_crc > 0 and st.bad_dlc > 0 and st.unknown_id > 0
    finally:
        bb.shutdown()
