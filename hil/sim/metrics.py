"""Drive metrics of a closed-loop :class:`hil.sim.loop.Trace` (definitions: docs/metrics.md).

All metrics are computed over the steady window: the last ``guidance.steady_periods``
guidance periods of the run, on the samples at t_k = k Ts (rectangle rule).
Torque percentages are relative to one motor's rated torque: motor torques
k i against T_rated, gear (output) torques against N T_rated.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["OPP_THRESHOLD", "THRUST_FRACTION", "RESIDUAL_HARMONICS", "steady_window", "residual", "mutual_torque",
           "drive_metrics", "efficiency_over_time", "standstill_pp_mdeg"]

#: a gear torque counts as "acting" above this share of one motor's rated output torque
OPP_THRESHOLD = 0.005
#: thrust (mutual) torques are "present" when the opposition fraction exceeds this
THRUST_FRACTION = 0.01
#: guidance harmonics removed before the residual self-oscillation RMS (orders 0..RESIDUAL_HARMONICS)
RESIDUAL_HARMONICS = 5


def steady_window(trace) -> np.ndarray:
    """Boolean mask of the steady window (last ``steady_periods`` guidance periods)."""
    g = trace.params.guidance
    t_end = trace.t[-1] + trace.params.controller.Ts
    return trace.t >= t_end - g.steady_periods * g.period_s - 1e-12


def residual(theta: np.ndarray, t: np.ndarray, omega: float, harmonics: int = RESIDUAL_HARMONICS) -> np.ndarray:
    """theta minus its least-squares fit by 1, sin(j w t), cos(j w t), j = 1..harmonics."""
    cols = [np.ones_like(t)]
    for j in range(1, harmonics + 1):
        cols += [np.sin(j * omega * t), np.cos(j * omega * t)]
    A = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(A, theta, rcond=None)
    return theta - A @ coef


def mutual_torque(tau1: np.ndarray, tau2: np.ndarray) -> np.ndarray:
    """Opposing (thrust) torque: min(|tau1|, |tau2|) where the signs differ, else 0."""
    opp = np.sign(tau1) * np.sign(tau2) < 0
    return np.where(opp, np.minimum(np.abs(tau1), np.abs(tau2)), 0.0)


def drive_metrics(trace) -> dict:
    """Metrics over the steady window; see docs/metrics.md for each definition."""
    p = trace.params
    pp = p.plant
    w = steady_window(trace)
    t = trace.t[w]
    th = trace.theta[w]
    tg1, tg2 = trace.tau_g1[w], trace.tau_g2[w]
    tm1, tm2 = trace.tau_m1[w], trace.tau_m2[w]
    p_load = (tg1 + tg2) * trace.w_load[w]
    p_el1 = trace.u1[w] * trace.i1[w]
    p_el2 = trace.u2[w] * trace.i2[w]
    spent_abs = np.sum(np.abs(p_el1) + np.abs(p_el2))
    spent_signed = np.sum(p_el1 + p_el2)
    thr = OPP_THRESHOLD * pp.T_rated_out
    opp = (np.abs(tg1) > thr) & (np.abs(tg2) > thr) & (np.sign(tg1) != np.sign(tg2))
    mdeg = 1e3 * 180.0 / math.pi
    res = residual(th, t, p.guidance.omega_rad_s)
    mut = mutual_torque(tg1, tg2)
    pct_m = 100.0 / pp.T_rated
    pct_o = 100.0 / pp.T_rated_out
    out = {
        "err_rms_mdeg": float(np.sqrt(np.mean(th ** 2)) * mdeg),
        "err_max_mdeg": float(np.max(np.abs(th)) * mdeg),
        "residual_mdeg": float(np.sqrt(np.mean(res ** 2)) * mdeg),
        "eta_el": float(np.sum(np.abs(p_load)) / spent_abs) if spent_abs > 0 else float("nan"),
        "eta_reg": float(np.sum(p_load) / spent_signed) if spent_signed > 0 else float("nan"),
        "opp_fraction": float(np.mean(opp)),
        "torque1_peak_pct": float(np.max(np.abs(tm1)) * pct_m),
        "torque2_peak_pct": float(np.max(np.abs(tm2)) * pct_m),
        "torque1_rms_pct": float(np.sqrt(np.mean(tm1 ** 2)) * pct_m),
        "torque2_rms_pct": float(np.sqrt(np.mean(tm2 ** 2)) * pct_m),
        "load_torque_peak_pct": float(np.max(np.abs(tg1 + tg2)) * pct_o),
        "mutual_peak_pct": float(np.max(mut) * pct_o),
    }
    out["thrust_torques"] = bool(out["opp_fraction"] > THRUST_FRACTION)
    return out


def efficiency_over_time(trace, window_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Moving-window eta_el(t) = sum|P_load| / sum(|P_el1| + |P_el2|) over the last ``window_s``.

    Default window: 1/20 of a guidance period.  Returns (t, eta) at the trace's samples.
    """
    p = trace.params
    win = window_s if window_s is not None else p.guidance.period_s / 20.0
    nwin = max(1, int(round(win / p.controller.Ts)))
    pl = np.abs((trace.tau_g1 + trace.tau_g2) * trace.w_load)
    pe = np.abs(trace.u1 * trace.i1) + np.abs(trace.u2 * trace.i2)
    cl = np.concatenate([[0.0], np.cumsum(pl)])
    ce = np.concatenate([[0.0], np.cumsum(pe)])
    k = np.arange(len(pl))
    lo = np.maximum(0, k + 1 - nwin)
    num = cl[k + 1] - cl[lo]
    den = ce[k + 1] - ce[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        eta = np.where(den > 0, num / den, np.nan)
    return trace.t, eta


def standstill_pp_mdeg(trace, settle_s: float) -> float:
    """Peak-to-peak of theta [mdeg] after ``settle_s`` seconds (standstill test)."""
    w = trace.t >= settle_s
    th = trace.theta[w]
    return float((th.max() - th.min()) * 1e3 * 180.0 / math.pi)
