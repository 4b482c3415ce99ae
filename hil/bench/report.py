"""The harness report: ``report.json`` (all results), ``summary.txt`` (a short text) and PNG plots.

    files = write_report(results, out_dir)   # results from hil.bench.harness.analyze

The JSON holds every figure of the text summary; plots are drawn with
matplotlib's Agg backend (no display needed).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["clean", "plot", "summary_text", "write_error_report", "write_report"]


def clean(o):
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None, private keys dropped."""
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items() if not str(k).startswith("_")}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, np.ndarray):
        return clean(o.tolist())
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return o


def _fmt_summary(d: dict | None, unit: str = "us") -> str:
    if not d or not d.get("n"):
        return "n/a"
    return (f"min {d['min']:.0f} / mean {d['mean']:.0f} / p99 {d['p99']:.0f} / max {d['max']:.0f} {unit} "
            f"(n={d['n']})")


def summary_text(res: dict) -> str:
    """A short human-readable summary of the results."""
    lines = [f"backlash-hil bench run: {'PASS' if res['pass'] else 'FAIL'} "
             f"({res['clock']}, {res['n_cycles']} cycles, {res['frames_recorded']} frames received)"]
    for c in res["checks"]:
        mark = {True: "ok  ", False: "FAIL", None: "--  "}[c["ok"]]
        lines.append(f"  [{mark}] {c['name']}: {c['detail']}")
    bt = res["bus_timing"]
    lines.append(f"  bus: {bt['cycles_seen']} cycles in {bt['duration_s']:.2f} s "
                 f"({bt['cycles_per_s']:.0f} cycles/s); load at 1 Mbit/s "
                 f"{100 * res['bus_load']['load_worst']:.1f} % (worst-case stuffing)")
    lines.append(f"  turnaround seen on the bus: {_fmt_summary(bt['turnaround_us'])}")
    pt = res.get("plant_timing")
    if pt and pt.get("clock") == "realtime":
        c = pt["counters"]
        lines.append(f"  plant (realtime): deadline misses {c['deadline_miss']} "
                     f"({100 * pt['deadline_miss_rate']:.3f} %), missing {c['missing_cmd']}, late {c['late_cmd']}")
        lines.append(f"    period jitter: {_fmt_summary(pt['period_jitter_us'])}")
        lines.append(f"    turnaround:    {_fmt_summary(pt['turnaround_us'])}")
    m = res.get("metrics")
    if m:
        lines.append(f"  drive (steady window): error rms {m['err_rms_mdeg']:.2f} mdeg, max {m['err_max_mdeg']:.2f} "
                     f"mdeg, eta_el {m['eta_el']:.3f}, thrust torques {'yes' if m['thrust_torques'] else 'no'} "
                     f"(opposition {100 * m['opp_fraction']:.1f} %), mutual peak {m['mutual_peak_pct']:.1f} %")
    sh = res["shadow"]
    lines.append(f"  shadow: {sh['checked']} commands checked, integer mismatches {sh['integer_exact_mismatches']}, "
                 f"float deviation max {sh['float_dev_words_max']:.3f} words")
    return "\n".join(lines) + "\n"


def write_report(res: dict, out_dir: str | Path, plots: bool = True) -> dict:
    """Write report.json, summary.txt and (optionally) plots.png; return {kind: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    p = out / "report.json"
    p.write_text(json.dumps(clean(res), indent=2, sort_keys=False) + "\n")
    files["json"] = p
    p = out / "summary.txt"
    p.write_text(summary_text(res))
    files["summary"] = p
    if plots:
        p = out / "plots.png"
        if plot(res, p):
            files["png"] = p
    return files


def write_error_report(exc: BaseException, params, clock: str, out_dir: str | Path) -> dict:
    """A run that ended in an error still leaves report.json (``pass`` false, ``error``) and summary.txt."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    err = f"{type(exc).__name__}: {exc}"
    doc = {"pass": False, "clock": clock, "error": err, "checks": [
        {"name": "run completed", "ok": False, "detail": err}], "params": params.to_dict()}
    files = {"json": out / "report.json", "summary": out / "summary.txt"}
    files["json"].write_text(json.dumps(clean(doc), indent=2) + "\n")
    files["summary"].write_text(f"backlash-hil bench run: FAIL (ended in an error)\n  {err}\n")
    return files


def plot(res: dict, path: Path) -> bool:
    """Guidance/load/error, gear torques, speed words vs float reference; False if nothing to plot."""
    tr = res.get("_trace")
    ser = res.get("_series")
    if tr is None or ser is None or len(ser["k"]) == 0:
        return False
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    params = tr.params
    Ts = params.controller.Ts
    wl = params.speed_word_lsb
    mdeg = 1e3 * 180.0 / math.pi
    fig, ax = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    t = tr.t
    ax[0].plot(t, np.degrees(tr.phi_c), label="phi_c (guidance)")
    ax[0].plot(t, np.degrees(tr.phi_load), "--", label="phi_load (encoder)")
    ax[0].set_ylabel("angle [deg]")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, tr.theta * mdeg, color="C3")
    ax[1].set_ylabel("theta = phi_c - phi_load [mdeg]")
    T_out = params.plant.T_rated_out
    ax[2].plot(t, 100 * tr.tau_g1 / T_out, label="gear 1")
    ax[2].plot(t, 100 * tr.tau_g2 / T_out, label="gear 2")
    ax[2].plot(t, 100 * (tr.tau_g1 + tr.tau_g2) / T_out, "k", lw=0.8, label="sum")
    ax[2].set_ylabel("gear torque [% of one motor's\nrated torque at the output]")
    ax[2].legend(loc="upper right")
    k = ser["k"]
    step = max(1, len(k) // 20000)
    tk = k[::step] * Ts
    ax[3].plot(tk, ser["w1"][::step], lw=0.8, label="board w1")
    ax[3].plot(tk, ser["w2"][::step], lw=0.8, label="board w2")
    ax[3].plot(tk, ser["r1"][::step] / wl, ":", lw=0.8, label="float ref w1")
    ax[3].plot(tk, ser["r2"][::step] / wl, ":", lw=0.8, label="float ref w2")
    ax[3].set_ylabel("speed words [LSB]")
    ax[3].set_xlabel("t [s]")
    ax[3].legend(loc="upper right")
    fig.suptitle(f"backlash-hil {res['clock']} run, compensator {params.controller.compensator}: "
                 f"{'PASS' if res['pass'] else 'FAIL'}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


_clean = clean          # the old private name (callers of other rooms: use clean)
