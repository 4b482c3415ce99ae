"""``summary.md`` of the paper study: our numbers beside the paper's, claim by claim.

Each verdict is computed from the study's results with the test stated in
the table; nothing here is tuned to agree with the paper.
"""
from __future__ import annotations

import math
from pathlib import Path

from hil.study import paper as _paper

__all__ = ["fmt_number", "NOT_COMPUTABLE", "CLOSE_ERR_MAX", "ACCURACY_GAIN_SHARE", "IDLE_FACTOR", "CALIBRATION_NOTE",
           "claims", "write_summary"]



def fmt_number(x) -> str:
    """A transition time or other optional number for a sentence: 3 significant digits, or "none found"."""
    return "none found" if x is None else f"{x:.3g}"


#: verdict of a claim whose test reads a NaN or a missing number (never "reproduced")
NOT_COMPUTABLE = "not computable (NaN)"
#: "close to the ideal model": peak error within this share of the ideal drive's (as for bias, row 2)
CLOSE_ERR_MAX = 0.05
#: "an increase in accuracy": the share of the backlash's peak-error degradation (none - ideal) removed
ACCURACY_GAIN_SHARE = 0.5
#: "compensates the gap after idling": standstill p-p within this factor of the ideal drive's
#: (the bias search's no-self-oscillation factor, hil.study.paper.STANDSTILL_FACTOR)
IDLE_FACTOR = _paper.STANDSTILL_FACTOR


#: the measured outcome of `backlash-hil calibrate --samples sensitivity-out/samples.npz --rounds 20`
#: (docs/paper-study.md, "Calibration"); a fact about the model, not computed by this study
CALIBRATION_NOTE = (
    "`backlash-hil calibrate` searched the paper's unknowns within their physical bounds (docs/parameters.md) "
    "for one set meeting T* near 0.65 s, eta_el 30-40 % at T = 1 s and 80-85 % at T = 0.2 s, bias eta_el <= 40 % "
    "and the cross accuracy near ideal together: 170 sets (the Morris samples, a 40-point Latin hypercube, 20 "
    "surrogate rounds), none meets all six, at most four together. The best found (both efficiencies, the bias "
    "efficiency and the peak error) sits at a corner of the bounds: the amplifiers' speed-loop gain K_s, the "
    "current loop, the load inertia, the gear stiffness and damping at their upper bounds, twice the paper's "
    "backlash (0.034 deg) and a 0.5 deg guidance at 0.5 rad/s; it still has T* = 0.44 s and a cross residual "
    "40 x the ideal drive's. The cross residual near ideal is met by 3 sets of 170, never "
    "together with T* near 0.65 s, eta_el 30-40 % at T = 1 s or the bias efficiency: in this model the paper's "
    "accuracy claim for the cross scheme and its efficiency and transition-point numbers conflict. "
    "No set was saved as params/paper-fit.toml; the defaults are unchanged.")


def _finite(*xs) -> bool:
    """True when every x is a finite number (None, NaN and inf are not)."""
    for x in xs:
        if x is None or isinstance(x, bool):
            if x is None:
                return False
            continue
        if not math.isfinite(float(x)):
            return False
    return True


