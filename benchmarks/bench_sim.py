"""Speed and step-size benchmark of the fixed-step closed-loop simulation (issue 2).

Run:  /work/venv/bin/python benchmarks/bench_sim.py        (about 1 minute on 2 cores)

Prints, in this order:

1. compile / warm-up time of the numba kernels: cold (fresh empty numba cache,
   in a subprocess) and in this process (cache as found on disk);
2. one default scenario ``hil.sim.loop.simulate(Params())``: simulated s per wall s;
3. the whole paper study ``hil.study.paper.run_study``: scenarios, simulated seconds,
   wall time, without and with figures, and the real ``backlash-hil paper``
   command timed end to end in a subprocess;
4. the same scenario integrated "the way a user would write it" with
   ``scipy.integrate.solve_ivp`` (plain-Python RHS transcribed from the
   equations in ``virtual_plant/model.py``, one ``solve_ivp`` call per control
   period for the zero-order hold) over a shorter window, its speed as a ratio
   to ours, and its difference from our result (same physics check);
5. the step justification: closed-loop metrics at h = 1, 0.5, 0.25, 0.1 ms;
   the plant alone with held speed references at h = 1 .. 10 ms (where RK4
   goes unstable); RK4 limits 2.785/|lambda| of the current-loop pole and of the
   eigenvalues of the plant linearised in contact (finite-difference Jacobian
   of ``virtual_plant.model.derivatives``);
6. a final block: each goal and check, measured value, PASS/FAIL.

Exit status 0 if every goal and check passes, 1 otherwise.  Figures only;
nothing here is a unit test (the speed targets live here, not in tests/).
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numba  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import hil.study.paper  # noqa: E402
from hil.sim import metrics as mx  # noqa: E402
from hil.sim import loop as sim  # noqa: E402
from hil.params import Params  # noqa: E402
from virtual_plant import encoders  # noqa: E402
from virtual_plant import model as m  # noqa: E402

MDEG = 1e3 * 180.0 / math.pi          # rad -> mdeg
#: goals of issue 2 (this 2-core machine)
GOAL_PAPER_WALL_S = 60.0
GOAL_REALTIME_FACTOR = 100.0
#: RK4 real-axis stability limit: |R(z)| = 1 at z = -2.7853 (R = 1 + z + z^2/2 + z^3/6 + z^4/24)
RK4_REAL_LIMIT = 2.785293563405282
#: step-size check tolerances (chosen a priori, at the resolution the paper's results are read at)
TOL_ERR_RMS_REL = 0.01                # err_rms_mdeg: 1 % of its value
TOL_ETA = 0.005                       # eta_el: 0.5 percentage points
TOL_OPP = 0.005                       # opp_fraction: 0.5 percentage points
#: "1 ms is safe": the measured RK4 onset must be at least this many times the step used
MIN_STABILITY_MARGIN = 4.0

results: list[tuple[str, str, bool | None]] = []   # (what, measured, ok; None = info only)


def hr(title: str) -> None:
    print(f"\n== {title} " + "=" * max(0, 74 - len(title)))


def record(what: str, measured: str, ok: bool | None) -> None:
    results.append((what, measured, None if ok is None else bool(ok)))


# --------------------------------------------------------------------------- 1. compile
COLD_SNIPPET = """
import time
t0 = time.perf_counter()
from hil.params import Params
from hil.sim.loop import simulate
t1 = time.perf_counter()
simulate(Params(), n_steps=10)
t2 = time.perf_counter()
print(f"IMPORT {t1 - t0:.6f} WARM {t2 - t1:.6f}")
"""


def bench_compile() -> None:
    hr("1. numba compile / warm-up")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", COLD_SNIPPET], env=env, cwd=ROOT,
                           capture_output=True, text=True, check=True)
        total = time.perf_counter() - t0
    mt = re.search(r"IMPORT (\S+) WARM (\S+)", r.stdout)
    print(f"cold (empty NUMBA_CACHE_DIR, subprocess): first simulate() call {float(mt.group(2)):6.2f} s "
          f"(imports {float(mt.group(1)):.2f} s, process total {total:.2f} s)")
    t0 = time.perf_counter()
    sim.simulate(Params(), n_steps=10)
    warm = time.perf_counter() - t0
    stats = getattr(sim.KERNELS["vec"], "stats", None)   # the kernel simulate() runs
    hits = sum(stats.cache_hits.values()) if stats is not None else -1
    src = "loaded from the on-disk numba cache" if hits > 0 else "compiled in this process"
    print(f"this process: first simulate() call {warm:6.2f} s ({src})")
    print("(all timings below are after this warm-up)")


# --------------------------------------------------------------------------- 2. one scenario
def bench_single(repeats: int) -> float:
    hr("2. one default scenario: hil.sim.loop.simulate(Params())")
    p = Params()
    n = sim.n_steps_for(p)
    sim_s = n * p.controller.Ts
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.simulate(p)
        walls.append(time.perf_counter() - t0)
    med = float(np.median(walls))
    rate = sim_s / med
    print(f"compensator {p.controller.compensator}, Ts = {p.controller.Ts * 1e3:g} ms, substeps "
          f"{p.sim.substeps} (h = {p.controller.Ts / p.sim.substeps * 1e3:g} ms), {n} periods = "
          f"{sim_s:.1f} s simulated")
    print(f"wall over {repeats} runs: median {med * 1e3:.1f} ms, best {min(walls) * 1e3:.1f} ms, "
          f"worst {max(walls) * 1e3:.1f} ms")
    print(f"simulated s per wall s: {rate:,.0f} (median), {sim_s / min(walls):,.0f} (best)")
    record(f"one scenario >= {GOAL_REALTIME_FACTOR:g}x real time", f"{rate:,.0f}x (median of {repeats})",
           rate >= GOAL_REALTIME_FACTOR)
    return rate


# --------------------------------------------------------------------------- 3. paper study
class CountingBatch:
    """Wraps hil.study.paper's simulate_batch to count scenarios and simulated seconds."""

    def __init__(self, fn):
        self.fn = fn
        self.scenarios = 0
        self.sim_s = 0.0
        self.calls = 0

    def __call__(self, scenarios, n_steps=None, *args, guidance=None, **kw):
        scenarios = list(scenarios)
        if scenarios:
            p0 = scenarios[0]
            n = n_steps if n_steps is not None else (len(guidance) if guidance is not None
                                                     else sim.n_steps_for(p0))
            self.calls += 1
            self.scenarios += len(scenarios)
            self.sim_s += len(scenarios) * n * p0.controller.Ts
        return self.fn(scenarios, n_steps, *args, guidance=guidance, **kw)


