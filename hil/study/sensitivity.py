"""Global sensitivity of the paper's results to the quantities the paper does not give.

``backlash-hil sensitivity`` (SALib: Morris screening by default, Sobol on request) over the
unknowns :data:`UNKNOWNS`, within the bounds justified in docs/parameters.md ("The paper's
unknowns").  Each sample is one parameter set; its outputs (:data:`OUTPUTS`) come from a reduced
paper study of fixed size (:func:`sample_scenarios`), so that every sample costs the same and
the work splits into chunks of samples run on Dask (:mod:`hil.study.dask_runner`).

The reduced study of one sample (all at the sample's parameters):
- ideal drive, and its standstill test;
- cross at the T grid :data:`T_GRID` (T* = the first T whose opposition fraction exceeds
  hil.sim.metrics.THRUST_FRACTION, linearly interpolated between grid points; the paper study
  bisects instead, hil.study.paper); and the standstill test at T = 0.2 s;
- bias at :data:`DELTA_FACTORS` x backlash, each with its standstill test: delta* = the
  smallest without self-oscillation (the paper study's criterion, hil.study.paper).
The ideal drive's standstill p-p is floored at one load-encoder LSB (it can settle to 0).
Censored outputs: T* = T_GRID[-1] when no grid point has thrust torques, delta* = the largest
grid delta when none qualifies (SALib needs finite numbers; the JSON counts the censored samples).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from hil.params import Params
from hil.sim import metrics as mx
from hil.sim.loop import simulate_batch
from hil.study import paper

__all__ = ["UNKNOWNS", "OUTPUTS", "OUTPUT_UNITS", "T_GRID", "DELTA_FACTORS", "STUDY_VERSION", "check_bounds",
           "parse_bounds", "apply", "SampleRuns", "sample_scenarios", "residual_rms", "sample_metrics", "transition_T",
           "outputs", "evaluate_chunk", "problem", "draw_samples", "evaluate", "analyze", "figure", "run"]

#: the unknowns: name -> (lower, upper, unit); physical justification: docs/parameters.md
UNKNOWNS = {
    "plant.Ks_A_per_rad_s": (5.0, 100.0, "A/(rad/s)"),
    "plant.current_loop_rad_s": (100.0, 1500.0, "rad/s"),
    "plant.coulomb_Nm": (0.0, 10_000.0, "N m"),
    "plant.viscous_load_Nms": (0.0, 1.0e6, "N m s/rad"),
    "plant.J_load_kgm2": (2.0e6, 2.0e7, "kg m^2"),
    "plant.gear_resonance_hz": (1.0, 10.0, "Hz"),
    "plant.gear_damping_ratio": (0.01, 0.2, "-"),
    "guidance.amplitude_deg": (0.5, 2.0, "deg"),
    "guidance.omega_rad_s": (0.1, 0.5, "rad/s"),
    "plant.backlash_deg": (0.0085, 0.034, "deg"),
}
#: the outputs of one sample, in the order of the Y columns
OUTPUTS = ("T_star_s", "eta_el_T0.2", "eta_el_T1", "delta_star_deg", "bias_eta_el_at_delta_star",
           "cross_err_max_over_ideal", "cross_residual_over_ideal", "cross_standstill_over_ideal",
           "thrust_T1_opp_fraction")
#: cross time constants of the reduced study [s]
T_GRID = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.65, 0.8, 1.0, 1.5, 2.0)
#: bias deltas of the reduced study, as multiples of the sample's backlash
DELTA_FACTORS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)
#: SIMD-friendly group size for the per-sample batches (one lane group of the kernel)
GROUP = 16


def check_bounds(bounds: dict | None = None) -> dict:
    """Validated {name: (lo, hi)}: the defaults, overridden by ``bounds``.

    Refuses (ValueError naming them) unknown names and bounds that are not finite, not
    lo < hi, or outside the default range (the range the physical justification covers).
    """
    out = {k: (lo, hi) for k, (lo, hi, _) in UNKNOWNS.items()}
    if not bounds:
        return out
    unknown = [k for k in bounds if k not in UNKNOWNS]
    if unknown:
        raise ValueError(f"unknown parameter name(s): {', '.join(map(str, unknown))}; known: {', '.join(UNKNOWNS)}")
    bad = []
    for k, b in bounds.items():
        try:
            lo, hi = (float(b[0]), float(b[1]))
        except (TypeError, ValueError, IndexError):
            bad.append(f"{k}={b!r} (need two numbers)")
            continue
        dlo, dhi, unit = UNKNOWNS[k]
        if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
            bad.append(f"{k}=[{lo:g}, {hi:g}] (need finite lo < hi)")
        elif lo < dlo or hi > dhi:
            bad.append(f"{k}=[{lo:g}, {hi:g}] (outside the justified range [{dlo:g}, {dhi:g}] {unit})")
        else:
            out[k] = (lo, hi)
    if bad:
        raise ValueError("invalid bounds: " + "; ".join(bad))
    return out


def parse_bounds(items: list[str] | None) -> dict:
    """``["plant.coulomb_Nm=0:5000", ...]`` -> {name: (lo, hi)} (checked by :func:`check_bounds`)."""
    out = {}
    for it in items or []:
        name, sep, rng = it.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise ValueError(f"invalid bounds {it!r}: write NAME=LO:HI, e.g. plant.coulomb_Nm=0:5000")
        try:
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise ValueError(f"invalid bounds {it!r}: LO and HI must be numbers") from None
    return out


def apply(base: Params, names, x) -> Params:
    """``base`` with the unknowns ``names`` set to the values ``x`` (one sample)."""
    sec: dict = {}
    for name, v in zip(names, x):
        s, f = name.split(".")
        sec.setdefault(s, {})[f] = float(v)
    return base.replace(**sec)


@dataclass
class SampleRuns:
    """The reduced study's scenarios of one sample (see the module docstring)."""
    drive: list      # [ideal, cross at T_GRID..., bias at DELTA_FACTORS...]
    still: list      # [ideal, cross T=0.2, bias at DELTA_FACTORS...]


