"""CAN bench speed: bare python-can round trips, lockstep cycles/s, realtime deadline misses and turnaround.

    /work/venv/bin/python benchmarks/bench_can.py                 # everything, 60 s realtime runs
    /work/venv/bin/python benchmarks/bench_can.py --realtime-s 10  # shorter realtime runs
    /work/venv/bin/python benchmarks/bench_can.py --json out.json

Figures, all in the same run (goals from issue 4):

1. bare python-can ping-pong on the ``virtual`` bus (two threads, one process): round trips/s;
2. the bench in lockstep (plant, board and harness with recording, one process, virtual bus):
   cycles/s; goal >= 2000 and >= 30 % of (1);
   and the same with separate processes over the loopback hub (for information);
3. 60 s ``realtime`` at 1 kHz: deadline-miss rate (goal < 0.1 %) and p99 board turnaround
   (goal < 0.5 ms), on the virtual bus in one process and with separate processes over the
   loopback hub (python-can-remote on 127.0.0.1).

The load average is printed with the figures: this machine is shared, realtime figures
depend on what else runs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.bench.harness import run_in_process, run_subprocesses   # noqa: E402
from hil.params import Params                                # noqa: E402
from hil.wire.transport import free_udp_block, make_bus, start_hub  # noqa: E402


TRANSPORT_LABEL = {"udp": "the udp_loopback bus (127.0.0.1, no hub)",
                   "hub": "the python-can-remote hub (127.0.0.1)"}


def loadavg() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def pingpong(n: int, make_bus) -> float:
    """Round trips per second between two threads: A sends, B echoes, A waits for the echo."""
    a, b = make_bus(), make_bus()
    stop = threading.Event()

    def echo():
        while not stop.is_set():
            m = b.recv(0.1)
            if m is not None and m.arbitration_id == 0x100:
                b.send(can.Message(arbitration_id=0x101, data=m.data, is_extended_id=False))
    t = threading.Thread(target=echo, daemon=True)
    t.start()
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    try:
        for _ in range(200):                      # warm-up
            a.send(msg)
            while (r := a.recv(2.0)) is not None and r.arbitration_id != 0x101:
                pass
        t0 = time.perf_counter()
        for _ in range(n):
            a.send(msg)
            while True:
                r = a.recv(2.0)
                if r is None:
                    raise RuntimeError("ping-pong: echo lost")
                if r.arbitration_id == 0x101:
                    break
        return n / (time.perf_counter() - t0)
    finally:
        stop.set()
        t.join(2)
        a.shutdown()
        b.shutdown()


def _rt_figures(res) -> dict:
    pt = res.results["plant_timing"] or {}
    c = pt.get("counters", {})
    return {"cycles": c.get("cycles"), "deadline_miss": c.get("deadline_miss"),
            "missing_cmd": c.get("missing_cmd"), "late_cmd": c.get("late_cmd"),
            "miss_rate": pt.get("deadline_miss_rate"),
            "turnaround_us": pt.get("turnaround_us"), "period_jitter_us": pt.get("period_jitter_us"),
            "bench_pass": res.passed}


def _lockstep(args, params, tmp: Path, out: dict, rt: float) -> None:
    """(2): lockstep in one process, then (with processes) the bare ping-pongs and the process runs."""
    res = run_in_process(params, tmp / "lockstep", n_cycles=args.lockstep_cycles)
    cps = res.results["bus_timing"]["cycles_per_s"]
    out["lockstep_virtual_cycles_per_s"] = cps
    out["lockstep_virtual_pass"] = res.passed
    print(f"(2) bench lockstep, one process, virtual bus, recording on: {cps:,.0f} cycles/s "
          f"= {100 * cps / rt:.0f} % of (1)  [goals: >= 2000 cycles/s, >= 30 %] "
          f"{'(run passed)' if res.passed else '(run FAILED)'}", flush=True)
    if args.skip_processes:
        return
    with start_hub() as hub:
        rtp = pingpong(max(2000, args.pingpong // 10), hub.bus)
    out["hub_pingpong_rt_per_s"] = rtp
    print(f"    bare ping-pong through the loopback hub (2 clients, 1 process): {rtp:,.0f} round trips/s",
          flush=True)
    ch_u = f"127.0.0.1:{free_udp_block()}"
    rtu = pingpong(max(2000, args.pingpong // 2), lambda: make_bus(interface="udp_loopback", channel=ch_u))
    out["udp_pingpong_rt_per_s"] = rtu
    print(f"    bare ping-pong over udp_loopback (2 buses, 1 process): {rtu:,.0f} round trips/s", flush=True)
    for tr in ("udp", "hub"):
        res = run_subprocesses(params, tmp / f"lockstep-proc-{tr}", n_cycles=max(5000, args.lockstep_cycles // 3),
                               transport=tr)
        cps_p = res.results["bus_timing"]["cycles_per_s"]
        out[f"lockstep_processes_{tr}_cycles_per_s"] = cps_p
        out[f"lockstep_processes_{tr}_pass"] = res.passed
        print(f"    bench lockstep, separate processes over {TRANSPORT_LABEL[tr]}: {cps_p:,.0f} cycles/s "
              f"{'(run passed)' if res.passed else '(run FAILED)'}", flush=True)


def _realtime(args, params, tmp: Path, out: dict) -> None:
    """(3): realtime runs in one process and (with processes) over both transports."""
    n = int(round(args.realtime_s / params.controller.Ts))
    pr = args.rt_priority
    runs = [("virtual bus, one process", "realtime_virtual",
             lambda: run_in_process(params, tmp / "rt-virtual", clock="realtime", n_cycles=n, rt_priority=pr))]
    if not args.skip_processes:
        for tr in ("udp", "hub"):
            runs.append((f"separate processes, {TRANSPORT_LABEL[tr]}", f"realtime_processes_{tr}",
                         lambda tr=tr: run_subprocesses(params, tmp / f"rt-proc-{tr}", clock="realtime",
                                                        n_cycles=n, transport=tr, rt_priority=pr)))
    out["rt_priority"] = pr
    print(f"    realtime runs with {'SCHED_FIFO priority %d' % pr if pr else 'the default scheduler'}")
    for label, key, fn in runs:
        la = loadavg()
        f = _rt_figures(fn())
        f["loadavg_before"] = la
        out[key] = f
        ta, pj = f["turnaround_us"] or {}, f["period_jitter_us"] or {}
        print(f"(3) realtime {args.realtime_s:g} s at 1 kHz, {label} (load {la}): "
              f"deadline misses {f['deadline_miss']} of {f['cycles']} = {100 * (f['miss_rate'] or 0):.3f} % "
              f"[goal < 0.1 %], turnaround p99 {ta.get('p99', float('nan')):.0f} us "
              f"(mean {ta.get('mean', float('nan')):.0f}, max {ta.get('max', float('nan')):.0f}) "
              f"[goal < 500 us], period jitter p99 {pj.get('p99', float('nan')):.0f} us", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pingpong", type=int, default=20000, help="round trips for (1)")
    ap.add_argument("--lockstep-cycles", type=int, default=30000, help="cycles for (2)")
    ap.add_argument("--realtime-s", type=float, default=60.0, help="length of each realtime run [s]")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--skip-processes", action="store_true", help="only the one-process figures")
    ap.add_argument("--rt-priority", type=int, metavar="P",
                    help="run plant and board SCHED_FIFO at priority P in the realtime runs")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    params = Params()
    out: dict = {"loadavg_start": loadavg(), "cpus": os.cpu_count()}
    tmp = Path(tempfile.mkdtemp(prefix="bench-can-"))
    print(f"bench_can: {os.cpu_count()} CPUs, load average {out['loadavg_start']}", flush=True)
    ch = f"bench-{os.getpid()}"
    rt = pingpong(args.pingpong, lambda: can.Bus(interface="virtual", channel=ch))
    out["virtual_pingpong_rt_per_s"] = rt
    print(f"(1) bare python-can ping-pong, virtual bus, 2 threads: {rt:,.0f} round trips/s", flush=True)
    _lockstep(args, params, tmp, out, rt)
    if not args.skip_realtime:
        _realtime(args, params, tmp, out)
    out["loadavg_end"] = loadavg()
    print(f"bench_can: load average at the end {out['loadavg_end']}; run folders under {tmp}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
