"""The paper's study, reproduced: scenarios, T sweeps, the bias search, figures and a summary.

``run_study(params, out_dir)`` is what ``backlash-hil paper`` runs.  Everything
is simulated with the float reference board in compiled batches
(:func:`hil.sim.loop.simulate_batch`).  Definitions of the metrics: docs/metrics.md;
the criteria used here (no self-oscillation, transition point): docs/paper-study.md.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hil.sim import metrics as mx
from hil.params import Params
from hil.sim.loop import Trace, simulate_batch
from hil.study import beyond

__all__ = ["CROSS_T", "SWEEP_T", "BIAS_GRID_DEG", "BIAS_MULTIPLES", "STANDSTILL_STEP_DEG", "STANDSTILL_RUN_S",
           "STANDSTILL_WINDOW_S", "RESIDUAL_FACTOR", "STANDSTILL_FACTOR", "TRANSITION_REFINE", "scenario", "describe",
           "standstill_guidance", "standstill_pp", "drive_metrics", "find_bias_delta", "run_study"]

#: cross-scheme time constants of the named scenarios [s] (paper: 0.2 and 1.0 s, Figs 7 and 8)
CROSS_T = (0.2, 0.4, 0.65, 1.0, 2.0)
#: the T sweep [s]: 0 .. 2 s in 0.1 s steps, plus the paper's transition point 0.65 s
SWEEP_T = tuple(sorted({round(0.1 * j, 10) for j in range(21)} | {0.65}))
#: bias search grid [deg]
BIAS_GRID_DEG = tuple(round(0.001 * j, 6) for j in range(1, 31))
#: bias: the two larger deltas, as multiples of the smallest one without self-oscillation
BIAS_MULTIPLES = (2.0, 4.0)
#: standstill test: guidance step [deg], run length and measuring window [s]
STANDSTILL_STEP_DEG = 0.05
STANDSTILL_RUN_S = 60.0
STANDSTILL_WINDOW_S = 20.0
#: "no self-oscillation": residual and standstill p-p within these factors of the ideal drive's
RESIDUAL_FACTOR = 1.05
STANDSTILL_FACTOR = 1.5
#: bisection steps refining the transition point between two sweep points
TRANSITION_REFINE = 4


def scenario(base: Params, compensator: str, *, delta_deg: float | None = None,
             T: float | None = None, backlash_factor: float = 1.0) -> Params:
    ctrl: dict = {"compensator": compensator}
    if delta_deg is not None:
        ctrl["delta_deg"] = delta_deg
    if T is not None:
        ctrl["T1"] = T
        ctrl["T2"] = T
    plant = {"backlash_deg": base.plant.backlash_deg * backlash_factor}
    return base.replace(controller=ctrl, plant=plant)


def describe(p: Params, name: str) -> dict:
    c = p.controller
    return {"name": name, "compensator": c.compensator,
            "delta_deg": c.delta_deg if c.compensator == "bias" else 0.0,
            "T1": c.T1 if c.compensator == "cross" else 0.0,
            "T2": c.T2 if c.compensator == "cross" else 0.0,
            "backlash_deg": 0.0 if c.compensator == "ideal" else p.plant.backlash_deg}


def standstill_guidance(p: Params) -> np.ndarray:
    n = int(round(STANDSTILL_RUN_S / p.controller.Ts))
    return np.full(n, math.radians(STANDSTILL_STEP_DEG))


def standstill_pp(batch: list[Params], kernel: str = "vec", client=None) -> list[float]:
    """Standstill test of each scenario: p-p of theta [mdeg] over the last window after a small step.

    ``client``: a distributed.Client; the scenarios then run on its workers in chunks.
    """
    if not batch:
        return []
    if client is not None:
        return [r for part in _remote(client, _standstill_chunk, batch, kernel) for r in part]
    g = standstill_guidance(batch[0])
    trs = simulate_batch(batch, guidance=g, kernel=kernel)
    return [mx.standstill_pp_mdeg(tr, STANDSTILL_RUN_S - STANDSTILL_WINDOW_S) for tr in trs]


#: at most this many scenarios per unit of work on Dask (two lane groups of the batch kernel);
#: fewer when that leaves a worker idle (whole lane groups of 16, spread over the workers)
DASK_CHUNK = 32


def _worker_kernel(kernel: str) -> str:
    """On a worker: register a reading's kernel there too (registrations are per process)."""
    if kernel.startswith("reading-"):
        from hil.study import readings
        return readings.kernel(kernel[len("reading-"):])
    return kernel


