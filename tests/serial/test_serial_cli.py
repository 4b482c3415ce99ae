"""``backlash-hil bridge``: options, the budget, a short relay run with statistics, clear errors."""
from __future__ import annotations

import argparse
import json
import os
import threading
import time

import can
import pytest

from hil.bench.runner import end_process
from hil.commands import bridge as bridge_cmd
from hil.serial.port import PtyPort
from hil.serial.serial_bus import SerialBus
from hil.wire.protocol import Sender, default_protocol

P = default_protocol()


def parse(argv):
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command")
    bridge_cmd.add_parser(sub)
    return ap.parse_args(["bridge", *argv])


def test_budget_option_prints_the_uart_budget(capsys):
    assert bridge_cmd.run(parse(["--serial", "loop://", "--budget"])) == 0
    out = capsys.readouterr().out
    assert "standard rate 1500000 baud" in out and "1190 kbit/s" in out


def test_bad_options_are_clear_errors():
    with pytest.raises(ValueError, match="--baud must be > 0"):
        bridge_cmd.run(parse(["--serial", "loop://", "--baud", "-1", "-i", "virtual", "-c", "x"]))
    with pytest.raises(ValueError, match="loopback"):
        bridge_cmd.run(parse(["--serial", "socket://192.0.2.1:5000", "-i", "virtual", "-c", "x",
                              "--duration", "0.1"]))


def test_bridge_command_relays_and_writes_statistics(tmp_path, capsys):
    chan = f"cli-bridge-{os.getpid()}-{time.monotonic_ns()}"
    pty = PtyPort()
    board = SerialBus(port=pty, role="board")
    plant = can.Bus(interface="virtual", channel=chan)
    stats = tmp_path / "stats.json"
    args = parse(["--serial", pty.slave_path, "-i", "virtual", "-c", chan, "--duration", "1.5",
                  "--stats-json", str(stats), "--log", str(tmp_path / "bridge.log")])
    rc = []
    t = threading.Thread(target=lambda: rc.append(bridge_cmd.run(args)), daemon=True)
    t.start()
    tx = Sender(P, ["PLANT_FEEDBACK", "BOARD_COMMAND"])
    answered = 0
    try:
        time.sleep(0.3)                                  # the bridge opens its buses
        for k in range(50):
            plant.send(can.Message(arbitration_id=P.ID_FEEDBACK, is_extended_id=False,
                                   data=tx.pack("PLANT_FEEDBACK", k & 15, k)))
            m = board.recv(1.0)
            assert m is not None and m.arbitration_id == P.ID_FEEDBACK
            board.send(can.Message(arbitration_id=P.ID_COMMAND, is_extended_id=False,
                                   data=tx.pack("BOARD_COMMAND", m.data[1] >> 4, 1, 2, 0)))
            r = plant.recv(1.0)
            answered += r is not None and r.arbitration_id == P.ID_COMMAND
        t.join(5.0)
    finally:
        board.shutdown()
        plant.shutdown()
        pty.close()
    assert rc == [0] and answered == 50
    rep = json.loads(stats.read_text())
    assert rep["frames_down"] == 50 and rep["frames_up"] == 50
    assert rep["latency_board"]["n"] == 50 and rep["link"]["rx_crc_errors"] == 0
    out = capsys.readouterr().out
    assert "50 frames down, 50 up" in out
    assert "final statistics" in (tmp_path / "bridge.log").read_text()


def test_cli_registers_the_bridge():
    from hil.cli import COMMANDS, build_parser
    assert "hil.commands.bridge" in COMMANDS
    args = build_parser().parse_args(["board", "--serial", "pty", "--pty-link", "/tmp/x"])
    assert (args.serial, args.pty_link) == ("pty", "/tmp/x")


def test_processes_plant_board_on_a_pty_bridge_and_harness(tmp_path):
    """The user's chain, as separate processes: hub, `plant`, `board --serial pty`, `bridge`, `run --attach`."""
    import subprocess
    import sys
    from hil.wire.transport import start_hub
    exe = [sys.executable, "-m", "hil.cli"]
    tty = tmp_path / "board-tty"
    procs = []
    with start_hub(log_path=str(tmp_path / "hub.log")) as hub:
        bus = ["-i", "remote", "-c", hub.url]
        try:
            procs.append(subprocess.Popen(exe + ["board", "--serial", "pty", "--pty-link", str(tty), "--sync",
                                                 "--runs", "1", "--idle-timeout", "30"],
                                          stdout=open(tmp_path / "board.out", "w"), stderr=subprocess.STDOUT))
            procs.append(subprocess.Popen(exe + ["plant", *bus, "--runs", "1", "--idle-timeout", "30"],
                                          stdout=open(tmp_path / "plant.out", "w"), stderr=subprocess.STDOUT))
            t_end = time.monotonic() + 20
            while not tty.exists() and time.monotonic() < t_end:
                time.sleep(0.05)
            procs.append(subprocess.Popen(exe + ["bridge", "--serial", str(tty), *bus, "--duration", "60",
                                                 "--stats-json", str(tmp_path / "bridge.json")],
                                          stdout=open(tmp_path / "bridge.out", "w"), stderr=subprocess.STDOUT))
            run = subprocess.run(exe + ["run", "--attach", *bus, "--cycles", "1000", "--no-record",
                                        "--out", str(tmp_path / "run")],
                                 capture_output=True, text=True, timeout=120)
            assert run.returncode == 0, run.stdout + run.stderr
            assert "PASS" in run.stdout and "board == integer model (bit-exact)" in run.stdout
            procs[2].send_signal(__import__("signal").SIGINT)        # the bridge: stop, final statistics
            procs[2].wait(10)
            rep = json.loads((tmp_path / "bridge.json").read_text())
            assert rep["latency_board"]["n"] >= 1000 and rep["link"]["rx_crc_errors"] == 0
            assert "frames down" in (tmp_path / "bridge.out").read_text()
            procs[0].wait(10)
            assert '"steps": 1000' in (tmp_path / "board.out").read_text()
        finally:
            for p in procs:
                end_process(p)
