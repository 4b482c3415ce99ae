"""Open-loop equivalence: both boards fed the same encoder counts, every output judged.

The integer board (:func:`firmware_model.board_q.board_step`) gets the raw counts (c, l); the
float reference gets ``c * 2 pi / 2^b`` and the load count unwrapped to ``c - theta`` with the
integer model's theta, so both see the same dynamic error.  theta, v, w1 and w2 are judged
per sample against :func:`hil.equiv.tolerance.tolerance_spec` (:func:`open_loop`, on the
stimuli of :mod:`hil.equiv.stimuli`).  :func:`sweep` runs many random walks at once: the
numpy batch board against the numba-compiled float reference step.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from firmware_model.board_q import COUNTERS, BoardCoeffs, board_init, board_step
from firmware_model.board_q_vec import batch_run, wrap_diff_counts_v

from hil.equiv import boards
from hil.equiv.stimuli import Stimulus, int32_wrap, open_loop_stimuli
from hil.equiv.tolerance import SIGNALS, new_results, tolerance_spec
from hil.params import Params

__all__ = ["OpenLoopRun", "run_open_loop", "open_loop", "sweep"]


@dataclass
class OpenLoopRun:
    """Signals of one stimulus: ``ref`` float and ``fix`` integer (as float), both in the integer unit."""
    name: str
    c: np.ndarray
    l: np.ndarray
    ref: dict           # signal -> float array (in the integer unit)
    fix: dict           # signal -> int array
    counters: dict


def run_open_loop(stim: Stimulus, params: Params, coeffs: BoardCoeffs) -> OpenLoopRun:
    """Feed the same counts to the integer board and the float reference; collect the signals."""
    lsb = params.interface.load_lsb_rad
    cpr = 1.0 / lsb
    wl = params.speed_word_lsb
    st = board_init(coeffs)
    ref = boards.reference_for(params)
    n = len(stim.c)
    fix = {s: np.empty(n, dtype=np.int64) for s in SIGNALS}
    flt = {s: np.empty(n) for s in SIGNALS}
    A = float(1 << coeffs.frac)
    for k in range(n):
        c, l = int(stim.c[k]), int(stim.l[k])
        w1, w2 = board_step(st, coeffs, c, l)
        fix["theta"][k], fix["v"][k], fix["w1"][k], fix["w2"][k] = st.theta, st.v, w1, w2
        l_unw = c - st.theta                                   # the load count unwrapped with the board's theta
        f1, f2 = ref.step(c * lsb, l_unw * lsb)
        flt["theta"][k], flt["v"][k], flt["w1"][k], flt["w2"][k] = ref.theta * cpr, ref.v * cpr, f1 / wl, f2 / wl
    fix_f = {"theta": fix["theta"].astype(float), "v": fix["v"] / A, "w1": fix["w1"].astype(float),
             "w2": fix["w2"].astype(float)}
    return OpenLoopRun(stim.name, stim.c, stim.l, flt, fix_f, st.counters())


def _sum_counters(total: dict, c: dict) -> None:
    for k, v in c.items():
        total[k] = total.get(k, 0) + v


def open_loop(params: Params, level: str = "default", coeffs: BoardCoeffs | None = None) -> dict:
    """Run every open-loop stimulus through both boards and judge theta, v, w1, w2.

    ``coeffs`` replaces the compiled coefficients (fault injection in tests); the
    tolerances are always those of the correctly compiled design.
    """
    good, report = boards.compile_params(params)
    coeffs = coeffs or good
    stims = open_loop_stimuli(params, level)
    n_max = max(len(s.c) for s in stims)
    c_max = int(max(np.abs(s.c).max() for s in stims))
    spec = tolerance_spec(coeffs, report, n_max, c_max)
    res = new_results(spec, params)
    counters: dict = {}
    per_run = []
    Ts = params.controller.Ts
    for s in stims:
        run = run_open_loop(s, params, coeffs)
        t = np.arange(len(s.c)) * Ts
        for sig in SIGNALS:
            res[sig].add(s.name, run.ref[sig], run.fix[sig], spec[sig], t, {"phi_c_counts": s.c, "phi_l_counts": s.l})
        _sum_counters(counters, run.counters)
        per_run.append({"name": s.name, "steps": len(s.c), "counters": run.counters,
                        "max_err": {sig: float(np.max(np.abs(run.fix[sig] - run.ref[sig]))) for sig in SIGNALS}})
    return {"signals": res, "spec": spec, "counters": counters, "runs": per_run,
            "declared": {"n_steps_max": n_max, "theta_max_counts": (1 << (coeffs.bits - 1)) - 1,
                         "guidance_max_counts": c_max}}


# ====================================================================== batch sweep (vectorised)
def _ref_batch_kernel():
    from numba import njit

    from firmware_model import reference
    step = njit(cache=True)(reference.controller_step)

    @njit(cache=True)
    def run(c, l_unw, lsb, wl, mode, ki_ts, x_max, delta, a1, a2, gain, w_max, vf, kf, af, rf, ae, w1, w2):
        n, B = c.shape
        for j in range(B):
            x = 0.0
            y1 = 0.0
            y2 = 0.0
            for i in range(n):
                f1, f2, x, y1, y2, th, v = step(c[i, j] * lsb, l_unw[i, j] * lsb, x, y1, y2, mode, ki_ts,
                                                x_max, delta, a1, a2, gain, w_max, vf, kf, af, rf, ae)
                w1[i, j] = f1 / wl
                w2[i, j] = f2 / wl
    return run


_REF_BATCH = None


def _walks(bits: int, batch: int, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(c, l), shape (n_steps, batch): reversal-heavy random walks of theta at four scales on
    random int32 guidance tracks."""
    M, H = 1 << bits, 1 << (bits - 1)
    rng = np.random.default_rng(seed)
    flips = rng.random((n_steps, batch)) < 0.02
    sign = np.where(np.cumsum(flips, axis=0) % 2 == 0, 1, -1)
    scale = rng.choice([30, 300, 3000, 30000], batch)
    th = np.clip(np.cumsum(sign * (rng.integers(0, 2 ** 20, (n_steps, batch)) % (scale + 1)), axis=0),
                 -(H - 1), H - 1)
    c = int32_wrap(rng.integers(-2 ** 31, 2 ** 31, batch)[None, :]
                   + np.cumsum(rng.integers(-50, 50, (n_steps, batch)), axis=0))
    return c, (c - th) % M