def drive_metrics(trs: list[Trace]) -> list[dict]:
    """hil.sim.metrics.drive_metrics of each trace with BLAS on one thread.

    The residual's least-squares fit (LAPACK) differs in the last bit between 1 and 2 BLAS threads
    (1.5920987939899738 vs ...736 mdeg, the default none scenario); Dask workers run BLAS on one
    thread, so the study does too, wherever it runs: the same numbers in-process and on any cluster.
    """
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, user_api="blas"):
        return [mx.drive_metrics(t) for t in trs]


def _metrics_chunk(scenarios: list[Params], kernel: str, keep: bool) -> tuple[list[dict], list | None]:
    """Worker side: drive metrics of a chunk (and its traces when ``keep``)."""
    trs = simulate_batch(scenarios, kernel=_worker_kernel(kernel), threads=1)
    return drive_metrics(trs), (trs if keep else None)


def _standstill_chunk(scenarios: list[Params], kernel: str) -> list[float]:
    return standstill_pp(scenarios, _worker_kernel(kernel))


def _remote(client, fn, scenarios: list[Params], kernel: str, *args, on_done=None) -> list:
    """fn(chunk, kernel, *args) for chunks of DASK_CHUNK scenarios on ``client``, results in order."""
    from dask.distributed import as_completed
    from virtual_plant.model import LANES
    nw = max(1, len(client.scheduler_info().get("workers", {})))
    size = min(DASK_CHUNK, max(LANES, LANES * -(-len(scenarios) // (nw * LANES))))   # every worker gets work
    chunks = [scenarios[a:a + size] for a in range(0, len(scenarios), size)]
    futs = [client.submit(fn, c, kernel, *args, pure=False) for c in chunks]
    idx = {f.key: j for j, f in enumerate(futs)}
    out = [None] * len(futs)
    for f in as_completed(futs):
        out[idx[f.key]] = f.result()
        if on_done:
            on_done(len(chunks[idx[f.key]]))
    return out


@dataclass
class Progress:
    """Counts simulated scenarios across the study's batches and reports them."""
    total: int
    report: Callable[[int, int], None] | None = None
    done: int = 0
    kernel: str = "vec"             # hil.sim.loop.KERNELS name (a Fig. 5 reading: hil.study.readings)
    client: object = None           # a distributed.Client: batches run on its workers (metrics come back)

    def batch(self, scenarios: list[Params], **kw) -> list[Trace]:
        base = self.done

        def cb(k: int) -> None:
            if self.report:
                self.report(base + k, self.total)
        trs = simulate_batch(scenarios, progress=cb, kernel=self.kernel, **kw)
        self.done = base + len(scenarios)
        return trs

    def metrics(self, scenarios: list[Params], keep_traces: bool = False) -> tuple[list[dict], list | None]:
        """Drive metrics of each scenario (and the traces when ``keep_traces``), here or on the cluster."""
        if self.client is None:
            trs = self.batch(scenarios)
            return drive_metrics(trs), (trs if keep_traces else None)

        def done(k: int) -> None:
            self.done += k
            if self.report:
                self.report(self.done, self.total)
        parts = _remote(self.client, _metrics_chunk, scenarios, self.kernel, keep_traces, on_done=done)
        ms = [m for p in parts for m in p[0]]
        return ms, ([t for p in parts for t in p[1]] if keep_traces else None)


def find_bias_delta(base: Params, prog: Progress) -> dict:
    """Smallest delta on BIAS_GRID_DEG whose drive shows no self-oscillation (docs/paper-study.md)."""
    cands = [scenario(base, "bias", delta_deg=d) for d in BIAS_GRID_DEG]
    ideal = scenario(base, "ideal")
    ms, _ = prog.metrics([ideal] + cands)
    res = [m["residual_mdeg"] for m in ms]
    ss = standstill_pp([ideal] + cands, prog.kernel, prog.client)
    prog.done += len(cands) + 1
    ok = [(r <= RESIDUAL_FACTOR * res[0]) and (s <= STANDSTILL_FACTOR * ss[0]) for r, s in zip(res[1:], ss[1:])]
    idx = next((j for j, v in enumerate(ok) if v), None)
    return {"grid_deg": list(BIAS_GRID_DEG), "residual_mdeg": res[1:], "standstill_pp_mdeg": ss[1:],
            "ideal_residual_mdeg": res[0], "ideal_standstill_pp_mdeg": ss[0],
            "criterion": f"residual <= {RESIDUAL_FACTOR} x ideal and standstill p-p <= "
                         f"{STANDSTILL_FACTOR} x ideal",
            "no_self_oscillation": ok,
            "delta_deg": BIAS_GRID_DEG[idx] if idx is not None else None}


def _sweep(base: Params, factor: float, prog: Progress) -> tuple[dict, list[Trace]]:
    batch = [scenario(base, "cross", T=T, backlash_factor=factor) for T in SWEEP_T]
    ms, trs = prog.metrics(batch)
    out = {"backlash_deg": base.plant.backlash_deg * factor, "T": list(SWEEP_T),
           "eta_el": [m["eta_el"] for m in ms], "eta_reg": [m["eta_reg"] for m in ms],
           "opp_fraction": [m["opp_fraction"] for m in ms],
           "err_rms_mdeg": [m["err_rms_mdeg"] for m in ms], "err_max_mdeg": [m["err_max_mdeg"] for m in ms],
           "torque1_peak_pct": [m["torque1_peak_pct"] for m in ms],
           "torque2_peak_pct": [m["torque2_peak_pct"] for m in ms],
           "mutual_peak_pct": [m["mutual_peak_pct"] for m in ms]}
    thrust = [m["thrust_torques"] for m in ms]
    j = next((i for i, v in enumerate(thrust) if v), None)
    out["transition_T_grid"] = SWEEP_T[j] if j is not None else None
    out["transition_T"] = out["transition_T_grid"]
    if j is not None and j > 0:
        lo, hi = SWEEP_T[j - 1], SWEEP_T[j]
        for _ in range(TRANSITION_REFINE):
            mid = 0.5 * (lo + hi)
            (m,), _ = prog.metrics([scenario(base, "cross", T=mid, backlash_factor=factor)])
            if m["thrust_torques"]:
                hi = mid
            else:
                lo = mid
        out["transition_T"] = hi
        out["transition_T_bracket"] = [lo, hi]
    return out, trs


def run_study(base: Params, out_dir: str | Path, progress: Callable[[int, int], None] | None = None,
              figures: bool = True, kernel: str = "vec", client=None) -> dict:
    """Run the whole study; write results.json, summary.md and figures into ``out_dir``.

    ``kernel``: the batch kernel (hil.sim.loop.KERNELS), e.g. a reading of Fig. 5 from
    :func:`hil.study.readings.kernel`; results["kernel"] records it.  ``client``: a
    distributed.Client (hil.study.dask_runner.Cluster): the batches run on its workers in chunks of
    DASK_CHUNK scenarios, with the same numbers (tests/study/test_paper_dask.py).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    n_named = 3 + len(BIAS_MULTIPLES) + len(CROSS_T)
    n_total = 2 * (1 + len(BIAS_GRID_DEG)) + 2 * n_named + 2 * (len(SWEEP_T) + TRANSITION_REFINE)
    prog = Progress(total=n_total, report=progress, kernel=kernel, client=client)
    bias = find_bias_delta(base, prog)
    d0 = bias["delta_deg"] if bias["delta_deg"] is not None else BIAS_GRID_DEG[-1]
    named = [("ideal", scenario(base, "ideal")), ("none", scenario(base, "none")),
             (f"bias delta={d0:g} deg (smallest without self-oscillation)", scenario(base, "bias", delta_deg=d0))]
    named += [(f"bias delta={d0 * k:g} deg", scenario(base, "bias", delta_deg=d0 * k)) for k in BIAS_MULTIPLES]
    named += [(f"cross T={T:g} s", scenario(base, "cross", T=T)) for T in CROSS_T]
    ms, trs = prog.metrics([p for _, p in named], keep_traces=figures)
    ss = standstill_pp([p for _, p in named], kernel, client)
    prog.done += len(named)
    scen = []
    for (name, p), m, s in zip(named, ms, ss):
        d = describe(p, name)
        d["metrics"] = m
        d["metrics"]["standstill_pp_mdeg"] = s
        scen.append(d)
    sweep, _ = _sweep(base, 1.0, prog)
    sweep2, _ = _sweep(base, 2.0, prog)
    elapsed = time.perf_counter() - t0
    results = {"params": base.to_dict(), "scenarios": scen, "sweep": sweep, "sweep_2x_backlash": sweep2,
               "bias_search": bias, "wall_time_s": elapsed,
               "simulated_s_per_scenario": base.guidance.duration_s, "kernel": kernel}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    traces = {d["name"]: tr for d, tr in zip(scen, trs or [])}
    if figures:
        from hil.study import figures as paper_figures
        paper_figures.write_all(out, results, traces)
    from hil.study.summary import write_summary
    write_summary(out / "summary.md", results)
    return beyond.extend(base, results, out, figures)      # the new compensators (issue 15), after the paper's
