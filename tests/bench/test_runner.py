"""The one runner (hil.bench.runner): topologies agree, counters are per run, errors leave a report and
no node mid-run, commands are filed under their cycle across a long board bus-off."""
from __future__ import annotations

import json
import os
import time

import can
import pytest

from hil.bench.board_node import BoardNode
from hil.bench.record import BenchError
from hil.bench.plant_node import PlantNode
from hil.bench.runner import Attached, NodeThread, Processes, Threads, run_bench
from hil.params import Params
from hil.wire import protocol as P
from hil.wire.recorder import read_log

PROTO = P.default_protocol()


def _words(res):
    return [(k, w1, w2, f) for (k, w1, w2, f, _t) in res.record.cmd]


def test_threads_processes_and_the_serial_chain_give_the_same_commands(tmp_path):
    a = run_bench(Params(), Threads(), tmp_path / "t", n_cycles=600, record=False, report=False)
    b = run_bench(Params(), Processes("udp"), tmp_path / "p", n_cycles=600, record=False, report=False)
    assert a.passed and b.passed, (a.results["checks"], b.results["checks"])
    assert _words(a) == _words(b) and len(_words(a)) == 600
    from hil.serial.board import SerialChain
    c = run_bench(Params(), SerialChain(), tmp_path / "s", n_cycles=600, record=False, report=False)
    assert c.passed and _words(c) == _words(a)                 # the board behind a pty: the same commands


class LongLived:
    """Plant and board serving many runs on one private virtual channel (the pytest plugin's way)."""

    def __init__(self):
        self.channel = f"runner-{os.getpid()}-{time.monotonic_ns()}"
        self.buses = [can.Bus(interface="virtual", channel=self.channel) for _ in range(3)]
        self.plant = PlantNode(self.buses[0], Params(), cmd_timeout=0.2)
        self.board = BoardNode(self.buses[1], Params(), sync=True)
        self.threads = [NodeThread(n) for n in (self.plant, self.board)]

    def run(self, out, n=300, **kw):
        return run_bench(Params(), Attached(self.buses[2], plant=self.plant, board=self.board), out, n_cycles=n,
                         record=False, **kw)

    def close(self):
        for t in self.threads:
            t.close()
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def nodes():
    ln = LongLived()
    yield ln
    ln.close()


def test_receive_counters_are_per_run_and_lifetime_totals_apart(nodes, tmp_path):
    """Issue 13 item 2: one bad frame in run 1 must not fail the clean run 2 against the same nodes."""
    first = nodes.run(tmp_path / "1")
    assert first.passed
    bad = bytearray(PROTO.pack("HOST_SETPOINT", 0, 0, (0,)))
    bad[0] ^= 0xFF                                     # a CRC error for the board
    nodes.buses[2].send(can.Message(arbitration_id=PROTO.ID_SETPOINT, data=bytes(bad), is_extended_id=False))
    nodes.buses[2].send(can.Message(arbitration_id=0x6FF, data=b"\x01", is_extended_id=False))   # unknown id
    time.sleep(0.3)
    second = nodes.run(tmp_path / "2")
    assert second.passed, second.results["checks"]
    assert second.results["nodes"]["board"]["bad_crc"] == 0
    life = nodes.board.stats()["rx_lifetime"]
    assert life["bad_crc"] == 1 and life["unknown_id"] == 1
    assert nodes.plant.timing_stats()["rx_lifetime"]["unknown_id"] == 1


def test_an_error_mid_run_writes_the_report_and_stops_the_nodes(nodes, tmp_path):
    """Issue 13 item 4: a run that ends in an exception leaves report.json and no node in RUN."""
    def progress(done, total):
        if done > 50:
            raise RuntimeError("the harness fell over")
    with pytest.raises(RuntimeError, match="fell over"):
        nodes.run(tmp_path / "err", n=20000, progress=progress)
    rep = json.loads((tmp_path / "err" / "report.json").read_text())
    assert rep["pass"] is False and "fell over" in rep["error"]
    t_end = time.monotonic() + 5
    while time.monotonic() < t_end and (nodes.plant.state == P.STATE_RUN or nodes.board.state == P.STATE_RUN):
        time.sleep(0.05)
    assert nodes.plant.state != P.STATE_RUN and nodes.board.state != P.STATE_RUN
    assert nodes.plant.counters.cycles < 20000
    assert nodes.run(tmp_path / "again").passed           # the nodes serve the next run