def sample_scenarios(p: Params) -> SampleRuns:
    b = p.plant.backlash_deg
    ideal = paper.scenario(p, "ideal")
    cross = [paper.scenario(p, "cross", T=T) for T in T_GRID]
    bias = [paper.scenario(p, "bias", delta_deg=f * b) for f in DELTA_FACTORS]
    return SampleRuns(drive=[ideal] + cross + bias, still=[ideal, cross[T_GRID.index(0.2)]] + bias)


@njit(cache=True)
def residual_rms(theta, t, omega, harmonics):
    """RMS of theta minus its least-squares fit by 1, sin(j w t), cos(j w t), j = 1..harmonics.

    hil.sim.metrics.residual's definition, solved by the normal equations in compiled,
    single-threaded code: the same number on every machine and worker (LAPACK's threaded
    lstsq need not be), within 1e-9 relative of metrics.residual (tests/study/test_sensitivity.py).
    """
    m = 1 + 2 * harmonics
    n = theta.shape[0]
    G = np.zeros((m, m))
    r = np.zeros(m)
    a = np.empty(m)
    for k in range(n):
        a[0] = 1.0
        for j in range(1, harmonics + 1):
            a[2 * j - 1] = math.sin(j * omega * t[k])
            a[2 * j] = math.cos(j * omega * t[k])
        for i in range(m):
            r[i] += a[i] * theta[k]
            for j in range(m):
                G[i, j] += a[i] * a[j]
    c = np.linalg.solve(G, r)
    acc = 0.0
    for k in range(n):
        f = c[0]
        for j in range(1, harmonics + 1):
            f += c[2 * j - 1] * math.sin(j * omega * t[k]) + c[2 * j] * math.cos(j * omega * t[k])
        acc += (theta[k] - f) ** 2
    return math.sqrt(acc / n)