def _cross_accuracy_claims(add, ideal: dict, none: dict, c02: dict, c10: dict) -> None:
    """The three accuracy claims of the cross scheme at small T (Sec. 6), each with its stated test."""
    ei, en, ec, e1 = (m["err_max_mdeg"] for m in (ideal, none, c02, c10))
    ri, rn, rc = (m["residual_mdeg"] for m in (ideal, none, c02))
    si, sn, sc = (m["standstill_pp_mdeg"] for m in (ideal, none, c02))
    add("Cross, small T: the dynamics of the main movement is close to the ideal model",
        "Sec. 6",
        f"T = 0.2 s: max error {ec:.1f} mdeg (ideal {ei:.1f}, none {en:.1f}); residual {rc:.2f} mdeg "
        f"(ideal {ri:.2f}, none {rn:.2f})",
        abs(ec - ei) <= CLOSE_ERR_MAX * ei and rc <= _paper.RESIDUAL_FACTOR * ri,
        inputs=(ei, en, ec, ri, rc),
        note=f"Test: |err max - ideal| <= {100 * CLOSE_ERR_MAX:g} % of ideal (as for bias, row 2) and residual <= "
             f"{_paper.RESIDUAL_FACTOR:g} x ideal (the no-self-oscillation factor of the bias search). At T = 0.2 s "
             f"eta_el is {100 * c02['eta_el']:.1f} % against {100 * none['eta_el']:.1f} % with no compensation: "
             "where cross is efficient it is close to the uncompensated drive, not to the ideal one.")
    gain = (en - ec) / (en - ei) if _finite(en, ec, ei) and en != ei else float("nan")
    better = ec < e1 and ec < en
    add("Cross, small T: an increase in the accuracy of operation (the dynamic error is lower, Fig. 7a)",
        "Sec. 6, Fig. 7a",
        f"max error {ec:.1f} mdeg at T = 0.2 s vs {e1:.1f} at T = 1 s and {en:.1f} with none; "
        f"share of the backlash's degradation removed {100 * gain:.0f} %",
        (True if gain >= ACCURACY_GAIN_SHARE else "partially") if better else False,
        f"Test: err max at T = 0.2 s below both T = 1 s and none; 'reproduced' when it also removes at least "
        f"{100 * ACCURACY_GAIN_SHARE:g} % of the peak-error increase the backlash causes ((none - cross) / "
        "(none - ideal)), 'partially' when lower but by less.",
        inputs=(ei, en, ec, e1, gain))
    add("Cross: compensates for the gap caused by prolonged idling periods",
        "Sec. 6",
        f"standstill p-p at T = 0.2 s {sc:.2f} mdeg (ideal {si:.2f}, none {sn:.2f})",
        sc <= IDLE_FACTOR * si,
        f"Test: the standstill test (a {_paper.STANDSTILL_STEP_DEG:g} deg guidance step held "
        f"{_paper.STANDSTILL_RUN_S:g} s, p-p of theta over the last {_paper.STANDSTILL_WINDOW_S:g} s) gives p-p <= {IDLE_FACTOR:g} x the ideal drive's, "
        "the bias search's criterion for 'no self-oscillation'.",
        inputs=(si, sn, sc))


def _scen(results: dict, prefix: str) -> dict:
    return next(s for s in results["scenarios"] if s["name"].startswith(prefix))


class _Rows:
    """The claim rows in table order; :meth:`add` computes each row's verdict."""

    def __init__(self):
        self.rows: list[dict] = []

    def add(self, claim, paper, ours, ok, note="", inputs=()):
        """``inputs``: the numbers the test reads; a NaN or missing one makes the verdict "not computable"."""
        if not _finite(*inputs):
            verdict = NOT_COMPUTABLE
        else:
            verdict = "reproduced" if ok is True else ("not reproduced" if ok is False else ok)
        self.rows.append({"claim": claim, "paper": paper, "ours": ours, "verdict": verdict, "note": note})


def _backlash_claim(add, ideal: dict, none: dict) -> None:
    """What the backlash does to the uncompensated drive (Sec. 2)."""
    add("Backlash degrades the tracking against the ideal drive",
        "Sec. 2, Fig. 2 (qualitative)",
        f"max error {none['err_max_mdeg']:.1f} vs {ideal['err_max_mdeg']:.1f} mdeg; residual "
        f"{none['residual_mdeg']:.2f} vs {ideal['residual_mdeg']:.2f} mdeg; standstill p-p "
        f"{none['standstill_pp_mdeg']:.2f} vs {ideal['standstill_pp_mdeg']:.2f} mdeg",
        none["err_max_mdeg"] > 1.1 * ideal["err_max_mdeg"] and none["residual_mdeg"] > 1.5 * ideal["residual_mdeg"],
        inputs=(none["err_max_mdeg"], ideal["err_max_mdeg"], none["residual_mdeg"], ideal["residual_mdeg"]),
        note="RMS error is dominated by the loop's tracking lag and barely changes; the backlash shows in the "
        "peak error, the residual self-oscillation and the standstill limit cycle.")


