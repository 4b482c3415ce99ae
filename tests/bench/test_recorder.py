"""The recorder (hil/wire/recorder.py): hostile time stamps, flushing, formats by suffix, physical time stamps."""
from __future__ import annotations

import math
import shutil
import time

import can
import pytest

from hil.wire import protocol as P
from hil.wire.recorder import Recorder, Stamps, read_log

PROTO = P.default_protocol()


def _msg(i: int, ts: float = 0.0) -> can.Message:
    return can.Message(arbitration_id=0x100 + (i % 3), data=bytes([i & 0xFF] * 6), is_extended_id=False,
                       timestamp=ts)


@pytest.mark.parametrize("mode", ["receive", "source", "lockstep"])
def test_nan_inf_and_huge_time_stamps_do_not_crash_the_recorder(tmp_path, mode):
    """Issue 13 item 4: one datagram with a NaN time stamp made the BLF writer raise, and the run died."""
    rec = Recorder(tmp_path / "bus", stamps=Stamps(mode))
    for i, ts in enumerate([time.time(), math.nan, math.inf, -math.inf, 1e300, -5.0, time.time()]):
        rec(_msg(i, ts))
    rec.stop()
    for suffix in (".blf", ".log"):
        frames = read_log(tmp_path / f"bus{suffix}")
        assert len(frames) == 7
        ts = [m.timestamp for m in frames]
        assert all(math.isfinite(t) for t in ts) and ts == sorted(ts)
    if mode == "source":
        assert rec.bad_stamps == 5


def test_both_logs_are_flushed_at_least_once_a_second(tmp_path):
    """Issue 13 item 5: after a SIGKILL the BLF file ended 1,500 frames short of the .log; both files
    now hold every frame older than a second (the BLF as finished containers) without stop()."""
    rec = Recorder(tmp_path / "bus", flush_every=10 ** 9, flush_s=1.0)
    sent = []
    t_end = time.monotonic() + 2.5
    while time.monotonic() < t_end:
        rec(_msg(len(sent)))
        sent.append(time.monotonic())
        time.sleep(0.0005)
    t_copy = time.monotonic()
    copies = {}
    for suffix in (".blf", ".log"):            # what a crash would leave: the files as they are now
        copies[suffix] = tmp_path / f"crash{suffix}"
        shutil.copy(tmp_path / f"bus{suffix}", copies[suffix])
    counts = {s: len(read_log(p)) for s, p in copies.items()}
    rec.stop()
    older = sum(1 for t in sent if t < t_copy - 1.05)          # every frame older than a second
    assert counts[".blf"] >= older and counts[".log"] >= older, (counts, older, len(sent))


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv", ".blf", ".log"])
def test_formats_by_suffix_as_can_logger(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    with Recorder(files=[path]) as rec:
        for i in range(20):
            rec(_msg(i))
    frames = read_log(path)
    assert len(frames) == 20 and [bytes(m.data) for m in frames] == [bytes([i] * 6) for i in range(20)]


def test_unknown_or_unavailable_formats_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown recording format '.xyz'"):
        Recorder(files=[tmp_path / "a.xyz"])
    try:
        import asammdf  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match="asammdf"):
            Recorder(files=[tmp_path / "a.mf4"])


def test_lockstep_stamps_are_the_simulated_time_in_send_order():
    st = Stamps("lockstep", Ts=1e-3, bitrate=1e6, epoch=100.0)
    pre = [st(_msg(0)) for _ in range(3)]                     # before the first cycle: [epoch, epoch + Ts)
    st.new_cycle(0)
    a = [st(_msg(i)) for i in range(4)]
    st.new_cycle(1)
    b = st(_msg(0))
    assert pre[0] == 100.0 and pre == sorted(pre) and pre[-1] < 100.001
    assert a[0] == pytest.approx(100.001) and b == pytest.approx(100.002)
    # offsets: the nominal bit time of the frames before it in the cycle (6-byte frames: 95 bits at 1 Mbit/s)
    assert [t - a[0] for t in a] == pytest.approx([0.0, 95e-6, 190e-6, 285e-6])
    st.new_cycle(1)
    assert st(_msg(0)) > b                                    # same cycle again: later, never earlier


def test_a_lockstep_run_replays_at_the_simulated_pace(tmp_path):
    """Issue 14 item 1: the stamps were the wall clock of a run ~4x faster than real time (and 28 % of
    them earlier than a frame before them).  Now they lie on the simulated time axis: non-decreasing in
    both logs, the feedback of cycle k exactly k Ts after cycle 0's, and python -m can.player takes the
    simulated time to replay the run, while the wall clock stays in the report."""
    import json
    import subprocess
    import sys
    from hil.bench.harness import run_in_process
    from hil.params import Params
    n = 1000
    run_in_process(Params(), tmp_path, n_cycles=n)
    Ts = Params().controller.Ts
    for name in ("bus.log", "bus.blf"):
        frames = read_log(tmp_path / name)
        ts = [m.timestamp for m in frames]
        assert all(b >= a for a, b in zip(ts, ts[1:])), name
        fb = [m.timestamp for m in frames if m.arbitration_id == PROTO.ID_FEEDBACK]
        assert fb[n - 1] - fb[0] == pytest.approx((n - 1) * Ts, abs=2e-6), name
    wall = json.loads((tmp_path / "report.json").read_text())["wall_clock"]
    assert wall["duration_s"] > 0 and wall["start"] > 1.6e9
    # python -m can.player paces a replay with can.MessageSync: time that loop itself (no interpreter start)
    t0 = time.monotonic()
    k = sum(1 for _ in can.MessageSync(can.LogReader(tmp_path / "bus.log"), timestamps=True, gap=0.0))
    took = time.monotonic() - t0
    span = fb[-1] - fb[0]
    assert k == len(frames)
    assert 0.95 * span < took < 1.3 * span + 0.2, (took, span, wall["duration_s"])
    p = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay-test",
                        str(tmp_path / "bus.log")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
