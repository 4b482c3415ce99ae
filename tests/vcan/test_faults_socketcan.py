"""Fault injection and the watchdogs on real SocketCAN (vcan0 in the guest): a burst of corrupted
feedback trips the board's and the plant's watchdogs, both release, every corrupted frame is
counted by the board and the harness, and the nodes survive."""
from __future__ import annotations

import pytest

from hil.faults.campaign import Fault, run_fault
from hil.params import Params

pytestmark = pytest.mark.vcan


def test_corrupt_crc_burst_on_vcan0(vcan_channel):
    kw = dict(n_cycles=1800, interface="socketcan", channel=vcan_channel, cmd_timeout=0.1, sync_timeout=0.05)
    base = run_fault(Params(), [], **kw)          # the fault-free run: safety and recovery are judged against it
    run = run_fault(Params(), [Fault("corrupt_crc", "PLANT_FEEDBACK", start=200, stop=230)], baseline=base, **kw)   # 1800: the recovery is judged 1200 cycles after the burst
    a = run.assessment
    nodes = run.results["nodes"]
    assert a["injected"] == 30 and a["detected"] and a["reaction_periods"] == 0
    assert nodes["board"]["bad_crc"] == 30 and nodes["host"]["bad_crc"] == 30
    assert [e for e, _ in a["board_watchdog"]] == ["trip", "recover"]
    assert [e for e, _ in a["plant_watchdog"]] == ["trip", "recover"]
    assert a["stops"] and all(s["held"] for s in a["stops"])
    assert a["safe"] and a["recovered"], a
    assert not a["final_plant_off"] and not a["final_board_fault"]
