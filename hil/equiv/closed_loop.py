"""Closed-loop equivalence: each board drives its own copy of the float plant.

The fixed-point loop (:func:`hil.sim.loop.run_loop` with :func:`hil.equiv.boards.int_board`)
is judged

(a) sample by sample against the float reference fed with *its* encoder counts (the shadow,
    :func:`hil.equiv.replay.replay`, the same replay the bench's shadow check uses; tolerance as
    in open loop), and
(b) as trajectories and drive metrics against the float loop, within the envelope that a
    bounded speed-word disturbance of the shadow tolerance (+-tol, constant or times
    sign(theta)) produces in the float loop, plus a floor of one encoder count / one sample.
"""
from __future__ import annotations

import math

import numpy as np

from hil.equiv import boards
from hil.equiv.tolerance import new_results, tolerance_spec
from hil.params import Params
from hil.sim import metrics as mx
from hil.sim.loop import Trace, run_loop

__all__ = ["CL_SIGNALS", "CL_METRICS", "closed_loop"]

CL_SIGNALS = ("phi_load", "w1_ref", "w2_ref")
CL_METRICS = ("err_rms_mdeg", "err_max_mdeg", "eta_el", "opp_fraction")


def closed_loop(params: Params, n_steps: int | None = None) -> dict:
    """Closed-loop equivalence on the float plant: shadow, trajectories and drive metrics."""
    coeffs, report = boards.compile_params(params)
    fixb = boards.int_board(params, coeffs)
    tr_fix = run_loop(params, fixb, n_steps)
    n = len(tr_fix.t)
    words = np.array(fixb.words, dtype=np.int64)
    spec = tolerance_spec(coeffs, report, n, int(np.abs(words[:, 0]).max()))
    # (a) shadow: the float reference on the fixed-point loop's own encoder counts
    from hil.equiv.replay import replay             # (BENCH's module; imported here, not at load)
    shadow = replay(params, words[:, 0], words[:, 1], integer=False, coeffs=coeffs).reference / params.speed_word_lsb
    res = new_results(spec, params, ("w1", "w2"))
    inputs = {"phi_c_counts": words[:, 0], "phi_l_counts": words[:, 1]}
    for j, ch in ((0, "w1"), (1, "w2")):
        res[ch].add("closed loop shadow", shadow[:, j], words[:, 2 + j].astype(float), spec[ch], tr_fix.t, inputs)
    # (b) two plants: the float loop, and its envelope under a bounded speed-word disturbance
    tol_w = max(spec["w1"].abs_tol, spec["w2"].abs_tol)
    tr_flt = run_loop(params, boards.float_board(params), n)
    env_runs = [run_loop(params, boards.float_board(params, d, sg), n)
                for d, sg in ((tol_w, False), (-tol_w, False), (tol_w, True), (-tol_w, True))]
    return {"signals": res, "spec": spec, "counters": fixb.state.counters(),
            "trajectories": _trajectories(params, tr_fix, tr_flt, env_runs, tol_w),
            "metrics": _metric_checks(params, tr_fix, tr_flt, env_runs), "steps": n}


def _trajectories(params: Params, tr_fix: Trace, tr_flt: Trace, env_runs: list[Trace], tol_w: float) -> dict:
    """|fixed - float| per signal of CL_SIGNALS against tol = envelope + floor (counts / words)."""
    lsb, wl = params.interface.load_lsb_rad, params.speed_word_lsb
    scale = {"phi_load": (1.0 / lsb, "counts"), "w1_ref": (1.0 / wl, "words"), "w2_ref": (1.0 / wl, "words")}
    traj = {}
    for sig in CL_SIGNALS:
        f, u = scale[sig]
        a, b = getattr(tr_fix, sig) * f, getattr(tr_flt, sig) * f
        env = max(float(np.max(np.abs(getattr(r, sig) * f - b))) for r in env_runs)
        floor = 1.0 if sig == "phi_load" else tol_w             # one encoder count / the shadow tolerance
        tol = env + floor
        err = np.abs(a - b)
        k = int(np.argmax(err))
        traj[sig] = {"unit": u, "max_err": float(err[k]), "rms_err": float(np.sqrt(np.mean(err ** 2))),
                     "tol": tol, "envelope": env, "floor": floor, "worst": {"k": k, "t_s": float(tr_fix.t[k])},
                     "pass": bool(err[k] <= tol)}
    return traj


def _metric_checks(params: Params, tr_fix: Trace, tr_flt: Trace, env_runs: list[Trace]) -> dict:
    """|fixed - float| per drive metric of CL_METRICS against tol = envelope + floor."""
    lsb = params.interface.load_lsb_rad
    met_fix, met_flt = mx.drive_metrics(tr_fix), mx.drive_metrics(tr_flt)
    met_env = [mx.drive_metrics(r) for r in env_runs]
    n_win = int(np.count_nonzero(mx.steady_window(tr_flt)))
    floors = {"err_rms_mdeg": lsb * 180e3 / math.pi, "err_max_mdeg": lsb * 180e3 / math.pi,  # one count
              "eta_el": 0.0, "opp_fraction": 1.0 / n_win}                                    # one sample
    mets = {}
    for key in CL_METRICS:
        env = max(abs(e[key] - met_flt[key]) for e in met_env)
        d = abs(met_fix[key] - met_flt[key])
        tol = env + floors[key]
        mets[key] = {"fixed": met_fix[key], "float": met_flt[key], "diff": d, "tol": tol, "envelope": env,
                     "floor": floors[key], "pass": bool(d <= tol)}
    return mets
