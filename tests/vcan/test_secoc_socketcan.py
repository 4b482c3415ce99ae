"""Authenticated run control on real SocketCAN (vcan0 in the guest), attacked with can-utils:
``cansend`` injects plain STOP heartbeats (valid E2E, successive alive counters) and forged secured
STOPs while a secured run goes on.  The run passes; the nodes refuse and count every injected frame
that reached them; candump's log decodes as HOST_HEARTBEAT_SEC with cantools from our DBC."""
from __future__ import annotations

import shutil
import subprocess
import threading
import time

import cantools
import pytest

from hil.bench.runner import Threads, run_bench
from hil.params import Params
from hil.wire import protocol as P
from hil.wire.secoc import for_run_control

pytestmark = pytest.mark.vcan

KEY = bytes.fromhex("00112233445566778899aabbccddeeff")


def _tool(name):
    exe = shutil.which(name)
    if exe is None:
        pytest.fail(f"{name} not found: apt-get install can-utils (the CI installs it)", pytrace=False)
    return exe


def _attack_frames() -> list[str]:
    """cansend arguments: 16 plain STOPs (alive counters 0..15, valid E2E) and 16 forged secured STOPs."""
    proto = P.default_protocol()
    tx = P.Sender(proto, ["HOST_HEARTBEAT", "HOST_HEARTBEAT_SEC"])
    out = []
    for i in range(16):
        out.append(f"701#{tx.pack('HOST_HEARTBEAT', P.STATE_STOP, 9).hex()}")
        out.append(f"704#{tx.pack('HOST_HEARTBEAT_SEC', P.STATE_STOP, 9, i, 0xABCDEF).hex()}")
    return out


def test_cansend_stops_are_refused_on_vcan0(vcan_channel, tmp_path):
    cansend, candump = _tool("cansend"), _tool("candump")
    frames, sent, stop = _attack_frames(), [], threading.Event()

    def attack():
        time.sleep(1.0)                          # the run has started
        i = 0
        while not stop.is_set():
            subprocess.run([cansend, vcan_channel, frames[i % len(frames)]], check=True, timeout=10)
            sent.append(frames[i % len(frames)][:3])
            i += 1
            time.sleep(0.02)
    log = tmp_path / "candump.log"
    kw = lambda: {"secoc": for_run_control(KEY)}     # noqa: E731
    with open(log, "w") as f:
        dump = subprocess.Popen([candump, "-L", vcan_channel], stdout=f)
        t = threading.Thread(target=attack, daemon=True)
        t.start()
        try:
            res = run_bench(Params(), Threads(interface="socketcan", channel=vcan_channel, plant_kw=kw(),
                                              board_kw=kw()), tmp_path, n_cycles=800, record=False,
                            report=False, host_kw={"secoc": for_run_control(KEY)})
        finally:
            stop.set()
            t.join(20)
            time.sleep(0.3)
            dump.terminate()
            dump.wait(10)
    assert res.passed, [c for c in res.results["checks"] if c["ok"] is not True]
    assert len(res.record.fb) == 800                  # no injected STOP ended the run
    n_plain, n_forged = sent.count("701"), sent.count("704")
    assert n_plain >= 5 and n_forged >= 5, sent
    for node in ("plant", "board"):
        c = res.results["nodes"][node]
        assert c["secoc_unauthenticated"] >= 1 and c["secoc_auth_failed"] >= 1, (node, c)
        assert c["secoc_unauthenticated"] <= n_plain and c["secoc_auth_failed"] <= n_forged, (node, c, sent)
        assert c["stale"] == c["skipped"] == c["bad_crc"] == 0, (node, c)
    db = cantools.database.load_file(str(P.DBC_PATH))
    secured = [ln.split()[2].split("#")[1] for ln in log.read_text().splitlines() if " 704#" in ln]
    states = {db.decode_message("HOST_HEARTBEAT_SEC", bytes.fromhex(d), decode_choices=False)["HS_State"]
              for d in secured}
    assert P.STATE_RUN in states and P.STATE_STOP in states       # the host's and the attacker's