def bench_paper(run_cli: bool) -> None:
    hr("3. the paper study: hil.study.paper.run_study(Params(), dir)")
    for figures in (False, True):
        counter = CountingBatch(hil.study.paper.simulate_batch)
        with tempfile.TemporaryDirectory() as d, mock.patch.object(hil.study.paper, "simulate_batch", counter):
            t0 = time.perf_counter()
            res = hil.study.paper.run_study(Params(), d, figures=figures)
            wall = time.perf_counter() - t0
            pngs = len(list(Path(d).glob("*.png")))
        print(f"figures={str(figures):5s}: {counter.scenarios} scenarios in {counter.calls} batches, "
              f"{counter.sim_s:,.0f} s simulated, wall {wall:5.2f} s (simulation part {res['wall_time_s']:.2f} s) "
              f"-> {counter.sim_s / wall:,.0f} simulated s per wall s; {pngs} PNG")
    if not run_cli:
        record(f"paper study < {GOAL_PAPER_WALL_S:g} s", "not measured (--no-cli)", False)
        return
    exe = Path(sys.executable).with_name("backlash-hil")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "hil.cli"]
    with tempfile.TemporaryDirectory() as d:
        full = cmd + ["paper", "--out", d]
        t0 = time.perf_counter()
        r = subprocess.run(full, cwd=d, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        pngs = len(list(Path(d).glob("*.png")))
    if r.returncode != 0:
        print(f"`backlash-hil paper` FAILED (exit {r.returncode}):\n{r.stderr[-2000:]}")
        record(f"paper study < {GOAL_PAPER_WALL_S:g} s", f"command failed (exit {r.returncode})", False)
        return
    print(f"`backlash-hil paper --out DIR` (new process, figures on, numba cache warm): wall {wall:.2f} s, "
          f"{pngs} PNG; it printed: {r.stdout.strip()}")
    record(f"`backlash-hil paper` < {GOAL_PAPER_WALL_S:g} s", f"{wall:.1f} s (whole command, figures on)",
           wall < GOAL_PAPER_WALL_S)


# --------------------------------------------------------------------------- 4. scipy
def make_user_rhs(pp):
    """The plant's RHS as a user writes it for solve_ivp, from model.py's docstring (10 states:
    i1, xc1, w_m1, th_m1, i2, xc2, w_m2, th_m2, w_L, th_L; energy integrals left out)."""
    R, L, k, Jm, bm, N = pp.R, pp.L, pp.k, pp.J_motor_kgm2, pp.b_motor, pp.gear_ratio
    h, c, d = pp.backlash / 2.0, pp.c_gear, pp.d_gear
    JL, bL, Tc, ws = pp.J_load_kgm2, pp.viscous_load_Nms, pp.coulomb_Nm, pp.coulomb_smoothing_rad_s
    Ks, imax, umax = pp.Ks_A_per_rad_s, pp.i_max, pp.voltage_limit_V
    kp, ki, kaw = pp.kp_current, pp.ki_current, pp.k_antiwindup

    def gear(th_m, w_m, th_l, w_l):
        e = th_m / N - th_l
        ed = w_m / N - w_l
        if e > h:
            return max(0.0, c * (e - h) + d * ed)
        if e < -h:
            return min(0.0, c * (e + h) + d * ed)
        return 0.0

    def channel(i, xc, w, w_ref, tg):
        i_ref = min(max(Ks * (w_ref - w), -imax), imax)
        u_star = kp * (i_ref - i) + xc
        u = min(max(u_star, -umax), umax)
        return [(u - R * i - k * w) / L, ki * (i_ref - i) + kaw * (u - u_star), (k * i - bm * w - tg / N) / Jm, w]

    def rhs(t, x, w_ref1, w_ref2):
        i1, xc1, w1, th1, i2, xc2, w2, th2, wl, thl = x
        tg1 = gear(th1, w1, thl, wl)
        tg2 = gear(th2, w2, thl, wl)
        dwl = (tg1 + tg2 - bL * wl - Tc * math.tanh(wl / ws)) / JL
        return channel(i1, xc1, w1, w_ref1, tg1) + channel(i2, xc2, w2, w_ref2, tg2) + [dwl, wl]
    return rhs


def scipy_closed_loop(p: Params, n: int, rtol: float, atol: float) -> tuple[np.ndarray, np.ndarray, int, float]:
    """``n`` periods of the closed loop with solve_ivp(RK45) per period and the float reference board.

    Returns (guidance counts, phi_load [rad] at each period's start, RHS evaluations, wall [s]).
    """
    pp = sim.effective_plant(p)
    Ts = p.controller.Ts
    bits = p.interface.load_encoder_bits
    cc = sim.guidance_counts(sim.guidance_angles(p, n), bits)
    board = sim.reference_board(p)           # the float reference board, fresh state
    rhs = make_user_rhs(pp)
    x = np.zeros(10)                          # at rest at zero (model.initial_state, no preload)
    phi_l = np.empty(n)
    nfev = 0
    t0 = time.perf_counter()
    for k in range(n):
        phi_l[k] = x[9]
        w1, w2 = board(int(cc[k]), encoders.absolute_counts(x[9], bits))
        s = solve_ivp(rhs, (k * Ts, (k + 1) * Ts), x, method="RK45", rtol=rtol, atol=atol, args=(w1, w2))
        if not s.success:
            raise RuntimeError(f"solve_ivp failed in period {k}: {s.message}")
        x = s.y[:, -1]
        nfev += s.nfev
    return cc, phi_l, nfev, time.perf_counter() - t0


def bench_scipy(window_s: float, our_rate_full: float) -> None:
    """4: solve_ivp against the fixed-step model on the first ``window_s`` s: speed and same physics."""
    hr(f"4. the same scenario with scipy.integrate.solve_ivp (first {window_s:g} s)")
    p = Params()
    Ts = p.controller.Ts
    n = int(round(window_s / Ts))
    lsb = p.interface.load_lsb_rad
    rtol, atol = 1e-6, 1e-9
    cc, phi_l, nfev, wall_scipy = scipy_closed_loop(p, n, rtol, atol)
    rate_scipy = n * Ts / wall_scipy
    # ours on the same window
    walls = []
    for _ in range(5):
        t0 = time.perf_counter()
        tr = sim.simulate(p, n_steps=n)
        walls.append(time.perf_counter() - t0)
    rate_ours_win = n * Ts / float(np.median(walls))
    tr_fine = sim.simulate(p.replace(sim={"substeps": 10}), n_steps=n)
    phi_c = cc * lsb
    theta_scipy = phi_c - phi_l
    d_phi = np.max(np.abs(phi_l - tr.phi_load)) * MDEG
    d_theta = np.max(np.abs(theta_scipy - tr.theta)) * MDEG
    d_phi_fine = np.max(np.abs(phi_l - tr_fine.phi_load)) * MDEG
    d_rk4 = np.max(np.abs(tr_fine.phi_load - tr.phi_load)) * MDEG
    print(f"solve_ivp(RK45, rtol={rtol:g}, atol={atol:g}), one call per Ts = {Ts * 1e3:g} ms period "
          f"(zero-order hold), plain-Python RHS: {n} calls, {nfev} RHS evaluations "
          f"({nfev / n:.1f} per period)")
    print(f"scipy : wall {wall_scipy:6.2f} s for {n * Ts:g} s simulated -> {rate_scipy:8.2f} simulated s per wall s")
    print(f"ours  : same window {rate_ours_win:10,.0f} simulated s per wall s (median of 5, "
          f"per-call overhead included); full 125.7 s scenario {our_rate_full:,.0f}")
    print(f"speed ratio ours/scipy: {rate_ours_win / rate_scipy:,.0f}x on the same window, "
          f"{our_rate_full / rate_scipy:,.0f}x using the full-scenario rate")
    print(f"same physics? over the window, range of phi_load {np.ptp(tr.phi_load) * MDEG:.1f} mdeg, "
          f"of theta {np.ptp(tr.theta) * MDEG:.1f} mdeg; one load-encoder LSB = {lsb * MDEG:.4f} mdeg")
    print(f"  max |phi_load scipy - phi_load RK4 h=1 ms|   = {d_phi:.2e} mdeg")
    print(f"  max |theta    scipy - theta    RK4 h=1 ms|   = {d_theta:.2e} mdeg")
    print(f"  max |phi_load scipy - phi_load RK4 h=0.1 ms| = {d_phi_fine:.2e} mdeg")
    print(f"  max |phi_load RK4 h=1 ms - RK4 h=0.1 ms|     = {d_rk4:.2e} mdeg")
    ok = max(d_phi, d_theta) < lsb * MDEG
    ok_fine = d_phi_fine < 0.1 * lsb * MDEG
    if not (ok and ok_fine):
        print("  !! scipy and the fixed-step model disagree beyond the tolerance: one of them has a bug; "
              "report it (do not hide it)")
    record("scipy vs ours (h=1 ms): max |d phi_L|, |d theta| < 1 LSB",
           f"{d_phi:.1e} / {d_theta:.1e} mdeg (LSB {lsb * MDEG:.4f})", ok)
    record("scipy vs ours (h=0.1 ms): max |d phi_L| < 0.1 LSB",
           f"{d_phi_fine:.1e} mdeg (0.1 LSB {0.1 * lsb * MDEG:.4f})", ok_fine)
    record("speed ratio ours / scipy solve_ivp", f"{rate_ours_win / rate_scipy:,.0f}x (scipy "
           f"{rate_scipy:.2f} sim s/wall s)", None)


# --------------------------------------------------------------------------- 5. step
def rk4_ray_limit(lam: complex) -> float:
    """Largest h such that |R(h lam)| <= 1 on [0, h] (RK4 stability along the ray of lam)."""
    if abs(lam) < 1e-6:
        return math.inf

    def amp(r):
        z = r * lam / abs(lam)
        return abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)
    rs = np.linspace(1e-6, 4.0, 8001)
    bad = [r for r in rs if amp(r) > 1.0 + 1e-12]
    if not bad:
        return math.inf
    hi = bad[0]
    lo = hi - (rs[1] - rs[0])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if amp(mid) <= 1.0 + 1e-12 else (lo, mid)
    return lo / abs(lam)


