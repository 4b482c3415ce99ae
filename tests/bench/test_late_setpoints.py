"""A setpoint the host sends 9 or more periods late (realtime: its thread descheduled, even inside the
send) can pass the board's 4-bit late check and be taken, as the board documents, for the next cycle
with its tag.  The host records such sends (``HostRecord.sp_late``) and the shadow replays the board on
what it was given, instead of reporting the board wrong (issue 13: intermittent false mismatches)."""
from __future__ import annotations

import copy
import time

from hil.bench.analysis import analyze
from hil.bench.board_node import BoardNode
from hil.bench.harness import run_in_process
from hil.params import Params
from hil.sim.loop import guidance_angles, guidance_counts
from hil.wire import protocol as P

N = 1500
LATE, LOST = 600, 616          # the setpoint of 600 goes out about 12 periods late; the one of 616 is lost


class LateSender:
    """Wraps the host's bus: the setpoint of cycle LATE waits 16 periods (12 after its cycle: the host leads by 4) inside the send (the host thread
    descheduled there); the setpoint of LOST never reaches the bus, so the board keeps LATE's in its slot."""

    def __init__(self, bus, params):
        self.bus, self.Ts = bus, params.controller.Ts      # bus None: only the values
        cc = guidance_counts(guidance_angles(params, N), params.interface.load_encoder_bits)
        self.late, self.lost = int(cc[LATE]), int(cc[LOST])
        self.id_sp = P.default_protocol().ID_SETPOINT

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self.id_sp:
            phi = int.from_bytes(bytes(msg.data[2:6]), "little", signed=True)
            if phi == self.lost:
                return
            if phi == self.late:
                time.sleep(16 * self.Ts)
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()


class TellingBoard(BoardNode):
    """The board model, noting each setpoint it stepped with (to know whether it took the late one)."""

    def _step(self, tag, phi_c, load, held):
        self.used = getattr(self, "used", [])
        if not held and phi_c is not None:
            self.used.append(phi_c)
        super()._step(tag, phi_c, load, held)


def _run(tmp_path):
    params = Params()
    boards = []

    def board(*a, **kw):
        boards.append(TellingBoard(*a, **kw))
        return boards[-1]
    res = run_in_process(params, tmp_path, clock="realtime", n_cycles=N, record=False, report=False,
                         bus_wrapper=lambda b, role: LateSender(b, params) if role == "host" else b,
                         max_miss_rate=1.0, board_factory=board)
    late_value = LateSender(None, params).late
    return res, late_value in boards[0].used     # sent after its cycle: any use is for a later one


def _integer(res_or_results):
    return {c["name"]: c for c in res_or_results["checks"]}["board == integer model (bit-exact)"]


def test_a_setpoint_sent_12_periods_late_is_replayed_as_the_board_took_it(tmp_path):
    took = []
    for i in range(4):               # realtime: on a loaded machine the board may drop it as late instead
        res, board_took_it = _run(tmp_path / str(i))
        sh = res.results["shadow"]
        assert res.record.sp_late.get(LATE, 0) >= 9, res.record.sp_late   # 16 periods less the lead of 4
        assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]
        assert sh["float_violations"] == 0, sh["first_float_violation"]
        assert sh["late_setpoints_used"] == ({LOST: LATE} if board_took_it else {})
        took.append(board_took_it)
        if board_took_it:
            break
    assert any(took), "the board never took the late setpoint: the test did not exercise its case"
    assert "sent 9+ periods late" in _integer(res.results)["detail"]
    # without the host's record of the late send, the same run is 'board wrong' from cycle 616 on
    blind = copy.deepcopy(res.record)
    blind.sp_late = {}
    fm = analyze(blind, Params(), clock="realtime", max_miss_rate=1.0)["shadow"]["first_mismatch"]
    assert fm is not None and fm["cycle"] == LOST


def test_a_wrong_word_at_that_cycle_is_still_a_mismatch(tmp_path):
    res, _ = _run(tmp_path)
    rec = copy.deepcopy(res.record)
    i = next(i for i, c in enumerate(rec.cmd) if c[0] == LOST)
    k, w1, *rest = rec.cmd[i]
    rec.cmd[i] = (k, w1 + 1, *rest)                   # the board's own fault at the same cycle
    out = analyze(rec, Params(), clock="realtime", max_miss_rate=1.0)
    assert out["shadow"]["integer_exact_mismatches"] >= 1 and _integer(out)["ok"] is False
    assert out["shadow"]["late_setpoints_used"] == {}


def test_late_setpoints_bound_the_plant_cycle_by_the_feedback_stamps():
    from hil.bench.record import late_setpoints
    fb = {k: (0, 100.0 + k * 0.001) for k in range(50)}
    fb[31] = (0, 100.0295)                 # stamped before 30 (two senders' clocks): the bound is a maximum
    # cycle 20's send returned after feedback 30 was stamped: at most 10 late; cycle 40's before 39 was
    out = late_setpoints(fb, {20: 100.0305, 40: 100.0385, 45: 99.0}, {}, 8)
    assert out == {20: 11}                 # feedback 31 (stamped 100.0295) was out too
    assert late_setpoints(fb, {20: 100.0305}, {20: 14}, 8) == {20: 14}     # the judgement at the send kept
    assert late_setpoints(fb, {20: 100.0305}, {}, 12) == {}
    assert late_setpoints({}, {20: 1.0}, {7: 9}, 8) == {7: 9}
