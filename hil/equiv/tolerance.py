"""Tolerances of the integer board against the float reference, and judging signals by them.

Each output is judged against

    tol = max(abs_tol, rel_tol * |reference|)        (MATLAB / Simulink style)

whose terms come from the error-bound analysis in docs/fixed-point.md
(:func:`tolerance_spec`): they depend only on the realised coefficients, the formats and the
declared input ranges (|theta| <= half a turn, run length), never on the results being
judged.  :class:`SignalResult` accumulates the errors of one signal over many runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_model.board_q import BoardCoeffs, CompileReport
from firmware_model.design import COMP_BIAS, COMP_CROSS, COMP_CROSSFADE, COMP_ENVFADE, COMP_FADE

from hil.params import Params

__all__ = ["U", "SIGNALS", "Tolerance", "tolerance_spec", "SignalResult", "phys_units", "new_results"]

U = 2.0 ** -53            # unit roundoff of float64
#: signals judged in open loop, with their integer unit
SIGNALS = ("theta", "v", "w1", "w2")


@dataclass(frozen=True)
class Tolerance:
    """tol = max(abs_tol, rel_tol * |ref|) for one signal, in its integer unit (LSB), with the bound's terms."""
    signal: str
    unit: str
    abs_tol: float
    rel_tol: float
    terms: dict = field(default_factory=dict)

    def of(self, ref: np.ndarray) -> np.ndarray:
        return np.maximum(self.abs_tol, self.rel_tol * np.abs(ref))


def tolerance_spec(coeffs: BoardCoeffs, report: CompileReport, n_steps: int, c_max: int) -> dict:
    """Error bounds of the integer model against the float reference (docs/fixed-point.md, section 5).

    Declared input ranges: |theta| <= H = 2^(b-1) counts, |guidance| <= c_max counts,
    run length <= n_steps.  Units: counts for theta and v, speed words for w1, w2.
    """
    b = coeffs.bits
    H = float(1 << (b - 1))
    q = 2.0 ** -coeffs.frac                                   # one LSB of A [counts]
    X = report["x_max"].realised
    # float64 evaluation allowance of the reference (first-order rounding-error bounds)
    eps_theta = 8 * U * (2.0 * c_max + 2.0 * H + 1.0)        # conversion counts -> rad, difference, wrap
    eps_x = 2 * n_steps * U * X                               # K additions of ki*theta into |x| <= X
    # integrator: coefficient error accumulated over the run, clamp level error, rounding x to A
    dki = abs(report["ki"].abs_error)
    dX = abs(report["x_max"].abs_error)
    e_x = dki * n_steps * H + dX
    e_v = e_x + 0.5 * q + eps_theta + eps_x
    terms_v = {"ki_error*K*H": dki * n_steps * H, "x_max_error": dX, "round_x_to_A": 0.5 * q,
               "float_eval": eps_theta + eps_x}
    V = H + X + 1.0                                           # |v| bound
    spec = {"theta": Tolerance("theta", "counts", eps_theta, 0.0, {"float_eval": eps_theta}),
            "v": Tolerance("v", "counts", e_v, 0.0, terms_v)}
    for i, ch in ((1, "w1"), (2, "w2")):
        spec[ch] = _word_tolerance(coeffs, report, i, e_v, V, q)
    return spec


def _word_tolerance(coeffs: BoardCoeffs, report: CompileReport, i: int, e_v: float, V: float,
                    q: float) -> Tolerance:
    """Tolerance of speed word w<i> [words]: 0.5 (rounding) + G e_th + dG th_lin + float evaluation."""
    G = report["gain"].realised * 2.0 ** coeffs.frac          # words per count (realised)
    dG = abs(report["gain"].abs_error) * 2.0 ** coeffs.frac
    e_th, terms = _bcd_error(coeffs, report, i, e_v, V, q)
    th_lin = coeffs.word_max / G                              # |th| beyond this is clipped on both sides
    eps_w = 8 * U * (coeffs.word_max + G * V)
    abs_tol = 0.5 + G * e_th + dG * th_lin + eps_w
    terms.update({"output_rounding": 0.5, "G*e_th": G * e_th, "gain_error*th_lin": dG * th_lin,
                  "float_eval_w": eps_w})
    return Tolerance(f"w{i}", "words", abs_tol, dG / G, terms)


