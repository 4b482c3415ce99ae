"""Speed of the C board (issue 11): native batch loop, per-call cost from Python, Thumb instructions per step.

Run:  python benchmarks/bench_firmware.py        (about 30 s on 2 cores; needs cc, arm-none-eabi-gcc, unicorn)

Prints, for each compensator (none, bias, cross), on the same default-design inputs:

1. steps/s of the native C batch loop (``c_board.run``, one ctypes call per 10^6 steps; goal >= 1e7),
   of the Python integer step (``board_q.board_step``) and of the numpy batch path
   (``board_q_vec.batch_run``, 1000 boards);
2. the per-call cost of one C step from Python: ``c_board.board_step`` (ctypes, the wrapper the
   board node uses), the raw ctypes call, and, if cffi is installed, the same call through cffi
   in ABI mode (the measured reason for ctypes: docs/porting.md);
3. Cortex-M4 (arm-none-eabi-gcc -O2, unicorn): instructions per step over the golden vectors,
   worst and median, with and without the counter bookkeeping (BOARD_MEASURE_NO_COUNTERS);
   .text/.rodata/.data/.bss of board.o and the worst-case stack of board_step;
4. a final block: each goal, measured value, PASS/FAIL.  Exit status 0 if every goal passes.
"""
from __future__ import annotations

import ctypes as C
import sys
import time

import numpy as np
from goals import print_goals

from firmware_model import board_q as q
from firmware_model import c_board as cb
from firmware_model.board_q_vec import batch_run
from hil.equiv import vectors as vx
from hil.equiv.equivalence import compile_params
from hil.params import Params

COMPS = ("none", "bias", "cross")


def _inputs(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    th = np.clip(np.cumsum(rng.integers(-300, 301, n)), -200000, 200000)
    c = (np.cumsum(rng.integers(-50, 51, n)) + 3 * (1 << 24)).astype(np.int64)
    return c, ((c - th) % (1 << 24)).astype(np.int64)


def _best(f, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def native(k, n: int = 10 ** 6) -> dict:
    c, l = _inputs(n)
    st = cb.board_init(k)
    t_c = _best(lambda: cb.run(st, k, c, l), 3)
    m = 20000
    sq = q.board_init(k)
    cs, ls = c[:m].tolist(), l[:m].tolist()
    t_py = _best(lambda: [q.board_step(sq, k, a, b) for a, b in zip(cs, ls)], 3)
    B, steps = 1000, 200
    cv = np.tile(c[:steps, None], (1, B))
    lv = np.tile(l[:steps, None], (1, B))
    t_np = _best(lambda: batch_run(k, cv, lv), 3)
    return {"c_batch": n / t_c, "python_step": m / t_py, "numpy_batch": B * steps / t_np}


def per_call(k, n: int = 100000) -> dict:
    st = cb.board_init(k)
    out = {"c_board.board_step": _best(lambda: [cb.board_step(st, k, 1000, 5) for _ in range(n)], 3) / n}
    L = cb.lib()
    f = L.board_step_i64
    ps, pk = C.byref(st), C.byref(st._kc)
    w1, w2 = C.byref(st, cb.W1_OFFSET), C.byref(st, cb.W2_OFFSET)
    out["raw ctypes call"] = _best(lambda: [f(ps, pk, 1000, 5, w1, w2) for _ in range(n)], 3) / n
    try:
        import cffi
    except ImportError:
        return out
    ffi = cffi.FFI()
    ffi.cdef("void board_step_i64(void *st, const void *k, int64_t c, int64_t l, int16_t *w1, int16_t *w2);")
    lib = ffi.dlopen(cb.library_path())
    sp, kp = ffi.cast("void *", C.addressof(st)), ffi.cast("void *", C.addressof(st._kc))
    wp = ffi.new("int16_t[2]")
    g = lib.board_step_i64
    out["cffi ABI call"] = _best(lambda: [g(sp, kp, 1000, 5, wp, wp + 1) for _ in range(n)], 3) / n
    return out


def cortex_m4() -> dict:
    from firmware_model import c_cortex_m4 as m4
    vec = vx.golden_vectors(Params(), "quick")
    res = {}
    for flags, tag in (((), "full"), (("-DBOARD_MEASURE_NO_COUNTERS",), "no counters")):
        b = m4.build(flags)
        emu = m4.Emulator(b)
        for bd in vec["boards"]:
            k = vx.coeffs_from(bd)
            ins = np.concatenate([emu.run_case(k, cs["columns"]["phi_c"], cs["columns"]["phi_l"])["insns"]
                                  for cs in bd["cases"]])
            res[(bd["compensator"], tag)] = (int(ins.max()), float(np.median(ins)), len(ins))
        if tag == "full":
            res["sizes"] = m4.sizes(b.board_o)
            res["stack"] = m4.stack_usage(b)["worst"]
            res["violations"] = m4.integer_only(b.board_o)
            res["bit_exact"] = vx.replay(vec, emu.run_case) == []
    return res


def main() -> int:
    goals = []
    print("1. steps per second (same inputs, best of 3)")
    print(f"   {'compensator':<12}{'C batch':>14}{'Python step':>14}{'numpy batch':>14}")
    for comp in COMPS:
        k = compile_params(Params().replace(controller={"compensator": comp}))[0]
        r = native(k)
        print(f"   {comp:<12}{r['c_batch']:>14.3g}{r['python_step']:>14.3g}{r['numpy_batch']:>14.3g}")
        goals.append((f"C batch steps/s ({comp}) >= 1e7", f"{r['c_batch']:.3g}", r["c_batch"] >= 1e7))
    k = compile_params(Params())[0]
    print("2. per-call cost of one C step from Python (cross)")
    for name, t in per_call(k).items():
        print(f"   {name:<22}{t * 1e6:8.2f} us")
    print("3. Cortex-M4 (arm-none-eabi-gcc -O2, Thumb-2 in unicorn), golden vectors (quick)")
    try:
        m = cortex_m4()
    except Exception as e:                      # no cross compiler / unicorn: say so, do not fail the rest
        print(f"   skipped: {e}")
        m = None
    if m:
        print(f"   integer-only: {'yes' if not m['violations'] else m['violations']}; golden vectors on Thumb "
              f"bit-exact: {m['bit_exact']}")
        print(f"   board.o: " + ", ".join(f"{s} {v} B" for s, v in m["sizes"].items())
              + f"; stack: board_step {m['stack']['board_step']} B, board_init {m['stack']['board_init']} B")
        print(f"   {'compensator':<12}{'worst':>7}{'median':>8}{'worst w/o counters':>20}{'median w/o':>12}{'steps':>8}")
        for comp in COMPS:
            w, md, n = m[(comp, "full")]
            w0, md0, _ = m[(comp, "no counters")]
            print(f"   {comp:<12}{w:>7}{md:>8.0f}{w0:>20}{md0:>12.0f}{n:>8}")
            goals.append((f"instructions/step worst ({comp}) <= 300", str(w), w <= 300))
        goals.append(("integer-only object, Thumb golden vectors bit-exact", "",
                      not m["violations"] and m["bit_exact"]))
    return print_goals(goals, "4. goals")


if __name__ == "__main__":
    sys.exit(main())
