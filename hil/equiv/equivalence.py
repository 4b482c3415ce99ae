"""Fixed-vs-float equivalence: the integer board against the float reference.

Open loop: both controllers get the same encoder counts (the float reference as
rad: ``counts * 2 pi / 2^b``, the load count unwrapped to ``c - theta`` with the
integer model's theta), and each output is judged against a tolerance

    tol = max(abs_tol, rel_tol * |reference|)        (MATLAB / Simulink style)

whose terms come from the error-bound analysis in docs/fixed-point.md
(:func:`tolerance_spec`): they depend only on the realised coefficients, the
formats and the declared input ranges (|theta| <= half a turn, run length), never
on the results being judged.

Closed loop: each board drives its own copy of the float plant
(:func:`hil.sim.loop.run_loop`).  The fixed-point loop is judged (a) sample by sample
against the float reference fed with *its* encoder counts (the shadow check:
same tolerance as open loop) and (b) as trajectories and drive metrics against
the float loop, within the envelope that a bounded speed-word disturbance of
the shadow tolerance produces in the float loop (:func:`closed_loop`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from firmware_model.board_q import COUNTERS, BoardCoeffs, CompileReport, board_init, board_step, compile_board
from firmware_model.design import COMP_BIAS, COMP_CROSS, COMP_ENVFADE, COMP_FADE
from firmware_model.reference import ReferenceController

from hil.params import SPEED_WORD_FULLSCALE, SPEED_WORD_MAX, Params

U = 2.0 ** -53            # unit roundoff of float64
#: signals judged in open loop, with their integer unit
SIGNALS = ("theta", "v", "w1", "w2")
UNITS = {"theta": "counts", "v": "counts", "w1": "words", "w2": "words"}


# ====================================================================== compile from Params
def compile_params(params: Params) -> tuple[BoardCoeffs, CompileReport]:
    """compile_board with the plant's N, omega_rated and the interface's encoder and word scaling."""
    return compile_board(params.controller, params.plant.gear_ratio, params.plant.omega_rated,
                         params.interface.load_encoder_bits, speed_word_fullscale=SPEED_WORD_FULLSCALE,
                         speed_word_max=SPEED_WORD_MAX)


def reference_for(params: Params) -> ReferenceController:
    """The float reference with the SAME speed limit as the board: omega_max = SPEED_WORD_MAX LSB."""
    return ReferenceController(params.controller, params.plant.gear_ratio,
                               SPEED_WORD_MAX * params.speed_word_lsb)


# ====================================================================== tolerance specification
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
    G = report["gain"].realised * 2.0 ** coeffs.frac          # words per count (realised)
    dG = abs(report["gain"].abs_error) * 2.0 ** coeffs.frac
    spec = {"theta": Tolerance("theta", "counts", eps_theta, 0.0, {"float_eval": eps_theta}),
            "v": Tolerance("v", "counts", e_v, 0.0, terms_v)}
    for i, ch in ((1, "w1"), (2, "w2")):
        terms = {}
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
        else:
            e_th = e_v
            terms["e_v"] = e_v
        th_lin = coeffs.word_max / G                          # |th| beyond this is clipped on both sides
        eps_w = 8 * U * (coeffs.word_max + G * V)
        abs_tol = 0.5 + G * e_th + dG * th_lin + eps_w
        terms.update({"output_rounding": 0.5, "G*e_th": G * e_th, "gain_error*th_lin": dG * th_lin,
                      "float_eval_w": eps_w})
        spec[ch] = Tolerance(ch, "words", abs_tol, dG / G, terms)
    return spec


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


# ====================================================================== stimuli (open loop)
@dataclass
class Stimulus:
    """Open-loop input sequences: guidance c (multi-turn int32 counts) and load encoder l (raw counts)."""
    name: str
    c: np.ndarray
    l: np.ndarray


def _int32_wrap(x: np.ndarray) -> np.ndarray:
    """Multi-turn guidance as the host sends it: an int32 that wraps around (2^b divides 2^32)."""
    return ((np.asarray(x, dtype=np.int64) + (1 << 31)) % (1 << 32)) - (1 << 31)


def _from_error(name: str, c: np.ndarray, theta: np.ndarray, bits: int) -> Stimulus:
    c = _int32_wrap(c)
    theta = np.asarray(theta, dtype=np.int64)
    half = 1 << (bits - 1)
    if np.any(theta < -half + 1) or np.any(theta > half - 1):
        raise ValueError(f"stimulus {name}: theta beyond +-(2^{bits - 1} - 1) (the exact half-turn tie is "
                         f"excluded: its float wrap is ill-conditioned, see docs/fixed-point.md)")
    l = (c - theta) % (1 << bits)
    return Stimulus(name, c, l)


def open_loop_stimuli(params: Params, level: str = "default", seed: int = 1) -> list[Stimulus]:
    """Harmonics (several amplitudes x frequencies), steps, ramps, chirps, reversal-heavy random
    walks and values near every range limit.  ``level`` in quick | default | full sets the length."""
    bits = params.interface.load_encoder_bits
    Ts = params.controller.Ts
    M, H = 1 << bits, 1 << (bits - 1)
    n = {"quick": 1500, "default": 4000, "full": 20000}[level]
    t = np.arange(n) * Ts
    cpr = M / (2 * math.pi)
    rng = np.random.default_rng(seed)
    g = params.guidance
    guid = np.round(g.amplitude * np.sin(g.omega_rad_s * t) * cpr).astype(np.int64)
    out = []
    amps = (500, 5000, 50000) if level != "quick" else (500, 50000)
    freqs = (0.2, 5.0, 50.0) if level != "quick" else (0.2, 50.0)
    for A in amps:
        for w in freqs:
            th = np.round(A * np.sin(w * t)).astype(np.int64)
            out.append(_from_error(f"harmonic A={A} w={w}", guid + 3 * M, th, bits))
    # steps (both signs, small and large, through zero)
    seq = np.array([0, 1000, -1000, 50000, -50000, 7, -7, 0, 200000, -200000])
    th = seq[(np.arange(n) * len(seq)) // n]
    out.append(_from_error("steps", guid, th, bits))
    # ramps: triangle through zero, +-60000 counts
    tri = 60000 * (2 * np.abs(2 * (t / (n * Ts / 3) % 1.0) - 1.0) - 1.0)
    out.append(_from_error("ramps", guid - 5 * M, np.round(tri).astype(np.int64), bits))
    # chirp 0.1 .. 100 rad/s
    w0, w1 = 0.1, 100.0
    ph = w0 * t + (w1 - w0) * t ** 2 / (2 * t[-1])
    out.append(_from_error("chirp", guid, np.round(5000 * np.sin(ph)).astype(np.int64), bits))
    # reversal-heavy random walks: the error's velocity flips sign at random (telegraph)
    for j in range(1 if level == "quick" else 3):
        flips = rng.random(n) < 0.02
        sign = np.where(np.cumsum(flips) % 2 == 0, 1, -1)
        vel = sign * rng.integers(0, 400, n)
        th = np.clip(np.cumsum(vel), -80000, 80000)
        out.append(_from_error(f"random walk {j}", guid + rng.integers(-100, 100) * M, th, bits))
    # near every range limit: |theta| at half a turn - 1, guidance near and across the int32 wrap,
    # load encoder at 0 and 2^b - 1, alternating sign (output clip, integrator clamp both ways)
    lim = np.array([H - 1, -(H - 1), H - 2, -(H - 2), 1, -1, 0, H // 2, -(H // 2)])
    th = lim[(np.arange(n) * len(lim)) // n]
    c_wrap = (1 << 31) - 1 - n // 2 + np.arange(n) * 1         # crosses INT32_MAX -> INT32_MIN
    out.append(_from_error("limits: half turn, int32 wrap", c_wrap, th, bits))
    c0 = np.where(np.arange(n) % 2 == 0, 0, M - 1)             # guidance such that l = 0 / 2^b-1 exactly
    out.append(_from_error("limits: encoder 0 and 2^b-1", c0 + (np.arange(n) % 3 - 1), np.arange(n) % 3 - 1, bits))
    return out


# ====================================================================== running both boards
@dataclass
class OpenLoopRun:
    name: str
    c: np.ndarray
    l: np.ndarray
    ref: dict           # signal -> float array (in the integer unit)
    fix: dict           # signal -> int array
    counters: dict


def run_open_loop(stim: Stimulus, params: Params, coeffs: BoardCoeffs) -> OpenLoopRun:
    """Feed the same counts to the integer board and the float reference; collect the signals."""
    bits = coeffs.bits
    lsb = params.interface.load_lsb_rad
    cpr = 1.0 / lsb
    wl = params.speed_word_lsb
    st = board_init(coeffs)
    ref = reference_for(params)
    n = len(stim.c)
    fix = {s: np.empty(n, dtype=np.int64) for s in SIGNALS}
    flt = {s: np.empty(n) for s in SIGNALS}
    A = float(1 << coeffs.frac)
    for k in range(n):
        c, l = int(stim.c[k]), int(stim.l[k])
        w1, w2 = board_step(st, coeffs, c, l)
        fix["theta"][k], fix["v"][k], fix["w1"][k], fix["w2"][k] = st.theta, st.v, w1, w2
        l_unw = c - st.theta                                   # the load count unwrapped consistently
        f1, f2 = ref.step(c * lsb, l_unw * lsb)
        flt["theta"][k], flt["v"][k], flt["w1"][k], flt["w2"][k] = ref.theta * cpr, ref.v * cpr, f1 / wl, f2 / wl
    fix_f = {"theta": fix["theta"].astype(float), "v": fix["v"] / A, "w1": fix["w1"].astype(float),
             "w2": fix["w2"].astype(float)}
    return OpenLoopRun(stim.name, stim.c, stim.l, flt, fix_f, st.counters())


# ====================================================================== judging
@dataclass
class SignalResult:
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


def _phys(params: Params) -> dict:
    mdeg_per_count = params.interface.load_lsb_rad * 180e3 / math.pi
    rpm_per_word = params.speed_word_lsb * 60.0 / (2 * math.pi)
    return {"theta": ("mdeg", mdeg_per_count), "v": ("mdeg", mdeg_per_count),
            "w1": ("rpm", rpm_per_word), "w2": ("rpm", rpm_per_word)}


def _new_results(spec: dict, params: Params, signals=SIGNALS) -> dict:
    ph = _phys(params)
    return {s: SignalResult(s, spec[s].unit, ph[s][0], ph[s][1], spec[s].abs_tol, spec[s].rel_tol) for s in signals}


def _sum_counters(total: dict, c: dict) -> None:
    for k, v in c.items():
        total[k] = total.get(k, 0) + v


def open_loop(params: Params, level: str = "default", coeffs: BoardCoeffs | None = None) -> dict:
    """Run every open-loop stimulus through both boards and judge theta, v, w1, w2.

    ``coeffs`` replaces the compiled coefficients (fault injection in tests); the
    tolerances are always those of the correctly compiled design.
    """
    good, report = compile_params(params)
    coeffs = coeffs or good
    stims = open_loop_stimuli(params, level)
    n_max = max(len(s.c) for s in stims)
    c_max = int(max(np.abs(s.c).max() for s in stims))
    spec = tolerance_spec(coeffs, report, n_max, c_max)
    res = _new_results(spec, params)
    counters: dict = {}
    per_run = []
    Ts = params.controller.Ts
    for s in stims:
        run = run_open_loop(s, params, coeffs)
        t = np.arange(len(s.c)) * Ts
        for sig in SIGNALS:
            res[sig].add(s.name, run.ref[sig], run.fix[sig], spec[sig], t, {"phi_c_counts": s.c, "phi_l_counts": s.l})
        _sum_counters(counters, run.counters)
        per_run.append({"name": s.name, "steps": len(s.c), "counters": run.counters,
                        "max_err": {sig: float(np.max(np.abs(run.fix[sig] - run.ref[sig]))) for sig in SIGNALS}})
    return {"signals": res, "spec": spec, "counters": counters, "runs": per_run,
            "declared": {"n_steps_max": n_max, "theta_max_counts": (1 << (coeffs.bits - 1)) - 1,
                         "guidance_max_counts": c_max}}


# ====================================================================== batch sweep (vectorised)
def _ref_batch_kernel():
    from numba import njit

    from firmware_model import reference
    step = njit(cache=True)(reference.controller_step)

    @njit(cache=True)
    def run(c, l_unw, lsb, wl, mode, ki_ts, x_max, delta, a1, a2, gain, w_max, vf, kf, af, w1, w2):
        n, B = c.shape
        for j in range(B):
            x = 0.0
            y1 = 0.0
            y2 = 0.0
            for i in range(n):
                f1, f2, x, y1, y2, th, v = step(c[i, j] * lsb, l_unw[i, j] * lsb, x, y1, y2, mode, ki_ts,
                                                x_max, delta, a1, a2, gain, w_max, vf, kf, af)
                w1[i, j] = f1 / wl
                w2[i, j] = f2 / wl
    return run


_REF_BATCH = None


def sweep(params: Params, batch: int = 256, n_steps: int = 2000, seed: int = 7) -> dict:
    """Many reversal-heavy random walks at once: the numpy batch path (bit-identical to the scalar
    board, tests/test_board_q_vec.py) against the numba-compiled float reference step."""
    global _REF_BATCH
    from firmware_model.board_q_vec import batch_run
    coeffs, report = compile_params(params)
    bits = coeffs.bits
    M, H = 1 << bits, 1 << (bits - 1)
    rng = np.random.default_rng(seed)
    flips = rng.random((n_steps, batch)) < 0.02
    sign = np.where(np.cumsum(flips, axis=0) % 2 == 0, 1, -1)
    scale = rng.choice([30, 300, 3000, 30000], batch)
    th = np.clip(np.cumsum(sign * (rng.integers(0, 2 ** 20, (n_steps, batch)) % (scale + 1)), axis=0),
                 -(H - 1), H - 1)
    c = _int32_wrap(rng.integers(-2 ** 31, 2 ** 31, batch)[None, :] + np.cumsum(rng.integers(-50, 50, (n_steps, batch)),
                                                                               axis=0))
    l = (c - th) % M
    t0 = time.perf_counter()
    out = batch_run(coeffs, c, l)
    t_int = time.perf_counter() - t0
    th_int = ((c - l + H) % M) - H
    if _REF_BATCH is None:
        _REF_BATCH = _ref_batch_kernel()
    rc = reference_for(params).coeffs
    w1 = np.empty((n_steps, batch))
    w2 = np.empty((n_steps, batch))
    t0 = time.perf_counter()
    _REF_BATCH(c.astype(np.float64), (c - th_int).astype(np.float64), params.interface.load_lsb_rad,
               params.speed_word_lsb, *rc.as_tuple(), w1, w2)
    t_flt = time.perf_counter() - t0
    spec = tolerance_spec(coeffs, report, n_steps, int(np.abs(c).max()))
    res = _new_results(spec, params, ("w1", "w2"))
    t = np.arange(n_steps) * params.controller.Ts
    for j in range(batch):
        inputs = {"phi_c_counts": c[:, j], "phi_l_counts": l[:, j]}
        res["w1"].add(f"sweep walk {j}", w1[:, j], out["w1"][:, j].astype(float), spec["w1"], t, inputs)
        res["w2"].add(f"sweep walk {j}", w2[:, j], out["w2"][:, j].astype(float), spec["w2"], t, inputs)
    cnt = {name: int(out["state"].counters[:, i].sum()) for i, name in enumerate(COUNTERS)}
    return {"signals": res, "counters": cnt, "sample_steps": n_steps * batch,
            "int_rate": n_steps * batch / t_int, "float_rate": n_steps * batch / t_flt}


# ====================================================================== closed loop
def _int_board_callable(params: Params, coeffs: BoardCoeffs):
    st = board_init(coeffs)
    wl = params.speed_word_lsb

    def step(cc: int, cl: int) -> tuple[float, float]:
        w1, w2 = board_step(st, coeffs, cc, cl)
        step.words.append((cc, cl, w1, w2))
        return w1 * wl, w2 * wl
    step.state = st
    step.words = []
    return step


def _float_board_callable(params: Params, bias_words: float = 0.0, sign_of_theta: bool = False):
    ref = reference_for(params)
    lsb = params.interface.load_lsb_rad
    bits = params.interface.load_encoder_bits
    h, m = 1 << (bits - 1), (1 << bits) - 1
    wl = params.speed_word_lsb
    wmax = SPEED_WORD_MAX * wl

    def step(cc: int, cl: int) -> tuple[float, float]:
        th = ((cc - cl + h) & m) - h                       # unwrap the load count like the board does
        w1, w2 = ref.step(cc * lsb, (cc - th) * lsb)
        d = bias_words * wl * ((1.0 if th >= 0 else -1.0) if sign_of_theta else 1.0)
        return min(max(w1 + d, -wmax), wmax), min(max(w2 + d, -wmax), wmax)
    step.ref = ref
    return step


CL_SIGNALS = ("phi_load", "w1_ref", "w2_ref")
CL_METRICS = ("err_rms_mdeg", "err_max_mdeg", "eta_el", "opp_fraction")


def closed_loop(params: Params, n_steps: int | None = None) -> dict:
    """Closed-loop equivalence on the float plant (needs hil.sim.loop.run_loop and hil.sim.metrics)."""
    from hil.sim import metrics as mx
    from hil.sim.loop import run_loop

    coeffs, report = compile_params(params)
    wl = params.speed_word_lsb
    lsb = params.interface.load_lsb_rad
    fixb = _int_board_callable(params, coeffs)
    tr_fix = run_loop(params, fixb, n_steps)
    n = len(tr_fix.t)
    words = np.array(fixb.words, dtype=np.int64)
    c_max = int(np.abs(words[:, 0]).max())
    spec = tolerance_spec(coeffs, report, n, c_max)
    # (a) shadow: the float reference on the fixed-point loop's own encoder counts
    from hil.equiv.replay import replay
    shadow = replay(params, words[:, 0], words[:, 1], integer=False, coeffs=coeffs).reference / wl
    res = _new_results(spec, params, ("w1", "w2"))
    t = tr_fix.t
    inputs = {"phi_c_counts": words[:, 0], "phi_l_counts": words[:, 1]}
    res["w1"].add("closed loop shadow", shadow[:, 0], words[:, 2].astype(float), spec["w1"], t, inputs)
    res["w2"].add("closed loop shadow", shadow[:, 1], words[:, 3].astype(float), spec["w2"], t, inputs)
    # (b) two plants: the float loop, and its envelope under a bounded speed-word disturbance
    tol_w = max(spec["w1"].abs_tol, spec["w2"].abs_tol)
    tr_flt = run_loop(params, _float_board_callable(params), n)
    env_runs = [run_loop(params, _float_board_callable(params, d, sg), n)
                for d, sg in ((tol_w, False), (-tol_w, False), (tol_w, True), (-tol_w, True))]
    met_fix, met_flt = mx.drive_metrics(tr_fix), mx.drive_metrics(tr_flt)
    met_env = [mx.drive_metrics(r) for r in env_runs]
    traj = {}
    scale = {"phi_load": (1.0 / lsb, "counts"), "w1_ref": (1.0 / wl, "words"), "w2_ref": (1.0 / wl, "words")}
    for sig in CL_SIGNALS:
        f, u = scale[sig]
        a, b = getattr(tr_fix, sig) * f, getattr(tr_flt, sig) * f
        env = max(float(np.max(np.abs(getattr(r, sig) * f - b))) for r in env_runs)
        floor = 1.0 if sig == "phi_load" else tol_w             # one encoder count / the shadow tolerance
        tol = env + floor
        err = np.abs(a - b)
        k = int(np.argmax(err))
        traj[sig] = {"unit": u, "max_err": float(err[k]), "rms_err": float(np.sqrt(np.mean(err ** 2))),
                     "tol": tol, "envelope": env, "floor": floor, "worst": {"k": k, "t_s": float(t[k])},
                     "pass": bool(err[k] <= tol)}
    mets = {}
    n_win = int(np.count_nonzero(mx.steady_window(tr_flt)))
    floors = {"err_rms_mdeg": lsb * 180e3 / math.pi, "err_max_mdeg": lsb * 180e3 / math.pi,  # one count
              "eta_el": 0.0, "opp_fraction": 1.0 / n_win}                                    # one sample
    for key in CL_METRICS:
        env = max(abs(e[key] - met_flt[key]) for e in met_env)
        d = abs(met_fix[key] - met_flt[key])
        tol = env + floors[key]
        mets[key] = {"fixed": met_fix[key], "float": met_flt[key], "diff": d, "tol": tol, "envelope": env,
                     "floor": floors[key], "pass": bool(d <= tol)}
    return {"signals": res, "spec": spec, "counters": fixb.state.counters(), "trajectories": traj,
            "metrics": mets, "steps": n}


# ====================================================================== the whole check
def run_equivalence(params: Params, level: str = "default", closed: bool = True) -> dict:
    """Open loop (+ closed loop) equivalence; returns a JSON-ready dict with top-level ``pass``."""
    t0 = time.perf_counter()
    coeffs, report = compile_params(params)
    ol = open_loop(params, level)
    out = {"level": level, "compile": {"formats": report.formats, "coefficients": {
        e.name: {"requested": e.requested, "realised": e.realised, "format": e.fmt, "abs_error": e.abs_error,
                 "rel_error": e.rel_error} for e in report.entries}},
        "open_loop": {"signals": {k: v.to_dict() for k, v in ol["signals"].items()},
                      "tolerance_terms": {k: v.terms for k, v in ol["spec"].items()},
                      "declared_ranges": ol["declared"], "counters": ol["counters"], "runs": ol["runs"]}}
    from hil.equiv.range_analysis import analyse, summary
    ra = summary(analyse(coeffs))
    out["range_analysis"] = ra
    ok = all(v.passed for v in ol["signals"].values()) and ra["ok"]
    if level != "quick":
        B, n = (256, 2000) if level == "default" else (4096, 5000)
        sw = sweep(params, B, n)
        out["sweep"] = {"batch": B, "steps": n, "signals": {k: v.to_dict() for k, v in sw["signals"].items()},
                        "counters": sw["counters"], "int_sample_steps_per_s": sw["int_rate"],
                        "float_sample_steps_per_s": sw["float_rate"]}
        ok = ok and all(v.passed for v in sw["signals"].values())
    if closed:
        n = {"quick": 2000, "default": 20000, "full": None}[level]
        cl = closed_loop(params, n)
        out["closed_loop"] = {"steps": cl["steps"], "shadow": {k: v.to_dict() for k, v in cl["signals"].items()},
                              "trajectories": cl["trajectories"], "metrics": cl["metrics"],
                              "counters": cl["counters"]}
        ok = ok and all(v.passed for v in cl["signals"].values()) \
            and all(v["pass"] for v in cl["trajectories"].values()) and all(v["pass"] for v in cl["metrics"].values())
    out["wall_time_s"] = time.perf_counter() - t0
    out["pass"] = bool(ok)
    return out


def format_report(res: dict) -> str:
    """Human-readable summary of :func:`run_equivalence`'s result."""
    L = [f"equivalence ({res['level']}): integer board vs float reference"]
    L.append("compile:")
    for name, c in res["compile"]["coefficients"].items():
        L.append(f"  {name:<6} requested {c['requested']:.10g}  realised {c['realised']:.10g}  "
                 f"({c['format']}; rel err {c['rel_error']:.2e})")
    ol = res["open_loop"]
    d = ol["declared_ranges"]
    L.append(f"open loop: {len(ol['runs'])} stimuli, <= {d['n_steps_max']} steps each, |theta| <= "
             f"{d['theta_max_counts']} counts, |phi_c| <= {d['guidance_max_counts']} counts")
    L.append(f"  {'signal':<6} {'max err':<25} {'rms err':<25} {'abs_tol':>10} {'rel_tol':>9}  worst case")

    def sig_line(name, s):
        w = s["worst"]
        where = (f"{w.get('run')} t={w.get('t_s', 0):.4f}s phi_c={w.get('phi_c_counts')} phi_l={w.get('phi_l_counts')}"
                 if w else "-")
        return (f"  {name:<6} {s['max_err']:9.4g} {s['unit']:<6} {s['max_err_phys']:8.3g} {s['phys_unit']:<4} "
                f"{s['rms_err']:9.3g} {s['unit']:<6} {s['rms_err_phys']:8.3g} {s['phys_unit']:<4}"
                f"{s['abs_tol']:10.4g} {s['rel_tol']:9.2g}  {'PASS' if s['pass'] else 'FAIL'}  {where}")
    for name, s in ol["signals"].items():
        L.append(sig_line(name, s))
    L.append("  saturation counters: " + ", ".join(f"{k}={v}" for k, v in ol["counters"].items()))
    sw = res.get("sweep")
    if sw:
        L.append(f"sweep: {sw['batch']} random walks x {sw['steps']} steps, batch path "
                 f"{sw['int_sample_steps_per_s']:.3g} sample-steps/s, compiled float "
                 f"{sw['float_sample_steps_per_s']:.3g} sample-steps/s")
        for name, sres in sw["signals"].items():
            L.append(sig_line(name, sres))
        L.append("  saturation counters: " + ", ".join(f"{k}={v}" for k, v in sw["counters"].items()))
    ra = res.get("range_analysis")
    if ra:
        L.append(f"range analysis (any int32 input): {len(ra['rows'])} operations, "
                 f"{'all fit or saturate as designed' if ra['ok'] else 'UNHANDLED OVERFLOW'}; can exceed:")
        for e in ra["exceeding"]:
            L.append(f"    {e['op']:<32} -> {e['handled_by'] or 'NOT HANDLED'}")
    if "closed_loop" in res:
        cl = res["closed_loop"]
        L.append(f"closed loop ({cl['steps']} steps, each board on its own float plant):")
        L.append("  shadow (float reference on the fixed-point loop's counts):")
        for name, s in cl["shadow"].items():
            L.append(sig_line(name, s))
        L.append("  trajectories (fixed loop vs float loop; tol = disturbance envelope + floor):")
        for name, s in cl["trajectories"].items():
            L.append(f"    {name:<9} max {s['max_err']:.4g} {s['unit']}  rms {s['rms_err']:.3g}  tol {s['tol']:.4g} "
                     f"(envelope {s['envelope']:.3g} + {s['floor']:.3g})  at t={s['worst']['t_s']:.3f}s  "
                     f"{'PASS' if s['pass'] else 'FAIL'}")
        L.append("  drive metrics:")
        for name, s in cl["metrics"].items():
            L.append(f"    {name:<13} fixed {s['fixed']:.6g}  float {s['float']:.6g}  diff {s['diff']:.3g}  "
                     f"tol {s['tol']:.3g}  {'PASS' if s['pass'] else 'FAIL'}")
        L.append("  saturation counters: " + ", ".join(f"{k}={v}" for k, v in cl["counters"].items()))
    L.append(f"{'PASS' if res['pass'] else 'FAIL'} ({res['wall_time_s']:.1f} s)")
    return "\n".join(L)
