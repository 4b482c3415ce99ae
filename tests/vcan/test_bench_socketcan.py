"""The bench on a real SocketCAN kernel (vcan0 in the guest): lockstep run, can-utils interop
with our protocol (candump records it, cantools decodes the log with our DBC, cansend frames
are accepted or rejected by the board node as documented in docs/socketcan-ci.md).

In the guest numba is off (NUMBA_DISABLE_JIT=1, set by tools/vcan-guest): its cache is
CPU-specific, so compiling under TCG would cost a minute; the plant runs as plain Python.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time

import can
import pytest

from firmware_model.board_q import board_init, board_step
from hil.wire import protocol as P
from hil.bench.board_node import BoardNode, compile_for
from hil.bench.harness import run_in_process
from hil.params import Params

pytestmark = pytest.mark.vcan

N_CYCLES = 200


def _tool(name):
    exe = shutil.which(name)
    if exe is None:
        pytest.fail(f"{name} not found: apt-get install can-utils (the CI installs it)", pytrace=False)
    return exe


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """One lockstep run on vcan0 with candump recording the bus beside it."""
    out = tmp_path_factory.mktemp("bench")
    log = out / "candump.log"
    with open(log, "w") as f:
        dump = subprocess.Popen([_tool("candump"), "-L", "-r", "8388608", "vcan0"], stdout=f)   # 8 MiB: TCG drains slowly
        time.sleep(0.3)              # candump has bound its socket (a TCG guest is slow to exec)
        try:
            res = run_in_process(Params(), out, clock="lockstep", n_cycles=N_CYCLES, record=True,
                                 report=False, interface="socketcan", channel="vcan0")
        finally:
            time.sleep(0.3)
            dump.terminate()
            dump.wait(10)
    return res, log


def test_lockstep_run_on_socketcan_passes(bench_run):
    res, _ = bench_run
    checks = {c["name"]: c for c in res.results["checks"]}
    assert res.passed, checks
    sh = res.results["shadow"]
    assert sh["checked"] == N_CYCLES and sh["integer_exact_mismatches"] == 0
    assert checks["no bad frames on the bus"]["ok"] is True
    assert res.results["bus_timing"]["cycles_seen"] == N_CYCLES


def test_candump_saw_every_frame_the_harness_recorded(bench_run):
    res, log = bench_run
    lines = [l for l in log.read_text().splitlines() if l.strip()]
    ids = [int(re.match(r"\(\d+\.\d+\) vcan0 ([0-9A-F]{3})#", l).group(1), 16) for l in lines]
    proto = P.default_protocol()
    cmds_dump = [l for l, i in zip(lines, ids) if i == proto.ID_COMMAND]
    assert len(cmds_dump) == len(res.record.cmd) == N_CYCLES
    # the harness's own recording (python-can CanutilsLogWriter) has the same command payloads
    rec_log = res.files["log"]
    own = [l.split(" ")[2] for l in open(rec_log).read().splitlines()
           if l.split(" ")[2].startswith(f"{proto.ID_COMMAND:03X}#")]
    assert [l.split(" ")[2] for l in cmds_dump] == own


def test_cantools_decodes_the_candump_log_with_our_dbc(bench_run):
    res, log = bench_run
    cantools = shutil.which("cantools", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert cantools, "cantools CLI missing from the venv"
    r = subprocess.run([cantools, "decode", "--single-line", str(P.DBC_PATH)], stdin=open(log),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    # the DBC scales the speed words to rpm (default parameters): back to raw words with its factor
    lsb = P.default_protocol().scale("CMD_W1")
    words = [(round(float(m.group(1)) / lsb), round(float(m.group(2)) / lsb)) for m in
             (re.search(r"BOARD_COMMAND\(.*CMD_W1: (-?[\d.e+-]+) rpm, CMD_W2: (-?[\d.e+-]+) rpm", l)
              for l in out) if m]
    assert words == [(c[1], c[2]) for c in sorted(res.record.cmd)]
    # every frame on the bus is in the DBC: nothing cantools could not decode
    assert not [l for l in out if "Unknown frame id" in l]
    names = {m.group(1) for m in (re.search(r"\b([A-Z_]+)\(", l) for l in out) if m}
    assert {"PLANT_FEEDBACK", "BOARD_COMMAND", "HOST_SETPOINT", "PLANT_STATUS", "PLANT_MOTOR",
            "PLANT_DIAG", "BOARD_STATUS", "HOST_HEARTBEAT", "BOARD_HEARTBEAT",
            "PLANT_HEARTBEAT"} <= names


# ------------------------------------------------------------------ cansend -> board node
@pytest.fixture
def board_on_vcan0():
    params = Params()
    bus = can.Bus(interface="socketcan", channel="vcan0")
    stop = threading.Event()
    node = BoardNode(bus, params, sync=False, stop_event=stop)
    t = threading.Thread(target=node.serve, daemon=True)
    t.start()
    time.sleep(0.2)
    yield node, params
    stop.set()
    t.join(5)
    bus.shutdown()


def _hex(data: bytes) -> str:
    return data.hex().upper()


def test_cansend_frames_are_accepted_or_rejected_by_the_board(board_on_vcan0):
    node, params = board_on_vcan0
    proto = P.default_protocol()
    cansend = _tool("cansend")
    fb, sp = f"{proto.ID_FEEDBACK:03X}", f"{proto.ID_SETPOINT:03X}"
    coeffs, _ = compile_for(params)
    model = board_init(coeffs)
    phi_c, load = 12345, 0x00FFFF00 & ((1 << params.interface.load_encoder_bits) - 1)

    with can.Bus(interface="socketcan", channel="vcan0",
                 can_filters=[{"can_id": proto.ID_COMMAND, "can_mask": 0x7FF, "extended": False}]) as mon:
        def send(text):
            subprocess.run([cansend, "vcan0", text], check=True, timeout=10)

        def answer(timeout=1.0):
            m = mon.recv(timeout)
            return None if m is None else proto.unpack("BOARD_COMMAND", bytes(m.data))

        # accepted: setpoint then feedback of cycle 0 -> the command the integer model computes
        send(f"{sp}#" + _hex(proto.pack("HOST_SETPOINT", 0, 0, (phi_c,))))
        send(f"{fb}#" + _hex(proto.pack("PLANT_FEEDBACK", 0, 0, (load,))))
        got = answer(3.0)
        assert got is not None, "the board did not answer a valid cansend feedback"
        ctr, tag, (w1, w2, flags) = got
        assert tag == 0 and flags & P.CMD_FLAG_SP_HELD == 0
        assert (w1, w2) == board_step(model, coeffs, phi_c, load)
        before = dict(node.rx.stats.as_dict())

        good1 = proto.pack("PLANT_FEEDBACK", 1, 1, (load,))
        rejected = {
            "bad_crc": f"{fb}#" + _hex(bytes([good1[0] ^ 0x01]) + good1[1:]),
            "bad_dlc": f"{fb}#" + _hex(good1[:5]),
            "unknown_id": "123#" + _hex(good1),
        }
        for reason, text in rejected.items():
            send(text)
            assert answer() is None, f"{reason}: the board answered {text}"
        send(f"{fb}#R")                                 # remote frame with a known id
        send(f"00000{fb}#" + _hex(good1))               # extended id 0x100: not our frame
        send(f"{fb}##0" + _hex(good1))                  # CAN FD: never delivered to the board's socket
        assert answer() is None
        time.sleep(0.3)
        after = node.rx.stats.as_dict()
        diff = {k: after[k] - before[k] for k in after if after[k] != before[k]}
        assert diff == {"bad_crc": 1, "bad_dlc": 1, "unknown_id": 3}, diff

        # accepted: the next counter (no setpoint for cycle 1 -> held, flagged); the same frame
        # again right after it (within the receiver's resync window of 0.5 s) is stale: dropped
        subprocess.run(["sh", "-c", f'"{cansend}" vcan0 "$1" && "{cansend}" vcan0 "$1"', "sh",
                        f"{fb}#" + _hex(good1)], check=True, timeout=10)
        got = answer()
        assert got is not None and got[1] == 1 and got[2][2] & P.CMD_FLAG_SP_HELD
        assert got[2][:2] == board_step(model, coeffs, phi_c, load)
        assert answer() is None, "the duplicate (stale) frame was answered"
        time.sleep(0.2)
        final = node.rx.stats.as_dict()
        assert final["stale"] - before["stale"] == 1
        assert final["accepted"] - before["accepted"] == 1
