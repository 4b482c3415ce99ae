"""Can a realtime verdict be trusted on a loaded machine?  The shadow check over repeated stalled runs.

    python benchmarks/bench_realtime_shadow.py                 # 40 runs
    python benchmarks/bench_realtime_shadow.py --runs 40 --load 2  # beside two busy processes

Each run is ``tests/bench/test_shadow.py``'s realtime case: 1,500 cycles at 1 kHz, the board thread
stalled 8 periods once, plant, board and harness as threads of one process.  ``--load N`` starts N
busy processes beside it (the load that made the realtime verdict intermittent: issue 13).

The board logs, for every feedback it handles, the cycle (unwrapped from the tags, as the board sees
them in order) and the setpoint it stepped with.  Against that ground truth the benchmark counts, per
run, the commands the harness filed under another cycle than the board answered, and the cycles the
board stepped with another setpoint than the guidance's; then what the shadow said: integer-model
mismatches, late setpoints it replayed (``late_setpoints_used``), command filings it moved back
(``command_jumps``), and the setpoints the host recorded as sent late.  Goal: 0 runs with an integer-model mismatch (the board model is bit-exact by
construction; any mismatch here is the harness's).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goals import print_goals                            # noqa: E402
from hil.bench.board_node import BoardNode               # noqa: E402
from hil.bench.harness import run_in_process             # noqa: E402
from hil.params import Params                            # noqa: E402

N_CYCLES = 1500


class LoggingStallingBoard(BoardNode):
    """The board model, stalled 8 periods at step 400, logging (cycle, setpoint used or None) per answer."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.k = -1
        self.answers: list[tuple[int, int | None]] = []

    def _on_feedback(self, tag, load):
        self.k = tag if self.k < 0 else self.k + (((tag - self.k) & 0xF) or 16)
        super()._on_feedback(tag, load)

    def _wd_zero(self, tag):
        self.answers.append((self.k, None))
        super()._wd_zero(tag)

    def _step(self, tag, phi_c, load, held):
        self.answers.append((self.k, None if held or phi_c is None else phi_c))
        super()._step(tag, phi_c, load, held)
        if self.steps == 400:
            time.sleep(8 * self.params.controller.Ts)


def one_run() -> dict:
    boards = []

    def board(*a, **kw):
        boards.append(LoggingStallingBoard(*a, **kw))
        return boards[-1]
    with tempfile.TemporaryDirectory() as d:
        res = run_in_process(Params(), Path(d), clock="realtime", n_cycles=N_CYCLES, record=False,
                             report=False, board_factory=board, max_miss_rate=1.0)
    answers, rec, sh = boards[0].answers, res.record, res.results["shadow"]
    cc = rec.setpoints
    return {"misfiled": sum(1 for (k, _), c in zip(answers, rec.cmd) if c[0] != k),
            "other_setpoint": sum(1 for k, sp in answers if sp is not None and k < len(cc) and sp != cc[k]),
            "mismatches": sh["integer_exact_mismatches"], "late_sent": len(getattr(rec, "sp_late", {})), "late_used": len(sh.get("late_setpoints_used", {})),
            # .get: the script also runs against a checkout before these fields (the comparison of issue 13)
            "moved_back": sum(j["moved_back"] for j in res.results.get("command_jumps", [])),
            "watchdog_zero": sh["watchdog_zero"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the runs")
    a = ap.parse_args()
    if a.runs < 1 or a.load < 0:
        ap.error("--runs must be >= 1 and --load >= 0")
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.load)]
    rows = []
    try:
        print(f"{'run':>4}{'misfiled':>10}{'other sp':>10}{'moved back':>12}{'late sent':>11}{'late used':>11}"
              f"{'wd zero':>9}{'mismatches':>12}   load {os.getloadavg()[0]:.1f}")
        for i in range(a.runs):
            r = one_run()
            rows.append(r)
            print(f"{i:>4}{r['misfiled']:>10}{r['other_setpoint']:>10}{r['moved_back']:>12}{r['late_sent']:>11}"
                  f"{r['late_used']:>11}"
                  f"{r['watchdog_zero']:>9}{r['mismatches']:>12}", flush=True)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    bad = sum(1 for r in rows if r["mismatches"])
    print(f"runs {len(rows)}: {sum(1 for r in rows if r['moved_back'])} with commands moved back, "
          f"{sum(1 for r in rows if r['other_setpoint'])} where the board stepped with a late setpoint, "
          f"{sum(1 for r in rows if r['misfiled'])} with commands left misfiled; load {os.getloadavg()[0]:.1f}")
    return print_goals([("runs with a false integer-model mismatch == 0", f"{bad} of {len(rows)}", bad == 0),
                        ("commands filed under another cycle than the board answered == 0",
                         str(sum(r["misfiled"] for r in rows)), all(r["misfiled"] == 0 for r in rows))])


if __name__ == "__main__":
    sys.exit(main())