def jacobian(x, w1, w2, p, pp):
    """Central finite-difference Jacobian of model.derivatives over the 10 physical states."""
    ns = 10
    steps = np.empty(ns)
    steps[[m.X_I1, m.X_I2]] = 1e-6 * pp.i_max
    steps[[m.X_XC1, m.X_XC2]] = 1e-6 * pp.voltage_limit_V
    steps[[m.X_W1, m.X_W2]] = 1e-6 * pp.omega_rated
    # angles: far below the contact deflection (and the gap), so the active branch does not change
    steps[[m.X_TH1, m.X_TH2]] = 1e-5 * pp.backlash * pp.gear_ratio
    steps[m.X_THL] = 1e-5 * pp.backlash
    steps[m.X_WL] = 1e-4 * pp.coulomb_smoothing_rad_s
    J = np.zeros((ns, ns))
    fp = np.zeros(m.N_STATE)
    fm = np.zeros(m.N_STATE)
    for j in range(ns):
        xp = x.copy()
        xm = x.copy()
        xp[j] += steps[j]
        xm[j] -= steps[j]
        m.derivatives(xp, w1, w2, p, fp)
        m.derivatives(xm, w1, w2, p, fm)
        J[:, j] = (fp[:ns] - fm[:ns]) / (2 * steps[j])
    return J


