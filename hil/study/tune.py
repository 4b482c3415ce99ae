"""Pareto tuner: each compensator's own parameters against the drive objectives, over a robustness set.

``tune(base, schemes, out_dir)`` is what ``backlash-hil tune`` runs.  For every design of a
scheme's grid it simulates (float reference board, compiled batches of
:func:`hil.sim.loop.simulate_batch`) the default scenario and the robustness set, the
ideal drive of each, and the standstill test, and computes the objectives of
docs/metrics.md ("Tuning objectives")::

    err_max_ratio   err max / ideal's            (min)     residual_ratio  residual / ideal's   (min)
    standstill_ratio standstill p-p / ideal's    (min)     eta_el                               (max)
    opp_fraction    thrust (opposition) fraction (min)     torque_ratio    peak motor torque / ideal's (min)

per variant, at the default scenario and as the worst case over the set (max of the
minimised ones, min of eta_el).  Fronts: the designs of a scheme no other design of the
same scheme dominates, once on the default objectives and once on the worst case.
Recommendation (docs/metrics.md): the design that meets the goal at the default scenario
with the largest smallest goal margin; if none meets it, the one closest to it.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from hil.params import Params
from hil.sim import metrics as mx
from hil.sim.loop import n_steps_for, simulate_batch

__all__ = ["OBJECTIVES", "GOAL", "GRIDS", "QUICK_GRIDS", "VARIANTS", "PAPER_DESIGNS", "STANDSTILL", "designs",
           "variant", "CHUNK_METRICS", "chunk_metrics", "evaluate", "dominates", "front", "goal_margin", "meets_goal",
           "recommend", "tune", "plot_fronts"]

#: objective -> +1 minimised, -1 maximised
OBJECTIVES = {"err_max_ratio": 1, "residual_ratio": 1, "standstill_ratio": 1, "eta_el": -1,
              "opp_fraction": 1, "torque_ratio": 1}
#: the goal of issue 15 at the default scenario: objective -> (limit, "<=" | ">=" | "<")
GOAL = {"err_max_ratio": (1.05, "<="), "residual_ratio": (1.25, "<="), "standstill_ratio": (1.5, "<="),
        "eta_el": (0.84, ">="), "opp_fraction": (0.01, "<")}
#: each scheme's own parameters and the default grid (controller fields; "T" sets T1 = T2)
GRIDS = {
    "bias": {"delta_deg": (0.003, 0.004, 0.005, 0.0075, 0.01)},
    "cross": {"T": (0.05, 0.1, 0.2, 0.4, 1.0)},
    "fade": {"delta_deg": (0.003, 0.005, 0.0075, 0.01), "v_f_deg": (0.015, 0.02, 0.025, 0.03, 0.04)},
    "envfade": {"delta_deg": (0.004, 0.005, 0.006), "v_f_deg": (0.025, 0.03, 0.035), "T_f": (0.25, 0.5, 1.0)},
    "crossfade": {"delta_deg": (0.004, 0.005), "v_f_deg": (0.005,), "T": (0.15, 0.2), "r_f": (0.55, 0.6, 0.65),
                  "T_E": (20.0,)},
}
#: --quick: two designs per scheme (smoke tests)
QUICK_GRIDS = {"bias": {"delta_deg": (0.005, 0.01)}, "cross": {"T": (0.2, 1.0)},
               "fade": {"delta_deg": (0.005,), "v_f_deg": (0.02, 0.03)},
               "envfade": {"delta_deg": (0.005,), "v_f_deg": (0.03,), "T_f": (0.0, 0.5)},
               "crossfade": {"delta_deg": (0.005,), "v_f_deg": (0.005,), "T": (0.2,), "r_f": (0.6,), "T_E": (20.0,)}}
#: the robustness set: name -> (plant factors, guidance overrides as factors of the default)
VARIANTS = {
    "default": ({}, {}),
    "backlash x2": ({"backlash_deg": 2.0}, {}),
    "friction x0.5": ({"coulomb_Nm": 0.5, "viscous_load_Nms": 0.5}, {}),
    "friction x2": ({"coulomb_Nm": 2.0, "viscous_load_Nms": 2.0}, {}),
    "amplitude 0.2 deg": ({}, {"amplitude_deg": 0.2}),
    "amplitude 5 deg": ({}, {"amplitude_deg": 5.0}),
    "frequency x0.25": ({}, {"omega_rad_s": 0.25}),
    "frequency x4": ({}, {"omega_rad_s": 4.0}),
}
#: the paper's schemes as the study runs them (bias at delta*, cross at T = 0.2 s): compared with per variant
PAPER_DESIGNS = {"bias": {"compensator": "bias", "delta_deg": 0.005}, "cross": {"compensator": "cross", "T1": 0.2, "T2": 0.2}}
#: standstill test (the paper study's): step [deg], run and measuring window [s]
STANDSTILL = (0.05, 60.0, 20.0)


def designs(scheme: str, grid: dict | None = None) -> list[dict]:
    """Controller overrides of every point of a scheme's grid (cartesian product)."""
    grid = grid if grid is not None else GRIDS[scheme]
    names = list(grid)
    out = []
    for vals in itertools.product(*(grid[n] for n in names)):
        d = {"compensator": scheme}
        for n, v in zip(names, vals):
            if n == "T":
                d["T1"] = d["T2"] = float(v)
            else:
                d[n] = float(v)
        out.append(d)
    return out


