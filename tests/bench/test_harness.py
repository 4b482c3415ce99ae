"""The harness: it catches a wrong board, reports bad frames, records complete logs; separate processes."""
from __future__ import annotations

import json

import can
import pytest

from hil.wire import protocol as P
from hil.bench.board_node import BoardNode
from hil.bench.harness import run_in_process, run_subprocesses
from hil.params import Params
from hil.wire.recorder import read_log

PROTO = P.default_protocol()


class OffByOneBoard(BoardNode):
    """A board whose channel-1 word is one LSB high in one cycle (a rounding bug)."""
    bad_step = 700
    delta = 1

    def _send(self, frame_id, data):
        if frame_id == self.proto.ID_COMMAND and self.steps == self.bad_step:
            ctr, tag, (w1, w2, flags) = self.proto.unpack("BOARD_COMMAND", data)
            data = self.proto.pack("BOARD_COMMAND", ctr, tag, (w1 + self.delta, w2, flags))
        super()._send(frame_id, data)


def test_harness_catches_a_one_lsb_board_error_at_its_cycle(tmp_path):
    res = run_in_process(Params(), tmp_path, n_cycles=1500, board_factory=OffByOneBoard)
    r = res.results
    assert not res.passed
    sh = r["shadow"]
    assert sh["integer_exact_mismatches"] == 1
    assert sh["first_mismatch"]["cycle"] == OffByOneBoard.bad_step
    # the float tolerance is below one word (rounding of the output is the largest term), so one LSB
    # off is also outside the equivalence specification
    assert sh["float_violations"] == 1 and sh["first_float_violation"]["cycle"] == OffByOneBoard.bad_step
    failed = {c["name"] for c in r["checks"] if c["ok"] is False}
    assert failed == {"board == integer model (bit-exact)", "board ~ float reference (hil.equiv.equivalence tolerance)"}
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["pass"] is False and data["shadow"]["first_mismatch"]["cycle"] == OffByOneBoard.bad_step


class Injector:
    """Wraps the host's bus: at cycle 300 it also sends one bad frame of each kind to each node."""

    def __init__(self, bus):
        self.bus = bus
        self.sent = 0
        self.last_sp = None
        self.tx = P.Sender(PROTO, ["HOST_SETPOINT", "BOARD_COMMAND"])

    def send(self, msg, timeout=None):
        if msg.arbitration_id == PROTO.ID_SETPOINT:
            self.sent += 1
            if self.sent == 600:
                # skipped counter: a valid setpoint frame whose alive counter jumps by 2
                ctr, tag, vals = PROTO.unpack("HOST_SETPOINT", bytes(msg.data))
                msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                  data=PROTO.pack("HOST_SETPOINT", (ctr + 1) & 0xF, tag, vals))
        self.bus.send(msg, timeout)
        if msg.arbitration_id == PROTO.ID_SETPOINT:
            self.last_sp = bytes(msg.data)
            if self.sent == 300:
                self._inject()

    def _inject(self):
        def m(fid, data, **kw):
            return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.get("ext", False))
        if self.last_sp is not None:
            self.bus.send(can.Message(arbitration_id=PROTO.ID_SETPOINT, data=self.last_sp,
                                      is_extended_id=False))                 # stale: the same frame again
        sp = self.tx.pack("HOST_SETPOINT", 9, 0)
        bad = bytearray(sp)
        bad[2] ^= 0x40
        frames = [m(PROTO.ID_SETPOINT, sp[:4]),                     # wrong DLC (board)
                  m(PROTO.ID_SETPOINT, bytes(bad)),                 # bad CRC (board)
                  m(PROTO.ID_COMMAND, b"\x00" * 7),                 # bad CRC (plant)
                  m(0x6FF, b"\x01\x02")]                            # unknown ID (all)
        for f in frames:
            self.bus.send(f)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()


def test_bad_frames_during_a_run_are_counted_in_the_report_and_fail_it(tmp_path):
    res = run_in_process(Params(), tmp_path, n_cycles=1200, record=False,
                         bus_wrapper=lambda b, role: Injector(b) if role == "host" else b)
    r = res.results
    nodes = r["nodes"]
    assert nodes["board"]["bad_dlc"] == 1 and nodes["board"]["bad_crc"] == 1
    assert nodes["board"]["unknown_id"] == 1
    # a copy of a setpoint frame is stale; the frame whose counter jumped is skipped, and the genuine
    # frame after it then repeats that counter: stale too.  Both setpoints were dropped, the board
    # held the previous one for those cycles and said so (the shadow followed: still bit-exact)
    assert nodes["board"]["skipped"] == 1 and nodes["board"]["stale"] == 2
    assert r["shadow"]["setpoint_held"] == 2 and nodes["board"]["missing_sp"] == 2
    assert nodes["plant"]["bad_crc"] == 1 and nodes["plant"]["unknown_id"] == 1
    failed = {c["name"] for c in r["checks"] if c["ok"] is False}
    assert failed == {"no bad frames on the bus"}
    # the nodes kept running: every cycle answered, the board still bit-exact
    assert r["shadow"]["checked"] == 1200 and r["shadow"]["integer_exact_mismatches"] == 0
    text = (tmp_path / "summary.txt").read_text()
    assert "FAIL" in text and "bad_crc" in text


def test_recordings_are_complete_and_decode_with_the_dbc(tmp_path):
    run_in_process(Params(), tmp_path, n_cycles=400, report=False)
    blf = read_log(tmp_path / "bus.blf")
    log = read_log(tmp_path / "bus.log")
    assert len(blf) == len(log) > 3 * 400
    assert [(m.arbitration_id, bytes(m.data)) for m in blf] == [(m.arbitration_id, bytes(m.data)) for m in log]
    # both directions are in: the host's own setpoints and the nodes' frames
    ids = {m.arbitration_id for m in blf}
    assert {PROTO.ID_SETPOINT, PROTO.ID_FEEDBACK, PROTO.ID_COMMAND, PROTO.ID_STATUS, PROTO.ID_HOST_HB} <= ids
    db = PROTO.db
    for m in blf:
        db.decode_message(m.arbitration_id, bytes(m.data))
    assert sum(1 for m in blf if m.arbitration_id == PROTO.ID_COMMAND) == 400


@pytest.mark.parametrize("transport", ["udp", "hub"])
def test_separate_processes_over_a_loopback_transport(tmp_path, transport):
    res = run_subprocesses(Params(), tmp_path, n_cycles=1500, transport=transport)
    r = res.results
    assert res.passed, r["checks"]
    assert r["shadow"]["checked"] == 1500
    # the plant has sent feedback for cycles 0..1499; whether it integrates the last command before
    # the host's STOP reaches it is a race between two senders (udp_loopback sends to each peer in
    # turn, so the host can see command 1499 and answer STOP before the plant sees that command)
    assert r["plant_timing"]["counters"]["cycles"] >= 1499
    assert (tmp_path / "plant.log").read_text().startswith("CAN bus load")
    assert "127.0.0.1" in (tmp_path / "plant.log").read_text()
    assert ("udp_loopback" in (tmp_path / "plant.log").read_text()) == (transport == "udp")
