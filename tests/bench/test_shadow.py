"""The shadow check replays the board's documented watchdog (issue 13 item 1): a watchdog trip is no
integer-model mismatch, and a realtime stall is reported as what it is, a deadline-miss rate."""
from __future__ import annotations

import time

from hil.bench.board_node import BoardNode
from hil.bench.harness import run_in_process
from hil.faults.campaign import Fault, run_fault
from hil.params import Params


def test_a_board_watchdog_trip_is_replayed_not_a_mismatch():
    # 8 lost feedbacks trip the board (5 periods); it answers 5 zero commands, frozen, then resumes
    run = run_fault(Params(), [Fault("drop", "PLANT_FEEDBACK", start=300, stop=308)], n_cycles=900)
    sh = run.results["shadow"]
    assert run.results["faults"]["board"]["trips"] == 1
    assert sh["watchdog_zero"] == run.results["faults"]["board"]["zero_commands"] == 4
    assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]        # 591 before the replay
    assert sh["float_violations"] == 0, sh["first_float_violation"]
    detail = {c["name"]: c["detail"] for c in run.results["checks"]}["board == integer model (bit-exact)"]
    assert "4 watchdog zero commands replayed frozen" in detail


class StallingBoard(BoardNode):
    """A board that stops for 8 periods once (its thread descheduled, as on a loaded machine)."""

    def _step(self, tag, phi_c, load, held):
        super()._step(tag, phi_c, load, held)
        if self.steps == 400:
            time.sleep(8 * self.params.controller.Ts)


def test_a_realtime_stall_fails_on_the_miss_rate_only(tmp_path):
    res = run_in_process(Params(), tmp_path, clock="realtime", n_cycles=1500, record=False, report=False,
                         board_factory=StallingBoard, max_miss_rate=1.0)
    r = res.results
    sh = r["shadow"]
    assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]
    assert sh["float_violations"] == 0, sh["first_float_violation"]
    assert r["nodes"]["plant"]["deadline_miss"] >= 5                 # the stall cost deadlines
    strict = [c for c in r["checks"] if c["ok"] is False]
    assert not strict, strict


class LosesOneFeedback:
    """Wraps the host's bus: the host never receives the feedback of its 200th cycle (a lost datagram)."""

    def __init__(self, bus):
        self.bus, self.n = bus, 0

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        from hil.wire import protocol as P
        m = self.bus.recv(timeout)
        if m is not None and m.arbitration_id == P.default_protocol().ID_FEEDBACK:
            self.n += 1
            if self.n == 201:
                return self.bus.recv(timeout)
        return m

    def shutdown(self):
        self.bus.shutdown()


def test_mismatches_after_a_feedback_the_harness_missed_name_that_cause(tmp_path):
    res = run_in_process(Params(), tmp_path, n_cycles=600, record=False, report=False,
                         bus_wrapper=lambda b, role: LosesOneFeedback(b) if role == "host" else b)
    sh = res.results["shadow"]
    # the lost feedback and the next one (the E2E receiver drops the frame after a counter gap)
    assert sh["unverifiable"] == 2 and sh["first_unverifiable"] == 200
    detail = {c["name"]: c["detail"] for c in res.results["checks"]}["board == integer model (bit-exact)"]
    assert sh["integer_exact_mismatches"] > 0 and sh["first_mismatch"]["cycle"] > 200
    assert "after cycle 200, whose feedback the harness did not receive" in detail