def variant(base: Params, name: str) -> Params:
    """The base parameters with one robustness variant applied (plant factors, guidance values)."""
    plant_f, guid = VARIANTS[name]
    plant = {k: getattr(base.plant, k) * f for k, f in plant_f.items()}
    g = {}
    if "amplitude_deg" in guid:
        g["amplitude_deg"] = guid["amplitude_deg"]
    if "omega_rad_s" in guid:
        g["omega_rad_s"] = base.guidance.omega_rad_s * guid["omega_rad_s"]
    return base.replace(plant=plant, guidance=g)


def _metrics_batch(scen: list[Params], guidance: np.ndarray | None, tick: Callable[[int], None],
                   max_bytes: int = 160 << 20) -> list:
    """Simulate in chunks (traces are dropped after their metrics); a list of metrics dicts or standstill p-p."""
    if not scen:
        return []
    n = len(guidance) if guidance is not None else n_steps_for(scen[0])
    chunk = max(2, int(max_bytes // (n * 13 * 8)))
    out = []
    for i in range(0, len(scen), chunk):
        trs = simulate_batch(scen[i:i + chunk], guidance=guidance)
        if guidance is None:
            out += [mx.drive_metrics(tr) for tr in trs]
        else:
            out += [mx.standstill_pp_mdeg(tr, STANDSTILL[1] - STANDSTILL[2]) for tr in trs]
        tick(len(trs))
        del trs
    return out


def _objectives(m: dict, ideal: dict, ss: float, ss_ideal: float) -> dict:
    tq = max(m["torque1_peak_pct"], m["torque2_peak_pct"])
    tq0 = max(ideal["torque1_peak_pct"], ideal["torque2_peak_pct"])
    return {"err_max_ratio": m["err_max_mdeg"] / ideal["err_max_mdeg"],
            "residual_ratio": m["residual_mdeg"] / ideal["residual_mdeg"],
            "standstill_ratio": ss / ss_ideal, "eta_el": m["eta_el"], "opp_fraction": m["opp_fraction"],
            "torque_ratio": tq / tq0,
            "err_max_mdeg": m["err_max_mdeg"], "residual_mdeg": m["residual_mdeg"], "standstill_pp_mdeg": ss,
            "torque_peak_pct": tq}


#: drive metrics a Dask chunk returns (the objectives need these only)
CHUNK_METRICS = ("err_max_mdeg", "residual_mdeg", "eta_el", "opp_fraction", "torque1_peak_pct", "torque2_peak_pct")


def _standstill_guidance(base: Params) -> np.ndarray:
    step, run_s, _ = STANDSTILL
    return np.full(int(round(run_s / base.controller.Ts)), math.radians(step))


def chunk_metrics(base_toml: str, variant_name: str, ctrls_json: str, standstill: bool) -> dict:
    """One Dask chunk (module level: picklable): the designs ``ctrls_json`` on one variant, as arrays."""
    base = Params.loads(base_toml)
    scen = [variant(base, variant_name).replace(controller=c) for c in json.loads(ctrls_json)]
    if standstill:
        return {"standstill_pp_mdeg": np.array(_metrics_batch(scen, _standstill_guidance(base), lambda k: None))}
    ms = _metrics_batch(scen, None, lambda k: None)
    return {k: np.array([m[k] for m in ms]) for k in CHUNK_METRICS}


def _run(base: Params, v: str, rows: list[dict], standstill: bool, tick, scheduler, chunk_dir, chunk_size) -> list:
    """The rows on variant v, in process (batch path) or as checkpointed Dask chunks (hil.study.dask_runner)."""
    if scheduler is None:
        scen = [variant(base, v).replace(controller=c) for c in rows]
        return _metrics_batch(scen, _standstill_guidance(base) if standstill else None, tick)
    from hil.study.dask_runner import run_chunks, run_tag
    chunks = [(base.dumps(), v, json.dumps(rows[i:i + chunk_size]), standstill) for i in range(0, len(rows), chunk_size)]
    tag = run_tag("tune", base.to_dict(), v, rows, standstill, chunk_size)
    res = run_chunks(chunk_metrics, chunks, Path(chunk_dir), tag, scheduler=None if scheduler == "local" else scheduler,
                     progress=False, desc=f"tune {v}")
    tick(len(rows))
    if standstill:
        return [float(x) for r in res for x in r["standstill_pp_mdeg"]]
    return [{k: float(r[k][j]) for k in CHUNK_METRICS} for r in res for j in range(len(r[CHUNK_METRICS[0]]))]


def evaluate(base: Params, ctrls: Sequence[dict], variants: Sequence[str] | None = None,
             progress: Callable[[int, int], None] | None = None, scheduler: str | None = None,
             chunk_dir: str | Path = "tune-chunks", chunk_size: int = 8) -> list[dict]:
    """Objectives of every design (controller overrides) on every variant; one dict per design.

    Each dict: ``controller`` (the overrides), ``variants`` {name: objectives}, ``default``,
    ``worst`` (over the variants).  The ideal drive of each variant is simulated alongside.
    ``scheduler``: None runs the batch path here; ``"local"`` (an embedded LocalCluster on 127.0.0.1),
    ``"tcp://HOST:8786"`` or ``"inprocess"`` run ``chunk_size`` designs per checkpointed chunk
    (``chunk_dir``) through :func:`hil.study.dask_runner.run_chunks`; the results are the same.
    """
    ctrls = [dict(c) for c in ctrls]
    variants = tuple(VARIANTS) if variants is None else tuple(variants)
    if "default" not in variants:
        raise ValueError("tune: the robustness set must contain 'default'")
    rows = [{"compensator": "ideal"}] + ctrls
    plant_vars = [v for v in variants if VARIANTS[v][0] or v == "default"]
    total = len(rows) * (len(variants) + len(plant_vars))
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        if progress:
            progress(done[0], total)
    run = lambda v, standstill: _run(base, v, rows, standstill, tick, scheduler, chunk_dir, chunk_size)  # noqa: E731
    ss = {v: run(v, True) for v in plant_vars}          # standstill: the plant's only (guidance variants share it)
    per = {}
    for v in variants:                                  # one batch per guidance (a batch shares the guidance)
        ms = run(v, False)
        s = ss[v] if v in ss else ss["default"]
        per[v] = [_objectives(ms[i], ms[0], s[i], s[0]) for i in range(1, len(rows))]
    out = []
    for i, c in enumerate(ctrls):
        var = {v: per[v][i] for v in variants}
        worst = {k: (max if sgn > 0 else min)(var[v][k] for v in variants) for k, sgn in OBJECTIVES.items()}
        out.append({"controller": c, "variants": var, "default": var["default"], "worst": worst})
    return out


def dominates(a: dict, b: dict) -> bool:
    """a is no worse than b in every objective and better in one."""
    better = False
    for k, sgn in OBJECTIVES.items():
        da, db = sgn * a[k], sgn * b[k]
        if da > db:
            return False
        better |= da < db
    return better


def front(objs: Sequence[dict]) -> list[int]:
    """Indices of the non-dominated objective dicts."""
    return [i for i, a in enumerate(objs) if not any(dominates(b, a) for j, b in enumerate(objs) if j != i)]


def goal_margin(o: dict) -> float:
    """Smallest goal margin (>= 1 on every objective: the goal is met; > 1: with room)."""
    ms = []
    for k, (lim, op) in GOAL.items():
        x = o[k]
        if op == ">=":
            ms.append(x / lim)
        else:
            ms.append(lim / x if x > 0 else math.inf)
    return min(ms)


def meets_goal(o: dict) -> bool:
    return all((o[k] >= lim) if op == ">=" else (o[k] < lim) if op == "<" else (o[k] <= lim)
               for k, (lim, op) in GOAL.items())


def recommend(rows: Sequence[dict]) -> int:
    """Index of the recommended design: meets the goal at default, then largest goal margin at default."""
    return max(range(len(rows)), key=lambda i: (meets_goal(rows[i]["default"]), goal_margin(rows[i]["default"])))


def tune(base: Params, schemes: Sequence[str], out_dir: str | Path, grids: dict | None = None,
         progress: Callable[[int, int], None] | None = None, figure: bool = True,
         scheduler: str | None = None) -> dict:
    """Evaluate every scheme's grid; write tune.json, recommended.toml and fronts.png into ``out_dir``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grids = grids or GRIDS
    for s in schemes:
        if s not in grids:
            raise ValueError(f"tune: no parameter grid for compensator {s!r} (tunable: {', '.join(grids)})")
    ctrls = [(s, c) for s in schemes for c in designs(s, grids[s])]
    rows = evaluate(base, [c for _, c in ctrls], progress=progress, scheduler=scheduler, chunk_dir=out / "chunks")
    res = {"objectives": OBJECTIVES, "goal": {k: list(v) for k, v in GOAL.items()},
           "variants": list(rows[0]["variants"]) if rows else list(VARIANTS),
           "params": base.to_dict(), "schemes": {}}
    for s in schemes:
        rs = [r for (sc, _), r in zip(ctrls, rows) if sc == s]
        rec = recommend(rs)
        res["schemes"][s] = {
            "grid": {k: list(v) for k, v in grids[s].items()}, "designs": rs,
            "front_default": front([r["default"] for r in rs]), "front_worst": front([r["worst"] for r in rs]),
            "recommended": {"index": rec, "controller": rs[rec]["controller"],
                            "meets_goal": meets_goal(rs[rec]["default"]),
                            "goal_margin": goal_margin(rs[rec]["default"]),
                            "variants_meeting_goal": [v for v, o in rs[rec]["variants"].items() if meets_goal(o)],
                            "default": rs[rec]["default"], "worst": rs[rec]["worst"]}}
    _versus_paper(res)
    res["wall_time_s"] = time.perf_counter() - t0
    (out / "tune.json").write_text(json.dumps(res, indent=2))
    import tomli_w
    (out / "recommended.toml").write_text(
        "# recommended [controller] values per scheme (backlash-hil tune); use one table as [controller]\n"
        + tomli_w.dumps({s: v["recommended"]["controller"] for s, v in res["schemes"].items()}))
    if figure:
        plot_fronts(res, out / "fronts.png")
    return res


def _versus_paper(res: dict) -> None:
    """For each scheme's recommended design: does it dominate the paper's designs, per variant and worst case?"""
    ref = {}
    for s, d in PAPER_DESIGNS.items():
        rows = res["schemes"].get(s, {}).get("designs", [])
        ref[s] = next((r for r in rows if r["controller"] == d), None)
    for s, v in res["schemes"].items():
        rec = v["designs"][v["recommended"]["index"]]
        cmp = {}
        for p, r in ref.items():
            if r is None or s == p:
                continue
            per = {name: dominates(o, r["variants"][name]) for name, o in rec["variants"].items()}
            cmp[p] = {"controller": r["controller"], "dominates_in": [n for n, x in per.items() if x],
                      "dominates_worst_case": dominates(rec["worst"], r["worst"])}
        v["recommended"]["versus_paper"] = cmp


def plot_fronts(res: dict, path: str | Path) -> None:
    """Fronts of every scheme on one figure: eta_el and the thrust fraction against err max / ideal,
    at the default scenario (top) and the worst case over the robustness set (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(2, 2, figsize=(11, 8.5))
    colors = dict(zip(res["schemes"], plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for row, case in enumerate(("default", "worst")):
        for col, (key, label) in enumerate((("eta_el", "eta_el"), ("opp_fraction", "thrust (opposition) fraction"))):
            ax = axs[row, col]
            for s, v in res["schemes"].items():
                ds = v["designs"]
                fr = set(v[f"front_{case}"])
                x = [d[case]["err_max_ratio"] for d in ds]
                y = [d[case][key] for d in ds]
                ax.scatter([x[i] for i in range(len(ds)) if i not in fr], [y[i] for i in range(len(ds)) if i not in fr],
                           s=10, color=colors[s], alpha=0.25)
                idx = sorted(fr, key=lambda i: x[i])
                ax.plot([x[i] for i in idx], [y[i] for i in idx], "o-", ms=4, color=colors[s], label=f"{s} front")
                r = v["recommended"]["index"]
                ax.plot(x[r], y[r], "*", ms=14, color=colors[s], mec="k")
            if case == "default":
                lim = GOAL[key][0] if key in GOAL else None
                ax.axvline(GOAL["err_max_ratio"][0], color="k", ls=":", lw=1)
                if lim is not None:
                    ax.axhline(lim, color="k", ls=":", lw=1)
            ax.set_xlabel("err max / ideal's")
            ax.set_ylabel(label)
            ax.set_title(f"{case}{' (over the robustness set)' if case == 'worst' else ' scenario'}")
            ax.grid(True, alpha=0.3)
    axs[0, 0].legend(fontsize=8)
    fig.suptitle("Pareto fronts per scheme (star: recommended; dotted: the goal at the default scenario)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