def sample_metrics(tr) -> dict:
    """The metrics the reduced study reads, as hil.sim.metrics.drive_metrics defines them
    (err_max_mdeg, residual_mdeg, eta_el, opp_fraction); the residual by :func:`residual_rms`."""
    pp = tr.params.plant
    w = mx.steady_window(tr)
    th = tr.theta[w]
    tg1, tg2 = tr.tau_g1[w], tr.tau_g2[w]
    p_load = (tg1 + tg2) * tr.w_load[w]
    spent = np.sum(np.abs(tr.u1[w] * tr.i1[w]) + np.abs(tr.u2[w] * tr.i2[w]))
    thr = mx.OPP_THRESHOLD * pp.T_rated_out
    opp = (np.abs(tg1) > thr) & (np.abs(tg2) > thr) & (np.sign(tg1) != np.sign(tg2))
    mdeg = 1e3 * 180.0 / math.pi
    res = residual_rms(np.ascontiguousarray(th), np.ascontiguousarray(tr.t[w]), tr.params.guidance.omega_rad_s,
                       mx.RESIDUAL_HARMONICS)
    return {"err_max_mdeg": float(np.max(np.abs(th)) * mdeg), "residual_mdeg": res * mdeg,
            "eta_el": float(np.sum(np.abs(p_load)) / spent) if spent > 0 else float("nan"),
            "opp_fraction": float(np.mean(opp))}


def _metrics(scs: list, guidance=None) -> list[dict]:
    out = []
    for g0 in range(0, len(scs), GROUP):
        trs = simulate_batch(scs[g0:g0 + GROUP], guidance=guidance, threads=1)
        if guidance is None:
            out += [sample_metrics(t) for t in trs]
        else:
            out += [{"standstill_pp_mdeg": mx.standstill_pp_mdeg(t, paper.STANDSTILL_RUN_S - paper.STANDSTILL_WINDOW_S)}
                    for t in trs]
        del trs
    return out


def transition_T(opp: list[float]) -> float:
    """First T of T_GRID with opposition fraction > THRUST_FRACTION, interpolated; T_GRID[-1] if none."""
    thr = mx.THRUST_FRACTION
    for j, o in enumerate(opp):
        if o > thr:
            if j == 0:
                return T_GRID[0]
            o0 = opp[j - 1]
            return T_GRID[j - 1] + (thr - o0) / (o - o0) * (T_GRID[j] - T_GRID[j - 1])
    return T_GRID[-1]


def outputs(p: Params, drive: list[dict], still: list[dict]) -> np.ndarray:
    """The OUTPUTS of one sample from its reduced study's metrics."""
    nT = len(T_GRID)
    ideal, cross, bias = drive[0], drive[1:1 + nT], drive[1 + nT:]
    s_c02, s_bias = still[1]["standstill_pp_mdeg"], still[2:]
    # the ideal's p-p can be 0 (it settles between two counts): floor it at one encoder LSB
    lsb_mdeg = math.degrees(p.interface.load_lsb_rad) * 1e3
    s_ideal = max(still[0]["standstill_pp_mdeg"], lsb_mdeg)
    ok = [(m["residual_mdeg"] <= paper.RESIDUAL_FACTOR * ideal["residual_mdeg"]) and
          (s["standstill_pp_mdeg"] <= paper.STANDSTILL_FACTOR * s_ideal) for m, s in zip(bias, s_bias)]
    j = next((i for i, v in enumerate(ok) if v), len(ok) - 1)
    c02, c1 = cross[T_GRID.index(0.2)], cross[T_GRID.index(1.0)]
    y = [transition_T([m["opp_fraction"] for m in cross]), c02["eta_el"], c1["eta_el"],
         DELTA_FACTORS[j] * p.plant.backlash_deg, bias[j]["eta_el"],
         c02["err_max_mdeg"] / ideal["err_max_mdeg"], c02["residual_mdeg"] / ideal["residual_mdeg"],
         s_c02 / s_ideal, c1["opp_fraction"]]
    return np.array(y, dtype=float)


