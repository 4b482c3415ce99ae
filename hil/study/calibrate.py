"""Can any physical drive reproduce the paper?  One parameter set for all its numbers at once.

``backlash-hil calibrate`` searches the unknowns' bounds (hil.study.sensitivity.UNKNOWNS,
justified in docs/parameters.md) for a set meeting every :data:`CLAIMS` target together.
The model of one set is the sensitivity analysis' reduced study (its OUTPUTS), run on Dask
in checkpointed chunks.

Methods:
- ``surrogate`` (default): a design of samples (the sensitivity run's samples.npz when given,
  plus a Latin hypercube), one RBF surrogate per claim residual (capped at CAP) on the normalised inputs, scipy's
  differential_evolution on the surrogate, the optimum checked with the true model and added
  to the design; ``rounds`` times.
- ``de``: differential_evolution on the true model, each generation's population evaluated
  as chunks on Dask (``popsize`` x unknowns x (``maxiter`` + 1) reduced studies: slow).

The objective is the sum over claims of (distance outside the target interval / scale)^2:
0 when every claim is met.  The reported best set is the one meeting the most claims, then with
the smallest objective with each residual capped at CAP scales.  Conflicts: over every true evaluation made, two claims conflict
when each is met by some set and no set meets both.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil.params import Params
from hil.study import sensitivity as sens

#: claim -> (output name, low, high, scale): met when low <= output <= high
CLAIMS = {
    "T* near 0.65 s (Sec. 5)": ("T_star_s", 0.55, 0.75, 0.1),
    "eta_el 30-40 % at T = 1 s (Fig. 8c)": ("eta_el_T1", 0.30, 0.40, 0.05),
    "eta_el 80-85 % at T = 0.2 s (Fig. 7c, Sec. 6)": ("eta_el_T0.2", 0.80, 0.85, 0.025),
    "bias eta_el at most 40 % (Sec. 6)": ("bias_eta_el_at_delta_star", 0.0, 0.40, 0.05),
    "cross peak error within 5 % of ideal (Sec. 6)": ("cross_err_max_over_ideal", 0.0, 1.05, 0.05),
    "cross residual within 1.05 x ideal (Sec. 6)": ("cross_residual_over_ideal", 0.0, 1.05, 0.05),
}


#: the surrogate's cap on a claim's residual [scales]
CAP = 10.0


def residuals(Y: np.ndarray) -> np.ndarray:
    """Per-claim residuals (n, len(CLAIMS)) of outputs Y (n, len(OUTPUTS)); NaN counts as 10 scales off."""
    Y = np.atleast_2d(Y)
    out = np.empty((len(Y), len(CLAIMS)))
    for j, (name, lo, hi, sc) in enumerate(CLAIMS.values()):
        y = Y[:, sens.OUTPUTS.index(name)]
        d = np.maximum(lo - y, 0.0) + np.maximum(y - hi, 0.0)
        out[:, j] = np.where(np.isfinite(y), d / sc, 10.0)
    return out


def objective(Y: np.ndarray) -> np.ndarray:
    return np.sum(residuals(Y) ** 2, axis=1)


def conflicts(Y: np.ndarray) -> list[dict]:
    """Pairs of claims each met by some evaluated set but never together."""
    met = residuals(Y) == 0.0
    names = list(CLAIMS)
    out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            na, nb, nab = int(met[:, a].sum()), int(met[:, b].sum()), int((met[:, a] & met[:, b]).sum())
            if na and nb and not nab:
                out.append({"claims": [names[a], names[b]], "met_alone": [na, nb], "met_together": 0})
    return out


class UnitScale:
    """Inputs to [0, 1]: log scale for ranges over a decade with a positive lower bound."""

    def __init__(self, bounds: dict):
        self.names = list(bounds)
        self.lo = np.array([bounds[n][0] for n in self.names])
        self.hi = np.array([bounds[n][1] for n in self.names])
        self.log = (self.lo > 0) & (self.hi / np.where(self.lo > 0, self.lo, 1.0) >= 10.0)

    def to_unit(self, X):
        X = np.atleast_2d(X).astype(float)
        a = np.where(self.log, np.log(np.maximum(X, 1e-300)), X)
        lo = np.where(self.log, np.log(np.where(self.log, self.lo, 1.0)), self.lo)
        hi = np.where(self.log, np.log(np.where(self.log, self.hi, 1.0)), self.hi)
        return (a - lo) / (hi - lo)

    def from_unit(self, U):
        U = np.atleast_2d(U)
        lo = np.where(self.log, np.log(np.where(self.log, self.lo, 1.0)), self.lo)
        hi = np.where(self.log, np.log(np.where(self.log, self.hi, 1.0)), self.hi)
        a = lo + U * (hi - lo)
        with np.errstate(over="ignore"):       # exp of the linear columns is computed, then discarded
            return np.clip(np.where(self.log, np.exp(np.where(self.log, a, 0.0)), a), self.lo, self.hi)


def _surrogate_round(sc: UnitScale, X: np.ndarray, Y: np.ndarray, seed: int) -> np.ndarray:
    """The surrogate's minimiser (one new sample)."""
    from scipy.interpolate import RBFInterpolator
    from scipy.optimize import differential_evolution
    U = sc.to_unit(X)
    ok = np.all(np.isfinite(Y), axis=1)
    if ok.sum() < len(sc.names) + 1:          # too few points for the RBF's linear tail: sample at random
        return sc.from_unit(np.random.default_rng(seed).random(len(sc.names)))
    # the surrogate models the per-claim residuals, capped at CAP scales: the raw outputs are
    # heavy-tailed (accuracy ratios up to 10^3-10^4), which an RBF cannot follow
    R = np.minimum(residuals(Y[ok]), CAP)
    rbf = RBFInterpolator(U[ok], R, kernel="thin_plate_spline", smoothing=1e-3)
    res = differential_evolution(lambda u: float(np.sum(np.maximum(rbf(u[None, :])[0], 0.0) ** 2)),
                                 [(0.0, 1.0)] * len(sc.names), seed=seed, tol=1e-8, maxiter=300, polish=True)
    return sc.from_unit(res.x)


