"""``backlash-hil demo`` / ``run`` end to end: files under the current directory, exit codes, SIGTERM."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

from hil.wire.recorder import read_log


def _cli(*args, cwd, timeout=180):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def test_demo_writes_report_and_logs_under_the_current_directory_and_passes(tmp_path):
    p = _cli("demo", "--cycles", "2500", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    out = tmp_path / "hil-demo"
    for f in ("report.json", "summary.txt", "plots.png", "bus.blf", "bus.log"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    rep = json.loads((out / "report.json").read_text())
    assert rep["pass"] is True and rep["n_cycles"] == 2500
    assert rep["bus_load"]["load_worst"] < 0.5
    assert "total 46.6 % worst case" in p.stdout            # the bus load is printed
    assert "PASS" in (out / "summary.txt").read_text()


def test_demo_out_option_and_scenario_flags(tmp_path):
    p = _cli("demo", "--cycles", "600", "--out", "elsewhere", "--compensator", "bias", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    rep = json.loads((tmp_path / "elsewhere" / "report.json").read_text())
    assert rep["params"]["controller"]["compensator"] == "bias"
    assert not (tmp_path / "hil-demo").exists()


def test_run_attach_without_nodes_is_a_clear_error(tmp_path):
    p = _cli("run", "--attach", "-i", "virtual", "-c", "nobody-here", "--cycles", "10", "--out", "x",
             "--start-timeout", "1", cwd=tmp_path, timeout=120)
    assert p.returncode == 2
    assert "no board and no plant heartbeat" in p.stderr


def test_sigterm_leaves_complete_logs_and_a_failing_report(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "demo", "--cycles", "500000", "--out", "o"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t_end = time.monotonic() + 60
        log = tmp_path / "o" / "bus.log"
        while time.monotonic() < t_end and (not log.exists() or log.stat().st_size < 200_000):
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out
    blf = read_log(tmp_path / "o" / "bus.blf")
    lines = (tmp_path / "o" / "bus.log").read_text().splitlines()
    assert len(blf) == len(lines) > 1000
    assert lines[-1].count("#") == 1            # the last line is whole
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["pass"] is False
    assert rep["checks"][0]["detail"] == "interrupted"
