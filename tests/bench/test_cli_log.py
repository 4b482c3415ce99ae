"""``--log FILE ...`` on run and demo: the recorder's formats by suffix (issue 14 item 3)."""
from __future__ import annotations

import subprocess
import sys

from hil.wire.recorder import read_log


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=180)


def test_demo_records_into_the_files_given_with_log(tmp_path):
    files = [tmp_path / "x.asc", tmp_path / "x.trc", tmp_path / "x.blf"]
    p = _cli("demo", "--cycles", "300", "--out", str(tmp_path / "out"), "--log", *map(str, files), cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    counts = {f.suffix: len(read_log(f)) for f in files}
    assert len(set(counts.values())) == 1 and counts[".asc"] > 3 * 300, counts
    assert not (tmp_path / "out" / "bus.log").exists()
    assert all(str(f) in p.stdout for f in files)


def test_run_refuses_an_unknown_log_format_in_one_line(tmp_path):
    p = _cli("run", "--cycles", "100", "--out", str(tmp_path / "out"), "--log", str(tmp_path / "x.pcap"),
             cwd=tmp_path)
    assert p.returncode != 0
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "x.pcap" in err[0] and "unknown recording format" in err[0], p.stderr
