"""Fixed-vs-float equivalence: the integer board against the float reference, the whole check.

:func:`run_equivalence` runs the parts and returns one JSON-ready dict with a top-level ``pass``;
:func:`format_report` prints it.  The parts live in their own modules:

- :mod:`hil.equiv.boards`: the two boards from Params (:func:`compile_params`, :func:`reference_for`);
- :mod:`hil.equiv.tolerance`: tol = max(abs_tol, rel_tol |ref|) from the error-bound analysis of
  docs/fixed-point.md (:func:`tolerance_spec`), and the per-signal judging (:class:`SignalResult`);
- :mod:`hil.equiv.stimuli`: the open-loop input sequences (:func:`open_loop_stimuli`);
- :mod:`hil.equiv.open_loop`: both boards on the same counts (:func:`open_loop`, :func:`sweep`);
- :mod:`hil.equiv.closed_loop`: each board on its own float plant (:func:`closed_loop`);
- :mod:`hil.equiv.range_analysis`: the static range of every operation for any int32 input.

The names of those modules that callers used from here are re-exported below.
"""
from __future__ import annotations

import time

from hil.equiv import boards
from hil.equiv.boards import compile_params, reference_for
from hil.equiv.closed_loop import CL_METRICS, CL_SIGNALS, closed_loop
from hil.equiv.open_loop import OpenLoopRun, open_loop, run_open_loop, sweep
from hil.equiv.range_analysis import analyse, summary
from hil.equiv.stimuli import Stimulus, open_loop_stimuli
from hil.equiv.tolerance import SIGNALS, U, SignalResult, Tolerance, tolerance_spec
from hil.params import Params

__all__ = ["run_equivalence", "format_report",
           # re-exported from the part modules
           "compile_params", "reference_for", "closed_loop", "CL_SIGNALS", "CL_METRICS", "OpenLoopRun",
           "open_loop", "run_open_loop", "sweep", "Stimulus", "open_loop_stimuli", "SIGNALS", "U",
           "SignalResult", "Tolerance", "tolerance_spec"]

#: closed-loop steps per level (None: the guidance's whole run)
CLOSED_STEPS = {"quick": 2000, "default": 20000, "full": None}
#: sweep (batch, steps) per level; quick runs none
SWEEP_SIZE = {"default": (256, 2000), "full": (4096, 5000)}


def run_equivalence(params: Params, level: str = "default", closed: bool = True) -> dict:
    """Open loop (+ sweep, + closed loop) equivalence; returns a JSON-ready dict with top-level ``pass``."""
    t0 = time.perf_counter()
    coeffs, report = boards.compile_params(params)
    ol = open_loop(params, level)
    out = {"level": level, "compile": {"formats": report.formats, "coefficients": {
        e.name: {"requested": e.requested, "realised": e.realised, "format": e.fmt, "abs_error": e.abs_error,
                 "rel_error": e.rel_error} for e in report.entries}},
        "open_loop": {"signals": {k: v.to_dict() for k, v in ol["signals"].items()},
                      "tolerance_terms": {k: v.terms for k, v in ol["spec"].items()},
                      "declared_ranges": ol["declared"], "counters": ol["counters"], "runs": ol["runs"]}}
    ra = summary(analyse(coeffs))
    out["range_analysis"] = ra
    ok = all(v.passed for v in ol["signals"].values()) and ra["ok"]
    if level in SWEEP_SIZE:
        B, n = SWEEP_SIZE[level]
        sw = sweep(params, B, n)
        out["sweep"] = {"batch": B, "steps": n, "signals": {k: v.to_dict() for k, v in sw["signals"].items()},
                        "counters": sw["counters"], "int_sample_steps_per_s": sw["int_rate"],
                        "float_sample_steps_per_s": sw["float_rate"]}
        ok = ok and all(v.passed for v in sw["signals"].values())
    if closed:
        cl = closed_loop(params, CLOSED_STEPS[level])
        out["closed_loop"] = {"steps": cl["steps"], "shadow": {k: v.to_dict() for k, v in cl["signals"].items()},
                              "trajectories": cl["trajectories"], "metrics": cl["metrics"],
                              "counters": cl["counters"]}
        ok = ok and all(v.passed for v in cl["signals"].values()) \
            and all(v["pass"] for v in cl["trajectories"].values()) and all(v["pass"] for v in cl["metrics"].values())
    out["wall_time_s"] = time.perf_counter() - t0
    out["pass"] = bool(ok)
    return out


