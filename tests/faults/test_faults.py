"""Fault injection (hil/faults/campaign.py): the wrapper does what each kind says, and in lockstep bench
runs every kind is detected, counted, reported in the harness report, the drive stays safe and
recovers (criteria: docs/faults.md)."""
from __future__ import annotations

import json

import can
import pytest

from hil.wire import protocol as P
from hil.cli import main
from hil.faults.campaign import (KINDS, CycleClock, Fault, FaultPlan, FaultyBus, campaign, default_campaign,
                        row_passed, run_fault)
from hil.params import Params

PROTO = P.default_protocol()


class ListBus:
    def __init__(self):
        self.sent = []
        self.inbox = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return self.inbox.pop(0) if self.inbox else None

    def shutdown(self):
        pass


def wrap(*faults, role="plant", seed=1):
    inner = ListBus()
    clock = CycleClock()
    return FaultyBus(inner, FaultPlan(faults, seed=seed), role, clock), inner, clock


def fb_frames(n):
    tx = P.Sender(PROTO, ["PLANT_FEEDBACK"])
    return [can.Message(arbitration_id=PROTO.ID_FEEDBACK, is_extended_id=False,
                        data=tx.pack("PLANT_FEEDBACK", k & 0xF, 1000 + k)) for k in range(n)]


def received(frames):
    rx = P.Receiver(PROTO, ["PLANT_FEEDBACK", "BOARD_COMMAND"])
    return [rx.feed(m) for m in frames], rx.stats


def test_drop_duplicate_corrupt_wrong_dlc_in_a_window():
    bus, inner, _ = wrap(Fault("drop", "PLANT_FEEDBACK", start=2, stop=3),
                         Fault("duplicate", "PLANT_FEEDBACK", start=4, stop=5),
                         Fault("corrupt_crc", "PLANT_FEEDBACK", start=6, stop=7),
                         Fault("wrong_dlc", "PLANT_FEEDBACK", start=8, stop=9))
    for m in fb_frames(10):
        bus.send(m)
    assert len(inner.sent) == 10                    # 10 - 1 dropped + 1 duplicate
    tags = [PROTO.unpack("PLANT_FEEDBACK", bytes(m.data))[1] if len(m.data) == 6 else None
            for m in inner.sent]
    assert tags == [0, 1, 3, 4, 4, 5, 6, 7, None, 9]
    _, st = received(inner.sent)
    # the frame after each lost one (dropped, corrupted, wrong DLC) has a counter 2 ahead: skipped
    assert (st.skipped, st.stale, st.bad_crc, st.bad_dlc) == (3, 1, 1, 1)
    assert [s.injected for s in bus.plan.stats] == [1, 1, 1, 1]
    assert len(inner.sent[8].data) == 5


def test_freeze_and_jump_keep_a_valid_crc():
    bus, inner, _ = wrap(Fault("freeze_counter", "PLANT_FEEDBACK", start=3, stop=6))
    for m in fb_frames(8):
        bus.send(m)
    ctrs = [m.data[1] & 0xF for m in inner.sent]
    assert ctrs == [0, 1, 2, 3, 3, 3, 6, 7]
    _, st = received(inner.sent)
    assert st.bad_crc == 0 and st.stale == 2
    bus, inner, _ = wrap(Fault("jump_counter", "PLANT_FEEDBACK", start=3, stop=4, jump=5))
    for m in fb_frames(6):
        bus.send(m)
    assert [m.data[1] & 0xF for m in inner.sent] == [0, 1, 2, 8, 9, 10]     # the sender's counter jumped
    _, st = received(inner.sent)
    assert st.bad_crc == 0 and st.skipped == 1 and st.accepted == 5


def test_delay_is_released_by_the_cycle_clock_and_reorder_swaps():
    bus, inner, clock = wrap(Fault("delay", "PLANT_FEEDBACK", start=1, stop=2, delay=2))
    for m in fb_frames(5):
        bus.send(m)
    assert [m.data[1] & 0xF for m in inner.sent] == [0, 2, 1, 3, 4]   # cycle 1 released at cycle 3
    bus, inner, _ = wrap(Fault("reorder", "BOARD_COMMAND", start=0, stop=1), role="board")
    tx = P.Sender(PROTO, ["BOARD_COMMAND"])
    cmds = [can.Message(arbitration_id=PROTO.ID_COMMAND, is_extended_id=False,
                        data=tx.pack("BOARD_COMMAND", k, 1, 2, 0)) for k in range(3)]
    for k, m in enumerate(cmds):
        bus.clock.cycle = k
        bus.send(m)
    assert [m.data[1] & 0xF for m in inner.sent] == [1, 0, 2]


def test_bus_off_refuses_sends_and_loses_received_frames():
    bus, inner, clock = wrap(Fault("bus_off", "board", start=0, stop=2), role="board")
    clock.cycle = 0
    with pytest.raises(can.CanOperationError, match="bus-off"):
        bus.send(fb_frames(1)[0])
    inner.inbox = fb_frames(2)
    assert bus.recv(0.01) is None and bus.lost_rx == 2
    clock.cycle = 2
    bus.send(fb_frames(1)[0])
    assert len(inner.sent) == 1


