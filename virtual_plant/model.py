"""Equations of the two-motor drive, as flat numba-compiled functions of a state vector.

Per channel j = 1, 2 (power amplifier + separately excited DC motor + gear):

    i_ref   = clip(Ks (w_ref - w_m), +-i_max)                 proportional speed loop
    u*      = kp (i_ref - i) + xc,   u = clip(u*, +-u_max)     PI current loop
    xc'     = ki (i_ref - i) + kaw (u - u*)                   back-calculation anti-windup
    L i'    = u - R i - k w_m                                 armature
    Jm w_m' = k i - bm w_m - tau_g / N                        rotor
    th_m'   = w_m                                             motor angle (motor side)

Gear j (output side, dead zone of the total backlash, half each side, in series
with stiffness c and contact damping d, non-adhesive: it pushes, never pulls):

    e = th_m / N - th_L,  e' = w_m / N - w_L,  h = backlash / 2
    tau_g = max(0, c (e - h) + d e')   if e >  h
          = min(0, c (e + h) + d e')   if e < -h
          = 0                          otherwise (inside the gap)

Load (output shaft):

    J_L w_L' = tau_g1 + tau_g2 - b_L w_L - T_c tanh(w_L / w_s),   th_L' = w_L

Two energy accumulators are integrated with the state (for the energy balance):
E_el = int (u1 i1 + u2 i2) dt and E_loss = int (copper + motor viscous + gear
contact + load friction losses) dt.  Stored energy: :func:`stored_energy`.

State vector ``x`` (float64[12]): see the ``X_*`` indices.  Parameters are a
float64 vector ``p`` built by :func:`pack_params` (``P_*`` indices), so a batch
of scenarios is a 2-D array, one row each.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import PlantParams

__all__ = ["X_I1", "X_XC1", "X_W1", "X_TH1", "X_I2", "X_XC2", "X_W2", "X_TH2", "X_WL", "X_THL", "X_EEL", "X_ELOSS",
           "N_STATE", "P_R", "P_L", "P_K", "P_JM", "P_BM", "P_N", "P_HALFGAP", "P_C", "P_D", "P_JL", "P_BL", "P_TC",
           "P_WS", "P_KS", "P_IMAX", "P_UMAX", "P_KP", "P_KI", "P_KAW", "N_PARAM", "pack_params", "gear_torque",
           "amplifier", "derivatives", "rk4_step", "advance", "outputs", "stored_energy", "initial_state", "LANES",
           "R_X", "R_K1", "R_K2", "R_K3", "R_K4", "R_T", "R_P", "R_W1", "R_W2", "R_FR", "R_O", "N_ROWS", "lanes_array",
           "derivatives_lanes", "advance_lanes", "outputs_lanes"]

# ---- state indices ----
X_I1, X_XC1, X_W1, X_TH1, X_I2, X_XC2, X_W2, X_TH2, X_WL, X_THL, X_EEL, X_ELOSS = range(12)
N_STATE = 12

# ---- parameter indices ----
(P_R, P_L, P_K, P_JM, P_BM, P_N, P_HALFGAP, P_C, P_D, P_JL, P_BL, P_TC, P_WS,
 P_KS, P_IMAX, P_UMAX, P_KP, P_KI, P_KAW) = range(19)
N_PARAM = 19


def pack_params(pp: PlantParams) -> np.ndarray:
    """Flatten the derived SI values of ``pp`` into the parameter vector ``p``."""
    p = np.empty(N_PARAM)
    p[P_R], p[P_L], p[P_K], p[P_JM], p[P_BM] = pp.R, pp.L, pp.k, pp.J_motor_kgm2, pp.b_motor
    p[P_N], p[P_HALFGAP], p[P_C], p[P_D] = pp.gear_ratio, pp.backlash / 2.0, pp.c_gear, pp.d_gear
    p[P_JL], p[P_BL], p[P_TC], p[P_WS] = pp.J_load_kgm2, pp.viscous_load_Nms, pp.coulomb_Nm, pp.coulomb_smoothing_rad_s
    p[P_KS], p[P_IMAX], p[P_UMAX] = pp.Ks_A_per_rad_s, pp.i_max, pp.voltage_limit_V
    p[P_KP], p[P_KI], p[P_KAW] = pp.kp_current, pp.ki_current, pp.k_antiwindup
    return p


@njit(cache=True)
def gear_torque(th_m, w_m, th_l, w_l, p):
    """Output-side torque [N m] that one gear applies to the load (see module docstring)."""
    n = p[P_N]
    e = th_m / n - th_l
    ed = w_m / n - w_l
    h = p[P_HALFGAP]
    if e > h:
        t = p[P_C] * (e - h) + p[P_D] * ed
        return t if t > 0.0 else 0.0
    if e < -h:
        t = p[P_C] * (e + h) + p[P_D] * ed
        return t if t < 0.0 else 0.0
    return 0.0


@njit(cache=True)
def amplifier(i, xc, w_m, w_ref, p):
    """Speed + current loop of one amplifier: returns (u_applied [V], u_unsat [V], i_ref [A])."""
    i_ref = p[P_KS] * (w_ref - w_m)
    imax = p[P_IMAX]
    if i_ref > imax:
        i_ref = imax
    elif i_ref < -imax:
        i_ref = -imax
    u_un = p[P_KP] * (i_ref - i) + xc
    umax = p[P_UMAX]
    u = u_un
    if u > umax:
        u = umax
    elif u < -umax:
        u = -umax
    return u, u_un, i_ref


@njit(cache=True)
def derivatives(x, w_ref1, w_ref2, p, dx):
    """Fill ``dx`` with dx/dt at state ``x`` for held speed references w_ref1, w_ref2 [rad/s]."""
    n = p[P_N]
    tg1 = gear_torque(x[X_TH1], x[X_W1], x[X_THL], x[X_WL], p)
    tg2 = gear_torque(x[X_TH2], x[X_W2], x[X_THL], x[X_WL], p)
    loss = 0.0
    pel = 0.0
    for ch in range(2):
        o = 4 * ch
        i = x[o + X_I1]
        w = x[o + X_W1]
        tg = tg1 if ch == 0 else tg2
        u, u_un, i_ref = amplifier(i, x[o + X_XC1], w, w_ref1 if ch == 0 else w_ref2, p)
        dx[o + X_I1] = (u - p[P_R] * i - p[P_K] * w) / p[P_L]
        dx[o + X_XC1] = p[P_KI] * (i_ref - i) + p[P_KAW] * (u - u_un)
        dx[o + X_W1] = (p[P_K] * i - p[P_BM] * w - tg / n) / p[P_JM]
        dx[o + X_TH1] = w
        pel += u * i
        # gear loss = power into the gear minus the rate of change of its spring energy
        e = x[o + X_TH1] / n - x[X_THL]
        ed = w / n - x[X_WL]
        h = p[P_HALFGAP]
        es = e - h if e > h else (e + h if e < -h else 0.0)
        loss += p[P_R] * i * i + p[P_BM] * w * w + tg * ed - p[P_C] * es * ed
    wl = x[X_WL]
    fr = p[P_BL] * wl + p[P_TC] * math.tanh(wl / p[P_WS])
    dx[X_WL] = (tg1 + tg2 - fr) / p[P_JL]
    dx[X_THL] = wl
    dx[X_EEL] = pel
    dx[X_ELOSS] = loss + fr * wl


@njit(cache=True)
def rk4_step(x, w_ref1, w_ref2, h, p, k1, k2, k3, k4, tmp):
    """Advance ``x`` in place by one classical RK4 step of length h [s] (work arrays given)."""
    derivatives(x, w_ref1, w_ref2, p, k1)
    for j in range(N_STATE):
        tmp[j] = x[j] + 0.5 * h * k1[j]
    derivatives(tmp, w_ref1, w_ref2, p, k2)
    for j in range(N_STATE):
        tmp[j] = x[j] + 0.5 * h * k2[j]
    derivatives(tmp, w_ref1, w_ref2, p, k3)
    for j in range(N_STATE):
        tmp[j] = x[j] + h * k3[j]
    derivatives(tmp, w_ref1, w_ref2, p, k4)
    for j in range(N_STATE):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def advance(x, w_ref1, w_ref2, period, substeps, p, work):
    """Integrate one control period [s] with the references held, ``substeps`` RK4 steps.

    ``work`` is a float64[5, N_STATE] scratch array.
    """
    h = period / substeps
    for _ in range(substeps):
        rk4_step(x, w_ref1, w_ref2, h, p, work[0], work[1], work[2], work[3], work[4])


@njit(cache=True)
def outputs(x, w_ref1, w_ref2, p, out):
    """Algebraic outputs at state x: out[0:6] = tau_g1, tau_g2 [N m, output], u1, u2 [V], i_ref1, i_ref2 [A]."""
    out[0] = gear_torque(x[X_TH1], x[X_W1], x[X_THL], x[X_WL], p)
    out[1] = gear_torque(x[X_TH2], x[X_W2], x[X_THL], x[X_WL], p)
    u, _, ir = amplifier(x[X_I1], x[X_XC1], x[X_W1], w_ref1, p)
    out[2] = u
    out[4] = ir
    u, _, ir = amplifier(x[X_I2], x[X_XC2], x[X_W2], w_ref2, p)
    out[3] = u
    out[5] = ir


def stored_energy(x: np.ndarray, p: np.ndarray) -> float:
    """Kinetic + magnetic + gear spring energy [J] of state x."""
    n, h = p[P_N], p[P_HALFGAP]
    e = 0.5 * p[P_JL] * x[X_WL] ** 2
    for o in (0, 4):
        e += 0.5 * p[P_JM] * x[o + X_W1] ** 2 + 0.5 * p[P_L] * x[o + X_I1] ** 2
        d = x[o + X_TH1] / n - x[X_THL]
        es = d - h if d > h else (d + h if d < -h else 0.0)
        e += 0.5 * p[P_C] * es ** 2
    return float(e)


def initial_state(p: np.ndarray, preload: float = 0.0) -> np.ndarray:
    """At rest at zero.  ``preload`` [rad at the output] turns motor 1 by +preload and motor 2 by
    -preload (both gears start at the edge of their gap when preload = backlash/2)."""
    x = np.zeros(N_STATE)
    x[X_TH1] = preload * p[P_N]
    x[X_TH2] = -preload * p[P_N]
    return x



# ---- lanes: LANES scenarios side by side, so that the loops over them vectorise (SIMD) ----
# One flat float64 array M of N_ROWS * LANES values holds everything (rows of LANES values, row
# offsets R_* are compile-time constants): with one array and constant distances between rows the
# compiler proves the loops free of aliasing and vectorises them.  Each lane does the same
# floating-point operations in the same order as derivatives/rk4_step/outputs above (no fastmath,
# no contraction), so every scenario is bit-identical to the scalar path.  tanh (libm) runs in a
# loop of its own.  error_model="numpy": no ZeroDivisionError branch in the loops (it blocks
# vectorisation); the divisors are parameters validated > 0, so no result changes.
LANES = 16
R_X, R_K1, R_K2, R_K3, R_K4, R_T, R_P = 0, 12, 24, 36, 48, 60, 72
R_W1, R_W2, R_FR, R_O = R_P + N_PARAM, R_P + N_PARAM + 1, R_P + N_PARAM + 2, R_P + N_PARAM + 3
N_ROWS = R_O + 6


def lanes_array() -> np.ndarray:
    """A zeroed lane array M (float64[N_ROWS * LANES])."""
    return np.zeros(N_ROWS * LANES)


@njit(cache=True, error_model="numpy")
def derivatives_lanes(M, rd):
    """dx/dt at the state in rows R_T.. (references R_W1, R_W2) into rows rd..rd+11 (rd one of R_K*)."""
    L = LANES
    for b in range(L):
        wl = M[(R_T + X_WL) * L + b]
        M[R_FR * L + b] = M[(R_P + P_BL) * L + b] * wl + M[(R_P + P_TC) * L + b] * math.tanh(wl / M[(R_P + P_WS) * L + b])
    if rd == R_K1:
        _deriv_rows(M, R_K1)
    elif rd == R_K2:
        _deriv_rows(M, R_K2)
    elif rd == R_K3:
        _deriv_rows(M, R_K3)
    else:
        _deriv_rows(M, R_K4)


@njit(cache=True, error_model="numpy", inline="always")
def _gear_lane(e, ed, h, c, d):
    """:func:`gear_torque` from the deflection e [rad] and its rate ed [rad/s] at the output:
    (torque [N m], spring deflection beyond the gap es [rad])."""
    tg = 0.0
    es = 0.0
    if e > h:
        tg = c * (e - h) + d * ed
        tg = tg if tg > 0.0 else 0.0
        es = e - h
    elif e < -h:
        tg = c * (e + h) + d * ed
        tg = tg if tg < 0.0 else 0.0
        es = e + h
    return tg, es


@njit(cache=True, error_model="numpy", inline="always")
def _amplifier_lane(i, xc, w, wref, ks, imax, kp, umax):
    """:func:`amplifier` with its parameters as values: (u applied [V], u unsaturated [V], i_ref [A])."""
    i_ref = ks * (wref - w)
    if i_ref > imax:
        i_ref = imax
    elif i_ref < -imax:
        i_ref = -imax
    u_un = kp * (i_ref - i) + xc
    u = u_un
    if u > umax:
        u = umax
    elif u < -umax:
        u = -umax
    return u, u_un, i_ref


@njit(cache=True, error_model="numpy", inline="always")
def _deriv_rows(M, rd):
    """:func:`derivatives` for every lane: the state in rows R_T.., friction in R_FR, dx/dt into rd.."""
    L = LANES
    for b in range(L):
        n = M[(R_P + P_N) * L + b]
        h = M[(R_P + P_HALFGAP) * L + b]
        c = M[(R_P + P_C) * L + b]
        d = M[(R_P + P_D) * L + b]
        r = M[(R_P + P_R) * L + b]
        k = M[(R_P + P_K) * L + b]
        ll = M[(R_P + P_L) * L + b]
        jm = M[(R_P + P_JM) * L + b]
        bm = M[(R_P + P_BM) * L + b]
        ki = M[(R_P + P_KI) * L + b]
        kaw = M[(R_P + P_KAW) * L + b]
        ks = M[(R_P + P_KS) * L + b]
        imax = M[(R_P + P_IMAX) * L + b]
        kp = M[(R_P + P_KP) * L + b]
        umax = M[(R_P + P_UMAX) * L + b]
        thl = M[(R_T + X_THL) * L + b]
        wl = M[(R_T + X_WL) * L + b]
        pel = 0.0
        loss = 0.0
        tgs = 0.0
        for ch in range(2):
            o = 4 * ch
            i = M[(R_T + o + X_I1) * L + b]
            w = M[(R_T + o + X_W1) * L + b]
            e = M[(R_T + o + X_TH1) * L + b] / n - thl
            ed = w / n - wl
            tg, es = _gear_lane(e, ed, h, c, d)
            u, u_un, i_ref = _amplifier_lane(i, M[(R_T + o + X_XC1) * L + b], w, M[(R_W1 + ch) * L + b],
                                             ks, imax, kp, umax)
            M[(rd + o + X_I1) * L + b] = (u - r * i - k * w) / ll
            M[(rd + o + X_XC1) * L + b] = ki * (i_ref - i) + kaw * (u - u_un)
            M[(rd + o + X_W1) * L + b] = (k * i - bm * w - tg / n) / jm
            M[(rd + o + X_TH1) * L + b] = w
            pel += u * i
            loss += r * i * i + bm * w * w + tg * ed - c * es * ed
            tgs = tgs + tg if ch == 1 else tg
        fr = M[R_FR * L + b]
        M[(rd + X_WL) * L + b] = (tgs - fr) / M[(R_P + P_JL) * L + b]
        M[(rd + X_THL) * L + b] = wl
        M[(rd + X_EEL) * L + b] = pel
        M[(rd + X_ELOSS) * L + b] = loss + fr * wl



@njit(cache=True, error_model="numpy")
def advance_lanes(M, period, substeps):
    """:func:`advance` for every lane: the state in rows R_X.., held references in R_W1, R_W2."""
    L = LANES
    h = period / substeps
    for _ in range(substeps):
        for j in range(N_STATE * L):
            M[R_T * L + j] = M[R_X * L + j]
        derivatives_lanes(M, R_K1)
        for j in range(N_STATE * L):
            M[R_T * L + j] = M[R_X * L + j] + 0.5 * h * M[R_K1 * L + j]
        derivatives_lanes(M, R_K2)
        for j in range(N_STATE * L):
            M[R_T * L + j] = M[R_X * L + j] + 0.5 * h * M[R_K2 * L + j]
        derivatives_lanes(M, R_K3)
        for j in range(N_STATE * L):
            M[R_T * L + j] = M[R_X * L + j] + h * M[R_K3 * L + j]
        derivatives_lanes(M, R_K4)
        for j in range(N_STATE * L):
            M[R_X * L + j] += h / 6.0 * (M[R_K1 * L + j] + 2.0 * M[R_K2 * L + j] + 2.0 * M[R_K3 * L + j]
                                         + M[R_K4 * L + j])


@njit(cache=True, error_model="numpy")
def outputs_lanes(M):
    """:func:`outputs` for every lane into rows R_O..R_O+5 (tau_g1, tau_g2, u1, u2, i_ref1, i_ref2)."""
    L = LANES
    for b in range(L):
        p_thl = M[(R_X + X_THL) * L + b]
        p_wl = M[(R_X + X_WL) * L + b]
        n = M[(R_P + P_N) * L + b]
        h = M[(R_P + P_HALFGAP) * L + b]
        c = M[(R_P + P_C) * L + b]
        d = M[(R_P + P_D) * L + b]
        for ch in range(2):
            o = 4 * ch
            e = M[(R_X + o + X_TH1) * L + b] / n - p_thl
            w = M[(R_X + o + X_W1) * L + b]
            ed = w / n - p_wl
            tg = 0.0
            if e > h:
                tg = c * (e - h) + d * ed
                tg = tg if tg > 0.0 else 0.0
            elif e < -h:
                tg = c * (e + h) + d * ed
                tg = tg if tg < 0.0 else 0.0
            i_ref = M[(R_P + P_KS) * L + b] * (M[(R_W1 + ch) * L + b] - w)
            imax = M[(R_P + P_IMAX) * L + b]
            if i_ref > imax:
                i_ref = imax
            elif i_ref < -imax:
                i_ref = -imax
            u = M[(R_P + P_KP) * L + b] * (i_ref - M[(R_X + o + X_I1) * L + b]) + M[(R_X + o + X_XC1) * L + b]
            umax = M[(R_P + P_UMAX) * L + b]
            if u > umax:
                u = umax
            elif u < -umax:
                u = -umax
            M[(R_O + ch) * L + b] = tg
            M[(R_O + 2 + ch) * L + b] = u
            M[(R_O + 4 + ch) * L + b] = i_ref