def _bias_claims(add, ideal: dict, bias_s: dict) -> None:
    """The bias (displacement signal) scheme against the ideal drive (Fig. 6, Sec. 6)."""
    bias = bias_s["metrics"]
    add("Bias (displacement signals) restores dynamics close to the ideal drive",
        "Fig. 6a",
        f"delta = {bias_s['delta_deg']:g} deg: max error {bias['err_max_mdeg']:.1f} mdeg (ideal "
        f"{ideal['err_max_mdeg']:.1f}), residual {bias['residual_mdeg']:.2f} mdeg (ideal {ideal['residual_mdeg']:.2f})",
        abs(bias["err_max_mdeg"] - ideal["err_max_mdeg"]) <= 0.05 * ideal["err_max_mdeg"],
        inputs=(bias["err_max_mdeg"], ideal["err_max_mdeg"]))
    add("Bias: thrust torques exceed the required total torque",
        "Fig. 6b",
        f"peak mutual {bias['mutual_peak_pct']:.2f} % vs peak net load torque {bias['load_torque_peak_pct']:.2f} % "
        f"(of one motor's rated output torque); opposition {100 * bias['opp_fraction']:.0f} % of the time",
        bias["mutual_peak_pct"] > bias["load_torque_peak_pct"],
        inputs=(bias["mutual_peak_pct"], bias["load_torque_peak_pct"]))
    pk_b = max(bias["torque1_peak_pct"], bias["torque2_peak_pct"])
    pk_i = max(ideal["torque1_peak_pct"], ideal["torque2_peak_pct"])
    add("Bias: one channel develops almost twice the required torque",
        "Sec. 6, Fig. 6b",
        f"peak motor torque {pk_b:.2f} % vs ideal {pk_i:.2f} % of rated (ratio {pk_b / pk_i:.2f})",
        1.6 <= pk_b / pk_i <= 2.4, inputs=(pk_b, pk_i, pk_b / pk_i if pk_i else None),
        note="'The required torque' read as the ideal drive's peak motor torque on the same guidance; "
        "'almost twice' tested as a ratio in 1.6..2.4.")
    add("Bias: efficiency does not exceed 30 % (40 % in Sec. 6) in steady motion",
        "Fig. 6c; Sec. 6", f"eta_el = {100 * bias['eta_el']:.1f} % (eta_reg {100 * bias['eta_reg']:.1f} %)",
        bias["eta_el"] <= 0.40, inputs=(bias["eta_el"],),
        note="The bias level is the smallest on our grid without self-oscillation (docs/paper-study.md); "
        "a larger delta lowers eta_el further (see the other bias scenarios).")


def _cross_fast_claims(add, bias: dict, c02: dict) -> None:
    """The cross scheme at T = 0.2 s: thrust torques and efficiency (Fig. 7, Conclusion 3)."""
    add("Cross, T = 0.2 s: no thrust torques",
        "Fig. 7b", f"opposition fraction {100 * c02['opp_fraction']:.2f} % (threshold 1 %)",
        not c02["thrust_torques"], inputs=(c02["opp_fraction"],))
    add("Cross, T = 0.2 s: efficiency approaches 80 % (up to 85 %)",
        "Fig. 7c; Sec. 6", f"eta_el = {100 * c02['eta_el']:.1f} %", 0.75 <= c02["eta_el"] <= 0.90,
        inputs=(c02["eta_el"],))
    add("Cross, T = 0.2 s: efficiency about two times that of the bias scheme",
        "Conclusion 3", f"ratio {c02['eta_el'] / bias['eta_el']:.2f}", c02["eta_el"] >= 1.8 * bias["eta_el"],
        inputs=(c02["eta_el"], bias["eta_el"]))


def _cross_slow_claims(add, c10: dict) -> None:
    """The cross scheme at T = 1 s: thrust torques and efficiency (Fig. 8)."""
    add("Cross, T = 1.0 s: thrust torques in almost the entire range",
        "Fig. 8b", f"opposition fraction {100 * c10['opp_fraction']:.1f} % of the steady window",
        True if c10["opp_fraction"] > 0.5 else ("partially" if c10["thrust_torques"] else False),
        inputs=(c10["opp_fraction"],), note="Present, but in our model for less than the whole range when the fraction is below 50 %.")
    add("Cross, T = 1.0 s: efficiency 30-40 %",
        "Fig. 8c", f"eta_el = {100 * c10['eta_el']:.1f} %", 0.30 <= c10["eta_el"] <= 0.40, inputs=(c10["eta_el"],),
        note="Our thrust torques at T = 1 s are smaller than the paper's: the amplifiers' speed-loop gain and "
        "the friction (not given in the paper, calibrated here) set how strongly the lagged channel "
        "pushes against the other; we did not tune them to match.")