def test_rates_are_reproducible_and_bad_specs_are_refused():
    def count(seed):
        bus, inner, _ = wrap(Fault("drop", "PLANT_FEEDBACK", rate=0.3), seed=seed)
        for m in fb_frames(400):
            bus.send(m)
        return 400 - len(inner.sent)
    assert count(7) == count(7) and 80 < count(7) < 160 and count(7) != count(8)
    for kw, msg in ((dict(kind="smash"), "unknown fault kind"),
                    (dict(kind="drop", target="NOPE"), "message of the DBC"),
                    (dict(kind="bus_off", target="host", start=0, stop=1), "plant, board"),
                    (dict(kind="drop", target="BOARD_COMMAND", rate=2.0), "rate must be in 0..1"),
                    (dict(kind="babble"), "needs a window"),
                    (dict(kind="drop", target="BOARD_COMMAND", start=5, stop=5), "must be after")):
        with pytest.raises(ValueError, match=msg):
            Fault(**kw)
    assert set(f.kind for f in default_campaign()) == set(KINDS)


# ------------------------------------------------------------------ in the bench
CAMPAIGN = [
    Fault("drop", "PLANT_FEEDBACK", rate=0.05, start=600, stop=1000),
    Fault("drop", "BOARD_COMMAND", start=600, stop=650),
    Fault("delay", "BOARD_COMMAND", rate=0.05, delay=2, start=600, stop=1000),
    Fault("duplicate", "PLANT_FEEDBACK", rate=0.1, start=600, stop=1000),
    Fault("reorder", "BOARD_COMMAND", rate=0.05, start=600, stop=1000),
    Fault("corrupt_crc", "PLANT_FEEDBACK", rate=0.05, start=600, stop=1000),
    Fault("corrupt_crc", "PLANT_FEEDBACK", start=600, stop=630),
    Fault("freeze_counter", "BOARD_COMMAND", start=600, stop=630),
    Fault("jump_counter", "PLANT_FEEDBACK", rate=0.01, start=600, stop=1000),
    Fault("wrong_dlc", "HOST_SETPOINT", rate=0.05, start=600, stop=1000),
    Fault("babble", per_period=20, start=600, stop=800),
    Fault("bus_off", "board", start=600, stop=700),
    Fault("bus_off", "plant", start=600, stop=612),
]


@pytest.fixture(scope="module")
def rows():
    base, rows = campaign(Params(), CAMPAIGN, n_cycles=3000)
    assert all(c["ok"] is not False for c in base.results["checks"]), base.results["checks"]
    return {(r.fault.kind, r.fault.target, r.fault.rate): r for r in rows}


@pytest.mark.slow                     # the whole campaign (~40 s): in the slow set of .ci/run
@pytest.mark.parametrize("f", CAMPAIGN, ids=[f"{f.kind}-{f.target or 'bus'}-{f.rate or 'burst'}" for f in CAMPAIGN])
def test_each_fault_is_detected_reported_safe_and_recovered(rows, f):
    a = rows[(f.kind, f.target, f.rate)].assessment
    assert a["injected"] > 0
    assert a["detected"] and a["reaction_periods"] is not None and a["reaction_periods"] <= 1, a
    assert a["reported"], a["report_counters"]
    assert a["safe"], (a["w_ref_max"], a["stops"])
    assert a["recovered"], (a["tail_err_mdeg"], a["tail_err_base_mdeg"])
    assert row_passed(a)


@pytest.mark.slow                     # uses the whole campaign (rows)
def test_counts_match_what_was_injected(rows):
    def nodes(kind, target, rate):
        return rows[(kind, target, rate)].results["nodes"]
    inj = {(r.fault.kind, r.fault.target, r.fault.rate): r.assessment["injected"] for r in rows.values()}
    k = ("corrupt_crc", "PLANT_FEEDBACK", 0.05)
    assert nodes(*k)["board"]["bad_crc"] == inj[k]           # every corrupted feedback counted by the board
    assert nodes(*k)["host"]["bad_crc"] == inj[k]            # and by the harness
    k = ("duplicate", "PLANT_FEEDBACK", 0.1)
    assert nodes(*k)["board"]["stale"] == inj[k]
    k = ("wrong_dlc", "HOST_SETPOINT", 0.05)
    assert nodes(*k)["board"]["bad_dlc"] == inj[k]
    k = ("drop", "BOARD_COMMAND", None)
    assert nodes(*k)["plant"]["missing_cmd"] == inj[k] == 50
    b = rows[("babble", "", None)]
    assert b.results["faults"]["babbled"] > 0
    assert nodes("babble", "", None)["board"]["unknown_id"] == b.results["faults"]["babbled"]


