"""Run control under SecOC on the bench (issue 13 item 3): an attacker on the bus who knows the DBC
(valid E2E) but not the key sends STOP heartbeats, plain and forged secured ones, and replays the
host's own secured frames.  Without a key one such frame ends the run; with the key every one is
refused, counted by reason on the nodes' SECOC pages, and the run passes."""
from __future__ import annotations

import threading
import time

import can

from hil.wire.secoc import PLAIN_RUN_CONTROL, SECURED_RUN_CONTROL
from hil.bench.runner import Threads, run_bench
from hil.params import Params
from hil.wire import protocol as P
from hil.wire.secoc import for_run_control

KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
N = 1500


class Attacker:
    """A run_bench hook: its own bus on the run's virtual channel; every 2 ms a plain STOP, a
    secured STOP with a guessed MAC, and a replay of the last secured host heartbeat it saw."""

    def __init__(self, channel: str | None = None):
        self.channel = channel            # None: the host bus's virtual channel
        self.sent = {"plain": 0, "forged": 0, "replayed": 0}
        self._stop = threading.Event()
        self._t = None

    def start(self, started) -> None:
        channel = self.channel if self.channel is not None else started.host_bus.channel_id
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        proto = P.default_protocol()
        tx = P.Sender(proto, [PLAIN_RUN_CONTROL, SECURED_RUN_CONTROL])
        plain_id, sec_id = proto.spec(PLAIN_RUN_CONTROL).frame_id, proto.spec(SECURED_RUN_CONTROL).frame_id
        last_sec = None
        time.sleep(0.3)          # let the run start
        while not self._stop.is_set():
            m = self._bus.recv(0.002)
            while m is not None:
                if m.arbitration_id == sec_id:
                    last_sec = bytes(m.data)
                m = self._bus.recv(0)
            self._send(plain_id, tx.pack(PLAIN_RUN_CONTROL, P.STATE_STOP, 7), "plain")
            self._send(sec_id, tx.pack(SECURED_RUN_CONTROL, P.STATE_STOP, 7, 0, 0x123456), "forged")
            if last_sec is not None:
                self._send(sec_id, last_sec, "replayed")

    def _send(self, fid: int, data: bytes, kind: str) -> None:
        self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        self.sent[kind] += 1

    def stop(self) -> None:
        self._stop.set()
        if self._t is not None:
            self._t.join(5)
        self._bus.shutdown()


def _run(tmp_path, key: bytes | None):
    channel = f"secoc-{time.monotonic_ns()}"
    node_kw = (lambda: {"secoc": for_run_control(key)}) if key is not None else dict
    attacker = Attacker(channel)
    res = run_bench(Params(), Threads(channel=channel, plant_kw=node_kw(), board_kw=node_kw()), tmp_path,
                    n_cycles=N, record=False, report=False, hooks=[attacker],
                    host_kw={"secoc": for_run_control(key)} if key is not None else None)
    return res, attacker


def test_without_a_key_one_spoofed_stop_ends_the_run(tmp_path):
    """The reason for SecOC: E2E lets a sender that knows the DBC stop the drive."""
    res, att = _run(tmp_path, None)
    assert att.sent["plain"] > 0
    assert not res.passed
    assert res.results["n_cycles"] == N and res.record.n_cycles == N
    assert len(res.record.fb) < N                       # the plant stopped on the spoofed STOP


def test_with_a_key_every_spoofed_run_control_frame_is_refused_and_counted(tmp_path):
    res, att = _run(tmp_path, KEY)
    r = res.results
    assert res.passed, r["checks"]
    assert len(res.record.fb) == N
    assert att.sent["plain"] > 50 and att.sent["forged"] > 50 and att.sent["replayed"] > 50
    for node in ("plant", "board"):
        c = r["nodes"][node]
        # the counters come from the nodes' own SECOC pages (sent at the run's end), so they count
        # until the node's last page: at least the frames sent in the first half of the run
        assert c["secoc_unauthenticated"] >= att.sent["plain"] // 2, (node, c, att.sent)
        # SecOC is checked before the alive counter, so the attacker's secured frames are refused by
        # reason (forged -> auth_failed, replayed within the window -> not_fresh, older replays ->
        # auth_failed) and never disturb the E2E counter of the host's own: no stale, no skipped
        assert c["secoc_auth_failed"] >= att.sent["forged"] // 2, (node, c, att.sent)
        assert c["secoc_not_fresh"] >= 1, (node, c, att.sent)
        assert c["stale"] == c["skipped"] == 0, (node, c)
    check = next(c for c in r["checks"] if c["name"] == "run control authenticated (SecOC)")
    assert check["ok"] is None and "refused" in check["detail"]
    assert r["shadow"]["integer_exact_mismatches"] == 0