def _sig_line(name: str, s: dict) -> str:
    w = s["worst"]
    where = (f"{w.get('run')} t={w.get('t_s', 0):.4f}s phi_c={w.get('phi_c_counts')} phi_l={w.get('phi_l_counts')}"
             if w else "-")
    return (f"  {name:<6} {s['max_err']:9.4g} {s['unit']:<6} {s['max_err_phys']:8.3g} {s['phys_unit']:<4} "
            f"{s['rms_err']:9.3g} {s['unit']:<6} {s['rms_err_phys']:8.3g} {s['phys_unit']:<4}"
            f"{s['abs_tol']:10.4g} {s['rel_tol']:9.2g}  {'PASS' if s['pass'] else 'FAIL'}  {where}")


def _counters_line(counters: dict) -> str:
    return "  saturation counters: " + ", ".join(f"{k}={v}" for k, v in counters.items())


def _open_loop_lines(res: dict) -> list[str]:
    L = ["compile:"]
    for name, c in res["compile"]["coefficients"].items():
        L.append(f"  {name:<6} requested {c['requested']:.10g}  realised {c['realised']:.10g}  "
                 f"({c['format']}; rel err {c['rel_error']:.2e})")
    ol = res["open_loop"]
    d = ol["declared_ranges"]
    L.append(f"open loop: {len(ol['runs'])} stimuli, <= {d['n_steps_max']} steps each, |theta| <= "
             f"{d['theta_max_counts']} counts, |phi_c| <= {d['guidance_max_counts']} counts")
    L.append(f"  {'signal':<6} {'max err':<25} {'rms err':<25} {'abs_tol':>10} {'rel_tol':>9}  worst case")
    L += [_sig_line(name, s) for name, s in ol["signals"].items()]
    L.append(_counters_line(ol["counters"]))
    sw = res.get("sweep")
    if sw:
        L.append(f"sweep: {sw['batch']} random walks x {sw['steps']} steps, batch path "
                 f"{sw['int_sample_steps_per_s']:.3g} sample-steps/s, compiled float "
                 f"{sw['float_sample_steps_per_s']:.3g} sample-steps/s")
        L += [_sig_line(name, s) for name, s in sw["signals"].items()]
        L.append(_counters_line(sw["counters"]))
    ra = res.get("range_analysis")
    if ra:
        L.append(f"range analysis (any int32 input): {len(ra['rows'])} operations, "
                 f"{'all fit or saturate as designed' if ra['ok'] else 'UNHANDLED OVERFLOW'}; can exceed:")
        L += [f"    {e['op']:<32} -> {e['handled_by'] or 'NOT HANDLED'}" for e in ra["exceeding"]]
    return L


def _closed_loop_lines(cl: dict) -> list[str]:
    L = [f"closed loop ({cl['steps']} steps, each board on its own float plant):",
         "  shadow (float reference on the fixed-point loop's counts):"]
    L += [_sig_line(name, s) for name, s in cl["shadow"].items()]
    L.append("  trajectories (fixed loop vs float loop; tol = disturbance envelope + floor):")
    for name, s in cl["trajectories"].items():
        L.append(f"    {name:<9} max {s['max_err']:.4g} {s['unit']}  rms {s['rms_err']:.3g}  tol {s['tol']:.4g} "
                 f"(envelope {s['envelope']:.3g} + {s['floor']:.3g})  at t={s['worst']['t_s']:.3f}s  "
                 f"{'PASS' if s['pass'] else 'FAIL'}")
    L.append("  drive metrics:")
    for name, s in cl["metrics"].items():
        L.append(f"    {name:<13} fixed {s['fixed']:.6g}  float {s['float']:.6g}  diff {s['diff']:.3g}  "
                 f"tol {s['tol']:.3g}  {'PASS' if s['pass'] else 'FAIL'}")
    L.append(_counters_line(cl["counters"]))
    return L


def format_report(res: dict) -> str:
    """Human-readable summary of :func:`run_equivalence`'s result."""
    L = [f"equivalence ({res['level']}): integer board vs float reference"] + _open_loop_lines(res)
    if "closed_loop" in res:
        L += _closed_loop_lines(res["closed_loop"])
    L.append(f"{'PASS' if res['pass'] else 'FAIL'} ({res['wall_time_s']:.1f} s)")
    return "\n".join(L)