def _float_batch(params: Params, c: np.ndarray, l_unw: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The compiled float reference on every column: (w1, w2) [words] and the wall time [s]."""
    global _REF_BATCH
    if _REF_BATCH is None:
        _REF_BATCH = _ref_batch_kernel()
    rc = boards.reference_for(params).coeffs
    w1 = np.empty(c.shape)
    w2 = np.empty(c.shape)
    t0 = time.perf_counter()
    _REF_BATCH(c.astype(np.float64), l_unw.astype(np.float64), params.interface.load_lsb_rad,
               params.speed_word_lsb, *rc.as_tuple(), w1, w2)
    return w1, w2, time.perf_counter() - t0


def sweep(params: Params, batch: int = 256, n_steps: int = 2000, seed: int = 7) -> dict:
    """Many reversal-heavy random walks at once: the numpy batch path (bit-identical to the scalar
    board, tests/firmware_model/test_board_q_vec.py) against the numba-compiled float reference step."""
    coeffs, report = boards.compile_params(params)
    c, l = _walks(coeffs.bits, batch, n_steps, seed)
    t0 = time.perf_counter()
    out = batch_run(coeffs, c, l)
    t_int = time.perf_counter() - t0
    w1, w2, t_flt = _float_batch(params, c, c - wrap_diff_counts_v(c, l, coeffs.bits))
    spec = tolerance_spec(coeffs, report, n_steps, int(np.abs(c).max()))
    res = new_results(spec, params, ("w1", "w2"))
    t = np.arange(n_steps) * params.controller.Ts
    for j in range(batch):
        inputs = {"phi_c_counts": c[:, j], "phi_l_counts": l[:, j]}
        res["w1"].add(f"sweep walk {j}", w1[:, j], out["w1"][:, j].astype(float), spec["w1"], t, inputs)
        res["w2"].add(f"sweep walk {j}", w2[:, j], out["w2"][:, j].astype(float), spec["w2"], t, inputs)
    cnt = {name: int(out["state"].counters[:, i].sum()) for i, name in enumerate(COUNTERS)}
    return {"signals": res, "counters": cnt, "sample_steps": n_steps * batch,
            "int_rate": n_steps * batch / t_int, "float_rate": n_steps * batch / t_flt}