def plant_run(x0, w, h, n, p):
    x = x0.copy()
    work = np.zeros((5, m.N_STATE))
    out = np.empty((n, m.N_STATE))
    for j in range(n):
        m.advance(x, w, w, h, 1, p, work)
        out[j] = x
    return out


def step_closed_loop(base: Params) -> None:
    """5a: whole closed-loop scenarios at h = Ts / substeps; metrics at 1 ms against 0.1 ms."""
    Ts = base.controller.Ts
    names = [("default (cross T=0.2 s)", base), ("none", hil.study.paper.scenario(base, "none")),
             ("cross T=1 s", hil.study.paper.scenario(base, "cross", T=1.0))]
    subs = (1, 2, 4, 10)
    ms = {}
    print("5a. closed loop, whole 125.7 s scenarios, RK4 with h = Ts/substeps (Ts stays the control period)")
    print(f"    {'scenario':24s} {'h [ms]':>7s} {'err_rms_mdeg':>13s} {'err_max_mdeg':>13s} {'eta_el':>9s} "
          f"{'opp_fraction':>12s} {'sim s/wall s':>12s}")
    for k in subs:
        batch = [s.replace(sim={"substeps": k}) for _, s in names]
        t0 = time.perf_counter()
        trs = sim.simulate_batch(batch)
        wall = time.perf_counter() - t0
        rate = len(batch) * sim.n_steps_for(base) * Ts / wall
        for (name, _), tr in zip(names, trs):
            ms[(name, k)] = mx.drive_metrics(tr)
            d = ms[(name, k)]
            print(f"    {name:24s} {Ts / k * 1e3:7.2f} {d['err_rms_mdeg']:13.5f} {d['err_max_mdeg']:13.5f} "
                  f"{d['eta_el']:9.5f} {d['opp_fraction']:12.5f} {rate:12,.0f}")
    print("    difference h = 1 ms minus h = 0.1 ms:")
    worst = {"err": 0.0, "eta": 0.0, "opp": 0.0}
    for name, _ in names:
        a, b = ms[(name, 1)], ms[(name, 10)]
        de = a["err_rms_mdeg"] - b["err_rms_mdeg"]
        dn = a["eta_el"] - b["eta_el"]
        do = a["opp_fraction"] - b["opp_fraction"]
        worst["err"] = max(worst["err"], abs(de) / b["err_rms_mdeg"])
        worst["eta"] = max(worst["eta"], abs(dn))
        worst["opp"] = max(worst["opp"], abs(do))
        print(f"    {name:24s} d err_rms {de:+.2e} mdeg ({100 * de / b['err_rms_mdeg']:+.3f} %), "
              f"d eta_el {dn:+.2e}, d opp_fraction {do:+.2e}")
    record("metrics h=1 ms vs 0.1 ms (err_rms rel, eta_el, opp)",
           f"{100 * worst['err']:.3f} %, {worst['eta']:.1e}, {worst['opp']:.1e} "
           f"(tol {100 * TOL_ERR_RMS_REL:g} %, {TOL_ETA:g}, {TOL_OPP:g})",
           worst["err"] <= TOL_ERR_RMS_REL and worst["eta"] <= TOL_ETA and worst["opp"] <= TOL_OPP)