def evaluate_chunk(base_dict: dict, names: list[str], X: np.ndarray) -> dict:
    """Worker side: the OUTPUTS of each row of X (one sample per row); {"Y": (n, len(OUTPUTS))}.

    Samples sharing a guidance share batches (the kernel runs 16 scenarios side by side);
    the result of a sample does not depend on its neighbours.
    """
    base = Params.from_dict(base_dict)
    ps = [apply(base, names, x) for x in np.atleast_2d(X)]
    runs = [sample_scenarios(p) for p in ps]
    by_g: dict = {}
    for i, p in enumerate(ps):
        by_g.setdefault(p.guidance, []).append(i)
    drive: dict = {}
    still: dict = {}
    for g, idx in by_g.items():
        flat = [s for i in idx for s in runs[i].drive]
        ms = _metrics(flat)
        flat_s = [s for i in idx for s in runs[i].still]
        ss = _metrics(flat_s, guidance=paper.standstill_guidance(flat_s[0]))
        nd, ns = len(runs[idx[0]].drive), len(runs[idx[0]].still)
        for k, i in enumerate(idx):
            drive[i], still[i] = ms[k * nd:(k + 1) * nd], ss[k * ns:(k + 1) * ns]
    Y = np.stack([outputs(ps[i], drive[i], still[i]) for i in range(len(ps))])
    return {"Y": Y}


#: unit of each output (figure axes, JSON)
OUTPUT_UNITS = {"T_star_s": "s", "eta_el_T0.2": "-", "eta_el_T1": "-", "delta_star_deg": "deg",
                "bias_eta_el_at_delta_star": "-", "cross_err_max_over_ideal": "-",
                "cross_residual_over_ideal": "-", "cross_standstill_over_ideal": "-", "thrust_T1_opp_fraction": "-"}
#: version of the reduced study: part of every checkpoint tag (change it when the study changes)
STUDY_VERSION = "reduced-study-1"


def problem(bounds: dict) -> dict:
    names = list(bounds)
    return {"num_vars": len(names), "names": names, "bounds": [list(bounds[n]) for n in names]}


def draw_samples(prob: dict, method: str, n: int, levels: int, seed: int) -> np.ndarray:
    """SALib samples: Morris trajectories (n trajectories, ``levels`` levels) or Saltelli/Sobol (n base)."""
    if method == "morris":
        from SALib.sample import morris as ms
        return ms.sample(prob, N=n, num_levels=levels, seed=seed)
    if method == "sobol":
        from SALib.sample import sobol as ss
        return ss.sample(prob, N=n, calc_second_order=False, seed=seed)
    raise ValueError(f"unknown method {method!r}; use morris or sobol")


def evaluate(base: Params, names: list[str], X: np.ndarray, out_dir, chunk_size: int = 4,
             scheduler: str | None = None, n_workers: int | None = None, progress: bool = True,
             desc: str = "samples", client=None) -> np.ndarray:
    """Y (len(X), len(OUTPUTS)) for the samples X, in chunks of ``chunk_size`` samples on Dask.

    Checkpointed under out_dir/chunks/<tag> (tag: study version, base parameters, names, X and
    chunk size), so a rerun of the same call recomputes only missing chunks.  ``client``: an
    open distributed.Client to use instead of starting one from ``scheduler``.
    """
    from pathlib import Path
    from hil.study.dask_runner import run_chunks, run_tag
    if chunk_size < 1:
        raise ValueError(f"chunk size must be >= 1, got {chunk_size}")
    X = np.asarray(X, dtype=float)
    bd = base.to_dict()
    tag = run_tag(STUDY_VERSION, bd, list(names), X, chunk_size)
    chunks = [(bd, list(names), X[a:a + chunk_size]) for a in range(0, len(X), chunk_size)]
    res = run_chunks(evaluate_chunk, chunks, Path(out_dir) / "chunks", tag, scheduler=scheduler,
                     client=client, n_workers=n_workers, progress=progress, desc=desc)
    return np.concatenate([r["Y"] for r in res]) if res else np.empty((0, len(OUTPUTS)))