def _bcd_error(coeffs: BoardCoeffs, report: CompileReport, i: int, e_v: float, V: float,
               q: float) -> tuple[float, dict]:
    """Bound on |th<i>_fix - th<i>_ref| [counts] after the BCD, with its terms."""
    terms: dict = {}
    if coeffs.mode == COMP_CROSS:
        a = report[f"a{i}"].requested
        aq = report[f"a{i}"].realised
        da = abs(report[f"a{i}"].abs_error)
        R = 2.0 * V
        e_lag = e_v + da * R / a + (aq / a + 1.0) * 0.5 * q + 4 * U * R / a
        e_th = e_v + e_lag
        terms.update({"e_v (p or n)": e_v, "lag: e_v": e_v, "lag: a_error*R/a": da * R / a,
                      "lag: rounding (a'/a+1) q/2": (aq / a + 1.0) * 0.5 * q, "lag: float_eval": 4 * U * R / a})
    elif coeffs.mode == COMP_BIAS:
        e_th = e_v + abs(report["delta"].abs_error)
        terms.update({"e_v": e_v, "delta_error": abs(report["delta"].abs_error)})
    elif coeffs.mode in (COMP_FADE, COMP_ENVFADE):
        e_th, t_f = _fade_error(coeffs, report, e_v, V, q)
        terms.update(t_f)
    elif coeffs.mode == COMP_CROSSFADE:
        e_th, t_f = _crossfade_error(report, e_v, V, q)
        terms.update(t_f)
    else:
        e_th = e_v
        terms["e_v"] = e_v
    return e_th, terms


def _lag_error(report: CompileReport, name: str, e_in: float, R: float, q: float) -> tuple[float, dict]:
    """The cross scheme's lag bound: e_in + da R / a + (a'/a + 1) q/2 + float evaluation (input range R)."""
    a, aq, da = report[name].requested, report[name].realised, abs(report[name].abs_error)
    t = {f"{name}: a_error*R/a": da * R / a, f"{name}: rounding (a'/a+1) q/2": (aq / a + 1.0) * 0.5 * q,
         f"{name}: float_eval": 4 * U * R / a}
    return e_in + sum(t.values()), t


def _crossfade_error(report: CompileReport, e_v: float, V: float, q: float) -> tuple[float, dict]:
    """Bound on |th_fix - th_ref| [counts] for crossfade (docs/compensators.md).

    th1 = p + min(y1, 0) + b: e_v + e_lag (lag of v, R = 2V) + e_b.  The peak envelope E (max with a
    decaying lag, both 1-Lipschitz; input and state in [0, V]) has the lag bound e_E with R = V; w = max(v_f, r E): e_w = r e_E + dr V + q/2 + dv_f.
    b = delta (w - min(a, w)) / w has slopes <= delta / w <= k_f in a and in w, 1 in delta; the ratio is
    computed from operands cut to 15 bits (each off by < 1 in 2^14) into u in 2^-16 steps, then rounded:
    e_b = k_f (e_v + e_w) + d_delta + delta (2^-13 + 2^-16) + q/2 + float evaluation.
    """
    e_lag, terms = _lag_error(report, "a1", e_v, 2.0 * V, q)
    e_env, t_e = _lag_error(report, "a_E", e_v, V, q)        # input 0 (decay) or |v|, state in [0, V]: R = V
    terms.update(t_e)
    r, dr = report["r_f"].realised, abs(report["r_f"].abs_error)
    e_w = r * e_env + dr * V + 0.5 * q + abs(report["v_f"].abs_error)
    kf = max(report["k_f"].requested, report["k_f"].realised)
    e_ratio = report["delta"].realised * (2.0 ** -13 + 2.0 ** -16)    # (w - m)/w from 15-bit operands, u in 2^-16
    e_b = kf * (e_v + e_w) + abs(report["delta"].abs_error) + e_ratio + 0.5 * q + 8 * U * V
    terms.update({"e_v": e_v, "lag: e_lag": e_lag, "envelope e_E": e_env, "width e_w": e_w,
                  "bias: k_f*(e_v+e_w)": kf * (e_v + e_w), "bias: delta_error": abs(report["delta"].abs_error),
                  "bias: ratio delta*(2^-13+2^-16)": e_ratio, "bias: rounding q/2": 0.5 * q,
                  "bias: float_eval": 8 * U * V})
    return e_v + e_lag + e_b, terms