def run(base: Params, out_dir, method: str = "surrogate", bounds: dict | None = None, design: int = 40,
        rounds: int = 6, samples_npz: str | None = None, popsize: int = 5, maxiter: int = 4, seed: int = 1,
        chunk_size: int = 4, scheduler: str | None = None, n_workers: int | None = None,
        progress: bool = True, fit_path: str | Path | None = "params/paper-fit.toml") -> dict:
    """Search; write calibration.json (best set, outputs, residual per claim, conflicts) and, when
    every claim is met, ``fit_path`` (TOML of the found parameters)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    b = sens.check_bounds(bounds)
    sc = UnitScale(b)
    names = sc.names
    if method not in ("surrogate", "de"):
        raise ValueError(f"unknown method {method!r}; use surrogate or de")

    from hil.study.dask_runner import INPROCESS, Cluster
    with Cluster(scheduler, n_workers) as client:
        X, Y = _search(base, out, sc, method, design, rounds, samples_npz, popsize, maxiter, seed,
                       lambda X, desc: sens.evaluate(base, names, X, out, chunk_size, INPROCESS if client is None
                                                     else None, n_workers, progress, desc, client=client))
    return _report(out, base, names, X, Y, method, fit_path)


def _search(base, out, sc, method, design, rounds, samples_npz, popsize, maxiter, seed, ev):
    """The search itself (see the module docstring); ``ev(X, desc)`` evaluates samples. Returns (X, Y)."""
    from scipy.stats import qmc
    names = sc.names
    Xs, Ys = [], []
    if samples_npz:
        with np.load(samples_npz) as z:
            if list(z["names"]) != names:
                raise ValueError(f"{samples_npz}: its unknowns {list(z['names'])} differ from {names}")
            Xs.append(z["X"])
            Ys.append(z["Y"])
    if method == "surrogate":
        if design > 0:
            Xd = sc.from_unit(qmc.LatinHypercube(d=len(names), seed=seed).random(design))
            Xs.append(Xd)
            Ys.append(ev(Xd, "design"))
        for r in range(rounds):
            x = _surrogate_round(sc, np.concatenate(Xs), np.concatenate(Ys), seed + r)
            Xs.append(x)
            Ys.append(ev(x, f"round {r + 1}"))
    else:
        from scipy.optimize import differential_evolution

        def batch_map(func, pop):
            Xp = sc.from_unit(np.array(list(pop)))
            Yp = ev(Xp, "generation")
            Xs.append(Xp)
            Ys.append(Yp)
            return list(objective(Yp))
        differential_evolution(lambda u: 0.0, [(0.0, 1.0)] * len(names), popsize=popsize, maxiter=maxiter,
                               seed=seed, workers=batch_map, updating="deferred", polish=False, tol=0.0)
    return np.concatenate(Xs), np.concatenate(Ys)


def _report(out: Path, base: Params, names, X, Y, method, fit_path) -> dict:
    obj = objective(Y)
    met = np.sum(residuals(Y) == 0.0, axis=1)
    capped = np.sum(np.minimum(residuals(Y), CAP) ** 2, axis=1)
    i = int(np.lexsort((capped, -met))[0])       # the most claims met, then the smallest capped objective
    R = residuals(Y[i:i + 1])[0]
    found = bool(obj[i] == 0.0)
    best = {n: float(v) for n, v in zip(names, X[i])}
    res = {"method": method, "evaluated": len(X), "found": found, "objective": float(obj[i]),
           "claims_met": int(met[i]), "most_claims_met_together": int(met.max()),
           "best": best, "outputs": {o: float(v) for o, v in zip(sens.OUTPUTS, Y[i])},
           "claims": {c: {"output": t[0], "target": [t[1], t[2]], "value": float(Y[i, sens.OUTPUTS.index(t[0])]),
                          "residual": float(r), "met": bool(r == 0.0)} for (c, t), r in zip(CLAIMS.items(), R)},
           "met_by_any": {c: int(n) for c, n in zip(CLAIMS, (residuals(Y) == 0.0).sum(axis=0))},
           "conflicts": conflicts(Y)}
    (out / "calibration.json").write_text(json.dumps(res, indent=2))
    p = sens.apply(base, names, X[i])
    (out / "best.toml").write_text(p.dumps())
    if found and fit_path:
        Path(fit_path).parent.mkdir(parents=True, exist_ok=True)
        Path(fit_path).write_text("# backlash-hil calibrate: a set meeting every paper claim of "
                                  "hil.study.calibrate.CLAIMS (calibration.json)\n" + p.dumps())
        res["fit_path"] = str(fit_path)
    return res


def fmt_table(res: dict) -> str:
    lines = ["| claim | target | best set | residual | met |", "|---|---|---|---|---|"]
    for c, d in res["claims"].items():
        lines.append(f"| {c} | {d['target'][0]:g}..{d['target'][1]:g} | {d['value']:.3g} | {d['residual']:.3g} | "
                     f"{'yes' if d['met'] else 'no'} |")
    return "\n".join(lines)


__all__ = ["CLAIMS", "UnitScale", "residuals", "objective", "conflicts", "run", "fmt_table"]
