"""Serial HIL bridge speed: lockstep cycles/s through bridge + pty board beside CAN alone, in one run.

    /work/venv/bin/python benchmarks/bench_serial.py [--cycles 5000] [--repeat 3] [--json FILE]

Three set-ups, the same parameters and cycle count, run alternately ``--repeat`` times:

* ``can``        plant, board and harness as threads on python-can's ``virtual`` bus
                 (:func:`hil.bench.harness.run_in_process`);
* ``serial``     the board behind the serial link: plant -> CAN -> bridge -> pty ->
                 board -> pty -> bridge -> CAN -> plant, board node in a thread
                 (:func:`hil.serial.board.run_serial_in_process`);
* ``serial-proc`` the same with the board emulator as its own process (no shared GIL);
* ``can-procs``  plant and board as processes on the loopback hub (python-can-remote,
                 127.0.0.1), the harness here (:func:`hil.bench.harness.run_subprocesses`);
* ``serial-procs`` the user's serial set-up as processes: hub, ``backlash-hil plant``,
                 ``backlash-hil board --serial pty``, ``backlash-hil bridge``, the harness
                 attached to the hub.  Only here does the bridge have an interpreter to itself.

Figures (from the harness's bus timestamps and the bridge's own clocks):
cycles/s, the host-observed turnaround FEEDBACK -> COMMAND on the CAN bus,
the turnaround the serial chain adds over CAN alone, and the bridge's own
added latency per cycle (forwarding FEEDBACK k down + COMMAND k up; goal:
p99 < 0.3 ms).  Every run must pass the harness's checks (else it says so).
Machine load matters (2 cores here): compare figures of one invocation only.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.serial.budget import baud_budget               # noqa: E402
from hil.bench.harness import run_in_process          # noqa: E402
from hil.params import Params                   # noqa: E402
from hil.serial.board import run_serial_in_process  # noqa: E402


def _turnaround(res) -> dict:
    return res.results["bus_timing"]["turnaround_us"]


def serial_procs(params: Params, n: int, out: Path):
    """hub + plant + board --serial pty + bridge as processes; the harness attached here."""
    from hil.bench.runner import run_bench
    from hil.serial.board import SerialProcesses
    res = run_bench(params, SerialProcesses(), out, n_cycles=n, record=False, report=False)
    return res, res.extras["bridge_stats"]


def one(kind: str, params: Params, n: int, out: Path) -> dict:
    t0 = time.perf_counter()
    if kind == "can":
        res = run_in_process(params, out, n_cycles=n, record=False, report=False)
        bridge = None
    elif kind == "can-procs":
        from hil.bench.harness import run_subprocesses
        res = run_subprocesses(params, out, n_cycles=n, record=False, report=False)
        bridge = None
    elif kind == "serial-procs":
        res, bridge = serial_procs(params, n, out)
    else:
        res, bridge, _ = run_serial_in_process(params, out, n_cycles=n, board_process=(kind == "serial-proc"))
    wall = time.perf_counter() - t0
    bt = res.results["bus_timing"]
    row = {"kind": kind, "pass": res.passed, "cycles_per_s": bt["cycles_per_s"], "wall_s": wall,
           "turnaround_us": _turnaround(res)}
    if bridge is not None:
        row["bridge_cycle_ms"] = bridge["latency_cycle"]
        row["board_round_trip_ms"] = bridge["latency_board"]
        row["link_errors"] = {k: bridge["link"][k] for k in ("rx_crc_errors", "rx_framing_errors",
                                                             "rx_frames_lost")}
        # frames the bridge could not write (the board process ends right after its run: the host's
        # final STOP heartbeats find no port); not errors of the run itself
        row["tx_dropped"] = bridge["link"]["tx_dropped"]
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--kinds", default="can,serial,serial-proc,can-procs,serial-procs",
                    help="comma-separated set-ups (default: all five)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    params = Params()
    kinds = args.kinds.split(",")
    print(baud_budget(params.controller.Ts).format())
    print(f"\nlockstep, {args.cycles} cycles per run, {args.repeat} rounds, Ts = {params.controller.Ts * 1e3:g} ms")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:                                    # warm-up (numba compile, imports, page cache)
            one(kind, params, 200, Path(tmp) / f"warm-{kind}")
        for r in range(args.repeat):
            for kind in kinds:
                row = one(kind, params, args.cycles, Path(tmp) / f"{kind}-{r}")
                rows.append(row)
                ta = row["turnaround_us"]
                extra = ""
                if "bridge_cycle_ms" in row:
                    b = row["bridge_cycle_ms"]
                    extra = (f"  bridge/cycle mean {b['mean_ms']:.3f} p99 {b['p99_ms']:.3f} max {b['max_ms']:.2f} ms"
                             f"  link errors {sum(row['link_errors'].values())}, dropped {row['tx_dropped']}")
                print(f"  round {r} {kind:<11} {'PASS' if row['pass'] else 'FAIL'} "
                      f"{row['cycles_per_s']:7.0f} cycles/s  turnaround mean {ta['mean']:6.0f} "
                      f"p99 {ta['p99']:6.0f} us{extra}", flush=True)
    print("\nsummary (median over rounds):")
    bases: dict = {}
    for kind in kinds:
        rs = [r for r in rows if r["kind"] == kind]
        cps = statistics.median(r["cycles_per_s"] for r in rs)
        mean = statistics.median(r["turnaround_us"]["mean"] for r in rs)
        p99 = statistics.median(r["turnaround_us"]["p99"] for r in rs)
        line = f"  {kind:<11} {cps:7.0f} cycles/s  turnaround mean {mean:6.0f} us  p99 {p99:6.0f} us"
        if kind in ("can", "can-procs"):
            bases[kind] = (mean, p99)
        else:
            ref = "can-procs" if kind == "serial-procs" else "can"
            if ref in bases:
                b0 = bases[ref]
                line += f"  (+{mean - b0[0]:.0f} us mean, +{p99 - b0[1]:.0f} us p99 over {ref})"
        if "bridge_cycle_ms" in rs[0]:
            bp99 = statistics.median(r["bridge_cycle_ms"]["p99_ms"] for r in rs)
            bmean = statistics.median(r["bridge_cycle_ms"]["mean_ms"] for r in rs)
            line += f"\n  {'':<11} bridge added per cycle: mean {bmean:.3f} ms, p99 {bp99:.3f} ms (goal < 0.3 ms)"
        print(line)
    fails = [r for r in rows if not r["pass"]]
    if fails:
        print(f"\n{len(fails)} run(s) FAILED the harness checks: {[r['kind'] for r in fails]}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float))
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
