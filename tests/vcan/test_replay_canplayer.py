"""A lockstep run's candump log replays at the simulated pace with can-utils' ``canplayer`` on vcan0.

The recorder stamps every frame with the simulated bus time in lockstep (cycle x Ts plus the in-cycle
offset, never decreasing): ``canplayer -I bus.log`` then takes as long as the run simulated, not the
wall time the faster-than-real-time run took, and every recorded frame reaches the bus.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest

from hil.bench.harness import run_in_process
from hil.params import Params

pytestmark = pytest.mark.vcan

LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ")


def test_canplayer_replays_a_lockstep_log_at_the_simulated_pace(tmp_path, vcan_channel):
    player = shutil.which("canplayer")
    if player is None:
        pytest.fail("canplayer not found: apt-get install can-utils (the CI installs it)", pytrace=False)
    n = 1500
    run_in_process(Params(), tmp_path, n_cycles=n, report=False)
    lines = [l for l in (tmp_path / "bus.log").read_text().splitlines() if LINE.match(l)]
    stamps = [float(LINE.match(l).group(1)) for l in lines]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "stamps decrease"
    span = stamps[-1] - stamps[0]
    assert span == pytest.approx(n * Params().controller.Ts, rel=0.01, abs=0.005)
    src = LINE.match(lines[0]).group(2)
    dump = tmp_path / "replayed.log"
    with open(dump, "w") as out:                       # candump (C) keeps up where a Python receiver would drop
        rec = subprocess.Popen([shutil.which("candump") or "candump", "-L", "-d", "-r", "8388608", vcan_channel], stdout=out)
        try:
            time.sleep(0.5)
            t0 = time.monotonic()
            r = subprocess.run([player, "-I", str(tmp_path / "bus.log"), f"{vcan_channel}={src}"], timeout=60)
            wall = time.monotonic() - t0
            time.sleep(0.5)
        finally:
            rec.terminate()
            rec.wait(5)
    assert r.returncode == 0
    text = dump.read_text().splitlines()
    drops = [ln for ln in text if "DROPCOUNT" in ln]
    # -r: an 8 MiB socket buffer, the guest under TCG is slow to drain it (223 of 6499 lost with the
    # default); -d: a capture that still dropped says so, instead of blaming the player
    assert not drops, f"candump (this test's capture, not canplayer) dropped frames: {drops}"
    replayed = [ln for ln in text if ln.strip()]
    assert len(replayed) == len(lines), (len(replayed), len(lines))
    assert [l.split()[2] for l in replayed] == [l.split()[2] for l in lines]          # same frames, same order
    assert span * 0.9 <= wall <= span * 1.5 + 1.0, (wall, span)     # the simulated pace, not the run's wall time
