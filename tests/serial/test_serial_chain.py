"""The whole chain: plant node -> CAN -> bridge -> UART (pty) -> board -> UART -> bridge -> CAN -> plant.

The board is the integer firmware node (hil.bench.board_node) served over a pty by
hil.serial.board; the harness (hil.bench.harness) judges the run as it does over CAN.
"""
from __future__ import annotations

import time

import pytest

from hil.bench.harness import run_in_process
from hil.params import Params
from hil.serial.board import run_serial_in_process

N = 1200


@pytest.fixture(scope="module")
def params():
    return Params()


@pytest.fixture(scope="module")
def can_alone(params, tmp_path_factory):
    return run_in_process(params, tmp_path_factory.mktemp("can"), n_cycles=N, record=False, report=False)


@pytest.fixture(scope="module")
def through_serial(params, tmp_path_factory):
    return run_serial_in_process(params, tmp_path_factory.mktemp("serial"), n_cycles=N)


def test_lockstep_run_through_the_bridge_passes_the_harness_checks(through_serial):
    res, bridge, board = through_serial
    checks = {c["name"]: c for c in res.results["checks"]}
    assert res.passed, checks
    assert checks["board == integer model (bit-exact)"]["ok"] is True
    assert res.results["shadow"]["checked"] == N
    assert checks["every cycle answered"]["ok"] is True
    assert checks["no bad frames on the bus"]["ok"] is True
    # the link was clean and carried every cycle both ways
    link = bridge["link"]
    assert link["rx_crc_errors"] == link["rx_framing_errors"] == link["rx_frames_lost"] == 0
    assert bridge["latency_board"]["n"] >= N and bridge["latency_cycle"]["n"] >= N
    assert board["node"]["steps"] == N


def test_the_serial_chain_gives_the_same_verdicts_and_commands_as_can_alone(can_alone, through_serial):
    res, _, _ = through_serial
    ok = lambda r: {c["name"]: c["ok"] for c in r.results["checks"]}      # noqa: E731
    assert ok(res) == ok(can_alone)
    # lockstep is deterministic: the board's answers are the same integers, cycle by cycle
    cmds = lambda r: [c[:4] for c in r.record.cmd]                        # noqa: E731
    assert len(cmds(res)) == N
    assert cmds(res) == cmds(can_alone)
    assert res.results["shadow"]["float_dev_words_max"] == can_alone.results["shadow"]["float_dev_words_max"]


def _wait_frames(bridge, n, timeout=10.0):
    t_end = time.monotonic() + timeout
    while bridge.stats.up < n and time.monotonic() < t_end:
        time.sleep(0.005)


def test_a_board_that_stops_answering_is_reported_and_survived(params, tmp_path):
    """The board hangs for 0.4 s mid-run, then reboots: nothing crashes and every layer reports it."""
    events = {}

    def during(board, bridge):
        _wait_frames(bridge, 300)
        board.pause()                          # hung: the port stays open, nobody answers
        events["paused_at"] = bridge.stats.up
        time.sleep(0.4)
        events["silent"] = bridge.report()["board_silent"]
        board.reset()                          # reboots: new node, HELLO, state lost

    res, bridge, board = run_serial_in_process(params, tmp_path, n_cycles=N, during=during,
                                               plant_kwargs={"cmd_timeout": 0.02})
    checks = {c["name"]: c for c in res.results["checks"]}
    assert events["silent"] is True                         # the bridge saw it while it lasted
    assert bridge["board_silences"] >= 1 and bridge["board_resets"] == 1
    assert not bridge["board_silent"]                       # and the board answering again
    plant = res.results["nodes"]["plant"]
    assert plant["missing_cmd"] >= 10                       # the plant counted the missing commands
    assert checks["every cycle answered"]["ok"] is False    # the harness fails the run, honestly
    assert checks["run completed"]["ok"] is True            # but the run went to the end
    late = {c[0] for c in res.record.cmd if c[0] >= N - 200}
    assert len(late) >= 100                                 # commands came back after the reboot
    assert board["resets"] == 1 and board["node"]["steps"] < N   # the rebooted node started from 0


def test_cable_pulled_and_plugged_again_mid_run(params, tmp_path):
    def during(board, bridge):
        _wait_frames(bridge, 300)
        board.hangup()                         # the link device disappears
        time.sleep(0.3)
        board.replug()                         # and comes back under the same name

    res, bridge, board = run_serial_in_process(params, tmp_path, n_cycles=N, during=during,
                                               plant_kwargs={"cmd_timeout": 0.02})
    link = bridge["link"]
    assert link["disconnects"] == 1 and link["opens"] == 2 and link["open_failures"] >= 1
    assert link["tx_dropped"] >= 1                          # feedback sent while unplugged, counted
    assert res.results["nodes"]["plant"]["missing_cmd"] >= 5
    late = {c[0] for c in res.record.cmd if c[0] >= N - 200}
    assert len(late) >= 100                                 # the chain carried on afterwards
