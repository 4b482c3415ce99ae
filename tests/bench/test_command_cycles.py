"""hil.bench.command_cycles: a command is filed under the cycle it answers, whether 16 or more feedbacks
went by without one because commands were lost (a board bus-off) or because the board lagged behind
its queue (issue 13: false integer-model mismatches in realtime on a loaded machine)."""
from __future__ import annotations

import time

from hil.bench.board_node import BoardNode
from hil.bench.command_cycles import AHEAD_PROOF, CommandCycles
from hil.bench.harness import run_in_process
from hil.params import Params


def _file(events):
    """Feed ('fb', k) / ('cmd', k) events as the host sees them (tags only); the filed cycles."""
    cc, cmds, k_fb = CommandCycles(), [], -1
    for kind, k in events:
        if kind == "fb":
            k_fb = k
        else:
            cc.file(cmds, k & 0xF, k_fb, (k,))
    return cc, cmds


def _check_filed(cmds):
    """Each entry carries its true cycle as payload: filed == true."""
    return [(filed, true) for (filed, true) in cmds if filed != true]


def test_commands_in_step_with_their_feedback_keep_their_cycle_overtaking_included():
    ev = []
    for k in range(100):
        ev += [("cmd", k), ("fb", k)] if k % 3 == 0 else [("fb", k), ("cmd", k)]   # overtakes by one
    cc, cmds = _file(ev)
    assert _check_filed(cmds) == [] and len(cmds) == 100
    assert cc.jumps_report(cmds) == []


def test_lost_commands_file_the_next_one_on_the_latest_cycle():
    # commands 50..89 lost (a board bus-off): the board answers 90 right after its feedback
    ev = []
    for k in range(200):
        ev.append(("fb", k))
        if not 50 <= k < 90:
            ev.append(("cmd", k))
    cc, cmds = _file(ev)
    assert _check_filed(cmds) == []
    assert cc.jumps_report(cmds) == [{"cycle": 90, "moved_back": 0, "earlier_candidates": 2}]


def test_a_board_lagging_behind_its_queue_is_proven_by_its_catch_up_burst():
    # the board stops answering at 50 for 40 periods (its queue keeps the feedback), then drains it
    # five times faster than the feedback comes: its commands come 40 periods late, then catch up
    ev, nxt = [], 0
    for k in range(300):
        ev.append(("fb", k))
        if k < 50 or k >= 90:
            for _ in range(5 if k >= 90 else 1):
                if nxt <= k:
                    ev.append(("cmd", nxt))
                    nxt += 1
    cc, cmds = _file(ev)
    assert len(cmds) == 300 and _check_filed(cmds) == []
    assert cc.jumps_report(cmds) == [{"cycle": 50, "moved_back": 32, "earlier_candidates": 0}]
    assert not cc.pending


def test_a_command_ahead_of_the_feedback_moves_nothing_without_a_jump_to_undo():
    # the host lost 20 feedbacks (its own receive), the board answered them: commands run ahead of
    # the host's feedback count, which is no proof against any filing (there was no jump)
    ev = []
    for k in range(100):
        if not 40 <= k < 60:
            ev.append(("fb", k))
        ev.append(("cmd", k))
    cc, cmds = _file(ev)
    assert max(c[0] - 39 for c in cmds if c[1] < 60) > AHEAD_PROOF        # the situation the test is about
    assert _check_filed(cmds) == [] and cc.jumps_report(cmds) == []


class LaggingBoard(BoardNode):
    """A board whose thread stops for 40 periods once while its receive queue keeps every frame (as a
    descheduled thread or process on a loaded machine): it answers the queued feedback 40 periods late."""

    def _step(self, tag, phi_c, load, held):
        super()._step(tag, phi_c, load, held)
        if self.steps == 400:
            time.sleep(40 * self.params.controller.Ts)


def test_a_board_lagging_40_periods_in_realtime_is_no_integer_model_mismatch(tmp_path):
    # before hil.bench.command_cycles: every command after the stall filed 32 cycles late, 1,064 false
    # mismatches in 3 of 3 runs
    res = run_in_process(Params(), tmp_path, clock="realtime", n_cycles=1500, record=False, report=False,
                         board_factory=LaggingBoard, max_miss_rate=1.0)
    r = res.results
    sh = r["shadow"]
    assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]
    assert sh["float_violations"] == 0, sh["first_float_violation"]
    jumps = r["command_jumps"]           # the stall's (a loaded machine may add lags of its own)
    assert any(390 <= j["cycle"] <= 460 and j["moved_back"] >= 32 and j["earlier_candidates"] == 0
               for j in jumps), jumps
    ks = [c[0] for c in res.record.cmd]
    assert ks == sorted(set(ks)) and ks[-1] == 1499


def _integer_detail(rec):
    from hil.bench.analysis import analyze
    res = analyze(rec, Params())
    return {c["name"]: c["detail"] for c in res["checks"]}["board == integer model (bit-exact)"]


def _with_wrong_word(rec, cycle):
    """The record as if the board had sent w1 + 1 at ``cycle`` (a genuine board fault)."""
    import copy
    rec = copy.deepcopy(rec)
    i = next(i for i, c in enumerate(rec.cmd) if c[0] == cycle)
    k, w1, *rest = rec.cmd[i]
    rec.cmd[i] = (k, w1 + 1, *rest)
    return rec


def test_a_mismatch_after_an_unresolved_jump_names_the_ambiguity_as_a_possible_cause():
    from hil.faults.campaign import Fault, run_fault
    run = run_fault(Params(), [Fault("bus_off", "board", start=600, stop=640)], n_cycles=1000,
                    board_watchdog=0, plant_watchdog=0)
    jump = run.results["command_jumps"]
    assert [j["earlier_candidates"] for j in jump] == [2] and jump[0]["cycle"] >= 640
    assert "4-bit tags" not in _integer_detail(run.record)                # exact: nothing to explain
    after = _integer_detail(_with_wrong_word(run.record, 800))
    assert after.startswith("1 mismatches") and f"from cycle {jump[0]['cycle']} on" in after
    assert "4-bit tags cannot tell the two apart" in after
    before = _integer_detail(_with_wrong_word(run.record, 300))         # before the jump: not the cause
    assert before.startswith("1 mismatches") and "4-bit tags" not in before