@pytest.mark.slow                     # uses the whole campaign (rows)
def test_watchdogs_react_after_their_periods_and_release(rows):
    a = rows[("drop", "BOARD_COMMAND", None)].assessment
    assert a["plant_watchdog"] == [("trip", 609), ("recover", 659)]  # 10th missing cycle; 10 valid after
    assert a["plant_trip_after"] == 9 and a["stops"][0]["held"]
    a = rows[("corrupt_crc", "PLANT_FEEDBACK", None)].assessment
    assert [e for e, _ in a["board_watchdog"]] == ["trip", "recover"]
    assert "5 periods without valid feedback" in a["board_watchdog"][0][1]
    r = rows[("bus_off", "board", None)]
    a = r.assessment
    assert a["plant_trip_after"] <= 9 and not a["final_plant_off"]
    assert r.results["faults"]["plant"]["log"][0][2] == "10 cycles without a valid command"
    assert r.results["faults"]["board"]["tx_errors"] > 0        # the board survived its refused sends


def test_the_harness_report_carries_the_faults(tmp_path):
    run = run_fault(Params(), [Fault("corrupt_crc", "BOARD_COMMAND", rate=0.2, start=100, stop=300)],
                    n_cycles=600, report=True, out_dir=tmp_path)
    rep = json.loads((tmp_path / "report.json").read_text())
    # one schema for results["faults"] (docs/faults.md), the same as the pytest plugin's
    assert set(rep["faults"]) == {"seed", "injected", "plant", "board", "lost_rx", "refused_tx", "babbled"}
    assert {"periods", "trips", "log", "tx_errors"} <= set(rep["faults"]["plant"]) & set(rep["faults"]["board"])
    assert rep["faults"]["injected"][0]["injected"] == run.assessment["injected"] > 0
    assert rep["nodes"]["plant"]["bad_crc"] == run.assessment["injected"]
    assert rep["assessment"]["detected"] is True
    failed = {c["name"] for c in rep["checks"] if c["ok"] is False}
    assert "no bad frames on the bus" in failed                 # the harness's own verdict sees it too


def test_harness_keeps_the_cycle_count_across_a_long_plant_bus_off():
    # a 40-period silence reads as 8 periods on the 4-bit tags: the host re-anchors on PS_Cycle
    from virtual_plant.encoders import absolute_counts
    p = Params()
    run = run_fault(p, [Fault("bus_off", "plant", start=300, stop=340)], n_cycles=800)
    # the probe also samples the start of cycle 800 (the plant begins it before the STOP): the host's
    # last cycle is the one before, as in a fault-free run
    assert max(run.record.fb) == max(run.probe.k) - 1 == 799
    # every feedback is filed under the plant's own cycle: its counts are the plant's load encoder then
    true = {k: absolute_counts(phi, p.interface.load_encoder_bits) for k, phi in zip(run.probe.k, run.probe.phi_load)}
    assert len(run.record.fb) == 800 - 40
    assert all(true[k] == c for k, (c, _ts) in run.record.fb.items())
    # commands too (the board answers after the silence): none filed inside the outage
    assert not [c for c in run.record.cmd if 300 <= c[0] < 340]
    assert run.record.reanchors and run.record.reanchors[0][1] == 32
    # the setpoints streamed under the lost count are recorded for the cycles the board used them in
    assert run.record.sp_streamed and min(run.record.sp_streamed) >= 340


def test_shadow_stays_bit_exact_across_the_re_anchor():
    # watchdogs off, so the board steps on every feedback it gets: the integer model replayed on the
    # re-anchored record (feedback, commands and the setpoints streamed under the lost count) matches
    run = run_fault(Params(), [Fault("bus_off", "plant", start=300, stop=340)], n_cycles=800,
                    board_watchdog=0, plant_watchdog=0)
    sh = run.results["shadow"]
    assert [r[1] for r in run.record.reanchors] == [32]
    assert sh["checked"] == 760 and sh["unverifiable"] == 0
    assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]


def test_campaign_row_of_the_long_plant_bus_off_passes():
    fault = [f for f in default_campaign() if f.kind == "bus_off" and f.target == "plant"]
    assert len(fault) == 1 and fault[0].stop - fault[0].start == 40
    _base, rows = campaign(Params(), fault, n_cycles=3000)
    a = rows[0].assessment
    assert row_passed(a), a
    assert a["recovered"] is True


def test_cli_campaign_prints_the_table(tmp_path, capsys):
    rc = main(["faults", "--only", "duplicate", "--cycles", "2600", "--out", str(tmp_path), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "duplicate PLANT_FEEDBACK" in out and "2 of 2 faults detected, reported, safe and recovered" in out
    for col in ("fault", "rate", "detected", "reaction/T", "recovered", "window err/mdeg"):
        assert col in out.splitlines()[0]
    doc = json.loads((tmp_path / "faults.json").read_text())
    assert len(doc["runs"]) == 2 and doc["runs"][0]["detected"] is True
    assert main(["faults", "--fault", "drop:BOARD_COMMAND:when=3", "--out", str(tmp_path)]) == 2