def test_no_nodes_is_a_bench_error_with_a_report(tmp_path):
    bus = can.Bus(interface="virtual", channel=f"empty-{os.getpid()}-{time.monotonic_ns()}")
    try:
        with pytest.raises(BenchError, match="no board and no plant heartbeat"):
            run_bench(Params(), Attached(bus, start_timeout=0.3), tmp_path, n_cycles=10)
    finally:
        bus.shutdown()
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["pass"] is False and "BenchError" in rep["error"]


def test_commands_keep_their_cycle_across_a_long_board_bus_off():
    """After a board bus-off longer than the 4-bit tags (40 periods) each command is filed under the cycle
    it answers: with the watchdogs off the shadow stays bit-exact (unwrapping on the command sequence
    filed them 32 cycles early)."""
    from hil.faults.campaign import Fault, run_fault
    run = run_fault(Params(), [Fault("bus_off", "board", start=600, stop=640)], n_cycles=1000,
                    board_watchdog=0, plant_watchdog=0)
    sh = run.results["shadow"]
    assert sh["integer_exact_mismatches"] == 0, sh["first_mismatch"]
    ks = [c[0] for c in run.record.cmd]
    assert ks == sorted(ks) and ks[-1] == 999
    assert not set(range(601, 640)) & set(ks)          # the board was off the bus: no command of those cycles


def _procs_with(text: str) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                out.append(int(d))
    return out


def test_the_nodes_die_with_a_killed_run(tmp_path):
    """Issue 13 item 5: after SIGKILL of `run` the plant and board were orphaned for minutes."""
    import signal
    import subprocess
    import sys
    out = tmp_path / "killed"
    run = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--cycles", "500000", "--no-record",
                            "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and len(_procs_with(str(out / "params.toml"))) < 2:
            time.sleep(0.1)
        children = _procs_with(str(out / "params.toml"))
        assert len(children) == 2, "plant and board did not start"
        time.sleep(1.0)
        run.send_signal(signal.SIGKILL)
        run.wait(10)
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and _procs_with(str(out / "params.toml")):
            time.sleep(0.1)
        left = _procs_with(str(out / "params.toml"))
    finally:
        for pid in _procs_with(str(out / "params.toml")):
            os.kill(pid, signal.SIGKILL)
        if run.poll() is None:
            run.kill()
    assert not left, f"orphans: {left}"


class SpoofedCycle:
    """Wraps the plant's bus: its 50th PLANT_STATUS page 0 says PS_Cycle + 20000 (valid CRC and counter)."""

    def __init__(self, bus):
        self.bus, self.pages0 = bus, 0

    def send(self, msg, timeout=None):
        if msg.arbitration_id == PROTO.ID_STATUS:
            ctr, page, vals = PROTO.unpack("PLANT_STATUS", bytes(msg.data))
            if page == 0:
                self.pages0 += 1
                if self.pages0 == 50:
                    vals = (vals[0], vals[1], (vals[2] + 20000) & 0xFFFF)
                    msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                      data=PROTO.pack("PLANT_STATUS", ctr, 0, vals))
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()


def test_a_cycle_number_far_ahead_without_a_silence_does_not_re_anchor(tmp_path):
    """Issue 13 item 3: one status frame with PS_Cycle + 20000 re-anchored the host by 19,968 cycles."""
    res = run_bench(Params(), Threads(bus_wrapper=lambda b, role: SpoofedCycle(b) if role == "plant" else b),
                    tmp_path, n_cycles=1200, record=False, report=False)
    r = res.results
    assert r["cycle_reanchors"] == [] and len(r["cycle_reanchors_refused"]) == 1
    assert r["cycle_reanchors_refused"][0][1] == 20000            # the cycles the spoof claimed lost
    assert res.passed, r["checks"]


class NanStamps:
    """Wraps the host's bus: every frame it receives has a NaN time stamp (a hostile or broken bus)."""

    def __init__(self, bus):
        self.bus = bus

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        m = self.bus.recv(timeout)
        if m is not None:
            m.timestamp = float("nan")
        return m

    def shutdown(self):
        self.bus.shutdown()


def test_nan_time_stamps_do_not_crash_a_realtime_run(tmp_path):
    """Issue 13 item 4: a NaN stamp crashed the harness (the recorder, and in realtime the setpoint
    stream's cycle estimate)."""
    res = run_bench(Params(), Threads(bus_wrapper=lambda b, role: NanStamps(b) if role == "host" else b),
                    tmp_path, clock="realtime", n_cycles=300, max_miss_rate=1.0)
    assert res.results["shadow"]["integer_exact_mismatches"] == 0
    assert json.loads((tmp_path / "report.json").read_text())["n_cycles"] == 300
    assert len(read_log(tmp_path / "bus.blf")) > 600