def _fade_error(coeffs: BoardCoeffs, report: CompileReport, e_v: float, V: float, q: float) -> tuple[float, dict]:
    """Bound on |th_fix - th_ref| [counts] for fade / envfade (docs/fixed-point.md, fade bias).

    b = k_f (v_f - min(a, v_f)) is k_f-Lipschitz in a (a = |v|, or its envelope) and in v_f, and
    k_f (v_f - min) <= k_f v_f: e_b = k_f (e_a + dv_f) + dk_f v_f + q/2 (rounding) + float evaluation.
    e_a = e_v for fade; for envfade the lag bound of the cross scheme with input range R = 2 V.
    """
    kf = report["k_f"].realised
    dkf = abs(report["k_f"].abs_error)
    vf = report["v_f"].requested
    dvf = abs(report["v_f"].abs_error)
    terms = {"e_v": e_v}
    e_a = e_v
    if coeffs.mode == COMP_ENVFADE:
        a = report["a_f"].requested
        aq = report["a_f"].realised
        da = abs(report["a_f"].abs_error)
        R = 2.0 * V
        e_a = e_v + da * R / a + (aq / a + 1.0) * 0.5 * q + 4 * U * R / a
        terms.update({"envelope: a_error*R/a": da * R / a, "envelope: rounding (a'/a+1) q/2": (aq / a + 1.0) * 0.5 * q,
                      "envelope: float_eval": 4 * U * R / a})
    e_b = kf * (e_a + dvf) + dkf * vf + 0.5 * q + 4 * U * (kf * vf + V)
    terms.update({"fade: k_f*(e_a+dv_f)": kf * (e_a + dvf), "fade: k_f_error*v_f": dkf * vf,
                  "fade: rounding q/2": 0.5 * q, "fade: float_eval": 4 * U * (kf * vf + V)})
    return e_v + e_b, terms


@dataclass
class SignalResult:
    """Errors of one signal (integer unit) accumulated over runs: max, rms, the worst tolerance ratio and where."""
    signal: str
    unit: str
    phys_unit: str
    phys_per_lsb: float
    abs_tol: float
    rel_tol: float
    max_err: float = 0.0
    rms_err: float = 0.0
    worst_ratio: float = 0.0
    worst: dict = field(default_factory=dict)
    n: int = 0
    _sq: float = 0.0

    @property
    def passed(self) -> bool:
        return self.worst_ratio <= 1.0

    def add(self, where: str, ref: np.ndarray, fix: np.ndarray, tol: Tolerance, t: np.ndarray, inputs: dict) -> None:
        err = fix - ref
        ae = np.abs(err)
        ratio = ae / tol.of(ref)
        k = int(np.argmax(ratio))
        self._sq += float(np.sum(err ** 2))
        self.n += len(err)
        self.rms_err = math.sqrt(self._sq / self.n)
        m = float(ae.max())
        self.max_err = max(self.max_err, m)
        if ratio[k] >= self.worst_ratio:
            self.worst_ratio = float(ratio[k])
            self.worst = {"run": where, "k": k, "t_s": float(t[k]), "err": float(err[k]), "ref": float(ref[k]),
                          "fix": float(fix[k]), "tol": float(tol.of(ref[k:k + 1])[0]),
                          **{nm: int(v[k]) for nm, v in inputs.items()}}

    def to_dict(self) -> dict:
        return {"unit": self.unit, "phys_unit": self.phys_unit, "abs_tol": self.abs_tol, "rel_tol": self.rel_tol,
                "max_err": self.max_err, "max_err_phys": self.max_err * self.phys_per_lsb,
                "rms_err": self.rms_err, "rms_err_phys": self.rms_err * self.phys_per_lsb,
                "worst_ratio": self.worst_ratio, "worst": self.worst, "samples": self.n, "pass": self.passed}


def phys_units(params: Params) -> dict:
    """signal -> (physical unit, physical units per LSB): mdeg per count, rpm per speed word."""
    mdeg_per_count = params.interface.load_lsb_rad * 180e3 / math.pi
    rpm_per_word = params.speed_word_lsb * 60.0 / (2 * math.pi)
    return {"theta": ("mdeg", mdeg_per_count), "v": ("mdeg", mdeg_per_count),
            "w1": ("rpm", rpm_per_word), "w2": ("rpm", rpm_per_word)}


def new_results(spec: dict, params: Params, signals=SIGNALS) -> dict:
    """One empty :class:`SignalResult` per signal, with the tolerances of ``spec``."""
    ph = phys_units(params)
    return {s: SignalResult(s, spec[s].unit, ph[s][0], ph[s][1], spec[s].abs_tol, spec[s].rel_tol) for s in signals}
