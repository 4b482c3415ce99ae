"""``backlash-hil plant`` / ``board`` as processes: they start on python-can's configuration and stop on SIGTERM."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

from hil.wire.transport import free_udp_block


def _start(kind, ch, *extra, env=None, cwd=None):
    return subprocess.Popen([sys.executable, "-m", "hil.cli", kind, *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd)


def _read_until(p, text: str, lines: list) -> None:
    for line in p.stdout:
        lines.append(line)
        if text in line:
            return


def test_plant_and_board_take_the_can_environment_run_autostart_and_stop_on_sigterm(tmp_path):
    ch = f"127.0.0.1:{free_udp_block()}"
    env = dict(os.environ, CAN_INTERFACE="udp_loopback", CAN_CHANNEL=ch)
    board = _start("board", ch, env=env)
    stats = tmp_path / "stats.json"
    plant = _start("plant", ch, "--autostart", "--stats", str(stats), env=env)
    try:
        head = []                             # the plant's first lines, up to "plant: lockstep on ..." (it runs)
        reader = threading.Thread(target=lambda: _read_until(plant, "plant: lockstep on", head), daemon=True)
        reader.start()
        reader.join(60)                       # imports take seconds on a loaded machine
        time.sleep(1.5)                       # cycles in lockstep with the board
        outs = []
        for p in (plant, board):              # the plant first: it must not miss the board's last answer
            p.send_signal(signal.SIGTERM)
            outs.append(p.communicate(timeout=30)[0])
        outs[0] = "".join(head) + outs[0]
    finally:
        for p in (plant, board):
            if p.poll() is None:
                p.kill()
    assert plant.returncode == 0 and board.returncode == 0, outs
    assert "udp_loopback" in outs[0] and "plant: 1 run(s)" in outs[0]
    assert "board:" in outs[1] and "steps in the last run" in outs[1]
    st = json.loads(stats.read_text())
    c = st["counters"]
    assert c["cycles"] > 100 and c["missing_cmd"] == 0          # the board answered every cycle
    assert st["rx"]["bad_crc"] == 0 and st["clock"] == "lockstep"