def test_a_secured_run_without_attack_reports_none_refused(tmp_path):
    node_kw = lambda: {"secoc": for_run_control(KEY)}     # noqa: E731
    res = run_bench(Params(), Threads(plant_kw=node_kw(), board_kw=node_kw()), tmp_path, n_cycles=300,
                    record=False, report=False, host_kw={"secoc": for_run_control(KEY)})
    assert res.passed, res.results["checks"]
    check = next(c for c in res.results["checks"] if c["name"] == "run control authenticated (SecOC)")
    assert check["detail"] == "every node under SecOC, none refused"
    assert res.results["nodes"]["plant"]["secoc_auth_failed"] == 0


def test_nodes_with_a_key_do_not_start_for_a_host_without_one(tmp_path):
    """A plain RUN is not run control for a node with a key: the run fails, and the cause names SecOC."""
    node_kw = lambda: {"secoc": for_run_control(KEY)}     # noqa: E731
    res = run_bench(Params(), Threads(plant_kw=node_kw(), board_kw=node_kw()), tmp_path, n_cycles=300,
                    record=False, report=False, host_kw={"stall_timeout": 1.5})
    assert not res.passed
    first = res.results["checks"][0]
    assert first["name"] == "run completed" and first["ok"] is False
    assert "the plant and the board never took the host's RUN (host without a SecOC key" in first["detail"]


def test_a_serial_board_behind_a_bridge_with_the_key_refuses_them_too(tmp_path):
    """The bridge is a serial board's CAN end: it verifies the secured heartbeat and relays plain
    HOST_HEARTBEAT frames it builds itself; the attacker's frames never reach the board."""
    from hil.serial.board import SerialChain
    attacker = Attacker()
    topo = SerialChain(plant_kwargs={"secoc": for_run_control(KEY)}, bridge_kwargs={"secoc": for_run_control(KEY)})
    res = run_bench(Params(), topo, tmp_path, n_cycles=N, record=False, report=False, hooks=[attacker],
                    host_kw={"secoc": for_run_control(KEY)})
    assert res.passed, res.results["checks"]
    assert len(res.record.fb) == N
    gate = res.extras["bridge"].report()["secoc"]
    assert gate["accepted"] >= 1
    assert gate["unauthenticated"] >= attacker.sent["plain"] // 2, (gate, attacker.sent)
    assert gate["auth_failed"] >= attacker.sent["forged"] // 2, (gate, attacker.sent)
    assert gate["e2e_dropped"] == 0
    assert res.results["nodes"]["board"]["stale"] == res.results["nodes"]["board"]["skipped"] == 0


def _cli(*args, timeout=180):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_run_with_a_key_file_secures_the_processes_and_reports_it(tmp_path):
    """``run --secoc-key FILE``: the host and both node processes (the path handed on, not the key)."""
    import json
    key = tmp_path / "bench.key"
    key.write_text(KEY.hex() + "\n")
    r = _cli("run", "--cycles", "400", "--no-record", "--out", str(tmp_path / "out"), "--secoc-key", str(key))
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    check = next(c for c in rep["checks"] if c["name"] == "run control authenticated (SecOC)")
    assert check["detail"] == "every node under SecOC, none refused"
    assert "run control authenticated (SecOC)" in (tmp_path / "out" / "plant.log").read_text()
    for node in ("plant", "board"):
        assert rep["nodes"][node]["secoc_auth_failed"] == 0


def test_a_bad_key_file_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("00" * 8)
    for cmd in (["run", "--cycles", "10"], ["plant"], ["board"], ["bridge", "--serial", "loop://"], ["demo"],
                ["pil"]):
        r = _cli(*cmd, "--secoc-key", str(bad), timeout=60)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        last = r.stderr.strip().splitlines()[-1]
        assert str(bad) in last and "8 bytes, want 16" in last, (cmd, r.stderr)
        assert "Traceback" not in r.stderr