def plant_step_check(x0, x_op, w, h, ref, h_ref, T_run, T_pert, di0, p):
    """One step size h for 5b: (finite, max |i1 - i1 at h_ref| [A], growth of a di0 [A] kick on i1).

    ``ref``: the run from ``x0`` at ``h_ref``; the kick is given at ``x_op`` and followed ``T_pert`` s.
    """
    n = int(T_run / h + 1e-9)
    with np.errstate(all="ignore"):
        tr = plant_run(x0, w, h, n, p)
        tj = np.arange(1, n + 1) * h
        ir = np.interp(tj, np.arange(1, len(ref) + 1) * h_ref, ref[:, m.X_I1])
        di = np.nanmax(np.abs(tr[:, m.X_I1] - ir))
        npert = int(T_pert / h + 1e-9)
        xk = x_op.copy()
        xk[m.X_I1] += di0
        a = plant_run(x_op, w, h, npert, p)
        b = plant_run(xk, w, h, npert, p)
        last = max(3, int(0.02 / h))
        g = np.nanmax(np.abs(b[-last:, m.X_I1] - a[-last:, m.X_I1])) / di0
    return bool(np.isfinite(tr).all()), di, g


def step_plant_alone(pp, p) -> tuple[dict, list]:
    """5b: the plant with held speed references over RK4 steps h = 1 .. 10 ms.

    Returns (first unstable h [ms] by regime label, [(label, operating state, w [rad/s])]).
    """
    h_ref = 1e-4
    regimes = [("A: 1 % rated speed step (speed loop linear, both gears in contact)", 0.01, 2.0),
               ("B: rated speed step (current limit active, both gears in contact)", 1.0, 0.5)]
    hs_ms = (1, 2, 4, 5, 6, 7, 7.5, 8, 8.5, 9, 10)
    T_run, T_pert, di0 = 3.0, 0.2, 1e-6
    onset = {}
    print("\n5b. plant alone (model.advance, references held, both motors the same step), RK4 step h:")
    print(f"    full run: {T_run:g} s from rest, max |i1 - i1(h=0.1 ms)| at common instants;")
    print(f"    growth: a {di0:g} A kick on i1 at the operating point, max |delta i1| over the last "
          f"20 ms of {T_pert:g} s divided by the kick (> 1 = RK4 unstable there)")
    eig_points = []
    for label, frac, t_op in regimes:
        w = frac * pp.omega_rated
        x0 = m.initial_state(p)
        ref = plant_run(x0, w, h_ref, int(round(T_run / h_ref)), p)
        x_op = ref[int(round(t_op / h_ref)) - 1].copy()
        eig_points.append((label, x_op, w))
        print(f"    {label}")
        print(f"      {'h [ms]':>7s} {'finite':>6s} {'max|di1| [A]':>13s} {'growth':>10s}")
        for hms in hs_ms:
            finite, di, g = plant_step_check(x0, x_op, w, hms * 1e-3, ref, h_ref, T_run, T_pert, di0, p)
            unstable = (not finite) or not (g <= 1.0)
            if unstable and label not in onset:
                onset[label] = hms
            print(f"      {hms:7g} {str(finite):>6s} {di:13.3g} {g:10.3g}{'  UNSTABLE' if unstable else ''}")
        print(f"      -> first unstable h: {onset.get(label, 'none up to 10')} ms")
    return onset, eig_points