def analyze(prob: dict, method: str, X: np.ndarray, Y: np.ndarray, levels: int, seed: int) -> dict:
    """Indices per output: Morris mu, mu*, sigma (+ conf) or Sobol S1, ST (+ conf), per input."""
    out = {}
    for j, name in enumerate(OUTPUTS):
        y = Y[:, j]
        if method == "morris":
            from SALib.analyze import morris as ma
            si = ma.analyze(prob, X, y, num_levels=levels, seed=seed)
            keys = ("mu", "mu_star", "sigma", "mu_star_conf")
        else:
            from SALib.analyze import sobol as sa
            si = sa.analyze(prob, y, calc_second_order=False, seed=seed)
            keys = ("S1", "S1_conf", "ST", "ST_conf")
        out[name] = {k: {n: float(v) for n, v in zip(prob["names"], si[k])} for k in keys}
    return out


def figure(path, method: str, indices: dict) -> None:
    """mu*-sigma per output (Morris) or bars of the total indices ST (Sobol)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(3, 3, figsize=(15, 13))
    for ax, name in zip(axs.flat, OUTPUTS):
        ix, u = indices[name], OUTPUT_UNITS[name]
        names = list(next(iter(ix.values())))
        short = [n.split(".")[1] for n in names]
        if method == "morris":
            xs, ys = [ix["mu_star"][n] for n in names], [ix["sigma"][n] for n in names]
            ax.scatter(xs, ys)
            for x, y, s in zip(xs, ys, short):
                ax.annotate(s, (x, y), fontsize=7)
            ax.set_xlabel(f"mu* [{u}]")
            ax.set_ylabel(f"sigma [{u}]")
        else:
            ax.barh(short, [ix["ST"][n] for n in names], xerr=[ix["ST_conf"][n] for n in names])
            ax.set_xlabel("total Sobol index ST [-]")
            ax.set_ylabel("unknown [-]")
            ax.tick_params(axis="y", labelsize=7)
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Which unknown sets which result: {'Morris screening' if method == 'morris' else 'Sobol'} "
                 "over the paper's unknowns (bounds: docs/parameters.md)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(base: Params, out_dir, method: str = "morris", n: int | None = None, levels: int = 4, seed: int = 1,
        bounds: dict | None = None, chunk_size: int = 4, scheduler: str | None = None,
        n_workers: int | None = None, progress: bool = True) -> dict:
    """The whole analysis: samples, evaluation on Dask, indices (sensitivity.json), figure, samples.npz."""
    import json
    import time
    from pathlib import Path
    from hil.study.dask_runner import save_atomic
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    b = check_bounds(bounds)
    prob = problem(b)
    n = n or (10 if method == "morris" else 64)
    X = draw_samples(prob, method, n, levels, seed)
    t0 = time.perf_counter()
    Y = evaluate(base, prob["names"], X, out, chunk_size, scheduler, n_workers, progress)
    wall = time.perf_counter() - t0
    save_atomic(out / "samples.npz", {"X": X, "Y": Y, "names": np.array(prob["names"]), "outputs": np.array(OUTPUTS)})
    ind = analyze(prob, method, X, Y, levels, seed)
    censored = {"T_star_s": int(np.sum(Y[:, 0] >= T_GRID[-1])),
                "delta_star_deg": int(np.sum(np.isclose(Y[:, 3], DELTA_FACTORS[-1] * X[:, prob["names"].index(
                    "plant.backlash_deg")]))) if "plant.backlash_deg" in prob["names"] else None}
    res = {"method": method, "n": n, "levels": levels, "seed": seed, "samples": len(X), "bounds": b,
           "units": {k: UNKNOWNS[k][2] for k in b}, "outputs": list(OUTPUTS), "output_units": OUTPUT_UNITS,
           "censored": censored, "wall_time_s": wall, "indices": ind}
    (out / "sensitivity.json").write_text(json.dumps(res, indent=2))
    figure(out / "sensitivity.png", method, ind)
    return res
