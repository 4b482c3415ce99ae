"""The fault criteria can fail (issue 13 item 6): safety on the load and torques in the fault window,
reporting only on the nodes' own frames, the error over the fault window."""
from __future__ import annotations

import pytest

from hil.faults.campaign import Fault, row_passed, run_fault
from hil.params import Params


@pytest.fixture(scope="module")
def baseline_off():
    return run_fault(Params(), [], n_cycles=2600, plant_watchdog=0, board_watchdog=0)


@pytest.fixture(scope="module")
def baseline():
    return run_fault(Params(), [], n_cycles=2600)


@pytest.mark.slow
def test_a_held_command_is_not_safe(baseline_off):
    """Dropped commands with the watchdogs off (the issue had 1,400 cycles; 300 here) used to be 'safe':
    only the speed reference was bounded, and a held command never exceeds it.  The load moves under it."""
    run = run_fault(Params(), [Fault("drop", "BOARD_COMMAND", start=600, stop=900)], n_cycles=2600,
                    plant_watchdog=0, board_watchdog=0, baseline=baseline_off)
    a = run.assessment
    assert a["held_cycles"] == 300 and a["held_move_mdeg"] > a["play_mdeg"]
    assert a["safe"] is False and not row_passed(a)


def test_the_same_outage_with_the_watchdog_is_a_controlled_stop(baseline):
    run = run_fault(Params(), [Fault("drop", "BOARD_COMMAND", start=600, stop=650)], n_cycles=2600,
                    baseline=baseline)
    a = run.assessment
    assert a["held_cycles"] == 9 and a["held_move_mdeg"] < a["play_mdeg"]      # 10th missing: amplifiers off
    assert a["stops"] and all(s["held"] for s in a["stops"]) and a["safe"] is True


def test_a_fault_only_the_harness_sees_is_not_reported(baseline):
    """Only the host receives BOARD_STATUS: its receiver counts the corrupted frames, but no node's own
    frames say anything, so the fault is detected and not reported (it used to count as reported)."""
    run = run_fault(Params(), [Fault("corrupt_crc", "BOARD_STATUS", start=600, stop=1000)], n_cycles=2600,
                    baseline=baseline, cmd_timeout=1.0)      # no command is lost: no spurious missing one
    a = run.assessment
    assert a["detected"] and a["detected_by"] == ["host.bad_crc"]
    assert a["reported"] is False and not row_passed(a)


@pytest.mark.slow
def test_the_error_is_measured_over_the_fault_window(baseline):
    harmless = run_fault(Params(), [Fault("duplicate", "PLANT_FEEDBACK", rate=0.1, start=600, stop=1000)],
                         n_cycles=2600, baseline=baseline, cmd_timeout=1.0).assessment
    costly = run_fault(Params(), [Fault("bus_off", "board", start=600, stop=700)], n_cycles=2600,
                       baseline=baseline).assessment
    assert harmless["added_err_mdeg"] < 0.01
    assert costly["added_err_mdeg"] > 5.0
    late = run_fault(Params(), [Fault("bus_off", "board", start=1500, stop=1540)], n_cycles=2600,
                     baseline=baseline).assessment
    assert late["worst_err_mdeg"] < 60.0          # not the start-up transient's 80 mdeg (cycles 300-1000)