def step_eigenvalues(pp, p, eig_points) -> None:
    """5c: RK4 limits from the current-loop pole and the eigenvalues at the operating points."""
    lam_c = -pp.current_loop_rad_s
    print("\n5c. RK4 stability limits h_max = 2.785/|lambda| (real lambda); complex: bound along the ray")
    print(f"    current-loop pole lambda = -current_loop_rad_s = {lam_c:g} 1/s -> h_max = "
          f"{RK4_REAL_LIMIT / abs(lam_c) * 1e3:.2f} ms")
    o = np.zeros(6)
    for label, x_op, w in eig_points:
        m.outputs(x_op, w, w, p, o)
        ev = np.linalg.eigvals(jacobian(x_op, w, w, p, pp))
        ev = ev[np.argsort(-np.abs(ev))]
        lims = [rk4_ray_limit(complex(e)) for e in ev]
        jmin = int(np.argmin(lims))
        print(f"    {label.split(':')[0]}: gear torques {o[0]:.0f}, {o[1]:.0f} N m, i_ref {o[4]:.1f} A "
              f"(limit {pp.i_max:.1f}), u {o[2]:.1f} V")
        print("       eigenvalues [1/s], fastest first: " +
              ", ".join(f"{e.real:.1f}{e.imag:+.1f}j" if abs(e.imag) > 1e-6 else f"{e.real:.1f}" for e in ev[:6]))
        print(f"       fastest |lambda| = {abs(ev[0]):.1f} -> 2.785/|lambda| = {RK4_REAL_LIMIT / abs(ev[0]) * 1e3:.2f} ms; "
              f"binding eigenvalue {ev[jmin].real:.1f}{ev[jmin].imag:+.1f}j -> h_max = {lims[jmin] * 1e3:.2f} ms")