def _sweep_claims(add, s1: dict, s2: dict) -> None:
    """The sweep over T: efficiency trend and the transition point, at the default and twice the backlash."""
    eta = s1["eta_el"]
    mono = all(b <= a + 0.005 for a, b in zip(eta, eta[1:]))
    add("Efficiency does not increase with T", "Fig. 9",
        "eta_el(T) = " + ", ".join(f"{100 * e:.0f}" for e in eta) + " %", mono, inputs=tuple(eta),
        note="Non-increasing within 0.5 percentage points between neighbouring sweep points.")
    add("Transition point T* = 0.65 s", "Sec. 5, Fig. 10",
        f"T* = {fmt_number(s1['transition_T'])} s (first sweep point with thrust: {fmt_number(s1['transition_T_grid'])} s)",
        s1["transition_T"] is not None and abs(s1["transition_T"] - 0.65) <= 0.1,
        note="T* depends on the amplifiers' speed parameters (the paper says so too, Sec. 5) and on the friction; "
        "the paper gives neither, so our calibrated defaults place T* where they place it. T* is the "
        "smallest T with opposition fraction > 1 %, refined by bisection between sweep points.")
    add("Twice the backlash moves the transition point right", "Sec. 5",
        f"T* = {fmt_number(s1['transition_T'])} s -> {fmt_number(s2['transition_T'])} s",
        s1["transition_T"] is not None and (s2["transition_T"] is None or s2["transition_T"] > s1["transition_T"]))


def claims(results: dict) -> list[dict]:
    """The rows of summary.md: claim, where in the paper, our numbers, verdict, note."""
    ideal = _scen(results, "ideal")["metrics"]
    none = _scen(results, "none")["metrics"]
    bias_s = _scen(results, "bias")
    c02 = _scen(results, "cross T=0.2 s")["metrics"]
    c10 = _scen(results, "cross T=1 s")["metrics"]
    rows = _Rows()
    _backlash_claim(rows.add, ideal, none)
    _bias_claims(rows.add, ideal, bias_s)
    _cross_fast_claims(rows.add, bias_s["metrics"], c02)
    _cross_accuracy_claims(rows.add, ideal, none, c02, c10)
    _cross_slow_claims(rows.add, c10)
    _sweep_claims(rows.add, results["sweep"], results["sweep_2x_backlash"])
    return rows.rows


def write_summary(path: Path, results: dict) -> None:
    rows = claims(results)
    lines = ["# Paper study: our numbers beside the paper's", "",
             "Generated by `backlash-hil paper`; metrics are defined in docs/metrics.md, the criteria in "
             "docs/paper-study.md. Verdicts are computed from the numbers with the stated test; nothing "
             "was tuned to match the paper.", "",
             f"Wall time of the study: {results['wall_time_s']:.1f} s.", "",
             "| # | claim (paper) | where | ours | verdict |", "|---|---|---|---|---|"]
    for j, r in enumerate(rows, 1):
        lines.append(f"| {j} | {r['claim']} | {r['paper']} | {r['ours']} | {r['verdict']} |")
    lines += ["", "## Notes", ""]
    for j, r in enumerate(rows, 1):
        if r["note"]:
            lines.append(f"{j}. {r['note']}")
    lines += ["", "## Scenarios", "", "| scenario | err rms | err max | residual | standstill p-p | eta_el | "
              "eta_reg | opposition | torque1 peak | torque2 peak | mutual peak |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in results["scenarios"]:
        m = s["metrics"]
        lines.append(f"| {s['name']} | {m['err_rms_mdeg']:.2f} | {m['err_max_mdeg']:.2f} | {m['residual_mdeg']:.3f} | "
                     f"{m['standstill_pp_mdeg']:.3f} | {100 * m['eta_el']:.1f} % | {100 * m['eta_reg']:.1f} % | "
                     f"{100 * m['opp_fraction']:.1f} % | {m['torque1_peak_pct']:.2f} % | {m['torque2_peak_pct']:.2f} % | "
                     f"{m['mutual_peak_pct']:.2f} % |")
    lines += ["", "Errors in mdeg; torques in % of one motor's rated torque (motor torques k i) or rated output "
              "torque (mutual)."]
    lines += ["", "## What a calibration says about the paper's drive", "", CALIBRATION_NOTE]
    b = results["bias_search"]
    lines += ["", "## Bias search", "", f"Criterion: {b['criterion']} (ideal: residual "
              f"{b['ideal_residual_mdeg']:.3f} mdeg, standstill p-p {b['ideal_standstill_pp_mdeg']:.3f} mdeg). "
              f"Smallest delta: {b['delta_deg']} deg.", ""]
    path.write_text("\n".join(lines) + "\n")
