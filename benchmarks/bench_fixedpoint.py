"""Speed of the integer board model (issue 3): scalar step vs float reference step, and the batch path.

Run:  /work/venv/bin/python benchmarks/bench_fixedpoint.py        (about 20 s on 2 cores)

Prints:

1. per compensator, the scalar integer step ``board_step`` and the float
   reference step ``ReferenceController.step`` on the same input sequence in the
   same process (best of 5 repeats, microseconds per step) and their ratio
   (goal: integer within 2x of float);
2. the numpy batch path ``board_q_vec.batch_run`` in sample-steps per second at
   several batch sizes (goal: >= 1e6 sample-steps/s for equivalence sweeps);
3. the whole ``backlash-hil equiv`` (default level) wall time, in a subprocess;
4. a final block: each goal, measured value, PASS/FAIL.

Exit status 0 if every goal passes, 1 otherwise.  Figures only; no unit test times anything.
"""
from __future__ import annotations

import subprocess
import sys
import time
import timeit
from pathlib import Path

import numpy as np
from goals import print_goals

from firmware_model.board_q import board_init, board_step
from firmware_model.board_q_vec import batch_run
from hil.equiv.equivalence import compile_params, open_loop_stimuli, reference_for
from hil.params import Params

REPEATS = 5


def scalar(comp: str) -> tuple[float, float]:
    p = Params().replace(controller={"compensator": comp})
    k, _ = compile_params(p)
    stim = [s for s in open_loop_stimuli(p, "quick") if s.name.startswith("random walk")][0]
    c, l = [int(v) for v in stim.c], [int(v) for v in stim.l]
    lsb = p.interface.load_lsb_rad
    cr, lr = [v * lsb for v in c], [(ci - ((ci - li + (1 << 23)) % (1 << 24) - (1 << 23))) * lsb
                                    for ci, li in zip(c, l)]
    n = len(c)

    def run_int():
        st = board_init(k)
        for ci, li in zip(c, l):
            board_step(st, k, ci, li)

    def run_flt():
        ref = reference_for(p)
        step = ref.step
        for a, b in zip(cr, lr):
            step(a, b)
    ti = min(timeit.repeat(run_int, number=1, repeat=REPEATS)) / n
    tf = min(timeit.repeat(run_flt, number=1, repeat=REPEATS)) / n
    return ti * 1e6, tf * 1e6


def batch(B: int, n: int = 400) -> float:
    p = Params()
    k, _ = compile_params(p)
    rng = np.random.default_rng(0)
    M = 1 << p.interface.load_encoder_bits
    th = np.cumsum(rng.integers(-300, 300, (n, B)), axis=0)
    c = rng.integers(-2 ** 31, 2 ** 31, (n, B))
    l = (c - th) % M
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        batch_run(k, c, l)
        best = min(best, time.perf_counter() - t0)
    return n * B / best


def main() -> int:
    goals = []
    print("1. scalar step, same inputs (random walk, 1500 steps), best of", REPEATS)
    print(f"   {'compensator':<12} {'integer us':>11} {'float us':>9} {'ratio':>7}")
    ratios = []
    for comp in ("none", "bias", "cross"):
        ti, tf = scalar(comp)
        ratios.append(ti / tf)
        print(f"   {comp:<12} {ti:11.2f} {tf:9.2f} {ti / tf:7.2f}")
    goals.append(("scalar integer step within 2x of the float step (worst compensator)", f"{max(ratios):.2f}x",
                  max(ratios) <= 2.0))
    print("2. batch path (numpy int64), cross compensator")
    rates = {}
    for B in (100, 1000, 10000):
        rates[B] = batch(B)
        print(f"   batch {B:>6}: {rates[B]:.3g} sample-steps/s")
    best = max(rates.values())
    goals.append(("batch path >= 1e6 sample-steps/s", f"{best:.3g}/s", best >= 1e6))
    print("3. backlash-hil equiv (default level), end to end")
    exe = Path(sys.executable).with_name("backlash-hil")
    t0 = time.perf_counter()
    r = subprocess.run([str(exe), "equiv"], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    print(f"   {dt:.1f} s, exit {r.returncode}: {r.stdout.strip().splitlines()[-1] if r.stdout else r.stderr}")
    goals.append(("backlash-hil equiv (default) passes in < 60 s", f"{dt:.1f} s, exit {r.returncode}",
                  r.returncode == 0 and dt < 60))
    return print_goals(goals, "4. goals")


if __name__ == "__main__":
    sys.exit(main())