def step_pointwise(base: Params) -> None:
    """5d: where h = Ts is least accurate (pointwise, not stability), with and without Coulomb friction."""
    Ts = base.controller.Ts
    pp = base.plant
    n_acc = int(round(12.0 / Ts))
    print(f"\n5d. pointwise accuracy of h = Ts: max |phi_load(h={Ts * 1e3:g} ms) - phi_load(h={Ts / 20 * 1e3:g} ms)| "
          f"over the first {n_acc * Ts:g} s (the first load reversal is at ~8.6 s)")
    for label, pv in (("default plant", base),
                      ("Coulomb friction off (coulomb_Nm = 0)", base.replace(plant={"coulomb_Nm": 0.0})),
                      ("Coulomb tanh zone 10x wider (w_s x 10)",
                       base.replace(plant={"coulomb_smoothing_rad_s": 10 * pp.coulomb_smoothing_rad_s}))):
        a = sim.simulate(pv, n_steps=n_acc)
        b = sim.simulate(pv.replace(sim={"substeps": 20}), n_steps=n_acc)
        d = np.abs(a.phi_load - b.phi_load) * MDEG
        print(f"    {label:40s} {d.max():.2e} mdeg at t = {a.t[np.argmax(d)]:.3f} s")


def bench_step() -> None:
    """5: the step justification (closed loop, plant alone, eigenvalues, pointwise accuracy)."""
    hr("5. step justification")
    base = Params()
    pp = base.plant
    step_closed_loop(base)
    p = m.pack_params(pp)
    onset, eig_points = step_plant_alone(pp, p)
    step_eigenvalues(pp, p, eig_points)
    step_pointwise(base)
    h_used = base.controller.Ts / base.sim.substeps
    first = min(onset.values()) if onset else math.inf
    margin = first * 1e-3 / h_used
    print(f"\n    measured onset (plant alone): {first} ms; step used h = Ts/substeps = {h_used * 1e3:g} ms "
          f"-> margin {margin:.1f}x")
    record(f"RK4 at h = {h_used * 1e3:g} ms stable, onset >= {MIN_STABILITY_MARGIN:g} h",
           f"onset {first} ms ({margin:.1f}x)", margin >= MIN_STABILITY_MARGIN)


# --------------------------------------------------------------------------- main
#: batch kernel throughput goal (issue 16): simulated s per wall s on one core
GOAL_KERNEL_PER_CORE = 5000.0


