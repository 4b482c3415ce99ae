"""Beyond the paper: the new compensators (fade, envfade) at their recommended parameters, in the paper study.

``extend(base, results, out_dir)`` is called at the end of :func:`hil.study.paper.run_study`:
it simulates one scenario per new compensator (float reference, compiled batch, the
same metrics and standstill test as the paper's scenarios), appends them to
``results["scenarios"]`` with ``"compensator": "<name>"``, adds ``results["beyond"]``
(ratios against the ideal drive of the same results and the goal of issue 15), rewrites
``results.json``, appends the table "Beyond the paper" to ``summary.md`` and draws a
figure like the paper's Fig. 7 for each new scheme.

The recommended parameters come from ``backlash-hil tune --out tune-out`` (default grids and
robustness set; ``tune-out/recommended.toml``), recorded in :data:`RECOMMENDED`; docs/compensators.md
gives the run.
"""
from __future__ import annotations

import json
from pathlib import Path

from hil.params import Params
from hil.sim import metrics as mx
from hil.sim.loop import simulate_batch
from hil.study.tune import GOAL, goal_margin, meets_goal

__all__ = ["RECOMMENDED", "PAPER_ROWS", "scenario_name", "extend"]

#: recommended [controller] values of the new schemes (backlash-hil tune, default grids; docs/compensators.md)
RECOMMENDED = {
    "fade": {"compensator": "fade", "delta_deg": 0.005, "v_f_deg": 0.025},
    "envfade": {"compensator": "envfade", "delta_deg": 0.005, "v_f_deg": 0.025, "T_f": 0.25},
    "crossfade": {"compensator": "crossfade", "delta_deg": 0.005, "v_f_deg": 0.005, "T1": 0.15, "T2": 0.15,
                  "r_f": 0.55, "T_E": 20.0},
}
#: the paper's schemes the table compares with: name prefixes in results["scenarios"]
PAPER_ROWS = (("ideal", "ideal"), ("bias at delta*", "bias delta="), ("cross at T = 0.2 s", "cross T=0.2 s"))


def scenario_name(ctrl: dict) -> str:
    """e.g. 'envfade delta=0.005 deg v_f=0.03 deg T_f=0.5 s (beyond the paper)'."""
    unit = {"delta_deg": ("delta", "deg"), "v_f_deg": ("v_f", "deg"), "T_f": ("T_f", "s"), "T1": ("T1", "s"),
            "r_f": ("r_f", ""), "T_E": ("T_E", "s")}
    parts = [f"{unit[k][0]}={v:g}{' ' + unit[k][1] if unit[k][1] else ''}" for k, v in ctrl.items() if k in unit]
    return f"{ctrl['compensator']} {' '.join(parts)} (beyond the paper)"


def _describe(p: Params, name: str) -> dict:
    c = p.controller
    cf = c.compensator == "crossfade"
    return {"name": name, "compensator": c.compensator, "delta_deg": c.delta_deg,
            "T1": c.T1 if cf else 0.0, "T2": c.T2 if cf else 0.0,
            "v_f_deg": c.v_f_deg, "T_f": c.T_f if c.compensator == "envfade" else 0.0,
            "r_f": c.r_f if cf else 0.0, "T_E": c.T_E if cf else 0.0, "backlash_deg": p.plant.backlash_deg}


def _objectives(m: dict, ideal: dict) -> dict:
    tq = max(m["torque1_peak_pct"], m["torque2_peak_pct"])
    tq0 = max(ideal["torque1_peak_pct"], ideal["torque2_peak_pct"])
    return {"err_max_ratio": m["err_max_mdeg"] / ideal["err_max_mdeg"],
            "residual_ratio": m["residual_mdeg"] / ideal["residual_mdeg"],
            "standstill_ratio": m["standstill_pp_mdeg"] / ideal["standstill_pp_mdeg"],
            "eta_el": m["eta_el"], "opp_fraction": m["opp_fraction"], "torque_ratio": tq / tq0}


def _find(results: dict, prefix: str) -> dict | None:
    return next((s for s in results["scenarios"] if s["name"].startswith(prefix)), None)


def extend(base: Params, results: dict, out_dir: str | Path, figures: bool = True,
           recommended: dict | None = None) -> dict:
    """Add the new schemes to the study's results, summary and figures (see the module docstring)."""
    from hil.study.paper import standstill_pp
    out = Path(out_dir)
    rec = recommended or RECOMMENDED
    scen = [base.replace(controller=c) for c in rec.values()]
    trs = simulate_batch(scen)
    ss = standstill_pp(scen)
    ideal = _find(results, "ideal")
    rows = []
    for p, tr, s in zip(scen, trs, ss):
        d = _describe(p, scenario_name({k: v for k, v in rec[p.controller.compensator].items()}))
        d["metrics"] = mx.drive_metrics(tr)
        d["metrics"]["standstill_pp_mdeg"] = s
        results["scenarios"].append(d)
        o = _objectives(d["metrics"], ideal["metrics"])
        rows.append({"name": d["name"], "compensator": d["compensator"], "objectives": o,
                     "meets_goal": meets_goal(o), "goal_margin": goal_margin(o)})
    results["beyond"] = {"goal": {k: list(v) for k, v in GOAL.items()}, "schemes": rows}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    _append_summary(out / "summary.md", results)
    if figures:
        from hil.study.figures import drive_figure
        for p, tr in zip(scen, trs):
            c = p.controller.compensator
            drive_figure(out / f"fig07_{c}.png", tr, f"{scenario_name(rec[c])}", "the paper's Fig. 7")
    return results


def _append_summary(path: Path, results: dict) -> None:
    """The table 'Beyond the paper' (ideal, bias at delta*, cross at 0.2 s, the new schemes) and the goal check."""
    ideal = _find(results, "ideal")
    table = [(label, _find(results, pre)) for label, pre in PAPER_ROWS]
    table += [(s["name"], s) for s in results["scenarios"] if s["name"].endswith("(beyond the paper)")]
    L = ["", "## Beyond the paper", "",
         "The load-dependent bias (`fade`) and our `envfade` and `crossfade` (docs/compensators.md) at the parameters "
         "recommended by `backlash-hil tune`, beside the paper's schemes (same run, same metrics).", "",
         "| scenario | err max [mdeg] | residual [mdeg] | standstill p-p [mdeg] | eta_el | thrust (opp.) | "
         "peak motor torque [%] | err max / ideal | residual / ideal | standstill / ideal | goal |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, s in table:
        if s is None:
            continue
        m = s["metrics"]
        o = _objectives(m, ideal["metrics"])
        goal = "met" if meets_goal(o) else "missed"
        L.append(f"| {label} | {m['err_max_mdeg']:.2f} | {m['residual_mdeg']:.3f} | {m['standstill_pp_mdeg']:.3f} | "
                 f"{m['eta_el']:.1%} | {m['opp_fraction']:.2%} | "
                 f"{max(m['torque1_peak_pct'], m['torque2_peak_pct']):.1f} | {o['err_max_ratio']:.3f} | "
                 f"{o['residual_ratio']:.2f} | {o['standstill_ratio']:.2f} | {goal} |")
    g = ", ".join(f"{k} {op} {lim:g}" for k, (lim, op) in GOAL.items())
    L += ["", f"Goal (issue 15, ratios against the ideal drive above): {g}. Robustness of these designs "
              "(2x backlash, friction x0.5/x2, amplitude 0.2/5 deg, frequency x0.25/x4): `backlash-hil tune` "
              "(docs/compensators.md)."]
    with path.open("a") as f:
        f.write("\n".join(L) + "\n")