def bench_kernel(repeats: int = 3, n_steps: int = 20000) -> None:
    """The batch kernels on ONE thread, "vec" (SIMD lanes) and "scalar", timed alternately.

    A batch of 2 x model.LANES default-calibration scenarios (cross at 16 values of T, bias at
    16 deltas), ``n_steps`` periods each; best of ``repeats`` (the load of other sessions only
    ever slows a run).  Also checks the two kernels' traces are bit-identical.
    """
    hr("0. batch kernel throughput, one thread (simulated s per wall s per core)")
    base = Params()
    L = m.LANES
    scs = [hil.study.paper.scenario(base, "cross", T=0.1 * j) for j in range(L)] + \
          [hil.study.paper.scenario(base, "bias", delta_deg=0.001 * (j + 1)) for j in range(L)]
    best = {"vec": math.inf, "scalar": math.inf}
    trs = {}
    for kern in best:
        sim.simulate_batch(scs[:1], n_steps=10, kernel=kern, threads=1)     # compile / load the cache
    for _ in range(repeats):
        for kern in best:
            t0 = time.perf_counter()
            trs[kern] = sim.simulate_batch(scs, n_steps=n_steps, kernel=kern, threads=1)
            best[kern] = min(best[kern], time.perf_counter() - t0)
    sim_s = len(scs) * n_steps * base.controller.Ts
    rate = {k: sim_s / v for k, v in best.items()}
    same = all(np.array_equal(a.data[c], b.data[c]) for a, b in zip(trs["vec"], trs["scalar"]) for c in a.data)
    print(f"{len(scs)} scenarios x {n_steps * base.controller.Ts:g} s, best of {repeats}, load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"vec    : {rate['vec']:8,.0f} simulated s per wall s per core")
    print(f"scalar : {rate['scalar']:8,.0f} simulated s per wall s per core (ratio vec/scalar "
          f"{rate['vec'] / rate['scalar']:.2f}, same moment)")
    print(f"traces bit-identical: {same}")
    record("batch kernel, one core (vec)", f"{rate['vec']:,.0f} sim s / wall s (goal >= {GOAL_KERNEL_PER_CORE:,.0f})",
           rate["vec"] >= GOAL_KERNEL_PER_CORE)
    record("vec / scalar kernel, same moment", f"{rate['vec'] / rate['scalar']:.2f}x", None)
    record("vec kernel bit-identical to scalar", str(same), same)


def kernel_profile(n_steps: int = 20000) -> None:
    """Where one lane group's time goes: the whole vec kernel, RK4 alone, the board steps alone."""
    from numba import njit
    from hil.sim.reference import reference_coeffs
    base = Params()
    L = m.LANES
    scs = [hil.study.paper.scenario(base, "cross", T=0.1 * j) for j in range(L)]
    P = np.stack([m.pack_params(sim.effective_plant(s)) for s in scs])
    C = np.stack([np.array(reference_coeffs(s).as_tuple(), dtype=float) for s in scs])
    X0 = np.stack([m.initial_state(P[j]) for j in range(L)])
    cc = sim.guidance_counts(sim.guidance_angles(base, n_steps), base.interface.load_encoder_bits).astype(float)
    out, xend, lsb = np.empty((L, n_steps, len(sim.SIGNALS))), np.empty_like(X0), base.interface.load_lsb_rad

    @njit
    def rk4_only(M, n):
        for _ in range(n):
            m.advance_lanes(M, 1e-3, 1)

    @njit
    def board_only(M, S, n):
        for k in range(n):
            for b in range(L):
                M[m.R_W1 * L + b], M[m.R_W2 * L + b] = sim.batch_board(
                    cc[k] * lsb, M[(m.R_X + m.X_THL) * L + b] + 1e-9 * k, 24, lsb, S, b, C)
    M = m.lanes_array()
    for b in range(L):
        M[m.R_P * L + b:(m.R_P + m.N_PARAM) * L:L] = P[b]
    rk4_only(M.copy(), 2)
    board_only(M.copy(), np.zeros((3, L)), 2)
    t0 = time.perf_counter()
    sim.KERNELS["vec"](X0, P, C, cc, lsb, 24, 1e-3, 1, out, xend)
    t1 = time.perf_counter()
    rk4_only(M.copy(), n_steps)
    t2 = time.perf_counter()
    board_only(M.copy(), np.zeros((3, L)), n_steps)
    t3 = time.perf_counter()
    tk, ta, tb = t1 - t0, t2 - t1, t3 - t2
    print(f"profile of one lane group ({L} scenarios x {n_steps} steps): kernel {tk:.2f} s, RK4 alone {ta:.2f} s "
          f"({100 * ta / tk:.0f} %), board steps alone {tb:.2f} s ({100 * tb / tk:.0f} %); the rest is outputs "
          f"and recording (shares move with the load)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="timed runs of the single scenario (default 7)")
    ap.add_argument("--scipy-seconds", type=float, default=10.0,
                    help="simulated window of the solve_ivp run [s] (default 10)")
    ap.add_argument("--no-cli", action="store_true", help="skip timing the `backlash-hil paper` command")
    ap.add_argument("--kernel-only", action="store_true", help="only section 0, the batch kernel throughput")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    print(f"bench_sim: Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numba {numba.__version__} ({numba.config.NUMBA_NUM_THREADS} threads), {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}; load average {os.getloadavg()[0]:.2f}")
    bench_kernel()
    kernel_profile()
    if not a.kernel_only:
        bench_compile()
        rate = bench_single(a.repeats)
        bench_paper(not a.no_cli)
        bench_scipy(a.scipy_seconds, rate)
        bench_step()
    hr("6. goals and checks")
    w = max(len(r[0]) for r in results)
    for what, measured, ok in results:
        print(f"{what:{w}s}  {measured:46s}  {'info' if ok is None else ('PASS' if ok else 'FAIL')}")
    print(f"(benchmark wall time {time.perf_counter() - t_start:.0f} s; 1-min load average now "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs: other work on the machine slows every timing)")
    return 0 if all(ok for _, _, ok in results if ok is not None) else 1


if __name__ == "__main__":
    sys.exit(main())
